"""BVH import on the CMU walk and jumps clips, a hand-written file, and malformed input."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from shared_data import DATA

import physanim_jax.rig
from physanim_jax.assets import DEFAULT_CHARACTER
from physanim_jax.geometry import quat
from physanim_jax.rig import bvh
from physanim_jax.rig.skeleton import RigImportError, motion_fk

WALK = DATA / "bvh" / "cmu_131_01_walk.bvh"
JUMPS = DATA / "bvh" / "cmu_01_01_jumps_turn.bvh"
CMU_UNIT = 0.056444
B = quat.Y_UP_TO_Z_UP
BM = quat.to_matrix(B)

WALK_NAMES = (
    "Hips", "LHipJoint", "LeftHip", "LeftKnee", "LeftAnkle", "LeftToe", "RHipJoint", "RightHip", "RightKnee",
    "RightAnkle", "RightToe", "lowerback", "Chest", "Chest2", "lowerneck", "Neck", "Head", "LeftCollar",
    "LeftShoulder", "LeftElbow", "LeftWrist", "lhand", "LFingers", "LThumb", "RightCollar", "RightShoulder",
    "RightElbow", "RightWrist", "rhand", "RFingers", "RThumb",
)  # fmt: skip
WALK_LEAVES = {"LeftToe", "RightToe", "Head", "LFingers", "LThumb", "RFingers", "RThumb"}


def raw_bvh(text: str) -> dict:
    """The file's own numbers, read with plain split(): joint order, OFFSETs, CHANNELS, End Sites, frames.

    Good for CMU files, where an End Site directly follows its (leaf) joint's CHANNELS.
    """
    names, offsets, channels, end_sites = [], {}, {}, {}
    pending = None
    lines = text.splitlines()
    for i, line in enumerate(lines):
        w = line.split()
        if not w:
            continue
        if w[0] in ("ROOT", "JOINT"):
            names.append(w[1])
            pending = "joint"
        elif w[0] == "End":
            pending = "end"
        elif w[0] == "OFFSET":
            (offsets if pending == "joint" else end_sites)[names[-1]] = np.array([float(x) for x in w[1:4]])
            pending = None
        elif w[0] == "CHANNELS":
            assert int(w[1]) == len(w) - 2
            channels[names[-1]] = w[2:]
        elif w[0] == "MOTION":
            num_frames = int(lines[i + 1].split()[1])
            frame_time = float(lines[i + 2].split()[2])
            frames = np.array([[float(x) for x in ln.split()] for ln in lines[i + 3 :] if ln.split()])
            break
    starts = np.cumsum([0] + [len(channels[n]) for n in names])
    return {
        "lines": lines, "motion_line": i, "names": names, "offsets": offsets, "channels": channels, "end_sites": end_sites, "frames": frames,
        "num_frames": num_frames, "frame_time": frame_time, "column": {n: int(s) for n, s in zip(names, starts)},
    }  # fmt: skip


def raw_rotation_matrices(raw: dict, name: str) -> np.ndarray:
    """[T, 3, 3] local rotation of `name` in the file's own frame, built by scipy from the raw channels."""
    chans = raw["channels"][name]
    col = raw["column"][name]
    idx = [col + i for i, c in enumerate(chans) if c.endswith("rotation")]
    order = "".join(c[0] for c in chans if c.endswith("rotation"))
    # BVH composes in the listed order: scipy's intrinsic (upper-case) sequence.
    return Rotation.from_euler(order, raw["frames"][:, idx], degrees=True).as_matrix()


def y_to_z(v) -> np.ndarray:
    """(x, y, z) Y-up is (x, -z, y) Z-up."""
    v = np.asarray(v, dtype=float)
    return np.stack([v[..., 0], -v[..., 2], v[..., 1]], axis=-1)


@pytest.fixture(scope="module")
def walk_raw():
    return raw_bvh(WALK.read_text())


@pytest.fixture(scope="module")
def walk():
    return bvh.load_bvh(WALK)


@pytest.fixture(scope="module")
def jumps():
    """The 2 MB jumps clip, read and loaded once for the module."""
    text = JUMPS.read_text()
    rig, m = bvh.load_bvh(JUMPS)
    return text, rig, m


# ---------------------------------------------------------------- the CMU walk


