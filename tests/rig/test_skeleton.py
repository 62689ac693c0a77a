"""`Rig`, `Motion`, forward kinematics, resampling, basis change and the unit guess."""

from __future__ import annotations

import numpy as np
import pytest
from shared_data import DATA

from physanim_jax.assets import DEFAULT_CHARACTER
from physanim_jax.geometry import quat
from physanim_jax.rig import bvh
from physanim_jax.rig.skeleton import (
    Motion,
    Rig,
    RigImportError,
    auto_scale,
    change_basis,
    forward_kinematics,
    motion_fk,
    resample,
    resample_times,
)

Z = np.array([0.0, 0.0, 1.0])
X = np.array([1.0, 0.0, 0.0])


WALK = DATA / "bvh" / "cmu_131_01_walk.bvh"


def rot(axis, deg):
    return quat.from_axis_angle(np.asarray(axis, dtype=float), np.deg2rad(deg))


def chain_rig(**kw) -> Rig:
    """root -> a -> b; offsets (1,0,0) and (0,1,0), no rest rotation."""
    args = {
        "name": "chain",
        "joint_names": ("root", "a", "b"),
        "parents": np.array([-1, 0, 1]),
        "offsets": np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]),
        "rest_rotations": np.tile(quat.IDENTITY, (3, 1)),
        "end_sites": {2: np.array([0.0, 0.0, 0.5])},
        "source": "chain.test",
    }
    args.update(kw)
    return Rig(**args)


def motion(frames: int = 4, joints: int = 3, **kw) -> Motion:
    args = {
        "name": "clip",
        "fps": 30.0,
        "translations": np.zeros((frames, joints, 3)),
        "rotations": np.tile(quat.IDENTITY, (frames, joints, 1)),
        "source": "clip.test",
    }
    args.update(kw)
    return Motion(**args)


@pytest.fixture(scope="module")
def walk():
    return bvh.load_bvh(WALK)


# ---------------------------------------------------------------- forward kinematics


