"""BVH import: hierarchy, per-joint channel orders, End Sites, units and up axis.

Conventions (from the BVH format as exporters write it):
- Rotation channels compose in the order listed: `Zrotation Xrotation Yrotation` is
  R = Rz * Rx * Ry, in degrees. Each joint may list its own order.
- Position channels, on any joint, replace the matching component of that joint's
  OFFSET (the root's position channels are its world position).
- The file's world is Y-up unless `up_axis="Z"` is given; units are whatever the exporter
  chose, so `scale` (metres per unit) is read from the skeleton's height when not given.
"""

from __future__ import annotations

import dataclasses
import itertools
import os
import warnings
from collections.abc import Sequence
from typing import NamedTuple

import numpy as np

from physanim_jax.geometry import planar, quat
from physanim_jax.io import atomic_write_text
from physanim_jax.rig.skeleton import (
    LIMITS,
    Motion,
    Rig,
    RigImportError,
    auto_scale,
    change_basis,
    check_fps,
    check_frames,
    check_import,
    check_scale,
    checked_motion,
    forward_kinematics,
    naming,
    read_text,
    short,
)

_POSITION = {"Xposition": 0, "Yposition": 1, "Zposition": 2}
_ROTATION = {"Xrotation": "X", "Yrotation": "Y", "Zrotation": "Z"}


class _Tokens:
    """Whitespace tokens with their line numbers, split a line at a time (the frames, most of a
    file, are read by `_parse_motion` straight from the lines), for errors that point at the file."""

    def __init__(self, path: str, text: str):
        self.path = path
        self.lines = text.splitlines()
        self.row = 0  # index of the next line to split
        self.words: list[str] = []  # what is left of the current line
        self.last = 0  # line number of the last token read

    def next(self, what: str) -> str:
        while not self.words:
            if self.row >= len(self.lines):
                raise RigImportError(self.path, f"file ends early while reading {what} (truncated file?)")
            self.words = self.lines[self.row].split()[::-1]
            self.row += 1
        self.last = self.row
        return self.words.pop()

    def expect(self, word: str) -> None:
        tok = self.next(repr(word))
        if tok != word:
            self.fail(f"expected {word!r}, found {short(tok)}")

    def number(self, what: str) -> float:
        tok = self.next(what)
        try:
            value = float(tok)
        except ValueError:
            self.fail(f"expected a number for {what}, found {short(tok)}")
        if not np.isfinite(value):
            self.fail(f"non-finite value {short(tok)} for {what}")
        if abs(value) > LIMITS.max_value:
            self.fail(f"{what} {value:g} is beyond +-{LIMITS.max_value:g}")
        return value

    def count(self, what: str, limit: int) -> int:
        """A non-negative integer token, at most `limit`."""
        tok = self.next(what)
        if not tok.isdecimal() or not tok.isascii():
            self.fail(f"{what} must be an integer, found {short(tok)}")
        if len(tok) > len(str(limit)) or int(tok) > limit:
            self.fail(f"{what} is {short(tok)[1:-1]}; at most {limit:,}")
        return int(tok)

    def rest(self) -> list[tuple[int, str]]:
        """(line number, text) of every non-blank line after the last token: the rest of its own line first."""
        rows = [(self.last, " ".join(self.words[::-1]))] if self.words else []
        self.words = []
        rows += [(n, line) for n, line in enumerate(self.lines[self.row :], start=self.row + 1) if line and not line.isspace()]
        return rows

    def fail(self, problem: str):
        """RigImportError at the line of the last token read."""
        raise RigImportError(self.path, problem, where=f"line {self.last}")


