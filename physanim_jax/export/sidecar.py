"""The JSON sidecar written beside an exported policy: everything an engine integration needs to
rebuild the character and feed the policy, generated from the same tables the env uses (the
observation layout is the env's own `observation_layout`, never re-described by hand).

Its structure is `SCHEMA` (a JSON Schema file in the package, `sidecar.schema.json`); it names
the ONNX file and its SHA-256, and the ONNX file's metadata (`onnx_metadata`) names the sidecar
version and sizes back, so an engine can check that the pair belongs together."""

from __future__ import annotations

import json
from pathlib import Path

import mujoco
import numpy as np

from physanim_jax.character import Character
from physanim_jax.env.config import EnvConfig
from physanim_jax.env.drecon import STEP_ORDER, DReConEnv
from physanim_jax.env.features import QUANTITIES, make_body_tables
from physanim_jax.env.motors import MOTORS, SERVO_LAWS
from physanim_jax.env.observations import FRAMES, definitions
from physanim_jax.export.onnx_policy import GRAPH_IO
from physanim_jax.kinematic.clips import FROM_ANIMATION, PLAYBACK_RULES, ClipLibrary
from physanim_jax.kinematic.controllers import CONTROLLERS
from physanim_jax.ragdoll.builder import COLLIDER_SIZES, Ragdoll
from physanim_jax.ragdoll.dof import AXIS_NAMES
from physanim_jax.train.config import PPOConfig

SIDECAR_VERSION = 6
"""2: the model's SHA-256 and a JSON Schema; the MJCF's timestep is the trained one.
3: what an engine needs to run the policy closed loop (examples/engine_runtime/runtime.py does):
the reference motion (`reference`: every clip at the control rate as reference ragdoll qpos and
qvel, grounded, and the playback rules), the initial smoothed action (`action.initial_action`)
and whether the servo has velocity feedforward (`action.velocity_feedforward`),
the per-step order (`step_order`), a definition of every observation term and of the character
quantities they read (`observation.definitions`, `observation.quantities`), and the physics
settings the engine must copy (`physics`).
4: the kinematic controller (`reference.controller`: its name, the inputs an engine must
supply, what the desired velocity and flags mean).
5: what a port to an engine other than MuJoCo needs: per action row its qpos and qvel index, its
armature and joint damping and a stable explicit step, and limits as trained (the MJCF's, which
MuJoCo clamps ctrl to); the servo law as MuJoCo integrates it and what an explicit engine does
instead (`physics.servo_integration`); per body the centre of mass, principal inertia and the
collider's friction, and the collision rules (`physics.collisions`); the episode rules
(`episode`: termination, time limit, a clip's end); how the reference is made from an animation
(`reference.from_animation`); the observation frames' meanings (`observation.frames`) and how
angular quantities convert between handed frames (`conventions.angular`)."""
ENGINE_AXES = {
    # Each swaps or flips one axis: a reflection, so the quaternion's vector part is reflected
    # and negated (rotation angles change sign between right- and left-handed frames).
    "to_unity": "Unity is Y-up, left-handed, metres: position (x, y, z) -> Vector3(x, z, y); "
    "quaternion (w, x, y, z) -> Quaternion(-x, -z, -y, w)",
    "to_unreal": "Unreal is Z-up, left-handed, centimetres: position (x, y, z) -> FVector(100 x, -100 y, 100 z); "
    "quaternion (w, x, y, z) -> FQuat(-x, y, -z, w)",
}
"""The conversions an engine applies to every position and rotation it exchanges with the policy."""
ANGULAR = (
    "angular velocities (and rotation vectors) are pseudovectors: under to_unity or to_unreal they convert as the"
    " quaternion's vector part does, i.e. swapped like a position and then negated: Unity (wx, wy, wz) -> (-wx, -wz, -wy),"
    " Unreal -> (-wx, wy, -wz) in rad/s (no unit change); a hinge angle about a converted axis changes sign with it"
)
"""How angular quantities convert between the right-handed frame and a left-handed engine's."""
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

def _list(a) -> list:
    return [float(x) for x in a]


