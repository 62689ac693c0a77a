"""glTF 2.0 importer: a skin's joints and the file's animations -> `Rig` + `Motion`s; and
`save_gltf`, the writer back (the source file plus one animation per track, or a skeleton).

What it reads, in glTF's own conventions:
- `.glb` (binary container) and `.gltf` (JSON whose buffers are data URIs or files beside it).
  The container, JSON and accessors are read here, not by pygltflib: its dataclass decoding took
  0.66 s of the 0.9 s the CMU walk loads in (1.5 ms per glTF object), and its re-serialisation
  changes values the writer must keep (buffer names dropped, integer bounds made floats).
- Matrices are column-vector (`parent_world @ local`), stored column-major; quaternions are
  (x, y, z, w); the world is Y-up and the unit is the metre.
- The skeleton is the joint tree of the first skin (of the one with the most joints when there
  are several); without a skin (Blender's armature exported without a mesh), the hierarchy of
  the animated nodes (`_animated_skeleton`). Each joint's rest pose is its node's TRS (or
  `matrix`), as the Khronos viewer shows it; inverseBindMatrices only bind the mesh and are not
  read.
- Buffers and images in files are read only from the glTF's own folder or below
  (`skeleton.referenced_file`): a file is untrusted, and what it references ends in `save_gltf`'s
  output.
- The nodes above the skeleton root (e.g. Blender's armature object) are folded into the root
  joint, so the world pose is what a glTF viewer shows.

Node scales are not representable in a `Rig`. As in `physanim_jax.rig.usd`, they are applied
while composing world transforms and then dropped: world joint positions stay exact, rotations
are the nearest rotation (polar decomposition) of each world frame.
"""

from __future__ import annotations

import base64
import binascii
import dataclasses
import json
import math
import os
import struct
import urllib.parse
from collections.abc import Mapping, Sequence
from typing import Any, NamedTuple

import numpy as np

from physanim_jax.geometry import quat
from physanim_jax.io import atomic_open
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
    check_values,
    checked_motion,
    file_scale,
    forward_kinematics,
    locals_from_world,
    naming,
    parse_json,
    read_referenced,
    referenced_file,
    short,
    topological_order,
    unique_name,
)

_GLB_MAGIC = b"glTF"
_CHUNK_JSON = 0x4E4F534A
_CHUNK_BIN = 0x004E4942
# Component types: numpy dtype and, for normalized integers, the divisor (glTF 2.0, 3.11).
_COMPONENTS = {
    5120: ("<i1", 127.0),
    5121: ("<u1", 255.0),
    5122: ("<i2", 32767.0),
    5123: ("<u2", 65535.0),
    5125: ("<u4", None),
    5126: ("<f4", None),
}
_WIDTH = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT2": 4, "MAT3": 9, "MAT4": 16}
_PATHS = {"translation": 3, "rotation": 4, "scale": 3}
_INTERPOLATIONS = ("LINEAR", "STEP", "CUBICSPLINE")
# The top-level arrays read here; each must hold objects.
_ARRAYS = ("nodes", "skins", "animations", "accessors", "bufferViews", "buffers", "images")
# Extensions that change how buffers are read: without them the animation bytes are garbage.
_UNREADABLE = ("EXT_meshopt_compression", "KHR_meshopt_compression")
# Frames composed at once when reading a clip: bounds the [frames, nodes, 4, 4] matrices.
_CHUNK = 4096
# Sparse keys (hand-set curves) are sampled at least this densely, so they keep their shape.
_MIN_SAMPLE_FPS = 24.0
_DATA_URI = "data:application/octet-stream;base64,"


class _File(NamedTuple):
    """A glTF file in memory: its JSON (every top-level array checked to hold objects), every
    buffer's bytes and, where asked for (`_read_file`), the bytes of images in files."""

    raw: dict
    buffers: list[bytes]
    images: dict[int, bytes]  # image index -> its file's bytes

    def get(self, key: str) -> list[dict]:
        """The top-level array `key` ("nodes", "accessors"...), [] when absent."""
        return self.raw.get(key, [])


# --- reading the file --------------------------------------------------------------------


def _read_file(path: str, images: bool = False) -> _File:
    """The .glb or .gltf at `path`, container, JSON, buffers and image references checked; with
    `images`, the bytes of the images in files too (what `save_gltf` embeds)."""
    try:
        with open(path, "rb") as f:
            data = f.read(LIMITS.max_file_bytes + 1)
    except OSError as e:
        raise RigImportError(path, f"cannot read file: {e.strerror or e}") from None
    if len(data) > LIMITS.max_file_bytes:
        raise RigImportError(path, f"file is over {LIMITS.max_file_bytes // 2**20} MiB; at most that much is read")
    if data[:4] == _GLB_MAGIC:
        text, blob = _split_glb(data, path)
    elif path.lower().endswith(".glb"):
        raise RigImportError(path, f"not a binary glTF: it starts with {data[:4]!r}, not b'glTF'")
    else:
        text, blob = _decode_json_text(data, path, "file"), None
    raw = _parse_json(text, path)
    return _File(raw, _buffers(raw, blob, path), _images(raw, path, images))


def _split_glb(data: bytes, path: str) -> tuple[str, bytes | None]:
    """(JSON text, BIN chunk or None) of a .glb, its header and chunk table checked."""
    if len(data) < 20:
        raise RigImportError(path, f"truncated .glb: {len(data)} bytes, less than a header and one chunk")
    version, length = struct.unpack_from("<II", data, 4)
    if version != 2:
        raise RigImportError(path, f"GLB container version {version}; only version 2 (glTF 2.0) is read")
    if length > len(data):
        raise RigImportError(path, f"truncated .glb: the header says {length:,} bytes, the file has {len(data):,}")
    chunks, offset = {}, 12
    while offset + 8 <= length:
        size, kind = struct.unpack_from("<II", data, offset)
        if offset + 8 + size > length:
            raise RigImportError(
                path, f"truncated .glb: a chunk of {size:,} bytes at byte {offset:,} runs past the end ({length:,})"
            )
        chunks.setdefault(kind, data[offset + 8 : offset + 8 + size])
        offset += 8 + size
    if _CHUNK_JSON not in chunks:
        raise RigImportError(path, "damaged .glb: no JSON chunk")
    return _decode_json_text(chunks[_CHUNK_JSON], path, "JSON chunk"), chunks.get(_CHUNK_BIN)


def _decode_json_text(data: bytes, path: str, what: str) -> str:
    if len(data) > LIMITS.max_text_bytes:
        raise RigImportError(path, f"the {what} is over {LIMITS.max_text_bytes // 2**20} MiB of JSON")
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError as e:
        raise RigImportError(path, f"the {what} is not UTF-8 JSON (byte {e.start:,}): a binary or damaged file?") from None


def _parse_json(text: str, path: str) -> dict:
    """The top-level JSON object, a glTF 2.x asset."""
    raw = parse_json(path, text)
    if not isinstance(raw, dict):
        raise RigImportError(path, f"not a glTF document: the JSON is a {type(raw).__name__}, not an object")
    version = str((raw.get("asset") or {}).get("version", "")) if isinstance(raw.get("asset"), dict) else ""
    if not version.startswith("2."):
        raise RigImportError(path, f"glTF version {short(version or None)}; only glTF 2.x is read")
    unreadable = [e for e in raw.get("extensionsRequired") or [] if e in _UNREADABLE]
    if unreadable:
        raise RigImportError(path, f"the file needs {', '.join(unreadable)} to read its buffers, which is not supported")
    for key in _ARRAYS:
        entries = raw.get(key, [])
        if not isinstance(entries, list) or not all(isinstance(e, dict) for e in entries):
            raise RigImportError(path, f"not a glTF document: {key!r} must be an array of objects")
    return raw


def _buffers(raw: dict, blob: bytes | None, path: str) -> list[bytes]:
    """Every buffer's bytes: the GLB BIN chunk, a data URI or a file in the glTF's folder (at
    most its byteLength read)."""
    out = []
    for i, buf in enumerate(raw.get("buffers", [])):
        uri, length = buf.get("uri"), buf.get("byteLength")
        if not _whole(length):
            raise RigImportError(path, f"buffer {i} has no valid byteLength")
        if uri is None:
            if blob is None or i != 0:
                raise RigImportError(path, f"buffer {i} has no uri and the file has no GLB binary chunk for it")
            data = blob
        elif not isinstance(uri, str):
            raise RigImportError(path, f"buffer {i} has a uri that is not a string")
        elif uri.startswith("data:"):
            data = _decode_data_uri(uri, path, i)
        elif (file := _file_uri(uri)) is None:
            raise RigImportError(path, f"buffer {i}: uri {short(uri)} is neither a data URI nor a file path")
        else:
            data = read_referenced(path, file, f"buffer {i}", length=length, percent_encoded=True)
        if len(data) < length:
            raise RigImportError(path, f"buffer {i} holds {len(data):,} bytes, its byteLength says {length:,} (truncated?)")
        out.append(data[:length])
    return out


