"""The Hydra experiments: configs/ composes into a `TrainConfig`,
and a two-job multirun trains two runs, each in its own folder; `physanim plot` draws one."""

from __future__ import annotations

import subprocess
import sys

import pytest
import yaml
from conftest import ROOT, subprocess_env
from training_runs import TINY_PPO, tiny_overrides

from physanim_jax.checkpoints import Checkpointer
from physanim_jax.cli import main
from physanim_jax.train.config import PPOConfig, TrainConfig, from_dict
from physanim_jax.train.metrics import read_metrics

CONFIGS = ROOT / "configs"


def compose(overrides):
    from hydra import compose as hydra_compose
    from hydra import initialize_config_dir
    from hydra.core.config_store import ConfigStore
    from omegaconf import OmegaConf

    from physanim_jax.app import schema

    ConfigStore.instance().store(name="train_schema", node=schema())
    with initialize_config_dir(str(CONFIGS), version_base="1.3"):
        cfg = hydra_compose("train", overrides=overrides)
    return from_dict(TrainConfig, OmegaConf.to_container(cfg, resolve=True))


def test_compose_defaults_and_overrides():
    assert compose([]) == TrainConfig()
    config = compose(["ppo=small", "env=drecon_paper", "ppo.learning_rate=3e-4", "rig.motions=[a.bvh]"])
    assert config.ppo.num_envs == 64 and config.ppo.learning_rate == 3e-4
    assert config.env.motor == "absolute" and config.env.observation == "drecon" and config.env.max_head_distance == 1.0
    assert config.rig.motions == ("a.bvh",)


def test_unknown_key_or_wrong_type_is_an_error():
    from hydra.errors import ConfigCompositionException

    with pytest.raises(ConfigCompositionException, match="lerning_rate"):
        compose(["ppo.lerning_rate=1e-4"])
    with pytest.raises(ValueError, match="lerning_rate"):  # forced in with "+": the dataclass refuses it
        compose(["+ppo.lerning_rate=1e-4"])
    with pytest.raises(ConfigCompositionException, match="num_envs"):
        compose(["ppo.num_envs=many"])


TINY = tiny_overrides(iterations=2)


