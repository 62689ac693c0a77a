"""USD (UsdSkel) importer: a `Skeleton` prim and its `SkelAnimation`s -> `Rig` + `Motion`s;
and `save_usd`, the writer back (one Skeleton + SkelAnimation per track, see its docstring).

What it reads, in USD's own conventions:
- Matrices are row-vector (`child_world = child_local * parent_world`, translation in the
  last row); `restTransforms` are parent-local, `bindTransforms` skeleton-space.
- The skeleton prim's local-to-world (e.g. CesiumMan's "Z_UP" Xform) is folded into the
  root joint, so the world pose is what a USD viewer shows.
- `metersPerUnit` and `upAxis` are read from the stage; the result is Z-up metres.
- Every layer the stage composes (sublayers, references, payloads, value clips) must lie in the
  stage file's folder or below (a .usdz's own layers are inside it): a stage is untrusted input.

Joint scales (and any scale in the skeleton's ancestors) are not representable in a
`Rig`. They are applied while composing world transforms and then dropped: world joint
positions stay exactly what USD computes, rotations are the nearest rotation (polar
decomposition) of each world frame, and local transforms are re-derived from those.
Without scale this is identical to decomposing USD's local matrices.
"""

from __future__ import annotations

import math
import os
import re
from collections.abc import Mapping

import numpy as np
from pxr import Ar, Gf, Sdf, Tf, Usd, UsdGeom, UsdShade, UsdSkel, Vt

from physanim_jax.errors import one_line
from physanim_jax.geometry import quat
from physanim_jax.io import atomic_path
from physanim_jax.rig import formats
from physanim_jax.rig.mesh import SkinnedMesh, bind_poses, decode_texture, skin_weights, triangles
from physanim_jax.rig.skeleton import (
    LIMITS,
    Motion,
    Rig,
    RigImportError,
    change_basis,
    check_fps,
    check_frames,
    check_hierarchy,
    check_import,
    check_joint_count,
    check_scale,
    check_values,
    forward_kinematics,
    locals_from_world,
    name_list,
    naming,
    referenced_file,
    short,
    topological_order,
    unique_name,
    world_matrices,
)

# Frames composed at once when reading an animation: bounds the [frames, joints, 4, 4] matrices.
_CHUNK = 4096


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
    with naming(path):
        try:
            return _load_usd(path, scale, skeleton)
        except Tf.ErrorException as e:  # what a damaged stage makes pxr raise past the checks
            raise RigImportError(path, f"USD cannot read the stage: {tf_reason(e)}") from None


def _load_usd(path: str, scale: float | None, skeleton: str | None) -> tuple[Rig, list[Motion]]:
    stage = _open_stage(path)
    skel = _find_skeleton(stage, path, skeleton)
    skel_path = str(skel.GetPath())

    tokens = [str(t) for t in (skel.GetJointsAttr().Get() or [])]
    if not tokens:
        raise RigImportError(path, "Skeleton has no joints", where=skel_path)
    check_joint_count(path, len(tokens), where=skel_path)
    order, parents = _topological_order(tokens, path, skel_path)
    check_hierarchy(path, parents, where=skel_path)
    tokens = [tokens[i] for i in order]

    rest_local = _rest_local_matrices(skel, path, skel_path)[order]
    skel_world = _skeleton_world(skel, Usd.TimeCode.EarliestTime())
    if not (np.all(np.isfinite(rest_local)) and np.all(np.isfinite(skel_world))):
        raise RigImportError(path, "non-finite (NaN or inf) rest transforms", where=skel_path)
    check_values(path, rest_local, "rest transform entry", skel_path)
    check_values(path, skel_world, "Skeleton transform entry", skel_path)
    rest_t, rest_q = locals_from_world(world_matrices(rest_local[None], parents, skel_world[None], path, skel_path), parents)

    tcps = float(stage.GetTimeCodesPerSecond())
    # Every time code becomes at least one frame, so the time-code rate is a frame-rate bound.
    if not LIMITS.min_fps <= tcps <= LIMITS.max_fps:
        raise RigImportError(path, f"timeCodesPerSecond {tcps:.6g} is outside {LIMITS.min_fps:g} to {LIMITS.max_fps:g}")
    animations = _animations(stage, skel, tokens)
    motions, starts = [], []
    for anim in animations:
        motion, start = _read_motion(anim, skel, tokens, parents, rest_local, tcps, path)
        motions.append(motion)
        starts.append(start if start is not None else float(stage.GetStartTimeCode()))

    meters_per_unit = float(UsdGeom.GetStageMetersPerUnit(stage))
    up_axis = str(UsdGeom.GetStageUpAxis(stage))
    used_scale = check_scale(path, meters_per_unit, "metersPerUnit") if scale is None else check_scale(path, scale)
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
    rig, motions = change_basis(rig, motions, basis, used_scale)
    check_import(rig, motions)
    _check_used_layers(stage, path)  # again: value clips open while their samples are read
    return rig, motions


