"""BVH export (`save_bvh`): round trips through `load_bvh`, channel orders, Euler continuity,
generic files for non-BVH rigs, atomic writes and errors."""

from __future__ import annotations

import os
import warnings
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from shared_data import DATA

from physanim_jax.assets import DEFAULT_CHARACTER
from physanim_jax.geometry import quat
from physanim_jax.io import atomic_open
from physanim_jax.rig import bvh
from physanim_jax.rig.bvh import load_bvh, save_bvh
from physanim_jax.rig.skeleton import Motion, Rig, motion_fk

TAIT_BRYAN = ["XYZ", "XZY", "YXZ", "YZX", "ZXY", "ZYX"]
SHARED_BVH = sorted(DATA.glob("**/*.bvh")) if DATA.is_dir() else []


def rot_err(a: np.ndarray, b: np.ndarray) -> float:
    """Largest angle (radians) between two sets of rotations, q and -q alike."""
    return float(np.max(quat.angle(quat.mul(quat.conj(a), b))))


def split_bvh(text: str) -> tuple[list, list[str], np.ndarray]:
    """(hierarchy tokens with numbers as floats, the two timing lines' tokens, frame values [T, C])."""
    lines = text.splitlines()
    m = next(i for i, line in enumerate(lines) if line.strip() == "MOTION")

    def num(t):
        try:
            return float(t)
        except ValueError:
            return t

    head = [num(t) for line in lines[:m] for t in line.split()]
    timing = lines[m + 1].split() + lines[m + 2].split()
    frames = np.array([[float(x) for x in line.split()] for line in lines[m + 3 :] if line.split()])
    return head, timing, frames


def check_round_trip(rig, motion, rig2, motion2) -> tuple[float, float]:
    """Same rig layout and motion; returns (max translation error m, max rotation error rad)."""
    assert rig2.joint_names == rig.joint_names
    np.testing.assert_array_equal(rig2.parents, rig.parents)
    for key in ("channels", "offsets", "end_sites", "up_axis", "scale"):
        assert rig2.source_info[key] == rig.source_info[key], key
    np.testing.assert_allclose(rig2.offsets, rig.offsets, rtol=0, atol=1e-12)
    assert set(rig2.end_sites) == set(rig.end_sites)
    assert motion2.num_frames == motion.num_frames
    assert abs(motion2.fps - motion.fps) < 1e-6
    tr = float(np.max(np.abs(motion2.translations - motion.translations)))
    rot = rot_err(motion.rotations, motion2.rotations)
    assert tr < 1e-5 and rot < 1e-5, (tr, rot)
    return tr, rot


# ---------------------------------------------------------------- Euler extraction


@pytest.mark.parametrize("order", TAIT_BRYAN + ["ZXZ", "YXY"])
def test_euler_candidates_match_from_euler(order):
    """Both triples `save_bvh` chooses from rebuild the rotation with `quat.from_euler` (R = R_a R_b R_c)
    to rounding error, also at and next to gimbal lock; the first is scipy's intrinsic `as_euler`."""
    rng = np.random.default_rng(len(order) + sum(map(ord, order)))
    angles = rng.uniform(-180, 180, (300, 3))
    lock = 90.0 if len(set(order)) == 3 else 180.0
    angles[:20, 1] = lock * rng.choice([-1, 1], 20)
    angles[20:40, 1] = lock + rng.uniform(-1e-4, 1e-4, 20)
    angles[40:60, 1] = lock + rng.uniform(-1e-9, 1e-9, 20)
    angles[60:80, 1] = 0.0
    q = quat.from_euler(angles, order)
    cands = bvh._euler_candidates(q, order)
    assert cands.shape == (300, 2, 3)
    for k in range(2):
        assert rot_err(q, quat.from_euler(cands[:, k], order)) < 1e-12
    assert np.all(np.abs(cands[..., [0, 2]]) <= 180.0)
    mid = cands[:, 0, 1]
    assert np.all(np.abs(mid) <= 90.0) if len(set(order)) == 3 else np.all((mid >= 0.0) & (mid <= 180.0))
    # Away from the lock candidate 0 is scipy's intrinsic (upper-case) triple: an independent
    # check that BVH's "channels a, b, c" = R_a R_b R_c = scipy's `order` sequence.
    free = slice(80, None)
    ref = Rotation.from_quat(q[free], scalar_first=True).as_euler(order, degrees=True)
    np.testing.assert_allclose(cands[free, 0], ref, atol=1e-8)
    assert rot_err(Rotation.from_euler(order, angles, degrees=True).as_quat(scalar_first=True), q) < 1e-12


