"""FBX importer, through ufbx: a skeleton and its animation stacks -> `Rig` + `Motion`s.

What it reads, in FBX's own terms:
- Joints are the bones the skin deforms (every bone node when there is no skin), with the bones
  between them and up to their common ancestor. Other nodes above or between joints (Blender's
  armature Null, ufbx's scale helpers) fold into the joints below them, so world poses are what a
  viewer shows.
- A node's transform is ufbx's evaluation of it (`Node.evaluate_transform`): Lcl translation,
  rotation in its rotation order and scaling, with pre/post-rotation, pivots and offsets; the
  inherit modes become scale helper nodes (`InheritModeHandling.HELPER_NODES`), so composing
  parent to child is exact. Geometric transforms move only a node's own geometry, no joint.
- Scale is dropped as in `usd.py`: world positions stay what FBX computes, rotations are the
  nearest rotation of each world frame, local transforms are re-derived from those.
- UnitScaleFactor (ufbx `settings.unit_meters`) and the Up/Front/Coord axes are read; the
  result is Z-up metres.
- The rest pose is the bind pose's matrix for the joints it lists, else the node's own
  (unanimated) transform.
- Each animation stack that animates the skeleton is a clip named after the stack, sampled at
  the file's frame rate from the stack's start to its stop.
- Leaf bones that skin nothing (Blender's "_end" bones) and, without a skin, leaf bones that no
  clip moves (a still "HeadTop_End") become End Sites of their parent joint, as in BVH.
- Joint names lose their namespace ("mixamorig:Hips" -> "Hips") unless that makes two equal.
"""

from __future__ import annotations

import ctypes
import dataclasses
import gc
import math
import os
from typing import NamedTuple

import numpy as np
import ufbx

from physanim_jax.errors import one_line
from physanim_jax.geometry import quat
from physanim_jax.rig.skeleton import (
    Motion,
    Rig,
    RigImportError,
    change_basis,
    check_fps,
    check_frames,
    check_import,
    check_joint_count,
    check_scale,
    check_values,
    file_scale,
    locals_from_world,
    name_list,
    naming,
    short,
    topological_order,
    unique_name,
    world_matrices,
)

# Frames evaluated at once: bounds the [frames, nodes, 4, 4] matrices.
_CHUNK = 4096
# A leaf bone whose local transform varies less than this in every clip does not move (file
# units, radians): float32 keys of a still bone wobble by ~1e-7.
_STILL = 1e-5
_BINARY_MAGIC = b"Kaydara FBX Binary"
# Where ufbx's right-handed Z-up frame puts the file's right, up and front axes (front = right x up).
_Z_UP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])

# ufbx 0.0.5 caches one wrapper per element (node, cluster, stack, layer) per scene, and both the
# cache (list items) and the attributes that return an element (`node.parent`, `cluster.bone_node`:
# kept in a slot of their owner) hand it out without taking a reference; a wrapper is then freed
# while ufbx still points at it (the earlier segfault: a node read from a dropped `scene.nodes`).
# `_pin` takes that missing reference, once per list item read and once per such attribute read
# (each read once per owner). `_read` then frees the scene itself, which releases exactly those
# references (a surplus would keep the scene's ~17 MB alive for good, a missing one crashes), with
# no wrapper of ours left and the garbage collector off: ufbx 0.0.5 neither survives collecting
# its scene (it releases a name twice) nor a collection that walks a freed one.
_incref = ctypes.PYFUNCTYPE(None, ctypes.py_object)(("Py_IncRef", ctypes.pythonapi))


def _pin(element):
    """`element` (a ufbx element wrapper, or None) with the reference ufbx did not take."""
    if element is not None:
        _incref(element)
    return element


def _each(elements) -> list:
    """The items of a ufbx element list, each pinned."""
    return [_pin(e) for e in elements]


