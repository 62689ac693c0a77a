"""The render a run adds to TensorBoard at each checkpoint (`experiment.render_seconds`)."""

from __future__ import annotations

import dataclasses
import io

import numpy as np
import pytest
from tensorboard_files import tensorboard_events

from physanim_jax.play.render import RENDER_FRAMES, make_checkpoint_render
from physanim_jax.train.config import ExperimentConfig
from physanim_jax.train.metrics import MetricsLogger
from physanim_jax.train.policy import load_policy


def tensorboard_images(run_dir) -> dict:
    """{tag: PNG bytes} of every image summary under run_dir/tensorboard."""
    return {v.tag: v.image.encoded_image_string for e in tensorboard_events(run_dir) for v in e.summary.value if v.HasField("image")}


def test_a_checkpoint_render_reaches_tensorboard(trained_run, tmp_path):
    from PIL import Image

    policy = load_policy(trained_run)
    env = policy.make_env()
    render = make_checkpoint_render(env, policy.networks, ExperimentConfig(render_seconds=0.5))
    state = type("State", (), {"params": policy.params, "normalizer": policy.normalizer})
    try:
        image = render(state)
    except RuntimeError as e:
        pytest.skip(f"no offscreen OpenGL here: {e}")
    assert image.shape == (RENDER_FRAMES * 120, 320, 3) and image.dtype == np.uint8
    # Both panels of every frame drew something besides the sky: the floor and a ragdoll.
    for row in range(RENDER_FRAMES):
        for left in (0, 160):
            panel = image[row * 120 + 60 : (row + 1) * 120, left : left + 160].reshape(-1, 3).astype(int)
            assert panel.std(0).max() > 20
    with MetricsLogger(tmp_path, tensorboard=True) as log:
        log.image(256, "eval/render", image)
    png = tensorboard_images(tmp_path)["eval/render"]
    assert Image.open(io.BytesIO(png)).size == (320, RENDER_FRAMES * 120)


def test_no_render_when_off():
    assert make_checkpoint_render(None, None, dataclasses.replace(ExperimentConfig(), render_seconds=0.0)) is None
