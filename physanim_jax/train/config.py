"""Typed training configs, mirrored by the Hydra YAML in `configs/` (same names, same defaults).

`TrainConfig` is the whole run: which character (`RigSource`), how its ragdoll is built
(`RagdollConfig`), the environment (`EnvConfig`), PPO (`PPOConfig`) and the run's bookkeeping
(`ExperimentConfig`). `to_dict` / `from_dict` convert to and from plain JSON-able dicts (what
Hydra composes and what a checkpoint stores); unknown keys are errors, not silently dropped.
"""

from __future__ import annotations

import dataclasses
import types
import typing
from typing import Any

from physanim_jax.checks import (
    COUNT,
    FRACTION,
    MAX_BATCH,
    MAX_NUM_ENVS,
    MAX_STARTS,
    NON_NEGATIVE,
    POSITIVE,
    SECONDS,
    Range,
    check_fields,
    did_you_mean,
)
from physanim_jax.env.config import EnvConfig
from physanim_jax.ragdoll.config import RagdollConfig
from physanim_jax.train.activations import ACTIVATIONS as ACTIVATION_TABLE
from physanim_jax.train.schedules import LR_SCHEDULES


@dataclasses.dataclass(frozen=True)
class RigSource:
    """Where the character comes from."""

    path: str | None = None
    """BVH, USD, FBX, glTF or DeepMimic character file; None: the bundled CMU walk."""
    motions: tuple[str, ...] = ()
    """Extra clips of the same rig (required for a DeepMimic character)."""
    scale: float | None = None
    """Metres per file unit; None reads it from the file or guesses it from the height."""
    mirror: bool = True
    """Every clip also comes mirrored left for right (`<name>_mirror`, after the originals) for
    playback, the state machine and the motion-matching database; the ragdoll's DoF and limits
    are then taken over both, so it is symmetric. A rig without a left/right symmetry warns once
    and goes on unmirrored (`rig.symmetry`: README, "Symmetry and mirrored clips")."""
    symmetry: tuple[str, ...] = ()
    """Left/right joint pairs "LEFT=RIGHT" for rigs whose joint names do not say their side
    (`rig.symmetry.find_symmetry`), quoted on a command line: 'rig.symmetry=["Arm_1=Arm_2"]';
    the pairs found from the names fill in the rest."""


PPO_RANGES = {
    **dict.fromkeys(("num_envs", "unroll_length", "num_minibatches", "num_epochs", "policy_hidden", "value_hidden"), COUNT),
    # Adam's step size: above 1 every update overshoots, and nan or inf reach the weights at once.
    "learning_rate": Range(0, 1, open_low=True),
    **dict.fromkeys(("desired_kl", "clip_epsilon", "max_grad_norm", "observation_clip", "reward_scaling"), POSITIVE),
    **dict.fromkeys(("gamma", "gae_lambda"), FRACTION),
    **dict.fromkeys(("entropy_cost", "value_cost"), NON_NEGATIVE),
    "init_log_std": Range(-20, 5),
}
"""The numbers each `PPOConfig` field takes (`checks.check_fields`)."""


