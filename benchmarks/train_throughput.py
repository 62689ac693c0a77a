"""PPO training throughput (env-steps/s) of our trainer beside Brax's PPO, on the same DReCon
environment, the same batch and the same networks, for each physics backend, in one run.

  python benchmarks/train_throughput.py [--physics mujoco mjx] [--envs 256] [--unroll 32]
                                        [--minibatches 8] [--epochs 3] [--warmup 2] [--iterations 3]
                                        [--trainers ours brax] [--quick]

An iteration is one PPO batch: `envs` x `unroll` control steps of the auto-resetting env, the
observation-normaliser update, GAE, then `epochs` x `minibatches` SGD steps. Both trainers use
2x512 ELU policy and value MLPs, normalised observations, the same learning rate, clip, GAE
and gradient-norm clip. `--quick` only changes the defaults (tiny sizes for a smoke run).

What is timed, per trainer: `--warmup` untimed iterations (compilation happens there), then
`--iterations` iterations, each one device call timed on its own to its result being ready.
The two trainers take turns, one iteration each (see `measure`).
- ours: `physanim_jax.train.ppo.make_trainer(...).iterate`, one jitted call per iteration,
  timed here with `block_until_ready`.
- Brax: `brax.training.agents.ppo.train.train` on `BraxDReCon` (below), set to one training
  step per "epoch" (`num_evals` = calls + 1, `run_evals=False`: no evaluation runs), so each
  iteration is one pmapped call. Its rate is Brax's own `training/sps` from `progress_fn`,
  which Brax times around that call alone (its host-side bookkeeping between calls is out).
  Brax compiles its training step twice here (its second call compiles again, with the same
  shapes and shardings; Brax's own "fast" test env does too), hence the default of 2 warm-up
  iterations for both trainers.

Reported: the median env-steps/s of the timed iterations, the best, every timed rate, and the
warm-up seconds. Differences left in place, each a design choice of one trainer: Brax's
auto-reset restores each env's cached first state where ours draws a fresh reset; Brax's
policy is a tanh-squashed Gaussian, ours an unsquashed one clipped by the env; Brax's
minibatches are whole unrolls, ours single transitions; Brax's learning rate is constant,
ours decays linearly.
"""

from __future__ import annotations

import physanim_jax  # noqa: F401  (first: it sets an XLA:CPU flag before JAX starts its backend)

# isort: split

import argparse
import functools
import statistics
import time
import traceback
import warnings
from collections.abc import Callable

import flax.linen as nn
import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from physanim_jax.assets import DEFAULT_CHARACTER
from physanim_jax.env import DReConEnv, EnvConfig
from physanim_jax.ragdoll import build_ragdoll
from physanim_jax.rig import load
from physanim_jax.train.config import PPOConfig
from physanim_jax.train.ppo import make_trainer

QUICK = {"envs": 16, "unroll": 8, "minibatches": 2, "epochs": 1, "iterations": 3}


def summary(rates: list[float], warmup_s: list[float]) -> dict:
    """One trainer's result: rates (env-steps/s) of the timed iterations, seconds of the warm-up ones."""
    return {"median": statistics.median(rates), "best": max(rates), "rates": rates, "warmup_s": warmup_s}


class Ours:
    """Our PPO, built and initialised up front; `step()` runs one iteration and returns its seconds."""

    def __init__(self, env: DReConEnv, cfg: PPOConfig, calls: int):
        self.trainer = make_trainer(env, cfg, num_iterations=calls)
        self.state = jax.block_until_ready(self.trainer.init(jax.random.key(0)))

    def step(self) -> float:
        t = time.perf_counter()
        self.state, _ = jax.block_until_ready(self.trainer.iterate(self.state))
        return time.perf_counter() - t


def make_brax_env(env: DReConEnv):
    """`env` as a `brax.envs.base.Env` (Brax imported here, so that a broken Brax fails only its column)."""
    from brax.envs.base import Env, State

    class BraxDReCon(Env):
        """DReConEnv behind Brax's Env interface. The whole `EnvState` rides as `pipeline_state`,
        so Brax's AutoResetWrapper, which restores `pipeline_state` and `obs` when an episode
        ends, restores all of it (physics, reference clock, smoothed action, step count).
        `info` is left to Brax's wrappers ('steps', 'truncation', episode metrics); a clip-end
        truncation of ours reaches Brax as a termination, which costs nothing in throughput."""

        def __init__(self, env: DReConEnv):
            self._env = env
            self._observation_size = env.observation_size

        def reset(self, rng: jax.Array) -> State:
            s = self._env.reset(rng)
            return State(pipeline_state=s, obs=s.obs, reward=s.reward, done=s.done, metrics=dict(s.metrics), info={})

        def step(self, state: State, action: jax.Array) -> State:
            s = self._env.step(state.pipeline_state, action)
            return state.replace(pipeline_state=s, obs=s.obs, reward=s.reward, done=s.done, metrics=dict(s.metrics))

        @property
        def observation_size(self) -> int:
            return self._observation_size

        @property
        def action_size(self) -> int:
            return self._env.action_size

        @property
        def backend(self) -> str:
            return self._env.config.physics

    return BraxDReCon(env)


