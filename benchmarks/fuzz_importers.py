"""Fuzz the rig importers: mutated BVH, USD (.usda), DeepMimic, FBX and glTF files, each in a child process.

  python benchmarks/fuzz_importers.py [--cases 200] [--seed 0] [--formats bvh usd deepmimic fbx gltf]
                                      [--data DIR] [--save DIR] [--verbose]

Per format, the fixed pathological files (deep and wide hierarchies, huge frame counts and times,
extreme units and numbers, broken containers and references, binary garbage) plus --cases random
mutations of small real files (byte flips, truncations, number replacements, deleted or
duplicated lines and tokens, inserted garbage; for FBX also edits of one value, node or length
field of the binary file's node records, for glTF edits of one JSON value). The FBX files are
Blender's CMU walk cut to 12 keys, as binary and as ASCII FBX; the glTF ones CesiumMan and the
CMU walk (12 keys) without their meshes and images, as .glb and as .gltf with a data URI.
Each case runs in a forked child under a 60 s timeout and a cap of 2 GB more address space
(RLIMIT_AS) and must either be rejected with a `RigImportError` of one line that names the file,
or load and give a ragdoll whose MJCF MuJoCo loads and steps 50 times with finite state. A child
killed by a signal (a segfault of ufbx, FBX's C library, would kill the user's process) is a
crash, one without a result in time a timeout. Prints per-format counts (rejected with one line,
accepted and stable, failures, crashes and timeouts with their mutation) and a summary line;
--save writes the files of every case that did not pass there; exits 1 if any case did not pass.

`tests/rig/test_fuzz.py` runs the same cases, fewer of them, in-process (FBX's, read by native
code, still in a child: `NATIVE`).
"""

from __future__ import annotations

import argparse
import base64
import contextlib
import copy
import dataclasses
import functools
import gc
import json
import multiprocessing
import re
import resource
import signal
import struct
import sys
import tempfile
import time
import zlib
from collections.abc import Callable
from pathlib import Path

import numpy as np

DATA = Path(__file__).resolve().parents[1] / "tests" / "data"
FORMATS = ("bvh", "usd", "deepmimic", "fbx", "gltf")
# Formats read by native code (FBX: the ufbx C library and its bindings), whose bugs can crash the
# process instead of raising: `tests/rig/test_fuzz.py` runs their cases in a child too.
NATIVE = ("fbx",)
TIMEOUT_S = 60.0
MEMORY_CAP = 2 * 2**30
STEPS = 50


@dataclasses.dataclass(frozen=True)
class Case:
    """One file set to import: `files` (name -> content) written into a folder, `rig` and `motions`
    naming which of them `physanim_jax.rig.load` gets, `scale` its argument."""

    fmt: str
    what: str
    files: dict[str, bytes]
    rig: str
    motions: tuple[str, ...] = ()
    scale: float | None = None


def _variant(case: Case, what: str, files: dict[str, bytes], **changes) -> Case:
    """`case` with some files replaced (the others kept) and a new description."""
    return dataclasses.replace(case, what=what, files={**case.files, **files}, **changes)


# ------------------------------------------------------------------------------ base files


def base_files(data: Path = DATA) -> dict[str, Case]:
    """Per format, the first of `bases`: the file set the fixed cases mostly start from."""
    return {fmt: found[0] for fmt, found in bases(data).items()}


@functools.lru_cache(maxsize=2)
def bases(data: Path = DATA) -> dict[str, tuple[Case, ...]]:
    """Per format, the small real file sets the random mutations start from (one for BVH, USD
    and DeepMimic; FBX and glTF have a binary and a text encoding, which different parsers read)."""
    walk = (data / "bvh" / "cmu_131_01_walk.bvh").read_text()
    head, frames = walk.split("MOTION", 1)
    # Every 10th frame at a tenth of the rate: a 12-frame walk that still moves every joint.
    rows = [ln for ln in frames.splitlines()[3:] if ln.strip()][:120:10]
    bvh = f"{head}MOTION\nFrames: {len(rows)}\nFrame Time: 0.083333\n" + "\n".join(rows) + "\n"
    clip = json.loads((data / "deepmimic" / "motions" / "humanoid3d_walk.txt").read_text())
    clip["Frames"] = clip["Frames"][:10]
    fbx = _fbx_walk(data / "fbx" / "cmu_131_01_walk_blender.fbx")
    cesium = _gltf_compact((data / "gltf" / "CesiumMan.glb").read_bytes())
    gltf_walk = _gltf_compact((data / "gltf" / "cmu_131_01_walk_blender.glb").read_bytes(), keys=12)
    return {
        "bvh": (Case("bvh", "base", {"walk.bvh": bvh.encode()}, "walk.bvh"),),
        "usd": (Case("usd", "base", {"arm.usda": (data / "usd" / "skinnedArm.usda").read_bytes()}, "arm.usda"),),
        "deepmimic": (
            Case(
                "deepmimic",
                "base",
                {"humanoid3d.txt": (data / "deepmimic" / "humanoid3d.txt").read_bytes(), "walk.txt": json.dumps(clip, indent=1).encode()},
                "humanoid3d.txt",
                ("walk.txt",),
            ),
        ),
        "fbx": (
            Case("fbx", "base", {"walk.fbx": _fbx_binary(fbx)}, "walk.fbx"),
            Case("fbx", "base", {"walk_ascii.fbx": _fbx_ascii(fbx)}, "walk_ascii.fbx"),
        ),
        "gltf": (
            Case("gltf", "base", {"cesium.glb": _glb(*cesium)}, "cesium.glb"),
            Case("gltf", "base", {"cesium.gltf": _gltf_text(*cesium)}, "cesium.gltf"),
            Case("gltf", "base", {"walk.glb": _glb(*gltf_walk)}, "walk.glb"),
        ),
    }


# ------------------------------------------------------------------------------ FBX documents
#
# An FBX document as the tree both its encodings share: nodes (name, [(type code, value)...],
# [children]), type codes as in the binary format (I int32, L int64, D double, S string, f/d/i/l
# arrays...). `_fbx_parse` reads a binary file into it, `_fbx_binary` and `_fbx_ascii` write
# either encoding, so one document is fuzzed through both of ufbx's parsers.

_FBX_MAGIC = b"Kaydara FBX Binary  \x00\x1a\x00"
_FBX_SCALARS = {"Y": "<h", "C": "<?", "I": "<i", "F": "<f", "D": "<d", "L": "<q"}
_FBX_ARRAYS = {"f": "<f4", "d": "<f8", "l": "<i8", "i": "<i4", "b": "u1"}
_FBX_FOOTER = bytes.fromhex("fabcab09d0c8d466b176fb831cf7267e")
_FBX_FOOTER_END = bytes.fromhex("f85a8c6adef5d97eece90ce3758f290b")
KTIME = 46_186_158_000  # FBX time ticks per second


def _fbx_parse(data: bytes, fields: list | None = None) -> tuple[int, list]:
    """(version, top-level nodes) of a binary FBX file. `fields` (when given) collects the
    (offset, byte size, description) of every length field (node record headers, array headers,
    string lengths) and type code."""
    version = struct.unpack_from("<I", data, 23)[0]
    head = "<QQQ" if version >= 7500 else "<III"
    width = struct.calcsize(head) // 3

    def node(at: int):
        end, count, _ = struct.unpack_from(head, data, at)
        name_end = at + 3 * width + 1 + data[at + 3 * width]
        if end == 0:  # the null record that closes a list of children
            return None, name_end
        name, props = data[at + 3 * width + 1 : name_end].decode(), []
        if fields is not None:
            heads = ("end offset", "property count", "property bytes")
            fields.extend((at + k * width, width, f"{name!r} record's {what}") for k, what in enumerate(heads))
        at = name_end
        for _ in range(count):
            code = chr(data[at])
            if fields is not None:
                fields.append((at, 1, f"{name!r} type code {code!r}"))
            at += 1
            if code in _FBX_SCALARS:
                props.append((code, struct.unpack_from(_FBX_SCALARS[code], data, at)[0]))
                at += struct.calcsize(_FBX_SCALARS[code])
            elif code in _FBX_ARRAYS:
                if fields is not None:
                    heads = ("length", "encoding", "byte size")
                    fields.extend((at + 4 * k, 4, f"{name!r} array's {what}") for k, what in enumerate(heads))
                n, encoding, size = struct.unpack_from("<III", data, at)
                raw = data[at + 12 : at + 12 + size]
                props.append((code, np.frombuffer(zlib.decompress(raw) if encoding else raw, _FBX_ARRAYS[code], n).copy()))
                at += 12 + size
            else:  # S or R
                if fields is not None:
                    fields.append((at, 4, f"{name!r} string length"))
                n = struct.unpack_from("<I", data, at)[0]
                props.append((code, data[at + 4 : at + 4 + n]))
                at += 4 + n
        children = []
        while at < end:
            child, at = node(at)
            if child is None:
                break
            children.append(child)
        return (name, props, children), end

    nodes, at = [], 27
    while True:
        top, at = node(at)
        if top is None:
            return version, nodes
        nodes.append(top)


def _fbx_binary(nodes: list, version: int = 7400) -> bytes:
    """Binary FBX of `nodes`: arrays of over 256 values deflated (as exporters do), the others raw."""
    head = "<QQQ" if version >= 7500 else "<III"
    null = bytes(struct.calcsize(head) + 1)
    out = bytearray(_FBX_MAGIC + struct.pack("<I", version))

    def prop(code: str, v) -> bytes:
        if code in _FBX_SCALARS:
            return code.encode() + struct.pack(_FBX_SCALARS[code], v)
        if code in _FBX_ARRAYS:
            raw = np.ascontiguousarray(v, _FBX_ARRAYS[code]).tobytes()
            deflate = len(v) > 256
            raw = zlib.compress(raw) if deflate else raw
            return code.encode() + struct.pack("<III", len(v), deflate, len(raw)) + raw
        return code.encode() + struct.pack("<I", len(v)) + v

    def put(name: str, props: list, children: list) -> None:
        start = len(out)
        blob = b"".join(prop(c, v) for c, v in props)
        out.extend(struct.pack(head, 0, len(props), len(blob)) + bytes([len(name)]) + name.encode() + blob)
        for child in children:
            put(*child)
        if children or not props:
            out.extend(null)
        struct.pack_into(head[:2], out, start, len(out))

    for n in nodes:
        put(*n)
    out.extend(null + _FBX_FOOTER + bytes(4))
    out.extend(bytes(-len(out) % 16) + struct.pack("<I", version) + bytes(120) + _FBX_FOOTER_END)
    return bytes(out)


def _fbx_ascii(nodes: list) -> bytes:
    """ASCII FBX of `nodes` ("Name\\x00\\x01Class" strings as "Class::Name", raw bytes as base64)."""
    lines = ["; FBX 7.4.0 project file"]

    def text(code: str, v) -> str:
        if code in "SR":
            s = base64.b64encode(v).decode() if code == "R" else v.decode("utf-8", "replace")
            if "\x00\x01" in s:
                name, cls = s.split("\x00\x01", 1)
                s = f"{cls}::{name}"
            return '"' + s.replace('"', "&quot;") + '"'
        return repr(float(v)) if code in "FD" else str(int(v))

    def put(name: str, props: list, children: list, indent: str) -> None:
        arrays = [v for c, v in props if c in _FBX_ARRAYS]
        if arrays:
            values = ",".join(repr(float(x)) if arrays[0].dtype.kind == "f" else str(int(x)) for x in arrays[0])
            lines.extend([f"{indent}{name}: *{len(arrays[0])} {{", f"{indent}\ta: {values}", f"{indent}}}"])
            return
        line = f"{indent}{name}: " + ", ".join(text(c, v) for c, v in props)
        if not (children or not props):
            lines.append(line)
            return
        lines.append(line + " {")
        for child in children:
            put(*child, indent + "\t")
        lines.append(indent + "}")

    for n in nodes:
        put(*n, "")
    return ("\n".join(lines) + "\n").encode()


