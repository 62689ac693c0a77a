"""Policy evaluation, no auto-reset.

`make_evaluator`: any env, every environment plays one episode from a fresh random reset (the
learning test and the learning-curve benchmark compare policies on the same starts).

`make_tracking_evaluator`: a DReCon env's tracking figures, as `physanim evaluate` prints them and the
training loop logs them at each checkpoint: the policy from evenly spaced start frames of every
clip, for a horizon, optionally pushed (at each of a list of forces); per clip, survival and the
tracking errors averaged over the frames each episode survives, and per push force the pushed
survival and recovery time.

Neither applies training's perturbations (`EnvConfig.perturbation`): every step passes its own
push (zero when unpushed), which replaces them, so the nominal ragdoll is simulated and the
figures stay comparable between runs trained with and without perturbations.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from physanim_jax.checks import MAX_STARTS, SECONDS, Range, check_fields
from physanim_jax.env.features import features
from physanim_jax.env.wrappers import Batched
from physanim_jax.geometry import planar
from physanim_jax.kinematic.clips import ClipLibrary, PlaybackState
from physanim_jax.kinematic.joystick import JoystickScript, command_changed
from physanim_jax.train.unroll import unroll


def make_evaluator(env, num_envs: int, max_steps: int) -> Callable:
    """`evaluate(act, key) -> metrics`: `act(obs [B, N_obs], key) -> actions [B, N_act]` runs
    `num_envs` first episodes (at most `max_steps` control steps each); metrics are means over
    environments: episode/return, episode/length, reward/per_step (return / length), and the
    fraction of episodes that ended in a failure (termination/rate). Jit-compiled per `act`."""
    batched = Batched(env)

    def evaluate(act, key):
        k_reset, k_act = jax.random.split(key)
        zeros = jnp.zeros(num_envs, jnp.float32)

        def record(totals, s):
            ret, length, alive, failed = totals
            ret = ret + alive * s.next.reward
            length = length + alive
            failed = failed + alive * failure(s.next)
            return (ret, length, alive * (1.0 - s.next.done), failed), None

        totals = (zeros, zeros, jnp.ones(num_envs, jnp.float32), zeros)
        policy = lambda obs, k: (act(obs, k), None)
        step = lambda state, action, _: batched.step(state, action)
        state = batched.reset(k_reset, num_envs)
        _, (ret, length, _, failed), _ = unroll(step, policy, state, (jax.random.split(k_act, max_steps), None), record=record, totals=totals)
        return {
            "episode/return": jnp.mean(ret),
            "episode/length": jnp.mean(length),
            "reward/per_step": jnp.mean(ret / jnp.maximum(length, 1.0)),
            "termination/rate": jnp.mean(failed),
        }

    return jax.jit(evaluate, static_argnums=0)


def failure(state) -> jax.Array:
    """1.0 where a step ended its episode by a failure (not a truncation), else 0.0."""
    return state.terminated


def zero_action(action_size: int) -> Callable:
    """The policy that always outputs 0 (the motors' rest behaviour: mid-range targets for
    "absolute", the reference pose for "residual")."""
    return lambda obs, key: jnp.zeros(obs.shape[:-1] + (action_size,), jnp.float32)


# ---------------------------------------------------------------------------------------------
# Tracking evaluation
# ---------------------------------------------------------------------------------------------


EVAL_RANGES = {
    # Each start is one environment of the evaluation's batch; each second of horizon 30 control steps of it.
    "starts": Range(1, MAX_STARTS, integer=True),
    **dict.fromkeys(("horizon_seconds", "push_every_seconds", "push_seconds"), SECONDS),
}
"""The numbers each `EvalConfig` field takes (`checks.check_fields`)."""


@dataclasses.dataclass(frozen=True)
class EvalConfig:
    """Which episodes a tracking evaluation plays."""

    starts: int = 16
    """Start frames per clip, evenly spaced from the clip's first frame."""
    horizon_seconds: float = 10.0
    """Episode length; a clip that ends sooner ends its episode as a success."""
    push_newtons: tuple[float, ...] = ()
    """Also play every start with horizontal torso pushes of each of these forces (N; a single
    number is one force; empty or 0: no pushed episodes). Every force pushes in the same
    directions at the same times, so the figures compare forces, not draws."""
    push_every_seconds: float = 2.0
    """A push starts this often (the first after one period)..."""
    push_seconds: float = 0.2
    """...and lasts this long, in a random horizontal direction."""

    def __post_init__(self):
        pushes = self.push_newtons
        pushes = (pushes,) if isinstance(pushes, (int, float)) else tuple(pushes)
        try:
            pushes = tuple(float(f) for f in pushes)
        except (TypeError, ValueError):
            raise ValueError(f"push forces must be numbers (newtons), got {self.push_newtons!r}") from None
        if pushes == (0.0,):
            pushes = ()
        bad = [f for f in pushes if not (math.isfinite(f) and f > 0)]
        if bad:
            raise ValueError(f"push forces must be finite and above 0 newtons (a lone 0: no pushes), got {bad[0]!r}")
        if len(set(pushes)) != len(pushes):
            raise ValueError(f"push forces must differ from each other, got {list(pushes)}")
        object.__setattr__(self, "push_newtons", pushes)
        check_fields(self, "evaluation", EVAL_RANGES)