def _parse_hierarchy(tok: _Tokens):
    """Names, parents, OFFSETs, channels and End Sites, read iteratively (files nest as deep as they
    like; `LIMITS.max_depth` and `max_joints` stop them at the line that goes too far)."""
    names, parents, offsets, channels, end_sites = [], [], [], [], {}
    tok.expect("HIERARCHY")
    kind = tok.next("ROOT")
    if kind != "ROOT":
        tok.fail(f"expected 'ROOT', found {short(kind)}")

    def joint(parent: int) -> int:
        name = tok.next("a joint name")
        if name in seen:
            tok.fail(f"duplicate joint name {short(name)}")
        seen.add(name)
        names.append(name)
        parents.append(parent)
        bare = short(name)[1:-1]
        tok.expect("{")
        tok.expect("OFFSET")
        offsets.append([tok.number(f"OFFSET of {bare}") for _ in range(3)])
        tok.expect("CHANNELS")
        count = tok.count(f"channel count of {bare}", LIMITS.max_channels)
        chans = [tok.next(f"channels of {bare}") for _ in range(count)]
        for c in chans:
            if c not in _POSITION and c not in _ROTATION:
                tok.fail(f"unknown channel {short(c)} on joint {short(name)}")
        channels.append(chans)
        return len(names) - 1

    seen: set[str] = set()
    open_joints = [joint(-1)]  # the chain of joints whose '}' is still to come
    while open_joints:
        index = open_joints[-1]
        name = short(names[index])
        word = tok.next(f"the body of joint {name[1:-1]}")
        if word == "}":
            open_joints.pop()
        elif word == "JOINT":
            if len(names) >= LIMITS.max_joints:
                tok.fail(f"more than {LIMITS.max_joints} joints; at most {LIMITS.max_joints} per rig")
            if len(open_joints) >= LIMITS.max_depth:
                tok.fail(f"the hierarchy is more than {LIMITS.max_depth} joints deep; at most {LIMITS.max_depth}")
            open_joints.append(joint(index))
        elif word == "End":
            tok.expect("Site")
            tok.expect("{")
            tok.expect("OFFSET")
            site = [tok.number(f"End Site of {name[1:-1]}") for _ in range(3)]
            tok.expect("}")
            # A joint with several End Sites keeps the farthest: it sizes the leaf body.
            if index not in end_sites or np.linalg.norm(site) > np.linalg.norm(end_sites[index]):
                end_sites[index] = np.array(site)
        else:
            tok.fail(f"expected 'JOINT', 'End Site' or '}}' in joint {name}, found {short(word)}")
    return names, parents, np.array(offsets), channels, end_sites


def _parse_motion(tok: _Tokens, num_values: int, num_joints: int) -> tuple[np.ndarray, float]:
    tok.expect("MOTION")
    tok.expect("Frames:")
    num_frames = tok.count("frame count", LIMITS.max_frames)
    check_frames(tok.path, num_frames, num_joints, where=f"line {tok.last}")
    tok.expect("Frame")
    tok.expect("Time:")
    frame_time = tok.number("the frame time")
    if not frame_time > 0:
        tok.fail(f"frame time must be positive, found {frame_time:g}")
    check_fps(tok.path, 1.0 / frame_time, where=f"line {tok.last}")
    if num_frames == 0:
        raise RigImportError(tok.path, "no animation: 'Frames: 0'")
    # Values are read per line so that a short or long frame is reported at its line.
    rows = tok.rest()
    if len(rows) < num_frames:
        raise RigImportError(tok.path, f"truncated file: header says {num_frames} frames, found {len(rows)}")
    if len(rows) > num_frames:
        raise RigImportError(tok.path, f"header says {num_frames} frames but {len(rows)} lines of values follow", where=f"line {rows[num_frames][0]}")
    data = np.empty((num_frames, num_values))
    for f, (n, line) in enumerate(rows):
        values = line.split()
        if len(values) != num_values:
            raise RigImportError(tok.path, f"frame {f} has {len(values)} values, the hierarchy needs {num_values}", where=f"line {n}")
        try:
            data[f] = [float(v) for v in values]
        except ValueError:
            raise RigImportError(tok.path, f"frame {f} has a value that is not a number", where=f"line {n}") from None
        if not np.all(np.isfinite(data[f])):
            raise RigImportError(tok.path, f"frame {f} has a non-finite (NaN or inf) value", where=f"line {n}")
        if not np.all(np.abs(data[f]) <= LIMITS.max_value):
            raise RigImportError(tok.path, f"frame {f} has a value beyond +-{LIMITS.max_value:g}", where=f"line {n}")
    return data, frame_time


