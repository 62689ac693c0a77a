"""DeepMimic character and motion files -> `Rig` and `Motion` (metres, Z-up).

Conventions (checked against DeepMimicCore: KinTree.cpp, MathUtil.cpp, SimCharacter.cpp, World.cpp):

- A joint's transform to its parent is `A * R(q)`: `A` is the attach transform (AttachX/Y/Z, and
  AttachThetaX/Y/Z as `cMathUtil::RotateMat(euler)` = Rz(z) * Ry(y) * Rx(x), radians, i.e. rotate
  about X first, then Y, then Z, all about fixed axes). `R(q)` is the frame's quaternion for a
  spherical joint, a rotation of the frame's angle about the joint's local Z for a revolute one, and
  identity for a fixed one. So the full local rotation we store is `rest * animated`, with `rest` the
  AttachTheta rotation. The root is `A * T(pos) * R(q)`: translation `attach + rest(pos)`.
- A frame is `[dt, root pos (3), root quat (w, x, y, z), then per non-root joint in file order:
  4 values (spherical), 1 (revolute) or 0 (fixed)]`; the dt of frame i is the time to frame i+1
  (the last one's is ignored). Frame times are the cumulative sum, as `cMotion::PostProcessFrames`.
  Clips come out uniform at fps = round(1 / median dt) (see `_uniform`); cyclic = Loop "wrap".
- Everything is read in the file's Y-up metres, then `change_basis(..., quat.Y_UP_TO_Z_UP, 1.0)`.
  `source_info`: character_path, joint_types and dof_layout (values per frame, 7 for the root) in
  Rig order, up_axis "Y", and file_order (each Rig joint's position in the file's "Joints").
- Joints: "Parent" refers to the joints' "ID" where every joint has a unique integer ID (DeepMimic
  writes ID == position), otherwise to the position in "Joints". BodyDefs match joints the same way.
- Shapes (Param0..2): sphere diameter Param0; box full extents (Param0, Param1, Param2); capsule
  diameter Param0 and Param1 the distance between the two cap centres along the shape's Y axis
  (`btCapsuleShape(0.5 * Param0, Param1)`, so its total length is Param1 + Param0); cylinder
  diameter Param0 and full height Param1 along Y. A shape's centre is its AttachX/Y/Z in the joint
  frame and its axes are rotated by its AttachTheta (same Euler convention).

Leaf tips (`Rig.end_sites`): let d be the unit direction from the joint to its shape's centre (or, if
the centre is at the joint, the direction of the joint's own offset from its parent, in the joint
frame). The tip is the centre of the shape's face that d points at most directly: sphere, the
surface point along d; box, the centre of the face whose normal is the box axis best aligned with d;
capsule/cylinder, the far end of the axis when d is within 45 degrees of it, else the side point
along d. E.g. the humanoid's ankle box -> its front face (0.1335, -0.0225, 0), the neck sphere -> its
top (0, 0.2775, 0), a wrist sphere at the joint -> radius along the forearm (0, -0.04, 0) (Y-up,
before the basis change). A leaf without a body shape (or a "null"/"plane" one) gets no tip.
"""

from __future__ import annotations

import collections
import os
from pathlib import Path
from typing import Any

import numpy as np

from physanim_jax.geometry import quat
from physanim_jax.rig.skeleton import (
    LIMITS,
    Motion,
    Rig,
    RigImportError,
    change_basis,
    check_frames,
    check_hierarchy,
    check_import,
    check_joint_count,
    name_list,
    naming,
    parse_json,
    read_text,
    resample_times,
    short,
    topological_order,
)

JOINT_DOFS = {"none": 0, "spherical": 4, "revolute": 1, "fixed": 0}
ROOT_DOFS = 7
SHAPES = ("null", "box", "capsule", "sphere", "cylinder", "plane")
# Per shape, the Params that are sizes (metres) and whether 0 is a size: a capsule's cylinder
# part (Param1) may vanish, leaving a sphere; a diameter, extent or height may not.
_SIZES = {
    "sphere": ((0, False),),
    "box": ((0, False), (1, False), (2, False)),
    "capsule": ((0, False), (1, True)),
    "cylinder": ((0, False), (1, False)),
}
_Y, _Z = np.eye(3)[1:]