def test_walk_hierarchy_and_clip(walk, walk_raw):
    rig, m = walk
    assert rig.num_joints == 31
    assert rig.joint_names == WALK_NAMES
    assert list(rig.joint_names) == walk_raw["names"]
    par = {n: (rig.joint_names[p] if p >= 0 else None) for n, p in zip(rig.joint_names, rig.parents)}
    assert par["Hips"] is None
    assert par["LHipJoint"] == "Hips" and par["LeftHip"] == "LHipJoint" and par["LeftToe"] == "LeftAnkle"
    assert par["lowerback"] == "Hips" and par["Head"] == "Neck"
    assert par["LeftCollar"] == "Chest2" and par["RightCollar"] == "Chest2" and par["LeftShoulder"] == "LeftCollar"
    assert par["LFingers"] == "lhand" and par["LThumb"] == "LeftWrist" and par["RThumb"] == "RightWrist"
    assert m.num_frames == 994 == walk_raw["num_frames"]
    assert m.fps == pytest.approx(120.0, rel=1e-5)
    assert m.fps == pytest.approx(1.0 / 0.0083333)
    assert m.duration == pytest.approx(993 * 0.0083333)
    assert rig.source_info["scale"] == CMU_UNIT
    assert rig.source_info["up_axis"] == "Y" and rig.source_info["frame_time"] == pytest.approx(0.0083333)
    assert rig.source_info["channels"] == [walk_raw["channels"][n] for n in WALK_NAMES]
    assert rig.name == m.name == "cmu_131_01_walk"
    assert rig.source == m.source == str(WALK) and rig.source_format == "bvh"
    assert m.cyclic is False
    np.testing.assert_array_equal(rig.rest_rotations, np.tile(quat.IDENTITY, (31, 1)))


def test_walk_end_sites_on_the_leaves(walk, walk_raw):
    rig, _ = walk
    leaves = {rig.joint_names[j] for j in range(rig.num_joints) if not rig.children(j)}
    assert leaves == WALK_LEAVES
    assert {rig.joint_names[j] for j in rig.end_sites} == WALK_LEAVES
    assert set(walk_raw["end_sites"]) == WALK_LEAVES
    for j, tip in rig.end_sites.items():
        np.testing.assert_allclose(tip, y_to_z(walk_raw["end_sites"][rig.joint_names[j]]) * CMU_UNIT, atol=1e-12)
    # LeftToe's End Site is OFFSET 0 -0 1.13491: forward (+Z) in Y-up is -Y in Z-up.
    np.testing.assert_allclose(rig.end_sites[rig.index("LeftToe")], [0.0, -1.13491 * CMU_UNIT, 0.0], atol=1e-12)


def test_walk_offsets_in_z_up_metres(walk, walk_raw):
    rig, m = walk
    expect = np.array([walk_raw["offsets"][n] for n in WALK_NAMES])
    np.testing.assert_allclose(rig.offsets, y_to_z(expect) * CMU_UNIT, atol=1e-12)
    # LeftHip: OFFSET 1.24777 -1.64261 0.71711.
    np.testing.assert_allclose(rig.offsets[rig.index("LeftHip")], np.array([1.24777, -0.71711, -1.64261]) * CMU_UNIT, atol=1e-12)
    # Joints without position channels carry their rest offset every frame.
    np.testing.assert_allclose(m.translations[:, 1:], np.broadcast_to(rig.offsets[1:], (994, 30, 3)), atol=1e-12)
    # The root's position channels are its world position.
    np.testing.assert_allclose(m.root_positions, y_to_z(walk_raw["frames"][:, :3]) * CMU_UNIT, atol=1e-12)


@pytest.mark.parametrize(
    "name, order",
    [("LeftShoulder", "ZXY"), ("RightElbow", "ZXY"), ("LeftWrist", "ZXY"), ("LeftHip", "ZYX"), ("Chest", "ZYX"), ("Hips", "ZYX")],
)
def test_walk_channel_orders_are_honoured(walk, walk_raw, name, order):
    rig, m = walk
    chans = walk_raw["channels"][name]
    assert "".join(c[0] for c in chans if c.endswith("rotation")) == order
    j = rig.index(name)
    raw = raw_rotation_matrices(walk_raw, name)
    # Frame 0 from the raw line itself: the joint's three rotation values by plain split().
    line0 = walk_raw["lines"][walk_raw["motion_line"] + 3].split()
    assert len(line0) == sum(len(c) for c in walk_raw["channels"].values())
    col = walk_raw["column"][name] + (3 if name == "Hips" else 0)
    r0 = Rotation.from_euler(order, [float(v) for v in line0[col : col + 3]], degrees=True).as_matrix()
    np.testing.assert_allclose(quat.to_matrix(m.rotations[0, j]), BM @ r0 @ BM.T, atol=1e-9)
    # Every frame, conjugated by the Y-up -> Z-up basis.
    np.testing.assert_allclose(quat.to_matrix(m.rotations[:, j]), BM @ raw @ BM.T, atol=1e-9)
    # The order matters for these angles: the reversed order would be a different rotation.
    vals = walk_raw["frames"][:, col : col + 3]
    wrong = Rotation.from_euler(order[::-1], vals[:, ::-1], degrees=True).as_matrix()
    assert np.abs(BM @ wrong @ BM.T - quat.to_matrix(m.rotations[:, j])).max() > 1e-3