def test_basis_inverse_is_exact():
    rng = np.random.default_rng(1)
    v = rng.normal(size=(50, 3))
    q = quat.normalize(rng.normal(size=(50, 4)))
    np.testing.assert_allclose(bvh._to_file_frame(quat.rotate(quat.Y_UP_TO_Z_UP, v), "Y"), v, atol=1e-15)
    np.testing.assert_allclose(bvh._to_file_frame(v, "Y"), quat.rotate(quat.conj(quat.Y_UP_TO_Z_UP), v), atol=1e-15)
    conj = quat.mul(quat.mul(quat.Y_UP_TO_Z_UP, q), quat.conj(quat.Y_UP_TO_Z_UP))
    assert rot_err(bvh._rotations_to_file_frame(conj, "Y"), q) < 1e-14
    np.testing.assert_array_equal(bvh._to_file_frame(v, "Z"), v)


# ---------------------------------------------------------------- round trips of real files


REAL_FILES = [pytest.param(DEFAULT_CHARACTER, id=f"bundled-{DEFAULT_CHARACTER.name}")] + (
    [pytest.param(p, id=f"shared-{p.relative_to(DATA)}") for p in SHARED_BVH]
    or [pytest.param(None, id="shared-none", marks=pytest.mark.skip(reason=f"no .bvh under {DATA}"))]
)


@pytest.mark.parametrize("path", REAL_FILES)
def test_round_trip_real_files(path, tmp_path):
    try:
        rig, motion = load_bvh(path)
    except ValueError as e:
        pytest.skip(f"{path} does not load: {e}")
    out = tmp_path / "out.bvh"
    save_bvh(rig, motion, out)
    rig2, motion2 = load_bvh(out)
    check_round_trip(rig, motion, rig2, motion2)
    # Same world poses, and rotation channels as continuous as the clip's rotations allow:
    # a big jump in a channel only where the joint itself turns a lot between frames.
    np.testing.assert_allclose(motion_fk(rig2, motion2)[0], motion_fk(rig, motion)[0], atol=1e-5)
    _, _, frames = split_bvh(out.read_text())
    col = 0
    for j, chans in enumerate(rig.source_info["channels"]):
        rot_cols = [col + i for i, c in enumerate(chans) if c.endswith("rotation")]
        col += len(chans)
        jump = np.abs(np.diff(frames[:, rot_cols], axis=0)).max(axis=1, initial=0)
        assert jump.max(initial=0) < 180.0
        turn = np.degrees(quat.angle(quat.mul(quat.conj(motion.rotations[:-1, j]), motion.rotations[1:, j])))
        assert np.all((jump < 90.0) | (turn > 20.0)), rig.joint_names[j]


# ---------------------------------------------------------------- a hand-made file with mixed orders

