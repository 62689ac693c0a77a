"""The JSON sidecar written beside an exported policy: everything an engine integration needs to
rebuild the character and feed the policy, generated from the same tables the env uses (the
observation layout is the env's own `observation_layout`, never re-described by hand).

Its structure is `SCHEMA` (a JSON Schema file in the package, `sidecar.schema.json`); it names
the ONNX file and its SHA-256, and the ONNX file's metadata (`onnx_metadata`) names the sidecar
version and sizes back, so an engine can check that the pair belongs together."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from physanim_jax.character import Character
from physanim_jax.env.config import EnvConfig
from physanim_jax.env.motors import MOTORS
from physanim_jax.export.onnx_policy import GRAPH_IO
from physanim_jax.kinematic.clips import ClipLibrary, make_clip_library
from physanim_jax.kinematic.controllers import CONTROLLERS
from physanim_jax.ragdoll.builder import Ragdoll
from physanim_jax.ragdoll.dof import AXIS_NAMES
from physanim_jax.train.config import PPOConfig

SIDECAR_VERSION = 4
"""2: the model's SHA-256 and a JSON Schema; the MJCF's timestep is the trained one.
3: what an engine needs to run the policy closed loop (examples/engine_runtime/runtime.py does):
the reference motion (`reference`: every clip at the control rate as reference ragdoll qpos and
qvel, grounded, and the playback rules), the initial smoothed action (`action.initial_action`)
and whether the servo has velocity feedforward (`action.velocity_feedforward`),
the per-step order (`step_order`), a definition of every observation term and of the character
quantities they read (`observation.definitions`, `observation.quantities`), and the physics
settings the engine must copy (`physics`).
4: the kinematic controller (`reference.controller`: its name, the inputs an engine must
supply, what the desired velocity and flags mean)."""
ENGINE_AXES = {
    # Each swaps or flips one axis: a reflection, so the quaternion's vector part is reflected
    # and negated (rotation angles change sign between right- and left-handed frames).
    "to_unity": "Unity is Y-up, left-handed, metres: position (x, y, z) -> Vector3(x, z, y); "
    "quaternion (w, x, y, z) -> Quaternion(-x, -z, -y, w)",
    "to_unreal": "Unreal is Z-up, left-handed, centimetres: position (x, y, z) -> FVector(100 x, -100 y, 100 z); "
    "quaternion (w, x, y, z) -> FQuat(-x, y, -z, w)",
}
"""The conversions an engine applies to every position and rotation it exchanges with the policy."""
RIG_MAPPING = (
    "the target animation rig from ragdoll qpos: joint j of body joint_body[j] (the root body) takes translation "
    "qpos[0:3] and rotation qpos[3:7]; of any other body b, rotation rest_rotations[j] * q(b), where q(b) is the "
    "product, in action.layout order, of axis-angle quaternions (axis_in_body_frame, qpos at its joint) of b's hinges "
    "(swing1, swing2, twist); every other joint (joint_body null) and every non-root translation stays at its rest "
    "rotation and offset (parents: -1 for the root; offsets and rotations local to the parent, metres, Z-up)"
)
"""How an engine drives its skinned rig from the simulation (`ragdoll.mapping.qpos_to_pose`)."""
SCHEMA = Path(__file__).with_name("sidecar.schema.json")
"""The sidecar's JSON Schema (draft 2020-12)."""

SERVO_FORMULAS = {
    False: "torque = clip(kp * (target - q) - kd * qdot, -force_limit, force_limit) (MuJoCo's position actuator)",
    True: "torque = clip(kp * (target - q) + kd * (qdot_reference - qdot), -force_limit, force_limit)"
    " (MuJoCo's position actuator with ctrl = target + kd / kp * qdot_reference)",
}


def _list(a) -> list:
    return [float(x) for x in a]


def _f32(a) -> list:
    """float32 values as their shortest decimals that read back as the same float32 (exact after
    a cast to float32; about half the characters of their float64 expansions)."""
    return [float(np.format_float_positional(x, unique=True, trim="-")) for x in np.asarray(a, np.float32).reshape(-1)]


INITIAL_ACTIONS = {
    "absolute": "y0 = clip((q_ref - 0.5 * (lower + upper)) / (0.5 * (upper - lower)), -1, 1), q_ref the start frame's"
    " hinge angles (reference qpos at each action's joint): the smoothed action whose targets are the start pose",
    "residual": "y0 = 0 (residual targets are then the start pose)",
}
"""action.initial_action per motor mode: the smoothed action y an episode starts from
(`motors.MOTORS[mode].initial_action`, in words)."""