def _fbx_walk(path: Path, keys: int = 12) -> list:
    """Blender's CMU walk cut to its first `keys` keys (every curve, the stack's and take's stop),
    without its constant curves (the scales, and the translations but the root's): half the
    nodes, so that writing and editing it is quick."""
    _, nodes = _fbx_parse(path.read_bytes())
    objects, links = (next(n for n in nodes if n[0] == name)[2] for name in ("Objects", "Connections"))
    curves = {o[1][0][1]: o for o in objects if o[0] == "AnimationCurve"}
    moving = {c[1][2][1] for c in links if c[1][1][1] in curves and np.ptp(_fbx_child(curves[c[1][1][1]], "KeyValueFloat")[1][0][1]) > 1e-4}
    constant = {o[1][0][1] for o in objects if o[0] == "AnimationCurveNode" and o[1][0][1] not in moving}
    constant |= {c[1][1][1] for c in links if c[1][1][1] in curves and c[1][2][1] in constant}
    objects[:] = [o for o in objects if o[1][0][1] not in constant]
    links[:] = [c for c in links if c[1][1][1] not in constant and c[1][2][1] not in constant]
    stop = int(_fbx_child(next(iter(curves.values())), "KeyTime")[1][0][1][keys - 1])
    for curve in curves.values():
        for child in curve[2]:
            if child[0] in ("KeyTime", "KeyValueFloat"):
                child[1][0] = (child[1][0][0], child[1][0][1][:keys])
            elif child[0] == "KeyAttrRefCount":
                child[1][0] = ("i", np.array([keys], np.int32))
    for n in _fbx_all(nodes):
        if n[0] == "P" and n[1][0][1] in (b"LocalStop", b"ReferenceStop", b"TimeSpanStop") or n[0] in ("LocalTime", "ReferenceTime"):
            n[1][-1] = ("L", stop)
    return nodes


@functools.lru_cache(maxsize=8)
def _fbx_parsed(data: bytes) -> tuple[int, list]:
    """`_fbx_parse(data)`, kept for the next mutation of the same file: copy it (`_fbx_copy`) to edit."""
    return _fbx_parse(data)


@functools.lru_cache(maxsize=8)
def _fbx_fields(data: bytes) -> tuple:
    """The (offset, byte size, description) of the binary FBX file's length fields and type codes."""
    fields: list = []
    _fbx_parse(data, fields)
    return tuple(fields)


def _fbx_copy(nodes: list) -> list:
    """A copy of the tree to edit: new lists of nodes and of values (the values themselves, arrays
    included, shared: replace them, do not change them in place)."""
    return [(name, list(props), _fbx_copy(children)) for name, props, children in nodes]


def _fbx_all(nodes: list):
    """Every node of the tree, depth first."""
    for n in nodes:
        yield n
        yield from _fbx_all(n[2])


def _fbx_child(node, name: str):
    return next(c for c in node[2] if c[0] == name)


def _fbx_object(nodes: list, kind: str, name: str):
    """The Objects entry of `kind` ("Model"...) named `name`."""
    objects = next(n for n in nodes if n[0] == "Objects")
    return next(o for o in objects[2] if o[0] == kind and o[1][1][1].split(b"\x00\x01")[0] == name.encode())


def _fbx_p(node, name: str):
    """The Properties70 entry `name` of an object (or of GlobalSettings)."""
    return next(p for p in _fbx_all([node]) if p[0] == "P" and p[1][0][1] == name.encode())


def _n(name: str, *values, children: list | None = None) -> tuple:
    """A node of python values: str as S, float D, bool C, int I (L when over 32 bits), arrays by dtype."""

    def typed(v):
        if isinstance(v, np.ndarray):
            return {"f": {4: "f", 8: "d"}, "i": {4: "i", 8: "l"}}[v.dtype.kind][v.dtype.itemsize], v
        if isinstance(v, (str, bytes)):
            return "S", v.encode() if isinstance(v, str) else v
        if isinstance(v, bool):
            return "C", v
        if isinstance(v, int):
            return ("I" if -(2**31) <= v < 2**31 else "L"), v
        return "D", float(v)

    return (name, [typed(v) for v in values], list(children or []))


def _p(name: str, *values, kind: str = "") -> tuple:
    """A Properties70 entry; `kind` "KTime" makes its integers int64 times."""
    entry = _n("P", name, kind, "", "A", *values)
    return entry if kind != "KTime" else ("P", entry[1][:4] + [("L", int(v)) for v in values], [])


