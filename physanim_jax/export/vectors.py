"""Test vectors beside an exported policy: the first control steps of one episode as the trainer
computes them, every intermediate an engine port produces, so a port checks itself without Python
(`physanim export RUN --vectors vectors.json`; `examples/engine_runtime/runtime.py --check`).

Each step holds the observation split by its layout rows, the ONNX model's action, the smoothed
action, the PD targets and the servos' ctrl, the reference pose the step moved to, and the
simulated qpos/qvel before and after; `tolerance` grows with time, as two correct ports drift
apart on a chaotic, falling ragdoll.
"""

from __future__ import annotations

from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from physanim_jax.env.drecon import DReConEnv
from physanim_jax.export.sidecar import float32_decimals
from physanim_jax.kinematic.clips import PlaybackState
from physanim_jax.train.networks import make_policy
from physanim_jax.train.policy import LoadedPolicy
from physanim_jax.train.unroll import unroll

VECTORS_VERSION = 1
SCHEMA = Path(__file__).with_name("vectors.schema.json")
"""The test vectors' JSON Schema (draft 2020-12)."""
MAX_STEPS = 3600
"""At most this many steps (two minutes at 30 Hz; each is about 5 KB of JSON)."""

TOLERANCE_AT_START = {"qpos": 1e-5, "qvel": 1e-3, "observation": 1e-3, "action": 1e-4, "ctrl": 1e-4}
"""Max |difference| at the first step, per quantity (radians and metres for qpos and ctrl, their
rates for qvel). The Python runtime, a port in float64 observations and float32 state, stays
within 2.6e-6 in qpos over 4 s on the suite's policies."""
TOLERANCE_GROWTH_PER_SECOND = 10.0
"""Each tolerance grows by this factor per second of simulated time."""


def check_steps(steps) -> None:
    """Refuse a step count outside [1, MAX_STEPS] with one line."""
    if isinstance(steps, bool) or not isinstance(steps, int) or not 1 <= steps <= MAX_STEPS:
        raise ValueError(f"test vectors: steps must be an integer in [1, {MAX_STEPS}], got {steps!r}")


def record_steps(policy: LoadedPolicy, env, clip: int, start_frame: int, steps: int) -> dict[str, np.ndarray]:
    """Per step [steps], and the start ("first"): what `play` computes, the deterministic policy
    in `env` (the policy's) from `clip`'s `start_frame` with no pushes and the controller's own
    input (from key 0)."""
    act = make_policy(policy.networks, policy.params, policy.normalizer, deterministic=True)
    zero_push = jnp.zeros(3, jnp.float32)

    def record(totals, s):
        # The reference pose the step moved to, and the servo's inputs the step computed from it.
        ref_qpos, ref_qvel = env.controller.pose(s.next.reference)
        y, targets, ctrl = env.servo_controls(s.state.action, s.action, ref_qpos, ref_qvel)
        return totals, {
            "observation": s.state.obs, "action": s.action, "smoothed_action": y, "targets": targets, "ctrl": ctrl,
            "reference_qpos": ref_qpos, "reference_qvel": ref_qvel,
            "qpos": env.physics.qpos(s.next.physics), "qvel": env.physics.qvel(s.next.physics),
        }

    @jax.jit
    def run(key):
        start = PlaybackState(clip=jnp.int32(clip), frame=jnp.int32(start_frame), offset=jnp.zeros(3, jnp.float32))
        state = env.reset_from(start, key)
        first = {"qpos": env.physics.qpos(state.physics), "qvel": env.physics.qvel(state.physics), "initial_action": state.action}
        step = lambda state, action, _: env.step(state, action, zero_push)
        return first, unroll(step, lambda obs, _: (act(obs, None), None), state, length=steps, record=record)[2]

    first, rest = jax.device_get(run(jax.random.key(0)))
    return {"first": first, **rest}


def make_vectors(policy: LoadedPolicy, env: DReConEnv | None = None, clip: int = 0, start_frame: int = 0, steps: int = 60, model_sha256: str | None = None) -> dict:
    """The test vectors as a JSON-able dict (see the module doc)."""
    check_steps(steps)
    if not 0 <= clip < len(policy.motions):
        raise ValueError(f"clip {clip} does not exist: there are {len(policy.motions)} clips")
    env = policy.make_env() if env is None else env
    frames = int(env.library.num_frames[clip])
    if not 0 <= start_frame < frames - 1:
        raise ValueError(f"start frame {start_frame} is outside clip {clip}'s starts 0..{frames - 2}")
    if not bool(env.library.cyclic[clip]):  # up to the clip's end
        steps = min(steps, frames - 1 - start_frame)
    r = record_steps(policy, env, clip, start_frame, steps)
    layout = policy.character.observation_layout
    dt = env.control_dt

    def observation(obs):
        return {row["name"]: float32_decimals(obs[row["start"] : row["start"] + row["size"]]) for row in layout}

    rows = []
    for t in range(steps):
        growth = TOLERANCE_GROWTH_PER_SECOND ** (t * dt)
        rows.append({
            "step": t,
            "observation": observation(r["observation"][t]),
            "action": float32_decimals(r["action"][t]),
            "smoothed_action": float32_decimals(r["smoothed_action"][t]),
            "targets": float32_decimals(r["targets"][t]),
            "ctrl": float32_decimals(r["ctrl"][t]),
            "reference_qpos": float32_decimals(r["reference_qpos"][t]),
            "reference_qvel": float32_decimals(r["reference_qvel"][t]),
            "qpos_before": float32_decimals(r["first"]["qpos"] if t == 0 else r["qpos"][t - 1]),
            "qvel_before": float32_decimals(r["first"]["qvel"] if t == 0 else r["qvel"][t - 1]),
            "qpos_after": float32_decimals(r["qpos"][t]),
            "qvel_after": float32_decimals(r["qvel"][t]),
            "tolerance": {k: v * growth for k, v in TOLERANCE_AT_START.items()},
        })  # fmt: skip
    return {
        "format": "physanim-jax test vectors",
        "version": VECTORS_VERSION,
        "model_sha256": model_sha256,
        "controller": policy.config.env.kinematic,
        "clip": policy.motions[clip].name,
        "clip_index": clip,
        "start_frame": start_frame,
        "steps": steps,
        "control_dt": dt,
        "initial_action": float32_decimals(r["first"]["initial_action"]),
        "tolerance_rule": f"max |port - vector| per quantity at step t within tolerance, which is {TOLERANCE_AT_START} at step 0,"
        f" times {TOLERANCE_GROWTH_PER_SECOND:g} per second of simulated time; observation rows compared per value",
        "what": "per step, in the sidecar's step_order: observation (by layout row, before acting), action (the ONNX"
        " model's action output), smoothed_action, targets (action.targets), ctrl (targets plus the servo's feedforward),"
        " reference_qpos/qvel (the reference pose the step moved to), qpos/qvel before and after the physics",
        "rows": rows,
    }
