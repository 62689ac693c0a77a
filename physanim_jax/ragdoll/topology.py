"""Which rig joints become bodies, and what each body is (hips, spine, leg, foot, arm, head).

Everything here is decided from names (pruning patterns) and the rest pose's geometry
(lengths, directions, topology), never from a fixed list of joint names, so it works on any
humanoid rig.
"""

from __future__ import annotations

import dataclasses
import re
from typing import NamedTuple

import numpy as np

from physanim_jax.geometry import quat
from physanim_jax.ragdoll.config import RagdollConfig
from physanim_jax.rig.skeleton import Rig

PARTS = ("root", "spine", "leg", "foot", "arm", "hand", "head", "other")


@dataclasses.dataclass(frozen=True, eq=False)
class Topology:
    """The kept joints of a rig and their roles.

    Attributes:
      kept: [K] rig joint indices that become bodies, in rig order (kept[0] is the root).
      body_of: [J] body index of each rig joint, -1 for pruned or merged joints.
      parent: [K] index into `kept` of each body's parent body (-1 for the root).
      chain: per body, the rig joints from just below its parent body down to itself, in
        order (merged helpers first, the joint itself last).
      part: per body, one of PARTS.
      primary_child: per body, index into `kept` of the child that continues the bone (-1 if none).
      tip: [K, 3] rest-pose world point the body's bone runs to (its primary child's joint, or
        its End Site / pruned extent for leaves).
      rest_pos, rest_rot: rest-pose world joint positions [J, 3] and rotations [J, 4].
      height: standing height of the rest pose (m), floor to the highest tip.
      extent: the longest side of the rest pose's bounding box (m): the size of a character
        whatever way it lies (a rig modelled flat, like an arm on a table, has height ~0).
      ground_z: rest-pose z of the lowest point (the sole).
      lateral: per body, the unit world left-right axis of horizontal colliders (zeros if none).
      span: per body, length of horizontal colliders (0 if none).
      observed: indices into `kept` of the hands, feet, head and hips, the bodies DReCon observes.
    """

    kept: np.ndarray
    body_of: np.ndarray
    parent: np.ndarray
    chain: tuple[tuple[int, ...], ...]
    part: tuple[str, ...]
    primary_child: np.ndarray
    tip: np.ndarray
    rest_pos: np.ndarray
    rest_rot: np.ndarray
    height: float
    extent: float
    ground_z: float
    lateral: np.ndarray
    span: np.ndarray
    observed: tuple[int, ...]


def _matches(patterns, name: str) -> bool:
    return any(re.search(p, name, flags=re.IGNORECASE) for p in patterns)


class _Tree(NamedTuple):
    """The kept joints as a tree of bodies (kept, body_of, parent, chain as in `Topology`)."""

    kept_mask: np.ndarray  # [J] whether each rig joint becomes a body
    kept: np.ndarray
    body_of: np.ndarray
    parent: np.ndarray
    chain: tuple[tuple[int, ...], ...]
    children: list[list[int]]  # per body, its child bodies in index order


class _Branches(NamedTuple):
    """The bodies that start each limb: the spine runs from the root's upper-body child down to
    the chest; head, arms and legs are the first bodies of their subtrees."""

    spine: list[int]
    head: list[int]
    arms: list[int]
    legs: list[int]


def analyse(rig: Rig, config: RagdollConfig) -> Topology:
    """Prune, merge and classify the rig's joints (see `Topology`)."""
    rest_pos, rest_rot = rig.rest_pose()
    tree = _body_tree(rig, _kept_mask(rig, rest_pos, config))
    primary = _primary_children(tree, rest_pos)
    tip = _tips(rig, tree, primary, rest_pos, rest_rot, config)
    ground_z, height, extent = _bounds(np.concatenate([rest_pos[tree.kept], tip]))
    branches = _branches(tree.children, primary)
    part = _parts(tree, branches, rest_pos, ground_z, height, config)
    lateral, span = _lateral(tree, primary, branches, rest_pos, config)
    return Topology(
        kept=tree.kept,
        body_of=tree.body_of,
        parent=tree.parent,
        chain=tree.chain,
        part=part,
        primary_child=primary,
        tip=tip,
        rest_pos=rest_pos,
        rest_rot=rest_rot,
        height=height,
        extent=extent,
        ground_z=ground_z,
        lateral=lateral,
        span=span,
        observed=_observed(tree.children, part),
    )


