"""The Hydra application behind `experiments/train.py` and `physanim train`.

The YAML ships inside the package, in `physanim_jax/configs/` (a checkout's top-level `configs/`
is a link to it: one copy, two paths), so an installed wheel trains as an editable checkout
does. It mirrors `TrainConfig` (one group per section: rig, ragdoll, env, ppo, experiment) and
is checked against it: the dataclass is registered as the schema, so a misspelt key or a wrong
type is an error before anything runs.

Your own presets: run from a folder holding `configs/<group>/<name>.yaml` (e.g.
`configs/ppo/big.yaml`, only the keys it changes) and `ppo=big` selects it. That folder is
appended to Hydra's search path, so a preset named like a bundled one is not used: give it a
name of its own.
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

CONFIG_DIR = Path(__file__).resolve().parents[1] / "configs"
"""The bundled configs (package data: `physanim_jax/configs/`, installed with the package)."""

USER_CONFIG_DIR = Path("configs")
"""The working folder's own presets, searched after the bundled ones when the folder exists."""


def _task(cfg) -> float:
    from hydra.core.hydra_config import HydraConfig
    from omegaconf import OmegaConf

    from physanim_jax.train.config import TrainConfig, from_dict
    from physanim_jax.train.loop import train

    from physanim_jax.checkpoints import CheckpointError, quiet_teardown
    from physanim_jax.rig import RigImportError

    try:
        # Inside the try: a value the dataclass refuses (an unknown reward, say) is the same one line.
        config = from_dict(TrainConfig, OmegaConf.to_container(cfg, resolve=True))
        result = train(config, HydraConfig.get().runtime.output_dir)
    except (RigImportError, CheckpointError, OSError, ValueError) as e:
        # The same one line and exit status as every other command, not Hydra's traceback.
        quiet_teardown()
        print(f"physanim train: error: {e}", file=sys.stderr)
        raise SystemExit(2) from None
    print(closing_summary(result))
    ret = result.metrics.get("episode/return", math.nan)
    # A sweeper minimises or maximises what the task returns: the last iteration's mean return.
    return ret


def closing_summary(result) -> str:
    """The lines a finished `physanim train` prints under its progress bar."""
    from physanim_jax.train.metrics import ENGINE_LOG_NAME

    m = result.metrics
    lines = [f"trained {result.env_steps:,} env steps; run folder {result.run_dir}"]
    episode = ", ".join(
        f"{label} {m[key]:.4g}" for key, label in (("episode/length", "episode length"), ("episode/return", "return")) if math.isfinite(m.get(key, math.nan))
    )
    if episode:
        lines.append(f"last iteration: {episode}")
    if "eval/survival" in m:
        lines.append(
            f"evaluation: survival {100 * m['eval/survival']:.0f}%, {m['eval/seconds_survived']:.1f} s alive, "
            f"position error {m['eval/position_error_cm']:.1f} cm"
        )
    warnings = int(m.get("perf/engine_warnings", 0))
    if warnings:
        lines.append(f"{warnings} MuJoCo warning(s) in {Path(result.run_dir) / ENGINE_LOG_NAME} (diverged episodes end as failures)")
    return "\n".join(lines)


MAX_RUN_NAME = 120
"""Characters of a run folder's name: file systems refuse names over 255 bytes, and a run with a
dozen overrides (the tests' tiny runs) passed that."""


def run_name(overrides: str) -> str:
    """A run folder's name from Hydra's `override_dirname`: one folder level (a path in an
    override, `rig.path=/data/hero.bvh`, would nest one folder per segment: its slashes become
    underscores), at most `MAX_RUN_NAME` characters (a longer name is cut and ends in a hash of
    the whole, so different runs never share a folder and the same command finds its run again)."""
    import hashlib

    name = overrides.replace("/", "_").replace("\\", "_")
    if len(name) <= MAX_RUN_NAME:
        return name
    digest = hashlib.sha1(name.encode("utf-8")).hexdigest()[:10]
    return f"{name[: MAX_RUN_NAME - 11]}-{digest}"


def schema():
    """`TrainConfig` as an OmegaConf node Hydra can merge the groups and overrides into (frozen
    dataclasses make read-only nodes, so every node is made writable; the types still hold)."""
    from omegaconf import DictConfig, OmegaConf

    from physanim_jax.train.config import TrainConfig

    def writable(node):
        OmegaConf.set_readonly(node, False)
        if isinstance(node, DictConfig):
            for key in node:
                writable(node._get_node(key))

    node = OmegaConf.structured(TrainConfig)
    writable(node)
    return node


def user_search_path(argv: list[str]) -> list[str]:
    """The Hydra override that appends the working folder's `configs/` to the search path, when
    it has one of its own (a checkout's root has the bundled one itself) and `argv` sets none."""
    user = USER_CONFIG_DIR.resolve()
    if not user.is_dir() or user == CONFIG_DIR or any(a.lstrip("+~").startswith("hydra.searchpath=") for a in argv):
        return []
    shadowed = sorted(str(p.relative_to(user)) for p in user.rglob("*.yaml") if (CONFIG_DIR / p.relative_to(user)).is_file())
    if shadowed:
        print(
            f"physanim train: warning: {', '.join(shadowed)} in {user} not used: the bundled presets of those names come first",
            file=sys.stderr,
        )
    quoted = str(user).replace("'", "\\'")  # Hydra's quoted strings escape only quotes
    return [f"hydra.searchpath=['file://{quoted}']"]


def main(argv: list[str] | None = None) -> int:
    """Run Hydra on `argv` (default: the process's arguments), e.g. `experiment=smoke -m ppo.learning_rate=1e-4,3e-4`."""
    import hydra
    from hydra.core.config_store import ConfigStore

    if not (CONFIG_DIR / "train.yaml").is_file():
        print(f"physanim train: error: {CONFIG_DIR / 'train.yaml'} not found (the package was installed without its configs)", file=sys.stderr)
        return 2
    from omegaconf import OmegaConf

    ConfigStore.instance().store(name="train_schema", node=schema())
    OmegaConf.register_new_resolver("run_name", run_name, replace=True)
    argv = sys.argv[1:] if argv is None else list(argv)
    sys.argv = [sys.argv[0], *argv, *user_search_path(argv)]
    hydra.main(config_path=str(CONFIG_DIR), config_name="train", version_base="1.3")(_task)()
    return 0
