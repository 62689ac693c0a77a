"""Left/right symmetry of a rig and mirrored clips.

`find_symmetry` pairs joints by their names (Left/Right, L/R, l_/_r, .L/.R, LeftArm, LHipJoint...)
and keeps the pairs that the rest pose confirms: the two joints are mirror images across one
vertical (sagittal) plane. `mirror_motion` reflects a clip across that plane, each joint taking
its partner's motion, so a left turn becomes a right turn. `with_mirrors` is what the pipeline
calls: the clips followed by their mirrors.
"""

from __future__ import annotations

import re
import sys
from collections.abc import Sequence
from typing import NamedTuple

import numpy as np

from physanim_jax.geometry import quat
from physanim_jax.rig.skeleton import Motion, Rig, RigImportError, checked_motion, forward_kinematics, name_list, short

MIRROR_SUFFIX = "_mirror"

TOLERANCE = 0.05
"""How far (a fraction of the rest pose's largest extent) a joint's reflection across the plane
may lie from its partner's rest position: the CMU skeleton's wrists are 3.1 cm (2.4%) off."""

# Where a side is written in a joint name, most specific first: a name pairs under the first
# pattern that finds its partner (the same name with the other side's token in the same place).
_SIDE_PATTERNS = (
    # The words: LeftUpLeg, left_hip, mixamorig:RightHand, Bip01_Left_Foot.
    re.compile(r"left|right", re.IGNORECASE),
    # A letter between separators: l_hip, hip_R, thigh.L, Hand-L, Bip01 L Thigh, leg_joint_L_1.
    re.compile(r"(?:^|(?<=[_.\-: |]))[LlRr](?=$|[_.\-: |])"),
    # A bare letter before the rest of the name (LHipJoint, lhand, lThigh; after a namespace
    # too) or after a lower-case end (ArmL). Bare, it pairs only with the exact same rest.
    re.compile(r"(?:^|(?<=[:|]))[LlRr](?=[A-Za-z0-9])|(?<=[a-z0-9])[LR]$"),
)


class SymmetryError(RigImportError):
    """A rig without a left/right symmetry, or a bad `rig.symmetry` pair; one line naming the rig."""


class Symmetry(NamedTuple):
    """A rig's left/right mirror.

    partner: [J] index of each joint's mirror joint (unpaired joints map to themselves).
    pairs: (left, right) joint names, in the order of the left joints.
    normal: [3] unit world normal of the mirror plane, horizontal, pointing from right to left.
    point: [3] a world point on the plane.
    """

    partner: np.ndarray
    pairs: tuple[tuple[str, str], ...]
    normal: np.ndarray
    point: np.ndarray

    @property
    def reflection(self) -> np.ndarray:
        """[3, 3] the reflection across the plane through the origin, I - 2 n n^T."""
        return np.eye(3) - 2.0 * np.outer(self.normal, self.normal)

    def describe(self, shown: int = 6) -> str:
        """"6 pairs (left_hip/right_hip, ...), plane normal (0, 1, 0)": one line for a report."""
        pairs = ", ".join(f"{a}/{b}" for a, b in self.pairs[:shown]) + (", ..." if len(self.pairs) > shown else "")
        normal = ", ".join(f"{x:g}" for x in np.round(self.normal, 2) + 0.0)  # + 0.0: no "-0"
        return f"{len(self.pairs)} pairs ({pairs}), plane normal ({normal})"


def _side(name: str) -> str | None:
    """"l" or "r": the side a name writes as a word or a separated letter (not a bare letter,
    which "Root" or "Lower" would have), or None."""
    for pattern in _SIDE_PATTERNS[:2]:
        m = pattern.search(name)
        if m:
            return m.group().lower()[0]
    return None


def _side_pairs(names: Sequence[str], taken: set[str]) -> list[tuple[str, str]]:
    """(left, right) names that differ only in a side token, per `_SIDE_PATTERNS`; names in
    `taken` (explicit pairs) and names that a pattern makes ambiguous are left out."""
    pairs: list[tuple[str, str]] = []
    for pattern in _SIDE_PATTERNS:
        sides: dict[str, dict[str, set[str]]] = {}
        for name in names:
            if name in taken:
                continue
            for m in pattern.finditer(name):
                key = name[: m.start()] + "\0" + name[m.end() :]
                sides.setdefault(key, {"l": set(), "r": set()})[m.group().lower()[0]].add(name)
        for group in sides.values():
            left, right = group["l"] - taken, group["r"] - taken
            if len(left) == 1 and len(right) == 1:
                pair = (left.pop(), right.pop())
                pairs.append(pair)
                taken.update(pair)
    return pairs