def _decode_data_uri(uri: str, path: str, i: int) -> bytes:
    head, sep, payload = uri.partition(",")
    if not sep or not head.endswith(";base64"):
        raise RigImportError(path, f"buffer {i}: only base64 data URIs are read, not {short(head)}")
    try:
        return base64.b64decode(payload, validate=True)
    except (binascii.Error, ValueError):
        raise RigImportError(path, f"buffer {i}: the data URI is not valid base64") from None


def _file_uri(uri: str) -> str | None:
    """The (still percent-encoded) file path of a URI without a scheme, else None (data:,
    http:, file:...)."""
    parsed = urllib.parse.urlparse(uri)
    return None if parsed.scheme else parsed.path


def _images(raw: dict, path: str, read: bool) -> dict[int, bytes]:
    """image index -> the bytes of its file where `read` (missing files left out); every image
    file reference is checked to stay in the glTF's folder either way, so that a file that
    `save_gltf` would refuse is refused on import too. Data URIs and URLs are not files."""
    out = {}
    for i, image in enumerate(raw.get("images", [])):
        uri = image.get("uri")
        file = _file_uri(uri) if isinstance(uri, str) else None
        if file is None:
            continue
        if referenced_file(path, file, f"image {i}", percent_encoded=True).is_file() and read:
            out[i] = read_referenced(path, file, f"image {i}", percent_encoded=True)
    return out


def _index(value: Any, count: int, what: str, path: str, where: str | None = None) -> int:
    """`value` as an index into a list of `count`, else RigImportError."""
    if not _whole(value) or value >= count:
        raise RigImportError(path, f"{what} {short(value)} is not one of the {count} there are", where=where)
    return value


def _whole(value: Any) -> bool:
    """Whether a JSON value is a non-negative integer."""
    return isinstance(value, int) and not isinstance(value, bool) and value >= 0


def _object(value: Any, what: str, path: str, where: str) -> dict:
    if not isinstance(value, dict):
        raise RigImportError(path, f"{what} must be an object, got {short(value)}", where=where)
    return value


def _accessor(f: _File, index: Any, path: str, where: str) -> np.ndarray:
    """[count, width] float64 values of accessor `index` (normalized integers as fractions,
    sparse substitutions applied), every byte range checked against its bufferView and buffer."""
    i = _index(index, len(f.get("accessors")), "accessor", path, where)
    acc = f.get("accessors")[i]
    where = f"{where}, accessor {i}"
    kind, width = acc.get("componentType"), _WIDTH.get(acc.get("type")) if isinstance(acc.get("type"), str) else None
    if not _whole(kind) or kind not in _COMPONENTS or width is None:
        raise RigImportError(path, f"unknown componentType {short(kind)} or type {short(acc.get('type'))}", where=where)
    dtype, divisor = _COMPONENTS[kind]
    count = acc.get("count")
    if not _whole(count) or count == 0:
        raise RigImportError(path, f"count {short(count)} is not a positive integer", where=where)
    if acc.get("bufferView") is None:  # all zeros, unless sparse says otherwise
        values = np.zeros((count, width))
    else:
        values = _view_values(f, acc["bufferView"], acc.get("byteOffset", 0), dtype, width, count, path, where)
    if acc.get("sparse") is not None:
        values = _apply_sparse(f, _object(acc["sparse"], "sparse", path, where), values, dtype, width, path, where)
    if acc.get("normalized") and divisor is not None:
        values = np.maximum(values / divisor, -1.0)
    return values


def _view_range(f: _File, view_index: Any, path: str, where: str) -> tuple[int, dict, int, int, int]:
    """(index, entry, buffer, byteOffset, byteLength) of bufferView `view_index`, its bytes checked to lie in its buffer."""
    v = _index(view_index, len(f.get("bufferViews")), "bufferView", path, where)
    view = f.get("bufferViews")[v]
    b = _index(view.get("buffer"), len(f.buffers), "buffer", path, f"{where}, bufferView {v}")
    start, length = view.get("byteOffset", 0), view.get("byteLength")
    if not (_whole(start) and _whole(length)) or start + length > len(f.buffers[b]):
        raise RigImportError(
            path,
            f"bufferView {v} (bytes {short(start)}+{short(length)}) is outside buffer {b} ({len(f.buffers[b]):,} bytes)",
            where=where,
        )
    return v, view, b, start, length


def _view_values(f: _File, view_index: Any, offset: Any, dtype: str, width: int, count: int, path: str, where: str) -> np.ndarray:
    """[count, width] float64 read from a bufferView at `offset`, with its byteStride."""
    v, view, b, start, length = _view_range(f, view_index, path, where)
    if not _whole(offset):
        raise RigImportError(path, f"byteOffset {short(offset)} is not a whole number", where=where)
    item = np.dtype(dtype).itemsize
    stride = view.get("byteStride") or item * width
    end = offset + stride * (count - 1) + item * width if _whole(stride) else -1
    if not 0 < end <= length or stride < item * width:
        raise RigImportError(
            path,
            f"accessor out of range: it reads bytes {offset:,} to {end:,} of bufferView {v}, which has {length:,}",
            where=where,
        )
    data = np.ndarray((count, width), dtype=dtype, buffer=f.buffers[b], offset=start + offset, strides=(stride, item))
    with np.errstate(invalid="ignore"):  # a signalling NaN; the values are checked where they are used
        return data.astype(np.float64)


def _apply_sparse(f: _File, sparse: dict, values: np.ndarray, dtype: str, width: int, path: str, where: str) -> np.ndarray:
    """`values` with a sparse accessor's substitutions."""
    n = sparse.get("count")
    if not _whole(n) or not 0 < n <= len(values):
        raise RigImportError(path, f"sparse count {short(n)} is not 1 to {len(values)}", where=where)
    indices = _object(sparse.get("indices"), "sparse indices", path, where)
    given = _object(sparse.get("values"), "sparse values", path, where)
    kind = indices.get("componentType")
    idx_type = _COMPONENTS[kind][0] if _whole(kind) and kind in _COMPONENTS else None
    if idx_type not in ("<u1", "<u2", "<u4"):
        raise RigImportError(path, f"sparse indices have componentType {short(indices.get('componentType'))}", where=where)
    idx = _view_values(f, indices.get("bufferView"), indices.get("byteOffset", 0), idx_type, 1, n, path, where)[:, 0]
    if idx.max() >= len(values):
        raise RigImportError(path, f"sparse index {int(idx.max())} is past the accessor's {len(values)} elements", where=where)
    out = values.copy()
    out[idx.astype(np.int64)] = _view_values(f, given.get("bufferView"), given.get("byteOffset", 0), dtype, width, n, path, where)
    return out


# --- the node hierarchy --------------------------------------------------------------------


def _node_parents(f: _File, path: str) -> np.ndarray:
    """[N] parent node of each node (-1 for scene roots); RigImportError for a child index out
    of range or a node with two parents. Cycles are caught by `_ancestry`."""
    n = len(f.get("nodes"))
    parent = np.full(n, -1, np.int64)
    for i, node in enumerate(f.get("nodes")):
        children = node.get("children", [])
        if not isinstance(children, list):
            raise RigImportError(path, f"children must be an array, got {short(children)}", where=f"node {i}")
        for c in children:
            c = _index(c, n, "child node", path, f"node {i}")
            if c == i:
                raise RigImportError(path, "the node lists itself as a child", where=f"node {i}")
            if parent[c] >= 0:
                raise RigImportError(path, f"node {c} is a child of both node {parent[c]} and node {i}")
            parent[c] = i
    return parent


def _ancestry(nodes: list[int], parent: np.ndarray, path: str) -> list[int]:
    """`nodes` and all their ancestors, each after its parent."""
    depth: dict[int, int] = {}
    for start in nodes:
        chain, node = [], start
        while node >= 0 and node not in depth:
            chain.append(node)
            if len(chain) > len(parent):
                raise RigImportError(path, f"the node hierarchy has a cycle through node {start}")
            node = int(parent[node])
        base = depth.get(node, -1)
        for k, c in enumerate(reversed(chain)):
            depth[c] = base + 1 + k
    return sorted(depth, key=lambda c: (depth[c], c))