TINY = """HIERARCHY
ROOT Pelvis
{
\tOFFSET 1.5 2.25 -0.5
\tCHANNELS 6 Zposition Xposition Yposition Yrotation Xrotation Zrotation
\tJOINT Spine
\t{
\t\tOFFSET 0 10 0
\t\tCHANNELS 3 Zrotation Xrotation Yrotation
\t\tJOINT Head
\t\t{
\t\t\tOFFSET 0 8.5 1
\t\t\tCHANNELS 3 Yrotation Xrotation Zrotation
\t\t\tEnd Site
\t\t\t{
\t\t\t\tOFFSET 0 4 0.125
\t\t\t}
\t\t}
\t}
\tJOINT Leg
\t{
\t\tOFFSET -3 -1 0.25
\t\tCHANNELS 6 Xposition Yposition Zposition Xrotation Zrotation Yrotation
\t\tJOINT Foot
\t\t{
\t\t\tOFFSET 0 -9 0
\t\t\tCHANNELS 3 Xrotation Yrotation Zrotation
\t\t\tEnd Site
\t\t\t{
\t\t\t\tOFFSET 0 0 3
\t\t\t}
\t\t}
\t}
\tJOINT Tail
\t{
\t\tOFFSET 0 0 -2
\t\tCHANNELS 1 Yrotation
\t\tJOINT TailTip
\t\t{
\t\t\tOFFSET 0 0 -3
\t\t\tCHANNELS 2 Xrotation Zrotation
\t\t\tEnd Site
\t\t\t{
\t\t\t\tOFFSET 0 0 -1.75
\t\t\t}
\t\t}
\t}
}
MOTION
Frames: 3
Frame Time: 0.04
"""
TINY_FRAMES = np.array(
    [
        [0.5, 1.25, 30.0, 10.0, -20.0, 170.0, 5.0, 60.0, -175.0, 12.5, 0.0, 3.0, 1.0, -2.0, 0.5, 45.0, -30.0, 20.0, 33.0, 10.0, -20.5, 135.0, 80.0, -70.0],
        [0.75, 1.5, 30.5, 15.0, -25.0, 178.0, 7.5, 58.0, -178.0, 13.0, -0.25, 3.5, 1.5, -2.5, 0.75, 40.0, -35.0, 25.0, 36.0, 5.0, -10.0, 170.0, 88.5, -89.0],
        [1.0, 1.75, 31.0, 20.0, -30.0, 185.5, 10.0, 55.0, -184.75, 13.5, -0.5, 4.0, 2.0, -3.0, 1.0, 35.0, -40.0, 30.0, 39.0, 0.0, 0.0, 185.0, 95.0, -85.0],
    ]
)  # fmt: skip


def tiny_file(tmp_path: Path, frames: np.ndarray = TINY_FRAMES, name: str = "tiny.bvh") -> Path:
    path = tmp_path / name
    values = "".join(" ".join(repr(float(x)) for x in row) + "\n" for row in frames)
    path.write_text(TINY.replace("Frames: 3", f"Frames: {len(frames)}") + values)
    return path


@pytest.mark.parametrize("load_args", [{}, {"up_axis": "Z", "scale": 1.0}, {"scale": 0.0254}], ids=["auto", "z-up", "inch"])
def test_mixed_channel_orders_round_trip_exactly(tmp_path, load_args):
    """Every joint keeps its own channels; the values written are the file's own (continuous,
    in-range) values, to the last printed digit. Covers ZXY / YXZ / XZY / XYZ orders, position
    channels in a non-XYZ order on the root, a 6-channel non-root joint, 1- and 2-channel joints,
    and angles past 180 (Pelvis Zrotation, Tail Yrotation) that stay unwrapped."""
    src = tiny_file(tmp_path)
    rig, motion = load_bvh(src, **load_args)
    out = tmp_path / "out.bvh"
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        save_bvh(rig, motion, out)
    head, timing, frames = split_bvh(out.read_text())
    head0, _, frames0 = split_bvh(src.read_text())
    assert head == head0  # names, nesting, OFFSETs, CHANNELS, End Sites, token for token
    assert timing[:4] == ["Frames:", "3", "Frame", "Time:"] and float(timing[4]) == 0.04
    np.testing.assert_array_equal(frames, frames0)
    rig2, motion2 = load_bvh(out, **load_args)
    check_round_trip(rig, motion, rig2, motion2)


def test_frame_time_is_one_over_fps(tmp_path):
    rig, motion = load_bvh(tiny_file(tmp_path))
    out = tmp_path / "out.bvh"
    save_bvh(rig, motion.replace(fps=29.97), out)
    _, timing, _ = split_bvh(out.read_text())
    assert float(timing[-1]) == 1.0 / 29.97
    assert abs(load_bvh(out)[1].fps - 29.97) < 1e-9


# ---------------------------------------------------------------- Euler continuity