def _open_stage(path: str) -> Usd.Stage:
    """The stage at `path`, or RigImportError (pxr reports unreadable files as Tf errors)."""
    if not os.path.isfile(path):
        raise RigImportError(path, "file not found")
    try:
        layers = _composed_layers(path)  # held open, so that the stage reuses them
        stage = Usd.Stage.Open(path)
    except Tf.ErrorException as e:
        # The parser's "FILE:31:9: ..." would name the file twice.
        raise RigImportError(path, f"not a readable USD stage: {tf_reason(e).replace(path + ':', 'line ')}") from None
    del layers
    if stage is None:
        raise RigImportError(path, "not a readable USD stage")
    _check_used_layers(stage, path)
    return stage


def _inside(path: str, layer_path: str, what: str) -> None:
    """RigImportError unless the file of `layer_path` (the package of a package-relative
    "x.usdz[inner.usdc]") is in the folder of the stage file `path` (`referenced_file`)."""
    if Ar.IsPackageRelativePath(layer_path):
        layer_path = Ar.SplitPackageRelativePathOuter(layer_path)[0]
    referenced_file(path, layer_path, what)


def _composed_layers(path: str) -> list[Sdf.Layer]:
    """The stage's root layer and every layer it composes through sublayers, references and
    payloads (theirs too), each checked to be in the stage file's folder before it is opened,
    where pxr would open "../../secret.usda" or /dev/zero itself. Layers that do not resolve or
    open are left to `Usd.Stage.Open`, which reports them as it composes."""
    resolver = Ar.GetResolver()
    root = Sdf.Layer.FindOrOpen(path)
    if root is None:
        return []
    layers, todo, seen = [root], [root], {root.identifier}
    while todo:
        layer = todo.pop()
        for asset in layer.GetCompositionAssetDependencies():
            resolved = str(resolver.Resolve(layer.ComputeAbsolutePath(asset)))
            if not resolved or resolved in seen:
                continue
            seen.add(resolved)
            _inside(path, resolved, f"layer {short(asset, 60)} of {os.path.basename(layer.realPath) or layer.identifier}")
            try:
                found = Sdf.Layer.FindOrOpen(resolved)
            except Tf.ErrorException:
                continue
            if found is not None:
                layers.append(found)
                todo.append(found)
    return layers


def _check_used_layers(stage: Usd.Stage, path: str) -> None:
    """RigImportError naming the first layer the stage uses (value clips included) outside the
    stage file's folder: composition arcs `_composed_layers` cannot see (an asset path made by
    an expression, a clip) still do not read what lies outside."""
    for layer in stage.GetUsedLayers(includeClipLayers=True):
        if not layer.anonymous and layer.realPath:
            _inside(path, layer.realPath, f"layer {short(layer.identifier, 60)}")


def tf_reason(e: Tf.ErrorException) -> str:
    """The first message of a Tf error, without pxr's function and source location that lead
    each one (a parse error lists dozens)."""
    try:
        text = str(e)
    except UnicodeDecodeError:  # the parser quoted the file's bytes, and they are not text
        return "a binary or damaged file (USD's error quotes bytes that are not UTF-8)"
    first = re.search(r" in file \S+ : '(.*?)'\s*(?=\n\s*Error in |$)", text, re.DOTALL)
    text = re.sub(r"pxrInternal_v\w+?__pxrReserved__(::)?", "", first.group(1) if first else text)
    return " ".join(text.split())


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
        raise RigImportError(path, f"Skeleton has {len(roots)} root joints {name_list(roots)}; one is needed", where=skel_path)
    try:
        return topological_order(usd_parents)
    except ValueError as e:
        raise RigImportError(path, str(e), where=skel_path) from None


def _joint_names(tokens: list[str]) -> tuple[str, ...]:
    """Leaf path components, or the full token where leaves collide."""
    leaves = [t.rsplit("/", 1)[-1] for t in tokens]
    return tuple(leaf if leaves.count(leaf) == 1 else tok for leaf, tok in zip(leaves, tokens))


def _matrices(value, n: int) -> np.ndarray | None:
    """[n, 4, 4] float64 from an attribute value, None unless it is n 4x4 matrices (a missing or
    mistyped attribute)."""
    try:
        m = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        return None
    return m if m.shape == (n, 4, 4) else None