def load_fbx(path: str | os.PathLike, scale: float | None = None) -> tuple[Rig, list[Motion]]:
    """Read an FBX file's skeleton and animation stacks (binary or ASCII FBX).

    Args:
      path: the .fbx file.
      scale: metres per file unit. None: the file's UnitScaleFactor (0.01 for centimetres), unless
        the skeleton is then over ~7 m tall, where `skeleton.auto_scale` picks the unit that makes
        it human-sized (`source_info["scale_guessed"]`), as glTF does.

    Returns:
      (rig, motions) in Z-up metres: one Motion per animation stack that animates the skeleton,
      empty when there is none. Raises `RigImportError` naming the file.

    `rig.source_info` holds scale (the metres per unit used), unit_meters (the file's), up_axis
    ("Y", "Z"...), axes (right/up/front, e.g. "+X"), frames_per_second, node_names (each joint's
    name in the file), end_site_names (joint index -> the leaf bone it came from), skinned (the
    joints came from a skin), bind_pose (the rest pose came from one), stacks (per motion its
    name, start and stop in seconds), creator, and version (FBX's, e.g. 7400).
    """
    path = str(path)
    with naming(path):
        return _assemble(path, _read(path), scale)


class _Graph(NamedTuple):
    """The nodes to evaluate: the selected ones (joints, then leaf bone candidates) and their ancestors."""

    nodes: list  # ufbx nodes, parents first
    parents: np.ndarray  # [N] index into `nodes` of each node's parent, -1 for the scene root
    sel: np.ndarray  # [S] index into `nodes` of each selected node
    sel_parents: np.ndarray  # [S] index into `sel` of each one's nearest selected ancestor, -1 for none


class _Scene(NamedTuple):
    """What an FBX file holds, read out of ufbx (file units and axes)."""

    names: list[str]  # [S] node names of the joints, then of the leaf bone candidates
    parents: np.ndarray  # [S] index of each one's nearest selected ancestor (-1 for the root)
    keep: np.ndarray  # [S] which stay joints; the others (still leaf bones) become End Sites
    rest: tuple[np.ndarray, np.ndarray]  # rest local (translations [S, 3], rotations [S, 4])
    clips: list[tuple[np.ndarray, np.ndarray]]  # per stack, local (translations [T, S, 3], rotations [T, S, 4])
    basis: np.ndarray  # the rotation from the file's axes to Z-up
    info: dict  # source_info entries


def _read(path: str) -> _Scene:
    """What the rig needs out of the file; the ufbx scene is freed after it (see `_pin`)."""
    held = [_open_scene(path)]
    try:
        return _read_scene(path, held[0])
    except RigImportError as e:
        e.__traceback__ = e.__context__ = None  # their frames hold wrappers, which must go before the scene
        raise
    except BaseException:
        _incref(held.pop())  # a bug's traceback holds wrappers: the scene is kept for good
        raise
    finally:
        if held:
            gc_enabled = gc.isenabled()
            gc.disable()
            try:
                held.pop().free()
            finally:
                if gc_enabled:
                    gc.enable()


def _read_scene(path: str, scene: ufbx.Scene) -> _Scene:
    """`_read`'s reading, every ufbx wrapper it takes released when it returns."""
    nodes = _each(scene.nodes)
    parent_of = np.array([-1 if p is None else p.typed_id for p in (_pin(n.parent) for n in nodes)], np.int64)
    is_bone = np.array([n.attrib_type == ufbx.ElementType.BONE for n in nodes])
    clusters = _each(scene.skin_clusters)
    skinned = {b.typed_id for b in (_pin(c.bone_node) for c in clusters) if b is not None}
    joints = _skeleton(path, nodes, parent_of, is_bone, skinned)
    leaves = []
    if skinned:  # leaf bones below joints that skin nothing (Blender's "_end" bones): End Sites to be
        leaves = [int(n) for n in np.nonzero(is_bone)[0] if parent_of[n] in joints and n not in joints and n not in parent_of]
    graph = _graph(parent_of, nodes, joints + leaves)

    fps = float(scene.settings.frames_per_second)
    rest_world, from_bind = _rest_world(path, graph, _each(scene.poses))
    rest_t, rest_q = locals_from_world(rest_world[None, graph.sel], graph.sel_parents)
    stacks = [s for s in _each(scene.anim_stacks) if _animates(s, graph.nodes)]
    clips = [_sample(path, graph, s, fps) for s in stacks]
    keep = np.arange(len(graph.sel)) < len(joints)
    if not skinned:  # without a skin, a leaf joint is an End Site unless a clip moves it
        keep = _moving(graph.sel_parents, clips)
    return _Scene(
        names=[graph.nodes[i].name for i in graph.sel],
        parents=graph.sel_parents,
        keep=keep,
        rest=(rest_t[0], rest_q[0]),
        clips=clips,
        basis=_basis(path, scene.settings.axes),
        info=_info(scene, stacks, bool(skinned), from_bind),
    )