@dataclasses.dataclass(frozen=True)
class PPOConfig:
    """PPO's settings: the recipe that tracks (README: "The default recipe"). Where they differ
    from the system we implement (ML-Agents there: 2x512 networks, learning rate 1e-4 decaying
    linearly, gamma 0.99, entropy coefficient 9e-3, initial std about 1; `configs/ppo/paper.yaml`),
    each field says why. Shared with it: lambda 0.95, clip 0.2, 3 epochs; the batch is
    num_envs x unroll_length (8192, ML-Agents' buffer is 20480) split into `num_minibatches`.
    """

    num_envs: int = 256
    """Environments stepped in parallel (the batch axis, sharded over devices)."""
    unroll_length: int = 32
    """Control steps each environment runs per iteration (rollout length T)."""
    num_minibatches: int = 8
    """Minibatches per epoch, drawn by shuffling the iteration's num_envs x unroll_length
    transitions; that batch size must be divisible by it."""
    num_epochs: int = 3
    """Passes over each iteration's batch."""
    learning_rate: float = 1e-4
    """Adam's initial step size (the "adaptive" schedule moves it)."""
    lr_schedule: str = "adaptive"
    """"linear": decays to 0 over the run's updates (ML-Agents' default); "constant";
    "adaptive": kept near `desired_kl` (rsl_rl's rule, see `ppo.adapt_learning_rate`)."""
    desired_kl: float = 0.02
    """The KL per SGD step the "adaptive" schedule aims at (rsl_rl's is 0.01; the README's
    defaults table says why not here)."""
    gamma: float = 0.95
    """Discount (DeepMimic's: a 0.7 s horizon at 30 Hz is what balance needs; 0.99 values 3 s)."""
    gae_lambda: float = 0.95
    """GAE's lambda."""
    clip_epsilon: float = 0.2
    """PPO's ratio clip."""
    entropy_cost: float = 0.0
    """Weight of the entropy bonus, on the entropy per action dimension (ML-Agents' beta; its
    9e-3 is in configs/ppo/paper.yaml). 0: exploration stays near `init_log_std`, as in the
    tracking systems that fix their noise (DeepMimic, MimicKit, ProtoMotions)."""
    value_cost: float = 0.5
    """Weight of the value loss."""
    max_grad_norm: float = 0.5
    """Global gradient-norm clip."""
    policy_hidden: tuple[int, ...] = (256, 256)
    """Hidden layer sizes of the policy MLP (the paper's 2x512: the README's defaults table)."""
    value_hidden: tuple[int, ...] = (256, 256)
    """Hidden layer sizes of the value MLP."""
    activation: str = "elu"
    """Hidden activation: "elu", "tanh", "relu" or "swish" (ONNX export maps each one)."""
    init_log_std: float = -1.6
    """Initial log standard deviation of the Gaussian policy (state-independent, learned): std
    0.2, in action units before smoothing and the residual scale (about 0.02 rad on the PD
    targets), near DeepMimic's and MimicKit's 0.05 rad; more noise (smoothing 0.5) learned slower."""
    normalize_observations: bool = True
    """Running mean/std normalisation of observations (part of the policy, so export carries it)."""
    observation_clip: float = 5.0
    """Normalised observations are clipped to +-this (ML-Agents' convention)."""
    normalize_advantages: bool = True
    """Standardise advantages per minibatch."""
    reward_scaling: float = 1.0
    """Rewards are multiplied by this before GAE."""

    @property
    def batch_size(self) -> int:
        """Transitions per iteration."""
        return self.num_envs * self.unroll_length

    def __post_init__(self):
        check_fields(self, "ppo", PPO_RANGES)
        if self.num_envs > MAX_NUM_ENVS:
            raise ValueError(
                f"ppo.num_envs must be at most {MAX_NUM_ENVS:,}, got {self.num_envs:,}: each environment holds a whole physics "
                "state and its rollout (tens of KB), so more fits no device's memory"
            )
        if self.batch_size > MAX_BATCH:
            raise ValueError(
                f"ppo.num_envs x ppo.unroll_length must be at most {MAX_BATCH:,} transitions, got {self.batch_size:,}: "
                "each stores its observation (about 1 KB), so more fits no device's memory"
            )
        if self.batch_size % self.num_minibatches:
            raise ValueError(
                f"num_envs x unroll_length ({self.batch_size}) must be divisible by num_minibatches ({self.num_minibatches})"
            )
        if self.lr_schedule not in LR_SCHEDULES:
            raise ValueError(f"lr_schedule must be one of {list(LR_SCHEDULES)}, got {self.lr_schedule!r}")
        if self.activation not in ACTIVATIONS:
            raise ValueError(f"activation must be one of {ACTIVATIONS}, got {self.activation!r}")


ACTIVATIONS = tuple(ACTIVATION_TABLE)
"""The activation names `PPOConfig` accepts: the keys of `train.activations.ACTIVATIONS`."""


EXPERIMENT_RANGES = {
    # keep_checkpoints 0 would have orbax delete every checkpoint, the last one too.
    **dict.fromkeys(("total_env_steps", "checkpoint_every", "keep_checkpoints", "log_every"), COUNT),
    "time_budget_minutes": POSITIVE,
    "eval_starts": Range(0, MAX_STARTS, integer=True),
    "eval_horizon_seconds": SECONDS,
    "render_seconds": Range(0, 60, unit="seconds"),
}
"""The numbers each `ExperimentConfig` field takes (`checks.check_fields`)."""