def float32_decimals(a) -> list:
    """float32 values as their shortest decimals that read back as the same float32 (exact after
    a cast to float32; about half the characters of their float64 expansions)."""
    return [float(np.format_float_positional(x, unique=True, trim="-")) for x in np.asarray(a, np.float32).reshape(-1)]


DEFINITIONS = definitions()
"""The sidecar's observation.definitions: each term (layout row name, or a per-body row's
quantity) in terms of observation.quantities, as its `observations.Term` says."""

PHYSICS = {
    "engine": "MuJoCo (the ragdoll's MJCF), the policy trained on its C engine",
    "timestep": "set the model's opt.timestep to timing.physics_dt exactly (the MJCF's XML keeps 6 significant digits)",
    "servo": "the MJCF's position actuators (gains, force limits, armature) are the PD law of action.servo",
    "servo_integration": "MuJoCo's implicitfast integrator treats the servo's damping, -kd * qdot (the position"
    " actuator's kv), implicitly, and each hinge's armature (action.layout[].armature, kg m^2) adds to its joint-space"
    " inertia; targets are clamped to action.layout[].lower/upper before the servo acts. The law applied as explicit"
    " torques at timing.physics_dt, without the armature, collapses the character within a second. An engine that"
    " is not MuJoCo adds the armature to each joint's inertia where it can (PhysX articulations: the joint's armature)"
    " and either uses a joint drive it solves implicitly (stiffness kp, damping kd, force limit force_limit, drive"
    " target the PD target) or applies the torques at a step no longer than action.layout[].explicit_dt_bound",
    "collisions": "each body has one collider (ragdoll.bodies[].collider, sizes as ragdoll.collider_sizes); every"
    " collider touches the floor, a plane at z = 0 (friction physics.floor_friction); colliders touch each other only"
    " when ragdoll.self_collision, and never the pairs in ragdoll.excluded_pairs (each parent with its child, and the"
    " pairs that touch in the rest pose); contacts are MuJoCo's soft contacts (condim 3, default solref and solimp)",
    "trainer_state_precision": "float32: the trainer keeps qpos, qvel, act and qacc_warmstart as float32 between"
    " control steps and computes observations in float32; an engine need not, but matches the trainer's"
    " trajectories longest when it does",
}
"""The sidecar's physics: settings an engine copies from the trainer."""


def episode_rules(ragdoll: Ragdoll, env: EnvConfig, control_dt: float, head: str) -> dict:
    """The sidecar's episode: when training ended an episode (`termination`, `DReConEnv._score`)."""
    return {
        "termination": f"a failure when the simulated {head!r} body's frame origin (MuJoCo xpos) is farther than"
        " max_head_distance (m) from the reference's (world distance), or the simulation diverges; for"
        " push_slack_seconds after a push ends, pushed_head_distance applies instead",
        "head_body": head,
        "max_head_distance": env.max_head_distance,
        "pushed_head_distance": env.pushed_head_distance,
        "push_slack_seconds": env.push_slack_seconds,
        "time_limit": f"episode_steps control steps ({env.episode_steps * control_dt:g} s): a truncation",
        "episode_steps": env.episode_steps,
        "clip_end": "a non-cyclic clip's reference reaches its last frame: a truncation. The reference then holds that"
        " frame, pose and stored qvel alike (its velocity is not zeroed), so an engine ends the episode or hands over"
        " to another animation there; cyclic clips loop (reference.playback.step) and never end",
    }