def load_deepmimic(character_path: str | os.PathLike, motion_paths: list) -> tuple[Rig, list[Motion]]:
    """Read a DeepMimic character file and its motion clips, in metres and MuJoCo's Z-up.

    Raises `RigImportError` naming the file and, where it applies, the frame or joint.
    """
    with naming(character_path):
        data = _read_json(character_path)
        if "Skeleton" not in data:
            if "Frames" in data:
                problem = "this is a DeepMimic motion clip (it has 'Frames'), not a character file (with 'Skeleton')"
                raise RigImportError(character_path, problem)
            raise RigImportError(character_path, "not a DeepMimic character file: no 'Skeleton'")
        rig = _parse_character(character_path, data)
    motions = []
    for p in motion_paths:
        with naming(p):
            motions.append(_parse_motion(p, rig))
    rig, motions = change_basis(rig, motions, quat.Y_UP_TO_Z_UP, 1.0)
    check_import(rig, motions)
    return rig, motions


def euler_xyz_to_quat(theta: np.ndarray) -> np.ndarray:
    """DeepMimic's AttachTheta (x, y, z radians) as a quaternion: Rz(z) * Ry(y) * Rx(x)."""
    return quat.from_euler(np.rad2deg(np.asarray(theta, dtype=np.float64)[..., ::-1]), "ZYX")


def shape_tip(shape: str, centre: np.ndarray, theta: np.ndarray, params: np.ndarray, fallback_dir: np.ndarray) -> np.ndarray | None:
    """Tip point (joint frame) of a DeepMimic body shape, by the rule in the module docstring.

    `fallback_dir` is used when the centre is at the joint. None for shapes without extent.
    """
    centre = np.asarray(centre, dtype=np.float64)
    params = np.asarray(params, dtype=np.float64)
    norm = np.linalg.norm(centre)
    d = centre / norm if norm > 1e-9 else np.asarray(fallback_dir, dtype=np.float64)
    rot = euler_xyz_to_quat(theta)
    ds = quat.rotate(quat.conj(rot), d)  # d in the shape's own axes
    if shape == "sphere":
        return centre + 0.5 * params[0] * d
    if shape == "box":
        a = int(np.argmax(np.abs(ds)))
        face = np.zeros(3)
        face[a] = np.sign(ds[a]) * 0.5 * params[a]
        return centre + quat.rotate(rot, face)
    if shape in ("capsule", "cylinder"):
        r = 0.5 * params[0]
        half = 0.5 * params[1] + (r if shape == "capsule" else 0.0)
        radial = np.array([ds[0], 0.0, ds[2]])
        if abs(ds[1]) >= np.linalg.norm(radial):
            return centre + quat.rotate(rot, np.array([0.0, np.sign(ds[1]) * half, 0.0]))
        return centre + quat.rotate(rot, r * radial / np.linalg.norm(radial))
    return None


def _read_json(path: Any) -> dict:
    text = read_text(path)
    data = parse_json(path, text)
    if not isinstance(data, dict):
        raise RigImportError(path, f"not a DeepMimic file: the top level is a JSON {type(data).__name__}, not an object")
    return data


def _number(path: Any, entry: dict, key: str, default: float, where: str) -> float:
    value = entry.get(key, default)
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not abs(value) <= LIMITS.max_value:
        raise RigImportError(path, f"{key} must be a finite number within +-{LIMITS.max_value:g}, got {short(value)}", where=where)
    return float(value)


def _keys(entries: list) -> list:
    """Reference keys of joint/body entries: their IDs if every one has a unique integer ID, else positions."""
    ids = [e.get("ID") if isinstance(e, dict) else None for e in entries]
    if all(isinstance(i, int) and not isinstance(i, bool) for i in ids) and len(set(ids)) == len(ids):
        return ids
    return list(range(len(entries)))