def test_forward_kinematics_by_hand():
    rig = chain_rig()
    # Root at (1, 0, 0) turned +90 about Z; joint a turned +90 about X; b unrotated.
    rotations = np.stack([rot(Z, 90), rot(X, 90), quat.IDENTITY])
    translations = np.array([[1.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    pos, wrot = forward_kinematics(rig, rotations, translations)
    # a = root + Rz90 (1,0,0) = (1,1,0); b = a + Rz90 Rx90 (0,1,0) = a + Rz90 (0,0,1) = (1,1,1).
    np.testing.assert_allclose(pos, [[1, 0, 0], [1, 1, 0], [1, 1, 1]], atol=1e-12)
    np.testing.assert_allclose(wrot[0], rot(Z, 90), atol=1e-12)
    # World rotation of a is Rz90 * Rx90: x -> y, y -> z, z -> x.
    m = quat.to_matrix(wrot[1])
    np.testing.assert_allclose(m, [[0, 0, 1], [1, 0, 0], [0, 1, 0]], atol=1e-12)
    np.testing.assert_allclose(wrot[2], wrot[1], atol=1e-12)
    # The end site tip of b: b + R_b (0, 0, 0.5) = (1,1,1) + (0.5, 0, 0).
    np.testing.assert_allclose(pos[2] + quat.rotate(wrot[2], rig.end_sites[2]), [1.5, 1.0, 1.0], atol=1e-12)


def test_forward_kinematics_rest_pose_and_batches():
    rig = chain_rig()
    pos, wrot = rig.rest_pose()
    np.testing.assert_allclose(pos, [[0, 0, 0], [1, 0, 0], [1, 1, 0]], atol=1e-15)
    np.testing.assert_allclose(wrot, np.tile(quat.IDENTITY, (3, 1)))
    # [T, J, 4] rotations with [J, 3] offsets broadcast; root turned by 0, 90, 180 about Z.
    rots = np.tile(quat.IDENTITY, (3, 3, 1))
    rots[:, 0] = np.stack([rot(Z, d) for d in (0, 90, 180)])
    pos, _ = forward_kinematics(rig, rots, rig.offsets)
    assert pos.shape == (3, 3, 3)
    np.testing.assert_allclose(pos[:, 2], [[1, 1, 0], [-1, 1, 0], [-1, -1, 0]], atol=1e-12)
    # Extra leading axes give the same as one frame at a time.
    many = np.broadcast_to(rots, (2, 3, 3, 4))
    pos2, _ = forward_kinematics(rig, many, rig.offsets)
    np.testing.assert_allclose(pos2[1], pos, atol=1e-15)


def test_forward_kinematics_branching():
    # root with two children: rotating the root swings both, rotating one child moves only its subtree.
    rig = Rig("branch", ("root", "l", "r"), np.array([-1, 0, 0]), [[0, 0, 1], [1, 0, 0], [-1, 0, 0]], np.tile(quat.IDENTITY, (3, 1)), {})
    rots = np.stack([rot(Z, 90), rot(Z, 45), quat.IDENTITY])
    pos, _ = forward_kinematics(rig, rots, rig.offsets)
    np.testing.assert_allclose(pos, [[0, 0, 1], [0, 1, 1], [0, -1, 1]], atol=1e-12)
    assert rig.children(0) == [1, 2] and rig.children(1) == [] and rig.index("r") == 2
    with pytest.raises(KeyError, match="nope"):
        rig.index("nope")


def test_motion_fk_uses_the_clip(walk):
    rig, m = walk
    pos, wrot = motion_fk(rig, m)
    assert pos.shape == (m.num_frames, rig.num_joints, 3) and wrot.shape == (m.num_frames, rig.num_joints, 4)
    np.testing.assert_allclose(pos[:, 0], m.root_positions)
    f = 100
    p1, r1 = forward_kinematics(rig, m.rotations[f], m.translations[f])
    np.testing.assert_allclose(pos[f], p1, atol=1e-12)
    np.testing.assert_allclose(wrot[f], r1, atol=1e-12)


# ---------------------------------------------------------------- validation


@pytest.mark.parametrize(
    "parents",
    [
        [-1, 2, 0],  # a child before its parent
        [-1, 1, 1],  # a joint its own parent
        [0, -1, 1],  # root not first
        [-1, -1, 1],  # two roots
        [-1, 0],  # wrong length
        [-1, 0, 5],  # out of range
    ],
)
def test_rig_rejects_non_topological_parents(parents):
    with pytest.raises(ValueError, match="topologically ordered"):
        chain_rig(parents=np.array(parents))


def test_rig_rejects_duplicate_names_and_no_joints():
    with pytest.raises(RigImportError, match="not unique") as e:
        chain_rig(joint_names=("root", "a", "a"))
    assert "chain.test" in str(e.value)
    with pytest.raises(RigImportError, match="no joints"):
        Rig("empty", (), np.zeros(0, dtype=int), np.zeros((0, 3)), np.zeros((0, 4)), {}, source="e.test")


def test_rig_normalises_its_arrays():
    rig = chain_rig(rest_rotations=np.tile([-2.0, 0.0, 0.0, 0.0], (3, 1)), parents=[-1, 0, 1], offsets=[0, 0, 0, 1, 0, 0, 0, 1, 0])
    np.testing.assert_allclose(rig.rest_rotations, np.tile(quat.IDENTITY, (3, 1)))
    assert rig.parents.dtype == np.int64 and rig.offsets.shape == (3, 3)
    assert rig.num_joints == 3


@pytest.mark.parametrize("where", ["translations", "rotations"])
@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_motion_non_finite_names_the_frame(where, bad):
    tr = np.zeros((5, 3, 3))
    rt = np.tile(quat.IDENTITY, (5, 3, 1))
    (tr if where == "translations" else rt)[3, 1, 0] = bad
    (tr if where == "translations" else rt)[4, 2, 1] = bad
    with pytest.raises(RigImportError, match="non-finite") as e:
        Motion("clip", 30.0, tr, rt, source="clip.test")
    assert e.value.where == "frame 3"
    assert str(e.value).startswith("clip.test (frame 3):")


@pytest.mark.parametrize(
    "tr_shape, rot_shape",
    [
        ((4, 3), (4, 3, 4)),  # translations without a joint axis
        ((4, 3, 3), (4, 3, 3)),  # rotations with 3 components
        ((4, 3, 3), (4, 2, 4)),  # joint counts disagree
        ((4, 3, 3), (5, 3, 4)),  # frame counts disagree
        ((4, 3, 4), (4, 3, 4)),  # translations with 4 components
    ],
)
def test_motion_rejects_wrong_shapes(tr_shape, rot_shape):
    rt = np.zeros(rot_shape)
    rt[..., 0] = 1.0
    with pytest.raises(ValueError, match="disagree"):
        Motion("clip", 30.0, np.zeros(tr_shape), rt, source="clip.test")


def test_motion_rejects_no_frames_and_bad_fps():
    with pytest.raises(RigImportError, match="no frames"):
        motion(frames=0)
    for fps in (0.0, -30.0, np.nan, np.inf):
        with pytest.raises(RigImportError, match="frame rate must be positive"):
            motion(fps=fps)


@pytest.mark.filterwarnings("ignore:invalid value encountered:RuntimeWarning")
def test_motion_rejects_zero_quaternion():
    rt = np.tile(quat.IDENTITY, (4, 3, 1))
    rt[2, 1] = 0.0
    with pytest.raises(RigImportError) as e:
        m = Motion("clip", 30.0, np.zeros((4, 3, 3)), rt, source="clip.test")
        assert np.all(np.isfinite(m.rotations)), "a zero quaternion was accepted and normalised to NaN"
    assert "frame 2" in str(e.value)


def test_motion_properties_and_normalisation():
    rt = np.tile([0.0, 0.0, 0.0, -3.0], (5, 2, 1))
    tr = np.arange(30, dtype=float).reshape(5, 2, 3)
    m = Motion("clip", 20.0, tr, rt)
    np.testing.assert_allclose(m.rotations, np.tile([0.0, 0.0, 0.0, -1.0], (5, 2, 1)))
    assert m.num_frames == 5 and m.duration == pytest.approx(0.2) and m.cyclic is False
    np.testing.assert_array_equal(m.root_positions, tr[:, 0])
    m2 = m.replace(fps=40.0)
    assert m2.duration == pytest.approx(0.1) and m2.name == "clip" and m.fps == 20.0


# ---------------------------------------------------------------- resampling


def test_resample_walk_doubling_fps(walk):
    rig, m = walk
    up = resample(m, 2 * m.fps)
    assert up.fps == pytest.approx(2 * m.fps)
    assert up.num_frames == 2 * m.num_frames - 1
    assert abs(up.duration - m.duration) <= 1.0 / up.fps
    np.testing.assert_array_equal(up.translations[0], m.translations[0])
    np.testing.assert_allclose(up.rotations[0], m.rotations[0], atol=1e-12)
    pos, _ = motion_fk(rig, m)
    pos_up, _ = motion_fk(rig, up)
    # Even frames are the original frames; odd ones lie between their neighbours.
    np.testing.assert_allclose(pos_up[::2], pos, atol=1e-9)
    np.testing.assert_allclose(pos_up[1::2], 0.5 * (pos[:-1] + pos[1:]), atol=0.01)
    assert up.name == m.name and up.source == m.source


def test_resample_walk_halving_fps(walk):
    rig, m = walk
    down = resample(m, m.fps / 2)
    assert down.fps == pytest.approx(m.fps / 2)
    assert down.num_frames == (m.num_frames - 1) // 2 + 1
    assert abs(down.duration - m.duration) <= 1.0 / down.fps
    np.testing.assert_array_equal(down.translations[0], m.translations[0])
    np.testing.assert_allclose(down.rotations[0], m.rotations[0], atol=1e-12)
    pos, _ = motion_fk(rig, m)
    pos_down, _ = motion_fk(rig, down)
    np.testing.assert_allclose(pos_down, pos[::2][: down.num_frames], atol=1e-9)


@pytest.mark.parametrize("fps", [30.0, 100.0, 240.0, 50.0])
def test_resample_walk_other_rates_match_interpolated_fk(walk, fps):
    rig, m = walk
    r = resample(m, fps)
    assert r.fps == fps
    assert abs(r.duration - m.duration) <= 1.0 / fps and r.duration <= m.duration + 1e-9
    np.testing.assert_array_equal(r.translations[0], m.translations[0])
    pos, _ = motion_fk(rig, m)
    pos_r, _ = motion_fk(rig, r)
    # FK at time t against the old FK positions linearly interpolated to t (10 mm: the clip is smooth at 120 fps).
    s = np.arange(r.num_frames) / fps * m.fps
    i = np.minimum(np.floor(s).astype(int), m.num_frames - 2)
    f = (s - i)[:, None, None]
    ref = (1 - f) * pos[i] + f * pos[i + 1]
    np.testing.assert_allclose(pos_r, ref, atol=0.01)
    assert np.abs(pos_r - ref).max() < 0.01


def test_resample_times_non_uniform():
    times = np.array([0.0, 0.1, 0.3, 0.6])
    # Joint 0 moves piecewise linearly; joint 1 turns about Z by 0, 10, 50, 80 degrees.
    x = np.array([0.0, 1.0, 2.0, 5.0])
    tr = np.zeros((4, 2, 3))
    tr[:, 0, 0] = x
    tr[:, 1, 2] = 7.0
    deg = np.array([0.0, 10.0, 50.0, 80.0])
    rt = np.tile(quat.IDENTITY, (4, 2, 1))
    rt[:, 1] = np.stack([rot(Z, d) for d in deg])
    new_tr, new_rot = resample_times(times, tr, rt, fps=20.0)
    t = np.arange(13) / 20.0  # 0, 0.05, ..., 0.6
    assert new_tr.shape == (13, 2, 3) and new_rot.shape == (13, 2, 4)
    np.testing.assert_allclose(new_tr[:, 0, 0], np.interp(t, times, x), atol=1e-12)
    np.testing.assert_allclose(new_tr[:, 1, 2], 7.0)
    np.testing.assert_allclose(new_rot[:, 0], np.tile(quat.IDENTITY, (13, 1)), atol=1e-12)
    expect = np.stack([rot(Z, d) for d in np.interp(t, times, deg)])
    np.testing.assert_allclose(new_rot[:, 1], expect, atol=1e-12)
    # Spot checks by hand: t=0.2 is halfway between 0.1 and 0.3; t=0.45 halfway between 0.3 and 0.6.
    np.testing.assert_allclose(new_tr[4, 0, 0], 1.5)
    np.testing.assert_allclose(new_tr[9, 0, 0], 3.5)
    np.testing.assert_allclose(quat.angle(new_rot[9, 1]), np.deg2rad(65.0))


def test_resample_times_span_not_a_whole_number_of_frames_and_offset_start():
    times = np.array([2.0, 2.25])
    tr = np.zeros((2, 1, 3))
    tr[1, 0, 0] = 1.0
    rt = np.tile(quat.IDENTITY, (2, 1, 1))
    new_tr, _ = resample_times(times, tr, rt, fps=10.0)
    # Samples at 2.0, 2.1, 2.2: never past the last time.
    np.testing.assert_allclose(new_tr[:, 0, 0], [0.0, 0.4, 0.8], atol=1e-12)
    # One frame stays one frame.
    one_tr, one_rot = resample_times(np.array([0.5]), tr[:1], rt[:1], fps=10.0)
    assert one_tr.shape == (1, 1, 3) and one_rot.shape == (1, 1, 4)


@pytest.mark.parametrize("times", [[0.0, 0.1, 0.1], [0.0, 0.2, 0.1], [0.0, 0.1]])
def test_resample_times_rejects_bad_times(times):
    tr = np.zeros((3, 1, 3))
    rt = np.tile(quat.IDENTITY, (3, 1, 1))
    with pytest.raises(ValueError, match="strictly increasing"):
        resample_times(np.array(times), tr, rt, fps=10.0)


# ---------------------------------------------------------------- basis change and units


def test_change_basis_fk_is_basis_applied_to_old_fk(walk):
    rig, m = walk
    basis = quat.normalize(np.array([0.3, -0.5, 0.7, 0.2]))
    scale = 2.5
    new_rig, (new_m,) = change_basis(rig, [m], basis, scale)
    pos, wrot = motion_fk(rig, m)
    new_pos, new_wrot = motion_fk(new_rig, new_m)
    np.testing.assert_allclose(new_pos, quat.rotate(basis, pos) * scale, atol=1e-9)
    # World orientations are conjugated: B R B^-1.
    bm = quat.to_matrix(basis)
    np.testing.assert_allclose(quat.to_matrix(new_wrot), bm @ quat.to_matrix(wrot) @ bm.T, atol=1e-9)
    # Rest pose and end sites too.
    rest_pos, rest_rot = rig.rest_pose()
    new_rest_pos, new_rest_rot = new_rig.rest_pose()
    np.testing.assert_allclose(new_rest_pos, quat.rotate(basis, rest_pos) * scale, atol=1e-9)
    assert set(new_rig.end_sites) == set(rig.end_sites)
    for j, tip in rig.end_sites.items():
        old = rest_pos[j] + quat.rotate(rest_rot[j], tip)
        new = new_rest_pos[j] + quat.rotate(new_rest_rot[j], new_rig.end_sites[j])
        np.testing.assert_allclose(new, quat.rotate(basis, old) * scale, atol=1e-9)
    # The inputs are untouched; names and the hierarchy carry over.
    assert new_rig.joint_names == rig.joint_names and np.array_equal(new_rig.parents, rig.parents)
    assert new_m.fps == m.fps and new_m.num_frames == m.num_frames


def test_change_basis_by_hand_y_up_to_z_up():
    rig = chain_rig()
    m = motion(frames=1, translations=np.array([[[0.0, 2.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]]))
    new_rig, (new_m,) = change_basis(rig, [m], quat.Y_UP_TO_Z_UP, scale=0.5)
    # (x, y, z) in Y-up is (x, -z, y) in Z-up.
    np.testing.assert_allclose(new_rig.offsets, [[0, 0, 0], [0.5, 0, 0], [0, 0, 0.5]], atol=1e-15)
    np.testing.assert_allclose(new_rig.end_sites[2], [0, -0.25, 0], atol=1e-15)
    np.testing.assert_allclose(new_m.translations[0, 0], [0, 0, 1.0], atol=1e-15)
    pos, _ = motion_fk(new_rig, new_m)
    np.testing.assert_allclose(pos[0], [[0, 0, 1], [0.5, 0, 1], [0.5, 0, 1.5]], atol=1e-15)


def test_auto_scale_units():
    rng = np.random.default_rng(0)
    unit_human = rng.uniform(size=(20, 3)) * [0.4, 0.3, 1.0]
    unit_human[0, 2], unit_human[1, 2] = 0.0, 1.7  # 1.7 tall
    assert auto_scale(unit_human) == 1.0
    assert auto_scale(unit_human * 100.0) == 0.01
    assert auto_scale(unit_human * 1000.0) == 0.001
    assert auto_scale(unit_human / 0.0254) == 0.0254
    assert auto_scale(unit_human / 1.7 * 30.0) == 0.056444  # a CMU skeleton is ~30 units tall
    assert auto_scale(unit_human / 1.7 * 28.0) == 0.056444
    # End sites count toward the height: joints spanning 100 units alone read as inches, but a
    # head tip at 170 makes it a centimetre skeleton.
    cm_joints = unit_human / 1.7 * 100.0
    assert auto_scale(cm_joints) == 0.0254
    assert auto_scale(cm_joints, np.array([[0.0, 0.0, 170.0]])) == 0.01
    # Degenerate input falls back to metres.
    assert auto_scale(np.zeros((3, 3))) == 1.0
    assert auto_scale(np.zeros((1, 3))) == 1.0


def test_auto_scale_of_the_cmu_walk_in_file_units():
    # The bundled walk read in CMU units: its rest skeleton (legs splayed) is ~24 units tall.
    rig, _ = bvh.load_bvh(DEFAULT_CHARACTER, scale=1.0, up_axis="Z")
    pos, wrot = rig.rest_pose()
    tips = np.array([pos[j] + quat.rotate(wrot[j], v) for j, v in rig.end_sites.items()])
    height = np.ptp(np.concatenate([pos, tips]), axis=0).max()
    assert 20.0 < height < 35.0
    assert auto_scale(pos, tips) == 0.056444
    assert auto_scale(pos * 0.056444, tips * 0.056444) == 1.0
    assert auto_scale(pos * 5.6444, tips * 5.6444) == 0.01
