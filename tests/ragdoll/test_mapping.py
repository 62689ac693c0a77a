"""Rig pose <-> ragdoll qpos, checked against the rig's forward kinematics and MuJoCo's."""

from __future__ import annotations

import mjcf_precision
import mujoco
import numpy as np
import pytest

from physanim_jax.geometry import quat
from physanim_jax.ragdoll import motion_to_qpos, pose_to_qpos, qpos_to_motion, qpos_to_pose
from physanim_jax.rig import skeleton


def rotation_angle(a, b):
    """Angle (radians) of the rotation between unit quaternions a and b."""
    return quat.angle(quat.mul(quat.conj(a), b))


def round_trip(character):
    """(qpos [T, nq], round-tripped translations [T, J, 3], rotations [T, J, 4]) of the first clip."""
    qpos = motion_to_qpos(character.ragdoll, character.motions[0])
    tr, rot = qpos_to_pose(character.ragdoll, qpos)
    return qpos, tr, rot


def mujoco_bodies(rd, qpos):
    """World positions [T, K, 3] and orientations [T, K, 4] of the bodies, from MuJoCo's kinematics."""
    data = mujoco.MjData(rd.model)
    pos = np.empty((len(qpos), rd.num_bodies, 3))
    rot = np.empty((len(qpos), rd.num_bodies, 4))
    for t, q in enumerate(qpos):
        data.qpos[:] = q
        mujoco.mj_kinematics(rd.model, data)
        pos[t] = data.xpos[rd.body_ids]
        rot[t] = data.xquat[rd.body_ids]
    return pos, rot


def test_clip_stays_inside_joint_limits(character):
    rd = character.ragdoll
    m = rd.model
    qpos = motion_to_qpos(rd, character.motions[0])
    assert qpos.shape == (character.motions[0].num_frames, m.nq)
    hinges = [j for j in range(m.njnt) if m.jnt_type[j] == mujoco.mjtJoint.mjJNT_HINGE]
    q = qpos[:, m.jnt_qposadr[hinges]]
    assert np.all(q >= m.jnt_range[hinges, 0] - 1e-12) and np.all(q <= m.jnt_range[hinges, 1] + 1e-12)
    # ...and by the margin, since the limits are the observed range widened by it.
    margin = np.deg2rad(rd.config.limit_margin_deg)
    assert np.all(q >= m.jnt_range[hinges, 0] + margin - mjcf_precision.ATOL_M) and np.all(q <= m.jnt_range[hinges, 1] - margin + mjcf_precision.ATOL_M)


def test_range_across_pi_stays_inside_limits(cmu):
    """A twist that swings through 180 degrees (150..210) has limits around 180, not a jump to
    -180: the clip's angles land inside them, and the round trip still holds."""
    rig, motion = cmu.rig, cmu.motions[0]
    b = cmu.body("LeftWrist")
    j = rig.index("LeftWrist")
    twist = cmu.ragdoll.axes[b, 2]
    t = np.arange(motion.num_frames) / motion.fps
    angle = np.pi + np.deg2rad(30.0) * np.sin(2 * np.pi * t)
    rotations = motion.rotations.copy()
    rotations[:, j] = quat.mul(rig.rest_rotations[j], quat.from_axis_angle(twist, angle))
    clip = motion.replace(rotations=rotations)
    rd = cmu.build([clip])
    h = list(rd.hinge_names).index("LeftWrist_twist")
    np.testing.assert_allclose(np.rad2deg([rd.rom.low[b, 2], rd.rom.high[b, 2]]) % 360, [150.0, 210.0], atol=0.1)
    q = motion_to_qpos(rd, clip)[:, rd.qpos_adr[h]]
    assert np.all(q >= rd.lower[h]) and np.all(q <= rd.upper[h])
    np.testing.assert_allclose(np.rad2deg(q.max() - q.min()), 60.0, atol=0.1)
    tr, rot = qpos_to_pose(rd, motion_to_qpos(rd, clip))
    np.testing.assert_allclose(pose_to_qpos(rd, tr[:, 0], rot), motion_to_qpos(rd, clip), atol=1e-9)