def parse_pushes(text: str) -> tuple[float, ...]:
    """`--push`'s value: one force or a comma-separated list of forces in newtons ("100",
    "50,100,200,300"); "0" is no pushes. Raises ValueError naming the bad item."""
    items = [t.strip() for t in str(text).split(",")]
    try:
        forces = tuple(float(t) for t in items)
    except ValueError:
        raise ValueError(f"--push takes newtons, one number or a comma-separated list such as 50,100,200; got {text!r}") from None
    return EvalConfig(push_newtons=forces).push_newtons


def start_states(library: ClipLibrary, starts: int) -> PlaybackState:
    """[C * starts] playback states: per clip, `starts` frames evenly spaced over the frames a
    reset may start on, the first being the clip's own start (repeats when a clip is shorter)."""
    clips, frames = [], []
    for c, n in enumerate(np.asarray(library.num_frames)):
        last = int(n) - 2  # as `playback_reset`: one before the end
        clips += [c] * starts
        frames += [int(math.floor(i * (last + 1) / starts)) for i in range(starts)]
    e = len(clips)
    return PlaybackState(clip=jnp.asarray(clips, jnp.int32), frame=jnp.asarray(frames, jnp.int32), offset=jnp.zeros((e, 3), jnp.float32))


def tracking_errors(env, state) -> dict:
    """Per-frame errors of one env state (unbatched), world frame: mean body-origin distance (m),
    mean absolute hinge-angle difference (rad), horizontal root distance (m), absolute heading
    difference (rad), the simulated head's offset from the reference's [3] (m); for a controller
    with inputs also the horizontal COM velocities [2] of both characters, the controller's
    desired velocity [2] (m/s, world) and the reference's heading (rad), which `summarise`
    compares."""
    sim = features(env.tables, env.physics.kinematics(state.physics))
    q_ref, v_ref = env.controller.pose(state.reference)
    ref = env.reference_features(state.reference, (q_ref, v_ref))
    q_sim = env.physics.qpos(state.physics)
    out = {
        "position": jnp.mean(jnp.linalg.norm(sim.body_pos - ref.body_pos, axis=-1)),
        "joint": jnp.mean(jnp.abs(q_sim[env.qpos_adr] - q_ref[env.qpos_adr])),
        "root": jnp.linalg.norm(sim.body_pos[0, :2] - ref.body_pos[0, :2]),
        "facing": jnp.abs(planar.wrap(sim.heading - ref.heading)),
        "head_offset": sim.body_pos[env.tables.head] - ref.body_pos[env.tables.head],
    }
    if env.controller.inputs:
        out |= {
            "sim_velocity": sim.com_vel[:2],
            "ref_velocity": ref.com_vel[:2],
            "desired_velocity": env.controller.desired_velocity(state.reference),
            "ref_heading": ref.heading,
        }
    return out


def push_timing(dt: float, config: EvalConfig) -> tuple[int, int]:
    """(period, length) of the push schedule in control steps: push k (k >= 1) acts during
    steps k * period .. k * period + length - 1."""
    return max(int(round(config.push_every_seconds / dt)), 1), max(int(round(config.push_seconds / dt)), 1)


