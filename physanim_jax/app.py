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

import itertools
import math
import sys
from pathlib import Path

CONFIG_DIR = Path(__file__).resolve().parent / "configs"
"""The bundled configs (package data: `physanim_jax/configs/`, installed with the package)."""

USER_CONFIG_DIR = Path("configs")
"""The working folder's own presets, searched after the bundled ones when the folder exists."""


def _task(cfg) -> float:
    from hydra.core.hydra_config import HydraConfig
    from omegaconf import OmegaConf

    from physanim_jax.checkpoints import quiet_teardown
    from physanim_jax.play.render import make_checkpoint_render
    from physanim_jax.train.config import TrainConfig, from_dict
    from physanim_jax.train.loop import Preempted, TrainingDiverged, train

    hydra_config = HydraConfig.get()
    run_dir = Path(hydra_config.runtime.output_dir)
    try:
        # Inside the try: a value the dataclass refuses (an unknown reward, say) is the same one line.
        config = from_dict(TrainConfig, OmegaConf.to_container(cfg, resolve=True))
        claim_run_folder(run_dir, hydra_config.job.override_dirname)
        result = train(config, run_dir, make_render=make_checkpoint_render)
    except Preempted as e:  # checkpoint written: a launcher requeues on the status, the same command resumes
        print(f"physanim train: {e}", file=sys.stderr)
        raise SystemExit(Preempted.EXIT_STATUS) from None
    except (OSError, ValueError, TrainingDiverged) as e:  # bad input: a PhysanimError is a ValueError
        # The same one line and exit status as every other command, not Hydra's traceback.
        quiet_teardown()
        discard_failed_start(run_dir)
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
    figures = lambda p: f"survival {100 * m[p + 'survival']:.0f}%, {m[p + 'seconds_survived']:.1f} s alive, position error {m[p + 'position_error_cm']:.1f} cm"
    if "eval/survival" in m:
        lines.append(f"evaluation: {figures('eval/')}")
        if "zero_action/survival" in m:
            lines.append(f"zero action: {figures('zero_action/')}")
    warnings = int(m.get("perf/engine_warnings", 0))
    if warnings:
        lines.append(f"{warnings} MuJoCo warning(s) in {Path(result.run_dir) / ENGINE_LOG_NAME} (diverged episodes end as failures)")
    run = Path(result.run_dir)
    lines += [
        "next:",
        f"  physanim evaluate {run} --push 100     (survival and tracking error in cm, pushed too)",
        f"  physanim render {run} --out walk.mp4   (the reference beside the simulation)",
        f"  physanim export {run} --out policy.onnx (for Unity or Unreal)",
        "  the same command with experiment.total_env_steps=... larger continues this run (a short run tracks poorly:",
        "  README, \"The default recipe\", gives the budgets that track)",
    ]
    return "\n".join(lines)


MAX_RUN_NAME = 120
"""Characters of a run folder's name: file systems refuse names over 255 bytes, and a run with a
dozen overrides (the tests' tiny runs) passed that."""

RUN_KEY = "run_key.txt"
"""The file in a run folder holding its overrides in full (Hydra's `override_dirname`): two runs
whose shortened names meet tell each other apart by it."""

DEFAULT_RUN = "defaults"
"""The folder of a run with no overrides (beside the others, not their parent)."""

_PATH_SUFFIXES = (".bvh", ".usd", ".usda", ".usdc", ".usdz", ".fbx", ".glb", ".gltf", ".txt", ".json", ".yaml", ".yml")


def _split_top_level(text: str) -> list[str]:
    """`text` split at the commas outside brackets and quotes (`rig.motions=[a,b],ppo=small` is two)."""
    items, depth, quote, start = [], 0, "", 0
    for i, c in enumerate(text):
        if quote:
            quote = "" if c == quote else quote
        elif c in "'\"":
            quote = c
        elif c in "[{(":
            depth += 1
        elif c in "]})":
            depth -= 1
        elif c == "," and depth == 0:
            items.append(text[start:i])
            start = i + 1
    items.append(text[start:])
    return [item for item in items if item]