def test_walk_is_a_plausible_human(walk):
    rig, m = walk
    pos, _ = motion_fk(rig, m)
    hips = pos[:, rig.index("Hips")]
    assert 0.8 < np.median(hips[:, 2]) < 1.1
    for toe in ("LeftToe", "RightToe"):
        assert abs(pos[:, rig.index(toe), 2].min()) < 0.1
    # Nothing sinks far below the floor, and the head is above the hips every frame.
    assert pos[..., 2].min() > -0.1
    assert np.all(pos[:, rig.index("Head"), 2] > hips[:, 2] + 0.2)
    assert np.all(pos[:, rig.index("LeftKnee"), 2] < hips[:, 2])
    # It walks: the root covers ground horizontally (2.6 m in 8.3 s).
    assert np.linalg.norm(hips[-1, :2] - hips[0, :2]) > 2.0


def test_scale_option_overrides_the_guess(walk):
    rig, m = walk
    rig2, m2 = bvh.load_bvh(WALK, scale=0.01)
    assert rig2.source_info["scale"] == 0.01
    np.testing.assert_allclose(rig2.offsets, rig.offsets / CMU_UNIT * 0.01, atol=1e-12)
    np.testing.assert_allclose(m2.translations, m.translations / CMU_UNIT * 0.01, atol=1e-12)
    np.testing.assert_allclose(m2.rotations, m.rotations, atol=1e-15)
    for j in rig.end_sites:
        np.testing.assert_allclose(rig2.end_sites[j], rig.end_sites[j] / CMU_UNIT * 0.01, atol=1e-12)
    # The loader's scale= reaches the BVH importer too.
    rig3, (m3,) = physanim_jax.rig.load(WALK, scale=1.0)
    assert rig3.source_info["scale"] == 1.0
    np.testing.assert_allclose(m3.translations, m.translations / CMU_UNIT, atol=1e-9)


def test_up_axis_z_leaves_the_axes_unchanged(walk_raw):
    rig, m = bvh.load_bvh(WALK, up_axis="Z", scale=1.0)
    assert rig.source_info["up_axis"] == "Z" and rig.source_info["scale"] == 1.0
    np.testing.assert_allclose(rig.offsets, np.array([walk_raw["offsets"][n] for n in WALK_NAMES]), atol=1e-12)
    np.testing.assert_allclose(m.root_positions, walk_raw["frames"][:, :3], atol=1e-12)
    for j, tip in rig.end_sites.items():
        np.testing.assert_allclose(tip, walk_raw["end_sites"][rig.joint_names[j]], atol=1e-12)
    for name in ("LeftShoulder", "LeftHip"):
        np.testing.assert_allclose(quat.to_matrix(m.rotations[:, rig.index(name)]), raw_rotation_matrices(walk_raw, name), atol=1e-9)
    # Auto scale does not depend on the up axis.
    assert bvh.load_bvh(WALK, up_axis="Z")[0].source_info["scale"] == CMU_UNIT
    with pytest.raises(ValueError, match="up_axis"):
        bvh.load_bvh(WALK, up_axis="X")


def test_bundled_default_character_is_the_walk(walk):
    rig, m = walk
    assert DEFAULT_CHARACTER.is_file() and DEFAULT_CHARACTER.suffix == ".bvh"
    rig2, m2 = bvh.load_bvh(DEFAULT_CHARACTER)
    assert rig2.joint_names == rig.joint_names and np.array_equal(rig2.parents, rig.parents)
    assert rig2.source == str(DEFAULT_CHARACTER) and rig2.source_info["scale"] == CMU_UNIT
    np.testing.assert_array_equal(rig2.offsets, rig.offsets)
    np.testing.assert_array_equal(m2.translations, m.translations)
    np.testing.assert_array_equal(m2.rotations, m.rotations)


# ---------------------------------------------------------------- the CMU jumps and multi-clip loading