def load_bvh(path: str | os.PathLike, scale: float | None = None, up_axis: str = "Y") -> tuple[Rig, Motion]:
    """Read a BVH file into a Z-up, metric `Rig` and its `Motion`.

    Args:
      path: the .bvh file.
      scale: metres per file unit; None guesses it from the skeleton's height
        (`skeleton.auto_scale`: m, cm, mm, inch or the CMU unit).
      up_axis: "Y" (the usual BVH convention) or "Z".

    Raises `RigImportError` naming the file and line for malformed input.
    """
    path = str(path)
    if up_axis not in ("Y", "Z"):
        raise ValueError(f"up_axis must be 'Y' or 'Z', got {up_axis!r}")
    with naming(path):
        return _load_bvh(path, scale, up_axis)


def _load_bvh(path: str, scale: float | None, up_axis: str) -> tuple[Rig, Motion]:
    # Undecodable bytes become U+FFFD, so a damaged file fails at the token it damaged.
    tok = _Tokens(path, read_text(path, errors="replace"))
    names, parents, offsets, channels, end_sites = _parse_hierarchy(tok)
    data, frame_time = _parse_motion(tok, sum(len(c) for c in channels), len(names))

    num_joints = len(names)
    translations = np.broadcast_to(offsets, (data.shape[0], num_joints, 3)).copy()
    rotations = np.empty((data.shape[0], num_joints, 4))
    col = 0
    for j, chans in enumerate(channels):
        order = "".join(_ROTATION[c] for c in chans if c in _ROTATION)
        rot_cols = [col + i for i, c in enumerate(chans) if c in _ROTATION]
        for i, c in enumerate(chans):
            if c in _POSITION:
                translations[:, j, _POSITION[c]] = data[:, col + i]
        rotations[:, j] = quat.from_euler(data[:, rot_cols], order) if order else quat.IDENTITY
        col += len(chans)

    rig = Rig(
        name=os.path.splitext(os.path.basename(path))[0],
        joint_names=tuple(names),
        parents=np.array(parents),
        offsets=offsets,
        rest_rotations=np.tile(quat.IDENTITY, (num_joints, 1)),
        end_sites=end_sites,
        source=path,
        source_format="bvh",
    )
    if scale is None:
        rest_pos, rest_rot = forward_kinematics(rig, rig.rest_rotations, rig.offsets)
        tips = np.array([rest_pos[j] + quat.rotate(rest_rot[j], v) for j, v in end_sites.items()]).reshape(-1, 3)
        scale = auto_scale(rest_pos, tips)
    scale = check_scale(path, scale)
    motion = Motion(name=rig.name, fps=1.0 / frame_time, translations=translations, rotations=rotations, source=path)
    basis = quat.Y_UP_TO_Z_UP if up_axis == "Y" else quat.IDENTITY
    rig, (motion,) = change_basis(rig, [motion], basis, scale)
    info = {
        "scale": float(scale),
        "up_axis": up_axis,
        "channels": [list(c) for c in channels],
        "offsets": offsets.tolist(),
        "end_sites": {int(j): v.tolist() for j, v in end_sites.items()},
        "frame_time": frame_time,
    }
    check_import(rig, [motion])
    return dataclasses.replace(rig, source_info=info), motion


# --------------------------------------------------------------------------------------------
# Writer
# --------------------------------------------------------------------------------------------

# The generic layout (rigs that did not come from a BVH file): Y-up, centimetres, ZXY Euler.
_GENERIC_SCALE = 0.01
_GENERIC_ROTATION = ["Zrotation", "Xrotation", "Yrotation"]
_GENERIC_ROOT = ["Xposition", "Yposition", "Zposition"] + _GENERIC_ROTATION
# A non-root joint of a generic file gets position channels only when its animated translation
# leaves its OFFSET by more than this (metres); otherwise the BVH could not reproduce its FK.
_TRANSLATION_TOL = 1e-6
# The writer's self-check: a written rotation further than this (radians) from the motion's
# means the joint's channels cannot express it (fewer than 3 rotation channels); it warns.
_ROTATION_TOL = 1e-6