def _rest_local_matrices(skel: UsdSkel.Skeleton, path: str, skel_path: str) -> np.ndarray:
    """[J, 4, 4] parent-local rest matrices in the file's joint order (row-vector).

    From `restTransforms`, else derived from the skeleton-space `bindTransforms`.
    """
    tokens = skel.GetJointsAttr().Get()
    n = len(tokens)
    rest = _matrices(skel.GetRestTransformsAttr().Get(), n)
    if rest is not None:
        return rest
    bind = _matrices(skel.GetBindTransformsAttr().Get(), n)
    if bind is None:
        raise RigImportError(path, f"Skeleton has neither restTransforms nor bindTransforms for its {n} joints", where=skel_path)
    check_values(path, bind, "bindTransforms entry", skel_path)
    parents = UsdSkel.Topology(tokens).GetParentIndices()
    # Row vectors: bind_j = local_j * bind_parent, so local_j = bind_j * inverse(bind_parent).
    try:
        return np.stack([bind[j] if p < 0 else bind[j] @ np.linalg.inv(bind[p]) for j, p in enumerate(parents)])
    except np.linalg.LinAlgError:
        raise RigImportError(path, "bindTransforms has a singular matrix: no rest pose can be derived from it", where=skel_path) from None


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


def _frame_times(samples: list[float], tcps: float, num_joints: int, path: str, where: str) -> tuple[list[Usd.TimeCode], float]:
    """(time codes to evaluate, frames per time code) for an animation's time samples.

    One frame per time code over the sampled span (denser if the samples are denser);
    USD interpolates between keys, so sparse keyframes become what a viewer plays. An
    animation without time samples is one static frame. The frame rate (`tcps` x frames per
    code) and count are checked against `LIMITS` before a single time code is made.
    """
    if not samples:
        return [Usd.TimeCode.EarliestTime()], 1.0
    samples = sorted(check_values(path, samples, "time code", where).tolist())
    gaps = np.diff(samples)
    min_gap = float(gaps.min()) if len(gaps) else 1.0
    per_code = 1.0 if min_gap >= 1.0 - 1e-6 else 1.0 / min_gap
    check_fps(path, tcps * per_code, where=f"{where}, samples {min_gap:.3g} time codes apart")
    per_code = float(round(per_code))
    n = math.floor((samples[-1] - samples[0]) * per_code + 1e-6) + 1
    check_frames(path, n, num_joints, where=f"{where}, time codes {samples[0]:g} to {samples[-1]:g}")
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
    times, per_code = _frame_times(list(query.GetJointTransformTimeSamples()), tcps, len(tokens), path, anim_path)

    tr = np.empty((len(times), len(tokens), 3))
    rot = np.empty((len(times), len(tokens), 4))
    for start in range(0, len(times), _CHUNK):
        chunk = times[start : start + _CHUNK]
        local = np.broadcast_to(rest_local, (len(chunk),) + rest_local.shape).copy()
        worlds = np.empty((len(chunk), 4, 4))
        for f, time in enumerate(chunk):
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
            check_values(path, m, "joint transform entry", f"{anim_path}, time code {time.GetValue()}")
            check_values(path, worlds[f], "Skeleton transform entry", f"{anim_path}, time code {time.GetValue()}")
            local[f, targets[targets >= 0]] = m[targets >= 0]
        part = slice(start, start + len(chunk))
        tr[part], rot[part] = locals_from_world(world_matrices(local, parents, worlds, path, anim_path), parents)
    start = None if times[0].IsEarliestTime() else float(times[0].GetValue())
    try:
        motion = Motion(name=anim.GetPrim().GetName(), fps=tcps * per_code, translations=tr, rotations=rot, cyclic=False, source=path)
    except RigImportError as e:
        raise RigImportError(path, e.problem, where=f"{anim_path}, {e.where}" if e.where else anim_path) from None
    return motion, start


# --- writer ------------------------------------------------------------------------------

WRITE_SUFFIXES = formats.WRITE_SUFFIXES["usd"]