STEP_ORDER = [
    "start: simulated qpos, qvel = the reference pose at the start frame (offset 0); y = action.initial_action;"
    " the first observation uses the reference character's quantities for both characters",
    "observe: obs = observation.layout, from the simulated and reference characters and y",
    "act: a = the ONNX model's io.action_output for obs ([1, N_obs] float32)",
    "advance the reference: reference.playback.step (one frame on, wrapping cyclic clips)",
    "smooth: y = beta * clip(a, -1, 1) + (1 - beta) * y (action.smoothing)",
    "targets: ctrl = action.targets from y and the new reference frame's hinge angles (plus action.servo's"
    " feedforward where it has one); ctrl[h] drives action.layout[h] (the MJCF's actuators are in action order)",
    "physics: timing.substeps calls of mj_step with ctrl held, no external forces",
    "kinematics: the simulated character's quantities at the new state (mj_kinematics, mj_comPos, mj_comVel),"
    " the reference character's at the new reference frame; then observe again",
]
"""The sidecar's step_order: one control step as an engine runs it (`DReConEnv.reset_from` and `step`)."""

QUANTITIES = {
    "bodies": "the character's bodies are ragdoll.bodies (MuJoCo bodies of those names); K of them",
    "body_position": "the body frame's origin in world (MuJoCo xpos), not its centre of mass",
    "body_velocity": "the world linear velocity of the body frame's origin (mj_objectVelocity of the mjOBJ_XBODY,"
    " world-oriented; equivalently cvel's linear part moved from subtree_com[root] to xpos)",
    "com": "sum_k m_k c_k / sum_k m_k over the K bodies: m_k ragdoll.bodies[k].mass, c_k the body's centre of mass"
    " in world (MuJoCo xipos, from the MJCF's inertial pos)",
    "com_velocity": "sum_k m_k v_k / sum_k m_k, v_k the world linear velocity at c_k",
    "heading": "atan2(R[1, 0], R[0, 0]) with R = R_root R_rest^T: R_root the root body's world rotation, R_rest"
    " the root's rest rotation (the MJCF's qpos0[3:7] as a matrix): the yaw of the root relative to its rest pose",
    "yaw_matrix": "Y(h) = [[cos h, -sin h, 0], [sin h, cos h, 0], [0, 0, 1]]",
    "character_frame": "positions p -> Y(heading)^T (p - com), vectors v -> Y(heading)^T v, each character with its"
    " own com and heading ('character' rows: the simulated character's quantities in the simulated frame,"
    " the reference's in the reference frame)",
    "root_angular_velocity": "the root body's world angular velocity (cvel[root, 0:3])",
    "root_rotation": "R_root, the root body's world rotation (MuJoCo xmat)",
    "hinge_angles": "qpos at each action's joint (action.layout order)",
    "hinge_velocities": "qvel at each action's joint",
}
"""The sidecar's observation.quantities: what the observation terms read, defined (`features.features`);
the controller's desired_velocity and controller_flags come from `kinematic.controllers.CONTROLLERS`."""

DEFINITIONS = {
    "kinematic_com_velocity": "reference com_velocity in the reference character frame",
    "simulated_com_velocity": "simulated com_velocity in the simulated character frame",
    "com_velocity_difference": "kinematic_com_velocity - simulated_com_velocity",
    "desired_horizontal_velocity": "(Y(ref heading)^T [desired_velocity, 0])[0:2]",
    "controller_flags": "controller_flags",
    "horizontal_velocity_difference": "desired_horizontal_velocity - simulated_com_velocity[0:2]",
    "position": "the body's body_position in the simulated character frame",
    "velocity": "the body's body_velocity in the simulated character frame",
    "position_difference": "reference body_position in the reference frame - simulated body_position in the simulated frame",
    "velocity_difference": "reference body_velocity in the reference frame - simulated body_velocity in the simulated frame",
    "previous_smoothed_actions": "y, the smoothed action just applied (at the start: action.initial_action)",
    "simulated_root_up": "R_root^T [0, 0, 1] (world up in the simulated root's frame)",
    "simulated_root_height": "simulated root body_position z",
    "simulated_root_angular_velocity": "simulated root_angular_velocity, rotated by Y(sim heading)^T",
    "simulated_hinge_angles": "simulated hinge_angles",
    "simulated_hinge_velocities": "simulated hinge_velocities",
    "hinge_angle_difference": "reference hinge_angles - simulated hinge_angles",
    "reference_com_offset": "Y(sim heading)^T (reference com - simulated com)",
    "heading_difference": "[sin d, cos d], d = reference heading - simulated heading",
}
"""The sidecar's observation.definitions: each term (layout row name, or a per-body row's
quantity) in terms of observation.quantities (`observations.OBSERVATIONS`)."""