def _to_file_frame(v: np.ndarray, up_axis: str) -> np.ndarray:
    """Z-up vectors [..., 3] back in the file's world: the exact inverse of `quat.Y_UP_TO_Z_UP`.

    The basis is +90 degrees about X, (x, y, z)_Y -> (x, -z, y)_Z, so its inverse is the signed
    permutation (x, y, z)_Z -> (x, z, -y)_Y (what `quat.rotate(quat.conj(Y_UP_TO_Z_UP), v)`
    computes, without its 1e-17 rounding noise).
    """
    v = np.asarray(v, dtype=np.float64)
    if up_axis == "Z":
        return v.copy()
    return np.stack([v[..., 0], v[..., 2], -v[..., 1]], axis=-1)


def _rotations_to_file_frame(q: np.ndarray, up_axis: str) -> np.ndarray:
    """Local rotations [..., 4] back in the file's world: conj(B) * q * B, the inverse of
    `change_basis`'s conjugation. Conjugating by a basis change turns the quaternion's vector
    part like a vector, so this is exact too."""
    q = np.asarray(q, dtype=np.float64)
    return np.concatenate([q[..., :1], _to_file_frame(q[..., 1:], up_axis)], axis=-1)


def _bvh_name(name: str, j: int, taken: set[str]) -> str:
    """A BVH-safe, unique joint name: whitespace runs become '_' (an empty name becomes jointJ)."""
    safe = "_".join(str(name).split()) or f"joint{j}"
    base, n = safe, 2
    while safe in taken:
        safe, n = f"{base}_{n}", n + 1
    taken.add(safe)
    return safe


def _fmt(x: float, decimals: int | None = None) -> str:
    """Text that reads back as the same float (rounded to `decimals` first): 6 decimals when
    they are exact, else the shortest positional form."""
    x = (float(x) if decimals is None else round(float(x), decimals)) + 0.0  # + 0.0: no "-0"
    text = f"{x:.6f}"
    return text if float(text) == x else np.format_float_positional(x, unique=True, trim="-")


def _depth_first(parents: np.ndarray) -> list[int]:
    """Joint indices in BVH file order: depth first, children in index order (pre-order)."""
    children: dict[int, list[int]] = {}
    for j, p in enumerate(parents):
        children.setdefault(int(p), []).append(j)
    order, stack = [], [0]
    while stack:
        j = stack.pop()
        order.append(j)
        stack.extend(reversed(children.get(j, [])))
    return order


def _rotation_order(chans: list[str], name: str) -> str:
    """The Euler axes of a joint's rotation channels, e.g. "ZXY"; ValueError for what cannot be written."""
    order = "".join(_ROTATION[c] for c in chans if c in _ROTATION)
    if len(order) > 3 or any(a == b for a, b in itertools.pairwise(order)):
        raise ValueError(f"joint {name!r}: cannot write rotation channels {order!r} (at most 3, no axis twice in a row)")
    return order


