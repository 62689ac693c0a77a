"""Physics backends behind one small interface, so the rest of the env never sees which runs.

A backend is a `Physics` of pure functions over its own per-environment state pytree:
  init(qpos [nq], qvel [nv]) -> state         the ragdoll in that pose (contacts start fresh)
  step(state, ctrl [nu], xfrc=None, scales=None) -> (state, Kinematics)   `substeps` physics
                                                  steps with fixed controls and external body
                                                  wrenches xfrc [nbody, 6] (MuJoCo's xfrc_applied:
                                                  force, then torque, world frame; None: none), on
                                                  the model with this simulation's `ModelScales`
                                                  (None: the nominal model), and the kinematics at
                                                  the new state
  kinematics(state) -> Kinematics             kinematics at the state's qpos/qvel
  qpos(state), qvel(state)
  diverged(state) -> bool                     whether the step that made `state` went unstable
                                                  (MuJoCo's criterion: NaN, Inf or |x| > 1e10 in
                                                  qpos, qvel or qacc); the state is then garbage
                                                  and the env ends the episode
Batching is the caller's `jax.vmap`; both backends compose with `jax.jit` and `jax.vmap`.

Backends:
- "mjx": MuJoCo XLA; the state is an `mjx.Data`. Runs on any JAX device; the right choice on
  GPU/TPU.
- "mujoco": MuJoCo's C engine through `mujoco.batch.Batch` (a thread pool over many
  simulations, bit-identical at any thread count), called with `jax.pure_callback` once per
  batched step (never once per env). The state is `CState` (MuJoCo's integration state, in
  float32 between calls). Host CPU only, single host: about 10x MJX on a CPU. The engine's
  auto-reset is off: a diverged simulation keeps its bad state, and its warning counters say so,
  instead of coming back silently in the model's rest pose.

Per-simulation model parameters (`ModelScales`: friction and body masses, training's
randomisation): MJX replaces the model's fields inside the vmapped step, so they vary along the
batch (MuJoCo Playground's domain randomisation; the constants `mj_setConst` derives from the
masses stay the nominal model's); the C engine writes them into its Batch's per-simulation model
fields (`Batch.expand`) and reruns `mj_setConst` only for the simulations whose masses changed
since the last call (the resets: a small share of a step's time). Steps
without scales and kinematics run on a second Batch with the nominal model.
"""

from __future__ import annotations

import copy
import os
import threading
from collections.abc import Callable
from typing import TYPE_CHECKING, Any, NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

if TYPE_CHECKING:
    from mujoco import mjx

MAX_VALUE = 1e10
"""MuJoCo's mjMAXVAL: a state or acceleration entry beyond it (or NaN, Inf) is a divergence."""
_DIVERGENCE_WARNINGS = [int(w) for w in (mujoco.mjtWarning.mjWARN_BADQPOS, mujoco.mjtWarning.mjWARN_BADQVEL, mujoco.mjtWarning.mjWARN_BADQACC)]


def _import_mjx():
    """`mujoco.mjx`, imported on first use: its import prints two lines about the optional Warp
    backend, which this package never uses, so they are swallowed."""
    import contextlib
    import io

    with contextlib.redirect_stdout(io.StringIO()):
        from mujoco import mjx
    return mjx


def is_bad(*arrays: jax.Array) -> jax.Array:
    """Whether any entry is NaN, Inf or beyond `MAX_VALUE` (MuJoCo's mju_isBad)."""
    return jnp.any(jnp.stack([~jnp.all(jnp.abs(a) <= MAX_VALUE) for a in arrays]))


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


class ModelScales(NamedTuple):
    """Factors of one simulation's model around the nominal one: friction [] scales every geom's
    friction coefficients (the floor's too); mass [nbody] each body's mass and inertia (its
    density; the world body's factor is unused)."""

    friction: jax.Array
    mass: jax.Array


