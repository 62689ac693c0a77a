"""Which rig joints become bodies, and what each body is (hips, spine, leg, foot, arm, head).

Everything here is decided from names (pruning patterns) and the rest pose's geometry
(lengths, directions, topology), never from a fixed list of joint names, so it works on any
humanoid rig.
"""

from __future__ import annotations

import dataclasses
import re

import numpy as np

from physanim_jax.ragdoll.config import RagdollConfig
from physanim_jax.rig import quat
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


def analyse(rig: Rig, config: RagdollConfig) -> Topology:
    """Prune, merge and classify the rig's joints (see `Topology`)."""
    rest_pos, rest_rot = rig.rest_pose()
    n = rig.num_joints

    # 1. Pruned subtrees (fingers...) and merged helpers (zero-length joints).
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
    kept_mask = ~(pruned | merged)
    kept = np.nonzero(kept_mask)[0]
    body_of = -np.ones(n, int)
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

    # Pruned points of each body: the joints and End Sites hanging below it that are not
    # under another body (fingers under a hand, the End Site of a head).
    def own_points(b: int) -> list[np.ndarray]:
        j = kept[b]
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

    leaves_below = np.zeros(len(kept), int)
    for b in reversed(range(len(kept))):
        leaves_below[b] = max(1, sum(leaves_below[c] for c in children[b])) if children[b] else 1

    def bone_dir(b: int) -> np.ndarray:
        p = parent[b]
        if p < 0:
            return np.array([0.0, 0.0, 1.0])
        d = rest_pos[kept[b]] - rest_pos[kept[p]]
        return d / max(np.linalg.norm(d), 1e-9)

    # 2. Primary child: most leaves below it, ties broken by continuing the parent bone.
    primary = -np.ones(len(kept), int)
    for b in range(len(kept)):
        if children[b]:
            up = bone_dir(b)

            def score(c):
                d = rest_pos[kept[c]] - rest_pos[kept[b]]
                return (leaves_below[c], float(np.dot(d / max(np.linalg.norm(d), 1e-9), up)))

            primary[b] = max(children[b], key=score)

    # 3. Tips: the primary child, else the farthest own (pruned/End Site) point, else the
    # parent bone extended.
    tip = np.empty((len(kept), 3))
    for b, j in enumerate(kept):
        if primary[b] >= 0:
            tip[b] = rest_pos[kept[primary[b]]]
            continue
        pts = own_points(b)
        if pts:
            far = max(pts, key=lambda p: np.linalg.norm(p - rest_pos[j]))
            if np.linalg.norm(far - rest_pos[j]) >= config.merge_length:
                tip[b] = far
                continue
        if parent[b] >= 0:
            length = np.linalg.norm(rest_pos[j] - rest_pos[kept[parent[b]]])
            tip[b] = rest_pos[j] + bone_dir(b) * config.leaf_length_fraction * length
        else:
            tip[b] = rest_pos[j] + np.array([0.0, 0.0, 0.1])

    all_pts = np.concatenate([rest_pos[kept], tip])
    ground_z = float(all_pts[:, 2].min())
    height = float(all_pts[:, 2].max() - ground_z)
    extent = float((all_pts.max(axis=0) - all_pts.min(axis=0)).max())

    # 4. Parts. The root's child with the most leaves below it is the upper body; its chain
    # runs down single children to the branching chest. The chest's primary child leads to the
    # head, its other children are arms; the root's other children are legs.
    part = ["other"] * len(kept)
    part[0] = "root"
    lateral = np.zeros((len(kept), 3))
    span = np.zeros(len(kept))
    observed = [0]
    root_children = children[0]
    legs, arms, head_branch, spine = [], [], [], []
    if root_children:
        upper = int(primary[0])
        legs = [c for c in root_children if c != upper]
        b = upper
        while b >= 0:
            spine.append(b)
            if len(children[b]) != 1:
                break
            b = children[b][0]
        chest = spine[-1]
        if len(children[chest]) >= 3:
            head_branch = [int(primary[chest])]
            arms = [c for c in children[chest] if c != primary[chest]]
        else:
            # No branching chest (a spine with no arms): the last body is the head.
            head_branch = [spine.pop()] if len(spine) > 1 else []
    for b in spine:
        part[b] = "spine"

    def mark(b0: int, name: str) -> list[int]:
        sub, stack = [], [b0]
        while stack:
            b = stack.pop()
            part[b] = name
            sub.append(b)
            stack.extend(children[b])
        return sub

    for b in head_branch:
        mark(b, "head")
    for b in arms:
        for s in mark(b, "arm"):
            if not children[s]:
                part[s] = "hand"
    for b in legs:
        for s in mark(b, "leg"):
            if rest_pos[kept[s], 2] - ground_z < config.foot_zone_fraction * height:
                part[s] = "foot"

    def first_apart(b: int) -> int:
        """The first body down b's branch not at its parent's position (unmerged helpers)."""
        while children[b] and np.linalg.norm(rest_pos[kept[b]] - rest_pos[kept[parent[b]]]) < 1e-6:
            b = int(primary[b])
        return b

    def lateral_axis(a: int, c: int) -> tuple[np.ndarray, float]:
        v = rest_pos[kept[first_apart(a)]] - rest_pos[kept[first_apart(c)]]
        return v / max(np.linalg.norm(v), 1e-9), float(np.linalg.norm(v))

    if len(arms) >= 2:
        axis, width = lateral_axis(arms[0], arms[1])
        for b in spine:
            lateral[b], span[b] = axis, width
    if len(legs) >= 2:
        axis, width = lateral_axis(legs[0], legs[1])
        lateral[0], span[0] = axis, width * config.hip_span_factor

    leaves = [b for b in range(len(kept)) if not children[b]]
    observed += [b for b in leaves if part[b] in ("hand", "foot", "head")]
    return Topology(
        kept=kept,
        body_of=body_of,
        parent=parent,
        chain=tuple(chains),
        part=tuple(part),
        primary_child=primary,
        tip=tip,
        rest_pos=rest_pos,
        rest_rot=rest_rot,
        height=height,
        extent=extent,
        ground_z=ground_z,
        lateral=lateral,
        span=span,
        observed=tuple(sorted(observed)),
    )
