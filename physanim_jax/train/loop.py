"""The host side of training: build the task from a `TrainConfig`, then iterate, log and
checkpoint. Everything numeric happens in `ppo.make_trainer`'s jitted `iterate`.

Run folder layout:
  config.json            the resolved config
  checkpoints/<step>/    orbax checkpoints (step = env steps), the last `keep_checkpoints`
  metrics.jsonl, metrics.csv, tensorboard/   one row per logged iteration
  training_curves.png    `physanim plot RUN`'s figure, also written at the end of a run
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import signal
import threading
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from physanim_jax.assets import DEFAULT_CHARACTER
from physanim_jax.character import Character
from physanim_jax.checkpoints import Checkpointer, CheckpointError, RunLock
from physanim_jax.env.drecon import DReConEnv
from physanim_jax.io import atomic_write_text
from physanim_jax.ragdoll.builder import build_ragdoll
from physanim_jax.rig.loaders import load
from physanim_jax.rig.skeleton import Motion, Rig
from physanim_jax.rig.symmetry import Symmetry, with_mirrors
from physanim_jax.train import distributed
from physanim_jax.train.config import TrainConfig, to_dict
from physanim_jax.train.evaluate import EvalConfig, flat_metrics, make_tracking_evaluator, policy_actor
from physanim_jax.train.metrics import EngineLog, MetricsLogger, Progress
from physanim_jax.train.ppo import TrainState, make_trainer, state_shardings


def load_source(config: TrainConfig) -> tuple[Rig, list[Motion]]:
    """The rig and clips `config.rig` names (the bundled CMU walk when its path is None),
    followed by their mirrors when `config.rig.mirror` (see `load_source_symmetry`)."""
    rig, motions, _ = load_source_symmetry(config)
    return rig, motions


def load_source_symmetry(config: TrainConfig) -> tuple[Rig, list[Motion], Symmetry | None]:
    """`load_source` and the rig's left/right symmetry (None with `rig.mirror` off, or when the
    rig has none: then one warning on stderr and no mirrored clips)."""
    src = config.rig
    rig, motions = load(src.path or DEFAULT_CHARACTER, src.motions, scale=src.scale)
    motions, symmetry = with_mirrors(rig, motions, src.mirror, src.symmetry)
    return rig, motions, symmetry


def make_env(config: TrainConfig, rig: Rig, motions: Sequence[Motion]) -> DReConEnv:
    """The DReCon environment of `config` for this character (builds its ragdoll)."""
    return DReConEnv(build_ragdoll(rig, motions, config.ragdoll), motions, config.env)


class TrainResult(NamedTuple):
    state: TrainState
    env_steps: int
    metrics: dict
    run_dir: Path


def _check_same_task(path: str, saved: dict, config: TrainConfig) -> None:
    """Only the experiment's bookkeeping may change between a run and its resumption."""
    now = to_dict(config)
    malformed = [section for section in ("rig", "ragdoll", "env", "ppo", "experiment") if not isinstance(saved.get(section), dict)]
    if malformed:
        raise CheckpointError(path, f"its stored config is malformed: {', '.join(malformed)} is not a section")
    diffs = [
        f"{section}.{k}: {saved[section].get(k)!r} -> {v!r}"
        for section in ("rig", "ragdoll", "env", "ppo")
        for k, v in now[section].items()
        if saved[section].get(k) != v
    ]
    if saved["experiment"].get("seed") != now["experiment"]["seed"]:
        diffs.append(f"experiment.seed: {saved['experiment'].get('seed')!r} -> {now['experiment']['seed']!r}")
    if diffs:
        raise CheckpointError(
            path,
            "this run folder's checkpoint was trained with another config ("
            + "; ".join(diffs)
            + "); use a new run folder or resume=false",
        )