def read_skinned_meshes(rig: Rig) -> list[SkinnedMesh]:
    """The meshes bound to the Skeleton `rig` was read from (`loaders.load_skinned_meshes`), one
    `SkinnedMesh` per UsdGeom Mesh: polygons fanned into triangles, UsdSkel's joint influences
    (a rigid binding spread to every point), `primvars:st` and the UsdUVTexture feeding a
    UsdPreviewSurface's diffuseColor (a texture file inside the stage's folder or package), else
    displayColor. Points are read at the stage's earliest time, at the bind pose (`geomBindTransform`)."""
    path = rig.source
    with naming(path):
        stage = _open_stage(path)
        skel = UsdSkel.Skeleton(stage.GetPrimAtPath(rig.source_info["skeleton_path"]))
        if not skel:
            raise RigImportError(path, "the Skeleton the rig was read from is gone", where=rig.source_info["skeleton_path"])
        tokens = [str(t) for t in skel.GetJointsAttr().Get() or []]
        where = str(skel.GetPath())
        bind = _matrices(skel.GetBindTransformsAttr().Get(), len(tokens))
        if bind is None:  # bound at the rest pose
            rest = _rest_local_matrices(skel, path, where)
            parents = UsdSkel.Topology(tokens).GetParentIndices()
            bind = np.empty_like(rest)
            for j in _topological_order(tokens, path, where)[0]:  # row vectors: local @ parent's
                bind[j] = rest[j] if parents[j] < 0 else rest[j] @ bind[parents[j]]
        skel_world = _skeleton_world(skel, Usd.TimeCode.EarliestTime())
        check_values(path, bind, "bindTransforms entry", where)
        basis = quat.Y_UP_TO_Z_UP if rig.source_info["up_axis"] == "Y" else quat.IDENTITY
        scale = rig.source_info["scale"]
        rig_joint = {t: j for j, t in enumerate(rig.source_info["joint_tokens"])}
        world = np.swapaxes(bind @ skel_world, -1, -2)  # column-vector, as bind_poses takes them
        positions, rotations = bind_poses(world, basis, scale)
        skel_index = {t: k for k, t in enumerate(tokens)}
        root = UsdSkel.Root.Find(skel.GetPrim())
        if not root:
            return []
        cache = UsdSkel.Cache()
        cache.Populate(root, Usd.TraverseInstanceProxies())
        out = []
        for binding in cache.ComputeSkelBindings(root, Usd.TraverseInstanceProxies()):
            if binding.GetSkeleton().GetPath() != skel.GetPath():
                continue
            for query in binding.GetSkinningTargets():
                prim = query.GetPrim()
                if prim.IsA(UsdGeom.Mesh):
                    out.append(_skinned_mesh(prim, query, tokens, skel_index, rig_joint, skel_world, basis, scale, positions, rotations, path))
        _check_used_layers(stage, path)
        return out


def _skinned_mesh(prim, query, tokens, skel_index, rig_joint, skel_world, basis, scale, positions, rotations, path) -> SkinnedMesh:
    where = str(prim.GetPath())
    mesh = UsdGeom.Mesh(prim)
    time = Usd.TimeCode.EarliestTime()
    points = np.asarray(mesh.GetPointsAttr().Get(time) or [], np.float64).reshape(-1, 3)
    if not len(points):
        raise RigImportError(path, "a skinned mesh has no points", where=where)
    check_values(path, points, "point coordinate", where)
    geom_bind = np.asarray(query.GetGeomBindTransform(time), np.float64)
    homogeneous = np.concatenate([points, np.ones((len(points), 1))], axis=1) @ geom_bind @ skel_world  # row vectors
    vertices = scale * quat.rotate(basis, homogeneous[:, :3])
    counts = np.asarray(mesh.GetFaceVertexCountsAttr().Get() or [], np.int64)
    corners = np.asarray(mesh.GetFaceVertexIndicesAttr().Get() or [], np.int64)
    if counts.sum() != len(corners) or np.any(counts < 0):
        raise RigImportError(path, f"faceVertexCounts add up to {int(counts.sum())}, faceVertexIndices has {len(corners)}", where=where)
    fans = _fans(counts)  # [F, 3] positions in `corners`
    if mesh.GetOrientationAttr().Get() == UsdGeom.Tokens.leftHanded:
        fans = fans[:, ::-1]
    # Joint influences per point, in the Skeleton's order, then the rig's.
    indices, weights = query.ComputeJointInfluences(time) or (None, None)
    if indices is None:
        raise RigImportError(path, "its joint influences do not read (jointIndices and jointWeights disagree?)", where=where)
    k = query.GetNumInfluencesPerComponent()
    indices, weights = np.asarray(indices, np.int64).reshape(-1, k), np.asarray(weights, np.float64).reshape(-1, k)
    if query.IsRigidlyDeformed():
        indices, weights = np.repeat(indices[:1], len(points), axis=0), np.repeat(weights[:1], len(points), axis=0)
    if len(indices) != len(points):
        raise RigImportError(path, f"{len(indices)} joint influences for {len(points)} points", where=where)
    order = query.GetJointOrder()
    local = [str(t) for t in order] if order else tokens
    to_rig = np.array([rig_joint.get(t, 0) for t in local], np.int64)  # a joint the Skeleton lacks: the root
    # Texture coordinates: per point, or per face corner (the points are split per corner then).
    st, per_corner = _texcoords(prim, len(points), len(corners), path, where)
    texture = _diffuse_texture(prim, path, where)
    if per_corner and texture is not None:
        keep = corners
        faces = fans
    else:
        keep = np.arange(len(points))
        faces = corners[fans] if len(fans) else np.zeros((0, 3), np.int64)
    bone_vertices, bone_weights, bones = skin_weights(path, indices[keep], weights[keep], to_rig, where)
    rig_tokens = list(rig_joint)
    own = np.array([skel_index[rig_tokens[b]] for b in bones], np.int64)  # each bone's bind pose
    rgba = np.ones(4)
    colour = UsdGeom.PrimvarsAPI(prim).GetPrimvar("displayColor")
    shown = np.asarray((colour.ComputeFlattened(time) if colour else None) or [], np.float64).reshape(-1, 3)
    if len(shown):
        rgba[:3] = np.clip(shown.mean(axis=0), 0.0, 1.0)
    return SkinnedMesh(
        name=prim.GetName(), vertices=vertices[keep], faces=triangles(path, faces, len(keep), where),
        texcoords=None if texture is None or st is None else st, texture=None if st is None else texture, rgba=rgba,
        bones=bones, bind_positions=positions[own], bind_rotations=rotations[own],
        bone_vertices=tuple(bone_vertices), bone_weights=tuple(bone_weights),
    )  # fmt: skip