@dataclasses.dataclass(frozen=True)
class ExperimentConfig:
    """The run's length, seed and bookkeeping."""

    name: str = "default"
    """Run name: Hydra's run folder is runs/<name>/<overrides>, so the same command resumes."""
    seed: int = 0
    """Seeds everything: parameters, environments, minibatch shuffles."""
    total_env_steps: int = 10_000_000
    """Environment (control) steps to train for, rounded up to whole iterations."""
    time_budget_minutes: float | None = None
    """Also stop once this many minutes of wall-clock time have been spent training (setup and
    compilation included), whichever of the two comes first; a resumed run continues the count.
    None: no time limit."""
    checkpoint_every: int = 50
    """Save a checkpoint every this many iterations (and always at the end)."""
    keep_checkpoints: int = 3
    """Keep the last this many checkpoints."""
    eval_starts: int = 4
    """At each checkpoint, evaluate the deterministic policy from this many evenly spaced start
    frames per clip (`eval/*` metrics, see `train.evaluate`); 0: no evaluation."""
    eval_horizon_seconds: float = 10.0
    """Episode length of those evaluations."""
    render_seconds: float = 2.0
    """With TensorBoard on, also render this many seconds of the first clip from its first frame
    with the policy at each checkpoint, as a strip of frames (`eval/render`: reference left,
    simulation right); 0: none. Needs offscreen OpenGL; without it the run says so once in
    engine.log and goes on."""
    log_every: int = 1
    """Write metrics every this many iterations."""
    resume: bool = True
    """Continue from the run folder's latest checkpoint when there is one."""
    progress: bool = True
    """Show a live progress bar (env-steps/s, time left)."""
    tensorboard: bool = True
    """Also write TensorBoard event files (metrics.jsonl and metrics.csv are always written)."""
    wandb: bool = False
    """Also log to Weights & Biases (the `tracking` extra): the same scalars against env steps,
    the checkpoint renders and the config. W&B's own environment variables choose where
    (`WANDB_MODE=offline` keeps the run in run_dir/wandb for `wandb sync`; `WANDB_ENTITY`); a
    resumed run continues its W&B run."""
    wandb_project: str = "physanim-jax"
    """The W&B project the run logs to."""
    plot: bool = True
    """Write training_curves.png at the end of the run."""
    distributed: bool = False
    """Join the other processes of one run first (`train/distributed.py`: from JAX_COORDINATOR_ADDRESS,
    JAX_NUM_PROCESSES and JAX_PROCESS_ID, or the cluster JAX detects: SLURM, Open MPI); only
    process 0 logs and plots."""

    def __post_init__(self):
        check_fields(self, "experiment", EXPERIMENT_RANGES)


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """A whole training run."""

    rig: RigSource = RigSource()
    ragdoll: RagdollConfig = RagdollConfig()
    env: EnvConfig = EnvConfig()
    ppo: PPOConfig = PPOConfig()
    experiment: ExperimentConfig = ExperimentConfig()


def to_dict(config: Any) -> dict:
    """A dataclass config as nested plain dicts/lists (JSON-able)."""

    def plain(v):
        if dataclasses.is_dataclass(v):
            return {f.name: plain(getattr(v, f.name)) for f in dataclasses.fields(v)}
        if isinstance(v, (tuple, list)):
            return [plain(x) for x in v]
        return v

    return plain(config)


def from_dict(cls: type, data: dict, where: str = "") -> Any:
    """`cls` from nested dicts (as `to_dict` writes or Hydra composes); missing keys take
    their defaults, unknown keys raise `ValueError` naming them."""
    if not isinstance(data, dict):
        raise ValueError(f"config {where or cls.__name__}: expected a mapping, got {type(data).__name__}")
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - names)
    if unknown:
        raise ValueError(f"config {where or cls.__name__}: unknown keys {unknown}; known: {sorted(names)}")
    return cls(**{k: _convert(hints[k], v, f"{where}.{k}" if where else k) for k, v in data.items()})


def check_key(key: str) -> None:
    """Raise ValueError("unknown key ppo.learning_rat; did you mean ppo.learning_rate?") when the
    dotted `key` names no `TrainConfig` section or field (the closest names by `difflib`)."""
    cls, parts = TrainConfig, key.split(".")
    for i, part in enumerate(parts):
        if not dataclasses.is_dataclass(cls):
            return  # an item of a list or a plain value: the schema's to judge
        names = [f.name for f in dataclasses.fields(cls)]
        if part not in names:
            where, rest = ".".join(parts[:i]), ".".join(parts[i + 1 :])
            hint = did_you_mean(part, names, f"{where}." if where else "", f".{rest}" if rest else "")
            hint = hint or f" ({where or 'the config'} has no such field)"
            raise ValueError(f"unknown key {key}{hint}")
        cls = typing.get_type_hints(cls)[part]


def _convert(hint: Any, value: Any, where: str) -> Any:
    if dataclasses.is_dataclass(hint):
        return from_dict(hint, value, where)
    origin = typing.get_origin(hint)
    if origin is tuple:
        if isinstance(value, (str, bytes, dict)) or not hasattr(value, "__iter__"):
            raise ValueError(f"config {where}: expected a list, got {value!r}")
        item = typing.get_args(hint)[0]
        return tuple(_convert(item, v, where) for v in value)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(hint) if a is not type(None)]
        return None if value is None else _convert(args[0], value, where)
    if hint in (float, int) and isinstance(value, bool):
        raise ValueError(f"config {where}: expected a number, got {value!r}")
    if hint is float and isinstance(value, int):
        return float(value)
    return value