def _fbx_skeleton(n: int, chain: bool, unit: float = 1.0) -> list:
    """An FBX document of n LimbNode bones 10 units apart (one chain, or a root with n - 1
    children), Y-up at `unit` cm per unit and 30 fps, with one stack turning bone 1 about X by
    0, 45 and 90 degrees at 0, 0.5 and 1 s."""
    axes = zip(("UpAxis", "UpAxisSign", "FrontAxis", "FrontAxisSign", "CoordAxis", "CoordAxisSign"), (1, 1, 2, 1, 0, 1))
    settings = [_p(k, v) for k, v in axes] + [_p("UnitScaleFactor", float(unit)), _p("TimeMode", 6)]
    objects, links = [], []
    for i in range(n):
        parent = 0 if i == 0 else 10**6 + (i - 1 if chain else 0)
        objects.append(_n("NodeAttribute", 2 * 10**6 + i, f"j{i}\x00\x01NodeAttribute", "LimbNode", children=[_n("TypeFlags", "Skeleton")]))
        lcl = [_p("Lcl Translation", 0.0, 0.0 if i == 0 else 10.0, 0.0, kind="Lcl Translation")]
        model = [_n("Version", 232), _n("Properties70", children=lcl)]
        objects.append(_n("Model", 10**6 + i, f"j{i}\x00\x01Model", "LimbNode", children=model))
        links += [_n("C", "OO", 2 * 10**6 + i, 10**6 + i), _n("C", "OO", 10**6 + i, parent)]
    keys = [
        _n("KeyVer", 4009),
        _n("KeyTime", np.array([0, KTIME // 2, KTIME], np.int64)),
        _n("KeyValueFloat", np.array([0, 45, 90], np.float32)),
        _n("KeyAttrFlags", np.array([4], np.int32)),
        _n("KeyAttrDataFloat", np.zeros(4, np.float32)),
        _n("KeyAttrRefCount", np.array([3], np.int32)),
    ]
    span = [_p("LocalStart", 0, kind="KTime"), _p("LocalStop", KTIME, kind="KTime")]
    objects += [
        _n("AnimationStack", 3, "Take\x00\x01AnimStack", "", children=[_n("Properties70", children=span)]),
        _n("AnimationLayer", 4, "Base\x00\x01AnimLayer", ""),
        _n("AnimationCurveNode", 5, "R\x00\x01AnimCurveNode", ""),
        _n("AnimationCurve", 6, "\x00\x01AnimCurve", "", children=keys),
    ]
    links += [_n("C", "OO", 4, 3), _n("C", "OO", 5, 4), _n("C", "OP", 5, 10**6 + min(1, n - 1), "Lcl Rotation"), _n("C", "OP", 6, 5, "d|X")]
    return [
        _n("FBXHeaderExtension", children=[_n("FBXHeaderVersion", 1003), _n("FBXVersion", 7400)]),
        _n("GlobalSettings", children=[_n("Version", 1000), _n("Properties70", children=settings)]),
        _n("Objects", children=objects),
        _n("Connections", children=links),
    ]


# ------------------------------------------------------------------------------ glTF documents


_GLB_JSON, _GLB_BIN = 0x4E4F534A, 0x004E4942
_COMPONENT_SIZE = {5120: 1, 5121: 1, 5122: 2, 5123: 2, 5125: 4, 5126: 4}
_TYPE_WIDTH = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT2": 4, "MAT3": 9, "MAT4": 16}


def _glb_split(data: bytes) -> tuple[dict, bytes]:
    """(JSON, BIN chunk) of a well-formed .glb."""
    n = struct.unpack_from("<I", data, 12)[0]
    return json.loads(data[20 : 20 + n]), data[28 + n :]


def _glb(raw: dict, blob: bytes) -> bytes:
    """A .glb of the JSON document and its BIN chunk (NaN and Infinity written as Python's json does)."""
    text = json.dumps(raw, separators=(",", ":")).encode()
    text += b" " * (-len(text) % 4)
    blob += bytes(-len(blob) % 4)
    chunks = struct.pack("<II", len(text), _GLB_JSON) + text + struct.pack("<II", len(blob), _GLB_BIN) + blob
    return b"glTF" + struct.pack("<II", 2, 12 + len(chunks)) + chunks


def _gltf_text(raw: dict, blob: bytes) -> bytes:
    """A .gltf of the document, its one buffer a base64 data URI, one JSON value per line."""
    raw = {**raw, "buffers": [{"byteLength": len(blob), "uri": "data:application/octet-stream;base64," + base64.b64encode(blob).decode()}]}
    return json.dumps(raw, indent=1).encode()


def _gltf_compact(glb: bytes, keys: int | None = None) -> tuple[dict, bytes]:
    """A .glb's skeleton and animations alone: no meshes, materials or images, each accessor the
    skins and animations read in a bufferView of its own; with `keys`, the animations cut to the
    span of the first `keys` keys of their longest channel."""
    raw, blob = _glb_split(glb)
    views, accessors = raw["bufferViews"], raw["accessors"]
    samplers = [s for a in raw["animations"] for s in a["samplers"]]

    def data(i: int, count: int | None = None) -> bytes:
        acc = accessors[i]
        assert "sparse" not in acc and "bufferView" in acc
        view = views[acc["bufferView"]]
        item = _COMPONENT_SIZE[acc["componentType"]] * _TYPE_WIDTH[acc["type"]]
        assert view.get("byteStride", item) == item
        start = view.get("byteOffset", 0) + acc.get("byteOffset", 0)
        return blob[start : start + item * (acc["count"] if count is None else count)]

    counts = {}
    if keys is not None:
        times = {s["input"]: np.frombuffer(data(s["input"]), "<f4") for s in samplers}
        cut = max(times.values(), key=len)[keys - 1]
        for s in samplers:
            n = max(1, int(np.sum(times[s["input"]] <= cut)))
            counts[s["input"]] = n
            counts[s["output"]] = n * (3 if s.get("interpolation") == "CUBICSPLINE" else 1)
    used = sorted({s["inverseBindMatrices"] for s in raw["skins"] if "inverseBindMatrices" in s} | set(counts)
                  | {s[k] for s in samplers for k in ("input", "output")})
    new_blob, new_views, new_accessors = bytearray(), [], []
    for i in used:
        acc = {**accessors[i], "count": counts.get(i, accessors[i]["count"]), "bufferView": len(new_views), "byteOffset": 0}
        chunk = data(i, acc["count"])
        new_blob.extend(bytes(-len(new_blob) % 4))
        new_views.append({"buffer": 0, "byteOffset": len(new_blob), "byteLength": len(chunk)})
        new_blob.extend(chunk)
        if i in {s["input"] for s in samplers}:
            t = np.frombuffer(chunk, "<f4")
            acc.update(min=[float(t.min())], max=[float(t.max())])
        new_accessors.append(acc)
    index = {old: new for new, old in enumerate(used)}
    for skin in raw["skins"]:
        if "inverseBindMatrices" in skin:
            skin["inverseBindMatrices"] = index[skin["inverseBindMatrices"]]
    for s in samplers:
        s["input"], s["output"] = index[s["input"]], index[s["output"]]
    for node in raw["nodes"]:
        node.pop("mesh", None)
        node.pop("skin", None)
    for key in ("meshes", "materials", "textures", "images", "samplers"):
        raw.pop(key, None)
    raw.update(bufferViews=new_views, accessors=new_accessors, buffers=[{"byteLength": len(new_blob)}])
    return raw, bytes(new_blob)


def _gltf_tree(n: int, chain: bool) -> tuple[dict, bytes]:
    """A glTF document of n nodes 0.1 m apart (one chain, or a root with n - 1 children), all
    joints of one skin, and an animation turning node 1 about X by 0, 45 and 90 degrees over 1 s."""
    nodes = [{"name": f"j{i}", "translation": [0.0, 0.0 if i == 0 else 0.1, 0.0]} for i in range(n)]
    for i in range(1, n):
        nodes[i - 1 if chain else 0].setdefault("children", []).append(i)
    times = np.array([0.0, 0.5, 1.0], "<f4")
    half = np.radians([0.0, 22.5, 45.0])
    rotations = np.stack([np.sin(half), 0 * half, 0 * half, np.cos(half)], axis=1).astype("<f4")
    raw = {
        "asset": {"version": "2.0"},
        "scene": 0,
        "scenes": [{"nodes": [0]}],
        "nodes": nodes,
        "skins": [{"joints": list(range(n))}],
        "animations": [{"channels": [{"sampler": 0, "target": {"node": min(1, n - 1), "path": "rotation"}}],
                        "samplers": [{"input": 0, "output": 1, "interpolation": "LINEAR"}]}],
        "accessors": [
            {"bufferView": 0, "componentType": 5126, "count": 3, "type": "SCALAR", "min": [0.0], "max": [1.0]},
            {"bufferView": 0, "byteOffset": 12, "componentType": 5126, "count": 3, "type": "VEC4"},
        ],
        "bufferViews": [{"buffer": 0, "byteLength": 60}],
        "buffers": [{"byteLength": 60}],
    }
    return raw, times.tobytes() + rotations.tobytes()


# ------------------------------------------------------------------------------ random mutations

_NUMBER = re.compile(rb"-?\d*\.?\d+(?:[eE][-+]?\d+)?")
_EXTREMES = [b"0", b"-1", b"-7.5", b"1e-300", b"5e-324", b"1e300", b"1e308", b"-1e308", b"1e9", b"12345678901234567890"]
_NON_FINITE = {"json": [b"NaN", b"Infinity", b"-Infinity", b"1" + b"0" * 400], "text": [b"nan", b"inf", b"-inf"]}


def _flip(rng, b: bytes) -> tuple[str, bytes]:
    k = int(rng.integers(1, 6))
    out = bytearray(b)
    at = sorted(int(i) for i in rng.integers(0, len(b), k))
    for i in at:
        out[i] ^= int(rng.integers(1, 256))
    return f"{k} byte flips at {at}", bytes(out)


def _truncate(rng, b: bytes) -> tuple[str, bytes]:
    n = int(rng.integers(0, len(b)))
    return f"truncated to {n} bytes", b[:n]


def _number(rng, b: bytes, spellings: list[bytes]) -> tuple[str, bytes]:
    found = list(_NUMBER.finditer(b))
    if not found:
        return "no number to replace", b
    m = found[int(rng.integers(len(found)))]
    new = spellings[int(rng.integers(len(spellings)))]
    return f"number {m.group().decode()!r} at byte {m.start()} -> {new[:24].decode()}", b[: m.start()] + new + b[m.end() :]


def _lines(rng, b: bytes) -> tuple[str, bytes]:
    lines = b.split(b"\n")
    i = int(rng.integers(len(lines)))
    op = ("deleted", "duplicated", "swapped with the next")[int(rng.integers(3))]
    if op == "deleted":
        del lines[i]
    elif op == "duplicated":
        lines.insert(i, lines[i])
    elif i + 1 < len(lines):
        lines[i], lines[i + 1] = lines[i + 1], lines[i]
    return f"line {i + 1} {op}", b"\n".join(lines)


def _tokens(rng, b: bytes) -> tuple[str, bytes]:
    parts = re.split(rb"(\s+)", b)
    words = [i for i in range(0, len(parts), 2) if parts[i]]
    if not words:
        return "no token to change", b
    i = words[int(rng.integers(len(words)))]
    word = parts[i][:24].decode(errors="replace")
    if rng.random() < 0.5:
        parts[i] = b""
        return f"token {word!r} deleted", b"".join(parts)
    parts[i] = parts[i] + b" " + parts[i]
    return f"token {word!r} duplicated", b"".join(parts)


def _garbage(rng, b: bytes) -> tuple[str, bytes]:
    at, n = int(rng.integers(0, len(b))), int(rng.integers(1, 64))
    return f"{n} random bytes inserted at {at}", b[:at] + rng.bytes(n) + b[at:]


_INTS = [0, 1, -1, 2**31 - 1, -(2**31), 2**40, 2**63 - 1]
_FLOATS = [float("nan"), float("inf"), -float("inf"), 0.0, -1.0, 1e-300, 5e-324, 1e9, 1e30, 1e300]
_FBX_RANGE = {"Y": 2**15, "I": 2**31, "L": 2**63, "b": 2**7, "i": 2**31, "l": 2**63}


def _slots(nodes: list):
    """(sibling list, index) of every node of an FBX tree."""
    for i, n in enumerate(nodes):
        yield nodes, i
        yield from _slots(n[2])


def _fbx_value(rng, b: bytes) -> tuple[str, bytes]:
    """One node of a binary FBX file deleted or duplicated, or one of its values (or one element
    of an array) changed; the file re-encoded, so it stays well-formed."""
    version, nodes = _fbx_parsed(b)
    nodes = _fbx_copy(nodes)
    slots = list(_slots(nodes))
    siblings, i = slots[int(rng.integers(len(slots)))]
    name, props, _ = node = siblings[i]
    op = int(rng.integers(4))
    if op == 0 or not props:
        if rng.random() < 0.5:
            del siblings[i]
            return f"node {name!r} #{i} deleted", _fbx_binary(nodes, version)
        siblings.insert(i, node)
        return f"node {name!r} #{i} duplicated", _fbx_binary(nodes, version)
    k = int(rng.integers(len(props)))
    code, old = props[k]
    pick = lambda options: options[int(rng.integers(len(options)))]
    if code in _FBX_ARRAYS:
        if len(old) and rng.random() < 0.7:
            j = int(rng.integers(len(old)))
            top = _FBX_RANGE.get(code)
            new_value = pick(_FLOATS) if top is None else pick([v for v in _INTS if -top <= v < top])
            new = old.copy()
            new[j] = new_value
            what = f"element {j} of {len(old)} -> {new_value}"
        else:
            new = old[: int(rng.integers(len(old) + 1))] if len(old) else np.concatenate([old, old])
            what = f"array of {len(old)} cut to {len(new)}"
    elif code in "SR":
        new = pick([b"", b"x" * 300, rng.bytes(8), old + b"\x00\x01Model", old[::-1]])
        what = f"{_short_bytes(old)} -> {_short_bytes(new)}"
    elif code == "C":
        new, what = not old, f"{old} -> {not old}"
    else:
        top = _FBX_RANGE.get(code)
        new = pick(_FLOATS) if top is None else pick([v for v in _INTS + [old + 1, old - 1, old * 1000] if -top <= v < top])
        what = f"{old!r} -> {new!r}"
    props[k] = (code, new)
    return f"node {name!r} value {k} ({code}): {what}", _fbx_binary(nodes, version)


def _short_bytes(b: bytes) -> str:
    return repr(b[:24]) + ("..." if len(b) > 24 else "")


def _fbx_field(rng, b: bytes) -> tuple[str, bytes]:
    """One length field or type code of a binary FBX file's records set to another number."""
    fields = _fbx_fields(b)
    at, size, label = fields[int(rng.integers(len(fields)))]
    old, top = int.from_bytes(b[at : at + size], "little"), 2 ** (8 * size) - 1
    new = [0, 1, old - 1, old + 1, old * 2, old // 2, top, top // 2][int(rng.integers(8))] % (top + 1)
    return f"{label} at byte {at}: {old} -> {new}", b[:at] + new.to_bytes(size, "little") + b[at + size :]


_JSON_VALUES = [-1, 0, 1, 2**31, 2**53 + 1, 10**30, 0.5, -1e308, 1e308, float("nan"), float("inf"), "", "x", None, True, [], {}]


def _json_value(rng, b: bytes) -> tuple[str, bytes]:
    """One value of a glTF file's JSON (of a .glb's JSON chunk) deleted, duplicated or replaced
    by another number or type; the file re-encoded, so the JSON stays well-formed."""
    glb = b[:4] == b"glTF"
    raw, blob = _glb_split(b) if glb else (json.loads(b), b"")
    slots = []

    def walk(v, where: str) -> None:
        for k, x in v.items() if isinstance(v, dict) else enumerate(v):
            slots.append((v, k, f"{where}/{k}"))
            if isinstance(x, (dict, list)):
                walk(x, f"{where}/{k}")

    walk(raw, "")
    container, key, where = slots[int(rng.integers(len(slots)))]
    old, op = container[key], int(rng.integers(4))
    if op == 0:
        del container[key]
        what = "deleted"
    elif op == 1 and isinstance(container, list):
        container.insert(key, copy.deepcopy(old))
        what = "duplicated"
    else:
        options = _JSON_VALUES + ([old + 1, old - 1, old * 1000] if isinstance(old, int) and not isinstance(old, bool) else [])
        new = options[int(rng.integers(len(options)))]
        container[key] = new
        what = f"{json.dumps(old)[:24]} -> {json.dumps(new)[:24]}"
    return f"JSON {where} {what}", _glb(raw, blob) if glb else json.dumps(raw, indent=1).encode()


def mutate(rng: np.random.Generator, base: Case) -> Case:
    """One random mutation of one file of `base` (for DeepMimic, the character or the clip)."""
    name = list(base.files)[int(rng.integers(len(base.files)))]
    content = base.files[name]
    spellings = _EXTREMES + _NON_FINITE["json" if base.fmt in ("deepmimic", "gltf") else "text"]
    ops: list[Callable] = [_flip, _truncate, lambda r, c: _number(r, c, spellings), _lines, _tokens, _garbage]
    if base.fmt == "fbx" and content.startswith(_FBX_MAGIC):  # well-formed files with one change, more often
        ops += [_fbx_value] * 3 + [_fbx_field] * 2
    elif base.fmt == "gltf":
        ops += [_json_value] * 3
    what, new = ops[int(rng.integers(len(ops)))](rng, content)
    if rng.random() < 0.2:  # a second, independent change now and then
        more, new = _number(rng, new, spellings)
        what = f"{what}; {more}"
    return _variant(base, f"{name}: {what}", {name: new})


# ------------------------------------------------------------------------------ fixed pathological files


def _replace(case: Case, name: str, old: bytes, new: bytes, what: str) -> Case:
    """`case` with the first `old` in file `name` replaced by `new`."""
    content = case.files[name]
    assert old in content, (name, old)
    return _variant(case, what, {name: content.replace(old, new, 1)})


def _bvh_tree(n: int, chain: bool, frames: int = 3, seed: int = 0) -> bytes:
    """A BVH of n joints, 0.1 apart: one chain (each joint the child of the last) or a root with
    n - 1 children, its frames random rotations of up to 30 degrees."""
    root = "ROOT j0\n{\nOFFSET 0 0 0\nCHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation\n"
    joint = "JOINT j{}\n{{\nOFFSET 0 0.1 0\nCHANNELS 3 Zrotation Xrotation Yrotation\n"
    site = "End Site\n{\nOFFSET 0 0.1 0\n}\n"
    if chain:
        body = root + "".join(joint.format(i) for i in range(1, n)) + site + "}\n" * n
    else:
        body = root + "".join(joint.format(i) + site + "}\n" for i in range(1, n)) + "}\n"
    rng = np.random.default_rng(seed)
    values = np.concatenate([np.zeros((frames, 6)), rng.uniform(-30, 30, (frames, 3 * (n - 1)))], axis=1)
    rows = "\n".join(" ".join(f"{v:.2f}" for v in row) for row in values)
    return f"HIERARCHY\n{body}MOTION\nFrames: {frames}\nFrame Time: 0.033333\n{rows}\n".encode()


def fixed_bvh(base: Case) -> list[Case]:
    n = "walk.bvh"
    cases = [
        _variant(base, f"{'chain' if chain else 'root with children'}, {k} joints", {n: _bvh_tree(k, chain)})
        for k, chain in ((10_000, True), (129, True), (60, True), (10_000, False), (513, False), (100, False))
    ]
    for v in (b"1000000000", b"9" * 5000, b"100000"):
        cases.append(_replace(base, n, b"Frames: 12", b"Frames: " + v, f"Frames: {v[:20].decode()}"))
    for v in (b"1e300", b"1e-300", b"5e-324", b"0.0001", b"2", b"0.001"):
        cases.append(_replace(base, n, b"Frame Time: 0.083333", b"Frame Time: " + v, f"Frame Time: {v.decode()}"))
    for v in (b"-1e308", b"1e300", b"1e9", b"1e-300"):
        cases.append(_replace(base, n, b"OFFSET 0.00000 0.00000 0.00000", b"OFFSET 0 " + v + b" 0", f"Hips OFFSET y {v.decode()}"))
        cases.append(_replace(base, n, b"\n5.2300 ", b"\n" + v + b" ", f"root x position {v.decode()} in frame 0"))
    cases += [
        _replace(base, n, b"CHANNELS 3", b"CHANNELS 999999999", "CHANNELS 999999999"),
        _replace(base, n, b"CHANNELS 3", b"CHANNELS 7", "CHANNELS 7"),
        _variant(base, "empty file", {n: b""}),
        _variant(base, "UTF-16 text", {n: base.files[n].decode().encode("utf-16")}),
    ]
    cases += [_variant(base, f"scale={s}", {}, scale=s) for s in (0.0, -1.0, float("nan"), float("inf"), 1e12)]
    return cases


def _usd_tree(n: int, chain: bool) -> bytes:
    """A Y-up stage: a Skeleton of n joints 2 units apart (one chain, or a root with n - 1 children)
    and a SkelAnimation turning the second joint over 10 time codes."""
    tokens = ["r"]
    for i in range(1, n):
        tokens.append(f"{tokens[-1]}/j" if chain else f"r/c{i}")
    rest = ", ".join(f"((1,0,0,0),(0,1,0,0),(0,0,1,0),(0,{0 if i == 0 else 2},0,1))" for i in range(n))
    joints = ", ".join(f'"{t}"' for t in tokens)
    return f"""#usda 1.0
(
    metersPerUnit = 0.01
    upAxis = "Y"
)
def SkelRoot "Model"
{{
    def Skeleton "Skel" (prepend apiSchemas = ["SkelBindingAPI"])
    {{
        uniform token[] joints = [{joints}]
        uniform matrix4d[] restTransforms = [{rest}]
        def SkelAnimation "Anim" {{
            uniform token[] joints = ["{tokens[1]}"]
            float3[] translations = [(0,2,0)]
            quatf[] rotations.timeSamples = {{ 1: [(1,0,0,0)], 10: [(0.7071,0.7071,0,0)] }}
            half3[] scales = [(1,1,1)]
        }}
        rel skel:animationSource = </Model/Skel/Anim>
    }}
}}
""".encode()


def fixed_usd(base: Case) -> list[Case]:
    n = "arm.usda"
    cases = [
        _variant(base, f"{'chain' if chain else 'root with children'}, {k} joints", {n: _usd_tree(k, chain)})
        for k, chain in ((2000, True), (200, True), (40, True), (10_000, False), (100, False))
    ]
    for v in (b"0", b"-1", b"nan", b"inf", b"1e-30", b"1e30"):
        cases.append(_replace(base, n, b"metersPerUnit = .01", b"metersPerUnit = " + v, f"metersPerUnit {v.decode()}"))
    for v in (b"1e-9", b"1e12", b"0", b"-24", b"1000"):
        cases.append(_replace(base, n, b"upAxis = 'Y'", b"upAxis = 'Y'\n    timeCodesPerSecond = " + v, f"timeCodesPerSecond {v.decode()}"))
    for v in (b"1000000000", b"1e15", b"1e300", b"1.000000000001", b"1.1", b"-1e9"):
        cases.append(_replace(base, n, b"10: [(0.7071", v + b": [(0.7071", f"last time sample at {v.decode()}"))
    hand_rest = b"(0,0,2,1))\n        ]\n\n        def SkelAnimation"  # the last restTransforms matrix
    for v in (b"1e308", b"-1e308", b"1e9", b"nan", b"1e-300"):
        cases.append(_replace(base, n, hand_rest, hand_rest.replace(b"(0,0,2,1)", b"(0,0," + v + b",1)"), f"Hand rest z {v.decode()}"))
    no_rest = _replace(base, n, b"uniform matrix4d[] restTransforms", b"uniform matrix4d[] unusedTransforms", "no restTransforms")
    elbow_bind = b"((1,0,0,0),(0,1,0,0),(0,0,1,0),(0,0,2,1)),\n            ((1,0,0,0),(0,1,0,0),(0,0,1,0),(0,0,4,1))"
    cases += [
        _replace(base, n, b"(0,0,2,1)),\n            ((1,0,0,0)", b"(0,0,2,1e9)),\n            ((1,0,0,0)", "Elbow rest w 1e9 (a scale)"),
        _replace(base, n, b"uniform matrix4d[] restTransforms", b"uniform float[] restTransforms", "restTransforms typed float[]"),
        no_rest,
        _replace(no_rest, n, elbow_bind, b"((0,0,0,0),(0,0,0,0),(0,0,0,0),(0,0,0,0))" + elbow_bind[elbow_bind.index(b"),\n") + 1 :],
                 "no restTransforms, singular Elbow bindTransforms"),
        _replace(base, n, b'uniform token[] joints = ["Shoulder"', b'uniform int[] joints = [1', "joints typed int[]"),
        _replace(base, n, b"half3[] scales = [(1,1,1)]", b"half3[] scales = [(0,0,0)]", "zero joint scale"),
        _replace(base, n, b"float3[] translations = [(0,0,2)]", b"float3[] translations = [(0,0,1e30)]", "translation 1e30"),
        _variant(base, "binary garbage", {n: np.random.default_rng(1).bytes(4096)}),
        _variant(base, "usda header, then garbage", {n: b"#usda 1.0\n" + np.random.default_rng(2).bytes(2048)}),
        _variant(base, "UTF-16 text", {n: base.files[n].decode().encode("utf-16")}),
    ]
    # Layers outside the stage's folder, which pxr would open itself: refused before it does.
    for v in OUTSIDE:
        cases.append(_replace(base, n, b"upAxis = 'Y'", b"upAxis = 'Y'\n    subLayers = [@" + v.encode() + b"@]", f"subLayer {v}"))
    cases.append(_replace(base, n, b'def SkelRoot "Model" (', b'def SkelRoot "Model" (\n    references = @/etc/passwd@</X>', "reference /etc/passwd"))
    return cases


def _dm_tree(n: int, parent_of: Callable[[int], int]) -> list[dict]:
    """DeepMimic joints 0..n-1 (0 the root, the others spherical, 0.1 m apart) under `parent_of`."""
    return [{"ID": i, "Name": f"j{i}", "Type": "none" if i == 0 else "spherical", "Parent": parent_of(i), "AttachY": 0.1} for i in range(n)]


def fixed_deepmimic(base: Case) -> list[Case]:
    c, m = "humanoid3d.txt", "walk.txt"
    clip, char = json.loads(base.files[m]), json.loads(base.files[c])

    def character(what: str, joints: list[dict]) -> Case:
        """A character of bare joints and a 3-frame clip of it in the rest pose."""
        frame = [0.033332, 0, 0.9, 0, 1, 0, 0, 0] + [1, 0, 0, 0] * (len(joints) - 1)
        files = {c: json.dumps({"Skeleton": {"Joints": joints}}).encode(), m: json.dumps({"Loop": "none", "Frames": [frame] * 3}).encode()}
        return _variant(base, what, files)

    def frames(what: str, edit: Callable[[list], list]) -> Case:
        return _variant(base, what, {m: json.dumps({**clip, "Frames": edit(clip["Frames"])}).encode()})

    def dt(k: int, v: float) -> Callable[[list], list]:
        return lambda fs: [[v] + f[1:] if i == k else f for i, f in enumerate(fs)]

    def edited(what: str, section: str, index: int, key: str, value: float) -> Case:
        """The character with one key of one joint ("Joints") or body ("BodyDefs") set to `value`."""
        entries = char["Skeleton"]["Joints"] if section == "Joints" else char["BodyDefs"]
        entries = [dict(e, **{key: value}) if i == index else e for i, e in enumerate(entries)]
        data = {**char, "Skeleton": {"Joints": entries}} if section == "Joints" else {**char, "BodyDefs": entries}
        return _variant(base, what, {c: json.dumps(data).encode()})

    cases = [
        character("chain, 10,000 joints", _dm_tree(10_000, lambda i: i - 1)),
        character("chain, 200 joints", _dm_tree(200, lambda i: i - 1)),
        character("chain, 30 joints", _dm_tree(30, lambda i: i - 1)),
        character("root with 10,000 children", _dm_tree(10_000, lambda i: 0 if i else -1)),
        character("a 100-joint Parent cycle", _dm_tree(101, lambda i: -1 if i == 0 else (i % 100) + 1)),
    ]
    cases += [frames(f"dt {v:g} in frame 3", dt(3, v)) for v in (1e6, 1e308, 1e-300, 5e-324, 1e-4, 2.0, -1.0, 0.0)]
    cases += [
        frames("last dt 1e308", dt(9, 1e308)),
        frames("one frame, dt 1e-300", lambda fs: [[1e-300] + fs[0][1:]]),
        frames("one frame, dt 0", lambda fs: [[0.0] + fs[0][1:]]),
        frames("root x 1e5 m", lambda fs: [[f[0], 1e5] + f[2:] for f in fs]),
        _variant(base, "100,000-deep JSON motion", {m: b"[" * 100_000 + b"]" * 100_000}),
        _variant(base, "100,000-deep JSON character", {c: b'{"Skeleton": ' + b"[" * 100_000 + b"]" * 100_000 + b"}"}),
        _replace(base, m, b"0.033332", b"1" + b"0" * 400, "integer of 400 digits in a frame"),
        _variant(base, "binary garbage character", {c: np.random.default_rng(3).bytes(4096)}),
        _replace(base, c, b'"root"', b'"r\xf6ot"', "Latin-1 byte in the character"),
        _variant(base, "UTF-16 clip", {m: base.files[m].decode().encode("utf-16")}),
    ]
    # BodyDefs 3 is right_hip's capsule, 5 right_ankle's box; joint 4 is right_knee.
    bodies = (("Param0", 3, -0.1), ("Param0", 3, 0.0), ("Param0", 3, 1e308), ("Param1", 3, float("nan")), ("Param2", 5, -1.0), ("AttachX", 3, -1e308))
    for key, index, v in bodies:
        cases.append(edited(f"BodyDefs {index} {key} {v:g}", "BodyDefs", index, key, v))
    for key, v in (("AttachY", -1e308), ("AttachY", 1e300), ("AttachY", 1e5), ("AttachThetaX", 1e300), ("AttachY", 1e-300)):
        cases.append(edited(f"right_knee {key} {v:g}", "Joints", 4, key, v))
    cases.append(edited(FLOOR_NAME, "Joints", 2, "Name", "floor"))
    return cases


@contextlib.contextmanager
def _recursion_limit(limit: int):
    """Python's recursion limit raised to `limit` (for writing deeply nested test files)."""
    old = sys.getrecursionlimit()
    sys.setrecursionlimit(max(old, limit))
    try:
        yield
    finally:
        sys.setrecursionlimit(old)


def fixed_fbx(binary: Case, ascii: Case) -> list[Case]:
    """Edits of the shortened Blender walk (binary unless said), generated skeletons, damaged
    records and ASCII text."""
    _, walk = _fbx_parsed(binary.files[binary.rig])

    def doc(what: str, nodes: list, text: bool = False, version: int = 7400) -> Case:
        base = ascii if text else binary
        return _variant(base, what, {base.rig: _fbx_ascii(nodes) if text else _fbx_binary(nodes, version)})

    def edited(what: str, *edits: Callable[[list], object], text: bool = False) -> Case:
        nodes = _fbx_copy(walk)
        for edit in edits:
            edit(nodes)
        return doc(what, nodes, text)

    def patched(what: str, label: str, value: int) -> Case:
        """The binary walk with the first length field (or type code) `label` set to `value`."""
        data = bytearray(binary.files[binary.rig])
        at, size, _ = next(f for f in _fbx_fields(binary.files[binary.rig]) if f[2] == label)
        data[at : at + size] = value.to_bytes(size, "little")
        return _variant(binary, what, {binary.rig: bytes(data)})

    def objects(nodes: list, kind: str) -> list:
        return [o for o in next(n for n in nodes if n[0] == "Objects")[2] if o[0] == kind]

    def links(nodes: list) -> list:
        return next(n for n in nodes if n[0] == "Connections")[2]

    def model_id(nodes: list, name: str) -> int:
        return _fbx_object(nodes, "Model", name)[1][0][1]

    def settings(nodes: list):
        return next(n for n in nodes if n[0] == "GlobalSettings")

    def stack(nodes: list):
        return objects(nodes, "AnimationStack")[0]

    def hips(nodes: list):
        return _fbx_object(nodes, "Model", "Hips")

    def armature(nodes: list):
        return _fbx_object(nodes, "Model", "cmu_131_01_walk")

    def setp(owner: Callable[[list], tuple], name: str, *values) -> Callable[[list], None]:
        """An edit setting the values of owner's Properties70 entry `name` (their types kept)."""

        def edit(nodes: list) -> None:
            entry = _fbx_p(owner(nodes), name)
            entry[1][4:] = [(c, v) for (c, _), v in zip(entry[1][4:], values)]

        return edit

    def addp(owner: Callable[[list], tuple], entry: tuple) -> Callable[[list], None]:
        return lambda nodes: _fbx_child(owner(nodes), "Properties70")[2].append(entry)

    def arrays(kind: str, name: str, change: Callable[[np.ndarray], np.ndarray], first: int | None = 1) -> Callable[[list], None]:
        """An edit changing array (or number) `name` of the first `first` (None: all) objects of `kind`."""

        def edit(nodes: list) -> None:
            for o in objects(nodes, kind)[:first]:
                for entry in _fbx_all(o[2]):
                    if entry[0] == name:
                        code, v = entry[1][0]
                        entry[1][0] = (code, np.asarray(change(v.copy()), v.dtype) if isinstance(v, np.ndarray) else type(v)(change(v)))

        return edit

    def keys(name: str, change: Callable[[np.ndarray], np.ndarray], first: int | None = 1) -> Callable[[list], None]:
        return arrays("AnimationCurve", name, change, first)

    def drop(*names: str) -> Callable[[list], None]:
        """An edit deleting top-level sections, or the Objects entries of a kind ("Objects/Pose")."""

        def edit(nodes: list) -> None:
            for name in names:
                section, _, kind = name.partition("/")
                if not kind:
                    nodes[:] = [n for n in nodes if n[0] != section]
                else:
                    owner = next(n for n in nodes if n[0] == section)
                    owner[2][:] = [o for o in owner[2] if o[0] != kind and (o[1][2][1] if len(o[1]) > 2 else b"") != kind.encode()]

        return edit

    def reparent(child: str, parent: Callable[[list], int]) -> Callable[[list], None]:
        """An edit making the Model `child` the child of the object with id parent(nodes)."""

        def edit(nodes: list) -> None:
            cid, models = model_id(nodes, child), {o[1][0][1] for o in objects(nodes, "Model")} | {0}
            link = next(c for c in links(nodes) if c[1][0][1] == b"OO" and c[1][1][1] == cid and c[1][2][1] in models)
            link[1][2] = ("L", parent(nodes))

        return edit

    def relink(kind: bytes, position: int, new_id: int, only: Callable[[list], set] | None = None) -> Callable[[list], None]:
        """An edit pointing end `position` (1 child, 2 parent) of every `kind` ("OO", "OP")
        connection (whose child is in only(nodes)) at `new_id`."""

        def edit(nodes: list) -> None:
            ids = only(nodes) if only else None
            for c in links(nodes):
                if c[1][0][1] == kind and (ids is None or c[1][1][1] in ids):
                    c[1][position] = ("L", new_id)

        return edit

    def first_child(nodes: list) -> int:
        models = {o[1][0][1] for o in objects(nodes, "Model")}
        hid = model_id(nodes, "Hips")
        return next(c[1][1][1] for c in links(nodes) if c[1][0][1] == b"OO" and c[1][2][1] == hid and c[1][1][1] in models)

    def leaf(nodes: list) -> int:
        models = {o[1][0][1] for o in objects(nodes, "Model")}
        parents = {c[1][2][1] for c in links(nodes) if c[1][0][1] == b"OO" and c[1][1][1] in models}
        return next(o[1][0][1] for o in objects(nodes, "Model")[::-1] if o[1][0][1] not in parents)

    def bones(nodes: list) -> set:
        return {o[1][0][1] for o in objects(nodes, "Model") if o[1][2][1] == b"LimbNode"}

    nan, inf = float("nan"), float("inf")
    cases = [
        doc(f"{'chain' if chain else 'root with children'}, {k:,} bones", _fbx_skeleton(k, chain))
        for k, chain in ((10_000, True), (129, True), (60, True), (10_000, False), (513, False), (100, False))
    ]
    cases.append(doc("ASCII chain, 2,000 bones", _fbx_skeleton(2000, True), text=True))
    for v in (0.0, -1.0, nan, inf, 1e-30, 1e30):
        cases.append(edited(f"UnitScaleFactor {v:g}", setp(settings, "UnitScaleFactor", v)))
    cases.append(edited("ASCII, UnitScaleFactor nan", setp(settings, "UnitScaleFactor", nan), text=True))
    cases += [
        edited("UpAxis 7", setp(settings, "UpAxis", 7)),
        edited("UpAxis = FrontAxis", setp(settings, "UpAxis", 2)),
        edited("UpAxisSign 0", setp(settings, "UpAxisSign", 0)),
        edited("CoordAxisSign -1 (left-handed)", setp(settings, "CoordAxisSign", -1)),
        edited("TimeMode 999", setp(settings, "TimeMode", 999)),
        edited("TimeMode -1", setp(settings, "TimeMode", -1)),
    ]
    for v in (0.0, -1.0, nan, 1e9, 1e-9):
        cases.append(edited(f"CustomFrameRate {v:g}", setp(settings, "CustomFrameRate", v)))
    for what, v in (("1e6 s", KTIME * 10**6), ("2^63 - 1 ticks", 2**63 - 1), ("-1 s", -KTIME), ("0", 0)):
        cases.append(edited(f"stack LocalStop {what}", setp(stack, "LocalStop", v), setp(stack, "ReferenceStop", v)))
    cases.append(edited("stack LocalStart after LocalStop", addp(stack, _p("LocalStart", KTIME, kind="KTime"))))
    cases.append(edited("stack LocalStart -2^63", addp(stack, _p("LocalStart", -(2**63), kind="KTime"))))
    for v in (nan, inf, -inf, 1e30):
        cases.append(edited(f"key 5 of a curve {v:g}", keys("KeyValueFloat", lambda a, v=v: np.where(np.arange(len(a)) == 5, v, a))))
    cases.append(edited("ASCII, key 5 of a curve nan", keys("KeyValueFloat", lambda a: np.where(np.arange(len(a)) == 5, nan, a)), text=True))
    cases += [
        edited("key times decreasing", keys("KeyTime", lambda a: a[::-1])),
        edited("key times all 0 (duplicates)", keys("KeyTime", lambda a: 0 * a)),
        edited("key times negative", keys("KeyTime", lambda a: a - 10 * KTIME)),
        edited("last key time 2^62", keys("KeyTime", lambda a: np.where(np.arange(len(a)) == len(a) - 1, 2**62, a))),
        edited("every curve's key times decreasing", keys("KeyTime", lambda a: a[::-1], None)),
        edited("5 key times, 12 values", keys("KeyTime", lambda a: a[:5])),
        edited("no key values", keys("KeyValueFloat", lambda a: a[:0])),
        edited("no key times", keys("KeyTime", lambda a: a[:0])),
        edited("every curve empty", keys("KeyTime", lambda a: a[:0], None), keys("KeyValueFloat", lambda a: a[:0], None)),
        edited("KeyAttrRefCount 10^9", keys("KeyAttrRefCount", lambda a: a * 0 + 10**9)),
        edited("KeyAttrFlags all bits", keys("KeyAttrFlags", lambda a: a * 0 - 1, None)),
        edited("KeyAttrDataFloat NaN (tangents)", keys("KeyAttrDataFloat", lambda a: a * nan, None)),
    ]
    for v in (nan, 1e30, 1e9):
        cases.append(edited(f"Hips Lcl Translation x {v:g}", setp(hips, "Lcl Translation", v, 0.0, 0.0)))
    cases += [
        edited("Hips Lcl Scaling 0", setp(hips, "Lcl Scaling", 0.0, 0.0, 0.0)),
        edited("armature Lcl Scaling 0", setp(armature, "Lcl Scaling", 0.0, 0.0, 0.0)),
        edited("armature Lcl Scaling 1e12", setp(armature, "Lcl Scaling", 1e12, 1e12, 1e12)),
        edited("armature Lcl Scaling 1e-12", setp(armature, "Lcl Scaling", 1e-12, 1e-12, 1e-12)),
        edited("armature Lcl Scaling -1 (mirror)", setp(armature, "Lcl Scaling", -1.0, 1.0, 1.0)),
        edited("armature Lcl Rotation nan", setp(armature, "Lcl Rotation", nan, 0.0, 0.0)),
        edited("Hips RotationOrder 99", addp(hips, _n("P", "RotationOrder", "enum", "", "", 99))),
        edited("Hips PreRotation inf", addp(hips, _p("PreRotation", inf, 0.0, 0.0, kind="Vector3D"))),
        edited("Hips InheritType 99", setp(hips, "InheritType", 99)),
        edited(
            "Hips InheritType 2 (no scale inheritance), armature scaled 1e-12",
            setp(hips, "InheritType", 2),
            setp(armature, "Lcl Scaling", 1e-12, 1e-12, 1e-12),
        ),
        edited("bind pose matrices NaN", arrays("Pose", "Matrix", lambda a: a * nan)),
        edited("bind pose matrices 0", arrays("Pose", "Matrix", lambda a: a * 0)),
        edited("bind pose matrices of 3 numbers", arrays("Pose", "Matrix", lambda a: a[:3])),
        edited("bind pose nodes missing", arrays("Pose", "Node", lambda a: a * 0 + 424242)),
        edited("bind pose without poses", lambda nodes: objects(nodes, "Pose")[0][2].clear()),
        edited("cluster TransformLink NaN", arrays("Deformer", "TransformLink", lambda a: a * nan, None)),
        edited("cluster Indexes past the mesh", arrays("Deformer", "Indexes", lambda a: a + 2**30, None)),
        edited("no clusters", drop("Objects/Cluster")),
        edited("clusters' bones missing", relink(b"OO", 1, 424242, bones)),
        edited("curves' targets missing", relink(b"OP", 2, 424242)),
        edited("Hips parented to its child (a cycle)", reparent("Hips", first_child)),
        edited("Hips parented to a leaf below it (a cycle)", reparent("Hips", leaf)),
        edited("Hips parented to itself", reparent("Hips", lambda nodes: model_id(nodes, "Hips"))),
        edited("every connection twice", lambda nodes: links(nodes).extend(_fbx_copy(links(nodes)))),
        edited("no Connections", drop("Connections")),
        edited("no Objects", drop("Objects")),
        edited("no GlobalSettings", drop("GlobalSettings")),
        edited("no Definitions and no Takes", drop("Definitions", "Takes")),
        edited("no animation layer", drop("Objects/AnimationLayer")),
        edited("no animation curves", drop("Objects/AnimationCurve")),
        edited("no animation stack", drop("Objects/AnimationStack", "Takes")),
        doc("version 7500, 64-bit records", walk, version=7500),
        patched("first key times' array length 2^32 - 1", "'KeyTime' array's length", 2**32 - 1),
        patched("deflated Vertices' array length 2^31 - 1", "'Vertices' array's length", 2**31 - 1),
        patched("key times' encoding 2", "'KeyTime' array's encoding", 2),
        patched("raw key times marked deflated", "'KeyTime' array's encoding", 1),
        patched("key times' byte size 2^32 - 1", "'KeyTime' array's byte size", 2**32 - 1),
        patched("a Model name's string length 2^32 - 1", "'Model' string length", 2**32 - 1),
        patched("a Model's property count 2^32 - 1", "'Model' record's property count", 2**32 - 1),
        patched("Objects' end offset 0", "'Objects' record's end offset", 0),
        patched("Objects' end offset 2^32 - 1", "'Objects' record's end offset", 2**32 - 1),
        patched("Objects' end offset 27 (before it)", "'Objects' record's end offset", 27),
        patched("a P value's type code 'Z'", "'P' type code 'D'", ord("Z")),
    ]
    data = binary.files[binary.rig]
    for what, v in (("7500 with 32-bit records", 7500), ("0", 0), ("2^32 - 1", 2**32 - 1), ("100", 100)):
        cases.append(_variant(binary, f"version field {what}", {binary.rig: data[:23] + struct.pack("<I", v) + data[27:]}))
    for n in (27, 1000, len(data) // 2, len(data) - 200):
        cases.append(_variant(binary, f"truncated to {n:,} bytes", {binary.rig: data[:n]}))
    deep = ("Deep", [], [])
    for _ in range(9_999):
        deep = ("Deep", [], [deep])
    with _recursion_limit(20_000):
        cases.append(doc("10,000 nested records", walk + [deep]))
    text = ascii.files[ascii.rig]
    first_keys = re.search(rb"KeyTime: \*\d+", text).group()
    cases += [
        _variant(ascii, "ASCII, 100,000 nested braces", {ascii.rig: text + b"Deep: {\n" * 100_000 + b"}\n" * 100_000}),
        _variant(ascii, "ASCII, KeyTime: *999999999", {ascii.rig: text.replace(first_keys, b"KeyTime: *999999999", 1)}),
        _variant(ascii, "ASCII, a 4 MB string", {ascii.rig: text + b'Comment: "' + b"x" * 2**22 + b'"\n'}),
        _variant(ascii, "ASCII, a 4 MB number", {ascii.rig: text + b"Comment: " + b"9" * 2**22 + b"\n"}),
        _variant(ascii, "ASCII, UTF-16", {ascii.rig: text.decode().encode("utf-16")}),
        _variant(ascii, "ASCII, the header comment only", {ascii.rig: b"; FBX 7.4.0 project file\n"}),
        _variant(binary, "empty file", {binary.rig: b""}),
        _variant(binary, "binary magic, then garbage", {binary.rig: _FBX_MAGIC + np.random.default_rng(4).bytes(4096)}),
        _variant(binary, "binary garbage", {binary.rig: np.random.default_rng(5).bytes(4096)}),
    ]

    def media(nodes: list) -> None:
        """A Video and a Texture naming files outside the folder, which ufbx must not open."""
        names = [_n("FileName", "/dev/zero"), _n("RelativeFilename", "../../../../etc/passwd")]
        next(n for n in nodes if n[0] == "Objects")[2].extend([
            _n("Video", 990_001, "v\x00\x01Video", "Clip", children=[_n("Type", "Clip"), *names]),
            _n("Texture", 990_002, "t\x00\x01Texture", "", children=names),
        ])  # fmt: skip

    cases.append(edited("a Video and a Texture at /dev/zero and ../../../../etc/passwd", media))
    cases += [_variant(binary, f"scale={s}", {}, scale=s) for s in (0.0, -1.0, float("nan"), float("inf"), 1e12)]
    return cases


def fixed_gltf(glb: Case, text: Case, walk: Case) -> list[Case]:
    """Edits of CesiumMan's skeleton and animation (.glb unless said), generated node trees,
    damaged containers, buffers and JSON."""
    raw, blob = _glb_split(glb.files[glb.rig])
    # CesiumMan: node 0 "Z_UP" > 1 "Armature" (matrices) > 3, the root joint (TRS); accessors 0-3
    # the root's key times and its translation, rotation and scale keys (bufferViews 0-3).
    times_at, rotations_at = raw["bufferViews"][0]["byteOffset"], raw["bufferViews"][2]["byteOffset"]

    def doc(what: str, r: dict, b: bytes, as_text: bool = False) -> Case:
        base = text if as_text else glb
        return _variant(base, what, {base.rig: _gltf_text(r, b) if as_text else _glb(r, b)})

    def edited(what: str, edit: Callable[[dict, bytearray], object], as_text: bool = False) -> Case:
        r, b = copy.deepcopy(raw), bytearray(blob)
        edit(r, b)
        return doc(what, r, bytes(b), as_text)

    def setting(*path_value) -> Callable[[dict, bytearray], None]:
        """An edit setting JSON values: pairs of a path ("nodes/3/scale") and a value; the value
        None deletes the key."""

        def edit(r: dict, b: bytearray) -> None:
            for path, value in zip(path_value[::2], path_value[1::2]):
                *keys, last = [int(k) if k.isdigit() else k for k in path.split("/")]
                owner = functools.reduce(lambda o, k: o[k], keys, r)
                if value is None:
                    del owner[last]
                else:
                    owner[last] = value

        return edit

    def floats(at: int, values) -> Callable[[dict, bytearray], None]:
        """An edit writing float32 `values` into the buffer at byte `at`."""

        def edit(r: dict, b: bytearray) -> None:
            b[at : at + 4 * len(values)] = np.asarray(values, "<f4").tobytes()

        return edit

    def times(change: Callable[[np.ndarray], np.ndarray]) -> Callable[[dict, bytearray], None]:
        """An edit changing the root's 48 key times."""

        def edit(r: dict, b: bytearray) -> None:
            t = np.frombuffer(bytes(b[times_at : times_at + 192]), "<f4")
            b[times_at : times_at + 192] = np.asarray(change(t.astype(np.float64)), "<f4").tobytes()

        return edit

    def sparse(indices: list[int], count: int | None = None) -> Callable[[dict, bytearray], None]:
        """An edit giving the root's rotation keys a sparse substitution at `indices`."""

        def edit(r: dict, b: bytearray) -> None:
            at = len(b) + (-len(b) % 4)
            b.extend(bytes(at - len(b)) + np.asarray(indices, "<u4").tobytes() + np.tile([0, 0, 0, 1], len(indices)).astype("<f4").tobytes())
            r["bufferViews"] += [
                {"buffer": 0, "byteOffset": at, "byteLength": 4 * len(indices)},
                {"buffer": 0, "byteOffset": at + 4 * len(indices), "byteLength": 16 * len(indices)},
            ]
            r["buffers"][0]["byteLength"] = len(b)
            n = len(r["bufferViews"])
            r["accessors"][2]["sparse"] = {
                "count": len(indices) if count is None else count,
                "indices": {"bufferView": n - 2, "componentType": 5125},
                "values": {"bufferView": n - 1},
            }

        return edit

    nan, inf, n_nodes, n_accessors = float("nan"), float("inf"), len(raw["nodes"]), len(raw["accessors"])
    mirror = [-1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1]
    cases = [
        doc(f"{'chain' if chain else 'root with children'}, {k:,} joints", *_gltf_tree(k, chain))
        for k, chain in ((10_000, True), (129, True), (60, True), (10_000, False), (513, False), (100, False))
    ]
    cases += [
        doc(".gltf chain, 2,000 joints", *_gltf_tree(2000, True), as_text=True),
        edited("Z_UP node a child of a leaf joint (a cycle)", setting("nodes/7/children", [0])),
        edited("two nodes each other's child (a cycle below the root)", setting("nodes/7/children", [6])),
        edited("Armature a child of itself", setting("nodes/1/children", [1, 3, 2])),
        edited("node 5 a child of two nodes", setting("nodes/0/children", [1, 5])),
        edited("child index 22 (past the nodes)", setting("nodes/1/children", [3, n_nodes])),
        edited("child index -1", setting("nodes/1/children", [3, -1])),
        edited("child index 1.5", setting("nodes/1/children", [3, 1.5])),
        edited("children an object", setting("nodes/1/children", {"0": 3})),
        edited("skin joint 22 (past the nodes)", setting("skins/0/joints/5", n_nodes)),
        edited("skin joint -1", setting("skins/0/joints/5", -1)),
        edited("skin joint true", setting("skins/0/joints/5", True)),
        edited("skin joint 2.5", setting("skins/0/joints/5", 2.5)),
        edited("skin joint listed twice", setting("skins/0/joints/5", 3)),
        edited("skin joint the Z_UP node (above the root)", setting("skins/0/joints/5", 0)),
        edited("skin without joints", setting("skins/0/joints", [])),
        edited("skin joints a string", setting("skins/0/joints", "3")),
        edited("no skins", setting("skins", None)),
        edited("skins [5]", setting("skins", [5])),
        edited("a second skin of the same joints", lambda r, b: r["skins"].append(copy.deepcopy(r["skins"][0]))),
        edited("key times' count 10^9", setting("accessors/0/count", 10**9)),
        edited("key times' count 0", setting("accessors/0/count", 0)),
        edited("key times' count -1", setting("accessors/0/count", -1)),
        edited("key times' count 49 (one past the view)", setting("accessors/0/count", 49)),
        edited("key times' byteOffset 2^40", setting("accessors/0/byteOffset", 2**40)),
        edited("key times' byteOffset -4", setting("accessors/0/byteOffset", -4)),
        edited("bufferView past the buffer", setting("bufferViews/0/byteLength", len(blob) * 2)),
        edited("bufferView byteOffset -192", setting("bufferViews/1/byteOffset", -192)),
        edited("rotation keys' byteStride 1", setting("bufferViews/2/byteStride", 1)),
        edited("rotation keys' byteStride 2^31", setting("bufferViews/2/byteStride", 2**31)),
        edited("key times componentType 5130 (double)", setting("accessors/0/componentType", 5130)),
        edited("key times type MAT4", setting("accessors/0/type", "MAT4")),
        edited("rotation keys type VEC3", setting("accessors/2/type", "VEC3")),
        edited("rotation keys normalized bytes", setting("accessors/2/componentType", 5121, "accessors/2/normalized", True)),
        edited("key times' bufferView past the views", setting("accessors/0/bufferView", len(raw["bufferViews"]))),
        edited("key times without a bufferView (zeros)", setting("accessors/0/bufferView", None)),
        edited("bufferView's buffer 1 (there is one)", setting("bufferViews/0/buffer", 1)),
        edited("sampler input past the accessors", setting("animations/0/samplers/0/input", n_accessors)),
        edited("sparse rotation key index 10^6", sparse([3, 10**6])),
        edited("sparse count 10^9", sparse([3], 10**9)),
        edited("key time 5 NaN", floats(times_at + 20, [nan])),
        edited("key time 5 inf", floats(times_at + 20, [inf])),
        edited("rotation key 5 NaN", floats(rotations_at + 80, [nan] * 4)),
        edited("rotation key 5 zero", floats(rotations_at + 80, [0.0] * 4)),
        edited("rotation key 5 huge", floats(rotations_at + 80, [3e38] * 4)),
        edited("key times negative", times(lambda t: t - 1e6)),
        edited("key times decreasing", times(lambda t: t[::-1])),
        edited("key times all equal", times(lambda t: 0 * t + 1)),
        edited("last key time 1e9", times(lambda t: np.where(np.arange(len(t)) == len(t) - 1, 1e9, t))),
        edited("last key time 3e38", times(lambda t: np.where(np.arange(len(t)) == len(t) - 1, 3e38, t))),
        edited("key times 1e-7 apart", times(lambda t: np.arange(len(t)) * 1e-7)),
        edited("key times 1e-30 apart", times(lambda t: np.arange(len(t)) * 1e-30)),
        edited("one key of the root", setting("accessors/0/count", 1, "accessors/1/count", 1, "accessors/2/count", 1, "accessors/3/count", 1)),
        edited("root translation NaN", setting("nodes/3/translation", [nan, 0, 0])),
        edited("root translation 1e308", setting("nodes/3/translation", [1e308, 0, 0])),
        edited("root translation a string", setting("nodes/3/translation", "0 0 0")),
        edited("root scale 0", setting("nodes/3/scale", [0, 0, 0])),
        edited("root scale 1e12", setting("nodes/3/scale", [1e12, 1e12, 1e12])),
        edited("root rotation zero", setting("nodes/3/rotation", [0, 0, 0, 0])),
        edited("root rotation length 1e-300", setting("nodes/3/rotation", [0, 0, 0, 1e-300])),
        edited("root rotation of 3 numbers", setting("nodes/3/rotation", [0, 0, 1])),
        edited("Armature matrix zero", setting("nodes/1/matrix", [0] * 16)),
        edited("Armature matrix NaN", setting("nodes/1/matrix", [nan] * 16)),
        edited("Armature matrix of 15 numbers", setting("nodes/1/matrix", [1] * 15)),
        edited("Armature matrix a mirror", setting("nodes/1/matrix", mirror)),
        edited("Armature matrix scale 1e-300", setting("nodes/1/matrix", [1e-300, 0, 0, 0, 0, 1e-300, 0, 0, 0, 0, 1e-300, 0, 0, 0, 0, 1])),
        edited("Armature matrix and TRS", setting("nodes/1/translation", [0, 1e6, 0])),
        edited("no animations", setting("animations", [])),
        edited("animations [{}]", setting("animations", [{}])),
        edited("animation without channels", setting("animations/0/channels", [])),
        edited("channel sampler past the samplers", setting("animations/0/channels/0/sampler", 10**6)),
        edited("interpolation CUBIC", setting("animations/0/samplers/1/interpolation", "CUBIC")),
        edited("CUBICSPLINE with one value per key", setting("animations/0/samplers/1/interpolation", "CUBICSPLINE")),
        edited("channel target node past the nodes", setting("animations/0/channels/1/target/node", n_nodes)),
        edited("channel target path weights", setting("animations/0/channels/1/target/path", "weights")),
        edited("channel without target", setting("animations/0/channels/1/target", None)),
        edited("samplers an object", setting("animations/0/samplers", {})),
        edited("asset version 1.0", setting("asset/version", "1.0")),
        edited("no asset", setting("asset", None)),
        edited("extensionsRequired EXT_meshopt_compression", setting("extensionsRequired", ["EXT_meshopt_compression"])),
        edited("buffer byteLength 1,000 past the BIN chunk", setting("buffers/0/byteLength", len(blob) + 1000)),
        edited("buffer byteLength -1", setting("buffers/0/byteLength", -1)),
        edited("no buffers", setting("buffers", [])),
    ]
    data, deep = glb.files[glb.rig], b"[" * 100_000 + b"]" * 100_000
    bin_at = 20 + struct.unpack_from("<I", data, 12)[0]

    def scene_value(v: bytes) -> bytes:
        return text.files[text.rig].replace(b'"scene": 0', b'"scene": ' + v, 1)

    cases += [
        _variant(glb, "12 bytes: the header only", {glb.rig: data[:12]}),
        _variant(glb, "truncated to 19 bytes", {glb.rig: data[:19]}),
        _variant(glb, "truncated in the BIN chunk", {glb.rig: data[: bin_at + 100]}),
        _variant(glb, "header length 2^32 - 1", {glb.rig: data[:8] + struct.pack("<I", 2**32 - 1) + data[12:]}),
        _variant(glb, "header length 20 (chunks past it)", {glb.rig: data[:8] + struct.pack("<I", 20) + data[12:]}),
        _variant(glb, "JSON chunk length 2^32 - 16", {glb.rig: data[:12] + struct.pack("<I", 2**32 - 16) + data[16:]}),
        _variant(glb, "JSON chunk length 0", {glb.rig: data[:12] + struct.pack("<I", 0) + data[16:]}),
        _variant(glb, "JSON chunk length 3 (mid-chunk)", {glb.rig: data[:12] + struct.pack("<I", 3) + data[16:]}),
        _variant(glb, "BIN chunk length 2^31", {glb.rig: data[:bin_at] + struct.pack("<I", 2**31) + data[bin_at + 4 :]}),
        _variant(glb, "no JSON chunk (BIN only)", {glb.rig: data[:12] + data[bin_at:]}),
        _variant(glb, "no BIN chunk", {glb.rig: data[:8] + struct.pack("<I", bin_at) + data[12:bin_at]}),
        _variant(glb, "BIN chunk twice, JSON second", {glb.rig: data[:12] + data[bin_at:] + data[12:bin_at]}),
        _variant(glb, "GLB version 1", {glb.rig: data[:4] + struct.pack("<I", 1) + data[8:]}),
        _variant(glb, "magic glTf", {glb.rig: b"glTf" + data[4:]}),
        _variant(glb, "JSON chunk not UTF-8", {glb.rig: data[:20] + b"\xff\xfe" + data[22:]}),
        _variant(glb, "JSON chunk []", {glb.rig: _glb_raw(b"[]", blob)}),
        _variant(glb, "JSON chunk 100,000 deep", {glb.rig: _glb_raw(deep, blob)}),
        _variant(text, ".gltf 100,000 deep", {text.rig: deep}),
        _variant(text, ".gltf 100,000 deep in an object", {text.rig: b'{"asset": {"version": "2.0"}, "nodes": ' + deep + b"}"}),
        _variant(text, ".gltf, UTF-16", {text.rig: text.files[text.rig].decode().encode("utf-16")}),
        _variant(text, ".gltf, empty", {text.rig: b""}),
        _variant(text, ".gltf, buffer in a missing file", {text.rig: _gltf_uri(raw, "missing.bin")}),
        _variant(text, ".gltf, buffer at an absolute path", {text.rig: _gltf_uri(raw, "/etc/hostname")}),
        _variant(text, ".gltf, buffer at an http URL", {text.rig: _gltf_uri(raw, "http://127.0.0.1:9/cesium.bin")}),
        _variant(text, ".gltf, data URI not base64-encoded", {text.rig: _gltf_uri(raw, "data:application/octet-stream,abcd")}),
        _variant(text, ".gltf, data URI of invalid base64", {text.rig: _gltf_uri(raw, "data:application/octet-stream;base64,@@@@")}),
        _variant(text, ".gltf, an integer of 5,000 digits", {text.rig: scene_value(b"9" * 5000)}),
        _variant(text, ".gltf, a number of 5,000 digits", {text.rig: scene_value(b"0." + b"9" * 5000)}),
        _variant(walk, "walk .glb, every key time NaN", {walk.rig: _walk_times(walk.files[walk.rig], float("nan"))}),
        _variant(walk, "walk .glb, binary garbage", {walk.rig: np.random.default_rng(6).bytes(4096)}),
        edited("joint name with a carriage return", setting("nodes/3/name", "torso\rjoint")),
    ]
    for uri in OUTSIDE:
        cases.append(_variant(text, f".gltf, buffer at {uri}", {text.rig: _gltf_uri(raw, uri)}))
        cases.append(edited(f"an image at {uri}", lambda r, b, uri=uri: r.setdefault("images", []).append({"uri": uri})))
    cases += [_variant(glb, f"scale={s}", {}, scale=s) for s in (0.0, -1.0, float("nan"), float("inf"), 1e12)]
    return cases


def _glb_raw(text: bytes, blob: bytes) -> bytes:
    """A .glb of JSON chunk bytes `text` (as they are) and BIN chunk `blob`."""
    text += b" " * (-len(text) % 4)
    chunks = struct.pack("<II", len(text), _GLB_JSON) + text + struct.pack("<II", len(blob), _GLB_BIN) + blob
    return b"glTF" + struct.pack("<II", 2, 12 + len(chunks)) + chunks


def _gltf_uri(raw: dict, uri: str) -> bytes:
    """A .gltf of the document whose buffer is at `uri`."""
    return json.dumps({**raw, "buffers": [{**raw["buffers"][0], "uri": uri}]}, indent=1).encode()


def _walk_times(glb: bytes, value: float) -> bytes:
    """The .glb with every animation key time set to `value`."""
    raw, blob = _glb_split(glb)
    blob = bytearray(blob)
    for i in {s["input"] for a in raw["animations"] for s in a["samplers"]}:
        view = raw["bufferViews"][raw["accessors"][i]["bufferView"]]
        blob[view["byteOffset"] : view["byteOffset"] + view["byteLength"]] = np.full(view["byteLength"] // 4, value, "<f4").tobytes()
    return _glb(raw, bytes(blob))


# Files outside a case's folder that a rig file may name (percent-encoded, for glTF URIs, too),
# some that never end: each is refused, never read (`physanim_jax.rig.skeleton.referenced_file`).
OUTSIDE = ("../../../../etc/passwd", "%2Fetc%2Fpasswd", "../../proc/self/environ", "/dev/zero", "%2Fdev%2Fzero", "../../../../../../dev/zero")

# Body geoms take their joints' names: a joint named like the floor geom once made MjSpec raise.
FLOOR_NAME = "neck renamed 'floor' (the name the ragdoll's floor geom would take)"


FIXED = {"bvh": fixed_bvh, "usd": fixed_usd, "deepmimic": fixed_deepmimic, "fbx": fixed_fbx, "gltf": fixed_gltf}


def cases(fmt: str, random_cases: int, seed: int, data: Path = DATA) -> list[Case]:
    """The fixed pathological cases of `fmt`, then `random_cases` seeded random mutations (of
    each of the format's `bases` in turn)."""
    found = bases(data)[fmt]
    rng = np.random.default_rng([seed, FORMATS.index(fmt)])
    return FIXED[fmt](*found) + [mutate(rng, found[i % len(found)]) for i in range(random_cases)]


# ------------------------------------------------------------------------------ judging one case


def write_case(case: Case, folder: Path) -> tuple[Path, list[Path]]:
    """The case's files in `folder`; (rig path, motion paths)."""
    folder.mkdir(parents=True, exist_ok=True)
    for name, content in case.files.items():
        (folder / name).write_bytes(content)
    return folder / case.rig, [folder / p for p in case.motions]


def _rejection(e: Exception, paths: list[Path]) -> tuple[str, str]:
    """("rejected", message) for a one-line, bounded message that names one of `paths`, else a failure."""
    from physanim_jax.rig.skeleton import LIMITS

    msg = str(e)
    named = next((p for p in map(str, paths) if msg.startswith((p + " ", p + ":"))), None)
    if "\n" in msg or named is None or len(msg) > len(named) + LIMITS.max_message:
        return "failure", f"RigImportError not one bounded line naming the file: {msg[:400]!r}"
    if "MemoryError" in msg:
        return "failure", f"ran out of memory: {msg}"
    return "rejected", msg


def judge(rig_path: Path, motion_paths: list[Path], scale: float | None = None) -> tuple[str, str]:
    """("rejected", message), ("accepted", summary) or ("failure", what went wrong) for one file set."""
    import mujoco

    from physanim_jax.ragdoll import build_ragdoll
    from physanim_jax.rig import RigImportError, load

    paths = [rig_path, *motion_paths]
    try:
        rig, motions = load(rig_path, motion_paths, scale=scale)
        ragdoll = build_ragdoll(rig, motions)
    except RigImportError as e:
        return _rejection(e, paths)
    except Exception as e:  # noqa: BLE001 - any other exception is what the fuzzer looks for
        return "failure", f"{type(e).__name__}: {' '.join(str(e).split())[:300]}"
    try:
        model = mujoco.MjModel.from_xml_string(ragdoll.xml)
        data = mujoco.MjData(model)
        for _ in range(STEPS):
            mujoco.mj_step(model, data)
    except Exception as e:  # noqa: BLE001
        return "failure", f"the ragdoll's MJCF does not load or step: {type(e).__name__}: {' '.join(str(e).split())[:300]}"
    if not (np.all(np.isfinite(data.qpos)) and np.all(np.isfinite(data.qvel))):
        return "failure", f"non-finite state after {STEPS} steps"
    frames = sum(m.num_frames for m in motions)
    return "accepted", f"{rig.num_joints} joints, {ragdoll.num_bodies} bodies, {ragdoll.num_dof} hinges, {frames} frames"


OUTCOMES = ("rejected", "accepted", "failure", "crash", "timeout")
PASSING = ("rejected", "accepted")


def _address_space() -> int:
    """Bytes of address space this process maps now (0 where /proc is not there)."""
    try:
        with open("/proc/self/statm") as f:
            return int(f.read().split()[0]) * resource.getpagesize()
    except OSError:
        return 0


def _child(case: Case, folder: str, conn) -> None:
    """Runs in the forked child: cap the address space at MEMORY_CAP more than the child starts
    with (what the parent had mapped is no part of the import), judge the case, collect the
    garbage it left (where a reference counting bug of the ufbx bindings, see `rig/fbx.py`, would
    crash), then send the outcome."""
    gc.freeze()  # the parent's objects: no collection walks (and so copies) them
    cap = _address_space() + MEMORY_CAP
    hard = resource.getrlimit(resource.RLIMIT_AS)[1]
    resource.setrlimit(resource.RLIMIT_AS, (cap if hard == resource.RLIM_INFINITY else min(cap, hard), hard))
    rig, motions = write_case(case, Path(folder))
    start = time.perf_counter()
    outcome = judge(rig, motions, case.scale)
    gc.collect()
    conn.send((*outcome, time.perf_counter() - start, resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**10))


def preload() -> None:
    """Import what judging a case needs, once, so that every forked child inherits it instead of
    importing it again (ufbx alone takes ~0.2 s)."""
    import mujoco  # noqa: F401

    import physanim_jax.ragdoll
    import physanim_jax.rig.fbx
    import physanim_jax.rig.gltf
    import physanim_jax.rig.usd  # noqa: F401


def run_isolated(case: Case, folder: Path, ctx=None) -> tuple[str, str, float, float]:
    """(outcome, detail, seconds, peak RSS MB) of `case` in a forked child under the timeout and the
    memory cap. Besides `judge`'s outcomes: "crash" for a child killed by a signal (a segfault in
    native code, an abort, the kernel's OOM killer), "timeout" for one without a result in
    TIMEOUT_S, "failure" for one that exited without a result."""
    preload()
    ctx = ctx or multiprocessing.get_context("fork")
    recv, send = ctx.Pipe(duplex=False)
    proc = ctx.Process(target=_child, args=(case, str(folder), send))
    start = time.perf_counter()
    proc.start()
    send.close()
    ready = recv.poll(TIMEOUT_S)  # also True, with nothing to read, when the child dies
    try:
        result = recv.recv() if ready else None
    except EOFError:
        result = None
    proc.join(5 if ready else 0)
    if proc.is_alive():
        proc.kill()
        proc.join()
    recv.close()
    seconds = time.perf_counter() - start
    if result is not None:
        return result
    if not ready:
        return "timeout", f"no result in {TIMEOUT_S:.0f} s (hang?)", seconds, 0.0
    code = proc.exitcode
    if code is not None and code < 0:
        try:
            name = signal.Signals(-code).name
        except ValueError:
            name = f"signal {-code}"
        return "crash", f"the child process was killed by {name} (exit code {code})", seconds, 0.0
    return "failure", f"the child process exited with code {code} and no result", seconds, 0.0


def save_case(case: Case, folder: Path, outcome: str, detail: str) -> Path:
    """The case's files in `folder` (a reproducer), with case.txt saying what it is and what happened."""
    rig, motions = write_case(case, folder)
    load_args = [repr(str(rig))] + ([repr([str(m) for m in motions])] if motions else [])
    load_args += [f"scale={case.scale!r}"] if case.scale is not None else []
    (folder / "case.txt").write_text(f"{case.fmt}: {case.what}\n{outcome}: {detail}\nphysanim_jax.rig.load({', '.join(load_args)})\n")
    return folder


def _run(args) -> int:
    ctx = multiprocessing.get_context("fork")
    total = dict.fromkeys(OUTCOMES, 0)
    slowest, peak = 0.0, 0.0
    with tempfile.TemporaryDirectory(prefix="fuzz_importers_") as tmp:
        for fmt in args.format:
            counts = dict.fromkeys(OUTCOMES, 0)
            failures = []
            for i, case in enumerate(cases(fmt, args.cases, args.seed, Path(args.data))):
                outcome, detail, seconds, rss = run_isolated(case, Path(tmp) / f"{fmt}{i}", ctx)
                counts[outcome] += 1
                slowest, peak = max(slowest, seconds), max(peak, rss)
                if outcome not in PASSING:
                    saved = f" (saved in {save_case(case, Path(args.save) / f'{fmt}-{i:03d}', outcome, detail)})" if args.save else ""
                    failures.append(f"  {outcome.upper()} {fmt} #{i} [{case.what}]: {detail}{saved}")
                if args.verbose:
                    print(f"  {fmt} #{i} {outcome:8s} {seconds:5.2f} s  [{case.what}] {detail[:160]}", flush=True)
            n = sum(counts.values())
            print(
                f"{fmt:9s} {n:4d} cases: {counts['rejected']:4d} rejected with one line, "
                f"{counts['accepted']:4d} accepted and stable, {counts['failure']:3d} failures, "
                f"{counts['crash']:3d} crashes, {counts['timeout']:3d} timeouts",
                flush=True,
            )
            for line in failures:
                print(line)
            for k in total:
                total[k] += counts[k]
    n = sum(total.values())
    print(
        f"summary: {n} cases, {total['rejected']} rejected with one line, {total['accepted']} accepted and stable, "
        f"{total['failure']} failures, {total['crash']} crashes, {total['timeout']} timeouts; slowest {slowest:.2f} s, "
        f"peak RSS {peak:.0f} MB (limits {TIMEOUT_S:.0f} s, {MEMORY_CAP // 2**20} MB more address space)"
    )
    return 0 if total["rejected"] + total["accepted"] == n else 1


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--cases", type=int, default=200, help="random mutations per format, besides the fixed cases (default 200)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--format", "--formats", nargs="+", choices=FORMATS, default=list(FORMATS), dest="format", help="default: all")
    parser.add_argument("--data", default=str(DATA), help=f"the shared data folder (default {DATA})")
    parser.add_argument("--save", help="a folder to write the files of every case that does not pass to, one folder per case")
    parser.add_argument("--verbose", action="store_true", help="print every case")
    return _run(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