def _kept_mask(rig: Rig, rest_pos: np.ndarray, config: RagdollConfig) -> np.ndarray:
    """[J] which joints become bodies: not in a pruned subtree (fingers...) and not a merged
    helper (a joint closer than `merge_length` to its parent); `keep` names override both."""
    n = rig.num_joints
    pruned = np.zeros(n, bool)
    merged = np.zeros(n, bool)
    for j in range(1, n):
        name = rig.joint_names[j]
        if _matches(config.keep, name):
            continue
        if pruned[rig.parents[j]] or _matches(config.prune, name):
            pruned[j] = True
        elif np.linalg.norm(rest_pos[j] - rest_pos[rig.parents[j]]) < config.merge_length:
            merged[j] = True
    return ~(pruned | merged)


def _body_tree(rig: Rig, kept_mask: np.ndarray) -> _Tree:
    """The bodies of the kept joints: each one's parent body (its nearest kept ancestor), the
    unkept joints between them (its chain) and its children."""
    kept = np.nonzero(kept_mask)[0]
    body_of = -np.ones(rig.num_joints, int)
    body_of[kept] = np.arange(len(kept))
    parent = -np.ones(len(kept), int)
    chains = []
    for b, j in enumerate(kept):
        chain = [int(j)]
        a = rig.parents[j]
        while a >= 0 and not kept_mask[a]:
            chain.insert(0, int(a))
            a = rig.parents[a]
        parent[b] = body_of[a] if a >= 0 else -1
        chains.append(tuple(chain) if b else (int(j),))
    children = [list(np.nonzero(parent == b)[0]) for b in range(len(kept))]
    return _Tree(kept_mask, kept, body_of, parent, tuple(chains), children)


def _bone_dir(tree: _Tree, rest_pos: np.ndarray, b: int) -> np.ndarray:
    """Unit direction of body b's bone, from its parent's joint to its own (+Z for the root)."""
    p = tree.parent[b]
    if p < 0:
        return np.array([0.0, 0.0, 1.0])
    d = rest_pos[tree.kept[b]] - rest_pos[tree.kept[p]]
    return d / max(np.linalg.norm(d), 1e-9)


def _primary_children(tree: _Tree, rest_pos: np.ndarray) -> np.ndarray:
    """[K] each body's primary child (-1 for leaves): the one with most leaves below it, ties
    broken by how well it continues the body's own bone."""
    children = tree.children
    leaves_below = np.zeros(len(tree.kept), int)
    for b in reversed(range(len(tree.kept))):
        leaves_below[b] = max(1, sum(leaves_below[c] for c in children[b])) if children[b] else 1
    primary = -np.ones(len(tree.kept), int)
    for b in range(len(tree.kept)):
        if children[b]:
            up = _bone_dir(tree, rest_pos, b)

            def score(c):
                d = rest_pos[tree.kept[c]] - rest_pos[tree.kept[b]]
                return (leaves_below[c], float(np.dot(d / max(np.linalg.norm(d), 1e-9), up)))

            primary[b] = max(children[b], key=score)
    return primary


def _own_points(rig: Rig, kept_mask: np.ndarray, rest_pos: np.ndarray, rest_rot: np.ndarray, j: int) -> list[np.ndarray]:
    """Rest-pose world points of the unkept joints and End Sites hanging below kept joint j that
    are not under another body (fingers under a hand, the End Site of a head)."""
    pts = []
    if j in rig.end_sites:
        pts.append(rest_pos[j] + quat.rotate(rest_rot[j], rig.end_sites[j]))
    stack = [c for c in rig.children(j) if not kept_mask[c]]
    while stack:
        c = stack.pop()
        pts.append(rest_pos[c])
        if c in rig.end_sites:
            pts.append(rest_pos[c] + quat.rotate(rest_rot[c], rig.end_sites[c]))
        stack.extend(cc for cc in rig.children(c) if not kept_mask[cc])
    return pts


def _tips(
    rig: Rig, tree: _Tree, primary: np.ndarray, rest_pos: np.ndarray, rest_rot: np.ndarray, config: RagdollConfig
) -> np.ndarray:
    """[K, 3] where each bone ends: its primary child's joint, else its farthest own (pruned or
    End Site) point if that is at least `merge_length` away, else its parent bone extended by
    `leaf_length_fraction` (10 cm up for a lone root)."""
    kept, parent = tree.kept, tree.parent
    tip = np.empty((len(kept), 3))
    for b, j in enumerate(kept):
        if primary[b] >= 0:
            tip[b] = rest_pos[kept[primary[b]]]
            continue
        pts = _own_points(rig, tree.kept_mask, rest_pos, rest_rot, j)
        if pts:
            far = max(pts, key=lambda p: np.linalg.norm(p - rest_pos[j]))
            if np.linalg.norm(far - rest_pos[j]) >= config.merge_length:
                tip[b] = far
                continue
        if parent[b] >= 0:
            length = np.linalg.norm(rest_pos[j] - rest_pos[kept[parent[b]]])
            tip[b] = rest_pos[j] + _bone_dir(tree, rest_pos, b) * config.leaf_length_fraction * length
        else:
            tip[b] = rest_pos[j] + np.array([0.0, 0.0, 0.1])
    return tip