def _info(scene: ufbx.Scene, stacks: list, skinned: bool, bind_pose: bool) -> dict:
    """The source_info entries that come from the scene (see `load_fbx`)."""
    settings, axes = scene.settings, scene.settings.axes
    return {
        "unit_meters": float(settings.unit_meters),
        "up_axis": _axis_name(axes.up)[1:],
        "axes": {k: _axis_name(getattr(axes, k)) for k in ("right", "up", "front")},
        "frames_per_second": float(settings.frames_per_second),
        "skinned": skinned,
        "bind_pose": bind_pose,
        "stacks": [{"name": s.name, "start": float(s.time_begin), "stop": float(s.time_end)} for s in stacks],
        "creator": scene.metadata.creator,
        "version": int(scene.metadata.version),
    }


def _assemble(path: str, scene: _Scene, scale: float | None) -> tuple[Rig, list[Motion]]:
    """The Rig and Motions of what `_read` found, in Z-up metres."""
    keep = scene.keep
    index = np.cumsum(keep) - 1
    parents = np.array([-1 if p < 0 else index[p] for p in scene.parents[keep]], np.int64)
    rest_t, rest_q = scene.rest
    end_sites, end_names = {}, {}
    for k in np.nonzero(~keep)[0]:
        j = int(index[scene.parents[k]])
        # A joint with several end bones keeps the farthest, as BVH's End Sites: it sizes the leaf body.
        if j not in end_sites or np.linalg.norm(rest_t[k]) > np.linalg.norm(end_sites[j]):
            end_sites[j], end_names[j] = rest_t[k], scene.names[k]
    names = [n for n, k in zip(scene.names, keep) if k]
    unit = check_scale(path, scene.info["unit_meters"], "the file's unit (UnitScaleFactor / 100)")
    rig = Rig(
        name=os.path.splitext(os.path.basename(path))[0],
        joint_names=_bare_names(names),
        parents=parents,
        offsets=rest_t[keep],
        rest_rotations=rest_q[keep],
        end_sites=end_sites,
        source=path,
        source_format="fbx",
        source_info={**scene.info, "node_names": names, "end_site_names": end_names},
    )
    used_scale, guessed = file_scale(path, unit, rig.rest_pose()[0], scale)
    rig = dataclasses.replace(rig, source_info={**rig.source_info, "scale": used_scale, "scale_guessed": guessed})
    fps = scene.info["frames_per_second"]
    motions = [
        Motion(name=stack["name"], fps=fps, translations=t[:, keep], rotations=q[:, keep], source=path)
        for stack, (t, q) in zip(scene.info["stacks"], scene.clips)
    ]
    rig, motions = change_basis(rig, motions, scene.basis, used_scale)
    check_import(rig, motions)
    return rig, motions


def _open_scene(path: str) -> ufbx.Scene:
    """The scene at `path` without geometry, or RigImportError with ufbx's reason."""
    if not os.path.isfile(path):
        raise RigImportError(path, "file not found")
    try:
        return ufbx.load_file(
            path,
            ignore_geometry=True,
            # No media: neither what the file embeds nor the files it names (textures, videos,
            # geometry caches by "RelativeFilename"), which may lie anywhere; only the file is read.
            ignore_embedded=True,
            load_external_files=False,
            file_format=ufbx.FileFormat.FBX,
            inherit_mode_handling=ufbx.InheritModeHandling.HELPER_NODES,
        )
    except (ufbx.UfbxError, RuntimeError) as e:  # RuntimeError: what ufbx's panics raise
        reason = one_line(e) or type(e).__name__
        head = _head(path)
        if head.startswith(_BINARY_MAGIC):
            raise RigImportError(path, f"truncated or damaged binary FBX file (ufbx: {reason})") from None
        raise RigImportError(path, f"not a readable FBX file (ufbx: {reason}); it starts with {short(head)}") from None


def _head(path: str) -> bytes:
    """The file's first bytes, to tell a damaged FBX from something else (b"" if unreadable)."""
    try:
        with open(path, "rb") as f:
            return f.read(24)
    except OSError:
        return b""


def _ancestry(parent_of: np.ndarray, n: int) -> list[int]:
    """Node n and its ancestors, the scene root first."""
    chain = []
    while n >= 0:
        chain.append(int(n))
        n = parent_of[n]
    return chain[::-1]