def _parse_pairs(rig: Rig, pairs: Sequence[str]) -> list[tuple[str, str]]:
    """The "LEFT=RIGHT" overrides as name pairs; SymmetryError for a malformed or unknown one."""
    out, used = [], set()
    for item in pairs:
        left, eq, right = str(item).partition("=")
        left, right = left.strip(), right.strip()
        if not eq or not left or not right or left == right:
            raise SymmetryError(rig.source or rig.name, f"rig.symmetry: expected LEFT=RIGHT joint names, got {short(item)}")
        unknown = [n for n in (left, right) if n not in rig.joint_names]
        if unknown:
            joints = name_list(rig.joint_names, shown=6)
            problem = f"rig.symmetry pair {short(item)}: no joint {short(unknown[0])}; the joints are {joints}"
            raise SymmetryError(rig.source or rig.name, problem)
        twice = [n for n in (left, right) if n in used]
        if twice:
            raise SymmetryError(rig.source or rig.name, f"rig.symmetry: joint {short(twice[0])} is in two pairs")
        used.update((left, right))
        out.append((left, right))
    return out


def _plane(pos: np.ndarray, pairs: Sequence[tuple[int, int]]) -> tuple[np.ndarray, np.ndarray] | None:
    """(normal, point) of the plane between the rest positions `pos` of (left, right) index
    pairs: the main horizontal direction of their separations (whichever way a pair is written),
    pointing to the left joints on the whole, through their mean midpoint; None when the pairs
    have no horizontal separation."""
    if not pairs:
        return None
    left, right = (np.array(side) for side in zip(*pairs))
    d = (pos[left] - pos[right])[:, :2]  # Z-up: the horizontal part
    vals, vecs = np.linalg.eigh(d.T @ d)
    if vals[-1] < 1e-12:
        return None
    normal = np.append(vecs[:, -1], 0.0)
    normal = normal * (1.0 if (d @ normal[:2]).sum() >= 0 else -1.0) + 0.0  # + 0.0: no -0
    return normal, 0.5 * (pos[left] + pos[right]).mean(axis=0)


def _misfit(pos: np.ndarray, pair: tuple[int, int], normal: np.ndarray, point: np.ndarray) -> float:
    """Distance (m) of the right joint's rest position from the left one's reflection."""
    left, right = pos[pair[0]], pos[pair[1]]
    reflected = left - 2.0 * np.dot(left - point, normal) * normal
    return float(np.linalg.norm(reflected - right))


def _consistent(rig: Rig, pairs: list[tuple[int, int]]) -> list[tuple[int, int]]:
    """The pairs whose parents are each other's mirror (or one shared parent), so a mirrored
    chain hangs from the mirrored parent; dropping a pair can break its children's, hence the loop."""
    while True:
        partner = np.arange(rig.num_joints)
        for a, b in pairs:
            partner[a], partner[b] = b, a
        parent = rig.parents
        kept = [(a, b) for a, b in pairs if parent[a] >= 0 and parent[b] >= 0 and partner[parent[a]] == parent[b]]
        if len(kept) == len(pairs):
            return kept
        pairs = kept


def find_symmetry(rig: Rig, pairs: Sequence[str] = ()) -> Symmetry:
    """The left/right symmetry of `rig` (see the module doc).

    `pairs` are explicit "LEFT=RIGHT" joint pairs (`rig.symmetry`), for rigs whose names say
    nothing; they come first and must be mirror images in the rest pose. Name pairs are kept
    where the rest pose confirms them (within `TOLERANCE`). Side-named joints left without a
    partner then pair by geometry among themselves (CesiumMan numbers its two arms' joints in
    opposite orders). Every pair's parents must pair too (or be one joint). Raises SymmetryError,
    one line naming the rig file, when no pair is left or for a bad explicit pair.
    """
    path = rig.source or rig.name
    names = rig.joint_names
    explicit = [(rig.index(a), rig.index(b)) for a, b in _parse_pairs(rig, pairs)]
    candidates = [(rig.index(a), rig.index(b)) for a, b in _side_pairs(names, {names[j] for p in explicit for j in p})]
    pos, _ = rig.rest_pose()
    tol = TOLERANCE * max(float(np.ptp(pos, axis=0).max()), 1e-9)

    # Fit the plane to every pair, then again to those that fit it, so that a misnamed pair
    # does not tilt it (a second fit of no pairs keeps the first).
    kept, plane = explicit + candidates, None
    for _ in range(2):
        plane = _plane(pos, kept) or plane
        if plane is None:
            break
        kept = explicit + [p for p in candidates if _misfit(pos, p, *plane) <= tol]
    if plane is not None:
        for a, b in explicit:
            if (off := _misfit(pos, (a, b), *plane)) > tol:
                raise SymmetryError(
                    path,
                    f"rig.symmetry pair {names[a]}={names[b]}: the rest pose does not mirror them "
                    f"({off:.3f} m apart after reflection, more than {tol:.3f} m)",
                )
        kept = _consistent(rig, kept + _geometric_pairs(rig, pos, kept, plane, tol))
        lost = [p for p in explicit if p not in kept]
        if lost:
            a, b = lost[0]
            raise SymmetryError(path, f"rig.symmetry pair {names[a]}={names[b]}: their parents are not a pair; pair them too")
        plane = _plane(pos, kept)
    if plane is None:
        tried = (
            f"{len(candidates)} name pair(s) such as {names[candidates[0][0]]}/{names[candidates[0][1]]} "
            "are not mirror images in the rest pose"
            if candidates
            else "no joint names pair by Left/Right, L/R, l_/_r or .L/.R"
        )
        what = 'pair joints with rig.symmetry=["LEFT=RIGHT",...] or set rig.mirror=false'
        raise SymmetryError(path, f"no left/right symmetry found ({tried}); {what}")
    kept.sort()
    partner = np.arange(rig.num_joints)
    for a, b in kept:
        partner[a], partner[b] = b, a
    return Symmetry(partner=partner, pairs=tuple((names[a], names[b]) for a, b in kept), normal=plane[0], point=plane[1])