def _euler_candidates(q: np.ndarray, order: str) -> np.ndarray:
    """[T, 2, 3] the two Euler triples (degrees, R = R_a R_b R_c for `order` "abc") of rotations [T, 4].

    Candidate 0 is the usual one (scipy's `as_euler` with the upper-case, intrinsic sequence):
    middle angle in [-90, 90] for Tait-Bryan orders, [0, 180] for proper Euler orders (ABA);
    candidate 1 the other triple of the same rotation. First and last angles are in [-180, 180).

    The angles are peeled off one at a time, each from what the previous ones leave: the first
    angle turns R e_c into the plane normal to the middle axis, the middle angle is read from
    that vector, and the last angle from the residual rotation R_b^-1 R_a^-1 R. Near gimbal lock,
    where the first angle is ill-conditioned, the last absorbs its error, so the triple
    rebuilds R to rounding error (scipy's extraction loses ~1e-7 rad there).
    """
    q = quat.normalize(np.asarray(q, dtype=np.float64))
    e_a, e_b, e_c = (quat._AXES[x] for x in order)
    n = np.cross(e_a, e_b)
    proper = order[0] == order[2]
    v = quat.rotate(q, e_c)
    first = np.arctan2(-(v @ e_b), v @ n)
    out = np.empty(q.shape[:-1] + (2, 3))
    for k, alpha in enumerate((first, first + np.pi)):
        qa = quat.from_axis_angle(e_a, alpha)
        w = quat.rotate(quat.conj(qa), v)
        if proper:  # R_b(beta) e_a = cos(beta) e_a - sin(beta) n
            beta = np.arctan2(-(w @ n), w @ e_a)
        else:  # R_b(beta) e_c = s (cos(beta) n + sin(beta) e_a), s = e_c . n = +-1
            sgn = float(e_c @ n)
            beta = np.arctan2(sgn * (w @ e_a), sgn * (w @ n))
        qb = quat.from_axis_angle(e_b, beta)
        rest = quat.mul(quat.conj(qb), quat.mul(quat.conj(qa), q))
        gamma = 2.0 * np.arctan2(rest[..., 1:] @ e_c, rest[..., 0])
        out[..., k, :] = np.stack([alpha, beta, gamma], axis=-1)
    out = np.rad2deg(out)
    out[..., 0] = np.mod(out[..., 0] + 180.0, 360.0) - 180.0
    out[..., 2] = np.mod(out[..., 2] + 180.0, 360.0) - 180.0
    # Candidate 0 the canonical triple.
    mid = out[..., 1]
    canonical = (mid >= 0.0) & (mid <= 180.0) if proper else (np.abs(mid) <= 90.0)
    swap = ~canonical[..., 0] & canonical[..., 1]
    out[swap] = out[swap][..., ::-1, :]
    return out


def _continuous_euler(rotations: np.ndarray, orders: list[str]) -> list[np.ndarray]:
    """Euler angles in degrees [T, len(order)] per joint for `rotations` [T, J, 4], continuous in time.

    3-axis joints: each frame takes whichever of the rotation's two Euler triples, shifted by
    multiples of 360, lies closest to the previous frame's, so consecutive frames differ by at most
    180 per channel and a swing past the middle axis's +-90 stays smooth. Joints with 1 or 2
    rotation channels: the order is completed with the missing axes, the triple whose dropped
    angles are nearest 0 is kept (exact when the rotation is about those axes only), then unwrapped.
    """
    num_frames = rotations.shape[0]
    out: list[np.ndarray] = [np.zeros((num_frames, 0))] * len(orders)
    full = [j for j, o in enumerate(orders) if len(o) == 3]
    if full:
        cands = np.stack([_euler_candidates(rotations[:, j], orders[j]) for j in full], axis=1)  # [T, J', 2, 3]
        angles = np.empty((num_frames, len(full), 3))
        angles[0] = cands[0, :, 0]
        rows = np.arange(len(full))
        for t in range(1, num_frames):
            prev = angles[t - 1][:, None]
            near = planar.wrap(cands[t], prev, period=360.0)
            pick = np.argmin(np.abs(near - prev).sum(-1), axis=-1)
            angles[t] = near[rows, pick]
        for i, j in enumerate(full):
            out[j] = angles[:, i]
    for j, order in enumerate(orders):
        if 0 < len(order) < 3:
            done = order + "".join(a for a in "XYZ" if a not in order)[: 3 - len(order)]
            cands = _euler_candidates(rotations[:, j], done)  # [T, 2, 3]
            dropped = np.abs(planar.wrap(cands[..., len(order) :], 0.0, period=360.0)).sum(-1)
            kept = cands[np.arange(num_frames), np.argmin(dropped, axis=-1), : len(order)]
            out[j] = np.unwrap(kept, period=360.0, axis=0)
    return out