def _fans(counts: np.ndarray) -> np.ndarray:
    """[F, 3] corner positions of every polygon fanned into triangles (first corner shared)."""
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    tris = [(s, s + i, s + i + 1) for s, c in zip(starts.tolist(), counts.tolist()) for i in range(1, c - 1)]
    return np.array(tris, np.int64).reshape(-1, 3)


def _texcoords(prim, num_points: int, num_corners: int, path: str, where: str) -> tuple[np.ndarray | None, bool]:
    """(primvars:st flattened, with v flipped to an image-top origin; whether it is per face
    corner), (None, False) without one or with an interpolation that is neither."""
    st = UsdGeom.PrimvarsAPI(prim).GetPrimvar("st")
    if not st:
        return None, False
    values = np.asarray(st.ComputeFlattened(Usd.TimeCode.EarliestTime()) or [], np.float64).reshape(-1, 2)
    interpolation = st.GetInterpolation()
    per_corner = interpolation == UsdGeom.Tokens.faceVarying
    expected = num_corners if per_corner else num_points
    if interpolation not in (UsdGeom.Tokens.vertex, UsdGeom.Tokens.varying, UsdGeom.Tokens.faceVarying) or len(values) != expected:
        return None, False
    check_values(path, values, "texture coordinate", where)
    return np.stack([values[:, 0], 1.0 - values[:, 1]], axis=1), per_corner


def _diffuse_texture(prim, path: str, where: str) -> np.ndarray | None:
    """The image a UsdUVTexture feeds into the bound UsdPreviewSurface's diffuseColor, read
    through USD's asset resolver from the stage's folder or package only; None without one."""
    material, _ = UsdShade.MaterialBindingAPI(prim).ComputeBoundMaterial()
    if not material:
        return None
    for shader_prim in Usd.PrimRange(material.GetPrim()):
        shader = UsdShade.Shader(shader_prim)
        if not shader or shader.GetIdAttr().Get() != "UsdUVTexture":
            continue
        asset = shader.GetInput("file").Get() if shader.GetInput("file") else None
        resolved = asset.resolvedPath if asset is not None else ""
        if not resolved:
            continue
        _inside(path, resolved, f"texture {short(asset.path, 60)}")
        handle = Ar.GetResolver().OpenAsset(Ar.ResolvedPath(resolved))
        if handle is None:
            raise RigImportError(path, f"texture {short(asset.path, 60)} does not open", where=where)
        if handle.GetSize() > LIMITS.max_file_bytes:
            raise RigImportError(path, f"texture {short(asset.path, 60)} is over {LIMITS.max_file_bytes // 2**20} MiB", where=where)
        return decode_texture(path, bytes(handle.GetBuffer()), f"{where}, texture {short(asset.path, 60)}")
    return None