def _device_put_replicated(x, devices):
    """`jax.device_put_replicated`, gone from jax 0.10's public API but still called once by
    Brax 0.14.2's PPO (to place its initial TrainingState): each leaf stacked along a new
    leading axis of len(devices), slice i on devices[i], through public `jax.device_put`."""
    sharding = NamedSharding(Mesh(np.asarray(devices), ("replica",)), PartitionSpec("replica"))
    return jax.tree.map(lambda a: jax.device_put(np.stack([np.asarray(a)] * len(devices)), sharding), x)


def run_brax(env: DReConEnv, cfg: PPOConfig, calls: int, between: Callable[[], None]) -> tuple[list[float], list[float]]:
    """Brax's PPO for `calls` iterations: (its `training/sps` of each, their seconds), calling
    `between()` after each one (from progress_fn, while Brax waits)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)  # jax 0.9 warns on the look-up alone
        if not hasattr(jax, "device_put_replicated"):  # jax 0.10: the attribute raises
            # The one compatibility shim for Brax on jax 0.10 (see `_device_put_replicated`).
            jax.device_put_replicated = _device_put_replicated
    from brax.training.agents.ppo import networks as ppo_networks
    from brax.training.agents.ppo import train as ppo

    sps, walltime = [], []

    def progress(step, metrics):
        sps.append(float(metrics["training/sps"]))
        walltime.append(float(metrics["training/walltime"]))  # cumulative training-call seconds
        between()

    network_factory = functools.partial(
        ppo_networks.make_ppo_networks, policy_hidden_layer_sizes=cfg.policy_hidden, value_hidden_layer_sizes=cfg.value_hidden,
        activation=nn.elu,
    )  # fmt: skip
    ppo.train(
        environment=make_brax_env(env),
        num_timesteps=calls * cfg.batch_size,
        num_envs=cfg.num_envs,
        episode_length=env.config.episode_steps,
        learning_rate=cfg.learning_rate,
        entropy_cost=cfg.entropy_cost,
        discounting=cfg.gamma,
        unroll_length=cfg.unroll_length,
        # Brax's batch_size counts unrolls per minibatch: batch_size x num_minibatches unrolls of
        # unroll_length steps make one iteration, so this gives our num_envs x unroll_length batch.
        batch_size=cfg.num_envs // cfg.num_minibatches,
        num_minibatches=cfg.num_minibatches,
        num_updates_per_batch=cfg.num_epochs,
        normalize_observations=cfg.normalize_observations,
        reward_scaling=cfg.reward_scaling,
        clipping_epsilon=cfg.clip_epsilon,
        gae_lambda=cfg.gae_lambda,
        max_grad_norm=cfg.max_grad_norm,
        vf_loss_coefficient=cfg.value_cost,
        network_factory=network_factory,
        seed=0,
        # `calls` training "epochs" of one training step each, progress_fn after each.
        num_evals=calls + 1,
        run_evals=False,
        num_eval_envs=1,  # the Evaluator still compiles and runs one reset in its __init__
        progress_fn=progress,
    )
    if len(sps) != calls:
        raise RuntimeError(f"expected {calls} progress_fn calls from Brax, got {len(sps)}")
    return sps, np.diff([0.0, *walltime]).tolist()


def error(e: Exception) -> dict:
    """A failed column: the exception in one line (its traceback is printed)."""
    traceback.print_exc()
    return {"error": f"{type(e).__name__}: {e}".splitlines()[0][:300]}


def measure(env: DReConEnv, cfg: PPOConfig, warmup: int, iterations: int, trainers: list[str]) -> dict:
    """{trainer: median/best/each env-steps/s of the timed iterations, warm-up seconds} or {"error"}.

    With both trainers, ours runs one iteration after each of Brax's (inside Brax's progress_fn),
    so that both see the same machine at nearly the same time: on a shared CPU, rates measured
    minutes apart drifted by up to 2x here, which sequential runs would put into the ratio.
    """
    calls = warmup + iterations
    results, ours, ours_s = {}, None, []
    if "ours" in trainers:
        try:
            ours = Ours(env, cfg, calls)
        except Exception as e:  # noqa: BLE001  (one trainer failing still lets the other report)
            results["ours"] = error(e)

    def ours_step():
        nonlocal ours
        if ours is None or len(ours_s) >= calls:
            return
        try:
            ours_s.append(ours.step())
        except Exception as e:  # noqa: BLE001  (caught here, so that it never reads as Brax's failure)
            results["ours"], ours = error(e), None

    if "brax" in trainers:
        try:
            sps, seconds = run_brax(env, cfg, calls, ours_step)
            results["brax"] = summary(sps[warmup:], seconds[:warmup])
        except Exception as e:  # noqa: BLE001
            results["brax"] = error(e)
    while ours is not None and len(ours_s) < calls:  # ours alone, or the rest after a Brax failure
        ours_step()
    if ours is not None:
        results["ours"] = summary([cfg.batch_size / x for x in ours_s[warmup:]], ours_s[:warmup])
    return {t: results[t] for t in trainers if t in results}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--physics", nargs="+", default=["mujoco", "mjx"], choices=["mujoco", "mjx"])
    parser.add_argument("--envs", type=int, default=256)
    parser.add_argument("--unroll", type=int, default=32, help="control steps per env per iteration")
    parser.add_argument("--minibatches", type=int, default=8)
    parser.add_argument("--epochs", type=int, default=3, help="passes over each batch (Brax: num_updates_per_batch)")
    parser.add_argument("--warmup", type=int, default=2, help="untimed iterations first (compilation)")
    parser.add_argument("--iterations", type=int, default=3, help="timed iterations")
    parser.add_argument("--trainers", nargs="+", default=["ours", "brax"], choices=["ours", "brax"])
    parser.add_argument("--quick", action="store_true", help=f"smoke-run defaults: {QUICK}")
    parser.add_argument("--rig", default=str(DEFAULT_CHARACTER))
    parser.add_argument("--motion", action="append", default=[])
    if parser.parse_known_args()[0].quick:
        parser.set_defaults(**QUICK)  # defaults only: flags given with --quick still win
    args = parser.parse_args()

    cfg = PPOConfig(num_envs=args.envs, unroll_length=args.unroll, num_minibatches=args.minibatches, num_epochs=args.epochs)
    if cfg.num_envs % cfg.num_minibatches:
        parser.error("--envs must be divisible by --minibatches (Brax's minibatches are whole unrolls)")
    if args.iterations < 1 or args.warmup < 1:
        parser.error("--iterations and --warmup must be >= 1")
    rig, motions = load(args.rig, args.motion)
    ragdoll = build_ragdoll(rig, motions)

    try:
        from brax import __version__ as brax_version
    except ImportError as e:
        brax_version = f"unimportable ({e})"
    print(f"device: {jax.devices()[0].device_kind} x{jax.device_count()}; jax {jax.__version__}, brax {brax_version}")
    print(
        f"rig {rig.name}; {cfg.num_envs} envs x {cfg.unroll_length} steps = {cfg.batch_size} env-steps per iteration, "
        f"{cfg.num_epochs} epochs x {cfg.num_minibatches} minibatches, MLPs {cfg.policy_hidden}/{cfg.value_hidden}"
    )
    print(f"env-steps/s: median (best) of {args.iterations} timed iterations after {args.warmup} untimed warm-up ones")
    ratios = {}
    for backend in args.physics:
        env = DReConEnv(ragdoll, motions, EnvConfig(physics=backend))
        results = measure(env, cfg, args.warmup, args.iterations, args.trainers)
        print(f"\n[{backend}]  {'trainer':>7s} {'env-steps/s':>12s} {'(best)':>9s}  {'warm-up s':>12s}  each timed iteration")
        for trainer, r in results.items():
            if "error" in r:
                print(f"[{backend}]  {trainer:>7s} FAILED: {r['error']}")
                continue
            best = f"({r['best']:.0f})"
            warm = " + ".join(f"{s:.1f}" for s in r["warmup_s"])
            each = " ".join(f"{x:.0f}" for x in r["rates"])
            print(f"[{backend}]  {trainer:>7s} {r['median']:12.0f} {best:>9s}  {warm:>12s}  {each}")
        if all("median" in results.get(t, {}) for t in ("ours", "brax")):
            ratios[backend] = results["ours"]["median"] / results["brax"]["median"]
            print(f"[{backend}]  ours / Brax = {ratios[backend]:.2f}x (target >= 1.0)", flush=True)
    if ratios:
        print("\nsummary: " + ", ".join(f"{b} ours/Brax {r:.2f}x" for b, r in ratios.items()))


if __name__ == "__main__":
    main()
