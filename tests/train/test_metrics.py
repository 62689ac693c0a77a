"""MetricsLogger's files (JSONL, CSV, TensorBoard), its resume semantics, Progress and read_metrics."""

from __future__ import annotations

import csv
import json
import math

import numpy as np
import pytest
from tensorboard_files import tensorboard_events

from physanim_jax.train.metrics import MetricsLogger, Progress, read_metrics


def strict_json(line: str) -> dict:
    def reject(name: str):
        raise AssertionError(f"non-strict JSON constant {name} in {line!r}")

    return json.loads(line, parse_constant=reject)


def csv_rows(run_dir) -> tuple[list[str], list[list[str]]]:
    with open(run_dir / "metrics.csv", newline="") as f:
        header, *rows = list(csv.reader(f))
    return header, rows


def scalars(events) -> dict[str, list[tuple[int, float]]]:
    out: dict[str, list[tuple[int, float]]] = {}
    for e in events:
        for v in e.summary.value:
            out.setdefault(v.tag, []).append((e.step, v.simple_value))
    return out


def test_jsonl_is_strict_json_with_nonfinite_as_null(tmp_path):
    with MetricsLogger(tmp_path, tensorboard=False) as log:
        log.log(100, {"episode/return": np.float32(1.5), "loss/policy": float("nan"), "loss/value": float("inf")})
        log.log(200, {"episode/return": 2, "loss/policy": -0.25, "loss/value": 3.0})

    lines = (tmp_path / "metrics.jsonl").read_text().splitlines()
    assert len(lines) == 2
    first, second = (strict_json(line) for line in lines)
    assert first["step"] == 100 and first["episode/return"] == 1.5
    assert first["loss/policy"] is None and first["loss/value"] is None
    assert isinstance(first["time"], float) and 0.0 <= first["time"] <= second["time"]
    assert second == {"step": 200, "time": second["time"], "episode/return": 2.0, "loss/policy": -0.25, "loss/value": 3.0}

    rows = read_metrics(tmp_path)
    assert [r["step"] for r in rows] == [100, 200]
    assert math.isnan(rows[0]["loss/policy"]) and math.isnan(rows[0]["loss/value"])
    assert rows[1]["loss/policy"] == -0.25


def test_rows_are_on_disk_before_close(tmp_path):
    log = MetricsLogger(tmp_path, tensorboard=False)
    log.log(1, {"a": 1.0})
    log.log(2, {"a": 2.0})
    # Read while the logger is still open, as after a kill.
    assert [r["a"] for r in read_metrics(tmp_path)] == [1.0, 2.0]
    assert [[r[0], r[2]] for r in csv_rows(tmp_path)[1]] == [["1", "1.0"], ["2", "2.0"]]
    log.close()
    log.close()  # twice is fine
    with pytest.raises(RuntimeError):
        log.log(3, {"a": 3.0})


def test_csv_header_sorted_and_empty_cells_for_nonfinite(tmp_path):
    with MetricsLogger(tmp_path, tensorboard=False) as log:
        log.log(10, {"reward/pos": 0.5, "episode/return": float("nan"), "loss/policy": 0.125})
        log.log(20, {"reward/pos": 0.75, "episode/return": 12.0, "loss/policy": -1.0})

    header, rows = csv_rows(tmp_path)
    assert header == ["step", "time", "episode/return", "loss/policy", "reward/pos"]
    assert [r[0] for r in rows] == ["10", "20"]
    assert [r[2:] for r in rows] == [["", "0.125", "0.5"], ["12.0", "-1.0", "0.75"]]
    assert float(rows[0][1]) <= float(rows[1][1])


def test_csv_header_widens_when_new_metrics_appear(tmp_path):
    with MetricsLogger(tmp_path, tensorboard=False) as log:
        log.log(1, {"b": 1.0})
        log.log(2, {"b": 2.0, "a": 20.0, "c": 200.0})
        log.log(3, {"b": 3.0})  # appended after the rewrite, narrower than the header

    header, rows = csv_rows(tmp_path)
    assert header == ["step", "time", "a", "b", "c"]
    assert [[r[0], *r[2:]] for r in rows] == [["1", "", "1.0", ""], ["2", "20.0", "2.0", "200.0"], ["3", "", "3.0", ""]]
    assert not [p.name for p in tmp_path.iterdir() if p.name.endswith(".tmp")]


def test_reserved_names_are_rejected(tmp_path):
    with MetricsLogger(tmp_path, tensorboard=False) as log, pytest.raises(ValueError, match="reserved"):
        log.log(1, {"step": 5.0})