class Physics(NamedTuple):
    """A physics backend (see the module doc)."""

    init: Callable[[jax.Array, jax.Array], Any]
    step: Callable[..., tuple[Any, Kinematics]]
    kinematics: Callable[[Any], Kinematics]
    qpos: Callable[[Any], jax.Array]
    qvel: Callable[[Any], jax.Array]
    diverged: Callable[[Any], jax.Array]
    on_host: bool = False
    """Steps through a host callback (the C engine): a sharded batch must then be stepped per
    device (`wrappers.Batched` with a mesh), or jit gathers it onto one device of one process."""


def default_backend() -> str:
    """"mujoco" (the C engine) when JAX runs on the CPU, else "mjx"."""
    return "mujoco" if jax.default_backend() == "cpu" else "mjx"


# ---------------------------------------------------------------------------------------------
# MJX
# ---------------------------------------------------------------------------------------------


def mjx_kinematics(model: mjx.Model, data: mjx.Data) -> Kinematics:
    """Kinematics of an `mjx.Data` at its current qpos/qvel."""
    mjx = _import_mjx()
    data = mjx.com_vel(model, mjx.com_pos(model, mjx.kinematics(model, data)))
    return Kinematics(data.qpos, data.qvel, data.xpos, data.xmat, data.xipos, data.cvel, data.subtree_com)


def make_mjx_physics(model: mujoco.MjModel, substeps: int) -> Physics:
    """MuJoCo XLA: the state is an `mjx.Data`."""
    mjx = _import_mjx()
    # This process's own device: MJX's default is jax.devices()[0], another process's in a
    # distributed run.
    device = jax.local_devices()[0]
    mx = mjx.put_model(model, device=device)
    template = mjx.make_data(mx, device=device)

    def init(qpos, qvel):
        return template.replace(qpos=jnp.asarray(qpos, template.qpos.dtype), qvel=jnp.asarray(qvel, template.qvel.dtype))

    def scaled(scales):
        if scales is None:
            return mx
        mass = jnp.asarray(scales.mass, mx.body_mass.dtype)
        return mx.replace(
            geom_friction=mx.geom_friction * jnp.asarray(scales.friction, mx.geom_friction.dtype),
            body_mass=mx.body_mass * mass,
            body_inertia=mx.body_inertia * mass[:, None],
        )

    def step(data, ctrl, xfrc=None, scales=None):
        xfrc = jnp.zeros_like(template.xfrc_applied) if xfrc is None else jnp.asarray(xfrc, template.xfrc_applied.dtype)
        m = scaled(scales)
        data = jax.lax.fori_loop(0, substeps, lambda _, d: mjx.step(m, d), data.replace(ctrl=ctrl, xfrc_applied=xfrc))
        return data, mjx_kinematics(m, data)

    return Physics(
        init=init,
        step=step,
        kinematics=lambda d: mjx_kinematics(mx, d),
        qpos=lambda d: d.qpos,
        qvel=lambda d: d.qvel,
        diverged=lambda d: is_bad(d.qpos, d.qvel, d.qacc),
    )


# ---------------------------------------------------------------------------------------------
# MuJoCo's C engine
# ---------------------------------------------------------------------------------------------


class CState(NamedTuple):
    """One simulation's integration state for the C backend (float32 between calls), and whether
    the call that made it raised one of MuJoCo's divergence warnings (1.0) or not (0.0)."""

    qpos: jax.Array
    qvel: jax.Array
    act: jax.Array
    qacc_warmstart: jax.Array
    diverged: jax.Array


_STATE_FIELDS = ("qpos", "qvel", "act", "qacc_warmstart")
_KIN_FIELDS = ("xpos", "xmat", "xipos", "cvel", "subtree_com")


