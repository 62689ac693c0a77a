"""Where a PPO iteration's time goes, and training env-steps/s beside the env step alone, for
each kinematic controller, in one run.

  python benchmarks/train_profile.py [--controllers playback motion_matching] [--envs 256]
                                     [--unroll 32] [--repeats 5] [--physics auto] [--brax]
                                     [--rig RIG --motion CLIP ...]

Default character: the DeepMimic humanoid and its locomotion set (five clips and their
mirrors), trained as `physanim train` would (`TrainConfig`'s defaults, pushes included). Timed on the same TrainState, each piece a
jitted call to its result being ready, the pieces taking turns (`--repeats` rounds, medians):
- iteration: `Trainer.iterate` (rollout, GAE, SGD epochs, normaliser update);
- rollout: `Trainer.collect`, the iteration's rollout alone (policy and env);
- env step: the same env steps replayed without the policy (the rollout's own actions, so the
  same episodes end and reset);
- physics: the physics backend's step alone for the same envs and steps (the C engine's
  batched callback, or MJX).
Their differences are the shares: policy inference = rollout - env step, the rest of the env
(reference, observations, reward, resets) = env step - physics, the update = iteration - rollout.
`--brax` adds Brax's PPO on the same env and networks (`train_throughput.measure`).
"""

from __future__ import annotations

import physanim_jax  # noqa: F401  (first: it sets an XLA:CPU flag before JAX starts its backend)

# isort: split

import argparse
import dataclasses
import statistics
import time

import jax
import jax.numpy as jnp
from train_throughput import measure

from physanim_jax.assets import DEEPMIMIC_HUMANOID, LOCOMOTION_CLIPS, deepmimic_motion
from physanim_jax.env import AutoReset, Batched, DReConEnv
from physanim_jax.train.config import PPOConfig, TrainConfig
from physanim_jax.train.loop import load_source, make_env
from physanim_jax.train.ppo import make_trainer


def seconds(fn, *args) -> float:
    t = time.perf_counter()
    jax.block_until_ready(fn(*args))
    return time.perf_counter() - t


def profile(env: DReConEnv, cfg: PPOConfig, repeats: int) -> dict:
    """{piece: median seconds per iteration} for one env (see the module docstring)."""
    trainer = make_trainer(env, cfg, num_iterations=repeats + 2)
    ts = jax.block_until_ready(trainer.init(jax.random.key(0)))
    ts, _ = trainer.iterate(ts)  # one update, so the policy is not the initial one
    ts = jax.block_until_ready(ts)
    actions = trainer.collect(ts)[1].action
    batched = Batched(AutoReset(env))
    # Weighted starts (when on) are off here: the env step alone draws plain resets.
    env_steps = jax.jit(lambda s, a: jax.lax.scan(lambda s, a: (batched.step(s, a), None), s, a)[0].obs)
    physics = env.physics
    ctrl = jnp.zeros((cfg.num_envs, env.model.nu), jnp.float32)
    bare = jax.jit(lambda p: jax.lax.scan(lambda p, _: (jax.vmap(lambda p, c: physics.step(p, c)[0])(p, ctrl), None), p, None, cfg.unroll_length)[0])
    copy = jax.jit(lambda ts: jax.tree.map(jnp.copy, ts))
    pieces = {
        "iteration": trainer.iterate,  # donates its input: each call gets a fresh copy
        "rollout": trainer.collect,
        "env step": lambda a: env_steps(a.env_state, actions),
        "physics": lambda a: bare(a.env_state.physics),
    }
    times = {k: [] for k in pieces}
    for f in pieces.values():  # compile
        jax.block_until_ready(f(copy(ts)))
    for _ in range(repeats):
        for k, f in pieces.items():
            times[k].append(seconds(f, jax.block_until_ready(copy(ts))))
    return {k: statistics.median(v) for k, v in times.items()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--controllers", nargs="+", default=["playback", "motion_matching"])
    parser.add_argument("--envs", type=int, default=PPOConfig.num_envs)
    parser.add_argument("--unroll", type=int, default=PPOConfig.unroll_length)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--physics", default="auto")
    parser.add_argument("--brax", action="store_true", help="Brax's PPO beside ours on each env")
    parser.add_argument("--rig", default=str(DEEPMIMIC_HUMANOID))
    parser.add_argument("--motion", action="append", default=[])
    args = parser.parse_args()
    base = TrainConfig()
    base = dataclasses.replace(base, rig=dataclasses.replace(base.rig, path=args.rig, motions=args.motion or [str(deepmimic_motion(c)) for c in LOCOMOTION_CLIPS]))
    rig, motions = load_source(base)
    cfg = dataclasses.replace(base.ppo, num_envs=args.envs, unroll_length=args.unroll)
    n = cfg.batch_size
    print(f"device: {jax.devices()[0].device_kind} x{jax.device_count()}; rig {rig.name}, {len(motions)} clips; "
          f"{cfg.num_envs} envs x {cfg.unroll_length} steps, {cfg.num_epochs} epochs x {cfg.num_minibatches} minibatches")
    header = f"{'controller':>16s} {'iteration s':>11s} {'physics':>8s} {'env rest':>8s} {'policy':>8s} {'update':>8s} {'train steps/s':>13s} {'env steps/s':>11s} {'train/env':>9s}"
    print(header)
    for kind in args.controllers:
        env = make_env(dataclasses.replace(base, env=dataclasses.replace(base.env, physics=args.physics, kinematic=kind)), rig, motions)
        t = profile(env, cfg, args.repeats)
        share = {
            "physics": t["physics"],
            "env rest": t["env step"] - t["physics"],
            "policy": t["rollout"] - t["env step"],
            "update": t["iteration"] - t["rollout"],
        }
        cells = " ".join(f"{100 * v / t['iteration']:7.0f}%" for v in share.values())
        print(f"{kind:>16s} {t['iteration']:11.3f} {cells} {n / t['iteration']:13,.0f} {n / t['env step']:11,.0f} {t['env step'] / t['iteration']:9.2f}")
        if args.brax:
            result = measure(env, cfg, warmup=2, iterations=args.repeats, trainers=["ours", "brax"])
            if all("median" in result.get(k, {}) for k in ("ours", "brax")):
                ours, brax = result["ours"]["median"], result["brax"]["median"]
                print(f"{'':>16s} PPO env-steps/s, median of {args.repeats}: ours {ours:,.0f}, Brax {brax:,.0f} (ours / Brax {ours / brax:.2f})")
            else:
                print(f"{'':>16s} PPO beside Brax: {result}")


if __name__ == "__main__":
    main()