def _bvh_layout(rig: Rig) -> tuple[dict | None, str]:
    """The source file's layout from `rig.source_info` (None and why, when it is missing or does
    not fit the rig)."""
    info = rig.source_info
    try:
        scale = float(info["scale"])
        up_axis = info["up_axis"]
        channels = [list(c) for c in info["channels"]]
        offsets = np.asarray(info["offsets"], dtype=np.float64)
        end_sites = {int(j): np.asarray(v, dtype=np.float64) for j, v in dict(info.get("end_sites", {})).items()}
    except (KeyError, TypeError, ValueError) as e:
        return None, f"source_info lacks the BVH layout ({type(e).__name__}: {e})"
    n = rig.num_joints
    if not (np.isfinite(scale) and scale > 0) or up_axis not in ("Y", "Z"):
        return None, f"source_info has scale {scale!r} and up_axis {up_axis!r}"
    if len(channels) != n or offsets.shape != (n, 3) or any(not 0 <= j < n for j in end_sites):
        return None, f"source_info describes {len(channels)} joints, the rig has {n}"
    for c in channels:
        if any(x not in _POSITION and x not in _ROTATION for x in c):
            return None, f"source_info has unknown channels {c}"
    return {"scale": scale, "up_axis": up_axis, "channels": channels, "offsets": offsets, "end_sites": end_sites}, ""


def save_bvh(rig: Rig, motion: Motion, path: str | os.PathLike) -> None:
    """Write `motion` on `rig`'s hierarchy as a BVH file at `path`: the inverse of `load_bvh`.

    A rig read from a BVH file (`rig.source_format == "bvh"`) is written in that file's own
    conventions, from `rig.source_info`: the same joint names, hierarchy and order, the same raw
    OFFSETs and End Sites, the same channels (and channel order) per joint, its up axis and unit.
    So `load_bvh(path)` of the result gives the same rig and, within the written precision, the
    same motion. (A joint whose offset or End Site the rig no longer matches is written from the
    rig instead; a source_info that does not fit the rig falls back to the generic layout, with
    a warning.)

    Any other rig (USD, DeepMimic, synthetic) gets a generic file: Y-up, centimetres, the root with
    "Xposition Yposition Zposition Zrotation Xrotation Yrotation", every other joint with
    "Zrotation Xrotation Yrotation" (plus the three position channels first when its animated
    translation differs from its rest offset). OFFSETs are `rig.offsets` and the rotation
    channels are the full local rotations (`Motion.rotations`, rest rotation included): the BVH
    rest pose has identity rotations, so a rig with non-identity `rest_rotations` reads back
    with identity rest rotations and the same per-frame joint transforms (same `motion_fk`),
    but a different rest pose. Joint names have whitespace replaced by '_' (and a suffix where
    that makes two equal); joints are written depth first, children in index order, which is
    the rig's own order whenever it already is depth first (always, for a BVH rig).

    Frames: the frame time is 1 / motion.fps; rotations are Euler angles in degrees in each
    joint's channel order (R = R_a R_b R_c for channels a, b, c), kept continuous in time
    (consecutive frames differ by less than 180 in every channel); position channels hold the
    root's world position, or a non-root joint's local translation, in file units. Joints whose
    channels cannot hold their motion (a rotation on a joint with fewer than 3 rotation channels,
    a translation on one without position channels) are written as close as they allow, with a
    warning. Angles and positions are written with 6 decimals, OFFSETs and End Sites exactly.

    The file is written atomically: on any error `path` is left as it was.

    Raises:
      ValueError: the motion's joint count differs from the rig's, or a joint's channels
        cannot be written (more than 3 rotation channels, or the same axis twice in a row).
      OSError: `path` cannot be written (e.g. its folder does not exist).
    """
    tr, rot = checked_motion(rig, motion)
    names = _bvh_names(rig.joint_names)
    source, why = (None, "") if rig.source_format != "bvh" else _bvh_layout(rig)
    if rig.source_format == "bvh" and source is None:
        warnings.warn(f"{rig.name}: writing a generic BVH: {why}", stacklevel=2)
    layout = _generic_file_layout(rig, tr) if source is None else _source_file_layout(rig, source)
    orders = [_rotation_order(c, names[j]) for j, c in enumerate(layout.channels)]
    tr_file = _to_file_frame(tr, layout.up_axis) / layout.scale
    rot_file = quat.normalize(_rotations_to_file_frame(rot, layout.up_axis))
    euler = _continuous_euler(rot_file, orders)
    lossy = _lossy_joints(names, layout, orders, euler, tr_file, rot_file)
    if lossy:
        warnings.warn(f"{rig.name}: the BVH channels cannot hold the motion of {', '.join(lossy)}", stacklevel=2)
    values = _frame_values(rig, layout.channels, tr_file, euler)
    lines = _hierarchy_lines(rig.parents, names, layout) + _motion_lines(values, motion.fps)
    atomic_write_text(path, "\n".join(lines) + "\n")


