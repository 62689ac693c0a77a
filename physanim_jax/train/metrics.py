"""Run bookkeeping on the host: `MetricsLogger` (metrics.jsonl, metrics.csv, TensorBoard), `Progress` (a live tqdm bar),
`EngineLog` (MuJoCo's warnings into the run's engine.log) and `read_metrics` (metrics.jsonl back as dicts).

metrics.jsonl is the source of truth: one strict-JSON object per logged step, non-finite values as null. metrics.csv is
derived from it (same rows, one column per metric name ever logged), so it can always be rebuilt from the JSONL.
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
import secrets
import sys
import threading
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any, Self

from physanim_jax.io import atomic_write_text

JSONL_NAME = "metrics.jsonl"
CSV_NAME = "metrics.csv"
ENGINE_LOG_NAME = "engine.log"
TENSORBOARD_DIR = "tensorboard"

WANDB_ID_NAME = "wandb_run_id.txt"
"""The file in a run folder naming its W&B run, so a resumed run logs to the same one."""

WANDB_STEP = "env_steps"
"""The x-axis of every W&B chart: W&B's own step must only grow, and a resumed run logs again
from its checkpoint's env step, so rows carry the env step as a metric instead."""
_RESERVED = ("step", "time")


def read_metrics(run_dir: str | os.PathLike) -> list[dict]:
    """The rows of `run_dir/metrics.jsonl` in file order, nulls as float('nan'). A truncated last line (no newline: the run
    was killed mid-write) is skipped; any other malformed line raises ValueError naming the file and line."""
    path = Path(run_dir) / JSONL_NAME
    if not path.is_file():
        raise FileNotFoundError(f"no metrics file {path}")
    return [{k: (math.nan if v is None else v) for k, v in row.items()} for _, row in _parse_jsonl(path)]


def _parse_jsonl(path: Path) -> list[tuple[str, dict]]:
    """(raw line, row) pairs, nulls kept as None."""
    text = path.read_text(encoding="utf-8")
    lines = text.split("\n")
    # The writer ends every row with a newline, so a last piece without one is a partial write.
    complete, tail = lines[:-1], lines[-1]
    out = []
    for number, line in enumerate(complete, start=1):
        if not line.strip():
            continue
        out.append((line, _parse_row(line, path, number)))
    if tail.strip():
        try:
            out.append((tail, _parse_row(tail, path, len(lines))))
        except ValueError:
            pass
    return out


def _parse_row(line: str, path: Path, number: int) -> dict:
    try:
        row = json.loads(line)
    except json.JSONDecodeError as e:
        raise ValueError(f"{path}, line {number}: not valid JSON ({e.msg}): {line[:80]!r}") from None
    if not isinstance(row, dict):
        # ValueError, not TypeError: the file's content is malformed, like a JSON syntax error.
        raise ValueError(f"{path}, line {number}: expected a JSON object, got {type(row).__name__}")
    if not isinstance(row.get("step"), int) or isinstance(row["step"], bool):
        raise ValueError(f"{path}, line {number}: missing or non-integer 'step'")
    for k, v in row.items():
        if v is not None and (isinstance(v, bool) or not isinstance(v, int | float)):
            raise ValueError(f"{path}, line {number}: value of {k!r} is not a number or null: {v!r}")
    return row


def _finite_or_none(value: float) -> float | None:
    return value if math.isfinite(value) else None


HPARAM_METRICS = ("episode/return", "episode/length", "eval/survival", "eval/position_error_cm")
"""The scalars the HParams dashboard lists beside each run's hyperparameters."""


def flat_config(config: Mapping[str, Any], prefix: str = "") -> dict[str, bool | int | float | str]:
    """A nested config as {dotted key: value}: numbers, booleans and strings kept, anything else
    (lists, None) as its JSON text, which is what TensorBoard's hyperparameters take."""
    out: dict[str, bool | int | float | str] = {}
    for k, v in config.items():
        key = f"{prefix}{k}"
        if isinstance(v, Mapping):
            out |= flat_config(v, key + ".")
        else:
            out[key] = v if isinstance(v, (bool, int, float, str)) else json.dumps(v)
    return out