def save_usd(
    rig: Rig,
    tracks: Mapping[str, Motion],
    path: str | os.PathLike,
    extra: Mapping[str, Mapping[str, np.ndarray]] | None = None,
) -> None:
    """Write clips of `rig` as one self-contained UsdSkel stage, one skeleton per track.

    Args:
      rig: the rig every track animates (Z-up metres, as the importers produce it).
      tracks: track name -> Motion, e.g. {"simulated": ..., "reference": ...}; the first is
        the primary track. Each Motion must hold full local transforms of all rig joints.
      path: .usda (text), .usdc or .usd (binary crate). .usdz is refused (ValueError): package
        a written .usdc with `UsdUtils.CreateNewUsdzPackage`.
      extra: optional track name -> {attribute name -> [T] per-frame floats} (T = that
        track's frame count), written as time-sampled custom `float` attributes
        `physanim:<name>` on the track's SkelRoot, e.g. {"simulated": {"tracking_error": err}}
        gives `/<Rig>_simulated.physanim:tracking_error`, one sample per frame time code.

    Layout: per track, in order, a SkelRoot `/<rig.name>_<track>` (made a valid prim name)
    holding a Skeleton `Skeleton` and a SkelAnimation named after the motion, bound through
    `skel:animationSource`; the SkelRoot's `skel:skeleton` names the Skeleton. The primary
    SkelRoot is the stage's defaultPrim and comes first, so `load_usd` on the file reads it.
    The skeletons are not offset from each other: each sits where the source character does.

    Conventions: a rig imported from USD (`rig.source_format == "usd"`) is written back in
    its source's terms: the same joint tokens, the stage's metersPerUnit and upAxis, the
    skeleton prim's local-to-world (`source_info["skeleton_world"]`) as the Skeleton's
    `xformOp:transform`, and joint values in source units (`source_info["scale"]` metres
    per unit) and axes, so that it overlays the original character and `load_usd` gives the
    rig and motions back. Any other rig is written Z-up with metersPerUnit 1, joint tokens
    from the hierarchy ("Hips/Spine/...", names made valid identifiers and unique) and an
    identity Skeleton transform. Joint scales are 1 (a `Rig` has no scale; written once, as the
    attribute's default value, while translations and rotations are sampled per frame); restTransforms
    hold the rig's rest pose, bindTransforms its skeleton-space version.

    Time: timeCodesPerSecond (and framesPerSecond) is the primary track's fps; frame f of a
    track is at time code start + f * timeCodesPerSecond / fps, start being the source's
    `start_time_code` for a USD rig and 0 otherwise.

    The file is written to a temporary file beside `path` and renamed over it, so a failure
    leaves `path` as it was and no partial file. Raises ValueError for an empty `tracks`, a
    motion whose joint count is not the rig's, a bad suffix or `extra` entry; OSError when
    the file cannot be written.
    """
    path = os.fspath(path)
    suffix = os.path.splitext(path)[1].lower()
    if suffix == ".usdz":
        raise ValueError(f"{path}: save_usd does not write .usdz packages; write .usdc and package it with UsdUtils.CreateNewUsdzPackage")
    if suffix not in WRITE_SUFFIXES:
        raise ValueError(f"{path}: the USD output must end in {', '.join(WRITE_SUFFIXES)}, not {suffix or 'no suffix'!r}")
    stage = _build_stage(rig, tracks, extra or {}, path)
    _export_atomically(stage, path)


