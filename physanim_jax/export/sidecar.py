"""The JSON sidecar written beside an exported policy: everything an engine integration needs to
rebuild the character and feed the policy, generated from the same tables the env uses (the
observation layout is the env's own `observation_layout`, never re-described by hand).

Its structure is `SCHEMA` (a JSON Schema file in the package, `sidecar.schema.json`); it names
the ONNX file and its SHA-256, and the ONNX file's metadata (`onnx_metadata`) names the sidecar
version and sizes back, so an engine can check that the pair belongs together."""

from __future__ import annotations

import json
from pathlib import Path

from physanim_jax.character import Character
from physanim_jax.env.config import EnvConfig
from physanim_jax.env.motors import MOTORS
from physanim_jax.export.onnx_policy import GRAPH_IO
from physanim_jax.ragdoll.builder import Ragdoll
from physanim_jax.ragdoll.dof import AXIS_NAMES
from physanim_jax.train.config import PPOConfig

SIDECAR_VERSION = 2
"""2: the model's SHA-256 and a JSON Schema; the MJCF's timestep is the trained one."""
SCHEMA = Path(__file__).with_name("sidecar.schema.json")
"""The sidecar's JSON Schema (draft 2020-12)."""

SERVO_FORMULAS = {
    False: "torque = clip(kp * (target - q) - kd * qdot, -force_limit, force_limit) (MuJoCo's position actuator)",
    True: "torque = clip(kp * (target - q) + kd * (qdot_reference - qdot), -force_limit, force_limit)"
    " (MuJoCo's position actuator with ctrl = target + kd / kp * qdot_reference)",
}


def _list(a) -> list:
    return [float(x) for x in a]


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
            "quaternion": "w, x, y, z",
            "frames": "see observation.layout[].frame",
        },
        "timing": {"physics_dt": physics_dt, "substeps": env.substeps, "control_dt": physics_dt * env.substeps},
        "observation": {
            "size": character.observation_size,
            "layout": [dict(row) for row in character.observation_layout],
            "normalisation": f"inside the graph: clip((obs - mean) / std, -{ppo.observation_clip}, {ppo.observation_clip})"
            if ppo.normalize_observations
            else "none",
            "character_frame": "origin at the character's centre of mass, axes rotated by its heading (yaw) only",
        },
        "action": {
            "size": ragdoll.num_dof,
            "range": [-1.0, 1.0],
            "smoothing": {"beta": env.action_smoothing, "formula": "y = beta * action + (1 - beta) * y_previous"},
            "motor": env.motor,
            "residual_scale": env.residual_scale,
            "targets": MOTORS[env.motor].formula,
            "servo": SERVO_FORMULAS[env.velocity_feedforward],
            "layout": actions,
        },
        "ragdoll": {
            "bodies": bodies,
            "total_mass": ragdoll.total_mass,
            "joint_order": "each body's hinges rotate about swing1, then swing2, then twist (R = R_s1 R_s2 R_t), in its rest frame",
            "mjcf": ragdoll.xml,
        },
        "rig": {
            "name": character.rig.name,
            "joints": list(character.rig.joint_names),
            "source_format": character.rig.source_format,
        },
    }
