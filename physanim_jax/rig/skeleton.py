"""`Rig` and `Motion`: the one skeleton representation every importer produces.

Conventions, stated once for the whole package:
- Units are metres, the world is Z-up (MuJoCo's), gravity is -Z.
- Quaternions are (w, x, y, z) (see `physanim_jax.geometry.quat`).
- Joints are in topological order: `parents[j] < j`, the root is joint 0 with parent -1.
- A joint's local transform maps its own frame into its parent's frame:
  `x_parent = translation + rotate(rotation, x_joint)`. The root's "parent" is the world.
- `Motion.rotations` are full local rotations (they include the rest rotation), as
  BVH channels and USD `ComputeJointLocalTransforms` give them.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import os
import stat
import unicodedata
import urllib.parse
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from physanim_jax.errors import PhysanimError
from physanim_jax.geometry import quat


@dataclasses.dataclass(frozen=True)
class ImportLimits:
    """What the importers accept. Files beyond these are refused with a clear message, checked
    before the allocation or MuJoCo compile they would blow up; real rigs and clips sit far inside."""

    max_joints: int = 512
    """Joints per rig: a full-body rig with fingers and face has ~200; every joint becomes a
    MuJoCo body, and 10,000 of them made the compile hang or run out of memory."""
    max_depth: int = 128
    """Joints in the longest parent chain (a humanoid has ~10-20): MJCF nests one body per level,
    and a 2,000-deep chain wrote XML deeper than MuJoCo's parser accepts."""
    max_channels: int = 6
    """Channels per BVH joint: three positions and three rotations."""
    max_frames: int = 100_000
    """Frames per clip after resampling (14 minutes at 120 fps): bounds what a frame time, a
    DeepMimic dt or a USD time-code span can make the importer allocate."""
    max_samples: int = 4_000_000
    """Frames x joints per clip (100,000 frames of 40 joints): an import peaks at ~250 bytes per
    sample (a 20,000-frame, 100-joint BVH at 750 MB), so this keeps one under ~1.3 GB."""
    min_fps: float = 1.0
    """Slowest frame rate (the longest frame time is 1 s); slower is a corrupt header, not mocap."""
    max_fps: float = 1000.0
    """Fastest frame rate (the shortest frame time is 1 ms); also the range of USD timeCodesPerSecond,
    since every time code becomes at least one frame."""
    max_length: float = 1e4
    """Metres, the largest |coordinate| of an offset, End Site or translation after scaling:
    MuJoCo sizes, masses and inertias of bigger bodies overflow or lose all precision."""
    min_unit: float = 1e-6
    """Smallest metres per file unit (a scale argument, a USD metersPerUnit): a micrometre."""
    max_unit: float = 1e6
    """Largest metres per file unit: 1000 km. Beyond either, the unit is a corrupt number."""
    max_value: float = 1e9
    """Largest |number| in a file (offsets, channel values, angles, matrix entries, time codes),
    before any unit is applied, so no arithmetic of the importers overflows."""
    max_text_bytes: int = 128 * 2**20
    """Size of a BVH or DeepMimic text file, read whole into memory: any clip within
    `max_samples` fits (4,000,000 BVH samples of 3 channels at ~7 characters is 84 MB)."""
    max_file_bytes: int = 2**30
    """Size of a binary file read whole (a .glb), and of each file a rig file references (a
    glTF buffer or image): 1 GiB, far more than a character's meshes and textures take."""
    max_message: int = 300
    """Characters of an error message after the file path, on one line."""


LIMITS = ImportLimits()


def short(text: Any, limit: int = 40) -> str:
    """`repr(text)` cut to about `limit` characters, for quoting file content in a message."""
    r = repr(text)
    if len(r) <= limit:
        return r
    quote = r[-1] if r[-1] in "'\"" else ""
    return r[: limit - 3 - len(quote)] + "..." + quote


def name_list(names: Sequence[Any], shown: int = 3) -> str:
    """`['a', 'b', 'c', ... 9,997 more]`: a list of names (or indices) bounded for a one-line message."""
    names = list(names)
    head = ", ".join(short(n) for n in names[:shown])
    more = len(names) - shown
    return f"[{head}, ... {more:,} more]" if more > 0 else f"[{head}]"


