"""`physanim view`: one self-contained HTML file; opened in headless Chromium with the network
cut, it draws the scene and raises no error (skipped where Debian's chromium is absent)."""

from __future__ import annotations

import json
import re
import shutil
import subprocess

import numpy as np
import pytest

from physanim_jax.cli import main

CHROMIUM = shutil.which("chromium")
# As the machine notes advise for a root, offline Chromium; every host resolves to nothing and
# every request goes to a dead proxy, so the page must need no network at all.
FLAGS = [
    "--headless", "--no-sandbox", "--disable-gpu", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
    "--disable-quic", "--no-first-run", "--disable-background-networking", "--disable-component-update", "--disable-sync",
    "--host-resolver-rules=MAP * ~NOTFOUND", "--proxy-server=127.0.0.1:9", "--virtual-time-budget=10000", "--window-size=800,600",
]  # fmt: skip
# Records every console.error, uncaught error and unhandled rejection on <html data-errors>.
WATCH = """<script>
const note = (m) => { document.documentElement.dataset.errors = (document.documentElement.dataset.errors || "") + m + "|"; };
const error = console.error; console.error = (...a) => { note(a.join(" ")); error(...a); };
addEventListener("error", (e) => note(e.message)); addEventListener("unhandledrejection", (e) => note(String(e.reason)));
</script>"""


@pytest.fixture(scope="module")
def page(trained_run, tmp_path_factory):
    out = tmp_path_factory.mktemp("view") / "result.html"
    assert main(["view", str(trained_run), "--duration", "0.5", "--out", str(out)]) == 0
    return out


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


def test_view_refuses_another_extension(trained_run, tmp_path, capsys):
    assert main(["view", str(trained_run), "--out", str(tmp_path / "r.png")]) == 2
    assert ".html" in capsys.readouterr().err


@pytest.mark.skipif(CHROMIUM is None, reason="Debian's chromium is not installed")
def test_the_page_draws_offline_in_chromium(page, tmp_path):
    from PIL import Image

    watched = tmp_path / "watched.html"
    watched.write_text(page.read_text(encoding="utf-8").replace("<head>", "<head>" + WATCH, 1), encoding="utf-8")
    url = watched.as_uri()
    dom = subprocess.run([CHROMIUM, *FLAGS, f"--user-data-dir={tmp_path / 'a'}", "--dump-dom", url], capture_output=True, text=True, timeout=120)
    root = re.search(r"<html[^>]*>", dom.stdout).group(0)
    assert "data-errors" not in root, root
    assert 'data-ready="1"' in dom.stdout  # the module ran to its first drawn frame
    shot = tmp_path / "shot.png"
    subprocess.run([CHROMIUM, *FLAGS, f"--user-data-dir={tmp_path / 'b'}", f"--screenshot={shot}", url], capture_output=True, timeout=120)
    pixels = np.asarray(Image.open(shot).convert("RGB")).astype(int)[:440]  # the 3D view, above the controls
    background = np.array([0xDF, 0xE7, 0xF0])
    assert (np.abs(pixels - background).sum(-1) > 60).mean() > 0.2  # floor and characters drew
    orange = (pixels[..., 0] > 180) & (pixels[..., 0] - pixels[..., 2] > 90)
    assert orange.sum() > 200  # the simulated character


def test_undefined_figures_reach_the_page_as_null():
    import json

    from physanim_jax.play.view import _script_json

    text = _script_json({"error": [0.01, float("nan"), float("inf")]})
    assert json.loads(text, parse_constant=lambda c: pytest.fail(f"{c} is not JSON")) == {"error": [0.01, None, None]}
