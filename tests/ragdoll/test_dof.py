"""Degrees of freedom from the range of motion: decomposition, axis choice, threshold, limits."""

from __future__ import annotations

import itertools

import mjcf_precision
import mujoco
import numpy as np
import pytest

from physanim_jax.geometry import quat
from physanim_jax.ragdoll import dof
from physanim_jax.ragdoll.mapping import motion_to_qpos


def random_axes(rng, n):
    """[n, 3, 3] right-handed orthonormal rows (swing1, swing2, twist), as `body_axes` builds them."""
    q = quat.normalize(rng.normal(size=(n, 4)))
    m = quat.to_matrix(q)  # columns are an orthonormal right-handed basis
    return np.swapaxes(m, -1, -2)


def hinge_joint_ids(model):
    return [j for j in range(model.njnt) if model.jnt_type[j] == mujoco.mjtJoint.mjJNT_HINGE]


# --- decomposition -------------------------------------------------------------------------------


def test_angles_round_trip_through_rotations(rng):
    n = 2000
    axes = random_axes(rng, n)
    a = np.stack(
        [rng.uniform(-np.pi, np.pi, n), rng.uniform(-np.deg2rad(80), np.deg2rad(80), n), rng.uniform(-np.pi, np.pi, n)],
        axis=-1,
    )
    h = dof.rotations_from_angles(a, axes)
    np.testing.assert_allclose(dof.angles_from_rotations(h, axes), a, atol=1e-9)


def test_rotations_compose_in_hinge_order(rng):
    """H = R(s1, a0) R(s2, a1) R(t, a2): check against matrices built independently."""
    axes = random_axes(rng, 50)
    a = rng.uniform(-1.0, 1.0, size=(50, 3))

    def rot(axis, angle):  # Rodrigues
        k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
        return np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * k @ k

    h = quat.to_matrix(dof.rotations_from_angles(a, axes))
    for i in range(50):
        expected = rot(axes[i, 0], a[i, 0]) @ rot(axes[i, 1], a[i, 1]) @ rot(axes[i, 2], a[i, 2])
        np.testing.assert_allclose(h[i], expected, atol=1e-12)


def test_body_axes_are_right_handed_twist_along_bone(character):
    rd = character.ragdoll
    topo = rd.topology
    for b in range(1, rd.num_bodies):
        ax = rd.axes[b]
        np.testing.assert_allclose(ax @ ax.T, np.eye(3), atol=1e-9)
        np.testing.assert_allclose(np.cross(ax[0], ax[1]), ax[2], atol=1e-9)
        j = topo.kept[b]
        bone = topo.tip[b] - topo.rest_pos[j]
        if np.linalg.norm(bone) > 1e-6:
            twist_world = quat.rotate(topo.rest_rot[j], ax[2])
            np.testing.assert_allclose(twist_world, bone / np.linalg.norm(bone), atol=1e-9)


# --- which axes are kept -------------------------------------------------------------------------


def oscillate(character, joint, axis_local, amplitude_deg):
    """The character's first clip with `joint` swinging about `axis_local` (in its rest frame) by
    +-amplitude around its rest rotation, and every other joint as recorded."""
    rig, motion = character.rig, character.motions[0]
    j = rig.index(joint)
    t = np.arange(motion.num_frames) / motion.fps
    angle = np.deg2rad(amplitude_deg) * np.sin(2 * np.pi * 1.3 * t)
    rotations = motion.rotations.copy()
    rotations[:, j] = quat.mul(rig.rest_rotations[j], quat.from_axis_angle(np.asarray(axis_local, float), angle))
    return motion.replace(rotations=rotations)


