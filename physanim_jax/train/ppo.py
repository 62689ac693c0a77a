"""PPO as pure functions: `make_trainer(env, config, num_iterations) -> Trainer(init, iterate)`.

`iterate` is one whole PPO iteration as two jitted calls, dispatched back to back with no host
work between them: `collect`, a `lax.scan` rollout of the batched, auto-resetting environment,
then `update`: GAE, `num_epochs` x `num_minibatches` SGD steps as nested scans, and the
normaliser update. Two programs, not one, because JAX writes no persistent-cache entry for a
program with a host callback (the C engine's): the update has none, so with a compilation cache
every later run of the same networks and batch loads it instead of compiling it (a tiny test
iteration: 5 of its 14 s of compilation). The host loop (`loop.py`) only logs and checkpoints
between iterations.

Data parallel: the environment batch is sharded over every device (a 1-D mesh, axis "data");
parameters, optimiser state and the normaliser are replicated. Under `jit`, XLA inserts the
cross-device reductions (gradient means, normaliser sums), so one device is the degenerate case
of the same program, and several processes work the same once `jax.distributed` has made their
devices one global mesh (`train/distributed.py`). With the C engine the environments' reset
and step run under `shard_map`, each device on its own shard: left to `jit`, its host callback
would gather every environment onto one device of one process. MJX is left to `jit` (under
`shard_map` its step deadlocked on two CPU devices of one process).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax import struct
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from physanim_jax.env.base import Env
from physanim_jax.env.wrappers import AutoReset, Batched
from physanim_jax.train import losses, normalizer
from physanim_jax.train import networks as nets
from physanim_jax.train.config import PPOConfig
from physanim_jax.train.schedules import LR_SCHEDULES
from physanim_jax.train.unroll import Step, unroll


class TrainState(struct.PyTreeNode):
    """Everything a run needs to continue exactly: learned parameters, Adam's moments and step
    count (which drives the learning-rate schedule), the observation statistics, every
    environment's state, the running episode tallies, the key, the iteration counter, and the
    failure-weighted start statistics (`env.starts.StartStats`, shared by every environment;
    None when the env has no `start_sampler`), so checkpoints resume them exactly."""

    params: nets.Params
    opt_state: Any
    normalizer: normalizer.NormalizerState
    env_state: Any
    episode_return: jax.Array
    episode_length: jax.Array
    key: jax.Array
    iteration: jax.Array
    start_stats: Any = None


class Trainer(NamedTuple):
    """init(key) -> TrainState; iterate(TrainState) -> (TrainState, metrics: dict of scalars),
    which is update(state, collect(state)); collect(TrainState) -> rollout: the iteration's
    rollout ((env states, episode tallies) after it, its transitions [T, B]); update(TrainState,
    rollout) -> (TrainState, metrics): the learning from it. init, collect and update are jitted;
    `iterate` and `update` donate the state."""

    init: Callable[[jax.Array], TrainState]
    iterate: Callable[[TrainState], tuple[TrainState, dict]]
    collect: Callable[[TrainState], tuple]
    update: Callable[[TrainState, tuple], tuple[TrainState, dict]]
    networks: nets.Networks
    mesh: Mesh


class Transition(NamedTuple):
    """One rollout step, [B, ...] (stacked to [T, B, ...] by the scan)."""

    obs: jax.Array
    action: jax.Array
    log_prob: jax.Array
    reward: jax.Array
    termination: jax.Array
    truncation: jax.Array
    metrics: dict
    episode_return: jax.Array
    episode_length: jax.Array
    start_bin: Any = None
    """[B] the start sampler's bin each environment stepped from (None without a sampler)."""


def make_optimizer(config: PPOConfig, num_iterations: int) -> optax.GradientTransformation:
    """Global-norm clipping then Adam, with the configured learning-rate schedule; the step size
    is an injected hyperparameter (`learning_rate`), so it is logged and "adaptive" can set it."""
    num_updates = max(num_iterations * config.num_epochs * config.num_minibatches, 1)
    lr = LR_SCHEDULES[config.lr_schedule].step_size(config.learning_rate, num_updates)
    return optax.chain(optax.clip_by_global_norm(config.max_grad_norm), optax.inject_hyperparams(optax.adam)(lr, eps=1e-5))


ADAPTIVE_LR_RANGE = (1e-6, 1e-2)


def adapt_learning_rate(opt_state, approx_kl: jax.Array, config: PPOConfig):
    """The "adaptive" schedule (rsl_rl's, from legged_gym): before each SGD step, the step size
    shrinks by 1.5x when the minibatch's KL from the rollout policy exceeds twice `desired_kl`
    and grows by 1.5x when it is under half, within `ADAPTIVE_LR_RANGE`."""
    hyper = opt_state[1].hyperparams
    lr = hyper["learning_rate"]
    lr = jnp.where(approx_kl > 2.0 * config.desired_kl, lr / 1.5, jnp.where(approx_kl < 0.5 * config.desired_kl, lr * 1.5, lr))
    hyper = hyper | {"learning_rate": jnp.clip(lr, *ADAPTIVE_LR_RANGE).astype(hyper["learning_rate"].dtype)}
    return (opt_state[0], opt_state[1]._replace(hyperparams=hyper), *opt_state[2:])