class MetricsLogger:
    """Writes each `log(step, metrics)` to run_dir/metrics.jsonl, run_dir/metrics.csv and (optionally) TensorBoard event
    files under run_dir/tensorboard/, flushing every time so a killed run keeps its rows.

    start_step == 0 starts a fresh run: existing metrics files and event files are replaced. start_step > 0 resumes from the
    checkpoint at that step: existing rows with step > start_step are dropped (they were logged after the checkpoint and
    will be logged again), so the run ends with one row per logged step.

    hparams: the run's config (nested dicts, as `train.config.to_dict` makes it): a fresh run writes it to TensorBoard as
    hyperparameters (the HParams dashboard, one dotted key each) and as text (tag "config"), once.

    wandb_project: also log the rows and images to Weights & Biases, in this project (None: not), with the config as the
    W&B run's config; the run's id is kept in run_dir/wandb_run_id.txt and its files in run_dir/wandb.
    """

    def __init__(
        self,
        run_dir: str | os.PathLike,
        start_step: int = 0,
        tensorboard: bool = True,
        enabled: bool = True,
        hparams: Mapping[str, Any] | None = None,
        wandb_project: str | None = None,
    ):
        self.enabled = enabled
        self._closed = False
        self._wandb = None
        if not enabled:  # another process of a multi-host run writes the logs
            return
        self.run_dir = Path(run_dir)
        self.run_dir.mkdir(parents=True, exist_ok=True)
        self.start_step = int(start_step)
        self._jsonl_path = self.run_dir / JSONL_NAME
        self._csv_path = self.run_dir / CSV_NAME
        self._t0 = time.monotonic()
        self._columns: list[str] = []  # metric names in the CSV header, sorted
        self._writer = None

        kept: list[tuple[str, dict]] = []
        if self.start_step > 0 and self._jsonl_path.is_file():
            kept = [(line, row) for line, row in _parse_jsonl(self._jsonl_path) if row["step"] <= self.start_step]
        atomic_write_text(self._jsonl_path, "".join(line + "\n" for line, _ in kept))
        # Rebuilt from the kept JSONL rather than filtered in place, so a CSV that is missing or out of step is repaired too.
        rows = [row for _, row in kept]
        self._columns = sorted({k for row in rows for k in row if k not in _RESERVED})
        atomic_write_text(self._csv_path, self._csv_text(rows) if rows else "")

        # Held open for the logger's life (closed by close()), so each log is one append and a flush.
        self._jsonl = open(self._jsonl_path, "a", encoding="utf-8")  # noqa: SIM115
        self._csv = open(self._csv_path, "a", encoding="utf-8", newline="")  # noqa: SIM115
        try:
            if tensorboard:
                self._writer = self._open_tensorboard()
                if hparams is not None and self.start_step == 0:
                    self._hyperparameters(hparams)
            if wandb_project is not None:
                self._wandb = self._open_wandb(wandb_project, hparams)
        except BaseException:
            self._jsonl.close()
            self._csv.close()
            if self._writer is not None:
                self._writer.close()
            raise

    def _open_tensorboard(self):
        """A SummaryWriter on run_dir/tensorboard; a fresh run first removes the old run's event files."""
        try:
            from tensorboardX import SummaryWriter
        except ImportError as e:
            raise ImportError("MetricsLogger(tensorboard=True) needs tensorboardX (pip install tensorboardX)") from e
        tb_dir = self.run_dir / TENSORBOARD_DIR
        if self.start_step == 0 and tb_dir.is_dir():
            for old in tb_dir.glob("events.out.tfevents.*"):
                old.unlink()
        # TensorBoard hides earlier events with step >= purge_step; the JSONL keeps the row at start_step itself, so
        # purge from the step after it.
        purge = self.start_step + 1 if self.start_step > 0 else None
        # tensorboardX names the file by the second and host only, so a writer made in the same second (a quick resume)
        # would truncate the last one's file; the pid and zero-padded start step keep names distinct and in resume order.
        suffix = f".{os.getpid()}.{self.start_step:012d}"
        return SummaryWriter(logdir=str(tb_dir), purge_step=purge, flush_secs=10, filename_suffix=suffix)

    def _open_wandb(self, project: str, config: Mapping[str, Any] | None):
        """A W&B run in run_dir/wandb: the one this folder logged to before (resumed), else a new one."""
        try:
            import wandb
        except ImportError as e:
            raise ImportError("experiment.wandb=true needs wandb (pip install -e '.[tracking]')") from e
        id_path = self.run_dir / WANDB_ID_NAME
        run_id = id_path.read_text().strip() if id_path.is_file() and self.start_step > 0 else secrets.token_hex(4)
        (self.run_dir / "wandb").mkdir(exist_ok=True)
        run = wandb.init(
            project=project,
            id=run_id,
            resume="allow",
            name=self.run_dir.name,
            dir=str(self.run_dir),
            config=dict(config) if config is not None else None,
            settings=wandb.Settings(console="off", silent=True),
        )
        atomic_write_text(id_path, run_id + "\n")
        run.define_metric(WANDB_STEP)
        run.define_metric("*", step_metric=WANDB_STEP)
        return run

    def _hyperparameters(self, config: Mapping[str, Any]) -> None:
        from tensorboardX.summary import hparams

        flat = flat_config(config)
        # The dashboard's metric columns: scalars every run logs.
        for summary in hparams(flat, dict.fromkeys(HPARAM_METRICS, 0.0)):
            self._writer.file_writer.add_summary(summary)
        self._writer.add_text("config", "```\n" + json.dumps(config, indent=2) + "\n```", global_step=0)
        self._writer.flush()

    def log(self, step: int, metrics: Mapping[str, float]) -> None:
        """Append one row. Values are converted with float() (so NumPy and JAX scalars work); non-finite ones become null in
        the JSONL, empty cells in the CSV, and are left out of TensorBoard."""
        if self._closed:
            raise RuntimeError("MetricsLogger.log after close()")
        if not self.enabled:
            return
        step = int(step)
        for k in _RESERVED:
            if k in metrics:
                raise ValueError(f"metric name {k!r} is reserved (every row has it)")
        values = {str(k): float(v) for k, v in metrics.items()}
        row: dict[str, Any] = {"step": step, "time": time.monotonic() - self._t0}
        row |= {k: _finite_or_none(v) for k, v in values.items()}

        self._jsonl.write(json.dumps(row, allow_nan=False) + "\n")
        self._jsonl.flush()

        new = set(values) - set(self._columns)
        if new or self._csv.tell() == 0:
            self._columns = sorted(set(self._columns) | new)
            self._rewrite_csv()
        else:
            csv.writer(self._csv, lineterminator="\n").writerow(self._csv_cells(row))
            self._csv.flush()

        if self._writer is not None:
            for k, v in values.items():
                if math.isfinite(v):
                    self._writer.add_scalar(k, v, global_step=step)
            self._writer.flush()
        if self._wandb is not None:
            self._wandb.log({WANDB_STEP: step} | {k: v for k, v in values.items() if math.isfinite(v)})

    def image(self, step: int, tag: str, image: Any) -> None:
        """An RGB image [H, W, 3] uint8 into TensorBoard and W&B (nothing without them)."""
        if not self.enabled:
            return
        if self._writer is not None:
            self._writer.add_image(tag, image, global_step=int(step), dataformats="HWC")
            self._writer.flush()
        if self._wandb is not None:
            import wandb

            self._wandb.log({WANDB_STEP: int(step), tag: wandb.Image(image)})

    def _csv_cells(self, row: Mapping[str, Any]) -> list[str]:
        def cell(v: Any) -> str:
            return "" if v is None or not math.isfinite(v) else repr(v)

        return [str(row["step"]), cell(row.get("time"))] + [cell(row.get(k)) for k in self._columns]

    def _csv_text(self, rows: list[dict]) -> str:
        buf = io.StringIO()
        writer = csv.writer(buf, lineterminator="\n")
        writer.writerow(["step", "time", *self._columns])
        writer.writerows(self._csv_cells(r) for r in rows)
        return buf.getvalue()

    def _rewrite_csv(self) -> None:
        # A wider header means every earlier row needs the new (empty) cells; rebuild from the JSONL, which already has them.
        self._csv.close()
        rows = [row for _, row in _parse_jsonl(self._jsonl_path)]
        atomic_write_text(self._csv_path, self._csv_text(rows))
        self._csv = open(self._csv_path, "a", encoding="utf-8", newline="")  # noqa: SIM115

    def close(self) -> None:
        """Flush and close the files. Safe to call twice."""
        if self._closed:
            return
        self._closed = True
        if not self.enabled:
            return
        self._jsonl.close()
        self._csv.close()
        if self._writer is not None:
            self._writer.close()
        if self._wandb is not None:
            self._wandb.finish()

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class Progress:
    """A tqdm bar on stderr counting env steps: the rate shows env-steps/s and the ETA the time left. `enabled=False` prints
    nothing. `initial` is where a resumed run starts, so the rate counts only this session's steps."""

    def __init__(self, total_steps: int, initial: int = 0, enabled: bool = True):
        from tqdm import tqdm

        self._bar = tqdm(
            total=int(total_steps),
            initial=int(initial),
            unit="steps",
            unit_scale=True,
            dynamic_ncols=True,
            smoothing=0.1,
            file=sys.stderr,
            disable=not enabled,
        )
        self._shown: dict[str, str] = {}

    def update(self, steps: int, metrics: Mapping[str, float] | None = None) -> None:
        """Advance by `steps` env steps; when given, show the finished episodes' mean return and length next to the bar."""
        if metrics:
            shown = dict(self._shown)
            for key, label in (("episode/return", "ret"), ("episode/length", "len")):
                v = float(metrics.get(key, math.nan))
                # NaN means no episode finished this iteration; keep the last value shown rather than flash "nan".
                if math.isfinite(v):
                    shown[label] = f"{v:.4g}"
            if shown != self._shown:
                self._shown = shown
                self._bar.set_postfix_str(" ".join(f"{k}={v}" for k, v in shown.items()), refresh=False)
        self._bar.update(int(steps))

    def close(self) -> None:
        self._bar.close()

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class EngineLog:
    """While open, MuJoCo's warnings (a diverged simulation's "Nan, Inf or huge value", ...) go
    to `run_dir/engine.log`, timestamped, and are counted in `count`, instead of through the
    progress bar; the env already ends each diverged episode as a failure (termination/diverged).

    MuJoCo has one warning handler per process: it is installed on enter and the previous one put
    back on exit. The engine's worker threads may call it at once, hence the lock.
    """

    def __init__(self, run_dir: str | os.PathLike, enabled: bool = True):
        self.path = Path(run_dir) / ENGINE_LOG_NAME
        self.enabled = enabled
        self.count = 0
        self._lock = threading.Lock()
        self._previous = None

    def note(self, message: str) -> None:
        """One line of our own in the log (counted like MuJoCo's warnings)."""
        self._write(message)

    def _write(self, message: str) -> None:
        with self._lock:
            self.count += 1
            with open(self.path, "a", encoding="utf-8") as f:
                f.write(f"{time.strftime('%Y-%m-%d %H:%M:%S')} WARNING {message}\n")

    def __enter__(self) -> Self:
        if self.enabled:
            import mujoco

            self._previous = mujoco.get_mju_user_warning()
            mujoco.set_mju_user_warning(self._write)
        return self

    def __exit__(self, *exc: object) -> None:
        if self.enabled:
            import mujoco

            mujoco.set_mju_user_warning(self._previous)
