"""USD (UsdSkel) importer: a `Skeleton` prim and its `SkelAnimation`s -> `Rig` + `Motion`s.

What it reads, in USD's own conventions:
- Matrices are row-vector (`child_world = child_local * parent_world`, translation in the
  last row); `restTransforms` are parent-local, `bindTransforms` skeleton-space.
- The skeleton prim's local-to-world (e.g. CesiumMan's "Z_UP" Xform) is folded into the
  root joint, so the world pose is what a USD viewer shows.
- `metersPerUnit` and `upAxis` are read from the stage; the result is Z-up metres.

Joint scales (and any scale in the skeleton's ancestors) are not representable in a
`Rig`. They are applied while composing world transforms and then dropped: world joint
positions stay exactly what USD computes, rotations are the nearest rotation (polar
decomposition) of each world frame, and local transforms are re-derived from those.
Without scale this is identical to decomposing USD's local matrices.
"""

from __future__ import annotations

import math
import os

import numpy as np
from pxr import Tf, Usd, UsdGeom, UsdSkel

from physanim_jax.rig import quat
from physanim_jax.rig.skeleton import Motion, Rig, RigImportError, change_basis, topological_order


def quat_array_to_wxyz(vt_quat_array) -> np.ndarray:
    """[N, 4] float64 (w, x, y, z) from a `Vt.QuatfArray`/`QuatdArray`/`QuathArray`.

    numpy's view of a Vt quaternion array is (x, y, z, w) (imaginary part first), although
    `Gf.Quatf(w, x, y, z)` takes the real part first; this reorders to the package's order.
    """
    xyzw = np.asarray(vt_quat_array, dtype=np.float64).reshape(-1, 4)
    return xyzw[:, [3, 0, 1, 2]]


def load_usd(path: str | os.PathLike, scale: float | None = None, skeleton: str | None = None) -> tuple[Rig, list[Motion]]:
    """Read a UsdSkel skeleton and its animations from a .usd/.usda/.usdc/.usdz stage.

    Args:
      path: the stage file.
      scale: metres per stage unit; None reads the stage's `metersPerUnit`.
      skeleton: prim path of the Skeleton to read; None takes the first one found.

    Returns:
      (rig, motions) in Z-up metres. `motions` holds one clip per SkelAnimation bound to
      the skeleton (or, if none is bound, per SkelAnimation whose joints are a subset of the
      skeleton's); it is empty when there is none. Raises `RigImportError` naming the file.

    Frames: one per time code from the animation's first to its last time sample (more if
    samples are denser), evaluated by USD itself, so keys are interpolated as a viewer does;
    fps = timeCodesPerSecond x frames per time code.

    `rig.source_info` holds what a writer needs to write back to this Skeleton:
    skeleton_path, joint_tokens (rig order), meters_per_unit, up_axis, scale (the metres
    per unit used), time_codes_per_second, start_time_code (first motion's), skeleton_world
    (4x4 row-vector local-to-world at the earliest time), animation_paths and
    animation_start_time_codes (one per motion).
    """
    path = str(path)
    stage = _open_stage(path)
    skel = _find_skeleton(stage, path, skeleton)
    skel_path = str(skel.GetPath())

    tokens = [str(t) for t in (skel.GetJointsAttr().Get() or [])]
    if not tokens:
        raise RigImportError(path, "Skeleton has no joints", where=skel_path)
    order, parents = _topological_order(tokens, path, skel_path)
    tokens = [tokens[i] for i in order]

    rest_local = _rest_local_matrices(skel, path, skel_path)[order]
    skel_world = _skeleton_world(skel, Usd.TimeCode.EarliestTime())
    if not (np.all(np.isfinite(rest_local)) and np.all(np.isfinite(skel_world))):
        raise RigImportError(path, "non-finite (NaN or inf) rest transforms", where=skel_path)
    rest_t, rest_q = _locals_from_world(_world_matrices(rest_local[None], parents, skel_world[None]), parents)

    tcps = float(stage.GetTimeCodesPerSecond())
    animations = _animations(stage, skel, tokens)
    motions, starts = [], []
    for anim in animations:
        motion, start = _read_motion(anim, skel, tokens, parents, rest_local, tcps, path)
        motions.append(motion)
        starts.append(start if start is not None else float(stage.GetStartTimeCode()))

    meters_per_unit = float(UsdGeom.GetStageMetersPerUnit(stage))
    up_axis = str(UsdGeom.GetStageUpAxis(stage))
    used_scale = meters_per_unit if scale is None else float(scale)
    rig = Rig(
        name=os.path.splitext(os.path.basename(path))[0],
        joint_names=_joint_names(tokens),
        parents=parents,
        offsets=rest_t[0],
        rest_rotations=rest_q[0],
        end_sites={},
        source=path,
        source_format="usd",
        source_info={
            "skeleton_path": skel_path,
            "joint_tokens": tokens,
            "meters_per_unit": meters_per_unit,
            "up_axis": up_axis,
            "scale": used_scale,
            "time_codes_per_second": tcps,
            "start_time_code": starts[0] if starts else float(stage.GetStartTimeCode()),
            "skeleton_world": skel_world.tolist(),
            # Per motion, in the order returned: where it came from and its first time code.
            "animation_paths": [str(a.GetPath()) for a in animations],
            "animation_start_time_codes": starts,
        },
    )
    basis = quat.Y_UP_TO_Z_UP if up_axis == "Y" else quat.IDENTITY
    return change_basis(rig, motions, basis, used_scale)