def test_spinning_joints_stay_continuous(tmp_path):
    """Spine spins two turns about its first axis, Head swings past +-90 about its middle axis
    (gimbal lock for a naive extraction), the root turns about the vertical: every channel moves
    smoothly and the written values are the original ones."""
    n = 46
    frames = np.tile(TINY_FRAMES[0], (n, 1))
    frames[:, 6] = np.arange(n) * 16.0  # Spine Zrotation: 0 .. 720
    frames[:, 10] = np.arange(n) * 8.0 - 180.0  # Head Xrotation (middle of YXZ): -180 .. 180, via +-90
    frames[:, 9] = 0.0
    frames[:, 11] = 0.0
    frames[:, 3] = -np.arange(n) * 9.0  # Pelvis Yrotation (first of YXZ): 0 .. -405
    src = tiny_file(tmp_path, frames)
    rig, motion = load_bvh(src)
    out = tmp_path / "out.bvh"
    save_bvh(rig, motion, out)
    _, _, written = split_bvh(out.read_text())
    rotation_cols = [3, 4, 5, 6, 7, 8, 9, 10, 11, 15, 16, 17, 18, 19, 20, 21, 22, 23]
    assert np.abs(np.diff(written[:, rotation_cols], axis=0)).max() < 17.0
    np.testing.assert_allclose(written[:, 6], frames[:, 6], atol=1e-6)
    np.testing.assert_allclose(written[:, 3], frames[:, 3], atol=1e-6)
    # The Head swing starts at X = -180, which is written as its canonical triple (180, 0, 180)
    # (|middle| <= 90), so from there on the digits are the other triple of the same rotations:
    # Y and Z stay at 180, X runs 0 .. -360 in the same 8-degree steps.
    assert np.abs(np.diff(written[:, 9:12], axis=0)).max() < 8.0 + 1e-6
    np.testing.assert_allclose(np.abs(written[:, [9, 11]]), 180.0, atol=1e-6)
    np.testing.assert_allclose(np.abs(np.diff(written[:, 10])), 8.0, atol=1e-6)
    check_round_trip(rig, motion, *load_bvh(out))


def test_spin_built_in_python(tmp_path):
    """A clip made in code (not read from a file): the CMU root (channels Zrotation Yrotation
    Xrotation) spins 3 turns about the world axis of its first channel, the file's Z (Z-up -Y):
    only that channel winds up, to 1080 degrees, without a wrap."""
    rig, motion = load_bvh(DEFAULT_CHARACTER)
    assert rig.source_info["channels"][0][3:] == ["Zrotation", "Yrotation", "Xrotation"]
    t = 120
    motion = motion.replace(translations=motion.translations[:t], rotations=motion.rotations[:t].copy())
    out0 = tmp_path / "still.bvh"
    save_bvh(rig, motion, out0)
    _, _, still = split_bvh(out0.read_text())
    spin = quat.from_axis_angle(np.array([0.0, -1.0, 0.0]), np.linspace(0, 6 * np.pi, t))
    rot = motion.rotations.copy()
    rot[:, 0] = quat.mul(spin, rot[:, 0])
    motion = motion.replace(rotations=rot)
    out = tmp_path / "spin.bvh"
    save_bvh(rig, motion, out)
    _, _, written = split_bvh(out.read_text())
    assert np.abs(np.diff(written[:, 3:6], axis=0)).max() < 20.0
    np.testing.assert_allclose(written[:, 3] - still[:, 3], np.linspace(0, 1080, t), atol=1e-5)
    np.testing.assert_allclose(written[:, 4:6], still[:, 4:6], atol=1e-5)
    check_round_trip(rig, motion, *load_bvh(out))


# ---------------------------------------------------------------- generic files from other rigs


def synthetic_usd_rig(moving_joint: int | None = None):
    """A USD-style rig: joint order not depth first, names with spaces, non-identity rest rotations."""
    rng = np.random.default_rng(7)
    names = ("root", "spine 1", "left arm", "right arm", "left hand", "head")
    parents = np.array([-1, 0, 1, 1, 2, 1])
    offsets = np.array([[0.1, -0.2, 0.95], [0, 0, 0.2], [0.15, 0.05, 0.3], [-0.15, 0.05, 0.3], [0.25, 0, 0.01], [0, 0.02, 0.35]])
    rig = Rig(
        name="synthetic",
        joint_names=names,
        parents=parents,
        offsets=offsets,
        rest_rotations=quat.normalize(rng.normal(size=(6, 4))),
        end_sites={3: np.array([-0.2, 0.0, 0.0]), 4: np.array([0.08, 0.01, 0.0]), 5: np.array([0.0, 0.0, 0.2])},
        source="synthetic.usda",
        source_format="usd",
        source_info={"skeleton_path": "/Root/Skel"},
    )
    t = 25
    tr = np.broadcast_to(offsets, (t, 6, 3)).copy()
    tr[:, 0] += np.linspace(0, 1, t)[:, None] * [1.0, 0.5, 0.1]
    if moving_joint is not None:
        tr[:, moving_joint] += np.sin(np.linspace(0, 3, t))[:, None] * [0.01, -0.02, 0.03]
    axes = rng.normal(size=(t, 6, 3))
    rot = quat.mul(
        rig.rest_rotations, quat.from_axis_angle(axes / np.linalg.norm(axes, axis=-1, keepdims=True), rng.uniform(0, 3, (t, 6)))
    )
    return rig, Motion(name="clip", fps=24.0, translations=tr, rotations=rot, source="synthetic.usda")