def _geometric_pairs(rig: Rig, pos: np.ndarray, kept: list[tuple[int, int]], plane, tol: float) -> list[tuple[int, int]]:
    """Pairs among the unpaired joints whose names say a side: each left one (on the plane's
    left) with the right one nearest its reflection, within `tol` and the nearest both ways."""
    normal, point = plane
    paired = {j for p in kept for j in p}
    free = [j for j in range(rig.num_joints) if j not in paired]
    side = (pos - point) @ normal
    left = [j for j in free if _side(rig.joint_names[j]) == "l" and side[j] > 0]
    right = [j for j in free if _side(rig.joint_names[j]) == "r" and side[j] < 0]
    if not left or not right:
        return []
    reflected = pos[left] - 2.0 * ((pos[left] - point) @ normal)[:, None] * normal
    cost = np.linalg.norm(reflected[:, None] - pos[right][None], axis=-1)  # [left, right], as _misfit
    best = cost.argmin(axis=1)
    return [(a, right[i]) for k, (a, i) in enumerate(zip(left, best)) if cost[k, i] <= tol and cost[:, i].argmin() == k]


def mirror_motion(rig: Rig, symmetry: Symmetry, motion: Motion) -> Motion:
    """`motion` reflected across the symmetry plane: `<name>_mirror`, same fps, cyclic and source.

    Each joint's world rotation relative to its rest, D = W B^-1, is reflected into its partner:
    D'_partner = M D M (a reflection conjugating a rotation gives a proper rotation), W' = D' B;
    unpaired joints are their own partner. The root's position is reflected across the plane;
    other translations keep the rig's offsets plus the partner's displacement from its offset
    (most clips animate only the root's), carried through the mirror.
    """
    tr, rot = checked_motion(rig, motion)
    m = symmetry.reflection
    src = symmetry.partner
    _, rest = rig.rest_pose()
    _, world = forward_kinematics(rig, rot, tr)
    delta = quat.to_matrix(quat.mul(world, quat.conj(rest))[:, src])
    new_world = quat.mul(quat.from_matrix(m @ delta @ m), rest)

    parents = rig.parents
    child = parents >= 0
    new_rot = new_world.copy()
    new_rot[:, child] = quat.mul(quat.conj(new_world[:, parents[child]]), new_world[:, child])

    new_tr = np.empty_like(tr)
    new_tr[:, 0] = (tr[:, 0] - symmetry.point) @ m.T + symmetry.point
    # A displacement in the source parent's rest frame, into the mirrored parent's: B_p'^T M B_p
    # (p' = the parent of the joint, p that of its partner; both are rest world frames).
    rest_m = quat.to_matrix(rest)
    p_new, p_src = parents[child], parents[src[child]]
    carry = np.swapaxes(rest_m[p_new], -1, -2) @ m @ rest_m[p_src]  # [J-1, 3, 3]
    moved = tr[:, src[child]] - rig.offsets[src[child]]
    new_tr[:, child] = rig.offsets[child] + np.einsum("jab,tjb->tja", carry, moved)
    return motion.replace(name=motion.name + MIRROR_SUFFIX, translations=new_tr, rotations=new_rot)


def with_mirrors(
    rig: Rig, motions: Sequence[Motion], mirror: bool = True, pairs: Sequence[str] = ()
) -> tuple[list[Motion], Symmetry | None]:
    """(`motions` followed by their mirrors in the same order, the symmetry) when `mirror`;
    (`motions`, None) when not. A clip named `*_mirror`, or whose mirror is among `motions`, is
    not mirrored again. A rig without a symmetry warns once on stderr and keeps its clips as they
    are; with explicit `pairs` ("LEFT=RIGHT") that is an error, as a bad pair is."""
    motions = list(motions)
    if not mirror:
        return motions, None
    try:
        symmetry = find_symmetry(rig, pairs)
    except SymmetryError as e:
        if pairs:
            raise
        print(f"warning: {e} (going on without mirrored clips)", file=sys.stderr)
        return motions, None
    names = {m.name for m in motions}
    mirrored = [
        mirror_motion(rig, symmetry, m)
        for m in motions
        if not m.name.endswith(MIRROR_SUFFIX) and m.name + MIRROR_SUFFIX not in names
    ]
    return motions + mirrored, symmetry