def test_jumps_loads_zyx(jumps):
    text, rig, m = jumps
    raw_channels = [ln.split()[2:] for ln in text.splitlines() if ln.split()[:1] == ["CHANNELS"]]
    assert len(raw_channels) == 31
    assert all([c for c in ch if c.endswith("rotation")] == ["Zrotation", "Yrotation", "Xrotation"] for ch in raw_channels)
    assert rig.source_info["channels"] == raw_channels
    assert rig.num_joints == 31 and m.num_frames == 2752
    assert m.fps == pytest.approx(120.0, rel=1e-5)
    assert rig.source_info["scale"] == CMU_UNIT
    assert rig.joint_names[:3] == ("Hips", "LHipJoint", "LeftUpLeg")
    leaves = {j for j in range(rig.num_joints) if not rig.children(j)}
    assert set(rig.end_sites) == leaves and len(leaves) == 7
    pos, _ = motion_fk(rig, m)
    assert 0.8 < np.median(pos[:, 0, 2]) < 1.1
    assert np.all(pos[:, rig.index("Head"), 2] > pos[:, 0, 2])
    assert pos[..., 2].min() > -0.1


def test_jumps_is_another_rig_than_the_walk(walk, jumps, tmp_path):
    _, jrig, _ = jumps
    wrig, _ = walk
    assert set(jrig.joint_names) != set(wrig.joint_names)
    # The jumps hierarchy with its first 20 frames: the same skeleton, without parsing 2 MB again.
    text = jumps[0]
    lines = text.splitlines()
    i = lines.index("MOTION")
    assert lines[i + 1] == "Frames: 2752"
    clip = tmp_path / "jumps_head.bvh"
    clip.write_text("\n".join(lines[: i + 1] + ["Frames: 20"] + lines[i + 2 : i + 3 + 20]) + "\n")
    crig, cm = bvh.load_bvh(clip)
    assert crig.joint_names == jrig.joint_names and cm.num_frames == 20
    np.testing.assert_allclose(cm.rotations, jumps[2].rotations[:20], atol=1e-12)
    with pytest.raises(RigImportError, match="another rig") as e:
        physanim_jax.rig.load(WALK, [clip])
    msg = str(e.value)
    assert msg.startswith(str(clip)) and str(WALK) in msg
    assert "joints differ" in msg and "'Chest'" in msg  # names differing joints (walk's Chest, not in jumps)


def test_load_walk_with_itself_gives_two_clips(walk):
    rig, m = walk
    lrig, motions = physanim_jax.rig.load(WALK, [WALK])
    assert len(motions) == 2
    assert lrig.joint_names == rig.joint_names and lrig.source_info["scale"] == CMU_UNIT
    for mm in motions:
        assert mm.num_frames == 994
        np.testing.assert_array_equal(mm.translations, m.translations)
        np.testing.assert_array_equal(mm.rotations, m.rotations)
    _, one = physanim_jax.rig.load(WALK)
    assert len(one) == 1


# ---------------------------------------------------------------- a hand-written BVH

SMALL = """\
HIERARCHY
ROOT root
{
\tOFFSET 0 0 0
\tCHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
\tJOINT mid
\t{
\t\tOFFSET 0 10 0
\t\tCHANNELS 6 Xposition Yposition Zposition Yrotation Xrotation Zrotation
\t\tJOINT tip
\t\t{
\t\t\tOFFSET 0 0 0
\t\t\tCHANNELS 3 Zrotation Xrotation Yrotation
\t\t\tEnd Site
\t\t\t{
\t\t\t\tOFFSET 0 5 0
\t\t\t}
\t\t}
\t}
}
MOTION
Frames: 3
Frame Time: 0.5
0 0 0 0 0 0 0 10 0 0 0 0 0 0 0
1 2 3 90 0 0 0 4 0 0 0 0 0 0 0
0 0 0 0 90 0 2 0 0 0 0 90 0 90 0
"""
SMALL_LINES = SMALL.splitlines()
FRAME_LINE = 24  # line number of frame 0


def write(tmp_path: Path, text: str | bytes, name: str = "test.bvh") -> Path:
    p = tmp_path / name
    if isinstance(text, bytes):
        p.write_bytes(text)
    else:
        p.write_bytes(text.encode())
    return p


def with_line(n: int, new: str, text: str = SMALL) -> str:
    """`text` with line n (1-based) replaced."""
    lines = text.splitlines()
    lines[n - 1] = new
    return "\n".join(lines) + "\n"


def line_of(fragment: str) -> int:
    return next(i for i, ln in enumerate(SMALL_LINES, start=1) if fragment in ln)