def check_generic(rig, motion, out: Path) -> tuple[float, float]:
    """The generic file of (rig, motion) reads back with the same per-frame world joints."""
    rig2, motion2 = load_bvh(out, scale=0.01)
    assert rig2.source_info["up_axis"] == "Y"
    names = [n.replace(" ", "_") for n in rig.joint_names]
    assert sorted(rig2.joint_names) == sorted(names)
    new = np.array([rig2.index(n) for n in names])
    np.testing.assert_array_equal([new[p] if p >= 0 else -1 for p in rig.parents], rig2.parents[new])
    np.testing.assert_allclose(rig2.offsets[new], rig.offsets, atol=1e-9)
    np.testing.assert_allclose(rig2.rest_rotations, np.tile(quat.IDENTITY, (rig.num_joints, 1)))
    assert {int(new[j]) for j in rig.end_sites} == set(rig2.end_sites)
    for j, v in rig.end_sites.items():
        np.testing.assert_allclose(rig2.end_sites[int(new[j])], v, atol=1e-9)
    assert abs(motion2.fps - motion.fps) < 1e-6 and motion2.num_frames == motion.num_frames
    pos, wrot = motion_fk(rig, motion)
    pos2, wrot2 = motion_fk(rig2, motion2)
    pos_err = float(np.max(np.abs(pos2[:, new] - pos)))
    rot_e = rot_err(wrot2[:, new], wrot)
    assert pos_err < 1e-5 and rot_e < 1e-5, (pos_err, rot_e)
    return pos_err, rot_e


def test_generic_file_for_a_usd_rig(tmp_path):
    rig, motion = synthetic_usd_rig()
    out = tmp_path / "generic.bvh"
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        save_bvh(rig, motion, out)
    text = out.read_text()
    _, _, frames = split_bvh(text)
    lines = [line.split() for line in text.splitlines()]
    joints = [w[1] for w in lines if w and w[0] in ("ROOT", "JOINT")]
    assert joints == ["root", "spine_1", "left_arm", "left_hand", "right_arm", "head"]  # depth first
    chans = [w[2:] for w in lines if w and w[0] == "CHANNELS"]
    assert chans[0] == ["Xposition", "Yposition", "Zposition", "Zrotation", "Xrotation", "Yrotation"]
    assert all(c == ["Zrotation", "Xrotation", "Yrotation"] for c in chans[1:])
    assert frames.shape == (25, 6 + 5 * 3)
    # Y-up centimetres: the root's rest height (Z-up 0.95 m) is its OFFSET's Y, 95.
    root_offset = [float(x) for x in next(w for w in lines if w and w[0] == "OFFSET")[1:]]
    np.testing.assert_allclose(root_offset, [10.0, 95.0, 20.0], atol=1e-9)
    assert sum(1 for w in lines if w[:2] == ["End", "Site"]) == 3
    check_generic(rig, motion, out)
    # load_bvh's own unit guess need not be told: this skeleton is not human-sized, so only check it reads.
    load_bvh(out)


def test_generic_file_keeps_an_animated_translation(tmp_path):
    """A non-root joint whose translation moves gets position channels, so FK still matches."""
    rig, motion = synthetic_usd_rig(moving_joint=4)
    out = tmp_path / "generic.bvh"
    save_bvh(rig, motion, out)
    lines = [line.split() for line in out.read_text().splitlines()]
    chans = {w[1]: None for w in lines if w and w[0] in ("ROOT", "JOINT")}
    it = iter(w for w in lines if w and w[0] in ("ROOT", "JOINT", "CHANNELS"))
    for w in it:
        chans[w[1]] = next(it)[2:]
    assert chans["left_hand"] == ["Xposition", "Yposition", "Zposition", "Zrotation", "Xrotation", "Yrotation"]
    assert chans["head"] == ["Zrotation", "Xrotation", "Yrotation"]
    check_generic(rig, motion, out)