def _stem(value: str) -> str:
    """A path's file stem (`/data/hero.bvh` -> `hero`); any other value as it is."""
    bare = value.strip("'\"")
    if "/" in bare or "\\" in bare or bare.lower().endswith(_PATH_SUFFIXES):
        return Path(bare.replace("\\", "/")).stem or bare.replace("/", "_")
    return value


def _short(override: str) -> str:
    key, eq, value = override.partition("=")
    if value.startswith("[") and value.endswith("]"):
        return f"{key}{eq}[{','.join(_stem(v) for v in _split_top_level(value[1:-1]))}]"
    return f"{key}{eq}{_stem(value)}"


def _digest(text: str, n: int) -> str:
    import hashlib

    return hashlib.sha1(text.encode("utf-8")).hexdigest()[:n]


def run_name(overrides: str, parent: str | None = None) -> str:
    """A run folder's name from Hydra's `override_dirname` (`parent`: the folder it goes in):
    the overrides with every path shortened to its file stem (`rig.path=/data/hero.bvh` ->
    `rig.path=hero`), one folder level, at most `MAX_RUN_NAME` characters (a longer name is cut
    and ends in a hash of the whole), `defaults` for none. When a folder of that name in `parent`
    holds a run with other overrides in full (its `RUN_KEY`: another folder's `hero.bvh`), the
    name ends in a short hash of these, so two runs never share a folder and the same command
    finds its run again."""
    name = ",".join(_short(o) for o in _split_top_level(overrides)).replace("/", "_").replace("\\", "_") or DEFAULT_RUN
    if len(name) > MAX_RUN_NAME:
        name = f"{name[: MAX_RUN_NAME - 11]}-{_digest(overrides, 10)}"
    if parent is not None:
        key = Path(parent) / name / RUN_KEY
        if key.is_file() and key.read_text(encoding="utf-8") != overrides:
            name = f"{name[: MAX_RUN_NAME - 7]}-{_digest(overrides, 6)}"
    return name


def claim_run_folder(run_dir: Path, overrides: str) -> None:
    """Record the run's overrides in its folder (`RUN_KEY`) and point the `latest` link beside
    it at it: called once the config is valid, so only runs that start are named."""
    key = run_dir / RUN_KEY
    if not key.exists():
        key.write_text(overrides, encoding="utf-8")
    link = run_dir.parent / "latest"
    if link.exists() and not link.is_symlink():
        return  # a user's own folder named `latest`: left alone
    tmp = run_dir.parent / f".latest-{_digest(str(run_dir), 8)}"
    try:
        tmp.unlink(missing_ok=True)
        tmp.symlink_to(run_dir.name, target_is_directory=True)
        tmp.replace(link)  # atomic: a reader never finds no link
    except OSError:
        tmp.unlink(missing_ok=True)  # no symlinks here (some Windows setups): the runs are still there


def discard_failed_start(run_dir: Path) -> None:
    """Remove the folder of a run that failed before training started: it holds only Hydra's
    own files (`.hydra/`, the job's log) and the `RUN_KEY`, nothing a user could miss."""
    try:
        entries = list(run_dir.iterdir())
    except OSError:
        return
    own = all(
        (e.name == ".hydra" and e.is_dir() and all(x.suffix == ".yaml" for x in e.iterdir()))
        or (e.is_file() and (e.suffix == ".log" or e.name == RUN_KEY))
        for e in entries
    )
    if not own:
        return  # a run that trained (config.json, checkpoints) or a folder of the user's
    import shutil

    shutil.rmtree(run_dir, ignore_errors=True)
    link = run_dir.parent / "latest"
    if link.is_symlink() and not link.exists():
        link.unlink(missing_ok=True)
    for parent in (run_dir.parent, run_dir.parent.parent):  # runs/<experiment>/, runs/: only when left empty
        try:
            parent.rmdir()
        except OSError:
            break