def test_tiny_oscillation_drops_all_axes(cmu):
    """A head that only wobbles by +-2 degrees (4 degree range < 5) loses its 3 hinges; nothing else changes."""
    rd = cmu.ragdoll
    b = cmu.body("Head")
    assert rd.rom.kept[b].all()  # the recorded head moves on all three axes
    axis = np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])
    rd2 = cmu.build([oscillate(cmu, "Head", axis, 2.0)])
    assert not rd2.rom.kept[b].any()
    assert np.rad2deg(rd2.rom.high[b] - rd2.rom.low[b]).max() < 4.0 + 1e-6
    assert rd2.num_dof == rd.num_dof - 3
    others = np.arange(rd.num_bodies) != b
    np.testing.assert_array_equal(rd2.rom.kept[others], rd.rom.kept[others])
    assert not any(n.startswith("Head_") for n in rd2.hinge_names)


def test_swing_about_one_axis_keeps_exactly_swing1(cmu):
    """A swing about one direction perpendicular to the bone becomes swing 1, alone, on that direction."""
    rd = cmu.ragdoll
    b = cmu.body("Head")
    twist = rd.axes[b, 2]
    perp = np.cross(twist, [0.2, 0.9, 0.1])
    perp /= np.linalg.norm(perp)
    rd2 = cmu.build([oscillate(cmu, "Head", perp, 20.0)])
    np.testing.assert_array_equal(rd2.rom.kept[b], [True, False, False])
    assert abs(np.dot(rd2.axes[b, 0], perp)) == pytest.approx(1.0, abs=1e-9)
    np.testing.assert_allclose(np.rad2deg(rd2.rom.high[b, 0] - rd2.rom.low[b, 0]), 40.0, atol=0.1)


def test_rotation_about_the_bone_keeps_exactly_twist(cmu):
    b = cmu.body("LeftWrist")
    twist = cmu.ragdoll.axes[b, 2]
    rd2 = cmu.build([oscillate(cmu, "LeftWrist", twist, 30.0)])
    np.testing.assert_array_equal(rd2.rom.kept[b], [False, False, True])
    np.testing.assert_allclose(np.rad2deg(rd2.rom.high[b, 2] - rd2.rom.low[b, 2]), 60.0, atol=0.1)


def test_raising_threshold_removes_dof_monotonically(character):
    thresholds = [0.0, 2.0, 5.0, 10.0, 20.0, 40.0, 80.0, 200.0]
    builds = [character.build(dof_threshold_deg=t) for t in thresholds]
    counts = [r.num_dof for r in builds]
    assert counts[2] == character.ragdoll.num_dof  # 5 degrees is the default
    assert all(a >= b for a, b in itertools.pairwise(counts)), counts
    assert counts[0] > counts[2] > counts[-2] and counts[-1] == 0, counts
    for lo, hi in itertools.pairwise(builds):
        assert not (hi.rom.kept & ~lo.rom.kept).any()  # a kept set only shrinks
    for r, t in zip(builds, thresholds):
        span = np.rad2deg(r.rom.high - r.rom.low)
        expected = span > t
        expected[0] = False
        np.testing.assert_array_equal(r.rom.kept, expected)
        assert r.model.nu == r.num_dof == int(expected.sum())


def test_root_has_free_joint_and_no_hinges(character):
    rd = character.ragdoll
    m = rd.model
    root = rd.body_ids[0]
    assert m.body_jntnum[root] == 1
    assert m.jnt_type[m.body_jntadr[root]] == mujoco.mjtJoint.mjJNT_FREE
    assert not rd.rom.kept[0].any() and 0 not in rd.hinge_body
    assert m.nq == 7 + rd.num_dof and m.nv == 6 + rd.num_dof
    others = [j for j in range(m.njnt) if m.jnt_bodyid[j] != root]
    assert all(m.jnt_type[j] == mujoco.mjtJoint.mjJNT_HINGE for j in others)


# --- limits --------------------------------------------------------------------------------------


