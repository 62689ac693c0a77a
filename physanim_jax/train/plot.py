"""`plot_run(run_dir)`: the training curves of a run folder's metrics.jsonl as one PNG, one panel per quantity, versus env
steps. Uses matplotlib's Agg canvas directly (no pyplot), so it works headless and leaves no global figure state."""

from __future__ import annotations

import math
import os
from pathlib import Path

from physanim_jax.io import atomic_open
from physanim_jax.train.metrics import JSONL_NAME, read_metrics

PLOT_NAME = "training_curves.png"

# (title, metric names); a name ending in "/" takes every metric with that prefix. Losses get a panel each because their
# scales differ by orders of magnitude (value loss vs policy loss), which would flatten the others on a shared axis.
PANELS: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("Evaluation: survival", ("eval/survival", "eval/push_survival")),
    ("Evaluation: position error (cm)", ("eval/position_error_cm",)),
    ("Episode return", ("episode/return",)),
    ("Episode length", ("episode/length",)),
    ("Reward terms (per step)", ("reward/",)),
    ("Termination rate (per step)", ("rollout/termination_rate",)),
    ("Policy loss", ("loss/policy",)),
    ("Value loss", ("loss/value",)),
    ("Entropy", ("loss/entropy",)),
    ("Approx. KL", ("loss/approx_kl",)),
    ("Clip fraction", ("loss/clip_fraction",)),
    ("Env steps/s", ("perf/env_steps_per_s",)),
)
SPARSE = "eval/"
"""Metrics logged only at some iterations (the checkpoint evaluations)."""
_NCOLS = 3


def plot_run(run_dir: str | os.PathLike, out: str | os.PathLike | None = None) -> Path:
    """Write the run's training curves to `out` (default run_dir/training_curves.png) and return its path. Panels whose
    metrics were never logged are left out; NaNs (e.g. no episode finished that iteration) are gaps."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.ticker import EngFormatter

    run_dir = Path(run_dir)
    if not (run_dir / JSONL_NAME).is_file():
        raise FileNotFoundError(f"no metrics to plot in {run_dir}: {JSONL_NAME} is missing")
    rows = sorted(read_metrics(run_dir), key=lambda r: r["step"])
    if not rows:
        raise ValueError(f"no metrics to plot in {run_dir}: {JSONL_NAME} has no rows")

    names = sorted({k for r in rows for k in r})
    panels = []
    for title, wanted in PANELS:
        keys = [n for w in wanted for n in names if (n.startswith(w) if w.endswith("/") else n == w)]
        series = {k: [float(r.get(k, math.nan)) for r in rows] for k in keys}
        series = {k: v for k, v in series.items() if any(math.isfinite(x) for x in v)}
        if series:
            panels.append((title, series))
    if not panels:
        raise ValueError(f"no metrics to plot in {run_dir}: none of the plotted metrics has a finite value")

    steps = [r["step"] for r in rows]
    ncols = min(_NCOLS, len(panels))
    nrows = math.ceil(len(panels) / ncols)
    fig = Figure(figsize=(5.0 * ncols, 3.4 * nrows), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(nrows, ncols, squeeze=False).ravel()
    for ax, (title, series) in zip(axes, panels):
        for key, ys in series.items():
            xs = steps
            if key.startswith(SPARSE):  # logged only at checkpoints: join the points, gaps are not missing data
                xs, ys = zip(*[(x, y) for x, y in zip(steps, ys) if math.isfinite(y)])
            (line,) = ax.plot(xs, ys, linewidth=1.2, label=key.split("/", 1)[1] if len(series) > 1 else None)
            # A finite value between two NaNs draws no line segment; mark it so it is not lost.
            lone = [i for i, y in enumerate(ys) if math.isfinite(y) and _gap(ys, i - 1) and _gap(ys, i + 1)]
            if lone:
                ax.plot([xs[i] for i in lone], [ys[i] for i in lone], ".", color=line.get_color())
        ax.set_title(title, fontsize=10)
        ax.set_xlabel("env steps")
        ax.xaxis.set_major_formatter(EngFormatter(sep=""))
        ax.grid(True, alpha=0.3)
        if len(series) > 1:
            ax.legend(fontsize=7, ncols=2 if len(series) > 4 else 1)
    for ax in axes[len(panels) :]:
        ax.set_visible(False)
    fig.suptitle(run_dir.resolve().name, fontsize=11)

    out = Path(out) if out is not None else run_dir / PLOT_NAME
    out.parent.mkdir(parents=True, exist_ok=True)
    # A viewer (or a second process plotting the same run) never sees a half-written PNG.
    with atomic_open(out, "wb") as f:
        fig.savefig(f, format="png", dpi=100)
    return out


def _gap(ys: list[float], i: int) -> bool:
    return i < 0 or i >= len(ys) or not math.isfinite(ys[i])
