"""The DReCon environment: a simulated ragdoll tracking the reference character.

Four skeletons, each feeding the next: the reference character (a kinematic controller,
`EnvConfig.kinematic`) -> the reference ragdoll (its pose as ragdoll coordinates, with
kinematics but no physics: `features.ReferenceTable` for clip frames as they are, else the
pose's kinematics each step, in JAX: `ragdoll.kinematics`) -> the simulated ragdoll (the physics backend, driven by
the policy through the motor update) -> the target animation rig (`qpos_to_pose` of the
simulated qpos, through `ragdoll.mapping`; reachable from `EnvState.physics`).

`reset(key) -> EnvState` and `step(state, action) -> EnvState` are pure and unbatched, in the
shape of MuJoCo Playground's `MjxEnv`; batch with `jax.vmap`, auto-reset with
`wrappers.AutoReset`.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from physanim_jax.env import motors
from physanim_jax.env.base import State
from physanim_jax.env.config import EnvConfig
from physanim_jax.env.features import Features, features, make_body_tables, make_reference_table, reference_features
from physanim_jax.env.observations import OBSERVATIONS
from physanim_jax.env.perturbations import Perturbations, PerturbationState
from physanim_jax.env.physics import Kinematics, make_physics
from physanim_jax.env.rewards import REWARDS, head_distance
from physanim_jax.env.starts import StartSampler
from physanim_jax.env.termination import TERMINATIONS, any_flag
from physanim_jax.kinematic.clips import ClipLibrary, KinematicController, PlaybackState, make_clip_library
from physanim_jax.kinematic.controllers import make_controller, state_machine_of
from physanim_jax.kinematic.joystick import command_changed
from physanim_jax.ragdoll import kinematics
from physanim_jax.ragdoll.builder import Ragdoll
from physanim_jax.ragdoll.mapping import qpos_to_pose
from physanim_jax.rig.skeleton import Motion


class EnvState(State):
    """One environment's state: `base.State`'s fields, whose metrics are `reward/<term>`,
    `termination/<flag>` and `truncation/<flag>`, and physics: the backend's state (an
    `mjx.Data` for "mjx"); reference: the kinematic controller's state; action: the smoothed
    action y [N_act]; step: control steps since the reset; since_push: the slack clock,
    control steps since an external push acted, at most `DReConEnv.slack_steps` (the head may
    stray to `pushed_head_distance` until it is reached; a command change, with
    `EnvConfig.command_slack_seconds`, sets it back too); perturbation: training's
    pushes and model factors (`perturbations.PerturbationState`; None when `config.perturbation`
    is off)."""

    physics: Any
    reference: Any
    action: jax.Array
    step: jax.Array
    since_push: jax.Array
    perturbation: PerturbationState | None = None


def push_body(ragdoll: Ragdoll) -> int:
    """The body pushes act on: the heaviest torso body (root or spine)."""
    torso = [b for b, p in enumerate(ragdoll.topology.part) if p in ("root", "spine")]
    return max(torso, key=lambda b: ragdoll.body_masses[b])


class DReConEnv:
    """A DReCon tracking task for one ragdoll and its clips (host setup in `__init__`, once)."""

    def __init__(
        self,
        ragdoll: Ragdoll,
        motions: Sequence[Motion],
        config: EnvConfig = EnvConfig(),
        controller: Callable[[ClipLibrary], KinematicController] | None = None,
        state_machine: Mapping | None = None,
    ):
        """`controller(library)` overrides the kinematic controller `config.kinematic` names.
        `state_machine`: the machine's data as a run stored it (`Character.state_machine`);
        None reads `config.state_machine`'s file when the controller is a state machine."""
        self.ragdoll = ragdoll
        self.config = config
        self.model = ragdoll.model
        self.physics_dt = float(ragdoll.model.opt.timestep)
        """Seconds per physics step: the ragdoll's own (its MJCF says it)."""
        self.control_dt = self.physics_dt * config.substeps
        """Seconds per control (policy) step."""
        self.library = make_clip_library(ragdoll, motions, self.control_dt, ground=config.ground_reference)
        self.clip_names = tuple(m.name for m in motions)
        self.state_machine = state_machine_of(config) if state_machine is None else dict(state_machine)
        """The state machine's data (None unless `config.kinematic` is "state_machine")."""
        if controller is None:
            self.controller = make_controller(config.kinematic, self.library, ragdoll, self.clip_names, self.state_machine, config.matching)
        else:
            self.controller = controller(self.library)
        self.tables = make_body_tables(ragdoll, config.observed_bodies)
        # Only controllers that play clip frames as they are read the per-frame table.
        self.reference = None if self.controller.clip_frame is None else make_reference_table(self.model, self.tables, self.library)
        self.tree = None if self.reference is not None else kinematics.make_tree(self.model)
        """The ragdoll's kinematic tree, for the other controllers' reference poses."""
        self.physics = make_physics(config.physics, self.model, config.substeps, config.physics_threads)
        self.qpos_adr = jnp.asarray(ragdoll.qpos_adr, jnp.int32)
        self.push_body = int(ragdoll.body_ids[push_body(ragdoll)])
        self.perturbations = Perturbations(config.perturbation, ragdoll, self.control_dt) if config.perturbation.enabled else None
        """Training's pushes and model randomisation (None: off)."""
        self.push_slack_steps = int(round(config.push_slack_seconds / self.control_dt))
        """Control steps after a push during which `config.pushed_head_distance` ends episodes."""
        self.command_slack_steps = int(round(config.command_slack_seconds / self.control_dt)) if self.controller.inputs else 0
        """The same after a command change of a steered controller (`config.command_slack_seconds`)."""
        self.slack_steps = max(self.push_slack_steps, self.command_slack_steps)
        """The slack clock's end (`EnvState.since_push`): a push sets it to this less
        `push_slack_steps`, a command change to this less `command_slack_steps`, whichever
        leaves the longer slack; a fresh episode starts at it (no slack)."""
        self.leash = config.reference_leash if self.controller.translate is not None else 0.0
        """How far (m) the reference may be from the simulated root (`EnvConfig.reference_leash`;
        0: never moved)."""
        self.start_sampler = None
        """The failure-weighted start distribution (`starts.StartSampler`; None: off, or a steered
        controller without `FailureStartConfig.steered`, which starts as its reset says)."""
        starts = config.failure_starts
        if starts.enabled and (self.controller.clip_frame is not None or (starts.steered and self.controller.playing is not None)):
            self.start_sampler = StartSampler(self.library, starts)
        self._start_frame = self.controller.clip_frame or self.controller.playing
        self.feedforward_gain = jnp.asarray(ragdoll.kd / ragdoll.kp, jnp.float32)
        # The limits MuJoCo clamps ctrl to (the MJCF's six-digit values; actuators in hinge order),
        # so the targets' scaling and the engine's clamp use one set, the one the sidecar states.
        limits = np.asarray(ragdoll.model.actuator_ctrlrange, np.float32)
        self.lower, self.upper = jnp.asarray(limits[:, 0]), jnp.asarray(limits[:, 1])
        self._motor = motors.MOTORS[config.motor]
        observation = OBSERVATIONS[config.observation]
        self._observe = observation.observe
        self._reward = REWARDS[config.reward]
        self._terminate = TERMINATIONS[config.termination]
        observed = [ragdoll.body_names[int(b)] for b in self.tables.observed]
        self.observation_layout = observation.layout(observed, self.action_size)

    @property
    def reset_share(self) -> float:
        """`AutoReset`'s share of a batch reset at those rows' cost alone: 1 (every row) when the
        reset reads the reference table, cheaper than gathering the rows that ended; 1/8 when it
        computes the reference pose's kinematics (the README's benchmarks give both figures)."""
        return 1.0 if self.reference is not None else 1 / 8

    @property
    def action_size(self) -> int:
        return self.ragdoll.num_dof

    @property
    def observation_size(self) -> int:
        return int(jax.eval_shape(self.reset, jax.random.key(0)).obs.shape[-1])

    def reference_features(self, controller: Any, pose: tuple[jax.Array, jax.Array] | None = None) -> Features:
        """The reference ragdoll's `Features` at a controller state: a table lookup when the
        controller plays clip frames as they are, else the kinematics of its pose (`pose`, the
        controller's (qpos, qvel) when already computed), in JAX (`ragdoll.kinematics`)."""
        if self.controller.clip_frame is not None:
            return reference_features(self.reference, self.controller.clip_frame(controller))
        qpos, qvel = self.controller.pose(controller) if pose is None else pose
        body = kinematics.kinematics(self.tree, qpos, qvel)
        return features(self.tables, Kinematics(qpos, qvel, *body))

    def _observe_state(self, sim: Features, ref: Features, controller: Any, action: jax.Array) -> jax.Array:
        c = self.controller
        return self._observe(self.tables, sim, ref, c.desired_velocity(controller), c.flags(controller), action)

    def target_pose(self, state: EnvState) -> tuple[np.ndarray, np.ndarray]:
        """The target animation rig: the simulated ragdoll's pose on the original rig, as
        (translations [J, 3], rotations [J, 4]) in NumPy (host side; unbatched state)."""
        return qpos_to_pose(self.ragdoll, np.asarray(self.physics.qpos(state.physics), np.float64))

    def reset(self, key: jax.Array, start_weights: jax.Array | None = None) -> EnvState:
        """A fresh episode: a random clip and frame, the simulated ragdoll set to the reference.
        start_weights: the `start_sampler`'s bin probabilities to draw the clip and frame from
        (failure-weighted starts); None: the controller's own uniform random start."""
        key, sub = jax.random.split(key)
        if start_weights is None:
            return self._begin(self.controller.reset(sub), key)
        k_draw, k_start = jax.random.split(sub)
        return self._begin(self.controller.start(self.start_sampler.draw(start_weights, k_draw), k_start), key)

    def start_bin(self, state: EnvState) -> jax.Array:
        """The `start_sampler`'s (flattened) bin of the clip frame the reference is at (plays)."""
        return self.start_sampler.locate(self._start_frame(state.reference))

    def reset_from(self, start: PlaybackState, key: jax.Array) -> EnvState:
        """An episode starting at a clip frame (`start`: clip, frame, root offset; evaluation and
        play), the simulated ragdoll set to the controller's pose there; `key` seeds the
        controller's own randomness and auto-reset."""
        key, sub = jax.random.split(key)
        return self._begin(self.controller.start(start, sub), key)

    def _begin(self, controller: Any, key: jax.Array) -> EnvState:
        qpos, qvel = self.controller.pose(controller)
        ref = self.reference_features(controller, (qpos, qvel))
        action = self._motor.initial_action(qpos[self.qpos_adr], self.lower, self.upper)
        zero = jnp.zeros((), jnp.float32)
        # The metrics' names are what the reward and termination functions return, read from
        # their shapes alone (AutoReset keeps the finished step's: nothing is computed for them here).
        unpushed = jnp.asarray(self.slack_steps, jnp.int32)
        shapes = jax.eval_shape(lambda: self._score(ref, ref, controller, jnp.zeros((), jnp.int32), jnp.bool_(True), unpushed)[1])
        metrics = jax.tree.map(lambda s: jnp.zeros(s.shape, s.dtype), shapes)
        if self.leash > 0:
            metrics = metrics | {"reference/leash_pull": zero}
        perturbation = None
        if self.perturbations is not None:
            key, sub = jax.random.split(key)
            perturbation = self.perturbations.init(sub)
            metrics = metrics | self._perturbation_metrics(perturbation)
        return EnvState(
            physics=self.physics.init(qpos, qvel),
            reference=controller,
            action=action,
            obs=self._observe_state(ref, ref, controller, action),
            reward=zero,
            terminated=zero,
            truncated=zero,
            step=jnp.zeros((), jnp.int32),
            since_push=unpushed,
            rng=key,
            metrics=metrics,
            perturbation=perturbation,
        )

    @staticmethod
    def _perturbation_metrics(perturbation: PerturbationState) -> dict:
        # "episode/" metrics are averaged over finished episodes (`ppo.rollout_metrics`).
        return {"episode/pushes": perturbation.count.astype(jnp.float32)}

    def _score(self, sim: Features, ref: Features, controller: Any, step: jax.Array, finite: jax.Array, since_push: jax.Array):
        """(reward, metrics, failed, cut): the reward function's value and the termination
        function's flags, and every term and flag as float32 metrics (`reward/<term>`,
        `termination/<flag>`, `truncation/<flag>`)."""
        cfg = self.config
        reward, terms = self._reward(sim, ref, self.tables.head, cfg.reward_config)
        max_head = jnp.where(since_push < self.slack_steps, cfg.pushed_head_distance, cfg.max_head_distance)
        terminated, truncated = self._terminate(
            head_distance(sim, ref, self.tables.head), finite, self.controller.done(controller), step, max_head, cfg.episode_steps
        )
        metrics = {f"reward/{k}": jnp.asarray(v, jnp.float32) for k, v in terms.items()}
        metrics |= {f"termination/{k}": v.astype(jnp.float32) for k, v in terminated.items()}
        metrics |= {f"truncation/{k}": v.astype(jnp.float32) for k, v in truncated.items()}
        return reward, metrics, any_flag(terminated), any_flag(truncated)

    def _leash(self, controller: Any, ref_qpos: jax.Array, sim_root: jax.Array) -> tuple[Any, jax.Array, jax.Array]:
        """(controller, ref_qpos, pull): the reference moved along the floor so its root is at
        most `self.leash` from `sim_root` [2] (the simulated root's world x, y), and how far (m)."""
        gap = ref_qpos[:2] - sim_root
        distance = jnp.linalg.norm(gap)
        pull = jnp.maximum(distance - self.leash, 0.0)
        shift = -gap * (pull / jnp.maximum(distance, 1e-9))
        return self.controller.translate(controller, shift), ref_qpos.at[:2].add(shift), pull

    def servo_controls(self, previous: jax.Array, action: jax.Array, ref_qpos: jax.Array, ref_qvel: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array]:
        """(y, targets, ctrl) of a step: the smoothed action from the `previous` one, the PD
        targets against the reference pose the step moves to, and the servos' ctrl (the targets
        plus the velocity feedforward, when on)."""
        cfg = self.config
        y = motors.smooth(previous, action, cfg.action_smoothing)
        targets = self._motor.targets(y, ref_qpos[self.qpos_adr], self.lower, self.upper, cfg.residual_scale)
        if not cfg.velocity_feedforward:
            return y, targets, targets
        # MuJoCo's servo is kp (ctrl - q) - kd qdot: shifting ctrl by (kd / kp) qdot_ref makes
        # it kp (target - q) + kd (qdot_ref - qdot), damping relative to the reference's motion.
        return y, targets, targets + self.feedforward_gain * ref_qvel[self.tables.dof_adr]

    def step(self, state: EnvState, action: jax.Array, push: jax.Array | None = None, inputs: jax.Array | None = None) -> EnvState:
        """One control step: the reference moves on, the motors track it, physics runs, then score.

        push: a horizontal force [3] (N, world frame) on the torso's centre of mass for this
        step (evaluation's schedule; zeros for none): it replaces training's perturbations, so
        the nominal ragdoll is simulated and the perturbation state stands still. None:
        training's perturbations (`config.perturbation`: random pushes, the episode's friction
        and masses), when on. inputs: the controller's input vector [I] for this step (a
        joystick, `controller.inputs` names them); None: its own random input."""
        controller = self.controller.step(state.reference, inputs)
        ref_qpos, ref_qvel = self.controller.pose(controller)
        since_push = jnp.minimum(state.since_push + 1, self.slack_steps)
        if self.command_slack_steps:
            desired = self.controller.desired_velocity
            changed = command_changed(desired(state.reference), desired(controller))
            since_push = jnp.where(changed, jnp.minimum(since_push, self.slack_steps - self.command_slack_steps), since_push)
        y, _, ctrl = self.servo_controls(state.action, action, ref_qpos, ref_qvel)
        perturbation, scales = state.perturbation, None
        if push is not None:
            xfrc = jnp.zeros((self.model.nbody, 6), jnp.float32).at[self.push_body, :3].set(push)
        elif perturbation is not None:
            perturbation, xfrc, scales = self.perturbations.advance(perturbation)
        else:
            xfrc = None
        physics, kin = self.physics.step(state.physics, ctrl, xfrc, scales)
        pushed = jnp.bool_(False) if xfrc is None else jnp.any(xfrc != 0.0)
        since_push = jnp.where(pushed, jnp.minimum(since_push, self.slack_steps - self.push_slack_steps), since_push)
        # Diverged in this step (the engine's own criterion, which a bad state handed in trips
        # too): the new state is garbage, whatever it looks like.
        finite = ~self.physics.diverged(physics)
        # A blown-up simulation is scored as zeros and ends; it never leaks NaN into the batch.
        sim = jax.tree.map(lambda a: jnp.where(finite, a, 0.0), features(self.tables, kin))
        extra = {}
        if self.leash > 0:  # after the servos' targets, which read the reference's joints alone
            controller, ref_qpos, pull = self._leash(controller, ref_qpos, jnp.where(finite, kin.qpos[:2], ref_qpos[:2]))
            extra["reference/leash_pull"] = pull
        ref = self.reference_features(controller, (ref_qpos, ref_qvel))
        step = state.step + 1
        reward, metrics, failed, cut = self._score(sim, ref, controller, step, finite, since_push)
        metrics = metrics | extra
        if perturbation is not None:
            metrics = metrics | self._perturbation_metrics(perturbation)
        return EnvState(
            physics=physics,
            reference=controller,
            action=y,
            obs=jnp.where(finite, self._observe_state(sim, ref, controller, y), 0.0),
            reward=jnp.where(finite, reward, 0.0),
            terminated=failed.astype(jnp.float32),
            truncated=(cut & ~failed).astype(jnp.float32),
            step=step,
            since_push=since_push,
            rng=state.rng,
            metrics=metrics,
            perturbation=perturbation,
        )


STEP_ORDER = [
    (
        "start: simulated qpos, qvel = the reference pose at the start frame (offset 0); y = action.initial_action;"
        " the first observation uses the reference character's quantities for both characters"
    ),
    "observe: obs = observation.layout, from the simulated and reference characters and y",
    "act: a = the ONNX model's io.action_output for obs ([1, N_obs] float32)",
    "advance the reference: reference.playback.step (one frame on, wrapping cyclic clips)",
    "smooth: y = beta * clip(a, -1, 1) + (1 - beta) * y (action.smoothing)",
    (
        "targets: ctrl = action.targets from y and the new reference frame's hinge angles (plus action.servo's"
        " feedforward where it has one); ctrl[h] drives action.layout[h] (the MJCF's actuators are in action order)"
    ),
    "physics: timing.substeps calls of mj_step with ctrl held, no external forces",
    (
        "kinematics: the simulated character's quantities at the new state (mj_kinematics, mj_comPos, mj_comVel),"
        " the reference character's at the new reference frame; then observe again"
    ),
]
"""One control step as an engine runs it (`DReConEnv.reset_from` and `step`), in words: the
sidecar's step_order."""