def test_small_line_numbers_are_what_the_bad_input_tests_assume():
    assert SMALL_LINES[FRAME_LINE - 2] == "Frame Time: 0.5" and len(SMALL_LINES) == FRAME_LINE + 2
    assert line_of("OFFSET 0 10 0") == 8 and line_of("CHANNELS 3") == 13 and line_of("MOTION") == 21


def small_fk_by_hand():
    """Positions [3, 3] of root, mid, tip and the End Site tip [3, 3] per frame, in file axes and units.

    Frame 0: rest. Frame 1: root at (1,2,3) turned Z +90; mid's position channels (0,4,0) replace its
    OFFSET (0,10,0): mid = root + Rz90 (0,4,0) = (-3,2,3). Frame 2: root turned X +90, mid at (2,0,0)
    -> Rx90 (2,0,0) = (2,0,0), mid turned Z +90, tip turned X +90: the tip's (0,5,0) End Site goes
    Rx90 -> (0,0,5), Rz90 -> (0,0,5), Rx90 -> (0,-5,0).
    """
    pos = np.array([[[0, 0, 0], [0, 10, 0], [0, 10, 0]], [[1, 2, 3], [-3, 2, 3], [-3, 2, 3]], [[0, 0, 0], [2, 0, 0], [2, 0, 0]]], dtype=float)
    tip = np.array([[0, 15, 0], [-8, 2, 3], [2, -5, 0]], dtype=float)
    return pos, tip


def end_site_world(rig, m):
    pos, wrot = motion_fk(rig, m)
    return pos, pos[:, 2] + quat.rotate(wrot[:, 2], rig.end_sites[2])


def test_small_bvh_fk_by_hand(tmp_path):
    path = write(tmp_path, SMALL)
    rig, m = bvh.load_bvh(path, scale=1.0, up_axis="Z")
    assert rig.joint_names == ("root", "mid", "tip") and list(rig.parents) == [-1, 0, 1]
    assert m.num_frames == 3 and m.fps == 2.0 and m.duration == 1.0
    np.testing.assert_allclose(rig.offsets, [[0, 0, 0], [0, 10, 0], [0, 0, 0]])
    assert list(rig.end_sites) == [2]
    np.testing.assert_allclose(rig.end_sites[2], [0, 5, 0])
    assert rig.source_info["channels"][1] == ["Xposition", "Yposition", "Zposition", "Yrotation", "Xrotation", "Zrotation"]
    # mid's translation is its position channels, not OFFSET + channels.
    np.testing.assert_allclose(m.translations[:, 1], [[0, 10, 0], [0, 4, 0], [2, 0, 0]])
    np.testing.assert_allclose(m.translations[:, 2], 0.0)
    pos, tip = end_site_world(rig, m)
    exp_pos, exp_tip = small_fk_by_hand()
    np.testing.assert_allclose(pos, exp_pos, atol=1e-12)
    np.testing.assert_allclose(tip, exp_tip, atol=1e-12)
    # The rest pose ignores the channels.
    np.testing.assert_allclose(rig.rest_pose()[0], [[0, 0, 0], [0, 10, 0], [0, 10, 0]], atol=1e-12)


def test_small_bvh_mixed_orders_on_one_frame(tmp_path):
    # mid lists Y X Z: R = Ry(30) Rx(40) Rz(50); root lists Z X Y: R = Rz(10) Rx(20) Ry(60).
    frame = "0 0 0 10 20 60 0 10 0 30 40 50 0 0 0"
    _rig, m = bvh.load_bvh(write(tmp_path, with_line(FRAME_LINE + 1, frame)), scale=1.0, up_axis="Z")
    np.testing.assert_allclose(quat.to_matrix(m.rotations[1, 0]), Rotation.from_euler("ZXY", [10, 20, 60], degrees=True).as_matrix(), atol=1e-12)
    np.testing.assert_allclose(quat.to_matrix(m.rotations[1, 1]), Rotation.from_euler("YXZ", [30, 40, 50], degrees=True).as_matrix(), atol=1e-12)
    np.testing.assert_allclose(quat.to_matrix(m.rotations[1, 2]), np.eye(3), atol=1e-12)


def test_small_bvh_default_y_up_and_scale(tmp_path):
    path = write(tmp_path, SMALL)
    rig, m = bvh.load_bvh(path, scale=2.0)
    pos, tip = end_site_world(rig, m)
    exp_pos, exp_tip = small_fk_by_hand()
    np.testing.assert_allclose(pos, y_to_z(exp_pos) * 2.0, atol=1e-12)
    np.testing.assert_allclose(tip, y_to_z(exp_tip) * 2.0, atol=1e-12)
    np.testing.assert_allclose(rig.end_sites[2], [0, 0, 10.0], atol=1e-12)
    assert rig.source_info["offsets"] == [[0, 0, 0], [0, 10, 0], [0, 0, 0]]  # the file's own numbers