def _parse_character(path: Any, data: dict) -> Rig:
    """The Rig, still Y-up as in the file."""
    skeleton = data["Skeleton"]
    joints = skeleton.get("Joints") if isinstance(skeleton, dict) else None
    if joints is None:
        raise RigImportError(path, "'Skeleton' has no 'Joints'")
    if not isinstance(joints, list) or not joints:
        raise RigImportError(path, "'Skeleton' 'Joints' must be a non-empty list")
    check_joint_count(path, len(joints))

    keys = _keys(joints)
    key_to_pos = {k: i for i, k in enumerate(keys)}
    names, types, parents_pos, offsets, rests = [], [], [], [], []
    for i, j in enumerate(joints):
        where = f"joint {i}"
        if not isinstance(j, dict):
            raise RigImportError(path, "a joint must be a JSON object", where=where)
        name = str(j.get("Name", f"joint{keys[i]}"))
        where = f"joint {i} {short(name)}"
        jtype = j.get("Type")
        if not isinstance(jtype, str) or jtype not in JOINT_DOFS:
            raise RigImportError(path, f"unknown joint Type {short(jtype)}; expected one of {', '.join(JOINT_DOFS)}", where=where)
        parent = j.get("Parent")
        if parent == -1:
            parents_pos.append(-1)
        elif isinstance(parent, int) and not isinstance(parent, bool) and key_to_pos.get(parent, i) != i:
            parents_pos.append(key_to_pos[parent])
        else:
            raise RigImportError(path, f"Parent {short(parent)} is not another joint's ID (or -1 for the root)", where=where)
        names.append(name)
        types.append(jtype)
        offsets.append([_number(path, j, f"Attach{a}", 0.0, where) for a in "XYZ"])
        rests.append([_number(path, j, f"AttachTheta{a}", 0.0, where) for a in "XYZ"])

    roots = [i for i, p in enumerate(parents_pos) if p == -1]
    if len(roots) != 1:
        found = name_list([names[i] for i in roots])
        raise RigImportError(path, f"expected exactly one root joint (Parent -1), found {len(roots)}: {found}")
    for i, t in enumerate(types):
        if t == "none" and i != roots[0]:
            raise RigImportError(path, "joint Type 'none' is only for the root", where=f"joint {i} {short(names[i])}")

    try:
        order, parents = topological_order(np.asarray(parents_pos))
    except ValueError:
        stuck = [names[i] for i in range(len(parents_pos)) if not _reaches(parents_pos, i, roots[0])]
        raise RigImportError(path, f"joints not connected to the root (a Parent cycle?): {name_list(stuck)}") from None
    check_hierarchy(path, parents)
    order, parents = order.tolist(), parents.tolist()
    offsets_r = np.array([offsets[p] for p in order])
    rests_r = euler_xyz_to_quat(np.array([rests[p] for p in order]))
    dof_layout = [ROOT_DOFS if r == 0 else JOINT_DOFS[types[p]] for r, p in enumerate(order)]

    children = {r: [c for c, pr in enumerate(parents) if pr == r] for r in range(len(order))}
    bodies = _body_defs(path, data, keys)
    end_sites = {}
    for r, pos in enumerate(order):
        body = bodies.get(keys[pos])
        if children[r] or body is None:
            continue
        off = offsets_r[r]
        bone = quat.rotate(quat.conj(rests_r[r]), off)
        fallback = bone / np.linalg.norm(bone) if np.linalg.norm(bone) > 1e-9 else _Y
        tip = shape_tip(body[0], body[1], body[2], body[3], fallback)
        if tip is not None:
            end_sites[r] = tip

    return Rig(
        name=Path(path).stem,
        joint_names=tuple(names[p] for p in order),
        parents=np.array(parents),
        offsets=offsets_r,
        rest_rotations=rests_r,
        end_sites=end_sites,
        source=str(path),
        source_format="deepmimic",
        source_info={
            "character_path": str(path),
            "joint_types": [types[p] for p in order],
            "dof_layout": dof_layout,
            "up_axis": "Y",
            "file_order": list(order),
        },
    )


def _reaches(parents: list[int], i: int, root: int) -> bool:
    """Whether joint i's chain of parents reaches the root (no cycle)."""
    seen = set()
    while i != root and i not in seen and i >= 0:
        seen.add(i)
        i = parents[i]
    return i == root


def _body_defs(path: Any, data: dict, joint_keys: list) -> dict:
    """Joint key -> (shape, centre [3], theta [3], params [3]) from "BodyDefs"."""
    defs = data.get("BodyDefs", [])
    if not isinstance(defs, list):
        raise RigImportError(path, "'BodyDefs' must be a list")
    ids = _keys(defs)
    # Without their own IDs, body definitions follow the joints' positions.
    keys = ids if ids != list(range(len(defs))) or joint_keys == ids else [joint_keys[i] if i < len(joint_keys) else None for i in ids]
    out = {}
    for i, b in enumerate(defs):
        where = f"BodyDefs {i}"
        if not isinstance(b, dict):
            raise RigImportError(path, "a body definition must be a JSON object", where=where)
        shape = b.get("Shape", "null")
        if not isinstance(shape, str) or shape not in SHAPES:
            raise RigImportError(path, f"unknown body Shape {short(shape)}; expected one of {', '.join(SHAPES)}", where=where)
        params = np.array([_number(path, b, f"Param{k}", 0.0, where) for k in range(3)])
        for k, zero_ok in _SIZES.get(shape, ()):
            if not (0.0 <= params[k] <= LIMITS.max_length and (zero_ok or params[k] > 0.0)):
                bound = f"{'>=' if zero_ok else '>'} 0 and at most {LIMITS.max_length:g} m"
                raise RigImportError(path, f"{shape} size Param{k} must be {bound}, got {params[k]:g}", where=where)
        out[keys[i]] = (
            shape,
            np.array([_number(path, b, f"Attach{a}", 0.0, where) for a in "XYZ"]),
            np.array([_number(path, b, f"AttachTheta{a}", 0.0, where) for a in "XYZ"]),
            params,
        )
    return out


