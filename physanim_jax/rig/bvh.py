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
import os

import numpy as np

from physanim_jax.rig import quat
from physanim_jax.rig.skeleton import Motion, Rig, RigImportError, auto_scale, change_basis, forward_kinematics

_POSITION = {"Xposition": 0, "Yposition": 1, "Zposition": 2}
_ROTATION = {"Xrotation": "X", "Yrotation": "Y", "Zrotation": "Z"}


class _Tokens:
    """Whitespace tokens with their line numbers, for error messages that point at the file."""

    def __init__(self, path: str, text: str):
        self.path = path
        self.items = [(tok, n) for n, line in enumerate(text.splitlines(), start=1) for tok in line.split()]
        self.pos = 0

    def next(self, what: str) -> str:
        if self.pos >= len(self.items):
            raise RigImportError(self.path, f"file ends early while reading {what} (truncated file?)")
        tok = self.items[self.pos][0]
        self.pos += 1
        return tok

    def expect(self, word: str) -> None:
        tok = self.next(repr(word))
        if tok != word:
            self.fail(f"expected {word!r}, found {tok!r}", back=1)

    def number(self, what: str) -> float:
        tok = self.next(what)
        try:
            value = float(tok)
        except ValueError:
            self.fail(f"expected a number for {what}, found {tok!r}", back=1)
        if not np.isfinite(value):
            self.fail(f"non-finite value {tok!r} for {what}", back=1)
        return value

    def line(self, back: int = 0) -> int:
        i = min(max(self.pos - back, 0), len(self.items) - 1)
        return self.items[i][1] if self.items else 0

    def fail(self, problem: str, back: int = 0):
        raise RigImportError(self.path, problem, where=f"line {self.line(back)}")


def _parse_hierarchy(tok: _Tokens):
    names, parents, offsets, channels, end_sites = [], [], [], [], {}
    tok.expect("HIERARCHY")
    kind = tok.next("ROOT")
    if kind != "ROOT":
        tok.fail(f"expected 'ROOT', found {kind!r}", back=1)

    def joint(parent: int) -> None:
        name = tok.next("a joint name")
        if name in names:
            tok.fail(f"duplicate joint name {name!r}", back=1)
        index = len(names)
        names.append(name)
        parents.append(parent)
        tok.expect("{")
        tok.expect("OFFSET")
        offsets.append([tok.number(f"OFFSET of {name}") for _ in range(3)])
        tok.expect("CHANNELS")
        count_tok = tok.next("channel count")
        if not count_tok.isdigit():
            tok.fail(f"channel count of {name} must be an integer, found {count_tok!r}", back=1)
        chans = [tok.next(f"channels of {name}") for _ in range(int(count_tok))]
        for c in chans:
            if c not in _POSITION and c not in _ROTATION:
                tok.fail(f"unknown channel {c!r} on joint {name!r}", back=1)
        channels.append(chans)
        while True:
            word = tok.next(f"the body of joint {name}")
            if word == "}":
                return
            if word == "JOINT":
                joint(index)
            elif word == "End":
                tok.expect("Site")
                tok.expect("{")
                tok.expect("OFFSET")
                site = [tok.number(f"End Site of {name}") for _ in range(3)]
                tok.expect("}")
                # A joint with several End Sites keeps the farthest: it sizes the leaf body.
                if index not in end_sites or np.linalg.norm(site) > np.linalg.norm(end_sites[index]):
                    end_sites[index] = np.array(site)
            else:
                tok.fail(f"expected 'JOINT', 'End Site' or '}}' in joint {name!r}, found {word!r}", back=1)

    joint(-1)
    return names, parents, np.array(offsets), channels, end_sites


def _parse_motion(tok: _Tokens, num_values: int) -> tuple[np.ndarray, float]:
    tok.expect("MOTION")
    tok.expect("Frames:")
    frames_tok = tok.next("the frame count")
    if not frames_tok.isdigit():
        tok.fail(f"frame count must be an integer, found {frames_tok!r}", back=1)
    num_frames = int(frames_tok)
    tok.expect("Frame")
    tok.expect("Time:")
    frame_time = tok.number("the frame time")
    if not frame_time > 0:
        tok.fail(f"frame time must be positive, found {frame_time}", back=1)
    if num_frames == 0:
        raise RigImportError(tok.path, "no animation: 'Frames: 0'")
    # Values are read per line so that a short or long frame is reported at its line.
    rows: dict[int, list[str]] = {}
    for t, n in tok.items[tok.pos :]:
        rows.setdefault(n, []).append(t)
    lines = sorted(rows)
    if len(lines) < num_frames:
        raise RigImportError(tok.path, f"truncated file: header says {num_frames} frames, found {len(lines)}")
    if len(lines) > num_frames:
        raise RigImportError(tok.path, f"header says {num_frames} frames but {len(lines)} lines of values follow", where=f"line {lines[num_frames]}")
    data = np.empty((num_frames, num_values))
    for f, n in enumerate(lines):
        values = rows[n]
        if len(values) != num_values:
            raise RigImportError(tok.path, f"frame {f} has {len(values)} values, the hierarchy needs {num_values}", where=f"line {n}")
        try:
            data[f] = [float(v) for v in values]
        except ValueError:
            raise RigImportError(tok.path, f"frame {f} has a value that is not a number", where=f"line {n}") from None
        if not np.all(np.isfinite(data[f])):
            raise RigImportError(tok.path, f"frame {f} has a non-finite (NaN or inf) value", where=f"line {n}")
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
    try:
        with open(path, encoding="utf-8-sig", errors="replace") as f:
            text = f.read()
    except OSError as e:
        raise RigImportError(path, f"cannot read file: {e.strerror}") from None
    if up_axis not in ("Y", "Z"):
        raise ValueError(f"up_axis must be 'Y' or 'Z', got {up_axis!r}")
    tok = _Tokens(path, text)
    names, parents, offsets, channels, end_sites = _parse_hierarchy(tok)
    data, frame_time = _parse_motion(tok, sum(len(c) for c in channels))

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
    return dataclasses.replace(rig, source_info=info), motion
