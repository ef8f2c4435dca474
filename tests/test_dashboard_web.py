"""The web dashboard for real: headless Chromium loads Rerun's viewer served by `zendyn
dashboard --web`; the screenshot is not blank, and nothing listens outside loopback. And a
short run's recording, served by Rerun's own web viewer, draws something in every panel."""

from __future__ import annotations

import shutil
import signal
import subprocess
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from conftest import CLI, SYSTEM_REQUIRED, children, listening, need, running, zendyn_json
from PIL import Image
from playwright.sync_api import sync_playwright
from zendyn.actors.data.transport import free_port, loopback_endpoint
from zendyn.dashboards.app import _end_viewer, _rerun_binary

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")


def screenshot(url: str, path: Path, drawn: Callable[[Image.Image], bool]) -> Image.Image:
    """Debian's Chromium, driven by Playwright, loads `url`; Rerun's viewer (a wasm
    application, compiled and drawn in software) is looked at every few seconds until
    `drawn` says it has drawn, or for at most DRAW_S; returns the last screenshot."""
    args = ["--no-sandbox", "--disable-quic", "--no-first-run", "--disable-background-networking",
            "--disable-component-update", "--disable-sync", "--enable-unsafe-swiftshader"]  # fmt: skip
    need(CHROMIUM, "chromium")
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=args)
        page = browser.new_page(viewport={"width": 1280, "height": 800})
        page.goto(url)
        deadline = time.monotonic() + DRAW_S
        while True:
            page.wait_for_timeout(3_000)
            page.screenshot(path=str(path), timeout=180_000, animations="disabled")
            image = Image.open(path).convert("RGB")
            if drawn(image) or time.monotonic() > deadline:
                break
        browser.close()
    return image


DRAW_S = 90  # a loaded machine took over 15 s to draw the panels of a recording


def viewer_drew(image: Image.Image) -> bool:
    """Rerun's loading screen is dark and nearly uniform (about 300 colours at most); its
    drawn UI, panels, graph and tables, is light with well over a thousand."""
    colours = len(image.getcolors(maxcolors=1_000_000) or [])
    return colours > 800 and float(np.asarray(image.convert("L")).mean()) > 100


needs_chromium = pytest.mark.skipif(
    CHROMIUM is None and not SYSTEM_REQUIRED,
    reason="needs chromium: apt-get install chromium (.ci/run installs it)",
)