def test_generic_file_for_real_usd_and_deepmimic(tmp_path):
    from physanim_jax.rig.loaders import load

    cases = [(DATA / "usd" / "skinnedArm.usda", ()), (DATA / "usd" / "CesiumMan.usdz", ())]
    dm = DATA / "deepmimic"
    cases.append((dm / "humanoid3d.txt", (dm / "motions" / "humanoid3d_walk.txt",)))
    done = 0
    for i, (path, clips) in enumerate(cases):
        if not path.exists() or not all(p.exists() for p in clips):
            continue
        rig, motions = load(path, list(clips))
        if not motions:
            continue
        out = tmp_path / f"{i}.bvh"
        save_bvh(rig, motions[0], out)
        check_generic(rig, motions[0], out)
        done += 1
    if not done:
        pytest.skip(f"no USD or DeepMimic clip under {DATA}")


def test_bvh_rig_without_source_info_falls_back_to_generic(tmp_path):
    rig, motion = load_bvh(tiny_file(tmp_path))
    bare = Rig(
        **{
            **{f: getattr(rig, f) for f in ("name", "joint_names", "parents", "offsets", "rest_rotations", "end_sites")},
            "source_format": "bvh",
        }
    )
    out = tmp_path / "out.bvh"
    with pytest.warns(UserWarning, match="generic"):
        save_bvh(bare, motion, out)
    check_generic(bare, motion, out)


def test_motion_the_channels_cannot_hold_warns(tmp_path):
    rig, motion = load_bvh(tiny_file(tmp_path))
    rot = motion.rotations.copy()
    rot[:, rig.index("Tail")] = quat.from_euler(np.array([30.0, 0.0, 0.0]), "XYZ")  # Tail has only Yrotation
    with pytest.warns(UserWarning, match="Tail"):
        save_bvh(rig, motion.replace(rotations=rot), tmp_path / "out.bvh")


# ---------------------------------------------------------------- errors and atomic writes


def test_missing_folder_raises_and_leaves_nothing(tmp_path):
    rig, motion = load_bvh(tiny_file(tmp_path))
    target = tmp_path / "missing" / "out.bvh"
    with pytest.raises(OSError):
        save_bvh(rig, motion, target)
    assert not target.parent.exists()


def test_mismatched_motion_raises_and_keeps_the_old_file(tmp_path):
    rig, motion = load_bvh(tiny_file(tmp_path))
    out = tmp_path / "out.bvh"
    out.write_text("old")
    short = motion.replace(translations=motion.translations[:, :-1], rotations=motion.rotations[:, :-1])
    with pytest.raises(ValueError, match=r"6 joints per frame, rig 'tiny' has 7"):
        save_bvh(rig, short, out)
    assert out.read_text() == "old"


def test_failure_mid_write_leaves_no_partial_file(tmp_path, monkeypatch):
    rig, motion = load_bvh(tiny_file(tmp_path))
    out = tmp_path / "out.bvh"
    out.write_text("old")

    def exploding(path, text):
        with atomic_open(path, "w") as f:
            f.write(text[: len(text) // 2])
            raise RuntimeError("disk full")

    monkeypatch.setattr(bvh, "atomic_write_text", exploding)
    with pytest.raises(RuntimeError, match="disk full"):
        save_bvh(rig, motion, out)
    assert out.read_text() == "old"
    assert sorted(os.listdir(tmp_path)) == ["out.bvh", "tiny.bvh"]


def test_unwritable_channels_raise(tmp_path):
    rig, motion = load_bvh(tiny_file(tmp_path))
    info = dict(rig.source_info)
    info["channels"] = [list(c) for c in info["channels"]]
    info["channels"][1] = ["Zrotation", "Zrotation", "Xrotation"]
    import dataclasses

    with pytest.raises(ValueError, match="Spine"):
        save_bvh(dataclasses.replace(rig, source_info=info), motion, tmp_path / "out.bvh")
    assert not (tmp_path / "out.bvh").exists()