def test_two_job_multirun(tmp_path):
    sweep = tmp_path / "sweep"
    cmd = [sys.executable, str(ROOT / "experiments" / "train.py"), "-m", *TINY, "experiment.seed=0,1", f"hydra.sweep.dir={sweep}"]
    proc = subprocess.run(cmd, env=subprocess_env(), capture_output=True, text=True, timeout=600, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr[-4000:]
    # Quiet: each job's closing summary, none of the libraries' import or engine noise.
    assert proc.stdout.count("trained 256 env steps; run folder") == 2, proc.stdout
    for noise in ("Failed to import", "libtpu", "The simulation is unstable"):
        assert noise not in proc.stdout + proc.stderr, noise
    runs = sorted(p for p in sweep.iterdir() if p.is_dir() and not p.is_symlink() and (p / "config.json").exists())
    assert len(runs) == 2, list(sweep.iterdir())
    assert [r.name.split("experiment.seed=")[1].split(",")[0] for r in runs] == ["0", "1"]
    finals = []
    for run in runs:
        assert Checkpointer(run / "checkpoints").latest_step() == 256
        rows = read_metrics(run)
        assert [r["step"] for r in rows] == [128, 256]
        assert (run / "training_curves.png").stat().st_size > 10_000
        finals.append(rows[-1]["loss/total"])
    assert finals[0] != finals[1]  # the seeds really differ

    out = tmp_path / "curves.png"
    assert main(["plot", str(runs[0]), "--out", str(out)]) == 0
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_plot_of_a_folder_without_metrics_is_an_error(tmp_path, capsys):
    assert main(["plot", str(tmp_path)]) == 2
    assert "metrics" in capsys.readouterr().err


def test_physanim_train_is_the_hydra_app(capsys):
    # --cfg job: Hydra prints the composed config and stops before the task runs.
    assert main(["train", "--cfg", "job", "ppo=small", "experiment.seed=7"]) == 0
    printed = yaml.safe_load(capsys.readouterr().out)
    assert printed["ppo"]["num_envs"] == 64 and printed["experiment"]["seed"] == 7
    assert from_dict(TrainConfig, printed).ppo == from_dict(PPOConfig, yaml.safe_load((CONFIGS / "ppo" / "small.yaml").read_text()))


def test_run_folder_names_are_one_level_and_bounded():
    from physanim_jax.app import MAX_RUN_NAME, run_name

    assert run_name("experiment=smoke,ppo=small") == "experiment=smoke,ppo=small"
    assert run_name("rig.path=/data/hero.bvh") == "rig.path=hero"  # a file stem, not a folder per segment
    assert run_name("rig.motions=[/a/walk.bvh,C:\\clips\\run.bvh],ppo.policy_hidden=[32,32]") == "rig.motions=[walk,run],ppo.policy_hidden=[32,32]"
    assert run_name("") == "defaults"
    long = ",".join(f"ppo.key{i}=value{i}" for i in range(40))
    other = long.replace("value39", "value40")
    assert len(run_name(long)) == MAX_RUN_NAME and "/" not in run_name(long)
    assert run_name(long) == run_name(long) and run_name(long) != run_name(other)  # the same run resumes; others never collide


def test_runs_whose_stems_meet_get_folders_of_their_own(tmp_path):
    from physanim_jax.app import claim_run_folder, run_name

    first, second = "rig.path=/a/hero.bvh", "rig.path=/b/hero.bvh"
    name = run_name(first, tmp_path)
    (tmp_path / name).mkdir()
    claim_run_folder(tmp_path / name, first)
    assert run_name(first, tmp_path) == name == "rig.path=hero"  # the same command finds its run again
    other = run_name(second, tmp_path)
    assert other.startswith("rig.path=hero-") and other != name
    assert (tmp_path / "latest").resolve() == (tmp_path / name).resolve()


def test_a_failed_start_leaves_no_folder_and_more_steps_continue_the_run(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)

    def refused():
        with pytest.raises(SystemExit) as exit:
            main(["train", "env.physics=mjxx", "experiment.progress=false"])
        assert exit.value.code == 2

    refused()
    assert not (tmp_path / "runs").exists()
    # A folder the user put things in is never removed, even when the start fails.
    keep = tmp_path / "runs" / "default" / "env.physics=mjxx"
    keep.mkdir(parents=True)
    (keep / "notes.txt").write_text("mine")
    refused()
    assert (keep / "notes.txt").read_text() == "mine"
    # The step budget is not part of the name: raising it continues the same run.
    first = tiny_overrides(iterations=1)
    assert main(["train", *first]) == 0
    run = (tmp_path / "runs" / "default" / "latest").resolve()
    more = tiny_overrides(iterations=2)
    assert main(["train", *more]) == 0
    assert (tmp_path / "runs" / "default" / "latest").resolve() == run
    assert sorted(p.name for p in (run / "checkpoints").iterdir() if p.name.isdigit()) == [str(TINY_PPO.batch_size), str(2 * TINY_PPO.batch_size)]

def test_train_help_lists_every_key_with_its_documentation(capsys):
    import dataclasses

    from physanim_jax.app import field_docs

    assert main(["train", "--help"]) == 0
    text = capsys.readouterr().out
    assert "ppo={default,paper,small}" in text and "env.perturbation.velocity_change=" in text
    for section in dataclasses.fields(TrainConfig):
        cls = type(getattr(TrainConfig(), section.name))
        for f in dataclasses.fields(cls):
            assert f"  {section.name}.{f.name}" in text, f.name
    assert field_docs(PPOConfig)["learning_rate"].split(".")[0] in text