def _node_trs(node: dict, i: int, path: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The node's (translation [3], rotation [4] (w, x, y, z), scale [3]); a `matrix` node's
    matrix decomposed (its rotation the nearest one to its linear part)."""
    where = f"node {i}"
    if node.get("matrix") is not None:
        m = _node_matrix(node, i, path)
        # A mirroring matrix keeps its reflection in the scale: -1 on x, as the rotation flips z.
        scale = np.linalg.norm(m[:3, :3], axis=0) * np.where(np.arange(3) == 0, np.sign(np.linalg.det(m[:3, :3])) or 1.0, 1.0)
        return m[:3, 3], _nearest_rotations(m[None, :3, :3])[0], scale
    t = _numbers(node.get("translation", [0.0, 0.0, 0.0]), 3, "translation", path, where)
    r = _xyzw_to_wxyz(_numbers(node.get("rotation", [0.0, 0.0, 0.0, 1.0]), 4, "rotation", path, where))
    s = _numbers(node.get("scale", [1.0, 1.0, 1.0]), 3, "scale", path, where)
    if np.linalg.norm(r) < 1e-9:
        raise RigImportError(path, "zero-length rotation quaternion", where=where)
    return t, r, s


def _node_matrix(node: dict, i: int, path: str) -> np.ndarray:
    """[4, 4] the node's local matrix (column-vector)."""
    if node.get("matrix") is not None:
        return _numbers(node["matrix"], 16, "matrix", path, f"node {i}").reshape(4, 4).T  # stored column-major
    return _trs_matrices(*_node_trs(node, i, path))


def _numbers(values: Any, n: int, what: str, path: str, where: str) -> np.ndarray:
    try:
        arr = np.asarray(values, dtype=np.float64)
    except (TypeError, ValueError):
        arr = np.zeros(0)
    if arr.shape != (n,):
        raise RigImportError(path, f"{what} must be {n} numbers, got {short(values)}", where=where)
    return check_values(path, arr, what, where)


def _xyzw_to_wxyz(q: np.ndarray) -> np.ndarray:
    """glTF stores (x, y, z, w); the package's order is (w, x, y, z)."""
    return np.asarray(q)[..., [3, 0, 1, 2]]


def _trs_matrices(t: np.ndarray, r: np.ndarray, s: np.ndarray) -> np.ndarray:
    """[..., 4, 4] column-vector matrices T * R * S."""
    m = np.zeros(np.broadcast_shapes(t.shape[:-1], r.shape[:-1], s.shape[:-1]) + (4, 4))
    m[..., :3, :3] = quat.to_matrix(quat.normalize(r)) * np.asarray(s)[..., None, :]
    m[..., :3, 3] = t
    m[..., 3, 3] = 1.0
    return m


def _nearest_rotations(m: np.ndarray) -> np.ndarray:
    """[..., 4] the rotations nearest to linear maps [..., 3, 3] (through `locals_from_world`'s
    polar decomposition, on a one-joint "world")."""
    world = np.zeros(m.shape[:-2] + (1, 4, 4))
    world[..., 0, :3, :3] = np.swapaxes(m, -1, -2)  # its row-vector convention
    return locals_from_world(world.reshape(-1, 1, 4, 4), np.array([-1]))[1].reshape(m.shape[:-2] + (4,))


# --- the skeleton ----------------------------------------------------------------------------


class _Skeleton(NamedTuple):
    """The skin's joint tree as a rig: node indices and parents in rig order."""

    skin: int | None  # None: a skinless file's animated nodes
    nodes: list[int]  # [J] node of each joint, parents before children
    parents: np.ndarray  # [J]
    dropped: list[int]  # skin joint nodes outside the kept tree


def _pick_skeleton(f: _File, parent: np.ndarray, path: str) -> _Skeleton:
    """The first skin's joints, or those of the one with the most joints when there are several;
    without a skin, the animated nodes' hierarchy."""
    if not f.get("skins"):
        return _animated_skeleton(f, parent, path)
    sizes = [len(s["joints"]) if isinstance(s.get("joints"), list) else 0 for s in f.get("skins")]
    skin = int(np.argmax(sizes))
    where = f"skin {skin}"
    listed = f.get("skins")[skin].get("joints")
    joints = [_index(j, len(f.get("nodes")), "joint node", path, where) for j in listed] if isinstance(listed, list) else []
    if not joints:
        raise RigImportError(path, "the skin has no joints", where=where)
    if len(set(joints)) != len(joints):
        raise RigImportError(path, "the skin lists a joint node twice", where=where)
    return _tree(skin, joints, parent, path, where)


def _animated_skeleton(f: _File, parent: np.ndarray, path: str) -> _Skeleton:
    """A skinless file's skeleton (what Blender writes for an armature without a mesh): the
    nodes the animations move (translation, rotation or scale), the nodes between them and
    their lowest common ancestor, and the unanimated leaf children of those without a mesh or
    camera (bone tips, which become End Sites as a skin's "_end" joints do), in node order.
    An unanimated scene root at the top (the armature object) is left out, as the nodes above
    a skin's joints are: it folds into the root joint. Of several trees, the largest."""
    nodes = f.get("nodes")
    animated = set()
    for anim in f.get("animations"):
        channels = anim.get("channels")
        for ch in channels if isinstance(channels, list) else []:  # malformed ones: `_channels` reports them
            target = ch.get("target") if isinstance(ch, dict) else None
            node = target.get("node") if isinstance(target, dict) else None
            if _whole(node) and node < len(nodes) and isinstance(target.get("path"), str) and target["path"] in _PATHS:
                animated.add(node)
    if not animated:
        raise RigImportError(path, "no skin and no animated node: the file has no skeleton (skins[].joints or animations) to read")
    check_joint_count(path, len(animated), "animated nodes")
    chain = _ancestry(sorted(animated), parent, path)  # they and their ancestors, parents first
    below = dict.fromkeys(chain, 0)  # animated nodes at or below each
    for n in reversed(chain):
        below[n] += n in animated
        if parent[n] >= 0:
            below[int(parent[n])] += below[n]
    shared = [n for n in chain if below[n] == len(animated)]  # a scene root down to the lowest common ancestor
    joints = set(chain) - set(shared[:-1])
    joints -= {n for n in joints if parent[n] < 0 and n not in animated}
    tips = {
        i for i, node in enumerate(nodes) if int(parent[i]) in joints and not node.get("children") and not {"mesh", "camera"} & set(node)
    }
    joints = sorted(joints | tips)
    return _tree(None, joints, parent, path, "animated nodes")


def _tree(skin: int | None, joints: list[int], parent: np.ndarray, path: str, where: str) -> _Skeleton:
    """Joint nodes `joints` as a tree in their order (reordered stably where a child comes
    before its parent): a joint's rig parent is its nearest ancestor node among the joints. Of
    several trees (Blender adds a lone "neutral_bone" beside the armature's root), the largest."""
    check_joint_count(path, len(joints), where)
    _ancestry(joints, parent, path)  # rejects cycles before the walks below
    index = {n: k for k, n in enumerate(joints)}
    order, parents = topological_order(np.array([index.get(_nearest_joint(n, parent, index), -1) for n in joints]))
    tree = np.arange(len(order))
    for k, p in enumerate(parents):
        tree[k] = k if p < 0 else tree[p]
    root = int(np.argmax(np.bincount(tree)))  # the first of the largest trees
    kept = np.nonzero(tree == root)[0]
    new_index = np.cumsum(tree == root) - 1
    kept_parents = np.array([-1 if parents[k] < 0 else new_index[parents[k]] for k in kept], np.int64)
    check_hierarchy(path, kept_parents, where)
    return _Skeleton(
        skin, [joints[order[k]] for k in kept], kept_parents, [joints[order[k]] for k in np.nonzero(tree != root)[0]]
    )


def _nearest_joint(node: int, parent: np.ndarray, joints: Mapping[int, int]) -> int:
    p = int(parent[node])
    while p >= 0 and p not in joints:
        p = int(parent[p])
    return p


def _node_names(f: _File, nodes: list[int]) -> tuple[str, ...]:
    """Node names ("node_<i>" for unnamed ones), made unique with the node index."""
    names = [_name(f.get("nodes")[n], f"node_{n}") for n in nodes]
    return tuple(name if names.count(name) == 1 else f"{name}_{n}" for name, n in zip(names, nodes))


def _name(entry: dict, default: str) -> str:
    name = entry.get("name")
    return name if isinstance(name, str) and name else default


# --- animation -------------------------------------------------------------------------------


class _Channel(NamedTuple):
    node: int
    path: str  # "translation", "rotation" or "scale"
    interpolation: str
    times: np.ndarray  # [K] key times (s)
    values: np.ndarray  # [K, C], or [3K, C] (in-tangent, value, out-tangent) for CUBICSPLINE; rotations (w, x, y, z)


def _channels(f: _File, a: int, nodes: set[int], path: str) -> list[_Channel]:
    """The channels of animation `a` that move `nodes` (TRS paths only; others are ignored)."""
    anim = f.get("animations")[a]
    samplers, channels = anim.get("samplers", []), anim.get("channels", [])
    if not isinstance(samplers, list) or not isinstance(channels, list):
        raise RigImportError(path, "samplers and channels must be arrays", where=f"animation {a}")
    out = []
    for c, ch in enumerate(channels):
        where = f"animation {a}, channel {c}"
        target = _object(_object(ch, "a channel", path, where).get("target"), "target", path, where)
        node, prop = target.get("node"), target.get("path")
        if not (_whole(node) and node in nodes and isinstance(prop, str) and prop in _PATHS):
            continue
        s = _index(ch.get("sampler"), len(samplers), "sampler", path, where)
        sampler = _object(samplers[s], "a sampler", path, where)
        out.append(_read_channel(f, sampler, node, prop, path, f"animation {a}, sampler {s}"))
    return out


def _read_channel(f: _File, sampler: dict, node: int, target: str, path: str, where: str) -> _Channel:
    """One channel's keys, checked: finite increasing times, finite values of the right count."""
    mode = sampler.get("interpolation", "LINEAR")
    if mode not in _INTERPOLATIONS:
        raise RigImportError(path, f"interpolation {short(mode)} is not one of {', '.join(_INTERPOLATIONS)}", where=where)
    times = _accessor(f, sampler.get("input"), path, where)
    if times.shape[1] != 1:
        raise RigImportError(path, "key times must be a SCALAR accessor", where=where)
    times = check_values(path, times[:, 0], "key time", where)
    if np.any(np.diff(times) < 0):
        raise RigImportError(path, f"key times decrease at key {int(np.argmax(np.diff(times) < 0)) + 1}", where=where)
    values = _accessor(f, sampler.get("output"), path, where)
    per_key = 3 if mode == "CUBICSPLINE" else 1
    width = _PATHS[target]
    if values.shape != (per_key * len(times), width):
        raise RigImportError(
            path,
            f"{target} keys must be {per_key * len(times)} x {width} values for {len(times)} key times, got {values.shape}",
            where=where,
        )
    values = check_values(path, values, f"{target} key value", where)
    return _Channel(node, target, mode, times, _xyzw_to_wxyz(values) if target == "rotation" else values)


def _interpolate(ch: _Channel, t: np.ndarray) -> np.ndarray:
    """[F, C] the channel at times `t`: its first/last key outside the keyed span, STEP holds
    each key, LINEAR lerps (slerps rotations), CUBICSPLINE is the spec's Hermite spline with
    tangents scaled by the key interval (rotations normalised)."""
    keys = ch.times
    v = ch.values[1::3] if ch.interpolation == "CUBICSPLINE" else ch.values
    if len(keys) == 1:
        return np.broadcast_to(v[0], (len(t), v.shape[1])).copy()
    i = np.clip(np.searchsorted(keys, t, side="right") - 1, 0, len(keys) - 2)
    dt = keys[i + 1] - keys[i]
    s = np.clip((t - keys[i]) / np.where(dt > 0, dt, 1.0), 0.0, 1.0)
    if ch.interpolation == "STEP":
        return np.where((s >= 1.0)[:, None], v[i + 1], v[i])
    if ch.interpolation == "LINEAR":
        if ch.path == "rotation":
            return quat.slerp(v[i], v[i + 1], s)
        return v[i] + s[:, None] * (v[i + 1] - v[i])
    out_tangent, in_tangent = ch.values[2::3], ch.values[0::3]
    s, d = s[:, None], dt[:, None]
    p = (2 * s**3 - 3 * s**2 + 1) * v[i] + (s**3 - 2 * s**2 + s) * d * out_tangent[i]
    p += (-2 * s**3 + 3 * s**2) * v[i + 1] + (s**3 - s**2) * d * in_tangent[i + 1]
    return quat.normalize(p) if ch.path == "rotation" else p


def _clip_rate(channels: list[_Channel], stated: Any) -> float:
    """Frames per second for a clip: the rate of the median interval between its distinct key
    times (every channel's keys merged), to a whole fps when within 0.5 % of one (exporters key
    at whole scene rates, float32 times jitter), at least `_MIN_SAMPLE_FPS` (sparse, hand-set
    keys). A rate `stated` in the animation's extras ("fps", as `save_gltf` writes it) that is
    within 0.5 % of the keys' is taken as it is, so a 120.00048 fps BVH clip reads back so."""
    times = np.unique(np.concatenate([c.times for c in channels]))
    gaps = np.diff(times)
    gaps = gaps[gaps > 1e-6]
    rate = 1.0 / float(np.median(gaps)) if len(gaps) else _MIN_SAMPLE_FPS
    if isinstance(stated, (int, float)) and not isinstance(stated, bool) and abs(stated - rate) <= 0.005 * rate:
        return float(stated)
    if abs(rate - round(rate)) <= 0.005 * rate:
        rate = float(round(rate))
    return max(rate, _MIN_SAMPLE_FPS)


def _frame_times(channels: list[_Channel], stated_fps: Any, num_joints: int, path: str, where: str) -> tuple[np.ndarray, float]:
    """(uniform frame times over [first key, last key], fps), checked against `LIMITS`."""
    start = min(float(c.times[0]) for c in channels)
    end = max(float(c.times[-1]) for c in channels)
    fps = _clip_rate(channels, stated_fps)
    check_fps(path, fps, where)
    # The last key lands on a frame up to float32 jitter in the key times.
    n = math.floor((end - start) * fps + 1e-3) + 1
    check_frames(path, n, num_joints, where=f"{where}, keys {start:g} to {end:g} s")
    # Rounded to float32, the precision of key times: keys written at a clip's frame times (as
    # `save_gltf` writes them) are then sampled exactly, not a float32 rounding off them.
    times = (start + np.arange(n) / fps).astype(np.float32).astype(np.float64)
    return np.minimum(times, end), fps


# --- the importer ------------------------------------------------------------------------------


class _Scene(NamedTuple):
    """What composing world transforms needs: the nodes from the scene roots down to the
    joints, their rest TRS and matrices."""

    nodes: list[int]  # joints and their ancestors, parents first
    parent: np.ndarray  # [N] node parents
    rest: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]]  # node -> rest (t, r, s)
    rest_matrix: dict[int, np.ndarray]  # node -> [4, 4]


