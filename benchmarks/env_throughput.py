"""Env-steps/s of the full DReCon step beside bare vmapped physics, same model, batch and substeps,
for each physics backend, all measured in one run.

  python benchmarks/env_throughput.py [--envs 256 1024] [--steps 20] [--physics mjx mujoco]
                                      [--rig RIG --motion CLIP]

"Full" is `Batched(AutoReset(DReConEnv))`.step: reference playback, motor update, physics,
kinematics, observations, reward, termination and auto-reset. "Bare" is the same physics
backend's step alone (the `substeps` physics steps per control step) on fixed controls. Both
run as a jitted `lax.scan` of `--steps` control steps; an env-step is one control step.
"""

from __future__ import annotations

import argparse
import time

import jax
import jax.numpy as jnp

from physanim_jax.assets import DEFAULT_CHARACTER
from physanim_jax.env import AutoReset, Batched, DReConEnv, EnvConfig
from physanim_jax.ragdoll import build_ragdoll
from physanim_jax.rig import load


def timed(fn, *args, repeats: int = 3):
    """(seconds of the first call (compile + run), best seconds of `repeats` further calls)."""
    t = time.perf_counter()
    jax.block_until_ready(fn(*args))
    first = time.perf_counter() - t
    best = float("inf")
    for _ in range(repeats):
        t = time.perf_counter()
        jax.block_until_ready(fn(*args))
        best = min(best, time.perf_counter() - t)
    return first, best


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--envs", type=int, nargs="+", default=[256, 1024])
    parser.add_argument("--steps", type=int, default=20, help="control steps per timed scan")
    parser.add_argument("--rig", default=str(DEFAULT_CHARACTER))
    parser.add_argument("--motion", action="append", default=[])
    parser.add_argument("--physics", nargs="+", default=["mjx", "mujoco"])
    args = parser.parse_args()

    rig, motions = load(args.rig, args.motion)
    ragdoll = build_ragdoll(rig, motions)
    print(f"device: {jax.devices()[0].device_kind} x{jax.device_count()}; rig {rig.name}; {args.steps} control steps per scan")
    print(f"{'physics':>8s} {'envs':>6s} {'full env-steps/s':>17s} {'bare env-steps/s':>17s} {'full/bare':>9s} {'compile full/bare s':>20s}")
    full_rates = {}
    for backend in args.physics:
        env = DReConEnv(ragdoll, motions, EnvConfig(physics=backend))
        for n in args.envs:
            full_rates[backend, n] = measure(env, n, args.steps, backend)
    for n in args.envs:
        if ("mjx", n) in full_rates and ("mujoco", n) in full_rates:
            print(f"{n} envs: full env step, mujoco / mjx = {full_rates['mujoco', n] / full_rates['mjx', n]:.1f}x")


def measure(env, n: int, steps: int, backend: str) -> float:
    """Print one row (full and bare rates) and return the full env-steps/s."""
    batched = Batched(AutoReset(env))
    physics = env.physics
    states = batched.reset(jax.random.key(0), n)
    actions = jnp.zeros((steps, n, env.action_size), jnp.float32)
    ctrl = jax.vmap(lambda s: env.lower + 0.5 * (env.upper - env.lower) * (1.0 + s.action))(states)

    @jax.jit
    def full(states, actions):
        return jax.lax.scan(lambda s, a: (batched.step(s, a), None), states, actions)[0].obs

    @jax.jit
    def bare(physics_states, ctrl):
        step = jax.vmap(physics.step)
        return jax.lax.scan(lambda p, _: (step(p, ctrl)[0], None), physics_states, None, length=steps)[0]

    compile_full, t_full = timed(full, states, actions)
    compile_bare, t_bare = timed(bare, states.physics, ctrl)
    f, b = n * steps / t_full, n * steps / t_bare
    print(f"{backend:>8s} {n:6d} {f:17.0f} {b:17.0f} {f / b:9.2f} {compile_full:9.1f} / {compile_bare:<9.1f}", flush=True)
    return f


if __name__ == "__main__":
    main()