def test_qpos_round_trip(character):
    rd = character.ragdoll
    qpos, tr, rot = round_trip(character)
    np.testing.assert_allclose(pose_to_qpos(rd, tr[:, 0], rot), qpos, atol=1e-9)
    # One pose, no batch axis.
    m = character.motions[0]
    np.testing.assert_allclose(pose_to_qpos(rd, m.root_positions[5], m.rotations[5]), qpos[5], atol=1e-12)


def test_root_qpos_is_the_root_joint_world_transform(character):
    rd, motion = character.ragdoll, character.motions[0]
    qpos = motion_to_qpos(rd, motion)
    fk_pos, fk_rot = skeleton.motion_fk(character.rig, motion)
    np.testing.assert_allclose(qpos[:, :3], fk_pos[:, 0], atol=1e-12)
    np.testing.assert_allclose(qpos[:, :3], motion.root_positions, atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(qpos[:, 3:7], axis=-1), 1.0, atol=1e-12)
    assert np.all(qpos[:, 3] >= 0.0)
    assert rotation_angle(qpos[:, 3:7], fk_rot[:, 0]).max() < 1e-9
    # MuJoCo puts the root body there.
    pos, rot = mujoco_bodies(rd, qpos[::50])
    np.testing.assert_allclose(pos[:, 0], fk_pos[::50, 0], atol=1e-9)
    assert rotation_angle(rot[:, 0], fk_rot[::50, 0]).max() < 1e-9


def test_fully_kept_bodies_keep_their_orientation_relative_to_the_parent(character):
    """A body with all three hinges reproduces its rotation relative to its parent body exactly,
    merged helpers in its chain included."""
    rd, rig = character.ragdoll, character.rig
    topo = rd.topology
    _, fk_rot = skeleton.motion_fk(rig, character.motions[0])
    _, tr, rot = round_trip(character)
    _, rt_rot = skeleton.forward_kinematics(rig, rot, tr)
    full = [b for b in range(1, rd.num_bodies) if rd.rom.kept[b].all()]
    assert len(full) >= 2
    for b in full:
        j, p = topo.kept[b], topo.kept[topo.parent[b]]
        before = quat.mul(quat.conj(fk_rot[:, p]), fk_rot[:, j])
        after = quat.mul(quat.conj(rt_rot[:, p]), rt_rot[:, j])
        assert rotation_angle(before, after).max() < 1e-8, rd.body_names[b]


@pytest.mark.parametrize("name, at_least", [("cmu", 8), ("deepmimic", 2), ("cesium", 0)])
def test_fully_kept_chains_keep_their_world_orientation(request, name, at_least):
    """A body whose own and every ancestor body's axes are all kept has the clip's world orientation."""
    ch = request.getfixturevalue(name)
    rd, rig = ch.ragdoll, ch.rig
    topo = rd.topology
    _, fk_rot = skeleton.motion_fk(rig, ch.motions[0])
    _, tr, rot = round_trip(ch)
    _, rt_rot = skeleton.forward_kinematics(rig, rot, tr)

    def chain_full(b):
        while b > 0:
            if not rd.rom.kept[b].all():
                return False
            b = topo.parent[b]
        return True

    bodies = [0] + [b for b in range(1, rd.num_bodies) if chain_full(b)]
    assert len(bodies) - 1 >= at_least
    for b in bodies:
        j = topo.kept[b]
        assert rotation_angle(fk_rot[:, j], rt_rot[:, j]).max() < 1e-8, rd.body_names[b]
    if name == "cmu":
        assert {"LeftHip", "RightHip", "Chest", "Chest2", "Neck", "Head", "LeftShoulder", "RightShoulder"} <= {
            rd.body_names[b] for b in bodies
        }