def _open_stage(path: str) -> Usd.Stage:
    """The stage at `path`, or RigImportError (pxr reports unreadable files as Tf errors)."""
    if not os.path.isfile(path):
        raise RigImportError(path, "file not found")
    try:
        stage = Usd.Stage.Open(path)
    except Tf.ErrorException as e:
        detail = " ".join(str(e).split())
        raise RigImportError(path, f"not a readable USD stage: {detail[:300]}") from None
    if stage is None:
        raise RigImportError(path, "not a readable USD stage")
    return stage


def _find_skeleton(stage: Usd.Stage, path: str, prim_path: str | None) -> UsdSkel.Skeleton:
    """The Skeleton at `prim_path`, else the first in traversal order (instance proxies included)."""
    if prim_path is not None:
        prim = stage.GetPrimAtPath(prim_path)
        if not prim or not prim.IsA(UsdSkel.Skeleton):
            raise RigImportError(path, f"no UsdSkel Skeleton prim at {prim_path}")
        return UsdSkel.Skeleton(prim)
    for prim in Usd.PrimRange.Stage(stage, Usd.TraverseInstanceProxies()):
        if prim.IsA(UsdSkel.Skeleton):
            return UsdSkel.Skeleton(prim)
    raise RigImportError(path, "no UsdSkel Skeleton prim")


def _topological_order(tokens: list[str], path: str, skel_path: str) -> tuple[np.ndarray, np.ndarray]:
    """(order, parents): old index of each new joint, and parents in the new order.

    USD already requires parents before children; files that break the rule are still
    read, reordered stably (earliest ready joint first).
    """
    usd_parents = np.asarray(UsdSkel.Topology(tokens).GetParentIndices(), dtype=np.int64)
    roots = [tokens[j] for j in np.nonzero(usd_parents < 0)[0]]
    if len(roots) != 1:
        raise RigImportError(path, f"Skeleton has {len(roots)} root joints ({', '.join(roots[:4])}); one is needed", where=skel_path)
    return topological_order(usd_parents)


def _joint_names(tokens: list[str]) -> tuple[str, ...]:
    """Leaf path components, or the full token where leaves collide."""
    leaves = [t.rsplit("/", 1)[-1] for t in tokens]
    return tuple(leaf if leaves.count(leaf) == 1 else tok for leaf, tok in zip(leaves, tokens))


def _rest_local_matrices(skel: UsdSkel.Skeleton, path: str, skel_path: str) -> np.ndarray:
    """[J, 4, 4] parent-local rest matrices in the file's joint order (row-vector).

    From `restTransforms`, else derived from the skeleton-space `bindTransforms`.
    """
    tokens = skel.GetJointsAttr().Get()
    n = len(tokens)
    rest = skel.GetRestTransformsAttr().Get()
    if rest is not None and len(rest) == n:
        return np.asarray(rest, dtype=np.float64).reshape(n, 4, 4)
    bind = skel.GetBindTransformsAttr().Get()
    if bind is None or len(bind) != n:
        raise RigImportError(path, f"Skeleton has neither restTransforms nor bindTransforms for its {n} joints", where=skel_path)
    bind = np.asarray(bind, dtype=np.float64).reshape(n, 4, 4)
    parents = UsdSkel.Topology(tokens).GetParentIndices()
    # Row vectors: bind_j = local_j * bind_parent, so local_j = bind_j * inverse(bind_parent).
    return np.stack([bind[j] if p < 0 else bind[j] @ np.linalg.inv(bind[p]) for j, p in enumerate(parents)])


def _skeleton_world(skel: UsdSkel.Skeleton, time) -> np.ndarray:
    """[4, 4] the skeleton prim's local-to-world at `time` (row-vector)."""
    return np.asarray(UsdGeom.Xformable(skel.GetPrim()).ComputeLocalToWorldTransform(time), dtype=np.float64)


def _animations(stage: Usd.Stage, skel: UsdSkel.Skeleton, tokens: list[str]) -> list[UsdSkel.Animation]:
    """The animation bound to `skel`, else every SkelAnimation animating only its joints."""
    root = UsdSkel.Root.Find(skel.GetPrim())
    cache = UsdSkel.Cache()
    if root:
        cache.Populate(root, Usd.TraverseInstanceProxies())
    bound = cache.GetSkelQuery(skel).GetAnimQuery()
    if bound:
        return [UsdSkel.Animation(bound.GetPrim())]
    joint_set = set(tokens)
    found = []
    for prim in Usd.PrimRange.Stage(stage, Usd.TraverseInstanceProxies()):
        if prim.IsA(UsdSkel.Animation):
            anim_joints = [str(t) for t in (UsdSkel.Animation(prim).GetJointsAttr().Get() or [])]
            if anim_joints and set(anim_joints) <= joint_set:
                found.append(UsdSkel.Animation(prim))
    return found