@pytest.mark.parametrize("newline", ["\r\n", "\r"])
def test_small_bvh_other_line_endings(tmp_path, newline):
    rig, m = bvh.load_bvh(write(tmp_path, SMALL.replace("\n", newline)), scale=1.0, up_axis="Z")
    np.testing.assert_allclose(end_site_world(rig, m)[0], small_fk_by_hand()[0], atol=1e-12)
    # Line numbers in errors still count lines.
    bad = with_line(FRAME_LINE + 1, "1 2 3 90 0 0 0 4 0 0 0 0 0 0").replace("\n", newline)
    with pytest.raises(RigImportError, match=rf"\(line {FRAME_LINE + 1}\): frame 1 has 14 values"):
        bvh.load_bvh(write(tmp_path, bad, "bad.bvh"))


# ---------------------------------------------------------------- malformed input


def cut_after(fragment: str, keep: bool = True) -> str:
    i = SMALL.index(fragment)
    return SMALL[: i + len(fragment)] if keep else SMALL[:i]


F0, F1, F2 = FRAME_LINE, FRAME_LINE + 1, FRAME_LINE + 2
BAD_INPUTS = [
    # (id, file text, message pattern, line the message must name or None)
    ("truncated-hierarchy", cut_after("OFFSET 0 5"), r"file ends early while reading .*truncated", None),
    ("truncated-in-joint", cut_after("JOINT tip"), r"file ends early while reading '\{'", None),
    ("truncated-motion", "\n".join(SMALL_LINES[:-1]) + "\n", r"truncated file: header says 3 frames, found 2", None),
    ("truncated-mid-frame", SMALL[: SMALL.rindex(" 90 0 90 0")], r"frame 2 has 11 values, the hierarchy needs 15", F2),
    ("too-few-values", with_line(F1, "1 2 3 90 0 0 0 4 0 0 0 0 0 0"), r"frame 1 has 14 values, the hierarchy needs 15", F1),
    ("too-many-values", with_line(F2, SMALL_LINES[F2 - 1] + " 7"), r"frame 2 has 16 values, the hierarchy needs 15", F2),
    ("extra-frame-lines", SMALL.replace("Frames: 3", "Frames: 2"), r"header says 2 frames but 3 lines of values follow", F2),
    ("unknown-channel", SMALL.replace("CHANNELS 3 Zrotation Xrotation Yrotation", "CHANNELS 3 Zrotation Xrotation Wrotation"), r"unknown channel 'Wrotation' on joint 'tip'", 13),
    ("non-integer-channel-count", SMALL.replace("CHANNELS 3", "CHANNELS three"), r"channel count of tip must be an integer, found 'three'", 13),
    ("non-numeric-value", with_line(F1, "1 2 3 90 0 0 0 4 0 0 abc 0 0 0 0"), r"frame 1 has a value that is not a number", F1),
    ("non-numeric-offset", SMALL.replace("OFFSET 0 10 0", "OFFSET 0 ten 0"), r"expected a number for OFFSET of mid, found 'ten'", 8),
    ("nan-value", with_line(F2, "0 0 0 0 90 0 2 0 0 0 0 nan 0 90 0"), r"frame 2 has a non-finite \(NaN or inf\) value", F2),
    ("inf-value", with_line(F0, "0 0 0 0 0 0 0 10 0 -inf 0 0 0 0 0"), r"frame 0 has a non-finite \(NaN or inf\) value", F0),
    ("no-frames", "\n".join(SMALL_LINES[:F0 - 1]).replace("Frames: 3", "Frames: 0") + "\n", r"no animation: 'Frames: 0'", None),
    ("non-integer-frames", SMALL.replace("Frames: 3", "Frames: three"), r"frame count must be an integer, found 'three'", 22),
    ("negative-frame-count", SMALL.replace("Frames: 3", "Frames: -3"), r"frame count must be an integer, found '-3'", 22),
    ("missing-motion", cut_after("MOTION", keep=False), r"file ends early while reading 'MOTION'", None),
    ("misspelt-motion", SMALL.replace("MOTION", "MOTON"), r"expected 'MOTION', found 'MOTON'", 21),
    ("negative-frame-time", SMALL.replace("Frame Time: 0.5", "Frame Time: -0.5"), r"frame time must be positive, found -0.5", 23),
    ("zero-frame-time", SMALL.replace("Frame Time: 0.5", "Frame Time: 0"), r"frame time must be positive, found 0", 23),
    ("nan-frame-time", SMALL.replace("Frame Time: 0.5", "Frame Time: nan"), r"non-finite value 'nan' for the frame time", 23),
    ("no-hierarchy-keyword", SMALL.replace("HIERARCHY", "HIERARCHIE"), r"expected 'HIERARCHY', found 'HIERARCHIE'", 1),
    ("no-root", SMALL.replace("ROOT root", "JOINT root"), r"expected 'ROOT', found 'JOINT'", 2),
    ("unexpected-word", SMALL.replace("End Site", "Tip Site"), r"expected 'JOINT', 'End Site' or '\}' in joint 'tip', found 'Tip'", 14),
    ("duplicate-joint", SMALL.replace("JOINT tip", "JOINT mid"), r"duplicate joint name 'mid'", 10),
    ("empty-file", "", r"file ends early while reading 'HIERARCHY'", None),
    ("whitespace-only", "\n \n\t\n", r"file ends early while reading 'HIERARCHY'", None),
]