def _nearest(parent_of: np.ndarray, n: int, among) -> int:
    """The nearest ancestor of node n (itself excluded) that is in `among`, -1 for none."""
    n = parent_of[n]
    while n >= 0 and n not in among:
        n = parent_of[n]
    return int(n)


def _skeleton(path: str, nodes: list, parent_of: np.ndarray, is_bone: np.ndarray, skinned: set[int]) -> list[int]:
    """The joints' node indices, depth first from the root (children in file order).

    The skin's bones (every bone node without a skin), and the bones on the paths from their
    deepest common ancestor down to them: unskinned bones between skinned ones stay joints.
    """
    members = sorted(skinned) if skinned else [int(n) for n in np.nonzero(is_bone)[0]]
    if not members:
        raise RigImportError(path, "no skeleton: the file has no skin and no bone (LimbNode) nodes")
    check_joint_count(path, len(members))
    paths = [_ancestry(parent_of, m) for m in members]
    common = 0  # paths[i][common - 1] is then the deepest common ancestor (or the one member)
    while all(len(p) > common for p in paths) and len({p[common] for p in paths}) == 1:
        common += 1
    joints = set(members) | {n for p in paths for n in p[common - 1 :] if is_bone[n]}
    check_joint_count(path, len(joints))
    up = {j: _nearest(parent_of, j, joints) for j in joints}
    tops = sorted(j for j in joints if up[j] < 0)
    if len(tops) > 1:
        top_names = name_list([nodes[t].name for t in tops])
        raise RigImportError(path, f"{len(tops)} separate skeletons, whose top bones are {top_names}; one is needed")
    order, stack = [], tops
    while stack:
        j = stack.pop()
        order.append(j)
        stack.extend(sorted((c for c in joints if up[c] == j), reverse=True))
    return order


def _graph(parent_of: np.ndarray, nodes: list, sel: list[int]) -> _Graph:
    """The `_Graph` of the selected node indices `sel` (parents before children)."""
    wanted = sorted({a for n in sel for a in _ancestry(parent_of, n)})
    where = {n: i for i, n in enumerate(wanted)}
    order, parents = topological_order(np.array([where.get(parent_of[n], -1) for n in wanted]))
    ids = [wanted[i] for i in order]
    at = {n: i for i, n in enumerate(ids)}
    slot = {n: i for i, n in enumerate(sel)}
    sel_parents = np.array([slot.get(_nearest(parent_of, n, slot), -1) for n in sel], np.int64)
    return _Graph([nodes[n] for n in ids], parents, np.array([at[n] for n in sel], np.int64), sel_parents)


def _row_matrix(m) -> np.ndarray:
    """A ufbx affine Matrix (columns c0..c3) as a 4x4 row-vector matrix (`usd.py`'s convention)."""
    out = np.zeros((4, 4))
    out[:, :3] = np.asarray(m, dtype=np.float64)
    out[3, 3] = 1.0
    return out


def _row_matrices(trs: np.ndarray) -> np.ndarray:
    """[..., 4, 4] row-vector matrices of ufbx transforms [..., 10]: translation, rotation (x, y, z, w), scale."""
    m = np.zeros(trs.shape[:-1] + (4, 4))
    # Row i is the image of axis i: scale_i times column i of the rotation.
    m[..., :3, :3] = np.swapaxes(quat.to_matrix(trs[..., [6, 3, 4, 5]]), -1, -2) * trs[..., 7:, None]
    m[..., 3, :3] = trs[..., :3]
    m[..., 3, 3] = 1.0
    return m


def _rest_world(path: str, graph: _Graph, poses: list) -> tuple[np.ndarray, bool]:
    """([N, 4, 4] rest node-to-world row matrices, whether a bind pose gave any selected node's)."""
    bind = {}
    for pose in poses:
        if pose.is_bind_pose:
            for bone in list(pose.bone_poses):
                node = _pin(bone.bone_node)
                if node is not None:
                    bind.setdefault(node.typed_id, _row_matrix(bone.bone_to_world))
    world = np.empty((len(graph.nodes), 4, 4))
    for i, (node, p) in enumerate(zip(graph.nodes, graph.parents)):
        own = bind.get(node.typed_id)
        world[i] = own if own is not None else _row_matrix(node.node_to_parent) @ (world[p] if p >= 0 else np.eye(4))
    from_bind = any(graph.nodes[i].typed_id in bind for i in graph.sel)
    return check_values(path, world, "rest matrix entry"), from_bind


