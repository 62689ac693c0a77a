"""DeepMimic import on the real humanoid3d character and its four clips."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from shared_data import DATA

from physanim_jax.geometry import quat
from physanim_jax.rig.deepmimic import euler_xyz_to_quat, load_deepmimic
from physanim_jax.rig.skeleton import RigImportError, motion_fk

CLIPS = ("walk", "run", "spinkick", "roll")
NAMES = (
    "root", "chest", "neck", "right_hip", "right_knee", "right_ankle", "right_shoulder", "right_elbow",
    "right_wrist", "left_hip", "left_knee", "left_ankle", "left_shoulder", "left_elbow", "left_wrist",
)  # fmt: skip
PARENTS = [-1, 0, 1, 0, 3, 4, 1, 6, 7, 0, 9, 10, 1, 12, 13]
FRAME_SIZE = 44  # dt + 7 root + 10 spherical * 4 + 4 revolute * 1
B = quat.Y_UP_TO_Z_UP


DM = DATA / "deepmimic"
CHAR = DM / "humanoid3d.txt"
pytestmark = pytest.mark.skipif(not CHAR.exists(), reason=f"DeepMimic data not found at {DM}")


def clip(name: str) -> Path:
    return DM / "motions" / f"humanoid3d_{name}.txt"


def raw(path: Path) -> dict:
    return json.loads(path.read_text())


def write(path: Path, data) -> Path:
    path.write_text(json.dumps(data) if not isinstance(data, str) else data)
    return path


def same_rotation(a, b, atol=1e-6) -> bool:
    return bool(np.all(np.abs(np.abs(np.sum(np.asarray(a) * np.asarray(b), axis=-1)) - 1.0) < atol))


def y_to_z(q):
    """A Y-up local rotation as the Z-up loader stores it."""
    return quat.mul(quat.mul(B, q), quat.conj(B))


@pytest.fixture(scope="module")
def walk():
    rig, (motion,) = load_deepmimic(CHAR, [clip("walk")])
    return rig, motion


@pytest.fixture(scope="module")
def walk_fk(walk):
    rig, motion = walk
    pos, rot = motion_fk(rig, motion)
    tips = {rig.joint_names[j]: pos[:, j] + quat.rotate(rot[:, j], v) for j, v in rig.end_sites.items()}
    return pos, rot, tips


def test_rig_joints_and_info(walk):
    rig, _ = walk
    assert rig.num_joints == 15
    assert rig.joint_names == NAMES
    assert rig.parents.tolist() == PARENTS
    assert rig.name == "humanoid3d" and rig.source_format == "deepmimic"
    info = rig.source_info
    assert info["character_path"] == str(CHAR) and info["up_axis"] == "Y"
    assert info["joint_types"][:6] == ["none", "spherical", "spherical", "spherical", "revolute", "spherical"]
    assert info["dof_layout"][:9] == [7, 4, 4, 4, 1, 4, 4, 1, 0]
    assert 1 + sum(info["dof_layout"]) == FRAME_SIZE
    # Y-up (0, 0, 0.084887) -> Z-up: DeepMimic's +Z (right) becomes -Y.
    np.testing.assert_allclose(rig.offsets[rig.index("right_hip")], [0, -0.084887, 0], atol=1e-9)


def test_end_sites_from_body_shapes(walk):
    rig, _ = walk
    assert sorted(rig.joint_names[j] for j in rig.end_sites) == ["left_ankle", "left_wrist", "neck", "right_ankle", "right_wrist"]
    # Front face of the foot box, top of the head sphere, wrist sphere radius along the forearm (Z-up).
    np.testing.assert_allclose(rig.end_sites[rig.index("right_ankle")], [0.1335, 0, -0.0225], atol=1e-9)
    np.testing.assert_allclose(rig.end_sites[rig.index("neck")], [0, 0, 0.2775], atol=1e-9)
    np.testing.assert_allclose(rig.end_sites[rig.index("left_wrist")], [0, 0, -0.04], atol=1e-9)


def test_walk_timing(walk):
    _, motion = walk
    dts = np.array(raw(clip("walk"))["Frames"])[:, 0]
    assert motion.fps == 30.0 and motion.cyclic and motion.name == "humanoid3d_walk"
    assert motion.num_frames == len(dts) == 39
    assert abs(motion.duration - dts[:-1].sum()) < 1.0 / motion.fps


def test_walk_kinematics(walk, walk_fk):
    _rig, _ = walk
    pos, _, tips = walk_fk
    root_z = pos[:, 0, 2]
    assert 0.8 < root_z.min() and root_z.max() < 1.1
    foot_z = min(tips["left_ankle"][:, 2].min(), tips["right_ankle"][:, 2].min())
    assert abs(foot_z) < 0.1
    everything = np.concatenate([pos, np.stack(list(tips.values()), axis=1)], axis=1)
    assert np.all(tips["neck"][:, 2] >= everything[:, :, 2].max(axis=1) - 1e-9)
    assert np.linalg.norm(pos[-1, 0, :2] - pos[0, 0, :2]) > 0.5


def test_rotations_by_hand(walk):
    rig, motion = walk
    frame = np.array(raw(clip("walk"))["Frames"][0])
    # Frame layout: dt | root pos 1-3 | root quat 4-7 | chest 8-11 | neck 12-15 | right_hip 16-19 | right_knee 20 | ...
    hip_yup = frame[16:20] / np.linalg.norm(frame[16:20])
    assert same_rotation(motion.rotations[0, rig.index("right_hip")], y_to_z(hip_yup))
    knee = frame[20]
    assert knee != 0
    # The knee turns about its local Z; Y_UP_TO_Z_UP takes +Z to -Y.
    assert same_rotation(motion.rotations[0, rig.index("right_knee")], quat.from_axis_angle(np.array([0.0, -1.0, 0.0]), knee))
    x, y, z = frame[1:4]
    np.testing.assert_allclose(motion.translations[0, 0], [x, -z, y], atol=1e-12)
    assert same_rotation(motion.rotations[0, 0], y_to_z(frame[4:8] / np.linalg.norm(frame[4:8])))


def test_attach_theta_is_rest_times_animated(tmp_path):
    data = raw(CHAR)
    knee = data["Skeleton"]["Joints"][4]
    assert knee["Name"] == "right_knee"
    knee["AttachThetaX"], knee["AttachThetaY"], knee["AttachThetaZ"] = 0.2, -0.1, 0.3
    rig, (motion,) = load_deepmimic(write(tmp_path / "char.txt", data), [clip("walk")])
    rest = euler_xyz_to_quat(np.array([0.2, -0.1, 0.3]))
    j = rig.index("right_knee")
    assert same_rotation(rig.rest_rotations[j], y_to_z(rest))
    angle = raw(clip("walk"))["Frames"][0][20]
    assert same_rotation(motion.rotations[0, j], y_to_z(quat.mul(rest, quat.from_axis_angle(np.array([0.0, 0, 1]), angle))))


def test_euler_matches_deepmimic_rotate_mat():
    x, y, z = 0.3, -0.7, 1.1
    cx, sx, cy, sy, cz, sz = np.cos(x), np.sin(x), np.cos(y), np.sin(y), np.cos(z), np.sin(z)
    rx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    rz = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    np.testing.assert_allclose(quat.to_matrix(euler_xyz_to_quat(np.array([x, y, z]))), rz @ ry @ rx, atol=1e-12)


def test_roll_irregular_dt_is_resampled():
    frames = np.array(raw(clip("roll"))["Frames"])
    dts = frames[:-1, 0]
    assert np.ptp(dts) > 0.01  # the file really has an irregular step
    _rig, (motion,) = load_deepmimic(CHAR, [clip("roll")])
    assert motion.fps == 60.0
    assert abs(motion.duration - dts.sum()) < 1.0 / motion.fps
    # Same first and last poses (the loop is kept whole).
    x, y, z = frames[0, 1:4]
    np.testing.assert_allclose(motion.translations[0, 0], [x, -z, y], atol=1e-9)
    x, y, z = frames[-1, 1:4]
    np.testing.assert_allclose(motion.translations[-1, 0], [x, -z, y], atol=1e-9)
    # Root speed stays bounded across the long step (no frame jump).
    speed = np.linalg.norm(np.diff(motion.root_positions, axis=0), axis=1) * motion.fps
    assert speed.max() < 10.0


def test_all_clips_load():
    rig, motions = load_deepmimic(CHAR, [clip(c) for c in CLIPS])
    assert [m.name for m in motions] == [f"humanoid3d_{c}" for c in CLIPS]
    for m in motions:
        assert m.cyclic and m.fps in (30.0, 60.0) and m.num_frames > 20
        assert m.rotations.shape == (m.num_frames, 15, 4)
        pos, _ = motion_fk(rig, m)
        assert np.all(np.isfinite(pos)) and pos[:, 0, 2].max() < 1.5


def test_through_generic_loader():
    from physanim_jax.rig.loaders import load

    rig, motions = load(CHAR, [clip("run")])
    assert rig.num_joints == 15 and motions[0].name == "humanoid3d_run"


def test_topological_resort_and_frame_layout(tmp_path, walk):
    """Chest moved to the end of the file: its children come first, its frame values last."""
    rig0, motion0 = walk
    data = raw(CHAR)
    joints = data["Skeleton"]["Joints"]
    data["Skeleton"]["Joints"] = [joints[0]] + joints[2:] + [joints[1]]
    mdata = raw(clip("walk"))
    mdata["Frames"] = [f[:8] + f[12:] + f[8:12] for f in mdata["Frames"]]
    rig, (motion,) = load_deepmimic(write(tmp_path / "char.txt", data), [write(tmp_path / "walk.txt", mdata)])
    assert set(rig.joint_names) == set(NAMES) and rig.joint_names.index("chest") < rig.joint_names.index("neck")
    pos0, _ = motion_fk(rig0, motion0)
    pos, _ = motion_fk(rig, motion)
    for name in NAMES:
        np.testing.assert_allclose(pos[:, rig.index(name)], pos0[:, rig0.index(name)], atol=1e-9)


# Bad input: every message names the file and the problem (and the frame where there is one).


def expect_error(fn, path: Path, *words: str) -> RigImportError:
    with pytest.raises(RigImportError) as info:
        fn()
    message = str(info.value)
    assert str(path) in message
    for w in words:
        assert w in message, (w, message)
    return info.value


def test_invalid_json_character(tmp_path):
    bad = write(tmp_path / "char.txt", CHAR.read_text()[:3000])
    expect_error(lambda: load_deepmimic(bad, []), bad, "invalid JSON", "line ")


def test_invalid_json_motion(tmp_path):
    text = clip("walk").read_text().replace("],\n[", "],,\n[", 1)
    bad = write(tmp_path / "walk.txt", text)
    err = expect_error(lambda: load_deepmimic(CHAR, [bad]), bad, "invalid JSON", "line 5")
    assert err.path == str(bad)


def test_missing_skeleton_and_joints(tmp_path):
    data = raw(CHAR)
    no_skel = write(tmp_path / "a.txt", {"BodyDefs": data["BodyDefs"]})
    expect_error(lambda: load_deepmimic(no_skel, []), no_skel, "'Skeleton'")
    no_joints = write(tmp_path / "b.txt", {"Skeleton": {}, "BodyDefs": data["BodyDefs"]})
    expect_error(lambda: load_deepmimic(no_joints, []), no_joints, "'Joints'")


def test_missing_frames(tmp_path):
    bad = write(tmp_path / "walk.txt", {"Loop": "wrap"})
    expect_error(lambda: load_deepmimic(CHAR, [bad]), bad, "'Frames'")


def test_no_frames(tmp_path):
    bad = write(tmp_path / "walk.txt", {"Loop": "wrap", "Frames": []})
    expect_error(lambda: load_deepmimic(CHAR, [bad]), bad, "no frames")


def test_unknown_joint_type(tmp_path):
    data = raw(CHAR)
    data["Skeleton"]["Joints"][4]["Type"] = "hinge"
    bad = write(tmp_path / "char.txt", data)
    expect_error(lambda: load_deepmimic(bad, []), bad, "unknown joint Type", "'hinge'", "right_knee")


def test_wrong_value_count_in_one_frame(tmp_path):
    data = raw(clip("walk"))
    data["Frames"][5] = data["Frames"][5][:-1]
    bad = write(tmp_path / "walk.txt", data)
    expect_error(lambda: load_deepmimic(CHAR, [bad]), bad, f"expected {FRAME_SIZE}", f"got {FRAME_SIZE - 1}", "frame 5")


def test_motion_for_another_rig(tmp_path):
    data = raw(clip("walk"))
    data["Frames"] = [f + [0.0, 1.0, 0.0, 0.0, 0.0] for f in data["Frames"]]
    bad = write(tmp_path / "walk.txt", data)
    expect_error(lambda: load_deepmimic(CHAR, [bad]), bad, "another rig", str(CHAR), f"expected {FRAME_SIZE}", f"got {FRAME_SIZE + 5}")


def test_non_positive_dt(tmp_path):
    for value in (0.0, -0.03):
        data = raw(clip("walk"))
        data["Frames"][3][0] = value
        bad = write(tmp_path / "walk.txt", data)
        expect_error(lambda: load_deepmimic(CHAR, [bad]), bad, "dt must be positive", "frame 3")


def test_nan_value(tmp_path):
    data = raw(clip("walk"))
    data["Frames"][7][17] = float("nan")  # right_hip's x
    bad = write(tmp_path / "walk.txt", data)
    assert "NaN" in bad.read_text()
    expect_error(lambda: load_deepmimic(CHAR, [bad]), bad, "non-finite", "frame 7", "right_hip")


def test_motion_passed_as_character_and_back(tmp_path):
    expect_error(lambda: load_deepmimic(clip("walk"), []), clip("walk"), "motion clip", "not a character")
    expect_error(lambda: load_deepmimic(CHAR, [CHAR]), CHAR, "character file", "not a motion")


def test_missing_file(tmp_path):
    missing = tmp_path / "nope.txt"
    expect_error(lambda: load_deepmimic(CHAR, [missing]), missing, "cannot read")


# Limits (skeleton.LIMITS): checked before the frames are resampled or the ragdoll compiled.


@pytest.mark.parametrize(
    "frame, value, words",
    [
        (3, 1e6, ["frame 3", "frame duration dt 1e+06 s is outside 0.001 to 1 s"]),
        (3, 1e-300, ["frame 3", "frame duration dt 1e-300 s is outside"]),
        (3, 1e308, ["frame 3", "value 1e+308 for dt is beyond +-1e+09"]),
    ],
    ids=["dt-1e6", "dt-1e-300", "dt-1e308"],
)
def test_frame_duration_limits(tmp_path, frame, value, words):
    data = raw(clip("walk"))
    data["Frames"][frame][0] = value
    bad = write(tmp_path / "walk.txt", data)
    expect_error(lambda: load_deepmimic(CHAR, [bad]), bad, *words)


def test_long_dts_cannot_resample_past_the_frame_limit(tmp_path):
    # Each 0.9 s step is allowed, but 4,000 of them at the median's 30 fps make 112,002 frames.
    pose = raw(clip("walk"))["Frames"][0][1:]
    frames = [[1 / 30] + pose] * 4001 + [[0.9] + pose] * 4000 + [[0.0] + pose]
    bad = write(tmp_path / "long.txt", {"Loop": "none", "Frames": frames})
    expect_error(lambda: load_deepmimic(CHAR, [bad]), bad, "112,002 frames; at most 100,000 per clip")


@pytest.mark.parametrize(
    "index, key, value, words",
    [
        (3, "Param0", -0.1, ["BodyDefs 3", "capsule size Param0 must be > 0", "got -0.1"]),
        (5, "Param2", 0.0, ["BodyDefs 5", "box size Param2 must be > 0", "got 0"]),
        (0, "Param0", 1e5, ["BodyDefs 0", "sphere size Param0", "at most 10000 m"]),
    ],
    ids=["negative-capsule", "flat-box", "huge-sphere"],
)
def test_body_sizes_must_be_positive(tmp_path, index, key, value, words):
    data = raw(CHAR)
    data["BodyDefs"][index][key] = value
    bad = write(tmp_path / "char.txt", data)
    expect_error(lambda: load_deepmimic(bad, [clip("walk")]), bad, *words)


def chain(n: int, cycle: bool = False) -> dict:
    joints = [{"ID": i, "Name": f"j{i}", "Type": "none" if i == 0 else "spherical", "Parent": i - 1, "AttachY": 0.1} for i in range(n)]
    if cycle:
        joints[1]["Parent"] = n - 1  # 1 -> 2 -> ... -> n-1 -> 1, none reaching the root
    return {"Skeleton": {"Joints": joints}}


def test_joint_and_depth_limits(tmp_path):
    big = write(tmp_path / "big.txt", chain(10_000))
    expect_error(lambda: load_deepmimic(big, []), big, "10,000 joints; at most 512 per rig")
    deep = write(tmp_path / "deep.txt", chain(200))
    expect_error(lambda: load_deepmimic(deep, []), deep, "the hierarchy is 200 joints deep; at most 128")


def test_cycle_lists_a_few_names(tmp_path):
    bad = write(tmp_path / "cycle.txt", chain(500, cycle=True))
    err = expect_error(lambda: load_deepmimic(bad, []), bad, "a Parent cycle?", "['j1', 'j2', 'j3', ... 496 more]")
    assert len(str(err)) <= len(str(bad)) + 300


def test_undecodable_and_deeply_nested_files(tmp_path):
    latin = tmp_path / "char.txt"
    latin.write_bytes(CHAR.read_bytes().replace(b'"root"', b'"r\xf6ot"', 1))
    expect_error(lambda: load_deepmimic(latin, []), latin, "not UTF-8 text (byte ", "b'\\xf6'")
    nested = tmp_path / "walk.txt"
    nested.write_text("[" * 100_000 + "]" * 100_000)
    expect_error(lambda: load_deepmimic(CHAR, [nested]), nested, "invalid JSON: nested too deeply")
    huge = tmp_path / "huge.txt"
    huge.write_text('{"Frames": [[' + "9" * 5000 + "]]}")
    expect_error(lambda: load_deepmimic(CHAR, [huge]), huge, "invalid JSON: Exceeds the limit (4300 digits)")