def _parse_motion(path: Any, rig: Rig) -> Motion:
    """One clip of `rig` (both still Y-up), resampled uniformly."""
    data = _read_json(path)
    if "Frames" not in data:
        if "Skeleton" in data:
            raise RigImportError(path, "this is a DeepMimic character file (it has 'Skeleton'), not a motion clip (with 'Frames')")
        raise RigImportError(path, "not a DeepMimic motion file: no 'Frames'")
    loop = data.get("Loop", "none")
    if loop not in ("wrap", "none"):
        raise RigImportError(path, f"unknown Loop {short(loop)}; expected 'wrap' or 'none'")
    frames = data["Frames"]
    if not isinstance(frames, list):
        raise RigImportError(path, "'Frames' must be a list of frames")
    if not frames:
        raise RigImportError(path, "motion has no frames")
    check_frames(path, len(frames), rig.num_joints)

    values = _frame_values(path, frames, rig)
    dts = values[:, 0]
    if np.any(dts[:-1] <= 0):
        k = int(np.nonzero(dts[:-1] <= 0)[0][0])
        raise RigImportError(path, f"frame duration dt must be positive, got {dts[k]} (only the last frame's dt may be 0)", where=f"frame {k}")
    if dts[-1] < 0:
        raise RigImportError(path, f"frame duration dt must not be negative, got {dts[-1]}", where=f"frame {len(dts) - 1}")
    # The dts that set the clip's timing (the last one only for a single pose) span 1 ms to 1 s.
    shortest, longest = 1.0 / LIMITS.max_fps, 1.0 / LIMITS.min_fps
    timing = dts[:-1] if len(dts) > 1 else dts[dts > 0]
    if np.any((timing < shortest) | (timing > longest)):
        k = int(np.nonzero((timing < shortest) | (timing > longest))[0][0])
        raise RigImportError(
            path,
            f"frame duration dt {dts[k]:.6g} s is outside {shortest:g} to {longest:g} s ({LIMITS.min_fps:g} to {LIMITS.max_fps:g} fps)",
            where=f"frame {k}",
        )

    translations, rotations = _local_transforms(path, values, rig)
    fps, translations, rotations = _uniform(path, dts, translations, rotations)
    return Motion(name=Path(path).stem, fps=fps, translations=translations, rotations=rotations, cyclic=loop == "wrap", source=str(path))


def _frame_values(path: Any, frames: list, rig: Rig) -> np.ndarray:
    """[T, N] frame values after checking each frame's length, type and finiteness."""
    expected = 1 + sum(rig.source_info["dof_layout"])
    lengths = [len(f) if isinstance(f, list) else -1 for f in frames]
    common = collections.Counter(lengths).most_common(1)[0][0]
    if common != expected and common >= 0:
        k = lengths.index(common)
        raise RigImportError(
            path,
            f"motion is for another rig than {rig.source}: expected {expected} values per frame "
            f"(dt + 7 root + 4 per spherical + 1 per revolute joint), got {common}",
            where=f"frame {k}",
        )
    for k, n in enumerate(lengths):
        if n < 0:
            raise RigImportError(path, f"a frame must be a list of numbers, got {type(frames[k]).__name__}", where=f"frame {k}")
        if n != expected:
            raise RigImportError(path, f"wrong number of values: expected {expected}, got {n}", where=f"frame {k}")
    try:
        values = np.array(frames, dtype=np.float64)
    except (TypeError, ValueError, OverflowError):  # OverflowError: an integer beyond float64
        culprits = ((k, v) for k, f in enumerate(frames) for v in f if not isinstance(v, (int, float)) or abs(v) > LIMITS.max_value)
        k, v = next(culprits, (0, None))
        problem = "a frame must contain only numbers" if not isinstance(v, (int, float)) else f"a value beyond +-{LIMITS.max_value:g}"
        raise RigImportError(path, f"{problem}, got {short(v)}", where=f"frame {k}") from None
    with np.errstate(invalid="ignore"):
        bad = ~(np.abs(values) <= LIMITS.max_value)
    if bad.any():
        k, c = (int(x) for x in np.argwhere(bad)[0])
        v, owner = values[k, c], _column_owner(rig, c)
        if np.isfinite(v):
            problem = f"value {v:g} for {owner} is beyond +-{LIMITS.max_value:g}"
        else:
            problem = f"non-finite value {v:g} for {owner}"
        raise RigImportError(path, problem, where=f"frame {k}")
    return values


