"""`physanim reference`: the kinematic controller alone, its report and every output format."""

import json

import numpy as np
import pytest
from shared_data import DATA

from physanim_jax.cli import main
from physanim_jax.env import EnvConfig
from physanim_jax.play.preview import preview, write_preview
from physanim_jax.rig import load
from physanim_jax.train.config import RigSource, TrainConfig
from physanim_jax.train.loop import load_source, make_env

DEEPMIMIC = str(DATA / "deepmimic/humanoid3d.txt")
CLIPS = [str(DATA / f"deepmimic/motions/{c}.txt") for c in ("humanoid3d_walk", "walker_turn_left0")]
REPORT_KEYS = {"controller", "episodes", "joystick", "seconds", "velocity_error_m_s", "heading_error_deg", "foot_sliding_cm_s", "clip_share", "transitions_per_s"}


@pytest.fixture(scope="module")
def matching():
    """Motion matching on a walk and a left turn (and their mirrors), 2 s of random joystick."""
    config = TrainConfig(rig=RigSource(path=DEEPMIMIC, motions=tuple(CLIPS)), env=EnvConfig(kinematic="motion_matching"))
    env = make_env(config, *load_source(config))
    return preview(env, duration=2.0, episodes=3, seed=1)


def test_the_report_holds_every_figure(matching):
    report = matching.report
    assert set(report) == REPORT_KEYS
    assert report["controller"] == "motion_matching" and report["episodes"] == 3 and report["seconds"] == pytest.approx(2.0)
    for name in ("velocity_error_m_s", "heading_error_deg"):
        assert set(report[name]) == {"mean", "p95"} and report[name]["mean"] >= 0
    assert report["foot_sliding_cm_s"]["clips"] > 0
    # The mirrored clips are in the database and get played.
    assert set(report["clip_share"]) <= {"humanoid3d_walk", "walker_turn_left0", "humanoid3d_walk_mirror", "walker_turn_left0_mirror"}
    assert sum(report["clip_share"].values()) == pytest.approx(1.0, abs=1e-3)
    json.dumps(report, allow_nan=False)  # strict JSON: no NaN


@pytest.mark.parametrize("suffix", [".bvh", ".usda", ".glb"])
def test_each_rig_writer_takes_the_first_episode(matching, suffix, tmp_path):
    out = tmp_path / f"preview{suffix}"
    (written,) = write_preview(matching, out)
    assert written == out and out.stat().st_size > 0
    if suffix == ".bvh":  # read back on the original rig: the episode's frames, at the control rate
        _rig, (motion,) = load(out)
        assert motion.num_frames == matching.frames.qpos.shape[0] and motion.fps == pytest.approx(30.0)
        root = matching.frames.qpos[:, 0, :2]
        assert np.abs(motion.translations[:, 0, :2] - root).max() < 0.05  # the root's path (joint vs body origin)


def test_the_html_viewer_shows_the_reference_alone(matching, tmp_path):
    (out,) = write_preview(matching, tmp_path / "preview.html")
    page = out.read_text()
    start = page.index('<script type="application/json" id="data">') + len('<script type="application/json" id="data">')
    data = json.loads(page[start : page.index("</script>", start)])
    assert data["reference_only"] is True and data["curve"]["label"] == "command velocity error"
    assert len(data["frames"]) == matching.frames.qpos.shape[0] and data["failed_at"] is None


def test_the_command_writes_its_report(tmp_path, capsys):
    report = tmp_path / "reference.json"
    code = main(["reference", DEEPMIMIC, "--motion", CLIPS[0], "--duration", "1", "--report", str(report), "--out", str(tmp_path / "walk.bvh")])
    assert code == 0
    text = capsys.readouterr().out
    assert '"controller": "playback"' in text and f"Wrote {report}" in text
    assert set(json.loads(report.read_text())) == REPORT_KEYS


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--out", "x.mp4"], "the output must end in .html"),
        (["--duration", "0"], "--duration must be in (0, 3600]"),
        (["ppo.learning_rate=1"], "expected rig.KEY=VALUE or ragdoll.KEY=VALUE or env.KEY=VALUE"),
        (["--joystick", str(DATA / "deepmimic/humanoid3d.txt")], "takes no joystick input"),
    ],
)
def test_bad_input_is_one_line(argv, message, capsys):
    assert main(["reference", DEEPMIMIC, "--motion", CLIPS[0], *argv]) == 2
    err = capsys.readouterr().err
    assert message in err and len(err.strip().splitlines()) == 1