class _BatchPool:
    """`mujoco.batch.Batch` objects per batch size, made on first use (host side only).

    A callback may see any batch size (1 for an unbatched call, B under vmap); each size gets
    its own Batch of the same model, reused on every later call of that size, and a second one
    for calls with per-simulation `ModelScales` (`scaled`), so the nominal Batch never sees them.
    `lock` is held for a whole call: the devices of one process (each stepping its shard under
    `shard_map`) call back concurrently, with the same batch size, into the same Batch.
    """

    def __init__(self, model: mujoco.MjModel, nthread: int):
        self.model = model
        self.nthread = nthread
        self.shapes = _shapes(model)
        self.lock = threading.Lock()
        self._batches: dict[tuple[int, bool], Any] = {}

    def get(self, n: int, scaled: bool = False):
        if (n, scaled) not in self._batches:
            from mujoco import batch

            b = batch.Batch(self.model, nsim=n, nthread=self.nthread)
            for name in _KIN_FIELDS:
                b.bind(name)  # outputs are copied out only after calls made once they are bound
            if scaled:
                for name in _SCALED_FIELDS:
                    b.expand(name)
            self._batches[n, scaled] = b
        return self._batches[n, scaled]


_SCALED_FIELDS = ("geom_friction", "body_mass", "body_inertia")


def _apply_scales(pool: _BatchPool, b, friction: np.ndarray, mass: np.ndarray) -> None:
    """Write per-simulation friction [n] and mass [n, nbody] factors into a scaled Batch; the
    constants derived from the masses (`mj_setConst`) are recomputed only where they changed."""
    model = pool.model
    b.expand("geom_friction")[:] = model.geom_friction[None] * np.asarray(friction, np.float64).reshape(-1, 1, 1)
    masses = b.expand("body_mass")
    new = model.body_mass[None] * np.asarray(mass, np.float64).reshape(masses.shape)
    changed = np.nonzero(np.any(masses != new, axis=1))[0]
    if changed.size:
        masses[changed] = new[changed]
        b.expand("body_inertia")[changed] = model.body_inertia[None] * np.asarray(mass, np.float64).reshape(masses.shape)[changed, :, None]
        b.set_const(ids=changed)


def _shapes(model: mujoco.MjModel) -> dict[str, tuple[int, ...]]:
    """Per-simulation shapes of the state and kinematics fields the C backend exchanges."""
    nb = model.nbody
    return {
        "qpos": (model.nq,),
        "qvel": (model.nv,),
        "act": (model.na,),
        "qacc_warmstart": (model.nv,),
        "xpos": (nb, 3),
        "xmat": (nb, 3, 3),
        "xipos": (nb, 3),
        "cvel": (nb, 6),
        "subtree_com": (nb, 3),
        "diverged": (),
    }


def _run_batch(
    pool: _BatchPool, substeps: int, state: dict, ctrl: np.ndarray | None, xfrc: np.ndarray | None = None, scales: dict | None = None
) -> dict:
    """Write the states into a Batch, step (or only run kinematics when ctrl is None), read back.
    xfrc: body wrenches for the step; None clears any a previous call left in the Batch.
    scales: {"friction": [...], "mass": [..., nbody]} model factors per simulation (a step only);
    None: the nominal model."""
    shapes = pool.shapes
    lead = state["qpos"].shape[:-1]
    n = int(np.prod(lead, dtype=np.int64))
    b = pool.get(n, scaled=scales is not None)
    if scales is not None:
        _apply_scales(pool, b, np.reshape(scales["friction"], (n,)), np.reshape(scales["mass"], (n, pool.model.nbody)))
    for name in _STATE_FIELDS:
        b.bind(name)[:] = np.reshape(state[name], (n,) + shapes[name])
    if ctrl is None:
        b.forward(stage=mujoco.mjtStage.mjSTAGE_VEL)
        diverged = np.zeros(n, bool)
    else:
        b.bind("ctrl")[:] = np.reshape(ctrl, (n, pool.model.nu))
        b.bind("xfrc_applied")[:] = 0.0 if xfrc is None else np.reshape(xfrc, (n, pool.model.nbody, 6))
        # Each slot's warning counters ([nsim, mjNWARNING, (lastinfo, number)]) persist across
        # calls (and states), so they are cleared to count this call's alone.
        b.warning[:] = 0
        b.step(nstep=substeps, stage=mujoco.mjtStage.mjSTAGE_VEL)
        diverged = np.any(b.warning[:, _DIVERGENCE_WARNINGS, 1] > 0, axis=1)
    out = {name: np.asarray(b.bind(name), np.float32).reshape(lead + shapes[name]) for name in shapes if name != "diverged"}
    # A float32 overflow of a huge but finite float64 is a divergence too.
    return out | {"diverged": (diverged.reshape(lead) | ~np.isfinite(out["qpos"]).all(-1) | ~np.isfinite(out["qvel"]).all(-1)).astype(np.float32)}