def _column_owner(rig: Rig, column: int) -> str:
    """What frame value `column` belongs to, for error messages."""
    if column == 0:
        return "dt"
    start = 1
    for r in _value_order(rig):
        n = rig.source_info["dof_layout"][r]
        if column < start + n:
            return f"joint {short(rig.joint_names[r])}"
        start += n
    return f"column {column}"


def _value_order(rig: Rig) -> list[int]:
    """Rig joints in the order their values appear in a frame: root, then the others in file order."""
    file_order = rig.source_info["file_order"]
    return [0] + sorted(range(1, rig.num_joints), key=lambda r: file_order[r])


def _local_transforms(path: Any, values: np.ndarray, rig: Rig) -> tuple[np.ndarray, np.ndarray]:
    """Full local translations [T, J, 3] and rotations [T, J, 4] (rest * animated) of every frame."""
    t_count, j_count = values.shape[0], rig.num_joints
    translations = np.broadcast_to(rig.offsets, (t_count, j_count, 3)).copy()
    rotations = np.broadcast_to(rig.rest_rotations, (t_count, j_count, 4)).copy()
    types = rig.source_info["joint_types"]
    col = 1
    for r in _value_order(rig):
        rest = rig.rest_rotations[r]
        if r == 0:
            translations[:, 0] = rig.offsets[0] + quat.rotate(rest, values[:, col : col + 3])
            rotations[:, 0] = quat.mul(rest, _checked_quat(path, values[:, col + 3 : col + 7], rig.joint_names[0]))
            col += ROOT_DOFS
        elif types[r] == "spherical":
            rotations[:, r] = quat.mul(rest, _checked_quat(path, values[:, col : col + 4], rig.joint_names[r]))
            col += 4
        elif types[r] == "revolute":
            rotations[:, r] = quat.mul(rest, quat.from_axis_angle(np.broadcast_to(_Z, (t_count, 3)), values[:, col]))
            col += 1
    return translations, rotations


def _checked_quat(path: Any, q: np.ndarray, joint: str) -> np.ndarray:
    norms = np.linalg.norm(q, axis=-1)
    if np.any(norms < 1e-6):
        k = int(np.nonzero(norms < 1e-6)[0][0])
        raise RigImportError(path, f"zero quaternion for joint {joint!r}", where=f"frame {k}")
    return q / norms[:, None]


def _uniform(path: Any, dts: np.ndarray, translations: np.ndarray, rotations: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
    """(fps, translations, rotations) sampled uniformly at round(1 / median dt).

    Clips whose dts all match 1/fps to 0.1% keep their frames untouched. Others are resampled;
    when their span is within 1% of a whole number of frames, times are stretched to it first
    so that the loop's closing frame (DeepMimic's dts are 0.033332, not 1/30) is not dropped.
    A resampled clip over `LIMITS.max_frames` (one long dt) is refused naming `path`.
    """
    steps = dts[:-1]
    if steps.size == 0:
        # A single pose: its own dt if it has one, else DeepMimic's usual 30 Hz.
        return (float(max(1, round(1.0 / dts[0]))) if dts[0] > 0 else 30.0), translations, rotations
    fps = float(max(1, round(1.0 / float(np.median(steps)))))
    if np.all(np.abs(steps * fps - 1.0) <= 1e-3):
        return fps, translations, rotations
    times = np.concatenate([[0.0], np.cumsum(steps)])
    frames = times[-1] * fps
    if abs(frames - round(frames)) <= 1e-2 * frames:
        times = times * (round(frames) / frames)
    check_frames(path, np.floor(times[-1] * fps + 1e-6) + 1, translations.shape[1])
    translations, rotations = resample_times(times, translations, rotations, fps)
    return fps, translations, rotations
