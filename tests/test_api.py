"""The Python API (`physanim_jax.api`) on the suite's shared tiny run (which `api.train` trained:
tests/conftest.py): the commands' results as Python objects, a loaded policy reused."""

import json

import numpy as np
import onnx
import pytest

from physanim_jax import api
from physanim_jax.train.policy import load_policy


def test_evaluate_play_and_export_a_run(trained_run, tmp_path):
    policy = load_policy(trained_run)
    figures = api.evaluate(policy, starts=2, horizon=0.5, push=(100,))
    assert figures["step"] == policy.step and figures["config"]["push_newtons"] == (100.0,)
    (clip,) = figures["clips"].values()  # the tiny run trains on one clip
    assert clip["starts"] == 2 and 0.0 <= clip["survival"] <= 1.0 and np.isfinite(clip["position_error_cm"]["mean"])
    assert [p["newtons"] for p in clip["pushes"]] == [100.0]

    played = api.play(policy, duration=0.5)
    assert played.simulated.num_frames == played.reference.num_frames > 10

    model, sidecar = api.export(trained_run, tmp_path / "policy.onnx")
    onnx.checker.check_model(onnx.load(model))
    assert json.loads(sidecar.read_text())["checkpoint_step"] == policy.step


def test_evaluate_names_what_it_can_play():
    with pytest.raises(ValueError, match="one of trained, zero"):
        api.evaluate("no-such-run", policy="random")