class _FileLayout(NamedTuple):
    """How `save_bvh` writes a rig's hierarchy."""

    scale: float  # metres per file unit
    up_axis: str  # the file's up axis, "Y" or "Z"
    channels: list[list[str]]  # per joint, its channels in file order
    base: np.ndarray  # [J, 3] the OFFSETs (file units) the self-check holds fixed components to
    offset_text: list[str]  # per joint, the numbers of its OFFSET line
    site_text: dict[int, str]  # per joint with an End Site, the numbers of the End Site's OFFSET line


def _bvh_names(joint_names: Sequence[str]) -> list[str]:
    """Every joint's BVH-safe, unique name (`_bvh_name`), first come first served."""
    taken: set[str] = set()
    return [_bvh_name(nm, j, taken) for j, nm in enumerate(joint_names)]


def _numbers(v: np.ndarray, decimals: int | None = None) -> str:
    """The values of v, space separated (`_fmt`)."""
    return " ".join(_fmt(x, decimals) for x in v)


def _derived_text(v: np.ndarray, up_axis: str, scale: float) -> str:
    """A rig vector [3] (Z-up, metres) as file numbers, rounded to 9 decimals."""
    return _numbers(_to_file_frame(v, up_axis) / scale, 9)


def _raw_fits(raw: np.ndarray, v: np.ndarray, basis: np.ndarray, scale: float) -> np.ndarray:
    """Per vector, whether the file's raw numbers [..., 3] still give the rig's v [..., 3] (Z-up,
    metres), to the tolerance that change_basis' float noise allows."""
    return np.all(np.abs(quat.rotate(basis, raw) * scale - v) <= 1e-9 * (1.0 + np.abs(v)), axis=-1)


def _source_file_layout(rig: Rig, source: dict) -> _FileLayout:
    """The layout of the BVH file the rig came from (`_bvh_layout`): its raw OFFSETs and End
    Sites where the rig still has them, derived from the rig where it does not."""
    scale, up_axis = source["scale"], source["up_axis"]
    basis = quat.Y_UP_TO_Z_UP if up_axis == "Y" else quat.IDENTITY
    same = _raw_fits(source["offsets"], rig.offsets, basis, scale)
    offset_text = [
        _numbers(raw) if s else _derived_text(v, up_axis, scale) for raw, v, s in zip(source["offsets"], rig.offsets, same)
    ]
    site_text = {}
    for j, v in rig.end_sites.items():
        raw = source["end_sites"].get(j)
        fits = raw is not None and np.all(_raw_fits(raw, v, basis, scale))
        site_text[j] = _numbers(raw) if fits else _derived_text(v, up_axis, scale)
    return _FileLayout(scale, up_axis, source["channels"], source["offsets"], offset_text, site_text)


def _generic_file_layout(rig: Rig, tr: np.ndarray) -> _FileLayout:
    """The generic layout (Y-up, centimetres, ZXY Euler), with position channels on the root and
    on every joint whose translations `tr` [T, J, 3] leave its OFFSET."""
    scale, up_axis = _GENERIC_SCALE, "Y"
    moving = np.any(np.abs(tr - rig.offsets) > _TRANSLATION_TOL, axis=(0, 2))
    channels = [list(_GENERIC_ROOT)] + [list(_GENERIC_ROOT if moving[j] else _GENERIC_ROTATION) for j in range(1, rig.num_joints)]
    base = _to_file_frame(rig.offsets, up_axis) / scale
    offset_text = [_numbers(o, 9) for o in base]
    site_text = {j: _derived_text(v, up_axis, scale) for j, v in rig.end_sites.items()}
    return _FileLayout(scale, up_axis, channels, base, offset_text, site_text)