def _scene(f: _File, nodes: list[int], parent: np.ndarray, path: str) -> _Scene:
    chain = _ancestry(nodes, parent, path)
    rest = {n: _node_trs(f.get("nodes")[n], n, path) for n in chain}
    matrices = {n: _node_matrix(f.get("nodes")[n], n, path) for n in chain}
    return _Scene(chain, parent, rest, matrices)


def _world(scene: _Scene, frames: int, channels: list[_Channel], t: np.ndarray | None) -> dict[int, np.ndarray]:
    """node -> [F, 4, 4] world matrices, the `channels` evaluated at times `t` (rest if None)."""
    animated: dict[int, dict[str, np.ndarray]] = {}
    for ch in channels:
        animated.setdefault(ch.node, {})[ch.path] = _interpolate(ch, t)
    world: dict[int, np.ndarray] = {}
    for n in scene.nodes:
        if n in animated:
            rest_t, rest_r, rest_s = scene.rest[n]
            got = animated[n]
            local = _trs_matrices(got.get("translation", rest_t), got.get("rotation", rest_r), got.get("scale", rest_s))
            local = np.broadcast_to(local, (frames, 4, 4))
        else:
            local = np.broadcast_to(scene.rest_matrix[n], (frames, 4, 4))
        p = int(scene.parent[n])
        with np.errstate(over="ignore", invalid="ignore"):
            world[n] = local if p < 0 else world[p] @ local
    return world


def _joint_locals(
    scene: _Scene, joints: list[int], parents: np.ndarray, world: dict[int, np.ndarray], path: str
) -> tuple[np.ndarray, np.ndarray]:
    """Rigid local (translations [F, J, 3], rotations [F, J, 4]) of `joints` from world matrices."""
    w = np.stack([world[n] for n in joints], axis=1)
    check_values(path, w, "composed joint-to-world entry")
    return locals_from_world(np.swapaxes(w, -1, -2), parents)  # it takes row-vector matrices