class RigImportError(PhysanimError):
    """A rig or motion file that cannot be read; the message names the file and the problem,
    on one line of at most `LIMITS.max_message` characters after the path."""

    def __init__(self, path: Any, problem: str, where: str | None = None):
        super().__init__(path, problem, where, LIMITS.max_message)


@dataclasses.dataclass(frozen=True, eq=False)
class Rig:
    """A skeleton in its rest pose.

    Attributes:
      name: character name (file stem unless the format names it).
      joint_names: [J] unique names.
      parents: [J] int parent index, -1 for the root, `parents[j] < j`.
      offsets: [J, 3] rest local translation in the parent frame (metres); the root's is
        its rest world position.
      rest_rotations: [J, 4] rest local rotation (w, x, y, z).
      end_sites: joint index -> [3] tip offset in that joint's frame (BVH End Sites, or a
        tip derived from the format's shapes); the ragdoll uses them to size leaf bodies.
      source: path of the file it came from.
      source_format: "bvh", "usd" or "deepmimic".
      source_info: what a writer needs to write back in the source's own conventions
        (channel orders, scale, up axis, prim paths...). Format-specific, read-only.
    """

    name: str
    joint_names: tuple[str, ...]
    parents: np.ndarray
    offsets: np.ndarray
    rest_rotations: np.ndarray
    end_sites: Mapping[int, np.ndarray]
    source: str = ""
    source_format: str = ""
    source_info: Mapping[str, Any] = dataclasses.field(default_factory=dict)

    def __post_init__(self):
        n = len(self.joint_names)
        parents = np.asarray(self.parents, dtype=np.int64)
        if n == 0:
            raise RigImportError(self.source, "skeleton has no joints")
        if parents.shape != (n,) or parents[0] != -1 or np.any(parents[1:] >= np.arange(1, n)) or np.any(parents[1:] < 0):
            raise ValueError(f"{self.source}: parents must be topologically ordered with a single root at 0")
        if len(set(self.joint_names)) != n:
            raise RigImportError(self.source, "joint names are not unique")
        for name in self.joint_names:
            # MuJoCo's XML turns a "\r" into "\n" (and so on), and the hinge named after the
            # joint is then never found again.
            if not isinstance(name, str) or any(unicodedata.category(c) == "Cc" for c in name):
                raise RigImportError(self.source, f"joint name {short(name, 60)} holds a control character (a line break, tab...)")
        object.__setattr__(self, "parents", parents)
        object.__setattr__(self, "offsets", np.asarray(self.offsets, dtype=np.float64).reshape(n, 3))
        object.__setattr__(self, "rest_rotations", quat.normalize(np.asarray(self.rest_rotations).reshape(n, 4)))
        object.__setattr__(self, "end_sites", {int(k): np.asarray(v, dtype=np.float64) for k, v in self.end_sites.items()})

    @property
    def num_joints(self) -> int:
        return len(self.joint_names)

    def index(self, name: str) -> int:
        """Index of the joint called `name`."""
        try:
            return self.joint_names.index(name)
        except ValueError:
            raise KeyError(f"rig {self.name!r} has no joint {name!r}") from None

    def children(self, j: int) -> list[int]:
        """Direct children of joint j, in index order."""
        return [int(c) for c in np.nonzero(self.parents == j)[0]]

    def rest_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """World (positions [J, 3], rotations [J, 4]) of the rest pose."""
        return forward_kinematics(self, self.rest_rotations, self.offsets)