def push_forces(key: jax.Array, num_envs: int, steps: int, dt: float, config: EvalConfig, newtons: float | None = None) -> jax.Array:
    """[steps, num_envs, 3] the push schedule: `newtons` (default: the first of
    `push_newtons`) in a random horizontal direction (one per push and env, drawn from `key`
    alone, so every force pushes the same way) for `push_seconds` every `push_every_seconds`
    (`push_timing`), zero in between."""
    newtons = (config.push_newtons[0] if config.push_newtons else 0.0) if newtons is None else newtons
    period, length = push_timing(dt, config)
    t = np.arange(steps)
    on = ((t % period) < length) & (t >= period)
    angle = jax.random.uniform(key, (steps // period + 1, num_envs), maxval=2.0 * jnp.pi)[t // period]
    force = newtons * jnp.stack([jnp.cos(angle), jnp.sin(angle), jnp.zeros_like(angle)], axis=-1)
    return force * jnp.asarray(on, jnp.float32)[:, None, None]


RECOVERY_MARGIN_CM = 2.0
"""A pushed episode has recovered once its position error is back under its unpushed mean (the
same start, not pushed) plus this."""


def push_recovery(position: np.ndarray, alive: np.ndarray, failed: np.ndarray, baseline: np.ndarray, timing: tuple[int, int], dt: float) -> dict:
    """Recovery from each push of pushed episodes (host side): `position` [T, E] error (m),
    `alive`, `failed` [T, E] as `make_tracking_rollout` returns them, `baseline` [E] each
    episode's unpushed mean error (m), `timing` (`push_timing`). A push counts when its episode
    is alive as it starts; it recovers at the first frame from its last pushed step on whose
    error is under baseline + `RECOVERY_MARGIN_CM`, before the next push starts. It never
    recovers when the episode falls first or stays above that until the next push; a push whose
    window the horizon or the clip's end cuts short before it recovers is not counted. Returns
    {"recovery_seconds": mean over pushes that recover (None if none), "never_recovered": share
    of counted pushes (None if none), "counted": pushes counted}."""
    period, length = timing
    steps = position.shape[0]
    threshold = baseline + RECOVERY_MARGIN_CM / 100.0
    times, never = [], 0
    for start in range(period, steps, period):
        end = min(start + length - 1, steps - 1)  # the frame after the push's last step
        stop = min(start + period, steps)  # the next push's first step (exclusive)
        pushed = alive[start - 1] > 0
        ok = (alive[end:stop] > 0) & (position[end:stop] < threshold)
        recovered = ok.any(0)
        fell = failed[start:stop].sum(0) > 0
        full = stop == start + period
        times += list(np.argmax(ok, axis=0)[pushed & recovered] * dt)
        never += int(np.sum(pushed & ~recovered & (fell | (full & (alive[stop - 1] > 0)))))
    counted = len(times) + never
    return {
        "recovery_seconds": float(np.mean(times)) if times else None,
        "never_recovered": never / counted if counted else None,
        "counted": counted,
    }


def make_tracking_rollout(env, starts: PlaybackState, steps: int, step: Callable | None = None, inputs: np.ndarray | None = None) -> Callable:
    """`rollout(act, params, key, pushes [steps, E, 3] or None) -> per-frame dict [steps, E]` of
    `tracking_errors` plus "alive" (the frame was reached and the episode has not failed) and
    "failed" (this step ended the episode in a failure). `act(params, obs [E, N_obs]) -> actions`
    is static (compiled once per function), `params` any pytree it reads. `step(state, action,
    push, inputs)` defaults to `env.step`; `inputs` [steps, I]: the controller's input at each
    step, the same for every episode (a joystick script); None: its random input."""
    step = env.step if step is None else step
    reset = jax.vmap(env.reset_from)
    errors = jax.vmap(lambda s: tracking_errors(env, s))
    num = starts.clip.shape[0]

    def rollout(act, params, key, pushes):
        state = reset(starts, jax.random.split(key, num))
        no_push = jnp.zeros((steps, num, 3), jnp.float32)

        def record(running, s):
            failed = running * failure(s.next)
            frame = errors(s.next) | {"alive": running * (1.0 - failed), "failed": failed}
            return running * (1.0 - s.next.done), frame

        policy = lambda obs, _: (act(params, obs), None)
        batched_step = lambda state, action, x: jax.vmap(step, in_axes=(0, 0, 0, None))(state, action, *x)
        xs = (None, (no_push if pushes is None else pushes, commands))
        return unroll(batched_step, policy, state, xs, record=record, totals=jnp.ones(num, jnp.float32))[2]

    commands = None if inputs is None else jnp.asarray(inputs, jnp.float32)
    if commands is not None and commands.shape != (steps, len(env.controller.inputs)):
        raise ValueError(f"joystick inputs must be [{steps} steps, {len(env.controller.inputs)} inputs], got {tuple(commands.shape)}")

    return jax.jit(rollout, static_argnums=0)


def summarise(
    frames: dict, clip_of: np.ndarray, names: Sequence[str], dt: float, pushed: dict | None = None, timing: tuple[int, int] | None = None
) -> dict:
    """Per clip figures from per-frame arrays [steps, E] (host side, NumPy); see
    `make_tracking_evaluator`. pushed: {newtons: the same starts' frames pushed}, in the order
    reported; timing: their `push_timing` (for the recovery times)."""
    frames = {k: np.asarray(v, np.float64) for k, v in frames.items()}
    pushed = {f: {k: np.asarray(v, np.float64) for k, v in p.items()} for f, p in (pushed or {}).items()}
    alive = frames["alive"]
    out = {}
    for c, name in enumerate(names):
        cols = clip_of == c
        a = alive[:, cols]
        lived = np.maximum(a.sum(0), 1.0)

        def per_episode(key, scale):
            return scale * (frames[key][:, cols] * a).sum(0) / lived

        pooled = frames["position"][:, cols][a > 0] * 100.0
        root = frames["root"][:, cols]
        survived = 1.0 - frames["failed"][:, cols].sum(0)
        row = {
            "starts": int(cols.sum()),
            "survival": float(survived.mean()),
            "seconds_survived": {"mean": float(a.sum(0).mean() * dt), "min": float(a.sum(0).min() * dt)},
            "position_error_cm": {
                "mean": float(per_episode("position", 100.0).mean()),
                "p95": float(np.percentile(pooled, 95)) if pooled.size else math.nan,
            },
            "joint_error_deg": {"mean": float(per_episode("joint", 180.0 / math.pi).mean())},
            "facing_error_deg": {"mean": float(per_episode("facing", 180.0 / math.pi).mean())},
            "root_drift_cm": {
                "mean": float(per_episode("root", 100.0).mean()),
                "max": float(100.0 * (root * a).max()) if a.any() else math.nan,
            },
            "push_survival": None,
            "pushes": None,
            "command": None,
            "failures": failure_context({k: v[:, cols] for k, v in frames.items() if k in FAILURE_KEYS}, dt),
        }
        if pushed:
            baseline = per_episode("position", 1.0)
            row["pushes"] = []
            for newtons, p in pushed.items():
                recovery = push_recovery(p["position"][:, cols], p["alive"][:, cols], p["failed"][:, cols], baseline, timing, dt)
                row["pushes"].append({"newtons": float(newtons), "survival": float(1.0 - p["failed"][:, cols].sum(0).mean())} | recovery)
            row["push_survival"] = row["pushes"][0]["survival"]
        if "desired_velocity" in frames:
            row["command"] = command_errors({k: frames[k][:, cols] for k in COMMAND_KEYS}, a, round(COMMAND_WINDOW_SECONDS / dt))
        out[name] = row
    return out


FAILURE_WINDOW_SECONDS = 1.0
"""How far back from a failure `failure_context` looks for a command change and the reference's turning."""
FAILURE_KEYS = ("alive", "failed", "head_offset", "desired_velocity", "ref_heading")


def failure_context(frames: dict, dt: float) -> dict:
    """Where the unpushed episodes of `frames` ([T, E] arrays as `make_tracking_rollout` returns
    them) failed (host side): {"failed": episodes, "head_drop_cm", "head_beside_cm": means at
    the failing frame of how far the simulated head was below and, horizontally, beside the
    reference's (a fall against an upright character off the reference's path)}; for a
    controller with inputs also "after_command_change" (share of failures within
    `FAILURE_WINDOW_SECONDS` after a command change, `joystick.command_changed`) beside
    "after_command_change_frames" (the share of all surviving frames that are: the base rate),
    and "reference_turn_deg_s" (the reference's mean |yaw rate| over that window before each
    failure) beside "reference_turn_deg_s_frames" (over all surviving frames). Means are None
    without failures."""
    failed, alive = frames["failed"] > 0, frames["alive"] > 0
    episodes = np.flatnonzero(failed.any(0))
    at = failed[:, episodes].argmax(0)
    offset = frames["head_offset"][at, episodes]
    mean = lambda x: float(np.mean(x)) if len(x) else None
    out = {"failed": int(len(episodes)), "head_drop_cm": mean(-100.0 * offset[:, 2]), "head_beside_cm": mean(100.0 * np.linalg.norm(offset[:, :2], axis=-1))}
    if "desired_velocity" not in frames:
        return out
    window = max(int(round(FAILURE_WINDOW_SECONDS / dt)), 1)
    desired = frames["desired_velocity"]
    change = np.zeros(alive.shape, bool)
    change[1:] = np.asarray(command_changed(desired[:-1], desired[1:]))
    counts = np.cumsum(change, axis=0)
    earlier = np.zeros_like(counts)
    earlier[window:] = counts[:-window]
    recent = counts > earlier
    turn = np.zeros(alive.shape)
    turn[1:] = np.degrees(np.abs(planar.wrap(np.diff(frames["ref_heading"], axis=0)))) / dt
    before = [turn[max(t - window + 1, 0) : t + 1, e].mean() for t, e in zip(at, episodes)]
    out |= {
        "after_command_change": mean(recent[at, episodes]),
        "after_command_change_frames": mean(recent[alive]),
        "reference_turn_deg_s": mean(before),
        "reference_turn_deg_s_frames": mean(turn[alive]),
    }
    return out


def format_failures(clips: dict) -> str:
    """One line on where the evaluation's unpushed episodes failed, pooled over clips
    (`failure_context`), or "" when none did."""
    rows = [r["failures"] for r in clips.values() if r.get("failures") and r["failures"]["failed"]]
    n = sum(r["failed"] for r in rows)
    if not n:
        return ""
    pooled = lambda key: sum(r["failed"] * r[key] for r in rows) / n
    line = f"{n} failure(s): at the failing frame the head was {pooled('head_drop_cm'):.0f} cm below and {pooled('head_beside_cm'):.0f} cm beside the reference's"
    if rows[0].get("after_command_change") is not None:
        frames = np.mean([r["after_command_change_frames"] for r in rows])
        turning = np.mean([r["reference_turn_deg_s_frames"] for r in rows])
        line += (
            f"; {100 * pooled('after_command_change'):.0f}% within {FAILURE_WINDOW_SECONDS:g} s of a command change"
            f" ({100 * frames:.0f}% of frames are); the reference turned {pooled('reference_turn_deg_s'):.0f} deg/s"
            f" in the {FAILURE_WINDOW_SECONDS:g} s before (all frames: {turning:.0f})"
        )
    return line


COMMAND_KEYS = ("sim_velocity", "ref_velocity", "desired_velocity")
COMMAND_WINDOW_SECONDS = 1.0
"""Velocities are compared averaged over the last second (about one gait cycle), so the sway
within a stride is not counted as an error."""
MIN_COMMAND_SPEED = 0.1
"""Frames whose desired speed (m/s) is below this have no direction to compare."""


def _trailing_mean(x: np.ndarray, window: int) -> np.ndarray:
    """[T, E, 2] means over the last `window` frames (NaN before a full window)."""
    c = np.cumsum(x, axis=0)
    out = np.full_like(x, np.nan)
    out[window - 1 :] = c[window - 1 :] - np.concatenate([np.zeros_like(c[:1]), c[:-window]])
    return out / window


def command_errors(frames: dict, alive: np.ndarray, window: int) -> dict:
    """How well both characters follow the controller's desired velocity (host side):
    {"velocity_error_m_s": {"simulated", "reference"}, "heading_error_deg": {"simulated",
    "reference"}}: |v - v_desired| and the angle between their directions, v the horizontal COM
    velocity and v_desired the desired velocity, each averaged over the last `window` frames;
    means of episode means over the frames with a full window, the simulated character's while
    it survives (`alive`), the reference's all of them (its own error, as a controller)."""
    window = max(int(window), 1)
    desired = _trailing_mean(frames["desired_velocity"], window)
    full = np.isfinite(desired[..., 0])
    moving = full & (np.linalg.norm(np.nan_to_num(desired), axis=-1) >= MIN_COMMAND_SPEED)

    def episode_mean(values, mask):
        counts = mask.sum(0)
        sums = np.where(mask, np.nan_to_num(values), 0.0).sum(0)
        return float(np.mean(sums[counts > 0] / counts[counts > 0])) if (counts > 0).any() else math.nan

    out = {"velocity_error_m_s": {}, "heading_error_deg": {}}
    for who, key, mask in (("simulated", "sim_velocity", alive > 0), ("reference", "ref_velocity", np.ones_like(full))):
        v = _trailing_mean(frames[key], window)
        out["velocity_error_m_s"][who] = episode_mean(np.linalg.norm(v - desired, axis=-1), full & mask)
        turn = np.arctan2(v[..., 1], v[..., 0]) - np.arctan2(desired[..., 1], desired[..., 0])
        out["heading_error_deg"][who] = episode_mean(np.degrees(np.abs(planar.wrap(turn))), moving & mask)
    return out


def make_tracking_evaluator(env, config: EvalConfig = EvalConfig(), step: Callable | None = None, joystick: JoystickScript | None = None) -> Callable:
    """`evaluate(act, params, seed=0) -> {clip name: figures}` on `env` (a DReConEnv) for
    `act(params, obs [E, N_obs]) -> actions` (see `make_tracking_rollout`); built once, so a
    training run re-evaluates new parameters without recompiling. The figures: starts (episodes),
    survival (fraction that reach the horizon or the clip end without failing), seconds_survived
    {mean, min}, position_error_cm {mean, p95} (all ragdoll bodies, sim vs reference, world
    frame), joint_error_deg {mean} (hinge angles), root_drift_cm {mean, max} (horizontal),
    pushes (None without pushes, else per force of `push_newtons`, in order: newtons, survival
    of the same starts pushed, recovery_seconds, never_recovered and counted as `push_recovery`
    gives them), push_survival (the first force's survival; None without pushes), command
    (`command_errors`, for a controller with inputs; else None), failures (`failure_context`
    of the unpushed episodes). `joystick`: the controller's
    input in every episode (None: its random input, seeded by `seed`). Means are over episodes
    of each episode's mean over the frames it survives; p95 over all those frames.
    Deterministic given `seed` (it draws the push directions and seeds the controllers)."""
    dt = env.control_dt
    steps = max(int(round(config.horizon_seconds / dt)), 1)
    starts = start_states(env.library, config.starts)
    rollout = make_tracking_rollout(env, starts, steps, step, None if joystick is None else joystick.inputs(steps, dt))
    clip_of = np.asarray(starts.clip)

    def evaluate(act, params, seed: int = 0):
        key = jax.random.key(seed)
        frames = jax.device_get(rollout(act, params, key, None))
        pushed = {}
        for newtons in config.push_newtons:  # one compiled rollout: the forces are an argument
            pushes = push_forces(jax.random.fold_in(key, 1), clip_of.shape[0], steps, dt, config, newtons)
            pushed[newtons] = jax.device_get(rollout(act, params, key, pushes))
        return summarise(frames, clip_of, env.clip_names, dt, pushed, push_timing(dt, config))

    return evaluate


def policy_actor(networks) -> Callable:
    """`act(params, obs)` of a trained policy: deterministic, params = (network params, normaliser)."""
    from physanim_jax.train.networks import make_policy

    return lambda params, obs: make_policy(networks, params[0], params[1], deterministic=True)(obs, None)


def zero_actor(action_size: int) -> Callable:
    """`act(params, obs)` of the zero-action policy (params unused)."""
    return lambda params, obs: zero_action(action_size)(obs, None)


CLIP_COLUMNS = (
    ("survival", lambda r: f"{100 * r['survival']:.0f}%"),
    ("s survived (mean/min)", lambda r: f"{r['seconds_survived']['mean']:.1f}/{r['seconds_survived']['min']:.1f}"),
    ("pos err cm (mean/p95)", lambda r: f"{r['position_error_cm']['mean']:.1f}/{r['position_error_cm']['p95']:.1f}"),
    ("joint err deg", lambda r: f"{r['joint_error_deg']['mean']:.1f}"),
    ("facing err deg", lambda r: f"{r['facing_error_deg']['mean']:.1f}"),
    ("root drift cm (mean/max)", lambda r: f"{r['root_drift_cm']['mean']:.1f}/{r['root_drift_cm']['max']:.1f}"),
    ("push survival", lambda r: "-"),  # replaced by one column per force when there were pushes
    ("vel err m/s (sim/ref)", lambda r: "-" if r["command"] is None else "{simulated:.2f}/{reference:.2f}".format(**r["command"]["velocity_error_m_s"])),
    ("heading err deg (sim/ref)", lambda r: "-" if r["command"] is None else "{simulated:.0f}/{reference:.0f}".format(**r["command"]["heading_error_deg"])),
)


def _percent(x) -> str:
    return "-" if x is None else f"{100 * x:.0f}%"


def push_columns(clips: dict) -> list:
    """One table column per push force: survival / mean recovery seconds / share never recovered."""
    forces = [p["newtons"] for p in (next(iter(clips.values()), {}).get("pushes") or [])]

    def cell(i):
        def f(r):
            p = r["pushes"][i]
            recovery = "-" if p["recovery_seconds"] is None else f"{p['recovery_seconds']:.1f}"
            return f"{_percent(p['survival'])}/{recovery}/{_percent(p['never_recovered'])}"

        return f

    return [(f"push {n:g} N (surv/rec s/never)", cell(i)) for i, n in enumerate(forces)]


def format_table(clips: dict) -> str:
    """The per-clip figures of a tracking evaluation as a plain-text table, one row per clip;
    with pushes, a column per force (survival / mean recovery time / share that never recovered)."""
    pushes = push_columns(clips)
    columns = [c for c in CLIP_COLUMNS if not (pushes and c[0] == "push survival")]
    at = next(i for i, c in enumerate(CLIP_COLUMNS) if c[0] == "push survival")
    columns[at:at] = pushes
    header = ["clip", "starts", *(name for name, _ in columns)]
    rows = [[name, str(r["starts"]), *(f(r) for _, f in columns)] for name, r in clips.items()]
    widths = [max(len(row[i]) for row in [header, *rows]) for i in range(len(header))]
    return "\n".join("  ".join(cell.ljust(w) for cell, w in zip(row, widths)).rstrip() for row in [header, *rows])


def flat_metrics(clips: dict) -> dict:
    """Tracking figures as `eval/<figure>` training metrics: means over clips (the curve a run
    logs). eval/push_survival is the first push force's (the one force before lists existed); each
    force also gets eval/push_survival_<N>N, eval/push_recovery_s_<N>N (NaN when no push
    recovered) and eval/push_never_recovered_<N>N."""
    figures = {
        "eval/survival": lambda r: r["survival"],
        "eval/seconds_survived": lambda r: r["seconds_survived"]["mean"],
        "eval/position_error_cm": lambda r: r["position_error_cm"]["mean"],
        "eval/joint_error_deg": lambda r: r["joint_error_deg"]["mean"],
        "eval/facing_error_deg": lambda r: r["facing_error_deg"]["mean"],
        "eval/root_drift_cm": lambda r: r["root_drift_cm"]["mean"],
    }
    out = {k: float(np.mean([f(r) for r in clips.values()])) for k, f in figures.items()}
    pushed = [r["push_survival"] for r in clips.values() if r["push_survival"] is not None]
    if pushed:
        out["eval/push_survival"] = float(np.mean(pushed))
    forces = [r["pushes"] for r in clips.values() if r.get("pushes")]
    for i, first in enumerate(forces[0] if forces else []):
        n = f"{first['newtons']:g}N"
        values = lambda key: [np.nan if f[i][key] is None else f[i][key] for f in forces]
        out[f"eval/push_survival_{n}"] = float(np.mean(values("survival")))
        for key, name in (("recovery_seconds", "push_recovery_s"), ("never_recovered", "push_never_recovered")):
            v = values(key)
            out[f"eval/{name}_{n}"] = float(np.nanmean(v)) if np.isfinite(v).any() else math.nan
    commanded = [r["command"] for r in clips.values() if r["command"] is not None]
    if commanded:
        out["eval/velocity_error_m_s"] = float(np.nanmean([c["velocity_error_m_s"]["simulated"] for c in commanded]))
        out["eval/heading_error_deg"] = float(np.nanmean([c["heading_error_deg"]["simulated"] for c in commanded]))
    return out