PLAYBACK = {
    "frame": "the reference pose at (clip, frame, offset): qpos = clips[clip].qpos[frame], qvel = clips[clip].qvel[frame],"
    " then the root moved by the SE(2) offset (x, y, yaw): qpos[0:2] = Rz(yaw) qpos[0:2] + (x, y),"
    " qpos[3:7] = (cos(yaw / 2), 0, 0, sin(yaw / 2)) * qpos[3:7] (quaternion product), qvel[0:2] = Rz(yaw) qvel[0:2]"
    " (the root's angular velocity qvel[3:6] is in its own frame: unchanged)",
    "step": "frame + 1; a cyclic clip whose next frame is num_frames - 1 (its last frame repeats its first) goes to"
    " frame 0 with offset = offset * cycle (SE(2) product: (x + cos(yaw) dx - sin(yaw) dy, y + sin(yaw) dx + cos(yaw) dy,"
    " yaw + dyaw)); a non-cyclic clip holds its last frame",
    "start": "any frame 0 .. num_frames - 2, offset (0, 0, 0)",
}
"""The sidecar's reference.playback (`kinematic.clips.playback_*`)."""

PHYSICS = {
    "engine": "MuJoCo (the ragdoll's MJCF), the policy trained on its C engine",
    "timestep": "set the model's opt.timestep to timing.physics_dt exactly (the MJCF's XML keeps 6 significant digits)",
    "servo": "the MJCF's position actuators (gains, force limits, armature) are the PD law of action.servo",
    "trainer_state_precision": "float32: the trainer keeps qpos, qvel, act and qacc_warmstart as float32 between"
    " control steps and computes observations in float32; an engine need not, but matches the trainer's"
    " trajectories longest when it does",
}
"""The sidecar's physics: settings an engine copies from the trainer."""


def reference_clips(library: ClipLibrary, names) -> list[dict]:
    """The sidecar's reference.clips: each clip of the env's library as stored (float32)."""
    clips = []
    for c, name in enumerate(names):
        n = int(library.num_frames[c])
        clips.append({
            "name": name,
            "cyclic": bool(library.cyclic[c]),
            "num_frames": n,
            "cycle": _f32(library.cycle[c]),
            "qpos": [_f32(q) for q in np.asarray(library.qpos[c, :n])],
            "qvel": [_f32(v) for v in np.asarray(library.qvel[c, :n])],
        })  # fmt: skip
    return clips


def onnx_metadata(character: Character) -> dict[str, str]:
    """What the ONNX file's `metadata_props` carry (Sentis and onnxruntime expose them)."""
    return {
        "physanim.sidecar_version": str(SIDECAR_VERSION),
        "physanim.observation_size": str(character.observation_size),
        "physanim.action_size": str(character.action_size),
    }


def schema() -> dict:
    """The sidecar's JSON Schema, parsed."""
    return json.loads(SCHEMA.read_text(encoding="utf-8"))