@dataclasses.dataclass(frozen=True, eq=False)
class Motion:
    """An animation clip of a `Rig`, sampled uniformly.

    Attributes:
      name: clip name.
      fps: frames per second.
      translations: [T, J, 3] local translations (the root's is its world position).
        Joints that the source does not animate carry their rest offset.
      rotations: [T, J, 4] full local rotations (w, x, y, z).
      cyclic: whether the clip loops (DeepMimic "wrap"); BVH and USD do not say, so False.
      source: path of the file it came from.
    """

    name: str
    fps: float
    translations: np.ndarray
    rotations: np.ndarray
    cyclic: bool = False
    source: str = ""

    def __post_init__(self):
        tr = np.asarray(self.translations, dtype=np.float64)
        rot = np.asarray(self.rotations, dtype=np.float64)
        if tr.ndim != 3 or tr.shape[-1] != 3 or rot.shape != tr.shape[:2] + (4,):
            raise ValueError(f"{self.source}: translations [T, J, 3] and rotations [T, J, 4] disagree: {tr.shape} {rot.shape}")
        if tr.shape[0] == 0:
            raise RigImportError(self.source, "motion has no frames")
        if not (np.all(np.isfinite(tr)) and np.all(np.isfinite(rot))):
            frame = int(np.nonzero(~(np.isfinite(tr).all(axis=(1, 2)) & np.isfinite(rot).all(axis=(1, 2))))[0][0])
            raise RigImportError(self.source, "non-finite (NaN or inf) values", where=f"frame {frame}")
        norms = np.linalg.norm(rot, axis=-1)
        if np.any(norms < 1e-9):
            frame, joint = (int(i[0]) for i in np.nonzero(norms < 1e-9))
            raise RigImportError(self.source, f"zero-length rotation quaternion for joint {joint}", where=f"frame {frame}")
        if not (np.isfinite(self.fps) and self.fps > 0):
            raise RigImportError(self.source, f"frame rate must be positive, got {self.fps}")
        object.__setattr__(self, "translations", tr)
        object.__setattr__(self, "rotations", quat.normalize(rot))

    @property
    def num_frames(self) -> int:
        return self.translations.shape[0]

    @property
    def duration(self) -> float:
        """Seconds from the first frame to the last."""
        return (self.num_frames - 1) / self.fps

    @property
    def root_positions(self) -> np.ndarray:
        """[T, 3] world position of the root joint."""
        return self.translations[:, 0]

    def replace(self, **changes) -> Motion:
        return dataclasses.replace(self, **changes)