def make_mujoco_physics(model: mujoco.MjModel, substeps: int, nthread: int | None = None) -> Physics:
    """MuJoCo's C engine inside jit, through one batched `jax.pure_callback` per step.

    nthread: worker threads of the simulation pool; None or 0 uses every core.
    """
    model = copy.deepcopy(model)
    model.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_AUTORESET
    pool = _BatchPool(model, nthread or os.cpu_count() or 1)
    f32 = jnp.float32
    result = {name: jax.ShapeDtypeStruct(shape, f32) for name, shape in pool.shapes.items()}

    def call(state: CState, ctrl: jax.Array | None, xfrc: jax.Array | None = None, scales: ModelScales | None = None) -> tuple[CState, Kinematics]:
        args = {k: getattr(state, k) for k in _STATE_FIELDS}  # `diverged` is an output only
        extra = {"ctrl": ctrl, "xfrc": xfrc}
        if scales is not None:
            extra["scales"] = {"friction": jnp.asarray(scales.friction, f32), "mass": jnp.asarray(scales.mass, f32)}
        extra = {k: v for k, v in extra.items() if v is not None}

        def host(args, extra):
            arrays = {k: np.asarray(v) for k, v in args.items()}
            extra = jax.tree.map(np.asarray, extra)
            with pool.lock:
                return _run_batch(pool, substeps, arrays, extra.get("ctrl"), extra.get("xfrc"), extra.get("scales"))

        # "broadcast_all": under vmap the callback sees the whole batch at once, every argument
        # with the leading batch axes; unbatched it sees one simulation.
        out = jax.pure_callback(host, result, args, extra, vmap_method="broadcast_all")
        new = CState(**{k: out[k] for k in (*_STATE_FIELDS, "diverged")})
        return new, Kinematics(new.qpos, new.qvel, *(out[k] for k in _KIN_FIELDS))

    def init(qpos, qvel):
        return CState(
            qpos=jnp.asarray(qpos, f32),
            qvel=jnp.asarray(qvel, f32),
            act=jnp.zeros(model.na, f32),
            qacc_warmstart=jnp.zeros(model.nv, f32),
            diverged=jnp.zeros((), f32),
        )

    return Physics(
        init=init,
        step=lambda state, ctrl, xfrc=None, scales=None: call(state, jnp.asarray(ctrl, f32), None if xfrc is None else jnp.asarray(xfrc, f32), scales),
        kinematics=lambda state: call(state, None)[1],
        qpos=lambda s: s.qpos,
        qvel=lambda s: s.qvel,
        diverged=lambda s: s.diverged > 0,
        on_host=True,
    )


PHYSICS_BACKENDS = {
    "mujoco": make_mujoco_physics,
    "mjx": lambda model, substeps, nthread: make_mjx_physics(model, substeps),
}
"""The physics backends by name (`EnvConfig.physics` also takes "auto": `default_backend()`)."""


def make_physics(name: str, model: mujoco.MjModel, substeps: int, nthread: int | None = None) -> Physics:
    """The backend called `name` (`PHYSICS_BACKENDS`), or "auto" (`default_backend()`)."""
    name = default_backend() if name == "auto" else name
    if name not in PHYSICS_BACKENDS:
        raise ValueError(f"unknown physics backend {name!r}; available: {['auto', *PHYSICS_BACKENDS]}")
    return PHYSICS_BACKENDS[name](model, substeps, nthread)