def test_limits_are_observed_range_plus_margin(character):
    rd = character.ragdoll
    m = rd.model
    margin = np.deg2rad(rd.config.limit_margin_deg)
    np.testing.assert_allclose(rd.rom.lower, rd.rom.low - margin, atol=1e-12)
    np.testing.assert_allclose(rd.rom.upper, rd.rom.high + margin, atol=1e-12)
    # The observed range is the range of the clip's own hinge angles.
    q = np.concatenate([motion_to_qpos(rd, mo) for mo in character.motions])[:, rd.qpos_adr]
    np.testing.assert_allclose(q.min(axis=0), rd.rom.low[rd.hinge_body, rd.hinge_axis], atol=1e-9)
    np.testing.assert_allclose(q.max(axis=0), rd.rom.high[rd.hinge_body, rd.hinge_axis], atol=1e-9)
    # ...and MuJoCo has the same limits on the same hinges.
    joints = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, n) for n in rd.hinge_names]
    assert sorted(joints) == hinge_joint_ids(m)
    assert all(m.jnt_limited[j] for j in joints)
    np.testing.assert_allclose(m.jnt_range[joints, 0], rd.lower, atol=mjcf_precision.ATOL_M)
    np.testing.assert_allclose(m.jnt_range[joints, 1], rd.upper, atol=mjcf_precision.ATOL_M)
    np.testing.assert_allclose(rd.lower, rd.rom.lower[rd.hinge_body, rd.hinge_axis])
    np.testing.assert_allclose(m.jnt_axis[joints], rd.axes[rd.hinge_body, rd.hinge_axis], atol=mjcf_precision.ATOL_M)


def test_limit_margin_changes_jnt_range(cmu):
    wide = cmu.build(limit_margin_deg=25.0)
    base = cmu.ragdoll
    np.testing.assert_array_equal(wide.rom.kept, base.rom.kept)
    delta = np.deg2rad(15.0)
    np.testing.assert_allclose(wide.model.jnt_range[1:, 0], base.model.jnt_range[1:, 0] - delta, atol=mjcf_precision.ATOL_M)
    np.testing.assert_allclose(wide.model.jnt_range[1:, 1], base.model.jnt_range[1:, 1] + delta, atol=mjcf_precision.ATOL_M)
    tight = cmu.build(limit_margin_deg=0.0)
    np.testing.assert_allclose(tight.lower, base.rom.low[base.hinge_body, base.hinge_axis], atol=1e-12)
    np.testing.assert_allclose(tight.upper, base.rom.high[base.hinge_body, base.hinge_axis], atol=1e-12)


# --- principal axis choice -----------------------------------------------------------------------


@pytest.mark.parametrize(
    "name, joints, min_cos",
    [
        ("cmu", ["LeftKnee", "RightKnee"], np.cos(np.deg2rad(25))),
        ("cmu", ["LeftElbow", "RightElbow"], np.cos(np.deg2rad(35))),
        ("deepmimic", ["left_knee", "right_knee", "left_elbow", "right_elbow"], np.cos(np.deg2rad(5))),
    ],
)
def test_knees_and_elbows_are_one_dof_flexion(request, name, joints, min_cos):
    """Knees and elbows flex about one axis, swing 1 (the principal swing axis), which points
    left-right in the world (along the hip line), not forwards."""
    ch = request.getfixturevalue(name)
    rd = ch.ragdoll
    topo = rd.topology
    lateral = topo.lateral[0]
    assert np.linalg.norm(lateral) == pytest.approx(1.0)
    for joint in joints:
        b = ch.body(joint)
        np.testing.assert_array_equal(rd.rom.kept[b], [True, False, False], err_msg=joint)
        assert [n for n in rd.hinge_names if n.startswith(joint + "_")] == [joint + "_swing1"]
        axis_world = quat.rotate(topo.rest_rot[topo.kept[b]], rd.axes[b, 0])
        assert abs(np.dot(axis_world, lateral)) > min_cos, (joint, axis_world)
        # A flexion of tens of degrees, not a wobble.
        assert np.rad2deg(rd.rom.high[b, 0] - rd.rom.low[b, 0]) > 20.0
