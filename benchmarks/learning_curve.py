"""Learning on the bundled CMU walk for a fixed budget of environment steps, then the trained
(deterministic) policy against the zero-action policy on the same episode starts.

  python benchmarks/learning_curve.py [--steps 4000000] [--physics mujoco|mjx] [--run DIR]
                                      [--eval-envs 256] [--eval-steps 300] [Hydra-style key=value ...]

It trains with `physanim_jax.train.loop.train` (the same loop as `physanim train`; default
config: the paper's 2x512 networks, 256 environments x 32 steps, C physics on a CPU), writes the
run folder (metrics, checkpoints, training_curves.png), then evaluates each policy for one
episode per environment (at most --eval-steps control steps; 300 = 10 s) and prints episode
length, return, tracking reward per step and the failure rate, side by side. 14-17 minutes
on 2 CPU cores at the default budget. Re-running with the same --run resumes/reuses the run.
"""

from __future__ import annotations

import argparse
import dataclasses
import time

import jax

import physanim_jax  # noqa: F401  (sets the XLA:CPU workaround flag before JAX starts)
from physanim_jax.env.physics import default_backend
from physanim_jax.train.config import TrainConfig
from physanim_jax.train.evaluate import make_evaluator, zero_action
from physanim_jax.train.loop import train
from physanim_jax.train.networks import make_policy
from physanim_jax.train.ppo import make_trainer


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--steps", type=int, default=4_000_000, help="training env-steps budget")
    parser.add_argument("--physics", default=None, help="mujoco (default on CPU) or mjx")
    parser.add_argument("--run", default="runs/learning_curve", help="run folder")
    parser.add_argument("--eval-envs", type=int, default=256)
    parser.add_argument("--eval-steps", type=int, default=300)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()

    base = TrainConfig()
    physics = args.physics or default_backend()
    config = dataclasses.replace(
        base,
        env=dataclasses.replace(base.env, physics=physics),
        experiment=dataclasses.replace(base.experiment, name="learning_curve", seed=args.seed, total_env_steps=args.steps, checkpoint_every=100),
    )
    print(f"training {args.steps:,} env steps on the {physics!r} backend, {jax.devices()[0].platform} x{len(jax.devices())}")
    t = time.perf_counter()
    result = train(config, args.run)
    minutes = (time.perf_counter() - t) / 60
    print(f"trained in {minutes:.1f} min ({result.env_steps / (minutes * 60):,.0f} env-steps/s overall, compile included)")

    # A fresh env and networks of the same config, to evaluate on identical starts.
    from physanim_jax.env.config import PerturbationConfig
    from physanim_jax.train.loop import load_source, make_env

    rig, motions = load_source(config)
    # Evaluated without training's pushes and model randomisation, as `physanim evaluate` is.
    unperturbed = dataclasses.replace(config.env, perturbation=PerturbationConfig(enabled=False))
    env = make_env(dataclasses.replace(config, env=unperturbed), rig, motions)
    networks = make_trainer(env, config.ppo, 1).networks
    evaluate = make_evaluator(env, args.eval_envs, args.eval_steps)
    key = jax.random.key(12345)
    trained = make_policy(networks, result.state.params, result.state.normalizer, deterministic=True)
    rows = {"zero action": jax.device_get(evaluate(zero_action(env.action_size), key)), "trained": jax.device_get(evaluate(trained, key))}

    print(f"\n{args.eval_envs} episodes from the same random clip frames, at most {args.eval_steps} control steps ({args.eval_steps * env.config.control_dt:.0f} s):")
    print(f"{'policy':<12} {'episode length':>15} {'return':>9} {'reward/step':>12} {'failed':>7}")
    for name, m in rows.items():
        print(f"{name:<12} {float(m['episode/length']):>15.1f} {float(m['episode/return']):>9.2f} {float(m['reward/per_step']):>12.3f} {float(m['termination/rate']):>7.0%}")
    z, tr = rows["zero action"], rows["trained"]
    print(f"\nratio trained / zero action: episode length {float(tr['episode/length']) / float(z['episode/length']):.2f}x, return {float(tr['episode/return']) / float(z['episode/return']):.2f}x")


if __name__ == "__main__":
    main()