# How far the ragdoll's joints are from the clip's (metres), and why:
#  cmu: merged helpers are animated: lowerback turns up to 36 degrees, lowerneck 17, and with
#       them held at rest the whole upper body pivots about the Chest joint instead (6.8 cm).
#  deepmimic: dropped axes (chest swing 2, 1.7 degree range), 7 mm at the hands.
#  cesium: torso_joint_2 is held 8.5-12.6 degrees off its rest rotation all clip long, a range
#       under 5 degrees on each axis, so its axes are dropped and fixed at 0: a lost lean (7.4 cm).
CLIP_TOLERANCE = {"cmu": 0.08, "deepmimic": 0.01, "cesium": 0.08}


def test_mujoco_bodies_follow_the_rig(character):
    """MuJoCo's body transforms for the clip's qpos are the rig FK of the round-tripped pose, and
    close to the clip's own FK."""
    rd, rig = character.ragdoll, character.rig
    kept = rd.topology.kept
    qpos, tr, rot = round_trip(character)
    rt_pos, rt_rot = skeleton.forward_kinematics(rig, rot, tr)
    mj_pos, mj_rot = mujoco_bodies(rd, qpos)
    np.testing.assert_allclose(mj_pos, rt_pos[:, kept], atol=mjcf_precision.ATOL_M)
    assert rotation_angle(mj_rot, rt_rot[:, kept]).max() < mjcf_precision.ATOL_M
    fk_pos, _ = skeleton.motion_fk(rig, character.motions[0])
    err = np.linalg.norm(mj_pos - fk_pos[:, kept], axis=-1)
    assert err.max() < CLIP_TOLERANCE[character.name]
    assert np.median(err) < 0.5 * CLIP_TOLERANCE[character.name]


def test_cmu_legs_are_exact(cmu):
    """CMU's leg helpers (LHipJoint, RHipJoint) never rotate and its knees/toes only flex, so the
    legs reproduce the clip exactly even with helpers merged and axes dropped."""
    rd = cmu.ragdoll
    legs = [b for b, p in enumerate(rd.topology.part) if p in ("leg", "foot")]
    assert len(legs) == 8
    qpos, _, _ = round_trip(cmu)
    mj_pos, _ = mujoco_bodies(rd, qpos)
    fk_pos, _ = skeleton.motion_fk(cmu.rig, cmu.motions[0])
    np.testing.assert_allclose(mj_pos[:, legs], fk_pos[:, rd.topology.kept[legs]], atol=mjcf_precision.ATOL_M)


def test_nothing_merged_nothing_dropped_is_exact(character):
    """With every helper a body and every axis that moves at all a hinge, the ragdoll reproduces
    every joint of the clip: the only residual errors above come from merging and dropping.
    (Joint translations are the rig's offsets: CesiumMan's clip moves a few joints by ~3 mm.)"""
    rd = character.build(dof_threshold_deg=0.0, merge_length=0.0)
    motion = character.motions[0]
    qpos = motion_to_qpos(rd, motion)
    mj_pos, _ = mujoco_bodies(rd, qpos)
    offsets = np.broadcast_to(character.rig.offsets, motion.translations.shape).copy()
    offsets[:, 0] = motion.root_positions
    fk_pos, _ = skeleton.forward_kinematics(character.rig, motion.rotations, offsets)
    np.testing.assert_allclose(mj_pos, fk_pos[:, rd.topology.kept], atol=mjcf_precision.ATOL_M)


def test_qpos_to_motion_sets_unmodelled_joints_to_rest(cmu):
    rd, rig = cmu.ragdoll, cmu.rig
    qpos = motion_to_qpos(rd, cmu.motions[0])
    clip = qpos_to_motion(rd, qpos, fps=cmu.motions[0].fps, name="back")
    assert clip.num_frames == len(qpos) and clip.fps == cmu.motions[0].fps and clip.name == "back"
    unmodelled = [rig.index(n) for n in ("lowerback", "lhand", "LFingers", "LThumb", "LeftCollar")]
    assert rotation_angle(clip.rotations[:, unmodelled], rig.rest_rotations[unmodelled]).max() < 1e-12
    np.testing.assert_allclose(clip.translations[:, 1:], np.broadcast_to(rig.offsets[1:], clip.translations[:, 1:].shape))
    np.testing.assert_allclose(motion_to_qpos(rd, clip), qpos, atol=1e-9)