def make_sidecar(
    ragdoll: Ragdoll,
    character: Character,
    env: EnvConfig,
    ppo: PPOConfig,
    onnx_file: str,
    model_sha256: str,
    flavour: str,
    step: int,
) -> dict:
    """The sidecar as a JSON-able dict (see the module doc); `model_sha256`: of the ONNX file's bytes."""
    physics_dt = float(ragdoll.model.opt.timestep)  # the ragdoll's MJCF states the trained step
    control_dt = physics_dt * env.substeps
    # The env's own clip library (the same call `DReConEnv` makes), so the sidecar's frames are
    # the ones the policy tracked.
    library = make_clip_library(ragdoll, character.motions, control_dt, ground=env.ground_reference)
    controller = CONTROLLERS[env.kinematic]
    topo = ragdoll.topology
    names = ragdoll.body_names
    graph = GRAPH_IO[flavour]
    io = {"input": graph.input, "outputs": [o.name for o in graph.outputs], "action_output": graph.action}
    actions = []
    for h, (b, axis) in enumerate(zip(ragdoll.hinge_body, ragdoll.hinge_axis, strict=True)):
        actions.append({
            "index": h,
            "joint": ragdoll.hinge_names[h],
            "body": names[int(b)],
            "axis": AXIS_NAMES[int(axis)],
            "axis_in_body_frame": _list(ragdoll.axes[int(b), int(axis)]),
            "lower": float(ragdoll.lower[h]),
            "upper": float(ragdoll.upper[h]),
            "kp": float(ragdoll.kp[h]),
            "kd": float(ragdoll.kd[h]),
            "force_limit": float(ragdoll.force_limit[h]),
        })  # fmt: skip
    bodies = []
    for k, name in enumerate(names):
        c = ragdoll.colliders[k]
        bodies.append({
            "name": name,
            "parent": None if topo.parent[k] < 0 else names[int(topo.parent[k])],
            "part": topo.part[k],
            "pos_in_parent": _list(ragdoll.rest_pos[k]),
            "quat_in_parent": _list(ragdoll.rest_rot[k]),
            "mass": float(ragdoll.body_masses[k]),
            "collider": {"kind": c.kind, "pos": _list(c.pos), "quat": _list(c.quat), "size": _list(c.size)},
            "hinges": [ragdoll.hinge_names[h] for h in range(ragdoll.num_dof) if int(ragdoll.hinge_body[h]) == k],
        })  # fmt: skip
    return {
        "format": "physanim-jax policy",
        "version": SIDECAR_VERSION,
        "model": onnx_file,
        "model_sha256": model_sha256,
        "flavour": flavour,
        "checkpoint_step": step,
        "io": io,
        "conventions": {
            "units": "metres, kilograms, seconds, radians",
            "up": "+Z",
            "handedness": "right-handed (MuJoCo's)",
            "quaternion": "w, x, y, z",
            "frames": "see observation.layout[].frame",
            **ENGINE_AXES,
        },
        "timing": {"physics_dt": physics_dt, "substeps": env.substeps, "control_dt": control_dt},
        "physics": dict(PHYSICS),
        "step_order": list(STEP_ORDER),
        "observation": {
            "size": character.observation_size,
            "layout": [dict(row) for row in character.observation_layout],
            "normalisation": f"inside the graph: clip((obs - mean) / std, -{ppo.observation_clip}, {ppo.observation_clip})"
            if ppo.normalize_observations
            else "none",
            "character_frame": "origin at the character's centre of mass, axes rotated by its heading (yaw) only",
            "quantities": QUANTITIES | {"desired_velocity": controller.desired_velocity, "controller_flags": controller.flags},
            "definitions": {k: DEFINITIONS[k] for k in _term_names(character.observation_layout)},
        },
        "action": {
            "size": ragdoll.num_dof,
            "range": [-1.0, 1.0],
            "smoothing": {"beta": env.action_smoothing, "formula": "y = beta * clip(action, -1, 1) + (1 - beta) * y_previous"},
            "initial_action": INITIAL_ACTIONS[env.motor],
            "motor": env.motor,
            "residual_scale": env.residual_scale,
            "targets": MOTORS[env.motor].formula,
            "servo": SERVO_FORMULAS[env.velocity_feedforward],
            "velocity_feedforward": env.velocity_feedforward,
            "layout": actions,
        },
        "ragdoll": {
            "bodies": bodies,
            "total_mass": ragdoll.total_mass,
            "joint_order": "each body's hinges rotate about swing1, then swing2, then twist (R = R_s1 R_s2 R_t), in its rest frame",
            "mjcf": ragdoll.xml,
        },
        "reference": {
            "dt": control_dt,
            "grounded": env.ground_reference,
            "encoding": "qpos [num_frames][nq], qvel [num_frames][nv] (MuJoCo's conventions: free root position,"
            " (w, x, y, z) quaternion, hinge angles; root linear velocity in world, angular in the root frame),"
            " float32 values as decimals: cast to float32 for the exact values",
            "clips": reference_clips(library, [m.name for m in character.motions]),
            "playback": dict(PLAYBACK),
            "controller": {
                "name": controller.name,
                "summary": controller.summary,
                "state_machine": character.state_machine,
                "inputs": controller.inputs(character.state_machine),
                "desired_velocity": controller.desired_velocity,
                "flags": controller.flags,
            },
        },
        "rig": {
            "name": character.rig.name,
            "joints": list(character.rig.joint_names),
            "source_format": character.rig.source_format,
            "parents": [int(p) for p in character.rig.parents],
            "offsets": [_list(o) for o in character.rig.offsets],
            "rest_rotations": [_list(q) for q in character.rig.rest_rotations],
            "joint_body": [names[int(b)] if b >= 0 else None for b in ragdoll.joint_body],
            "mapping": RIG_MAPPING,
        },
    }


def _term_names(layout) -> list[str]:
    """The term each layout row is (its quantity for a per-body row), each once, in order."""
    names = [row.get("quantity", row["name"]) for row in layout]
    missing = sorted(set(names) - set(DEFINITIONS))
    if missing:
        raise KeyError(f"observation terms without a sidecar definition: {missing}")
    return list(dict.fromkeys(names))