def load_gltf(path: str | os.PathLike, scale: float | None = None) -> tuple[Rig, list[Motion]]:
    """Read a glTF 2.0 skeleton (a skin's joints) and its animations from a .glb or .gltf.

    Args:
      path: the file.
      scale: metres per file unit. None: metres, as glTF specifies, unless the skeleton is over
        ~7 m tall, where `skeleton.auto_scale` picks the unit that makes it human-sized
        (Blender's BVH import keeps BVH units as metres: the CMU walk is 30 "m" tall).

    Returns:
      (rig, motions) in Z-up metres. One Motion per animation (named after it, else
      "animation_<i>") that moves a joint; empty when there is none. Raises `RigImportError`
      naming the file.

    Skeleton: the joint tree of the skin with the most joints (the first of equals); skin joints
    in other trees are dropped (`source_info["dropped_joints"]`). Joints are in skin order, parents
    first. A file without a skin gives the hierarchy of its animated nodes instead
    (`_animated_skeleton`), in node order; it needs an animation. When the file has animations,
    a leaf joint that none animates (an "_end" bone) becomes the End Site of its parent, so a
    ragdoll sizes the parent's collider with it.

    Frames: glTF has key times, not a frame rate. Each clip is sampled uniformly from its first
    key to its last (over all channels; the last frame is the last key when the span is a whole
    number of frames) at the rate of its median key interval rounded to a whole fps, at least 24
    (`_clip_rate`): 120 fps for Blender's CMU walk, 24 for CesiumMan. Channels that move neither a
    joint nor an ancestor node of the skeleton are ignored (an animated armature object moves
    the root); properties a clip does not animate keep their rest value.

    `rig.source_info` holds what `save_gltf` needs to write back into the file: skin (the index
    read, None without a skin), skins (how many the file has), joint_nodes (node index of each joint), end_site_nodes
    (joint index -> node that became its End Site), dropped_joints, root_ancestors_world (4x4
    column-vector rest world matrix of the root joint's parent node, file units, Y-up), up_axis
    ("Y"), meters_per_unit (1.0), scale (the metres per unit used), scale_guessed,
    animation_indices and start_times (per motion: its animation's index and first key time).
    """
    path = str(path)
    with naming(path):
        return _load_gltf(path, scale)


def _load_gltf(path: str, scale: float | None) -> tuple[Rig, list[Motion]]:
    f = _read_file(path)
    parent = _node_parents(f, path)
    skel = _pick_skeleton(f, parent, path)
    scene = _scene(f, skel.nodes, parent, path)
    rest_world = _world(scene, 1, [], None)
    rest_t, rest_q = _joint_locals(scene, skel.nodes, skel.parents, rest_world, path)
    clips = [(a, ch) for a in range(len(f.get("animations"))) if (ch := _channels(f, a, set(scene.nodes), path))]
    ends = _end_site_leaves(skel, {c.node for _, channels in clips for c in channels}, rest_t[0]) if clips else {}
    keep = [j for j in range(len(skel.nodes)) if j not in ends.values()]
    new_index = {old: new for new, old in enumerate(keep)}
    parents = np.array([new_index.get(int(skel.parents[j]), -1) for j in keep], np.int64)
    joints = [skel.nodes[j] for j in keep]
    motions = [_read_motion(f, a, channels, scene, joints, parents, path) for a, channels in clips]

    rest_positions = np.stack([rest_world[n][0, :3, 3] for n in skel.nodes])
    used_scale, guessed = file_scale(path, 1.0, rest_positions, scale)
    above = int(parent[joints[0]])
    rig = Rig(
        name=os.path.splitext(os.path.basename(path))[0],
        joint_names=_node_names(f, joints),
        parents=parents,
        offsets=rest_t[0, keep],
        rest_rotations=rest_q[0, keep],
        end_sites={new_index[p]: rest_t[0, e] for p, e in ends.items()},
        source=path,
        source_format="gltf",
        source_info={
            "skin": skel.skin,
            "skins": len(f.get("skins")),
            "joint_nodes": joints,
            "end_site_nodes": {new_index[p]: skel.nodes[e] for p, e in ends.items()},
            "dropped_joints": list(_node_names(f, skel.dropped)),
            "root_ancestors_world": (rest_world[above][0] if above >= 0 else np.eye(4)).tolist(),
            "up_axis": "Y",
            "meters_per_unit": 1.0,
            "scale": used_scale,
            "scale_guessed": guessed,
            "animation_indices": [a for a, _ in clips],
            "start_times": [min(float(c.times[0]) for c in channels) for _, channels in clips],
        },
    )
    rig, motions = change_basis(rig, motions, quat.Y_UP_TO_Z_UP, used_scale)
    check_import(rig, motions)
    return rig, motions


def _end_site_leaves(skel: _Skeleton, animated: set[int], offsets: np.ndarray) -> dict[int, int]:
    """parent joint -> its leaf joint that no clip animates (the farthest of several, as
    `Rig.end_sites` holds one per joint): such a leaf only marks where its parent's bone ends."""
    best: dict[int, int] = {}
    children = set(skel.parents.tolist())
    for j, n in enumerate(skel.nodes):
        p = int(skel.parents[j])
        unanimated_leaf = p >= 0 and j not in children and n not in animated
        if unanimated_leaf and (p not in best or np.linalg.norm(offsets[j]) > np.linalg.norm(offsets[best[p]])):
            best[p] = j
    return best


def _read_motion(
    f: _File, a: int, channels: list[_Channel], scene: _Scene, joints: list[int], parents: np.ndarray, path: str
) -> Motion:
    """One Motion (file units, Y-up) of animation `a`, composed a chunk of frames at a time."""
    anim = f.get("animations")[a]
    name = _name(anim, f"animation_{a}")
    where = f"animation {a} {short(name)}"
    extras = anim.get("extras")
    times, fps = _frame_times(channels, extras.get("fps") if isinstance(extras, dict) else None, len(joints), path, where)
    tr = np.empty((len(times), len(joints), 3))
    rot = np.empty((len(times), len(joints), 4))
    for start in range(0, len(times), _CHUNK):
        t = times[start : start + _CHUNK]
        part = slice(start, start + len(t))
        tr[part], rot[part] = _joint_locals(scene, joints, parents, _world(scene, len(t), channels, t), path)
    try:
        return Motion(name=name, fps=fps, translations=tr, rotations=rot, source=path)
    except RigImportError as e:
        raise RigImportError(path, e.problem, where=f"{where}, {e.where}" if e.where else where) from None


# --- the skinned mesh ------------------------------------------------------------------------


def read_skinned_meshes(rig: Rig) -> list[SkinnedMesh]:
    """The meshes skinned over the joints `rig` was read from (`loaders.load_skinned_meshes`):
    one `SkinnedMesh` per triangle primitive of every node whose skin lists the same joint nodes
    as the rig's skin (each with its own inverse bind matrices), with its material's base colour
    and texture; [] for a skinless file. Points, lines and morph targets are not drawn."""
    path = rig.source
    with naming(path):
        f = _read_file(path, images=True)
        skin_index = rig.source_info.get("skin")
        if skin_index is None:
            return []
        parent = _node_parents(f, path)
        rig_joint = {n: j for j, n in enumerate(rig.source_info["joint_nodes"])}
        joints = _skin_joints(f, _index(skin_index, len(f.get("skins")), "skin", path), path)
        skins = {s: _skin_binds(f, s, rig, rig_joint, parent, path) for s in range(len(f.get("skins"))) if set(_skin_joints(f, s, path)) == set(joints)}
        textures: dict[int, np.ndarray | None] = {}
        out = []
        for n, node in enumerate(f.get("nodes")):
            if node.get("skin") not in skins or node.get("mesh") is None:
                continue
            m = _index(node["mesh"], len(f.get("meshes")), "mesh", path, f"node {n}")
            mesh = _object(f.get("meshes")[m], "mesh", path, f"mesh {m}")
            primitives = mesh.get("primitives")
            for p, prim in enumerate(primitives if isinstance(primitives, list) else []):
                where = f"mesh {m} primitive {p}"
                prim = _object(prim, "primitive", path, where)
                if prim.get("mode", 4) != 4 or not isinstance(prim.get("attributes"), dict):
                    continue
                part = _primitive(f, prim, *skins[node["skin"]], textures, rig, where)
                out.append(dataclasses.replace(part, name=f"{_name(mesh, f'mesh_{m}')}_{p}"))
        return out


def _skin_joints(f: _File, s: int, path: str) -> list[int]:
    where = f"skin {s}"
    skin = _object(f.get("skins")[s], "skin", path, where)
    listed = skin.get("joints") if isinstance(skin.get("joints"), list) else []
    return [_index(j, len(f.get("nodes")), "joint node", path, where) for j in listed]