def _animates(stack, nodes: list) -> bool:
    """Whether any layer of the animation stack animates one of `nodes`."""
    return any(len(layer.find_anim_props(n)) for layer in _each(stack.layers) for n in nodes)


def _sample(path: str, graph: _Graph, stack, fps: float) -> tuple[np.ndarray, np.ndarray]:
    """Local (translations [T, S, 3], rotations [T, S, 4]) of the selected nodes over a stack,
    one frame per 1/fps from its start to its stop (file units and axes)."""
    where = f"animation stack {short(stack.name)}"
    check_fps(path, fps, where)
    t0, t1 = check_values(path, [stack.time_begin, stack.time_end], "time (s)", where)
    n = math.floor(max(t1 - t0, 0.0) * fps + 1e-6) + 1
    check_frames(path, n, len(graph.sel), where)
    anim = stack.anim
    tr, rot = np.empty((n, len(graph.sel), 3)), np.empty((n, len(graph.sel), 4))
    for start in range(0, n, _CHUNK):
        frames = range(start, min(n, start + _CHUNK))
        trs = np.array([[_values(node.evaluate_transform(anim, t0 + f / fps)) for node in graph.nodes] for f in frames])
        bad = ~np.isfinite(trs).all(axis=-1)
        if bad.any():
            f, i = np.argwhere(bad)[0]
            node = short(graph.nodes[i].name)
            raise RigImportError(path, f"non-finite (NaN or inf) transform of node {node}", where=f"{where}, frame {start + f}")
        check_values(path, trs, "transform value", where)
        world = world_matrices(_row_matrices(trs), graph.parents, np.eye(4), path, where)
        part = slice(frames.start, frames.stop)
        tr[part], rot[part] = locals_from_world(world[:, graph.sel], graph.sel_parents)
    return tr, rot


def _values(transform) -> tuple[float, ...]:
    """A ufbx Transform as 10 numbers: translation, rotation (x, y, z, w), scale."""
    return (*transform.translation, *transform.rotation, *transform.scale)


def _moving(parents: np.ndarray, clips: list[tuple[np.ndarray, np.ndarray]]) -> np.ndarray:
    """[S] False for the leaves of `parents` (not the root) that no clip moves, True for the rest."""
    keep = np.ones(len(parents), bool)
    for k in range(1, len(parents)):
        if k in parents:
            continue
        still = True
        for t, q in clips:
            size = 1.0 + np.abs(t[:, k]).max()
            still &= np.ptp(t[:, k], axis=0).max() <= _STILL * size
            still &= quat.angle(quat.mul(quat.conj(q[:1, k]), q[:, k])).max() <= _STILL
        keep[k] = not still
    return keep


_AXIS_NAMES = ("+X", "-X", "+Y", "-Y", "+Z", "-Z")


def _axis_name(axis) -> str:
    """"+X", "-Y"... of a ufbx CoordinateAxis ("?" for UNKNOWN)."""
    return _AXIS_NAMES[axis] if 0 <= axis < 6 else "?"


def _basis(path: str, axes) -> np.ndarray:
    """The rotation quaternion from the file's axes to Z-up (right -> +X, up -> +Z, front -> -Y)."""
    names = [_axis_name(getattr(axes, k)) for k in ("right", "up", "front")]
    src = np.array([_axis_vector(a) for a in names])
    if np.linalg.det(src) < 0.5:
        axes_text = f"right {names[0]}, up {names[1]}, front {names[2]}"
        raise RigImportError(path, f"axes {axes_text} are not a right-handed frame; only those can be read")
    return quat.from_matrix(_Z_UP.T @ src)


def _axis_vector(name: str) -> np.ndarray:
    """The unit vector of "+X", "-Y"... (zero for "?")."""
    v = np.zeros(3)
    if name != "?":
        v["XYZ".index(name[1])] = 1.0 if name[0] == "+" else -1.0
    return v


def _bare_names(names: list[str]) -> tuple[str, ...]:
    """Names without their FBX namespace ("mixamorig:Hips" -> "Hips"), whole where two would be
    equal; an unnamed bone is "bone_<i>", and names still equal get a "_<k>" suffix."""
    bare = [n.rsplit(":", 1)[-1] for n in names]
    chosen = [b if bare.count(b) == 1 else n for b, n in zip(bare, names)]
    used: set[str] = set()
    return tuple(unique_name(c or f"bone_{i}", used) for i, c in enumerate(chosen))