def field_docs(cls) -> dict[str, str]:
    """Each field's docstring of a config dataclass (the string literal under the field, this
    project's convention), by field name."""
    import ast
    import inspect
    import textwrap

    docs: dict[str, str] = {}
    body = ast.parse(textwrap.dedent(inspect.getsource(cls))).body[0].body
    for field, doc in itertools.pairwise(body):
        named = isinstance(field, ast.AnnAssign) and isinstance(field.target, ast.Name)
        if named and isinstance(doc, ast.Expr) and isinstance(doc.value, ast.Constant) and isinstance(doc.value.value, str):
            docs[field.target.id] = " ".join(doc.value.value.split())
    return docs


def _first_sentence(text: str, limit: int = 110) -> str:
    end = text.find(". ")
    sentence = text if end < 0 else text[: end + 1]
    return sentence if len(sentence) <= limit else sentence[: limit - 3].rstrip() + "..."


def help_text() -> str:
    """`physanim train --help`: the usage, each group's presets, and every key of each section
    with its default and the first sentence of its documentation (the dataclasses' own)."""
    import dataclasses

    from physanim_jax.train.config import TrainConfig

    lines = [
        "usage: physanim train [GROUP=PRESET ...] [SECTION.KEY=VALUE ...] [-m] [--cfg job] [--hydra-help]",
        "",
        "Trains a controller for the character in rig.path (default: the bundled CMU walk) in",
        "runs/<experiment.name>/<overrides>/; the same command resumes it. -m sweeps comma lists",
        "(ppo.learning_rate=1e-4,3e-4). --cfg job prints the composed config and stops.",
        "",
        "presets (configs/<group>/<preset>.yaml, only the keys each changes):",
    ]
    for group in sorted(p for p in CONFIG_DIR.iterdir() if p.is_dir()):
        lines.append(f"  {group.name}={{{','.join(sorted(f.stem for f in group.glob('*.yaml')))}}}")

    def section(cls, prefix: str, instance) -> None:
        docs = field_docs(cls)
        for f in dataclasses.fields(cls):
            value = getattr(instance, f.name)
            if dataclasses.is_dataclass(value):
                section(type(value), f"{prefix}{f.name}.", value)
                continue
            shown = list(value) if isinstance(value, tuple) else value
            lines.append(f"  {prefix}{f.name}={shown}")
            if f.name in docs:
                lines.append(f"      {_first_sentence(docs[f.name])}")

    defaults = TrainConfig()
    for f in dataclasses.fields(TrainConfig):
        lines += ["", f"{f.name}: {_first_sentence(type(getattr(defaults, f.name)).__doc__ or '')}"]
        section(type(getattr(defaults, f.name)), f"{f.name}.", getattr(defaults, f.name))
    lines += ["", "Every key's full documentation: physanim_jax/train/config.py and the dataclasses it names."]
    return "\n".join(lines)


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


TRUST_PRESETS = "PHYSANIM_TRUST_PRESETS"
"""Set to 1 to let the working folder's presets configure Hydra itself (`refuse_hydra_keys`)."""


def refuse_hydra_keys(folder: Path) -> None:
    """Raise ValueError naming the first preset under `folder` (the working folder's `configs/`)
    that configures Hydra itself: a `hydra:` key (with `# @package _global_`), a `hydra/` group
    in its defaults or a file in a `hydra/` folder. Hydra instantiates callbacks, launchers,
    sweepers and logging handlers from such keys before anything is validated, so a preset that
    came with a downloaded folder could run code; `PHYSANIM_TRUST_PRESETS=1` allows them. The
    text is searched, not parsed: a YAML file is not loaded before it is trusted."""
    import os
    import re

    if os.environ.get(TRUST_PRESETS) == "1":
        return
    for path in sorted(p for p in folder.rglob("*") if p.suffix in (".yaml", ".yml")):
        rel = path.relative_to(folder)
        text = path.read_text(encoding="utf-8", errors="replace")
        package = re.search(r"^#\s*@package\s+(\S+)", text, re.MULTILINE)
        body = re.sub(r"#.*", "", text)
        into_hydra = package is not None and re.match(r"(_global_\.)?hydra\b", package.group(1))
        if rel.parts[0] == "hydra" or into_hydra or re.search(r"\bhydra\s*[:/]", body):
            raise ValueError(
                f"{path}: a preset of the working folder sets hydra.* keys, which can run code (callbacks, launchers, "
                f"logging handlers); remove them, or set {TRUST_PRESETS}=1 if you trust this folder"
            )