def _skin_binds(f: _File, s: int, rig: Rig, rig_joint: dict, parent: np.ndarray, path: str) -> tuple:
    """(bone_of [skin joints]: the rig joint each skins with, own: rig joint -> its skin joint,
    bind positions, bind rotations [skin joints]) of skin `s`, from its inverse bind matrices."""
    where, skin, joints = f"skin {s}", f.get("skins")[s], _skin_joints(f, s, path)
    if skin.get("inverseBindMatrices") is None:  # identity, as the spec says
        inverse_bind = np.broadcast_to(np.eye(4), (len(joints), 4, 4))
    else:
        inverse_bind = _accessor(f, skin["inverseBindMatrices"], path, where).reshape(-1, 4, 4).transpose(0, 2, 1)
        if len(inverse_bind) < len(joints):
            raise RigImportError(path, f"{len(inverse_bind)} inverseBindMatrices for {len(joints)} joints", where=where)
    check_values(path, inverse_bind, "inverse bind matrix entry", where)
    inverse_bind = inverse_bind[: len(joints)]
    if not np.all(np.abs(np.linalg.det(inverse_bind)) > 1e-12):
        raise RigImportError(path, "an inverse bind matrix is singular", where=where)
    bone_of = np.array([rig_joint.get(n, rig_joint.get(_nearest_joint(n, parent, rig_joint), 0)) for n in joints], np.int64)
    positions, rotations = bind_poses(np.linalg.inv(inverse_bind), quat.Y_UP_TO_Z_UP, rig.source_info["scale"])
    # A rig joint's bind pose is its own skin joint's (a folded joint moves with it rigidly).
    own = {int(bone_of[k]): k for k in range(len(joints)) if joints[k] in rig_joint}
    return bone_of, own, positions, rotations


def _primitive(f, prim, bone_of, own, positions, rotations, textures, rig, where) -> SkinnedMesh:
    path, attributes = rig.source, prim["attributes"]
    if "POSITION" not in attributes:
        raise RigImportError(path, "a primitive has no POSITION", where=where)
    scale = rig.source_info["scale"]
    vertices = check_values(path, _accessor(f, attributes["POSITION"], path, where)[:, :3], "vertex coordinate", where)
    vertices = scale * quat.rotate(quat.Y_UP_TO_Z_UP, vertices)
    count = len(vertices)
    sets = [k for k in range(8) if f"JOINTS_{k}" in attributes and f"WEIGHTS_{k}" in attributes]
    if not sets:
        raise RigImportError(path, "a primitive of a skinned mesh has no JOINTS_0/WEIGHTS_0", where=where)
    influences = [(_accessor(f, attributes[f"JOINTS_{k}"], path, where), _accessor(f, attributes[f"WEIGHTS_{k}"], path, where)) for k in sets]
    if any(len(j) != count or len(w) != count for j, w in influences):
        raise RigImportError(path, f"JOINTS/WEIGHTS do not have the {count} elements POSITION has", where=where)
    bone_vertices, bone_weights, bones = skin_weights(
        path, np.concatenate([j for j, _ in influences], axis=1), np.concatenate([w for _, w in influences], axis=1), bone_of, where
    )
    own_joint = np.array([own[int(b)] for b in bones], np.int64)
    if prim.get("indices") is None:
        faces = np.arange(count - count % 3)
    else:
        faces = _accessor(f, prim["indices"], path, where)[:, 0]
    material = _material(f, prim.get("material"), path, where)
    base = material.get("pbrMetallicRoughness") if isinstance(material.get("pbrMetallicRoughness"), dict) else {}
    rgba = np.clip(_numbers(base.get("baseColorFactor", [1.0, 1.0, 1.0, 1.0]), 4, "baseColorFactor", path, where), 0.0, 1.0)
    texcoords, texture = None, None
    ref = base.get("baseColorTexture")
    if isinstance(ref, dict) and f"TEXCOORD_{ref.get('texCoord', 0)}" in attributes:
        texture = _texture(f, ref.get("index"), textures, path, where)
        if texture is not None:
            texcoords = _accessor(f, attributes[f"TEXCOORD_{ref.get('texCoord', 0)}"], path, where)[:, :2]
            if len(texcoords) != count:
                raise RigImportError(path, f"TEXCOORD does not have the {count} elements POSITION has", where=where)
    return SkinnedMesh(
        name="", vertices=vertices, faces=triangles(path, faces, count, where), texcoords=texcoords, texture=texture, rgba=rgba,
        bones=bones, bind_positions=positions[own_joint], bind_rotations=rotations[own_joint],
        bone_vertices=tuple(bone_vertices), bone_weights=tuple(bone_weights),
    )  # fmt: skip


def _material(f: _File, index: Any, path: str, where: str) -> dict:
    if index is None:
        return {}
    i = _index(index, len(f.get("materials")), "material", path, where)
    return _object(f.get("materials")[i], "material", path, f"material {i}")


def _texture(f: _File, index: Any, cache: dict, path: str, where: str) -> np.ndarray | None:
    """The decoded image of texture `index` (cached per image), None where its image is not in
    the file (a URL, an extension's format without a `source`)."""
    t = _index(index, len(f.get("textures")), "texture", path, where)
    source = _object(f.get("textures")[t], "texture", path, f"texture {t}").get("source")
    if source is None:
        return None
    i = _index(source, len(f.get("images")), "image", path, f"texture {t}")
    if i not in cache:
        image, where = f.get("images")[i], f"{where}, image {i}"
        if image.get("bufferView") is not None:
            _, _, b, start, length = _view_range(f, image["bufferView"], path, where)
            data = f.buffers[b][start : start + length]
        elif isinstance(image.get("uri"), str) and image["uri"].startswith("data:"):
            data = _decode_data_uri(image["uri"], path, i)
        else:
            data = f.images.get(i)
        cache[i] = None if data is None else decode_texture(path, data, where)
    return cache[i]


# --- writer ------------------------------------------------------------------------------

WRITE_SUFFIXES = formats.WRITE_SUFFIXES["gltf"]


class _Base(NamedTuple):
    """The file `save_gltf` adds animations to, and how rig joints map onto its nodes."""

    raw: dict  # the JSON, to be extended (a copy)
    buffers: list[bytes]  # every buffer's bytes; new data goes after buffer 0's
    joint_nodes: list[int]  # [J] node of each rig joint
    above: np.ndarray  # [4, 4] rest world matrix of the root joint's parent node (identity if none)
    links: np.ndarray  # [J, 4, 4] rest matrices of the nodes between a joint's rig parent and its node
    scales: np.ndarray  # [J, 3] each joint node's rest scale, kept as it is
    scale: float  # metres per file unit
    start: float  # time of the first written key (s)