def _frame_times(samples: list[float]) -> tuple[list[Usd.TimeCode], float]:
    """(time codes to evaluate, frames per time code) for an animation's time samples.

    One frame per time code over the sampled span (denser if the samples are denser);
    USD interpolates between keys, so sparse keyframes become what a viewer plays. An
    animation without time samples is one static frame.
    """
    if not samples:
        return [Usd.TimeCode.EarliestTime()], 1.0
    samples = sorted(samples)
    gaps = np.diff(samples)
    min_gap = float(gaps.min()) if len(gaps) else 1.0
    per_code = 1.0 if min_gap >= 1.0 - 1e-6 else float(round(1.0 / min_gap))
    n = int(math.floor((samples[-1] - samples[0]) * per_code + 1e-6)) + 1
    return [Usd.TimeCode(samples[0] + k / per_code) for k in range(n)], per_code


def _read_motion(anim, skel, tokens, parents, rest_local, tcps, path) -> tuple[Motion, float | None]:
    """One Motion (in stage units and axes) from a SkelAnimation, and its first time code
    (None for a static animation without time samples)."""
    anim_path = str(anim.GetPath())
    # The anim query gives the animation's own joint order; joints it omits keep their rest
    # local transform (what UsdSkel's AnimMapper does, also when restTransforms is missing).
    query = UsdSkel.Cache().GetAnimQuery(anim)
    index = {t: j for j, t in enumerate(tokens)}
    anim_joints = [str(t) for t in query.GetJointOrder()]
    targets = np.array([index.get(t, -1) for t in anim_joints], dtype=np.int64)
    times, per_code = _frame_times(list(query.GetJointTransformTimeSamples()))

    local = np.broadcast_to(rest_local, (len(times),) + rest_local.shape).copy()
    worlds = np.empty((len(times), 4, 4))
    for f, time in enumerate(times):
        m = query.ComputeJointLocalTransforms(time)
        if len(m) != len(anim_joints):
            raise RigImportError(
                path,
                f"UsdSkel cannot compute joint transforms at time code {time.GetValue()}: translations, rotations "
                f"and scales must each hold {len(anim_joints)} values",
                where=anim_path,
            )
        m = np.asarray(m, dtype=np.float64).reshape(-1, 4, 4)
        worlds[f] = _skeleton_world(skel, time)
        # Checked here: the polar decomposition below cannot take NaN.
        if not (np.all(np.isfinite(m)) and np.all(np.isfinite(worlds[f]))):
            raise RigImportError(path, "non-finite (NaN or inf) values", where=f"{anim_path}, time code {time.GetValue()}")
        local[f, targets[targets >= 0]] = m[targets >= 0]
    tr, rot = _locals_from_world(_world_matrices(local, parents, worlds), parents)
    start = None if times[0].IsEarliestTime() else float(times[0].GetValue())
    try:
        motion = Motion(name=anim.GetPrim().GetName(), fps=tcps * per_code, translations=tr, rotations=rot, cyclic=False, source=path)
    except RigImportError as e:
        raise RigImportError(path, e.problem, where=f"{anim_path}, {e.where}" if e.where else anim_path) from None
    return motion, start


def _world_matrices(local: np.ndarray, parents: np.ndarray, skel_world: np.ndarray) -> np.ndarray:
    """[T, J, 4, 4] world matrices from parent-local ones (row-vector: child_local * parent_world)."""
    world = np.empty_like(local)
    for j, p in enumerate(parents):
        world[:, j] = local[:, j] @ (skel_world if p < 0 else world[:, p])
    return world


def _locals_from_world(world: np.ndarray, parents: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rigid local (translations [T, J, 3], rotations [T, J, 4]) whose FK gives `world`'s positions.

    Rotations are the polar (nearest-rotation) part of each world frame, which drops scale.
    """
    pos = world[..., 3, :3]
    col = np.swapaxes(world[..., :3, :3], -1, -2)  # row-vector matrix -> column-vector
    u, _, vt = np.linalg.svd(col)
    # A mirroring frame (negative scale) has no rotation; flip the weakest axis to stay proper.
    flip = np.where(np.linalg.det(u @ vt) < 0, -1.0, 1.0)
    u[..., :, 2] *= flip[..., None]
    q_world = quat.from_matrix(u @ vt)
    tr = pos.copy()
    rot = q_world.copy()
    child = parents >= 0
    par = parents[child]
    tr[:, child] = quat.rotate(quat.conj(q_world[:, par]), pos[:, child] - pos[:, par])
    rot[:, child] = quat.mul(quat.conj(q_world[:, par]), q_world[:, child])
    return tr, rot