def test_resume_drops_rows_after_start_step_and_appends(tmp_path):
    with MetricsLogger(tmp_path) as log:
        for step in (10, 20, 30, 40):
            log.log(step, {"loss/policy": float(step), "episode/return": -1.0})

    # Resumed from the checkpoint at step 20: 30 and 40 are logged again, with a new metric on the way.
    with MetricsLogger(tmp_path, start_step=20) as log:
        log.log(30, {"loss/policy": 300.0, "episode/return": -3.0, "reward/pos": 0.5})
        log.log(40, {"loss/policy": 400.0, "episode/return": -4.0, "reward/pos": 0.6})

    rows = read_metrics(tmp_path)
    assert [r["step"] for r in rows] == [10, 20, 30, 40]
    assert [r["loss/policy"] for r in rows] == [10.0, 20.0, 300.0, 400.0]
    assert "reward/pos" not in rows[0] and rows[3]["reward/pos"] == 0.6
    for line in (tmp_path / "metrics.jsonl").read_text().splitlines():
        strict_json(line)

    header, csv_body = csv_rows(tmp_path)
    assert header == ["step", "time", "episode/return", "loss/policy", "reward/pos"]
    assert [[r[0], *r[2:]] for r in csv_body] == [
        ["10", "-1.0", "10.0", ""],
        ["20", "-1.0", "20.0", ""],
        ["30", "-3.0", "300.0", "0.5"],
        ["40", "-4.0", "400.0", "0.6"],
    ]

    # The resumed event file asks TensorBoard to hide the first session's events after step 20.
    events = tensorboard_events(tmp_path)
    purge = [e.step for e in events if e.HasField("session_log")]
    assert purge == [21]
    assert scalars(events)["loss/policy"] == [(10, 10.0), (20, 20.0), (30, 30.0), (40, 40.0), (30, 300.0), (40, 400.0)]


def test_resume_repairs_a_missing_csv_and_a_partial_last_line(tmp_path):
    with MetricsLogger(tmp_path, tensorboard=False) as log:
        log.log(1, {"a": 1.0})
        log.log(2, {"a": 2.0})
    (tmp_path / "metrics.csv").unlink()
    with open(tmp_path / "metrics.jsonl", "a") as f:
        f.write('{"step": 3, "ti')  # killed mid-write

    with MetricsLogger(tmp_path, start_step=2, tensorboard=False) as log:
        log.log(3, {"a": 3.0})

    assert [(r["step"], r["a"]) for r in read_metrics(tmp_path)] == [(1, 1.0), (2, 2.0), (3, 3.0)]
    header, rows = csv_rows(tmp_path)
    assert header == ["step", "time", "a"] and [r[2] for r in rows] == ["1.0", "2.0", "3.0"]


def test_fresh_run_replaces_existing_files(tmp_path):
    with MetricsLogger(tmp_path) as log:
        for step in (1, 2, 3):
            log.log(step, {"old": 1.0})
    with MetricsLogger(tmp_path, start_step=0) as log:
        log.log(5, {"new": 2.0})

    assert read_metrics(tmp_path) == [{"step": 5, "time": read_metrics(tmp_path)[0]["time"], "new": 2.0}]
    header, rows = csv_rows(tmp_path)
    assert header == ["step", "time", "new"] and len(rows) == 1
    # The old run's event files are gone too, so TensorBoard shows one run.
    assert list(scalars(tensorboard_events(tmp_path))) == ["new"]


def test_tensorboard_event_file_has_finite_scalars_only(tmp_path):
    with MetricsLogger(tmp_path) as log:
        log.log(64, {"episode/return": 3.5, "loss/value": float("nan")})
        log.log(128, {"episode/return": 4.5, "loss/value": 0.25})

    files = list((tmp_path / "tensorboard").glob("events.out.tfevents.*"))
    assert len(files) == 1 and files[0].stat().st_size > 0
    got = scalars(tensorboard_events(tmp_path))
    assert got == {"episode/return": [(64, 3.5), (128, 4.5)], "loss/value": [(128, 0.25)]}


def test_tensorboard_off_writes_no_event_files(tmp_path):
    with MetricsLogger(tmp_path, tensorboard=False) as log:
        log.log(1, {"a": 1.0})
    assert not (tmp_path / "tensorboard").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["metrics.csv", "metrics.jsonl"]


def test_progress_disabled_prints_nothing(capsys):
    with Progress(1000, enabled=False) as bar:
        bar.update(500, {"episode/return": 1.0, "episode/length": 10.0})
        bar.update(500)
    assert capsys.readouterr() == ("", "")


def test_progress_writes_bar_with_postfix_to_stderr(capsys):
    with Progress(3000, initial=1000) as bar:
        bar.update(1000, {"episode/return": 12.5, "episode/length": 30.0})
        bar.update(1000, {"episode/return": float("nan"), "episode/length": float("nan")})  # no episode finished
    out, err = capsys.readouterr()
    assert out == ""
    last = err.replace("\r", "\n").strip().splitlines()[-1]
    assert "3.00k/3.00k" in last and "steps" in last
    assert "ret=12.5" in last and "len=30" in last and "nan" not in last


def test_read_metrics_missing_file_names_it(tmp_path):
    with pytest.raises(FileNotFoundError, match="metrics.jsonl"):
        read_metrics(tmp_path)