def learning_rate(opt_state) -> jax.Array:
    """The optimiser's current step size."""
    return opt_state[1].hyperparams["learning_rate"]


def make_mesh(num_envs: int) -> Mesh:
    """A 1-D mesh over every device (all hosts' once `jax.distributed` is initialised)."""
    devices = jax.devices()
    if num_envs % len(devices):
        raise ValueError(f"num_envs ({num_envs}) must be divisible by the number of devices ({len(devices)})")
    return Mesh(np.asarray(devices), ("data",))


def state_shardings(state: TrainState, mesh: Mesh) -> TrainState:
    """Environment states and episode tallies split along their batch axis; the rest replicated."""
    data = NamedSharding(mesh, PartitionSpec("data"))
    replicated = NamedSharding(mesh, PartitionSpec())
    shardings = jax.tree.map(lambda _: replicated, state)
    batched = lambda tree: jax.tree.map(lambda _: data, tree)
    return shardings.replace(
        env_state=batched(state.env_state),
        episode_return=batched(state.episode_return),
        episode_length=batched(state.episode_length),
    )


def make_trainer(env: Env, config: PPOConfig, num_iterations: int) -> Trainer:
    """PPO on `env` (an unbatched `base.Env`, such as `DReConEnv`), batched and auto-reset here. `num_iterations` sets the schedule's length.

    An env with a `start_sampler` (`DReConEnv` with `env.failure_starts` on) restarts its
    episodes from the sampler's failure-weighted distribution, computed from `TrainState.start_stats`
    at the start of each iteration, and the iteration's steps and failures update those statistics."""
    sampler = getattr(env, "start_sampler", None)
    networks = nets.make_networks(env.observation_size, env.action_size, config)
    optimizer = make_optimizer(config, num_iterations)
    mesh = make_mesh(config.num_envs)
    on_host = getattr(getattr(env, "physics", None), "on_host", False)
    batched = Batched(AutoReset(env), mesh if on_host else None)
    B, T, M = config.num_envs, config.unroll_length, config.num_minibatches

    def init_state(key):
        k_params, k_env, key = jax.random.split(key, 3)
        params = networks.init(k_params)
        return TrainState(
            params=params,
            opt_state=optimizer.init(params),
            normalizer=normalizer.init(networks.observation_size),
            env_state=batched.reset(k_env, B),
            episode_return=jnp.zeros(B, jnp.float32),
            episode_length=jnp.zeros(B, jnp.float32),
            key=key,
            iteration=jnp.zeros((), jnp.int32),
            start_stats=None if sampler is None else sampler.init(),
        )

    def rollout(ts: TrainState, key, start_weights=None):
        def sample(obs, k):
            mean, log_std = networks.policy(ts.params, ts.normalizer, obs)
            return mean + jnp.exp(log_std) * jax.random.normal(k, mean.shape), (mean, log_std)

        def record(tallies, s: Step):
            ep_ret, ep_len = tallies
            nxt, (mean, log_std) = s.next, s.extras
            ep_ret = ep_ret + nxt.reward
            ep_len = ep_len + 1.0
            transition = Transition(
                obs=s.state.obs,
                action=s.action,
                log_prob=nets.gaussian_log_prob(mean, log_std, s.action),
                reward=nxt.reward,
                termination=nxt.terminated,
                truncation=nxt.truncated,
                metrics=nxt.metrics,
                episode_return=ep_ret,
                episode_length=ep_len,
                start_bin=None if sampler is None else jax.vmap(env.start_bin)(s.state),
            )
            keep = 1.0 - nxt.done
            return (ep_ret * keep, ep_len * keep), transition

        step = lambda state, action, _: batched.step(state, action, start_weights)
        tallies = (ts.episode_return, ts.episode_length)
        env_state, tallies, transitions = unroll(step, sample, ts.env_state, (jax.random.split(key, T), None), record=record, totals=tallies)
        return (env_state, *tallies), transitions

    def sgd_step(carry, batch: losses.Batch):
        params, opt_state, norm = carry
        grads, metrics = jax.grad(losses.ppo_loss, has_aux=True)(params, norm, batch, networks, config)
        if LR_SCHEDULES[config.lr_schedule].adapts:
            opt_state = adapt_learning_rate(opt_state, metrics["loss/approx_kl"], config)
        metrics = metrics | {"policy/learning_rate": learning_rate(opt_state)}  # the mean over the iteration's steps is logged
        updates, opt_state = optimizer.update(grads, opt_state, params)
        return (optax.apply_updates(params, updates), opt_state, norm), metrics

    def epoch(carry, key, data: losses.Batch):
        perm = jax.random.permutation(key, T * B)
        minibatches = jax.tree.map(lambda x: jnp.reshape(x[perm], (M, -1) + x.shape[1:]), data)
        return jax.lax.scan(sgd_step, carry, minibatches)

    def collect(ts: TrainState):
        """The iteration's rollout: ((env states, episode tallies) after it, its transitions [T, B])."""
        k_roll = jax.random.split(ts.key, 3)[1]
        return rollout(ts, k_roll, None if sampler is None else sampler.weights(ts.start_stats))

    def update(ts: TrainState, collected: tuple):
        key, _, k_sgd = jax.random.split(ts.key, 3)
        start_weights = None if sampler is None else sampler.weights(ts.start_stats)
        (env_state, ep_ret, ep_len), tr = collected
        # The update trains the policy that collected the rollout, normaliser included; the
        # rollout's statistics are merged only afterwards, so a moving normaliser never shows
        # up as a policy step (KL, clip fraction) nor trips the adaptive step size.
        norm = ts.normalizer
        values = networks.value(ts.params, norm, tr.obs)
        bootstrap = networks.value(ts.params, norm, env_state.obs)
        reward = tr.reward * config.reward_scaling
        adv, target = losses.compute_gae(
            reward, values, bootstrap, tr.termination, tr.truncation, config.gamma, config.gae_lambda
        )
        flat = lambda x: jnp.reshape(x, (T * B,) + x.shape[2:])
        data = losses.Batch(flat(tr.obs), flat(tr.action), flat(tr.log_prob), flat(adv), flat(target))
        carry = (ts.params, ts.opt_state, norm)
        carry, loss_metrics = jax.lax.scan(lambda c, k: epoch(c, k, data), carry, jax.random.split(k_sgd, config.num_epochs))
        params, opt_state, _ = carry
        norm = normalizer.update(norm, tr.obs) if config.normalize_observations else norm
        extra = {}
        start_stats = ts.start_stats
        if sampler is not None:
            start_stats = sampler.update(start_stats, tr.start_bin, tr.termination)
            extra = {"starts/max_probability": jnp.max(start_weights)}  # the most-weighted bin's share of the resets
        new = ts.replace(
            params=params, opt_state=opt_state, normalizer=norm, env_state=env_state, episode_return=ep_ret, episode_length=ep_len,
            key=key, iteration=ts.iteration + 1, start_stats=start_stats,
        )  # fmt: skip
        return new, rollout_metrics(tr, values, target) | jax.tree.map(jnp.mean, loss_metrics) | extra | {
            "policy/std": jnp.mean(jnp.exp(params.policy.log_std))
        }

    abstract = jax.eval_shape(init_state, jax.random.key(0))
    shardings = state_shardings(abstract, mesh)
    replicated = NamedSharding(mesh, PartitionSpec())
    # The rollout as `collect` leaves it: env states and tallies as in the TrainState, every
    # transition [T, B, ...] split along B (one sharding for the whole subtree: a prefix).
    steps = NamedSharding(mesh, PartitionSpec(None, "data"))
    rollout_shardings = ((shardings.env_state, shardings.episode_return, shardings.episode_length), steps)
    collect_jit = jax.jit(collect, in_shardings=(shardings,), out_shardings=rollout_shardings)
    update_jit = jax.jit(update, in_shardings=(shardings, rollout_shardings), out_shardings=(shardings, replicated), donate_argnums=0)
    return Trainer(
        init=jax.jit(init_state, out_shardings=shardings),
        iterate=lambda ts: update_jit(ts, collect_jit(ts)),
        collect=collect_jit,
        update=update_jit,
        networks=networks,
        mesh=mesh,
    )