def reference_clips(library: ClipLibrary, names) -> list[dict]:
    """The sidecar's reference.clips: each clip of the env's library as stored (float32)."""
    clips = []
    for c, name in enumerate(names):
        n = int(library.num_frames[c])
        clips.append({
            "name": name,
            "cyclic": bool(library.cyclic[c]),
            "num_frames": n,
            "cycle": float32_decimals(library.cycle[c]),
            "qpos": [float32_decimals(q) for q in np.asarray(library.qpos[c, :n])],
            "qvel": [float32_decimals(v) for v in np.asarray(library.qvel[c, :n])],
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
    environment: DReConEnv,
    character: Character,
    ppo: PPOConfig,
    onnx_file: str,
    model_sha256: str,
    flavour: str,
    step: int,
) -> dict:
    """The sidecar as a JSON-able dict (see the module doc) of the policy trained in
    `environment` (its ragdoll, config, timing and clip library: the frames the policy tracked);
    `model_sha256`: of the ONNX file's bytes."""
    ragdoll, env, library = environment.ragdoll, environment.config, environment.library
    physics_dt, control_dt = environment.physics_dt, environment.control_dt
    controller = CONTROLLERS[env.kinematic]
    topo = ragdoll.topology
    names = ragdoll.body_names
    graph = GRAPH_IO[flavour]
    io = {"input": graph.input, "outputs": [o.name for o in graph.outputs], "action_output": graph.action}
    model = ragdoll.model
    actions = []
    for h, (b, axis) in enumerate(zip(ragdoll.hinge_body, ragdoll.hinge_axis, strict=True)):
        dof = int(ragdoll.dof_adr[h])
        armature, kp, kd = float(model.dof_armature[dof]), float(ragdoll.kp[h]), float(ragdoll.kd[h])
        lower, upper = float(environment.lower[h]), float(environment.upper[h])
        actions.append({
            "index": h,
            "joint": ragdoll.hinge_names[h],
            "body": names[int(b)],
            "axis": AXIS_NAMES[int(axis)],
            "axis_in_body_frame": _list(ragdoll.axes[int(b), int(axis)]),
            "qpos_index": int(ragdoll.qpos_adr[h]),
            "qvel_index": dof,
            "lower": lower,
            "upper": upper,
            "kp": kp,
            "kd": kd,
            "force_limit": float(ragdoll.force_limit[h]),
            "armature": armature,
            "joint_damping": float(model.dof_damping[dof]),
            "explicit_dt_bound": explicit_dt_bound(armature, kp, kd),
        })  # fmt: skip
    bodies = []
    for k, name in enumerate(names):
        c, body = ragdoll.colliders[k], int(ragdoll.body_ids[k])
        geom = int(np.flatnonzero(model.geom_bodyid == body)[0])
        bodies.append({
            "name": name,
            "parent": None if topo.parent[k] < 0 else names[int(topo.parent[k])],
            "part": topo.part[k],
            "pos_in_parent": _list(ragdoll.rest_pos[k]),
            "quat_in_parent": _list(ragdoll.rest_rot[k]),
            "mass": float(ragdoll.body_masses[k]),
            "com_in_body": _list(model.body_ipos[body]),
            "inertia_diagonal": _list(model.body_inertia[body]),
            "inertia_quat_in_body": _list(model.body_iquat[body]),
            "collider": {"kind": c.kind, "pos": _list(c.pos), "quat": _list(c.quat), "size": _list(c.size), "friction": float(model.geom_friction[geom, 0])},
            "hinges": [ragdoll.hinge_names[h] for h in range(ragdoll.num_dof) if int(ragdoll.hinge_body[h]) == k],
            "axes": [_list(a) for a in ragdoll.axes[k]],
            "rig_joints": [character.rig.joint_names[j] for j in topo.chain[k]],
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
            "frames": "see observation.frames",
            **ENGINE_AXES,
            "angular": ANGULAR,
        },
        "timing": {"physics_dt": physics_dt, "substeps": env.substeps, "control_dt": control_dt},
        "physics": dict(PHYSICS) | {"floor_friction": float(model.geom_friction[floor_geom(ragdoll), 0])},
        "episode": episode_rules(ragdoll, env, control_dt, names[head_body(ragdoll)]),
        "step_order": list(STEP_ORDER),
        "observation": {
            "size": character.observation_size,
            "layout": [dict(row) for row in character.observation_layout],
            "normalisation": f"inside the graph: clip((obs - mean) / std, -{ppo.observation_clip}, {ppo.observation_clip})"
            if ppo.normalize_observations
            else "none",
            "character_frame": "origin at the character's centre of mass, axes rotated by its heading (yaw) only",
            "frames": {f: FRAMES[f] for f in dict.fromkeys(row["frame"] for row in character.observation_layout)},
            "quantities": QUANTITIES | {"desired_velocity": controller.desired_velocity, "controller_flags": controller.flags},
            "definitions": {k: DEFINITIONS[k] for k in _term_names(character.observation_layout)},
        },
        "action": {
            "size": ragdoll.num_dof,
            "range": [-1.0, 1.0],
            "smoothing": {"beta": env.action_smoothing, "formula": "y = beta * clip(action, -1, 1) + (1 - beta) * y_previous"},
            "initial_action": MOTORS[env.motor].initial_formula,
            "motor": env.motor,
            "residual_scale": env.residual_scale,
            "targets": MOTORS[env.motor].formula,
            "servo": SERVO_LAWS[env.velocity_feedforward],
            "velocity_feedforward": env.velocity_feedforward,
            "layout": actions,
        },
        "ragdoll": {
            "bodies": bodies,
            "total_mass": ragdoll.total_mass,
            "joint_order": "each body's hinges rotate about swing1, then swing2, then twist (R = R_s1 R_s2 R_t), in its rest frame",
            "collider_sizes": dict(COLLIDER_SIZES),
            "self_collision": bool(ragdoll.config.self_collision),
            "excluded_pairs": excluded_pairs(model),
            "mjcf": ragdoll.xml,
        },
        "reference": {
            "dt": control_dt,
            "grounded": env.ground_reference,
            "encoding": "qpos [num_frames][nq], qvel [num_frames][nv] (MuJoCo's conventions: free root position,"
            " (w, x, y, z) quaternion, hinge angles; root linear velocity in world, angular in the root frame),"
            " float32 values as decimals: cast to float32 for the exact values",
            "clips": reference_clips(library, [m.name for m in character.motions]),
            "playback": dict(PLAYBACK_RULES),
            "from_animation": dict(FROM_ANIMATION),
            "controller": {
                "name": controller.name,
                "summary": controller.summary,
                "state_machine": character.state_machine,
                "inputs": controller.inputs(character.state_machine),
                "desired_velocity": controller.desired_velocity,
                "flags": controller.flags,
                "leash": env.reference_leash if controller.leashed else 0.0,
                "leash_rule": "after each physics step, when the reference root's world (x, y) is farther than leash (m)"
                " from the simulated root's, the whole reference character moves along the floor, rigidly, onto that"
                " circle (toward the simulated root) and plays on from there; 0: never moved",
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


def explicit_dt_bound(armature: float, kp: float, kd: float) -> float:
    """A step (s) below which the PD law applied as explicit torques is stable on this hinge:
    2 m / kd (the damper) and 2 sqrt(m / kp) (the spring), with m the armature. The joint's
    inertia is at least its armature, so the bound is conservative."""
    bounds = [2.0 * armature / kd if kd > 0 else np.inf, 2.0 * np.sqrt(armature / kp) if kp > 0 else np.inf]
    return float(min(bounds))


def floor_geom(ragdoll: Ragdoll) -> int:
    """The floor plane's geom id (the world body's plane)."""
    model = ragdoll.model
    return int(np.flatnonzero((model.geom_bodyid == 0) & (model.geom_type == mujoco.mjtGeom.mjGEOM_PLANE))[0])


def head_body(ragdoll: Ragdoll) -> int:
    """The body whose distance from the reference's ends episodes (`features.make_body_tables`)."""
    return int(make_body_tables(ragdoll).head)


def excluded_pairs(model) -> list[list[str]]:
    """The body pairs whose colliders never touch (MuJoCo's <exclude>), by name."""
    return [
        [model.body(int(sig) >> 16).name, model.body(int(sig) & 0xFFFF).name] for sig in np.asarray(model.exclude_signature)
    ]


def _term_names(layout) -> list[str]:
    """The term each layout row is (its quantity for a per-body row), each once, in order."""
    names = [row.get("quantity", row["name"]) for row in layout]
    missing = sorted(set(names) - set(DEFINITIONS))
    if missing:
        raise KeyError(f"observation terms without a sidecar definition: {missing}")
    return list(dict.fromkeys(names))