@pytest.mark.parametrize(
    "bad, message",
    [("{not json\n", "not valid JSON"), ("[1, 2]\n", "expected a JSON object"), ('{"time": 1.0}\n', "'step'")],
)
def test_read_metrics_malformed_line_names_file_and_line(tmp_path, bad, message):
    (tmp_path / "metrics.jsonl").write_text('{"step": 1, "a": 1.0}\n' + bad + '{"step": 3, "a": 3.0}\n')
    with pytest.raises(ValueError, match=r"metrics\.jsonl, line 2") as info:
        read_metrics(tmp_path)
    assert message in str(info.value)


def test_engine_log_takes_mujocos_warnings_off_the_terminal(tmp_path, capfd):
    import mujoco

    from physanim_jax.train.metrics import EngineLog

    model = mujoco.MjModel.from_xml_string('<mujoco><worldbody><body><freejoint/><geom size=".1"/></body></worldbody></mujoco>')
    data = mujoco.MjData(model)
    with EngineLog(tmp_path) as engine:
        data.qvel[0] = 1e300  # diverges on the next step
        mujoco.mj_step(model, data)
    out, err = capfd.readouterr()
    assert "unstable" not in out + err
    assert engine.count == 1
    assert "Nan, Inf or huge value in QVEL" in (tmp_path / "engine.log").read_text()
    assert mujoco.get_mju_user_warning() is None  # the default handler is back


def test_a_fresh_run_writes_its_config_as_hyperparameters_once(tmp_path):
    """Dotted keys, numbers, booleans and strings as they are, the rest as JSON; the whole config
    as text too; a resumed logger writes them no second time."""
    from tensorboard_files import hyperparameters, texts

    config = {"ppo": {"learning_rate": 1e-4, "policy_hidden": [256, 256]}, "env": {"kinematic": "playback", "perturbation": {"enabled": True}}, "experiment": {"name": None}}
    with MetricsLogger(tmp_path, tensorboard=True, hparams=config) as log:
        log.log(16, {"episode/return": 1.0})
    expected = {"ppo.learning_rate": 1e-4, "ppo.policy_hidden": "[256, 256]", "env.kinematic": "playback", "env.perturbation.enabled": True, "experiment.name": "null"}
    assert hyperparameters(tmp_path) == [expected]
    (text,) = texts(tmp_path, "config")
    assert json.loads(text.strip("`\n")) == config
    with MetricsLogger(tmp_path, start_step=16, tensorboard=True, hparams=config) as log:
        log.log(32, {"episode/return": 2.0})
    assert hyperparameters(tmp_path) == [expected]


def test_a_training_run_logs_its_config_as_hyperparameters(trained_run):
    from tensorboard_files import hyperparameters

    config = json.loads((trained_run / "config.json").read_text())
    (hp,) = hyperparameters(trained_run)
    assert hp["ppo.learning_rate"] == pytest.approx(config["ppo"]["learning_rate"]) and hp["env.kinematic"] == config["env"]["kinematic"]
    assert hp["env.failure_starts.enabled"] is config["env"]["failure_starts"]["enabled"] and len(hp) > 50


def test_wandb_offline_logs_the_rows_images_and_config_and_a_resume_continues_the_run(tmp_path, monkeypatch):
    """experiment.wandb's logger with W&B offline (nothing leaves the machine): the same scalars
    against env steps (non-finite ones left out, as for TensorBoard), the checkpoint render as
    an image, the config once; a resumed logger writes to the same W&B run id."""
    pytest.importorskip("wandb")
    from wandb_files import wandb_config, wandb_history

    monkeypatch.setenv("WANDB_MODE", "offline")
    config = {"ppo": {"learning_rate": 3e-4}, "experiment": {"seed": 1}}
    with MetricsLogger(tmp_path, tensorboard=False, hparams=config, wandb_project="physanim-test") as log:
        log.log(128, {"loss/total": 1.5, "episode/length": 20.0, "bad": math.nan})
        log.image(128, "eval/render", np.full((8, 8, 3), 200, np.uint8))
        log.log(256, {"loss/total": 1.25})
    run_id = (tmp_path / "wandb_run_id.txt").read_text().strip()
    with MetricsLogger(tmp_path, start_step=128, tensorboard=False, hparams=config, wandb_project="physanim-test") as log:
        log.log(256, {"loss/total": 1.0})
    assert (tmp_path / "wandb_run_id.txt").read_text().strip() == run_id
    runs = sorted((tmp_path / "wandb").glob("offline-run-*"))
    assert len(runs) == 2 and all(r.name.endswith(run_id) for r in runs)

    rows = wandb_history(tmp_path)
    scalars = [(r["env_steps"], r["loss/total"]) for r in rows if "loss/total" in r]
    assert scalars == [(128, 1.5), (256, 1.25), (256, 1.0)] and not any("bad" in r for r in rows)
    (image,) = [r for r in rows if "eval/render/_type" in r]
    assert image["eval/render/_type"] == "image-file" and image["env_steps"] == 128
    assert wandb_config(tmp_path)["ppo"] == {"learning_rate": 3e-4}


def test_wandb_off_writes_no_wandb_folder(tmp_path):
    with MetricsLogger(tmp_path, tensorboard=False) as log:
        log.log(1, {"x": 1.0})
    assert not (tmp_path / "wandb").exists() and not (tmp_path / "wandb_run_id.txt").exists()