def _build_stage(rig: Rig, tracks: Mapping[str, Motion], extra: Mapping[str, Mapping[str, np.ndarray]], path: str) -> Usd.Stage:
    """The whole stage in memory (every check happens here, before a file is touched)."""
    if not tracks:
        raise ValueError(f"{path}: no tracks to write (tracks is empty)")
    for name, motion in tracks.items():
        if not isinstance(motion, Motion):
            raise TypeError(f"{path}: track {name!r} is a {type(motion).__name__}, not a Motion")
        if motion.translations.shape[1] != rig.num_joints:
            raise ValueError(f"{path}: track {name!r} has {motion.translations.shape[1]} joints, rig {rig.name!r} has {rig.num_joints}")
    unknown = [k for k in extra if k not in tracks]
    if unknown:
        raise ValueError(f"{path}: extra names tracks that are not written: {unknown}")

    conv = _write_conventions(rig)
    primary = next(iter(tracks.values()))
    tcps = float(primary.fps)

    stage = Usd.Stage.CreateInMemory()
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y if conv["up_axis"] == "Y" else UsdGeom.Tokens.z)
    UsdGeom.SetStageMetersPerUnit(stage, conv["meters_per_unit"])
    stage.SetTimeCodesPerSecond(tcps)
    stage.SetFramesPerSecond(tcps)
    start = conv["start"]
    stage.SetStartTimeCode(start)
    stage.SetEndTimeCode(max(start + (m.num_frames - 1) * tcps / m.fps for m in tracks.values()))

    rest_t, rest_q, bind = _to_skeleton_space(rig, rig.offsets[None], rig.rest_rotations[None], conv)
    rest_m = _row_matrices(rest_t[0], rest_q[0])
    tokens = Vt.TokenArray(conv["tokens"])
    used: set[str] = set()
    for i, (track, motion) in enumerate(tracks.items()):
        root_name = unique_name(_valid_name(f"{rig.name}_{track}"), used)
        root = UsdSkel.Root.Define(stage, f"/{root_name}")
        if i == 0:
            stage.SetDefaultPrim(root.GetPrim())
        skel = UsdSkel.Skeleton.Define(stage, root.GetPath().AppendChild("Skeleton"))
        skel.CreateJointsAttr(tokens)
        skel.CreateJointNamesAttr(Vt.TokenArray(list(rig.joint_names)))
        skel.CreateRestTransformsAttr(Vt.Matrix4dArray.FromNumpy(rest_m))
        skel.CreateBindTransformsAttr(Vt.Matrix4dArray.FromNumpy(bind[0]))
        if not np.array_equal(conv["skeleton_world"], np.eye(4)):
            UsdGeom.Xformable(skel.GetPrim()).AddTransformOp().Set(Gf.Matrix4d(conv["skeleton_world"].tolist()))
        anim_name = _valid_name(motion.name) if motion.name else "Animation"
        if anim_name == "Skeleton":
            anim_name = "Skeleton_animation"
        anim = UsdSkel.Animation.Define(stage, root.GetPath().AppendChild(anim_name))
        anim.CreateJointsAttr(tokens)
        UsdSkel.BindingAPI.Apply(skel.GetPrim()).CreateAnimationSourceRel().SetTargets([anim.GetPath()])
        UsdSkel.BindingAPI.Apply(root.GetPrim()).CreateSkeletonRel().SetTargets([skel.GetPath()])

        tr, rot, _ = _to_skeleton_space(rig, motion.translations, motion.rotations, conv)
        times = [start + f * tcps / motion.fps for f in range(motion.num_frames)]
        # Scales never change: one (default) value holds at every frame.
        anim.CreateScalesAttr().Set(Vt.Vec3hArray.FromNumpy(np.ones((rig.num_joints, 3), np.float16)))
        tr_attr, rot_attr = anim.CreateTranslationsAttr(), anim.CreateRotationsAttr()
        tr32 = tr.astype(np.float32)
        xyzw = rot[..., [1, 2, 3, 0]].astype(np.float32)  # numpy's view of a QuatfArray is (x, y, z, w)
        for f, time in enumerate(times):
            tr_attr.Set(Vt.Vec3fArray.FromNumpy(tr32[f]), time)
            rot_attr.Set(Vt.QuatfArray.FromNumpy(xyzw[f]), time)

        _write_extra(root.GetPrim(), extra.get(track, {}), times, track, path)
    return stage


def _write_extra(prim: Usd.Prim, values: Mapping[str, np.ndarray], times: list[float], track: str, path: str) -> None:
    """Time-sampled custom float attributes `physanim:<name>` on `prim`, one sample per frame."""
    written: set[str] = set()
    for name, arr in values.items():
        try:
            arr = np.asarray(arr, dtype=np.float64)
        except (TypeError, ValueError):
            raise ValueError(f"{path}: extra {track!r}/{name!r} is not an array of numbers") from None
        if arr.shape != (len(times),):
            raise ValueError(f"{path}: extra {track!r}/{name!r} must be [T] = [{len(times)}] (one float per frame), got shape {arr.shape}")
        attr_name = "physanim:" + _valid_name(str(name))
        if attr_name in written:
            raise ValueError(f"{path}: extra names {sorted(values)} collide as USD attribute {attr_name!r}")
        written.add(attr_name)
        attr = prim.CreateAttribute(attr_name, Sdf.ValueTypeNames.Float, custom=True)
        for time, v in zip(times, arr):
            attr.Set(float(v), time)


def _write_conventions(rig: Rig) -> dict:
    """Joint tokens, units, axes, skeleton transform and start time code to write `rig` in."""
    info = rig.source_info or {}
    if rig.source_format == "usd":
        tokens = [str(t) for t in info.get("joint_tokens", ())]
        if not _tokens_match(tokens, rig.parents):
            tokens = _hierarchy_tokens(rig)  # a rig edited since import: its tokens no longer fit
        up = str(info.get("up_axis", "Z")).upper()
        meters_per_unit = float(info.get("meters_per_unit", 1.0))
        return {
            "tokens": tokens,
            "up_axis": "Y" if up == "Y" else "Z",
            "meters_per_unit": meters_per_unit,
            "scale": float(info.get("scale", meters_per_unit)),
            "skeleton_world": np.asarray(info.get("skeleton_world", np.eye(4)), dtype=np.float64).reshape(4, 4),
            "start": float(info.get("start_time_code", 0.0)),
        }
    return {"tokens": _hierarchy_tokens(rig), "up_axis": "Z", "meters_per_unit": 1.0, "scale": 1.0, "skeleton_world": np.eye(4), "start": 0.0}