@pytest.mark.parametrize("text, pattern, line", [b[1:] for b in BAD_INPUTS], ids=[b[0] for b in BAD_INPUTS])
def test_bad_input_names_file_and_line(tmp_path, text, pattern, line):
    path = write(tmp_path, text)
    with pytest.raises(RigImportError, match=pattern) as e:
        bvh.load_bvh(path)
    msg = str(e.value)
    assert msg.startswith(str(path)), msg
    assert e.value.path == str(path)
    if line is None:
        assert e.value.where is None, msg
    else:
        assert e.value.where == f"line {line}", msg
        assert msg.startswith(f"{path} (line {line}): "), msg


def test_nonexistent_file(tmp_path):
    path = tmp_path / "missing.bvh"
    with pytest.raises(RigImportError, match="cannot read file") as e:
        bvh.load_bvh(path)
    assert str(path) in str(e.value)
    with pytest.raises(RigImportError, match="cannot read file"):
        bvh.load_bvh(tmp_path)  # a directory
    with pytest.raises(RigImportError, match="cannot read file") as e:
        physanim_jax.rig.load(path)
    assert str(path) in str(e.value)


@pytest.mark.parametrize("seed", [0, 1])
def test_binary_garbage(tmp_path, seed):
    rng = np.random.default_rng(seed)
    data = (b"\x89PNG\r\n\x1a\n\x00\x00\x00\rIHDR" if seed else b"") + rng.bytes(4096)
    path = write(tmp_path, data, "garbage.bvh")
    with pytest.raises(RigImportError, match="expected 'HIERARCHY'") as e:
        bvh.load_bvh(path)
    assert str(e.value).startswith(f"{path} (line 1): ")
    # A valid hierarchy followed by garbage in place of the motion.
    path2 = write(tmp_path, cut_after("MOTION").encode() + b"\n" + rng.bytes(512), "garbage2.bvh")
    with pytest.raises(RigImportError) as e2:
        bvh.load_bvh(path2)
    assert str(e2.value).startswith(str(path2))


# ---------------------------------------------------------------- known problems


@pytest.mark.filterwarnings("ignore:invalid value encountered:RuntimeWarning")
@pytest.mark.parametrize(
    "old, new, line",
    [
        ("OFFSET 0 5 0", "OFFSET nan 5 0", 16),  # End Site: loads, NaN end site, auto scale falls back to 1.0
        ("OFFSET 0 10 0", "OFFSET 0 nan 0", 8),  # mid has position channels: loads, NaN rest offset, scale 1.0
        ("\t\t\tOFFSET 0 0 0", "\t\t\tOFFSET 0 inf 0", 12),  # tip: raises, but "(frame 0)" instead of the line
    ],
    ids=["end-site-nan", "offset-nan", "offset-inf"],
)
def test_non_finite_offset_is_reported_at_its_line(tmp_path, old, new, line):
    text = SMALL.replace(old, new, 1)
    assert text != SMALL and new in text.splitlines()[line - 1]
    path = write(tmp_path, text)
    with pytest.raises(RigImportError, match=rf"^{re.escape(str(path))} \(line {line}\): .*(NaN|inf|finite|number)"):
        bvh.load_bvh(path)


def test_utf8_bom_is_accepted(tmp_path):
    rig, m = bvh.load_bvh(write(tmp_path, b"\xef\xbb\xbf" + SMALL.encode()), scale=1.0, up_axis="Z")
    np.testing.assert_allclose(end_site_world(rig, m)[0], small_fk_by_hand()[0], atol=1e-12)