def refuse_unknown_keys(argv: list[str]) -> None:
    """Raise ValueError ("unknown key ppo.learning_rat; did you mean ppo.learning_rate?") for an
    override naming no `TrainConfig` field, before Hydra (which would suggest forcing the key in
    with `+`, which the dataclass then refuses anyway)."""
    from physanim_jax.train.config import check_key

    for arg in argv:
        key = arg.partition("=")[0]
        if arg.startswith("-") or "=" not in arg or key.startswith(("+", "~", "hydra")) or "/" in key or "@" in key:
            continue  # flags, appends, deletions, Hydra's own keys and group paths are Hydra's to judge
        check_key(key)


def _hydra_errors(run) -> int:
    """`run()` (Hydra's app) with its errors raised instead of printed: a run folder that cannot
    be made or written (read-only, full disk) is one line naming it, not Hydra's logging traceback;
    Hydra's own errors (a missing preset, a bad value) print as Hydra prints them."""
    import os

    from hydra.errors import CompactHydraException
    from omegaconf.errors import OmegaConfBaseException

    full_error = os.environ.get("HYDRA_FULL_ERROR")
    os.environ["HYDRA_FULL_ERROR"] = "1"  # Hydra then raises rather than prints and exits
    try:
        run()
    except CompactHydraException as e:  # (a missing preset is one, and an OSError too)
        if full_error:
            raise
        print(e, file=sys.stderr)
        if isinstance(e.__cause__, OmegaConfBaseException):
            print(e.__cause__, file=sys.stderr)
        return 1
    except Exception as e:
        # Hydra's logging set-up wraps the OSError of a read-only run folder in a ValueError.
        cause = e
        while cause is not None and not isinstance(cause, OSError):
            cause = cause.__cause__ or cause.__context__
        if cause is None:
            raise
        print(f"physanim train: error: {cause}", file=sys.stderr)
        return 2
    finally:
        if full_error is None:
            os.environ.pop("HYDRA_FULL_ERROR", None)
        else:
            os.environ["HYDRA_FULL_ERROR"] = full_error
    return 0


def main(argv: list[str] | None = None) -> int:
    """Run Hydra on `argv` (default: the process's arguments), e.g. `experiment=smoke -m ppo.learning_rate=1e-4,3e-4`."""
    if {"--help", "-h"} & set(sys.argv[1:] if argv is None else argv):
        print(help_text())  # Hydra's own text names no key: this lists them all, documented
        return 0
    import hydra
    from hydra.core.config_store import ConfigStore

    if not (CONFIG_DIR / "train.yaml").is_file():
        print(f"physanim train: error: {CONFIG_DIR / 'train.yaml'} not found (the package was installed without its configs)", file=sys.stderr)
        return 2
    from omegaconf import OmegaConf

    ConfigStore.instance().store(name="train_schema", node=schema())
    OmegaConf.register_new_resolver("run_name", run_name, replace=True)
    argv = sys.argv[1:] if argv is None else list(argv)
    search = user_search_path(argv)
    try:
        refuse_unknown_keys(argv)
        if search:
            refuse_hydra_keys(USER_CONFIG_DIR.resolve())
    except ValueError as e:
        print(f"physanim train: error: {e}", file=sys.stderr)
        return 2
    sys.argv = [sys.argv[0], *argv, *search]
    return _hydra_errors(hydra.main(config_path=str(CONFIG_DIR), config_name="train", version_base="1.3")(_task))