RenderHook = Callable[[DReConEnv, object, object], "Callable[[TrainState], np.ndarray] | None"]
"""`make_render(env, networks, experiment) -> render(state) -> image [H, W, 3] uint8` (or None:
no images): the checkpoint render `train` logs to TensorBoard beside each checkpoint. The app
wires `play.render.make_checkpoint_render` in; training itself draws nothing."""


def train(
    config: TrainConfig,
    run_dir: str | os.PathLike,
    on_iteration: Callable[[int, dict, TrainState], None] | None = None,
    make_render: RenderHook | None = None,
) -> TrainResult:
    """Train (or resume) the run in `run_dir` to `config.experiment.total_env_steps`, or until
    `config.experiment.time_budget_minutes` is spent (counted over every resumption).

    on_iteration(env_steps, metrics, state) is called after each iteration (a progress or
    evaluation hook; the state is only valid until the next iteration; an
    exception raised there stops the run, after any checkpoint being written is finished).
    make_render: the checkpoint render (`RenderHook`; None: no images).

    The run folder is locked while it trains (`RunLock`: a second trainer there is a
    CheckpointError naming the first); a non-finite loss or state stops the run with
    `TrainingDiverged`, saving nothing of it; a write the disk refuses is an OSError naming a path.
    SIGTERM or SIGUSR1 (a cluster about to stop the job) ends the iteration in progress, writes
    its checkpoint and raises `Preempted`; the same call resumes.
    """
    if config.experiment.distributed:
        distributed.initialize()
    run_dir = Path(run_dir)
    try:
        with RunLock(run_dir) if jax.process_index() == 0 else contextlib.nullcontext():
            return _train(config, run_dir, on_iteration, make_render)
    except OSError as e:
        if e.filename is None:  # a write to an open file (metrics, logs) says no path: name the folder
            raise OSError(e.errno, e.strerror, str(run_dir)) from None
        raise


