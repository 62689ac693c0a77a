"""Headless, offline Chromium driven over the DevTools protocol (the tests of the viewer pages).

A page that decodes images or parses a glTF finishes in real time, not in Chromium's virtual
time, so `--dump-dom` with a virtual-time budget can read it before it is drawn; here the test
waits for the page's own signal (`<body data-ready="1">`) and then takes the screenshot."""

from __future__ import annotations

import base64
import json
import shutil
import subprocess
import time
from pathlib import Path

CHROMIUM = shutil.which("chromium")
# As the machine notes advise for a root, offline Chromium; every host resolves to nothing and
# every request goes to a dead proxy, so the page must need no network at all.
OFFLINE = [
    "--headless", "--no-sandbox", "--disable-gpu", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
    "--disable-quic", "--no-first-run", "--disable-background-networking", "--disable-component-update", "--disable-sync",
    "--host-resolver-rules=MAP * ~NOTFOUND", "--proxy-server=127.0.0.1:9", "--window-size=800,600",
]  # fmt: skip
# Records every console.error, uncaught error and unhandled rejection on <html data-errors>.
WATCH = """<script>
const note = (m) => { document.documentElement.dataset.errors = (document.documentElement.dataset.errors || "") + m + "|"; };
const error = console.error; console.error = (...a) => { note(a.join(" ")); error(...a); };
addEventListener("error", (e) => note(e.message)); addEventListener("unhandledrejection", (e) => note(String(e.reason)));
</script>"""


class _Session:
    """One page target of a Chromium started with --remote-debugging-port=0."""

    def __init__(self, ws, session_id: str):
        self.ws, self.session_id, self.next_id = ws, session_id, 1

    def call(self, method: str, params: dict | None = None, session: bool = True) -> dict:
        self.next_id += 1
        message = {"id": self.next_id, "method": method, "params": params or {}}
        if session:
            message["sessionId"] = self.session_id
        self.ws.send(json.dumps(message))
        while True:
            reply = json.loads(self.ws.recv(timeout=60))
            if reply.get("id") == self.next_id:
                if "error" in reply:
                    raise RuntimeError(f"{method}: {reply['error']}")
                return reply["result"]

    def evaluate(self, expression: str):
        params = {"expression": expression, "returnByValue": True, "awaitPromise": True}
        return self.call("Runtime.evaluate", params)["result"].get("value")


def draw(page: Path, folder: Path, timeout: float = 90.0) -> tuple[bytes, str]:
    """Open `page` (with WATCH added) in headless Chromium, wait until its body says ready, and
    return (a PNG screenshot, the errors the page recorded: '' for none). Raises TimeoutError."""
    from websockets.sync.client import connect

    watched = folder / "watched.html"
    watched.write_text(page.read_text(encoding="utf-8").replace("<head>", "<head>" + WATCH, 1), encoding="utf-8")
    profile = folder / "profile"
    (profile / "DevToolsActivePort").unlink(missing_ok=True)  # a profile used before: not this browser's port
    proc = subprocess.Popen([CHROMIUM, *OFFLINE, "--remote-debugging-port=0", f"--user-data-dir={profile}", "about:blank"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)  # fmt: skip
    try:
        port_file, deadline = profile / "DevToolsActivePort", time.monotonic() + timeout
        while not (port_file.is_file() and len(port_file.read_text().split()) == 2):
            if time.monotonic() > deadline or proc.poll() is not None:
                raise TimeoutError(f"Chromium did not open its DevTools port ({proc.poll()=})")
            time.sleep(0.05)
        port, path = port_file.read_text().split()
        with connect(f"ws://127.0.0.1:{port}{path}", max_size=2**26) as ws:
            browser = _Session(ws, "")
            target = browser.call("Target.createTarget", {"url": "about:blank"}, session=False)["targetId"]
            session = _Session(ws, browser.call("Target.attachToTarget", {"targetId": target, "flatten": True}, session=False)["sessionId"])
            session.call("Emulation.setDeviceMetricsOverride", {"width": 800, "height": 600, "deviceScaleFactor": 1, "mobile": False})
            session.call("Page.navigate", {"url": watched.as_uri()})
            while session.evaluate("document.body && document.body.dataset.ready") != "1":
                errors = session.evaluate("document.documentElement.dataset.errors || ''")
                if errors:
                    return b"", errors
                if time.monotonic() > deadline:
                    raise TimeoutError(f"{page} was not ready after {timeout:g} s")
                time.sleep(0.1)
            # Two animation frames later the first drawn frame is on screen.
            session.evaluate("new Promise((r) => requestAnimationFrame(() => requestAnimationFrame(r)))")
            errors = session.evaluate("document.documentElement.dataset.errors || ''")
            shot = base64.b64decode(session.call("Page.captureScreenshot", {"format": "png"})["data"])
            return shot, errors
    finally:
        proc.kill()
        proc.wait(timeout=30)