def _bounds(points: np.ndarray) -> tuple[float, float, float]:
    """(ground_z, height, extent) of the rest pose's points [N, 3] (see `Topology`)."""
    ground_z = float(points[:, 2].min())
    height = float(points[:, 2].max() - ground_z)
    extent = float((points.max(axis=0) - points.min(axis=0)).max())
    return ground_z, height, extent


def _branches(children: list[list[int]], primary: np.ndarray) -> _Branches:
    """The limbs' first bodies. The root's primary child is the upper body; its chain runs down
    single children to the branching chest. The chest's primary child leads to the head, its
    other children are arms; the root's other children are legs."""
    legs, arms, head, spine = [], [], [], []
    if children[0]:
        upper = int(primary[0])
        legs = [c for c in children[0] if c != upper]
        b = upper
        while b >= 0:
            spine.append(b)
            if len(children[b]) != 1:
                break
            b = children[b][0]
        chest = spine[-1]
        if len(children[chest]) >= 3:
            head = [int(primary[chest])]
            arms = [c for c in children[chest] if c != primary[chest]]
        else:
            # No branching chest (a spine with no arms): the last body is the head.
            head = [spine.pop()] if len(spine) > 1 else []
    return _Branches(spine, head, arms, legs)


def _subtree(children: list[list[int]], b0: int) -> list[int]:
    """Body b0 and every body below it."""
    sub, stack = [], [b0]
    while stack:
        b = stack.pop()
        sub.append(b)
        stack.extend(children[b])
    return sub


def _parts(
    tree: _Tree, branches: _Branches, rest_pos: np.ndarray, ground_z: float, height: float, config: RagdollConfig
) -> tuple[str, ...]:
    """Each body's part (see `PARTS`): arm leaves are hands, leg bodies in the lowest
    `foot_zone_fraction` of the height are feet, and whatever no branch reaches is "other"."""
    children = tree.children
    part = ["other"] * len(tree.kept)
    part[0] = "root"
    for b in branches.spine:
        part[b] = "spine"
    for b in branches.head:
        for s in _subtree(children, b):
            part[s] = "head"
    for b in branches.arms:
        for s in _subtree(children, b):
            part[s] = "arm" if children[s] else "hand"
    for b in branches.legs:
        for s in _subtree(children, b):
            part[s] = "foot" if rest_pos[tree.kept[s], 2] - ground_z < config.foot_zone_fraction * height else "leg"
    return tuple(part)


def _first_apart(tree: _Tree, primary: np.ndarray, rest_pos: np.ndarray, b: int) -> int:
    """The first body down b's branch not at its parent's position (unmerged helpers)."""
    while tree.children[b] and np.linalg.norm(rest_pos[tree.kept[b]] - rest_pos[tree.kept[tree.parent[b]]]) < 1e-6:
        b = int(primary[b])
    return b


def _axis_between(tree: _Tree, primary: np.ndarray, rest_pos: np.ndarray, a: int, c: int) -> tuple[np.ndarray, float]:
    """Unit vector and distance from branch c to branch a, each at its first body apart."""
    start, end = (tree.kept[_first_apart(tree, primary, rest_pos, x)] for x in (c, a))
    v = rest_pos[end] - rest_pos[start]
    return v / max(np.linalg.norm(v), 1e-9), float(np.linalg.norm(v))


def _lateral(
    tree: _Tree, primary: np.ndarray, branches: _Branches, rest_pos: np.ndarray, config: RagdollConfig
) -> tuple[np.ndarray, np.ndarray]:
    """([K, 3] lateral, [K] span) of the horizontal colliders: each spine body spans the first
    two arms (shoulder to shoulder), the root the first two legs times `hip_span_factor`."""
    lateral = np.zeros((len(tree.kept), 3))
    span = np.zeros(len(tree.kept))
    if len(branches.arms) >= 2:
        axis, width = _axis_between(tree, primary, rest_pos, branches.arms[0], branches.arms[1])
        for b in branches.spine:
            lateral[b], span[b] = axis, width
    if len(branches.legs) >= 2:
        axis, width = _axis_between(tree, primary, rest_pos, branches.legs[0], branches.legs[1])
        lateral[0], span[0] = axis, width * config.hip_span_factor
    return lateral, span


def _observed(children: list[list[int]], part: tuple[str, ...]) -> tuple[int, ...]:
    """The bodies DReCon observes, sorted: the root and every leaf that is a hand, foot or head."""
    leaves = [b for b in range(len(part)) if not children[b]]
    return tuple(sorted([0] + [b for b in leaves if part[b] in ("hand", "foot", "head")]))