def save_gltf(
    rig: Rig, tracks: Mapping[str, Motion], path: str | os.PathLike, source: str | os.PathLike | None = None, meshes: Sequence[SkinnedMesh] = ()
) -> None:
    """Write clips of `rig` as glTF 2.0 animations, one per track, named after the track.

    Args:
      rig: the rig every track animates (Z-up metres, as the importers produce it).
      tracks: track name -> Motion of `rig`, e.g. {"simulated": ..., "reference": ...}, any fps,
        full local transforms of all joints.
      path: .glb (binary, one buffer in its BIN chunk) or .gltf (JSON, buffers embedded as
        base64 data URIs); any other suffix is a ValueError.
      source: the glTF file `rig` was imported from, or None.

    With a `source` (the rig must come from `load_gltf`: `rig.source_format == "gltf"`, and its
    joints must still be the file's joint nodes), the output is a copy of that file: its nodes,
    meshes, skins, materials, images, samplers, accessors, bufferViews, its animations and
    buffer bytes are kept as they are (the JSON is re-serialised, values unchanged), so the
    character is skinned as before and its own clips still play. The new data is appended after
    buffer 0's bytes, and each track adds an animation after the existing ones that targets the
    original joint nodes: translation and rotation channels (LINEAR, one key per frame, keys from
    the source's first clip start), each joint's world transform converted back into its node's
    frame (Y-up, file units, the root relative to its ancestor nodes, the node's rest scale kept).
    A joint node written as a `matrix` is rewritten as its TRS, as animated nodes must be. Other
    buffers, and images in files beside the source, are embedded as data URIs (same bytes), so
    the output stands alone wherever it is written; the source is read again with the importer's
    checks, so a file it references outside its folder is a RigImportError, never copied.

    Without a source, a skeleton-only file: one node per joint (named after it, rest pose as its
    TRS, Y-up metres), one leaf node "<joint>_end" per End Site, a skin listing them (so
    `load_gltf` reads the skeleton, and turns the unanimated "_end" leaves back into End Sites),
    and `meshes` (the character's own from another format, `loaders.load_skinned_meshes`): each a
    mesh node with its own skin over the same joint nodes (inverse bind matrices from its bind
    pose), its four strongest influences per vertex, its texture as a PNG; keys start at 0 s.

    Each animation's extras hold the track's exact fps (`_clip_rate` reads it back), so
    `load_gltf` of the output gives every track back at its own rate, within float32 precision.
    The file is written atomically. Raises ValueError (empty `tracks`, a motion of another joint count, a bad suffix,
    a source the rig does not come from) or RigImportError (an unreadable source), OSError when
    the file cannot be written.
    """
    path = os.fspath(path)
    suffix = os.path.splitext(path)[1].lower()
    if suffix not in WRITE_SUFFIXES:
        raise ValueError(f"{path}: the glTF output must end in .glb or .gltf, not {suffix or 'no suffix'!r}")
    if not tracks:
        raise ValueError(f"{path}: no tracks to write (tracks is empty)")
    for name, motion in tracks.items():
        if not isinstance(motion, Motion):
            raise TypeError(f"{path}: track {name!r} is a {type(motion).__name__}, not a Motion")
        checked_motion(rig, motion)
    if meshes and source is not None:
        raise ValueError(f"{path}: a glTF source keeps its own meshes; meshes are for a skeleton-only file")
    base = _skeleton_base(rig) if source is None else _source_base(rig, os.fspath(source))
    buffer = bytearray(base.buffers[0])
    for mesh in meshes:
        _add_mesh(base.raw, buffer, mesh)
    names = {a.get("name") for a in base.raw.setdefault("animations", [])}
    for name, motion in tracks.items():
        t, r = _node_transforms(rig, motion.translations, motion.rotations, base)
        _add_animation(base, buffer, unique_name(str(name), names), base.joint_nodes, motion.fps, t, r)
    data = _encode(base.raw, [bytes(buffer)] + base.buffers[1:], suffix)
    with atomic_open(path, "wb") as f:
        f.write(data)


def _source_base(rig: Rig, source: str) -> _Base:
    """The source file, checked to be the one `rig` was imported from."""
    if rig.source_format != "gltf":
        raise ValueError(
            f"{source}: rig {rig.name!r} comes from {rig.source_format or 'no'} file, not glTF; pass source=None for a skeleton-only glTF"
        )
    info = rig.source_info
    f = _read_file(source, images=True)
    parent = _node_parents(f, source)
    nodes = [int(n) for n in info.get("joint_nodes", [])]
    if (
        len(nodes) != rig.num_joints
        or not all(0 <= n < len(f.get("nodes")) for n in nodes)
        or _node_names(f, nodes) != rig.joint_names
    ):
        raise ValueError(f"{source}: not the file rig {rig.name!r} was imported from: its joint nodes are not the rig's joints")
    index = {n: j for j, n in enumerate(nodes)}
    if [index.get(_nearest_joint(n, parent, index), -1) for n in nodes] != rig.parents.tolist():
        raise ValueError(f"{source}: the node hierarchy of rig {rig.name!r}'s joints is not the rig's")
    scene = _scene(f, nodes, parent, source)
    rest = _world(scene, 1, [], None)
    raw = json.loads(json.dumps(f.raw))  # a copy to extend; the source's entries keep their values
    for n in nodes:
        _matrix_to_trs(raw["nodes"][n], scene.rest[n])
    _embed_images(raw, f.images)
    if not raw.get("buffers"):  # a skin without any accessor: the new keys need a buffer
        raw["buffers"] = [{"byteLength": 0}]
    starts = info.get("start_times") or [0.0]
    return _Base(
        raw=raw,
        buffers=f.buffers or [b""],
        joint_nodes=nodes,
        above=rest[int(parent[nodes[0]])][0] if parent[nodes[0]] >= 0 else np.eye(4),
        links=np.stack([_link(scene, nodes, j, p) for j, p in enumerate(rig.parents)]),
        scales=np.stack([scene.rest[n][2] for n in nodes]),
        scale=float(info.get("scale", 1.0)),
        start=float(starts[0]),
    )


def _link(scene: _Scene, nodes: list[int], j: int, p: int) -> np.ndarray:
    """[4, 4] product of the rest matrices of the nodes between joint j's rig parent p and its node."""
    link, q = np.eye(4), int(scene.parent[nodes[j]])
    while p >= 0 and q != nodes[p]:
        link = scene.rest_matrix[q] @ link
        q = int(scene.parent[q])
    return link


def _matrix_to_trs(node: dict, trs: tuple[np.ndarray, np.ndarray, np.ndarray]) -> None:
    """Replace a node's `matrix` with its TRS: animation channels may only target TRS nodes."""
    if "matrix" in node:
        del node["matrix"]
        t, r, s = trs
        node.update(translation=t.tolist(), rotation=quat.normalize(r)[[1, 2, 3, 0]].tolist(), scale=s.tolist())


_IMAGE_TYPES = {".png": "image/png", ".jpg": "image/jpeg", ".jpeg": "image/jpeg", ".webp": "image/webp", ".ktx2": "image/ktx2"}


def _embed_images(raw: dict, images: Mapping[int, bytes]) -> None:
    """The images read from files beside the source (`_File.images`: only what the importer's
    checks let through) as data URIs of the same bytes; other references stay as they are."""
    for i, data in images.items():
        image = raw["images"][i]
        kind = image.get("mimeType")
        if not isinstance(kind, str) or not kind:
            kind = _IMAGE_TYPES.get(os.path.splitext(_file_uri(image["uri"]) or "")[1].lower(), "application/octet-stream")
        image["uri"] = f"data:{kind};base64," + base64.b64encode(data).decode("ascii")


def _skeleton_base(rig: Rig) -> _Base:
    """A new document holding only `rig`'s skeleton: joint nodes, End Site leaves, one skin."""
    n = rig.num_joints
    base = _Base(
        raw={},
        buffers=[b""],
        joint_nodes=list(range(n)),
        above=np.eye(4),
        links=np.tile(np.eye(4), (n, 1, 1)),
        scales=np.ones((n, 3)),
        scale=1.0,
        start=0.0,
    )
    t, r = _node_transforms(rig, rig.offsets[None], rig.rest_rotations[None], base)
    nodes = [
        {"name": name, "translation": t[0, j].tolist(), "rotation": r[0, j, [1, 2, 3, 0]].tolist()}
        for j, name in enumerate(rig.joint_names)
    ]
    used = set(rig.joint_names)
    to_file = quat.conj(quat.Y_UP_TO_Z_UP)
    for j, site in sorted(rig.end_sites.items()):
        # A joint's glTF frame is its rig frame conjugated by the basis, so the tip just rotates.
        nodes.append({"name": unique_name(f"{rig.joint_names[j]}_end", used), "translation": quat.rotate(to_file, site).tolist()})
        nodes[j].setdefault("children", []).append(len(nodes) - 1)
    for j, p in enumerate(rig.parents):
        if p >= 0:
            nodes[p].setdefault("children", []).append(j)
    raw = {
        "asset": {"version": "2.0", "generator": "physanim_jax.rig.gltf.save_gltf"},
        "scene": 0,
        "scenes": [{"name": rig.name, "nodes": [0]}],
        "nodes": nodes,
        "skins": [{"name": rig.name, "joints": list(range(len(nodes))), "skeleton": 0}],
        "buffers": [{"byteLength": 0}],
        "bufferViews": [],
        "accessors": [],
        "animations": [],
    }
    return base._replace(raw=raw)


def _add_view(raw: dict, buffer: bytearray, data: bytes, target: int | None = None) -> int:
    """Append `data` to buffer 0 as a new bufferView (4-byte aligned); its index."""
    buffer.extend(b"\0" * (-len(buffer) % 4))
    view = {"buffer": 0, "byteOffset": len(buffer), "byteLength": len(data)}
    if target is not None:
        view["target"] = target
    raw["bufferViews"].append(view)
    buffer.extend(data)
    raw["buffers"][0]["byteLength"] = len(buffer)
    return len(raw["bufferViews"]) - 1


def _add_accessor(raw: dict, buffer: bytearray, values: np.ndarray, kind: str, component: int, target: int | None = None) -> int:
    """Append `values` ([count] or [count, width]) as an accessor in its own bufferView; its index."""
    dtype = _COMPONENTS[component][0]
    view = _add_view(raw, buffer, np.ascontiguousarray(values, dtype=dtype).tobytes(), target)
    acc = {"bufferView": view, "componentType": component, "count": len(values), "type": kind}
    if target == 34962 and kind == "VEC3":  # POSITION must carry its bounds
        acc.update(min=np.min(values, axis=0).tolist(), max=np.max(values, axis=0).tolist())
    raw["accessors"].append(acc)
    return len(raw["accessors"]) - 1


