"""Training's perturbations as pure per-environment state: random pushes, and each episode's
friction and body masses (`EnvConfig.perturbation`, a `PerturbationConfig`).

Host side, once: `Perturbations(config, ragdoll, control_dt)` turns the config into control-step
counts, the character's mass and the push-body distribution. Device side (vmappable):
`init(key) -> PerturbationState` at each reset, `advance(state) -> (state, xfrc, scales)` each
control step: the body wrench the physics backend applies (MuJoCo's xfrc_applied, [nbody, 6],
the force at the body's centre of mass) and the episode's `physics.ModelScales` (None when the
config randomises no model parameter). All randomness comes from the state's own key, split
from the reset key, so an episode's pushes are reproducible from the env's seed.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from physanim_jax.env.config import PerturbationConfig
from physanim_jax.env.physics import ModelScales
from physanim_jax.ragdoll.builder import Ragdoll


class PerturbationState(struct.PyTreeNode):
    """One environment's perturbations. key: draws every push; wait: control steps left before
    the next push starts (counted between pushes); remaining: control steps the current push
    still acts; force [3]: its force (N, world, horizontal); body: the MuJoCo body id it acts
    on; count: pushes started this episode; scales: the episode's friction and mass factors
    (`physics.ModelScales`, or None)."""

    key: jax.Array
    wait: jax.Array
    remaining: jax.Array
    force: jax.Array
    body: jax.Array
    count: jax.Array
    scales: ModelScales | None = None


def _steps(seconds: float, dt: float, least: int) -> int:
    return max(int(round(seconds / dt)), least)


def push_body_probabilities(ragdoll: Ragdoll, torso_probability: float) -> np.ndarray:
    """[N_bodies] the probability a push acts on each ragdoll body: `torso_probability` over
    the root and spine bodies by mass, the rest over every body by mass."""
    mass = np.asarray(ragdoll.body_masses, np.float64)
    torso = np.asarray([p in ("root", "spine") for p in ragdoll.topology.part]) & (mass > 0)
    p = (1.0 - torso_probability) * mass / mass.sum()
    if torso.any():
        p = p + torso_probability * np.where(torso, mass, 0.0) / mass[torso].sum()
    else:
        p = mass / mass.sum()
    return p / p.sum()


class Perturbations:
    """The pushes and model factors of `config` for one ragdoll at a control step `control_dt`."""

    def __init__(self, config: PerturbationConfig, ragdoll: Ragdoll, control_dt: float):
        self.config = config
        self.control_dt = float(control_dt)
        self.nbody = int(ragdoll.model.nbody)
        self.total_mass = float(np.sum(ragdoll.body_masses))
        self.interval = tuple(_steps(s, control_dt, 1) for s in config.interval_seconds)
        """(low, high) control steps between pushes (and before the first)."""
        self.duration = tuple(_steps(s, control_dt, 1) for s in config.duration_seconds)
        """(low, high) control steps a push lasts."""
        self.body_ids = jnp.asarray(ragdoll.body_ids, jnp.int32)
        self.body_logits = jnp.log(jnp.asarray(push_body_probabilities(ragdoll, config.torso_probability), jnp.float32))
        self.randomises_model = config.randomises_model

    def _scales(self, key: jax.Array) -> ModelScales | None:
        if not self.randomises_model:
            return None
        k_f, k_m = jax.random.split(key)
        (f0, f1), (m0, m1) = self.config.friction_scale, self.config.mass_scale
        friction = jax.random.uniform(k_f, (), jnp.float32, f0, f1)
        # The world body has no mass: its factor is 1, so the model's totals stay the bodies'.
        mass = jax.random.uniform(k_m, (self.nbody,), jnp.float32, m0, m1).at[0].set(1.0)
        return ModelScales(friction=friction, mass=mass)

    def init(self, key: jax.Array) -> PerturbationState:
        """A fresh episode's perturbations: the first push after a random interval."""
        k_push, k_wait, k_model = jax.random.split(key, 3)
        return PerturbationState(
            key=k_push,
            wait=jax.random.randint(k_wait, (), self.interval[0], self.interval[1] + 1),
            remaining=jnp.zeros((), jnp.int32),
            force=jnp.zeros(3, jnp.float32),
            body=self.body_ids[0],
            count=jnp.zeros((), jnp.int32),
            scales=self._scales(k_model),
        )

    def advance(self, state: PerturbationState) -> tuple[PerturbationState, jax.Array, ModelScales | None]:
        """One control step: maybe start a push, then (next state, xfrc [nbody, 6] for this
        step, the episode's model scales)."""
        key, k = jax.random.split(state.key)
        k_body, k_duration, k_size, k_angle, k_wait = jax.random.split(k, 5)
        starting = (state.remaining == 0) & (state.wait <= 0)
        duration = jax.random.randint(k_duration, (), self.duration[0], self.duration[1] + 1)
        v0, v1 = self.config.velocity_change
        # The impulse total mass x velocity change, spread over the push's duration.
        newtons = self.total_mass * jax.random.uniform(k_size, (), jnp.float32, v0, v1) / (duration * self.control_dt)
        angle = jax.random.uniform(k_angle, (), jnp.float32, 0.0, 2.0 * math.pi)
        force = newtons * jnp.stack([jnp.cos(angle), jnp.sin(angle), jnp.zeros(())])
        body = self.body_ids[jax.random.categorical(k_body, self.body_logits)]
        remaining = jnp.where(starting, duration, state.remaining)
        force = jnp.where(starting, force, state.force)
        body = jnp.where(starting, body, state.body)
        wait = jnp.where(
            starting,
            jax.random.randint(k_wait, (), self.interval[0], self.interval[1] + 1),
            jnp.where(state.remaining == 0, state.wait - 1, state.wait),
        )
        applied = jnp.where(remaining > 0, force, 0.0)
        xfrc = jnp.zeros((self.nbody, 6), jnp.float32).at[body, :3].set(applied)
        new = state.replace(
            key=key, wait=wait, remaining=jnp.maximum(remaining - 1, 0), force=force, body=body, count=state.count + starting.astype(jnp.int32)
        )
        return new, xfrc, state.scales
