"""Drive a headless system Chromium over the DevTools protocol: load a page, read it, screenshot it.

Used by the viewer's browser test and to make docs/viewer.png. Needs `chromium` on PATH
(Debian: `apt-get install -y chromium`); WebGL runs on SwiftShader (no GPU needed).
"""
from __future__ import annotations

import base64
import contextlib
import itertools
import json
import shutil
import socket
import subprocess
import tempfile
import time
import urllib.request

CHROMIUM_NAMES = ("chromium", "chromium-browser", "google-chrome", "google-chrome-stable")


def find_chromium() -> str | None:
    """Path of a Chromium / Chrome executable on PATH, or None."""
    for name in CHROMIUM_NAMES:
        path = shutil.which(name)
        if path:
            return path
    return None


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@contextlib.contextmanager
def headless_chromium(width: int = 1280, height: int = 800, executable: str | None = None):
    """Start headless Chromium with a DevTools port; yields a `Page` on a blank tab."""
    exe = executable or find_chromium()
    if exe is None:
        raise FileNotFoundError("no chromium on PATH (Debian: apt-get install -y chromium)")
    port = _free_port()
    with tempfile.TemporaryDirectory(prefix="socdiff-chromium-") as profile:
        proc = subprocess.Popen(
            [exe, "--headless=new", "--no-sandbox", "--disable-dev-shm-usage", "--no-first-run",
             "--use-angle=swiftshader", "--enable-unsafe-swiftshader", "--ignore-gpu-blocklist",
             f"--window-size={width},{height}", f"--remote-debugging-port={port}", f"--user-data-dir={profile}",
             "about:blank"],
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        try:
            ws_url = None
            deadline = time.monotonic() + 60
            while ws_url is None:
                if proc.poll() is not None:
                    raise RuntimeError(f"{exe} exited with status {proc.returncode}")
                if time.monotonic() > deadline:
                    raise TimeoutError(f"{exe} opened no DevTools port in 60 s")
                try:
                    with urllib.request.urlopen(f"http://127.0.0.1:{port}/json/list", timeout=2) as r:
                        pages = [t for t in json.load(r) if t.get("type") == "page"]
                    ws_url = pages[0]["webSocketDebuggerUrl"] if pages else None
                except OSError:
                    pass
                if ws_url is None:
                    time.sleep(0.2)
            page = Page(ws_url)
            try:
                page.call("Emulation.setDeviceMetricsOverride", width=width, height=height, deviceScaleFactor=1,
                          mobile=False)
                yield page
            finally:
                page.close()
        finally:
            proc.terminate()
            try:
                proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()


class Page:
    """One DevTools page session (synchronous, one command at a time)."""

    def __init__(self, ws_url: str):
        from websockets.sync.client import connect

        self._ws = connect(ws_url, max_size=64 * 2**20, open_timeout=20)
        self._ids = itertools.count(1)

    def call(self, method: str, timeout: float = 30.0, **params) -> dict:
        """Send one command and return its result (events in between are dropped)."""
        i = next(self._ids)
        self._ws.send(json.dumps({"id": i, "method": method, "params": params}))
        deadline = time.monotonic() + timeout
        while True:
            msg = json.loads(self._ws.recv(timeout=max(0.1, deadline - time.monotonic())))
            if msg.get("id") == i:
                if "error" in msg:
                    raise RuntimeError(f"{method}: {msg['error']}")
                return msg.get("result", {})

    def evaluate(self, expression: str):
        """Value of a JavaScript expression in the page."""
        r = self.call("Runtime.evaluate", expression=expression, returnByValue=True)
        return r.get("result", {}).get("value")

    def goto(self, url: str) -> None:
        self.call("Page.navigate", url=url)

    def wait_for_text(self, text: str, timeout: float = 60.0) -> bool:
        """Poll the page's visible text until it contains `text`; False on timeout."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if text in (self.evaluate("document.body ? document.body.innerText : ''") or ""):
                return True
            time.sleep(0.25)
        return False

    def screenshot_png(self) -> bytes:
        """PNG bytes of the viewport."""
        return base64.b64decode(self.call("Page.captureScreenshot", format="png", timeout=60)["data"])

    def close(self) -> None:
        self._ws.close()


def screenshot_view(view, out_png=None, *, width: int = 1100, height: int = 750, port: int = 8097, step: int = 0,
                    settle_s: float = 4.0, timeout: float = 120.0, until=None) -> dict:
    """Serve a ViewScene with the robot at waypoint `step`, load it in headless Chromium, return
    {"title", "text", "png"} (and save the png).

    until: optional predicate on the PNG bytes; screenshots are retaken (once a second, within
    `timeout`) until it holds, since a loaded machine's software WebGL may draw the scene late.
    """
    import pathlib

    from socdiff_jax.viewer import server

    viewer = server.serve(view, port=port)
    viewer.playing.value = False  # a still robot at the asked waypoint
    step = int(min(max(step if step >= 0 else view.num_steps + step, 0), view.num_steps - 1))
    viewer.slider.value = step
    viewer.show_step(step)
    try:
        with headless_chromium(width, height) as page:
            page.goto(viewer.url)
            if not page.wait_for_text(server.PANEL_HEADING, timeout):
                raise TimeoutError(f"{viewer.url}: the viewer's panel did not appear in {timeout} s")
            # Dismiss viser's "software WebGL" notice, which covers part of the scene.
            page.evaluate("document.querySelectorAll('.mantine-Notification-closeButton, "
                          "[class*=Notification] button').forEach(b => b.click())")
            time.sleep(settle_s)  # meshes arrive after the panel; SwiftShader draws slowly
            png = page.screenshot_png()
            deadline = time.monotonic() + timeout
            while until is not None and not until(png) and time.monotonic() < deadline:
                time.sleep(1.0)
                png = page.screenshot_png()
            out = {"title": page.evaluate("document.title"),
                   "text": page.evaluate("document.body.innerText"), "png": png}
    finally:
        viewer.stop()
    if out_png is not None:
        pathlib.Path(out_png).parent.mkdir(parents=True, exist_ok=True)
        pathlib.Path(out_png).write_bytes(out["png"])
    return out