def _add_mesh(raw: dict, buffer: bytearray, mesh: SkinnedMesh) -> None:
    """Append `mesh` to a skeleton-only document (`_skeleton_base`): a node with the mesh and
    its own skin over the joint nodes, in the file's frame (Y-up metres)."""
    import io

    from PIL import Image

    to_file = quat.conj(quat.Y_UP_TO_Z_UP)
    joints = raw["skins"][0]["joints"]
    # Bind matrices: the mesh's bind pose for its bones, the rest pose for the other nodes.
    rest = _world(_scene(_File(raw, [], {}), joints, _node_parents(_File(raw, [], {}), ""), ""), 1, [], None)
    bind = np.stack([rest[n][0] for n in joints])
    for k, j in enumerate(mesh.bones):
        bind[j] = _trs_matrices(quat.rotate(to_file, mesh.bind_positions[k]), quat.mul(quat.mul(to_file, mesh.bind_rotations[k]), quat.Y_UP_TO_Z_UP), np.ones(3))
    inverse = np.linalg.inv(bind).transpose(0, 2, 1).reshape(len(joints), 16)  # column-major
    weights = np.zeros((len(mesh.vertices), len(joints)))
    for j, v, w in zip(mesh.bones, mesh.bone_vertices, mesh.bone_weights, strict=True):
        weights[v, j] = w
    top = np.argsort(-weights, axis=1)[:, :4]
    strongest = np.take_along_axis(weights, top, axis=1)
    strongest /= strongest.sum(axis=1, keepdims=True)
    attributes = {
        "POSITION": _add_accessor(raw, buffer, quat.rotate(to_file, mesh.vertices), "VEC3", 5126, 34962),
        "JOINTS_0": _add_accessor(raw, buffer, np.where(strongest > 0, top, 0), "VEC4", 5123, 34962),
        "WEIGHTS_0": _add_accessor(raw, buffer, strongest, "VEC4", 5126, 34962),
    }
    material = {"name": mesh.name, "pbrMetallicRoughness": {"baseColorFactor": mesh.rgba.tolist(), "metallicFactor": 0.0, "roughnessFactor": 1.0}}
    if mesh.texture is not None:
        attributes["TEXCOORD_0"] = _add_accessor(raw, buffer, mesh.texcoords, "VEC2", 5126, 34962)
        png = io.BytesIO()
        Image.fromarray(mesh.texture).save(png, format="PNG")
        raw.setdefault("images", []).append({"bufferView": _add_view(raw, buffer, png.getvalue()), "mimeType": "image/png"})
        raw.setdefault("textures", []).append({"source": len(raw["images"]) - 1})
        material["pbrMetallicRoughness"]["baseColorTexture"] = {"index": len(raw["textures"]) - 1}
    raw.setdefault("materials", []).append(material)
    primitive = {"attributes": attributes, "indices": _add_accessor(raw, buffer, mesh.faces.ravel(), "SCALAR", 5125, 34963)}
    raw.setdefault("meshes", []).append({"name": mesh.name, "primitives": [{**primitive, "material": len(raw["materials"]) - 1}]})
    raw["skins"].append({"name": mesh.name, "joints": joints, "skeleton": joints[0], "inverseBindMatrices": _add_accessor(raw, buffer, inverse, "MAT4", 5126)})
    raw["nodes"].append({"name": mesh.name, "mesh": len(raw["meshes"]) - 1, "skin": len(raw["skins"]) - 1})
    raw["scenes"][0]["nodes"].append(len(raw["nodes"]) - 1)


def _node_transforms(rig: Rig, translations: np.ndarray, rotations: np.ndarray, base: _Base) -> tuple[np.ndarray, np.ndarray]:
    """The inverse of `load_gltf`: rig local transforms [T, J] -> each joint node's (translation
    [T, J, 3], rotation [T, J, 4] (w, x, y, z)) in its node parent's frame, file units, Y-up.

    Joint world frames are taken to the file's axes and unit, then each node gets the local
    transform whose world, composed with its parent node's world and its own rest scale, has the
    joint's world position and rotation (exact when node scales are uniform, as a viewer
    composes them).
    """
    to_file = quat.conj(quat.Y_UP_TO_Z_UP)
    pos, rot = forward_kinematics(rig, rotations, translations)
    pos = quat.rotate(to_file, pos) / base.scale
    rot = quat.mul(quat.mul(to_file, rot), quat.Y_UP_TO_Z_UP)
    frames, joints = rot.shape[:2]
    world = np.empty((frames, joints, 4, 4))
    t_out, r_out = np.empty((frames, joints, 3)), np.empty((frames, joints, 4))
    for j, p in enumerate(rig.parents):
        above = np.broadcast_to(base.above if p < 0 else world[:, p], (frames, 4, 4)) @ base.links[j]
        inv = np.linalg.inv(above)
        t_out[:, j] = (inv[:, :3, :3] @ pos[:, j, :, None])[..., 0] + inv[:, :3, 3]
        r_out[:, j] = quat.normalize(quat.mul(quat.conj(_nearest_rotations(above[:, :3, :3])), rot[:, j]))
        world[:, j] = above @ _trs_matrices(t_out[:, j], r_out[:, j], base.scales[j])
    return t_out, r_out


def _add_animation(base: _Base, buffer: bytearray, name: str, nodes: list[int], fps: float, t: np.ndarray, r: np.ndarray) -> None:
    """Append one animation: per node a LINEAR translation and rotation channel, one key per
    frame, all in one new bufferView after `buffer`'s bytes."""
    raw = base.raw
    times = (base.start + np.arange(len(t)) / fps).astype(np.float32)
    # Neighbouring keys in one hemisphere, so every player's slerp takes the short way.
    flips = np.cumprod(np.where(np.sum(r[1:] * r[:-1], axis=-1) < 0, -1.0, 1.0), axis=0)
    xyzw = np.concatenate([r[:1], r[1:] * flips[..., None]])[..., [1, 2, 3, 0]]
    arrays = [times] + [a[:, j] for j in range(len(nodes)) for a in (t, xyzw)]
    chunks = [np.ascontiguousarray(a, dtype="<f4").tobytes() for a in arrays]
    raw.setdefault("bufferViews", [])
    view = _add_view(raw, buffer, b"".join(chunks))
    accessors = raw.setdefault("accessors", [])
    first, offset = len(accessors), 0
    for a, chunk in zip(arrays, chunks):
        kind = {1: "SCALAR", 3: "VEC3", 4: "VEC4"}[a.shape[-1] if a.ndim > 1 else 1]
        acc = {"bufferView": view, "byteOffset": offset, "componentType": 5126, "count": len(t), "type": kind}
        if a.ndim == 1:  # key times need their bounds
            acc.update(min=[float(a.min())], max=[float(a.max())])
        accessors.append(acc)
        offset += len(chunk)
    samplers = [{"input": first, "output": first + 1 + k, "interpolation": "LINEAR"} for k in range(2 * len(nodes))]
    channels = [
        {"sampler": 2 * j + k, "target": {"node": n, "path": p}}
        for j, n in enumerate(nodes)
        for k, p in enumerate(("translation", "rotation"))
    ]
    # The exact rate, which key times in float32 cannot tell from a whole one (`_clip_rate`).
    raw["animations"].append({"name": name, "channels": channels, "samplers": samplers, "extras": {"fps": float(fps)}})


def _encode(raw: dict, buffers: list[bytes], suffix: str) -> bytes:
    """The file's bytes: a GLB with buffer 0 as its BIN chunk (other buffers as data URIs), or
    JSON with every buffer a data URI."""
    for i, (entry, data) in enumerate(zip(raw["buffers"], buffers)):
        entry["byteLength"] = len(data)
        if suffix == ".glb" and i == 0:
            entry.pop("uri", None)
        else:
            entry["uri"] = _DATA_URI + base64.b64encode(data).decode("ascii")
    text = json.dumps(raw, separators=(",", ":"), allow_nan=False).encode("utf-8")
    if suffix == ".gltf":
        return text
    text += b" " * (-len(text) % 4)
    blob = buffers[0] + b"\0" * (-len(buffers[0]) % 4)
    length = 12 + 8 + len(text) + 8 + len(blob)
    return b"".join(
        [
            _GLB_MAGIC,
            struct.pack("<II", 2, length),
            struct.pack("<II", len(text), _CHUNK_JSON),
            text,
            struct.pack("<II", len(blob), _CHUNK_BIN),
            blob,
        ]
    )