def _home(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Keep Rerun's files (and analytics) out of the home folder."""
    for var in ("XDG_CONFIG_HOME", "XDG_DATA_HOME", "XDG_CACHE_HOME"):
        monkeypatch.setenv(var, str(tmp_path / var.lower()))
    subprocess.run(["rerun", "analytics", "disable"], capture_output=True, timeout=60, check=False)


@pytest.mark.long
@needs_chromium
def test_web_viewer_renders_and_binds_loopback_only(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    _home(tmp_path, monkeypatch)
    endpoint, port = loopback_endpoint(), free_port()
    run = subprocess.Popen(
        [*CLI, "run", "--serve", "--run", "web1", "--listen", endpoint, "--workers", "1"],
        stdout=subprocess.PIPE,
        text=True,
    )
    dash = None
    try:
        assert run.stdout is not None and run.stdout.readline().startswith("serving run web1")
        dash = subprocess.Popen(
            [
                *CLI,
                "dashboard",
                "--run",
                "web1",
                "--connect",
                endpoint,
                "--web",
                "--port",
                str(port),
            ],
            stdout=subprocess.PIPE,
            text=True,
        )
        assert dash.stdout is not None
        url = next(
            line.split(": ", 1)[1].strip() for line in dash.stdout if line.startswith("web viewer:")
        )
        assert url.startswith(f"http://127.0.0.1:{port}/")
        owned = children(run.pid) | children(dash.pid)
        sockets = listening(owned)
        assert ("127.0.0.1", port) in sockets
        assert all(ip in ("127.0.0.1", "::1") for ip, _ in sockets), sockets
        image = screenshot(url, tmp_path / "viewer.png", viewer_drew)
        colours = len(image.getcolors(maxcolors=1_000_000) or [])
        brightness = float(np.asarray(image.convert("L")).mean())
        assert viewer_drew(image), f"the viewer did not draw ({colours}, {brightness:.0f})"
    finally:
        started = children(run.pid) | (children(dash.pid) if dash is not None else set())
        for proc in (dash, run):
            if proc is not None:
                proc.send_signal(signal.SIGINT)
                proc.wait(timeout=30)
    time.sleep(1.0)
    left = running(started)
    assert not left, f"processes left running: {left}"


# Each visible panel of the default blueprint (dashboards/blueprint.py), as fractions of the
# viewer's content area (below its 36 px top bar, above its 28 px time panel): the top row
# (3/5 of the height) is the timeline (5/6 of it, then the batch's summary) beside the
# schema's groups (3:2); the bottom row has four equal columns, each split in two but the
# robot's. "colour": plotted or drawn in colour; "ink": dark text or lines.
PANELS = {
    "firing timeline": ((0, 0.6, 0, 0.5), "colour"),
    "batch summary": ((0, 0.6, 0.5, 0.6), "ink"),
    "schema groups": ((0.6, 1, 0, 0.6), "colour"),
    "level latency": ((0, 0.25, 0.6, 0.8), "colour"),
    "level p50 / p99": ((0, 0.25, 0.8, 1), "colour"),
    "tick latency": ((0.25, 0.5, 0.6, 0.8), "colour"),
    "compute per kind": ((0.25, 0.5, 0.8, 1), "colour"),
    "robot": ((0.5, 0.75, 0.6, 1), "ink"),
    "workers": ((0.75, 1, 0.6, 0.8), "colour"),
    "critical path": ((0.75, 1, 0.8, 1), "ink"),
}


def blank_panels(image: Image.Image) -> dict[str, tuple[int, int]]:
    """The panels without content: (coloured, dark) pixel counts inside each panel, below
    its title. An empty view draws at most a grey grid or a grey "(empty)": none coloured,
    a hundred dark at most; with data, the sparsest panel had 369 and 401 (and a loaded CI
    machine's workers' panel, plotting few counters, 144 coloured)."""
    pixels = np.asarray(image.convert("RGB")).astype(int)
    height, width = pixels.shape[:2]
    top, content = 36, height - 36 - 28
    blank = {}
    for name, ((x0, x1, y0, y1), what) in PANELS.items():
        area = pixels[
            top + int(y0 * content) + 28 : top + int(y1 * content) - 6,
            int(x0 * width) + 6 : int(x1 * width) - 6,
        ]
        colour = int(((area.max(axis=2) - area.min(axis=2)) > 60).sum())
        ink = int((area.mean(axis=2) < 110).sum())
        if (colour < 50) if what == "colour" else (ink < 150):
            blank[name] = (colour, ink)
    return blank


@pytest.mark.long
@needs_chromium
def test_every_panel_draws(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    _home(tmp_path, monkeypatch)
    rrd = tmp_path / "run.rrd"
    # Long enough (about 2 s) for every worker to send its counters several times: the
    # workers' panel plots rates between them (a 0.2 s run left it nearly empty).
    zendyn_json("run", "--robot", "ur5", "--ticks", "8000", "--batch", "16", "--window", "1",
                "--placement", "balanced", "--rerun-save", str(rrd), "--json", "-", "--quiet")  # fmt: skip
    web, grpc = free_port(), free_port()
    viewer = subprocess.Popen(
        [_rerun_binary(), "--serve-web", "--bind", "127.0.0.1", "--port", str(grpc),
         "--web-viewer-port", str(web), str(rrd)],
        stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, start_new_session=True,
    )  # fmt: skip
    try:
        time.sleep(2.0)
        url = f"http://127.0.0.1:{web}/?url=rerun%2Bhttp://127.0.0.1:{grpc}/proxy"
        image = screenshot(url, tmp_path / "panels.png", lambda shot: not blank_panels(shot))
    finally:
        _end_viewer(viewer)
    assert not blank_panels(image), f"blank panels (colour, ink): {blank_panels(image)}"
