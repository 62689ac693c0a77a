"""Physics backends behind one small interface, so the rest of the env never sees which runs.

A backend is a `Physics` of three pure functions over its own state pytree:
  init(qpos [nq], qvel [nv]) -> state       a state at rest in that pose (no contacts yet)
  step(state, ctrl [nu]) -> state           `substeps` physics steps with fixed controls
  kinematics(state) -> Kinematics           positions and velocities at the state's qpos/qvel
Batching is the caller's `jax.vmap`.
"""

from __future__ import annotations

import copy
from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp
import mujoco
from mujoco import mjx


class Kinematics(NamedTuple):
    """What the env reads of a physics state, with MuJoCo's meanings (world frame).

    qpos [nq], qvel [nv]; xpos [nbody, 3] body origins; xmat [nbody, 3, 3] body rotations;
    xipos [nbody, 3] body centres of mass; cvel [nbody, 6] (angular, linear) velocity of each
    body at the point `subtree_com` [nbody, 3] of its tree's root (MuJoCo's com-based velocity).
    """

    qpos: jax.Array
    qvel: jax.Array
    xpos: jax.Array
    xmat: jax.Array
    xipos: jax.Array
    cvel: jax.Array
    subtree_com: jax.Array


class Physics(NamedTuple):
    """A physics backend (see the module doc)."""

    init: Callable[[jax.Array, jax.Array], Any]
    step: Callable[[Any, jax.Array], Any]
    kinematics: Callable[[Any], Kinematics]
    qpos: Callable[[Any], jax.Array]
    qvel: Callable[[Any], jax.Array]


def with_timestep(model: mujoco.MjModel, dt: float) -> mujoco.MjModel:
    """A copy of `model` stepping at `dt` seconds."""
    model = copy.deepcopy(model)
    model.opt.timestep = dt
    return model


def mjx_kinematics(model: mjx.Model, data: mjx.Data) -> Kinematics:
    """Kinematics of an `mjx.Data` at its current qpos/qvel."""
    data = mjx.com_vel(model, mjx.com_pos(model, mjx.kinematics(model, data)))
    return Kinematics(data.qpos, data.qvel, data.xpos, data.xmat, data.xipos, data.cvel, data.subtree_com)


def make_mjx_physics(model: mujoco.MjModel, substeps: int) -> Physics:
    """MuJoCo XLA: the state is an `mjx.Data`; runs on any JAX device."""
    mx = mjx.put_model(model)
    template = mjx.make_data(mx)

    def init(qpos, qvel):
        return template.replace(qpos=jnp.asarray(qpos, template.qpos.dtype), qvel=jnp.asarray(qvel, template.qvel.dtype))

    def step(data, ctrl):
        data = data.replace(ctrl=ctrl)
        return jax.lax.fori_loop(0, substeps, lambda _, d: mjx.step(mx, d), data)

    return Physics(
        init=init,
        step=step,
        kinematics=lambda data: mjx_kinematics(mx, data),
        qpos=lambda data: data.qpos,
        qvel=lambda data: data.qvel,
    )


def make_physics(name: str, model: mujoco.MjModel, substeps: int) -> Physics:
    """The backend called `name` ("mjx")."""
    if name == "mjx":
        return make_mjx_physics(model, substeps)
    raise ValueError(f"unknown physics backend {name!r}; available: 'mjx'")