def _train(config: TrainConfig, run_dir: Path, on_iteration, make_render) -> TrainResult:
    started = time.perf_counter()
    exp, ppo = config.experiment, config.ppo
    # Every process trains its share; one writes the logs (checkpoints are collective: orbax).
    lead = jax.process_index() == 0
    run_dir.mkdir(parents=True, exist_ok=True)
    rig, motions = load_source(config)
    env = make_env(config, rig, motions)
    batch = ppo.batch_size
    num_iterations = max(math.ceil(exp.total_env_steps / batch), 1)
    trainer = make_trainer(env, ppo, num_iterations)
    character = Character.of(env, motions).to_dict()
    config_dict = to_dict(config)

    distributed.meet("built")  # before the first collective (orbax's, opening the folder)
    ckpt = Checkpointer(run_dir / "checkpoints", keep=exp.keep_checkpoints)
    key = jax.random.key(exp.seed)
    if exp.resume and ckpt.latest_step() is not None:
        abstract = jax.eval_shape(trainer.init, key)
        abstract = jax.tree.map(
            lambda a, s: jax.ShapeDtypeStruct(a.shape, a.dtype, sharding=s), abstract, state_shardings(abstract, trainer.mesh)
        )
        _, saved_config, _ = ckpt.restore_metadata()
        _check_same_task(str(ckpt.directory), saved_config, config)
        step, state, _, _ = ckpt.restore(abstract)
        trained_before = float(ckpt.restore_progress(step).get("train_seconds", 0.0))
    else:
        if ckpt.latest_step() is not None:
            raise CheckpointError(
                ckpt.directory, "holds checkpoints and resume is off; use a new run folder so nothing is overwritten"
            )
        state = trainer.init(key)
        trained_before = 0.0
    if lead:  # after the resume check: a refused config never replaces the run's own
        atomic_write_text(run_dir / "config.json", json.dumps(config_dict, indent=2) + "\n")
    start = int(state.iteration)
    budget = math.inf if exp.time_budget_minutes is None else 60.0 * exp.time_budget_minutes
    evaluate = make_checkpoint_evaluation(env, trainer.networks, exp) if lead else None
    render = make_render(env, trainer.networks, exp) if make_render is not None and lead and (exp.tensorboard or exp.wandb) else None

    metrics: dict = {}
    stop = 0  # the signal that stops the run (any process's), 0 while none has
    try:
        with (
            _preemption() as caught,
            MetricsLogger(
                run_dir,
                start_step=start * batch,
                tensorboard=exp.tensorboard,
                enabled=lead,
                hparams=config_dict,
                wandb_project=exp.wandb_project if exp.wandb else None,
            ) as log,
            Progress(num_iterations * batch, initial=start * batch, enabled=exp.progress and lead) as progress,
            EngineLog(run_dir) as engine,
        ):
            # A resumed run whose budget is already spent has nothing left to do.
            for it in range(start, num_iterations if trained_before < budget else start):
                t0 = time.perf_counter()
                state, metrics = trainer.iterate(state)
                metrics = {k: float(v) for k, v in jax.device_get(metrics).items()}
                check_losses(metrics, it + 1, ckpt)
                seconds = time.perf_counter() - t0
                metrics["perf/env_steps_per_s"] = batch / seconds
                metrics["perf/iteration_s"] = seconds
                metrics["perf/engine_warnings"] = float(engine.count)
                steps = (it + 1) * batch
                trained = trained_before + time.perf_counter() - started
                # A signal arrived during this iteration (in any process): checkpoint it, then stop.
                out_of_time, stop = distributed.agree(trained >= budget, caught[0] if caught else 0)
                done = it + 1 == num_iterations or out_of_time or stop
                checkpoint = (it + 1) % exp.checkpoint_every == 0 or done
                progress_item = {"train_seconds": trained, "env_steps": steps}
                if checkpoint:
                    check_state(state, it + 1, ckpt)  # restoring refuses a non-finite state: never saved
                policy = _policy_on_host(state) if checkpoint and lead else None  # what process 0 evaluates and renders
                if checkpoint and evaluate is not None:
                    progress_item["evaluation"] = evaluate(policy)
                    metrics |= flat_metrics(progress_item["evaluation"])
                if (it + 1) % exp.log_every == 0 or done:
                    log.log(steps, metrics)
                if checkpoint and render is not None:
                    try:
                        log.image(steps, "eval/render", render(policy))
                    except RuntimeError as e:  # no offscreen OpenGL here: said once, then no more renders
                        engine.note(f"checkpoint renders are off: {e}")
                        render = None
                if checkpoint:
                    ckpt.save(steps, state, config_dict, character, progress_item)
                progress.update(batch, metrics)
                if on_iteration is not None:
                    on_iteration(steps, metrics, state)
                if out_of_time or stop:
                    break
            if stop:
                raise Preempted(stop, int(state.iteration) * batch, ckpt.directory)
            if evaluate is not None and "eval/survival" in metrics:
                # The zero-action baseline beside the last evaluation (of `policy`, this state), on the same starts: zeroed
                # weights give the deterministic policy's zero action, so nothing is compiled again.
                zero = policy.replace(params=jax.tree.map(np.zeros_like, policy.params))
                metrics |= {k.replace("eval/", "zero_action/", 1): v for k, v in flat_metrics(evaluate(zero)).items()}
    finally:
        ckpt.close()
    if exp.plot and lead:
        from physanim_jax.train.plot import plot_run

        plot_run(run_dir)
    return TrainResult(state, int(state.iteration) * batch, metrics, run_dir)


def _policy_on_host(state: TrainState) -> TrainState:
    """`state` with its policy (parameters, normaliser) as NumPy: what process 0 evaluates and
    renders alone."""
    params, norm = distributed.on_host((state.params, state.normalizer))
    return state.replace(params=params, normalizer=norm)


PREEMPTION_SIGNALS = (signal.SIGTERM, signal.SIGUSR1)
"""What a cluster sends before it stops a job: SLURM sends SIGTERM at a preemption or the time
limit, and SIGUSR1 ahead of it when asked (`#SBATCH --signal=USR1@120`)."""