def topological_order(parents: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(order, new_parents) putting parents before children, for importers whose files may not.

    `parents` [J] holds parent indices (-1 for roots). `order` [J] is the old index of each new
    joint (the identity when the input is already ordered; otherwise the earliest joint whose
    parent is placed goes next), `new_parents` the parents in the new order. Raises ValueError
    naming the old indices that no root reaches (a cycle).
    """
    parents = np.asarray(parents, dtype=np.int64)
    n = len(parents)
    order, placed = [], np.zeros(n, bool)
    while len(order) < n:
        ready = np.nonzero(~placed & ((parents < 0) | placed[np.maximum(parents, 0)]))[0]
        if len(ready) == 0:
            raise ValueError(f"joints {name_list(np.nonzero(~placed)[0].tolist())} are not connected to a root (a parent cycle?)")
        order.append(int(ready[0]))
        placed[ready[0]] = True
    new_index = np.empty(n, np.int64)
    new_index[order] = np.arange(n)
    new_parents = np.array([-1 if parents[old] < 0 else new_index[parents[old]] for old in order], dtype=np.int64)
    return np.asarray(order), new_parents


# What numpy, json and the interpreter raise on corrupt input that no specific check caught.
_CORRUPT = (UnicodeError, RecursionError, MemoryError, OverflowError, FloatingPointError, np.linalg.LinAlgError)


@contextlib.contextmanager
def naming(path: Any):
    """The importers' last resort behind their own checks: what a corrupt file makes numpy, json
    or the interpreter raise (`_CORRUPT`) becomes RigImportError naming it."""
    try:
        yield
    except RigImportError:
        raise
    except _CORRUPT as e:
        raise RigImportError(path, f"cannot read file ({type(e).__name__}: {e})") from None


def read_text(path: Any, errors: str = "strict") -> str:
    """The whole text file at `path` (UTF-8, a BOM dropped), at most `LIMITS.max_text_bytes` long;
    RigImportError when it cannot be read, is too big, or (errors="strict") is not UTF-8."""
    try:
        with open(path, "rb") as f:
            data = f.read(LIMITS.max_text_bytes + 1)
    except OSError as e:
        raise RigImportError(path, f"cannot read file: {e.strerror or e}") from None
    if len(data) > LIMITS.max_text_bytes:
        raise RigImportError(path, f"file is over {LIMITS.max_text_bytes // 2**20} MiB; at most that much text is read")
    try:
        return data.decode("utf-8-sig", errors=errors)
    except UnicodeDecodeError as e:
        byte = data[e.start : e.start + 1]
        raise RigImportError(path, f"not UTF-8 text (byte {e.start:,} is {byte!r}): a binary or damaged file?") from None


def referenced_file(path: Any, reference: str, what: str, percent_encoded: bool = False) -> Path:
    """The file that `reference`, a path in the rig file `path` (relative to its folder, or
    absolute; percent-decoded first when `percent_encoded`, as glTF URIs are), names, every
    symlink resolved. RigImportError, one line naming `path`, `what` ("buffer 0") and the
    reference, unless it lies in the rig file's folder or below and, where it exists, is a
    regular file. A rig file is untrusted input: what it references is read into the import
    and copied into written results, so "../../secret", "%2Fetc%2Fpasswd" or a link out of
    the folder must not be followed, nor a device or FIFO (/dev/zero never ends, a FIFO blocks)."""
    folder = Path(os.path.abspath(path)).parent.resolve()
    try:
        file = (folder / (urllib.parse.unquote(reference) if percent_encoded else reference)).resolve()
    except (OSError, ValueError, RuntimeError):  # a NUL byte, a symlink loop
        raise RigImportError(path, f"{what}: {short(reference, 60)} is not a usable file path") from None
    if not file.is_relative_to(folder):
        raise RigImportError(path, f"{what}: {short(reference, 60)} is outside the file's folder; only files in it or below are read")
    if file.exists() and not file.is_file():
        raise RigImportError(path, f"{what}: {short(reference, 60)} is not a regular file")
    return file


def read_referenced(path: Any, reference: str, what: str, length: int | None = None, percent_encoded: bool = False) -> bytes:
    """The bytes of `referenced_file(path, reference, what, percent_encoded)`: its first `length`
    (a declared size; RigImportError when the file holds fewer), else all of it, at most
    `LIMITS.max_file_bytes` either way."""
    file = referenced_file(path, reference, what, percent_encoded)
    limit = LIMITS.max_file_bytes
    if length is not None and length > limit:
        raise RigImportError(path, f"{what}: declared as {_count(length)} bytes; at most {limit:,} are read")
    flags = os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_NOFOLLOW", 0) | getattr(os, "O_CLOEXEC", 0)
    try:
        # Non-blocking, and checked again once open: the file may have been swapped since.
        with os.fdopen(os.open(file, flags), "rb") as f:
            if not stat.S_ISREG(os.fstat(f.fileno()).st_mode):
                raise RigImportError(path, f"{what}: {short(reference, 60)} is not a regular file")
            data = f.read(limit + 1 if length is None else length)
    except OSError as e:
        raise RigImportError(path, f"{what}: cannot read {short(reference, 60)}: {e.strerror or e}") from None
    if length is not None and len(data) < length:
        raise RigImportError(path, f"{what}: {short(reference, 60)} holds {len(data):,} bytes, {length:,} are declared (truncated?)")
    if len(data) > limit:
        raise RigImportError(path, f"{what}: {short(reference, 60)} is over {limit:,} bytes; at most that much is read")
    return data


def _count(x: float) -> str:
    """A possibly astronomical count, short: 1,000,001 or 1e+300."""
    return f"{x:,.0f}" if x < 1e15 else f"{x:.3g}"


def hierarchy_depth(parents: np.ndarray) -> int:
    """Joints in the longest root-to-leaf chain of topologically ordered `parents`."""
    depth = np.zeros(len(parents), np.int64)
    for j, p in enumerate(parents):
        depth[j] = 1 if p < 0 else depth[p] + 1
    return int(depth.max(initial=0))


def check_joint_count(path: Any, count: int, where: str | None = None) -> None:
    """RigImportError when a rig has more joints than `LIMITS.max_joints`."""
    if count > LIMITS.max_joints:
        raise RigImportError(path, f"{_count(count)} joints; at most {LIMITS.max_joints} per rig", where=where)


def check_hierarchy(path: Any, parents: np.ndarray, where: str | None = None) -> None:
    """RigImportError when topologically ordered `parents` exceed the joint or depth limit."""
    check_joint_count(path, len(parents), where)
    depth = hierarchy_depth(parents)
    if depth > LIMITS.max_depth:
        raise RigImportError(path, f"the hierarchy is {depth} joints deep; at most {LIMITS.max_depth}", where=where)


def check_values(path: Any, values: Any, what: str, where: str | None = None, limit: float | None = None) -> np.ndarray:
    """`values` as float64, or RigImportError naming the first that is not finite or beyond
    `limit` (default `LIMITS.max_value`, raw file numbers) in magnitude."""
    limit = LIMITS.max_value if limit is None else limit
    values = np.asarray(values, dtype=np.float64)
    with np.errstate(invalid="ignore"):
        bad = ~(np.abs(values) <= limit)
    if bad.any():
        index = tuple(int(i) for i in np.argwhere(bad)[0])
        v = float(values[index])
        problem = f"non-finite {what} {v}" if not np.isfinite(v) else f"{what} {v:.6g} is beyond +-{limit:g}"
        at = f"index {index[0] if len(index) == 1 else list(index)}" if values.ndim else None
        raise RigImportError(path, problem, where=", ".join(x for x in (where, at) if x) or None)
    return values


def check_scale(path: Any, scale: float, what: str = "scale") -> float:
    """A unit (metres per file unit) within `LIMITS.min_unit` to `max_unit`, else RigImportError."""
    try:
        scale = float(scale)
    except (TypeError, ValueError):
        raise RigImportError(path, f"{what} must be a number, got {short(scale)}") from None
    if not LIMITS.min_unit <= scale <= LIMITS.max_unit:
        raise RigImportError(path, f"{what} must be {LIMITS.min_unit:g} to {LIMITS.max_unit:g} (metres per unit), got {scale:g}")
    return scale


def check_fps(path: Any, fps: float, where: str | None = None) -> None:
    """RigImportError unless `fps` is within `LIMITS.min_fps` to `max_fps`."""
    lim = LIMITS
    if not lim.min_fps <= fps <= lim.max_fps:
        every = f" (a frame every {1.0 / fps:.3g} s)" if fps > 0 else ""
        raise RigImportError(path, f"frame rate {fps:.6g} fps{every} is outside {lim.min_fps:g} to {lim.max_fps:g} fps", where=where)


def check_frames(path: Any, num_frames: float, num_joints: int, where: str | None = None) -> None:
    """RigImportError unless a clip of `num_frames` (possibly still a float: what a header or a
    time span would make) of `num_joints` fits the frame-count and sample limits."""
    lim = LIMITS
    if not num_frames <= lim.max_frames:
        raise RigImportError(path, f"{_count(num_frames)} frames; at most {lim.max_frames:,} per clip", where=where)
    if num_frames * num_joints > lim.max_samples:
        raise RigImportError(
            path, f"{_count(num_frames)} frames x {num_joints} joints; at most {lim.max_samples:,} joint samples per clip", where=where
        )


def check_import(rig: Rig, motions: Sequence[Motion]) -> None:
    """Every limit of `LIMITS` on an imported rig and its clips (metres, after scaling), as
    RigImportError naming the rig's or the clip's file."""
    check_hierarchy(rig.source, rig.parents)
    for j in range(rig.num_joints):
        where = f"joint {short(rig.joint_names[j])}"
        check_values(rig.source, rig.offsets[j], "rest offset (m)", where, LIMITS.max_length)
        if j in rig.end_sites:
            check_values(rig.source, rig.end_sites[j], "End Site (m)", where, LIMITS.max_length)
    for m in motions:
        check_fps(m.source, m.fps)
        check_frames(m.source, m.num_frames, m.translations.shape[1])
        far = np.abs(m.translations).max(axis=(1, 2))
        if np.any(far > LIMITS.max_length):
            f = int(np.argmax(far > LIMITS.max_length))
            check_values(m.source, m.translations[f], "translation (m)", f"frame {f}", LIMITS.max_length)


def forward_kinematics(rig: Rig, rotations: np.ndarray, translations: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World joint positions [..., J, 3] and rotations [..., J, 4] from local transforms.

    `rotations` is [..., J, 4] and `translations` [..., J, 3] (or [J, 3], broadcast).
    """
    rotations = np.asarray(rotations, dtype=np.float64)
    translations = np.broadcast_to(np.asarray(translations, dtype=np.float64), rotations.shape[:-1] + (3,))
    pos = np.empty(rotations.shape[:-1] + (3,))
    rot = np.empty(rotations.shape)
    for j, p in enumerate(rig.parents):
        if p < 0:
            pos[..., j, :] = translations[..., j, :]
            rot[..., j, :] = rotations[..., j, :]
        else:
            pos[..., j, :] = pos[..., p, :] + quat.rotate(rot[..., p, :], translations[..., j, :])
            rot[..., j, :] = quat.mul(rot[..., p, :], rotations[..., j, :])
    return pos, rot


def motion_fk(rig: Rig, motion: Motion) -> tuple[np.ndarray, np.ndarray]:
    """World joint positions [T, J, 3] and rotations [T, J, 4] of every frame of a clip."""
    return forward_kinematics(rig, motion.rotations, motion.translations)


def resample_times(times: np.ndarray, translations: np.ndarray, rotations: np.ndarray, fps: float) -> tuple[np.ndarray, np.ndarray]:
    """Sample a clip given at increasing `times` [T] uniformly at `fps` over the same span.

    Linear interpolation for translations, slerp for rotations. Returns
    (translations [T', J, 3], rotations [T', J, 4]).
    """
    times = np.asarray(times, dtype=np.float64)
    if times.ndim != 1 or times.shape[0] != translations.shape[0] or np.any(np.diff(times) <= 0):
        raise ValueError("resample_times needs strictly increasing times, one per frame")
    span = times[-1] - times[0]
    n = int(np.floor(span * fps + 1e-6)) + 1
    new_t = times[0] + np.arange(n) / fps
    if len(times) == 1:
        return translations[:1].copy(), rotations[:1].copy()
    idx = np.clip(np.searchsorted(times, new_t, side="right") - 1, 0, len(times) - 2)
    frac = np.clip((new_t - times[idx]) / (times[idx + 1] - times[idx]), 0.0, 1.0)
    tr = translations[idx] + frac[:, None, None] * (translations[idx + 1] - translations[idx])
    rot = quat.slerp(rotations[idx], rotations[idx + 1], np.broadcast_to(frac[:, None], (n, rotations.shape[1])))
    return tr, rot


def resample(motion: Motion, fps: float) -> Motion:
    """The same clip sampled uniformly at another frame rate (same start and span)."""
    times = np.arange(motion.num_frames) / motion.fps
    tr, rot = resample_times(times, motion.translations, motion.rotations, fps)
    return motion.replace(fps=float(fps), translations=tr, rotations=rot)


def change_basis(rig: Rig, motions: list[Motion], basis: np.ndarray, scale: float = 1.0) -> tuple[Rig, list[Motion]]:
    """Express a rig and its motions in another world frame and unit.

    `basis` is the quaternion taking source-world vectors to target-world vectors (e.g.
    `quat.Y_UP_TO_Z_UP`); `scale` multiplies lengths (source unit -> metres). Every local
    frame is conjugated by `basis`, so FK in the new frame is `basis` applied to the old FK.
    """
    inv = quat.conj(basis)

    def conj_rot(q):
        return quat.mul(quat.mul(basis, q), inv)

    new_rig = dataclasses.replace(
        rig,
        offsets=quat.rotate(basis, rig.offsets) * scale,
        rest_rotations=conj_rot(rig.rest_rotations),
        end_sites={j: quat.rotate(basis, v) * scale for j, v in rig.end_sites.items()},
    )
    new_motions = [
        m.replace(translations=quat.rotate(basis, m.translations) * scale, rotations=conj_rot(m.rotations)) for m in motions
    ]
    return new_rig, new_motions


def auto_scale(rest_positions: np.ndarray, end_sites_world: np.ndarray | None = None, target_height: float = 1.7) -> float:
    """A unit guess from a skeleton's height: the power of ten (or the CMU unit) that makes it human-sized.

    Candidates are metres, centimetres, millimetres, inches, and the CMU "mocap unit"
    (0.0564 m, whose standing skeleton is ~30 units tall). The candidate whose
    height is closest to `target_height` (in log space) wins.
    """
    pts = rest_positions if end_sites_world is None else np.concatenate([rest_positions, end_sites_world])
    height = float(np.ptp(pts, axis=0).max())
    if not np.isfinite(height) or height <= 0:
        return 1.0
    candidates = np.array([1.0, 0.01, 0.001, 0.0254, 0.056444])
    return float(candidates[np.argmin(np.abs(np.log(height * candidates / target_height)))])


def file_scale(path: Any, unit: float, rest_positions: np.ndarray, scale: float | None) -> tuple[float, bool]:
    """(metres per file unit, guessed) for a format that states its unit: `scale` if given, else
    `unit`, unless the skeleton (rest positions in file units) then has no human size, where
    `auto_scale` picks the unit (Blender keeps a BVH's units as metres: a 22 m CMU walk)."""
    if scale is not None:
        return check_scale(path, scale), False
    used = unit * auto_scale(np.asarray(rest_positions) * unit)
    return used, used != unit


# --- shared by the importers and writers ---------------------------------------------------


def world_matrices(local: np.ndarray, parents: np.ndarray, skel_world: np.ndarray, path: str, where: str) -> np.ndarray:
    """[T, J, 4, 4] world matrices from parent-local ones (row-vector: child_local * parent_world);
    RigImportError where a chain of scales composes past `LIMITS.max_value`."""
    world = np.empty_like(local)
    with np.errstate(over="ignore", invalid="ignore"):
        for j, p in enumerate(parents):
            world[:, j] = local[:, j] @ (skel_world if p < 0 else world[:, p])
    return check_values(path, world, "composed joint-to-world entry", where)


def locals_from_world(world: np.ndarray, parents: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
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


def unique_name(name: str, used: set[str]) -> str:
    """`name`, or `name_1`, `name_2`... the first not in `used` (which it joins)."""
    out, k = name, 1
    while out in used:
        out, k = f"{name}_{k}", k + 1
    used.add(out)
    return out


def parse_json(path: Any, text: str) -> Any:
    """`text` parsed as JSON; RigImportError naming the file for what `json` refuses (syntax,
    nesting deeper than Python recurses, integers past Python's 4,300-digit limit)."""
    try:
        return json.loads(text)
    except json.JSONDecodeError as e:
        raise RigImportError(path, f"invalid JSON: {e.msg}", where=f"line {e.lineno}, column {e.colno}") from None
    except RecursionError:
        raise RigImportError(path, "invalid JSON: nested too deeply") from None
    except ValueError as e:  # an integer of thousands of digits
        raise RigImportError(path, f"invalid JSON: {e}") from None


def checked_motion(rig: Rig, motion: Motion) -> tuple[np.ndarray, np.ndarray]:
    """The motion's translations [T, J, 3] and rotations [T, J, 4] as float64; ValueError
    unless they have the rig's joint count."""
    n = rig.num_joints
    tr = np.asarray(motion.translations, dtype=np.float64)
    rot = np.asarray(motion.rotations, dtype=np.float64)
    if tr.ndim != 3 or tr.shape[1] != n or rot.shape[:2] != tr.shape[:2]:
        raise ValueError(
            f"motion {motion.name!r} has {tr.shape[1] if tr.ndim == 3 else '?'} joints per frame, "
            f"rig {rig.name!r} has {n}: they do not belong together"
        )
    return tr, rot
