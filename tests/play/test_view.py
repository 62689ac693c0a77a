"""`physanim view`: one self-contained HTML file; opened in headless Chromium with the network
cut, it draws the scene and raises no error (skipped where Debian's chromium is absent)."""

from __future__ import annotations

import json
import re

import numpy as np
import pytest
from chromium import CHROMIUM, draw
from shared_data import DATA

from physanim_jax.cli import main


@pytest.fixture(scope="module")
def page(trained_run, tmp_path_factory):
    out = tmp_path_factory.mktemp("view") / "result.html"
    assert main(["view", str(trained_run), "--duration", "0.5", "--out", str(out)]) == 0
    return out


@pytest.fixture(scope="module", params=["gltf/CesiumMan.glb", "usd/CesiumMan.usdz"], ids=["gltf", "usd"])
def cesium_result(request):
    """A play result of CesiumMan (a character with a skinned, textured mesh, from its glTF or
    its USDZ) whose simulation is its clip's first second, as the ragdoll plays it (no policy
    needed to show that the page draws the mesh where the ragdoll is)."""
    from physanim_jax.play.rollout import play_result
    from physanim_jax.ragdoll import build_ragdoll
    from physanim_jax.ragdoll.mapping import motion_to_qpos
    from physanim_jax.rig import load

    rig, motions = load(DATA / request.param)
    ragdoll = build_ragdoll(rig, motions)
    q = motion_to_qpos(ragdoll, motions[0])[:31]
    return play_result(ragdoll, q, q, np.zeros(len(q)), motions[0].fps, motions[0].name)


@pytest.fixture(scope="module", params=[True, False], ids=["mesh", "ragdolls"])
def cesium_page(cesium_result, tmp_path_factory, request):
    from physanim_jax.play.view import write_view

    return write_view(cesium_result, tmp_path_factory.mktemp("cesium") / "cesium.html", "CesiumMan", mesh=request.param)


def embedded(page) -> dict:
    text = page.read_text(encoding="utf-8")
    return json.loads(re.search(r'<script type="application/json" id="data">(.*?)</script>', text, re.DOTALL).group(1))


def test_the_page_holds_everything_it_draws(page):
    text = page.read_text(encoding="utf-8")
    assert not re.search(r"<(script|link|img)[^>]+(src|href)=", text)  # nothing loaded from elsewhere
    assert "three.js" in text.lower() or "REVISION" in text  # the library is inlined
    data = embedded(page)
    assert len(data["frames"]) == 16 and data["fps"] == pytest.approx(30.0)  # 0.5 s at 30 Hz, plus frame 0
    frame = data["frames"][0]
    assert len(frame["reference"]) == len(frame["simulated"]) == len(data["geoms"]) > 10
    assert {g["type"] for g in data["geoms"]} <= {"capsule", "box", "sphere"}
    # Frame 0 starts the simulation on the reference: the two poses agree.
    np.testing.assert_allclose(frame["reference"], frame["simulated"], atol=1e-3)


def test_a_skinned_characters_page_carries_its_mesh_and_a_bvh_one_none(cesium_page, page):
    import base64

    from pygltflib import GLTF2

    data, text = embedded(cesium_page), cesium_page.read_text(encoding="utf-8")
    assert embedded(page)["mesh"] is None  # the CMU walk: a BVH skeleton, no mesh to draw
    if data["mesh"] is None:  # mesh=False: the ragdolls only
        assert re.search(r'<script type="text/plain" id="mesh"></script>', text)
        return
    assert data["mesh"] == {"track": "simulated"}
    glb = base64.b64decode(re.search(r'<script type="text/plain" id="mesh">([^<]*)</script>', text).group(1))
    gltf = GLTF2.load_from_bytes(glb)
    assert gltf.skins and gltf.meshes and gltf.images  # the character's own skinned, textured mesh
    assert {"simulated", "reference"} <= {a.name for a in gltf.animations}


def test_view_refuses_another_extension(trained_run, tmp_path, capsys):
    assert main(["view", str(trained_run), "--out", str(tmp_path / "r.png")]) == 2
    assert ".html" in capsys.readouterr().err


@pytest.mark.skipif(CHROMIUM is None, reason="Debian's chromium is not installed")
def screenshot(page, tmp_path) -> np.ndarray:
    """The page drawn by headless, offline Chromium (`chromium.draw`): its 3D view's pixels
    [H, W, 3], after checking that it drew with no console error."""
    import io

    from PIL import Image

    shot, errors = draw(page, tmp_path)
    assert errors == "", errors
    return np.asarray(Image.open(io.BytesIO(shot)).convert("RGB")).astype(int)[:440]  # the 3D view, above the controls


@pytest.mark.skipif(CHROMIUM is None, reason="Debian's chromium is not installed")
def test_a_skinned_character_is_drawn_as_its_mesh_in_chromium(cesium_page, tmp_path):
    """CesiumMan's texture is olive green, white and blue; nothing else on the page is green
    (floor grey, sky blue-grey, ragdolls orange and blue), so green pixels are the skinned mesh."""
    pixels = screenshot(cesium_page, tmp_path)[40:]  # below the legend (its "simulated" is orange)
    green = (pixels[..., 1] - pixels[..., 0] > 20) & (pixels[..., 1] - pixels[..., 2] > 40)
    orange = (pixels[..., 0] > 180) & (pixels[..., 0] - pixels[..., 2] > 90)
    if embedded(cesium_page)["mesh"] is None:
        assert green.sum() == 0 and orange.sum() > 200  # the simulated ragdoll, no mesh
    else:
        assert green.sum() > 200 and orange.sum() == 0  # the mesh; its ragdoll starts hidden


@pytest.mark.skipif(CHROMIUM is None, reason="Debian's chromium is not installed")
def test_the_page_draws_offline_in_chromium(page, tmp_path):
    pixels = screenshot(page, tmp_path)
    background = np.array([0xDF, 0xE7, 0xF0])
    assert (np.abs(pixels - background).sum(-1) > 60).mean() > 0.2  # floor and characters drew
    orange = (pixels[..., 0] > 180) & (pixels[..., 0] - pixels[..., 2] > 90)
    assert orange.sum() > 200  # the simulated character


def test_undefined_figures_reach_the_page_as_null():
    import json

    from physanim_jax.play.view import _script_json

    text = _script_json({"error": [0.01, float("nan"), float("inf")]})
    assert json.loads(text, parse_constant=lambda c: pytest.fail(f"{c} is not JSON")) == {"error": [0.01, None, None]}
