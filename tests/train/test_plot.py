"""plot_run: a valid PNG of the curves present, and clear errors for a folder without metrics."""

from __future__ import annotations

import json
import math

import pytest
from matplotlib.image import imread

from physanim_jax.train.plot import plot_run

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def write_rows(run_dir, rows) -> None:
    # Written by hand (null for NaN, as MetricsLogger does) so these tests depend only on the file format.
    text = "".join(
        json.dumps({k: (None if isinstance(v, float) and math.isnan(v) else v) for k, v in r.items()}) + "\n" for r in rows
    )
    (run_dir / "metrics.jsonl").write_text(text)


def full_rows(n: int = 12) -> list[dict]:
    rows = []
    for i in range(n):
        step = (i + 1) * 4096
        rows.append(
            {
                "step": step,
                "time": 0.5 * i,
                # NaN where no episode finished; index 5 is a lone value between gaps.
                "episode/return": float("nan") if i in (0, 4, 6) else 10.0 + i,
                "episode/length": float("nan") if i in (0, 4, 6) else 20.0 + i,
                "reward/pos": 0.1 * i,
                "reward/vel": 0.05 * i,
                "reward/up": 0.2,
                "rollout/termination_rate": 0.01,
                "loss/policy": -0.01 * i,
                "loss/value": 100.0 / (i + 1),
                "loss/entropy": 1.0 - 0.01 * i,
                "loss/approx_kl": 0.01,
                "loss/clip_fraction": 0.2,
                "perf/env_steps_per_s": 50_000.0 + i,
            }
        )
    return rows


def test_plot_run_writes_png_with_every_panel(tmp_path):
    write_rows(tmp_path, full_rows())
    out = plot_run(tmp_path)

    assert out == tmp_path / "training_curves.png"
    assert out.read_bytes()[:8] == PNG_MAGIC
    image = imread(out)
    # Ten panels on a 3-wide grid at 5 x 3.4 in per panel, 100 dpi.
    assert image.shape[:2] == (1360, 1500)
    assert image[..., :3].std() > 0.05  # something was drawn, not a blank canvas
    assert not [p.name for p in tmp_path.iterdir() if p.name.endswith(".tmp")]


def test_plot_run_skips_absent_panels_and_honours_out(tmp_path):
    write_rows(tmp_path, [{"step": s, "time": 0.0, "episode/return": float(s), "other/unplotted": 1.0} for s in (1, 2, 3)])
    out = plot_run(tmp_path, out=tmp_path / "plots" / "curves.png")

    assert out == tmp_path / "plots" / "curves.png"
    assert not (tmp_path / "training_curves.png").exists()
    # One panel only: a single 5 x 3.4 in axes.
    assert imread(out).shape[:2] == (340, 500)


def test_plot_run_replaces_an_existing_plot(tmp_path):
    write_rows(tmp_path, full_rows())
    (tmp_path / "training_curves.png").write_bytes(b"stale")
    plot_run(tmp_path)
    assert (tmp_path / "training_curves.png").read_bytes()[:8] == PNG_MAGIC


def test_plot_run_empty_folder_names_it(tmp_path):
    with pytest.raises(FileNotFoundError, match="no metrics") as info:
        plot_run(tmp_path)
    assert str(tmp_path) in str(info.value)


def test_plot_run_without_rows_or_plottable_metrics_names_the_folder(tmp_path):
    (tmp_path / "metrics.jsonl").write_text("")
    with pytest.raises(ValueError, match="no rows") as info:
        plot_run(tmp_path)
    assert str(tmp_path) in str(info.value)

    write_rows(tmp_path, [{"step": 1, "time": 0.0, "episode/return": float("nan"), "other/x": 1.0}])
    with pytest.raises(ValueError, match="finite") as info:
        plot_run(tmp_path)
    assert str(tmp_path) in str(info.value)
    assert not (tmp_path / "training_curves.png").exists()