def rollout_metrics(tr: Transition, values: jax.Array, targets: jax.Array) -> dict:
    """Per-iteration diagnostics from a [T, B] rollout: the mean reward and each logged env
    metric (reward terms, termination and truncation flags, per step), finished episodes'
    mean return and length (NaN when none finished), the termination rate (failures per
    step), and the value function's explained variance. Env metrics named "episode/..." (e.g.
    the pushes an episode received) are means over the episodes that finished, read at their
    last step."""
    done = tr.termination + tr.truncation
    finished = jnp.sum(done)
    per_episode = lambda x: jnp.where(finished > 0, jnp.sum(x * done) / jnp.maximum(finished, 1.0), jnp.nan)
    var = jnp.var(targets)
    out = {
        "rollout/reward": jnp.mean(tr.reward),
        "rollout/termination_rate": jnp.mean(tr.termination),
        "episode/return": per_episode(tr.episode_return),
        "episode/length": per_episode(tr.episode_length),
        "episode/count": finished,
        "value/explained_variance": jnp.where(var > 0, 1.0 - jnp.var(targets - values) / jnp.maximum(var, 1e-12), jnp.nan),
    }
    return out | {k: per_episode(v) if k.startswith("episode/") else jnp.mean(v) for k, v in tr.metrics.items()}