def _lossy_joints(
    names: list[str], layout: _FileLayout, orders: list[str], euler: list[np.ndarray], tr_file: np.ndarray, rot_file: np.ndarray
) -> list[str]:
    """The self-check: what load_bvh will rebuild from these channels, against the motion (in the
    file's frame and units). One line per joint whose rotation or fixed (channel-less)
    translation it misses by more than `_ROTATION_TOL` / `_TRANSLATION_TOL`."""
    num_frames = rot_file.shape[0]
    lossy = []
    for j, (chans, order) in enumerate(zip(layout.channels, orders)):
        back = quat.from_euler(euler[j], order) if order else np.broadcast_to(quat.IDENTITY, (num_frames, 4))
        err = float(np.max(quat.angle(quat.mul(quat.conj(back), rot_file[:, j]))))
        fixed = [a for c, a in _POSITION.items() if c not in chans]
        off = float(np.max(np.abs(tr_file[:, j, fixed] - layout.base[j][fixed]) * layout.scale)) if fixed else 0.0
        if err > _ROTATION_TOL or off > _TRANSLATION_TOL:
            lossy.append(f"{names[j]} (rotation off by {err:.3g} rad, translation by {off:.3g} m)")
    return lossy


def _frame_values(rig: Rig, channels: list[list[str]], tr_file: np.ndarray, euler: list[np.ndarray]) -> np.ndarray:
    """[T, C] the frame values, columns in file (depth-first) order; ValueError if no joint has a channel."""
    columns = []
    for j in _depth_first(rig.parents):
        rot_i = 0
        for c in channels[j]:
            if c in _POSITION:
                columns.append(tr_file[:, j, _POSITION[c]])
            else:
                columns.append(euler[j][:, rot_i])
                rot_i += 1
    if not columns:
        raise ValueError(f"rig {rig.name!r}: no joint has a channel, and a BVH file needs at least one")
    return np.stack(columns, axis=1)


def _hierarchy_lines(parents: np.ndarray, names: list[str], layout: _FileLayout) -> list[str]:
    """The HIERARCHY section, one tab per level, joints depth first."""
    children: dict[int, list[int]] = {}
    for j, p in enumerate(parents):
        children.setdefault(int(p), []).append(j)
    lines = ["HIERARCHY"]
    stack: list[tuple[int, int, bool]] = [(0, 0, False)]  # (joint, depth, closing)
    while stack:
        j, depth, closing = stack.pop()
        pad = "\t" * depth
        if closing:
            lines.append(pad + "}")
            continue
        lines.append(f"{pad}{'ROOT' if j == 0 else 'JOINT'} {names[j]}")
        lines.append(pad + "{")
        lines.append(f"{pad}\tOFFSET {layout.offset_text[j]}")
        lines.append(f"{pad}\tCHANNELS {len(layout.channels[j])}" + "".join(" " + c for c in layout.channels[j]))
        if j in layout.site_text:
            lines += [f"{pad}\tEnd Site", f"{pad}\t{{", f"{pad}\t\tOFFSET {layout.site_text[j]}", f"{pad}\t}}"]
        stack.append((j, depth, True))
        stack.extend((c, depth + 1, False) for c in reversed(children.get(j, [])))
    return lines


def _motion_lines(values: np.ndarray, fps: float) -> list[str]:
    """The MOTION section: frame count, frame time 1 / fps, and one line of values [T, C] per
    frame with 6 decimals."""
    lines = ["MOTION", f"Frames: {values.shape[0]}", f"Frame Time: {_fmt(1.0 / fps)}"]
    fmt = " ".join(["%.6f"] * values.shape[1])
    lines += [fmt % tuple(row) for row in (np.round(values, 6) + 0.0).tolist()]  # + 0.0: no "-0.000000"
    return lines