# ---------------------------------------------------------------- limits (skeleton.LIMITS)


def chain_bvh(depth: int) -> str:
    """A chain of `depth` joints, each with 3 rotation channels, and one frame of zeros."""
    joints = "".join(f"JOINT j{i}\n{{\nOFFSET 0 1 0\nCHANNELS 3 Zrotation Xrotation Yrotation\n" for i in range(1, depth))
    head = "HIERARCHY\nROOT j0\n{\nOFFSET 0 0 0\nCHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation\n"
    frame = " ".join(["0"] * (3 + 3 * depth))
    closing = "}\n" * depth
    return f"{head}{joints}{closing}MOTION\nFrames: 1\nFrame Time: 0.5\n{frame}\n"


def test_deep_hierarchy_stops_at_the_depth_limit(tmp_path):
    # 10,000 levels: the iterative parser stops at joint 129 (line 4 * 128 + 2), no RecursionError.
    path = write(tmp_path, chain_bvh(10_000))
    with pytest.raises(RigImportError, match=r"\(line 514\): the hierarchy is more than 128 joints deep; at most 128$"):
        bvh.load_bvh(path)
    rig, m = bvh.load_bvh(write(tmp_path, chain_bvh(128), "ok.bvh"))
    assert rig.num_joints == 128 and m.num_frames == 1


def test_wide_hierarchy_stops_at_the_joint_limit(tmp_path):
    children = "".join(f"JOINT c{i}\n{{\nOFFSET 1 0 0\nCHANNELS 0\n}}\n" for i in range(10_000))
    text = f"HIERARCHY\nROOT r\n{{\nOFFSET 0 0 0\nCHANNELS 3 Xposition Yposition Zposition\n{children}}}\nMOTION\nFrames: 1\nFrame Time: 1\n0 0 0\n"
    with pytest.raises(RigImportError, match=r"more than 512 joints; at most 512 per rig"):
        bvh.load_bvh(write(tmp_path, text))


@pytest.mark.parametrize(
    "old, new, pattern, line",
    [
        ("Frames: 3", "Frames: 1000000000", r"frame count is 1000000000; at most 100,000", 22),
        ("Frames: 3", "Frames: " + "9" * 5000, r"frame count is 9999.*\.\.\.; at most 100,000", 22),
        ("Frame Time: 0.5", "Frame Time: 1e-300", r"frame rate 1e\+300 fps .* is outside 1 to 1000 fps", 23),
        ("Frame Time: 0.5", "Frame Time: 2", r"frame rate 0.5 fps .* is outside 1 to 1000 fps", 23),
        ("Frame Time: 0.5", "Frame Time: 1e300", r"the frame time 1e\+300 is beyond \+-1e\+09", 23),
        ("OFFSET 0 10 0", "OFFSET 0 -1e308 0", r"OFFSET of mid -1e\+308 is beyond \+-1e\+09", 8),
        ("CHANNELS 3", "CHANNELS 999999999", r"channel count of tip is 999999999; at most 6", 13),
    ],
    ids=["frames-1e9", "frames-5000-digits", "frame-time-1e-300", "frame-time-2s", "frame-time-1e300", "offset-1e308", "channels"],
)
def test_limits_name_the_line(tmp_path, old, new, pattern, line):
    path = write(tmp_path, SMALL.replace(old, new))
    with pytest.raises(RigImportError, match=pattern) as e:
        bvh.load_bvh(path)
    assert e.value.where == f"line {line}" and len(str(e.value)) <= len(str(path)) + 300


@pytest.mark.parametrize("scale", [0.0, -1.0, float("nan"), 1e12])
def test_bad_scale_is_refused(tmp_path, scale):
    with pytest.raises(RigImportError, match=r"scale must be 1e-06 to 1e\+06 \(metres per unit\)"):
        bvh.load_bvh(write(tmp_path, SMALL), scale=scale)


def test_offset_beyond_the_length_limit_after_scaling(tmp_path):
    path = write(tmp_path, SMALL.replace("OFFSET 0 10 0", "OFFSET 0 1e6 0"))
    with pytest.raises(RigImportError, match=r"\(joint 'mid', index 2\): rest offset \(m\) 1e\+06 is beyond \+-10000"):
        bvh.load_bvh(path, scale=1.0)
    assert bvh.load_bvh(path, scale=0.01)[0].offsets[1, 2] == pytest.approx(1e4)