def _tokens_match(tokens: list[str], parents: np.ndarray) -> bool:
    """Whether USD joint `tokens` describe exactly the hierarchy `parents`."""
    if len(tokens) != len(parents) or len(set(tokens)) != len(tokens) or not all(Sdf.Path.IsValidPathString(t) for t in tokens):
        return False
    return np.array_equal(np.asarray(UsdSkel.Topology(tokens).GetParentIndices()), parents)


def _hierarchy_tokens(rig: Rig) -> list[str]:
    """"Hips/Spine/..." joint paths from the hierarchy, names made valid and unique identifiers."""
    used: set[str] = set()
    leaves = [unique_name(_valid_name(n), used) for n in rig.joint_names]
    tokens: list[str] = []
    for j, p in enumerate(rig.parents):
        tokens.append(leaves[j] if p < 0 else f"{tokens[p]}/{leaves[j]}")
    return tokens


def _valid_name(name: str) -> str:
    """A valid USD identifier (prim name, joint path element): other characters become "_",
    and a leading digit is kept behind a "_" ("2nd.bone" -> "_2nd_bone")."""
    return Tf.MakeValidIdentifier("_" + name if name[:1].isdigit() else name)


def _to_skeleton_space(rig: Rig, translations: np.ndarray, rotations: np.ndarray, conv: dict) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Z-up-metre local transforms [T, J] -> what a Skeleton under `conv` needs, inverting `load_usd`.

    Returns (local translations [T, J, 3] in stage units, local rotations [T, J, 4] (w, x, y, z),
    skeleton-space rigid matrices [T, J, 4, 4] row-vector). The importer folds the skeleton's
    local-to-world W into the root and changes basis and unit; here the rig's world frames go
    back to the stage's axes and unit, then into skeleton space (positions through W^-1,
    rotations the nearest rotation of R W^-1, exact when W is a rotation, translation and
    uniform scale), and are re-expressed parent-local.
    """
    basis = quat.Y_UP_TO_Z_UP if conv["up_axis"] == "Y" else quat.IDENTITY
    inv = quat.conj(basis)
    tr = quat.rotate(inv, translations) / conv["scale"]
    rot = quat.mul(quat.mul(inv, rotations), basis)
    pos, q_world = forward_kinematics(rig, rot, tr)
    w = conv["skeleton_world"]
    if not np.array_equal(w, np.eye(4)):
        w_inv = np.linalg.inv(w)
        pos = pos @ w_inv[:3, :3] + w_inv[3, :3]
        # Row-vector world linear part R^T; in skeleton space R^T W^-1, i.e. column-vector W^-T R.
        u, _, vt = np.linalg.svd(w_inv[:3, :3].T @ quat.to_matrix(q_world))
        flip = np.where(np.linalg.det(u @ vt) < 0, -1.0, 1.0)
        u[..., :, 2] *= flip[..., None]
        q_world = quat.from_matrix(u @ vt)
    local_t, local_q = pos.copy(), q_world.copy()
    child = rig.parents >= 0
    par = rig.parents[child]
    local_t[:, child] = quat.rotate(quat.conj(q_world[:, par]), pos[:, child] - pos[:, par])
    local_q[:, child] = quat.normalize(quat.mul(quat.conj(q_world[:, par]), q_world[:, child]))
    return local_t, local_q, _row_matrices(pos, q_world)


def _row_matrices(translations: np.ndarray, rotations: np.ndarray) -> np.ndarray:
    """[..., 4, 4] USD (row-vector) matrices of rigid transforms."""
    m = np.zeros(translations.shape[:-1] + (4, 4))
    m[..., :3, :3] = np.swapaxes(quat.to_matrix(rotations), -1, -2)
    m[..., 3, :3] = translations
    m[..., 3, 3] = 1.0
    return m


def _export_atomically(stage: Usd.Stage, path: str) -> None:
    """Export the stage's root layer to a temporary file beside `path` (same suffix, so USD
    picks the same format), then rename it over `path`; on any error remove it."""
    with atomic_path(path) as tmp:
        try:
            ok = stage.GetRootLayer().Export(tmp, comment="written by physanim_jax.rig.usd.save_usd")
        except Tf.ErrorException as e:
            raise OSError(f"{path}: USD could not write the stage: {one_line(e)}") from None
        if not ok:
            raise OSError(f"{path}: USD could not write the stage to {tmp}")
    # A stage already open on `path` in this process would keep showing the old content.
    layer = Sdf.Layer.Find(path)
    if layer:
        layer.Reload(force=True)