class Preempted(Exception):
    """Training stopped on a signal, its checkpoint written (`step`); the same command resumes.
    `EXIT_STATUS` is what `physanim train` exits with: 75, sysexits' EX_TEMPFAIL ("try again"),
    a status a launcher's requeue rule can match."""

    EXIT_STATUS = 75

    def __init__(self, signum: int, step: int, directory):
        self.signum, self.step = signum, step
        name = signal.Signals(signum).name
        super().__init__(f"stopped by {name} after step {step:,}, its checkpoint written in {directory}; the same command resumes the run")


@contextlib.contextmanager
def _preemption():
    """A list that `PREEMPTION_SIGNALS` append to while training, the previous handlers put back
    after. Python runs handlers in the main thread only: elsewhere (a thread of the caller's) no
    handler is installed and the list stays empty."""
    caught: list[int] = []
    if threading.current_thread() is not threading.main_thread():
        yield caught
        return
    previous = {s: signal.signal(s, lambda signum, frame: caught.append(signum)) for s in PREEMPTION_SIGNALS}
    try:
        yield caught
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)


class TrainingDiverged(FloatingPointError):
    """Training met a non-finite loss or state: one line naming it and the last good checkpoint."""

    def __init__(self, iteration: int, what: str, ckpt: Checkpointer):
        ckpt.wait()  # a save in flight is the last good checkpoint once it lands
        last = ckpt.latest_step()
        kept = "no checkpoint was saved yet" if last is None else f"the last good checkpoint is step {last} in {ckpt.directory}"
        super().__init__(
            f"training diverged at iteration {iteration}: {what}; stopped without saving it, {kept} "
            "(a lower ppo.learning_rate or ppo.max_grad_norm may help)"
        )


def check_losses(metrics: dict[str, float], iteration: int, ckpt: Checkpointer) -> None:
    """Raise `TrainingDiverged` when a loss of the iteration's (host) metrics is not finite:
    the parameters it updated are then NaN too. (Episode figures may be NaN: no episode ended.)"""
    bad = next((k for k, v in metrics.items() if k.startswith("loss/") and not math.isfinite(v)), None)
    if bad is not None:
        raise TrainingDiverged(iteration, f"{bad} is {metrics[bad]}", ckpt)


@jax.jit
def _finite_leaves(tree) -> list[jax.Array]:
    return [jnp.all(jnp.isfinite(x)) for x in jax.tree.leaves(tree) if jnp.issubdtype(x.dtype, jnp.floating)]


def check_state(state: TrainState, iteration: int, ckpt: Checkpointer) -> None:
    """Raise `TrainingDiverged` naming the first state field holding a NaN or infinity (one
    reduction per array, on the device; called before each save, as restoring refuses such a state)."""
    finite = jax.device_get(_finite_leaves(state))
    if all(finite):
        return
    floating = [(path, x) for path, x in jax.tree_util.tree_flatten_with_path(state)[0] if jnp.issubdtype(x.dtype, jnp.floating)]
    raise TrainingDiverged(iteration, f"the state's {jax.tree_util.keystr(floating[finite.index(False)][0])} is not finite", ckpt)


def make_checkpoint_evaluation(env: DReConEnv, networks, exp) -> Callable[[TrainState], dict] | None:
    """The small, fixed tracking evaluation a run logs at each checkpoint (None when
    `exp.eval_starts` is 0): `evaluate(state) -> {clip: figures}`, compiled once."""
    if exp.eval_starts <= 0:
        return None
    evaluate = make_tracking_evaluator(env, EvalConfig(starts=exp.eval_starts, horizon_seconds=exp.eval_horizon_seconds))
    act = policy_actor(networks)
    return lambda state: evaluate(act, (state.params, state.normalizer), seed=exp.seed)
