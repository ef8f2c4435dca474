"""The web dashboard for real: headless Chromium loads Rerun's viewer served by `zendyn
dashboard --web`; the screenshot is not blank, and nothing listens outside loopback."""

from __future__ import annotations

import shutil
import signal
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import CLI, children, listening, running
from PIL import Image
from playwright.sync_api import sync_playwright
from zendyn.actors.transport import free_port, loopback_endpoint

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")


def screenshot(url: str, path: Path) -> Image.Image:
    """Debian's Chromium, driven by Playwright, loads `url` and waits until Rerun's viewer
    (a wasm application) has drawn; returns the screenshot."""
    args = ["--no-sandbox", "--disable-quic", "--no-first-run", "--disable-background-networking",
            "--disable-component-update", "--disable-sync", "--enable-unsafe-swiftshader"]  # fmt: skip
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=args)
        page = browser.new_page(viewport={"width": 1280, "height": 800})
        page.goto(url)
        page.wait_for_timeout(15_000)  # the wasm bundle compiles in real time
        page.screenshot(path=str(path), timeout=180_000, animations="disabled")
        browser.close()
    return Image.open(path).convert("RGB")


@pytest.mark.skipif(
    CHROMIUM is None, reason="Debian's chromium is not installed (.ci/run installs it)"
)
def test_web_viewer_renders_and_binds_loopback_only(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    for var in ("XDG_CONFIG_HOME", "XDG_DATA_HOME", "XDG_CACHE_HOME"):
        monkeypatch.setenv(var, str(tmp_path / var.lower()))
    subprocess.run(["rerun", "analytics", "disable"], capture_output=True, timeout=60, check=False)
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
        image = screenshot(url, tmp_path / "viewer.png")
        # Rerun's loading screen is dark and nearly uniform (about 300 colours at most);
        # its drawn UI, panels, graph and tables, is light with well over a thousand.
        colours = len(image.getcolors(maxcolors=1_000_000) or [])
        brightness = float(np.asarray(image.convert("L")).mean())
        assert colours > 800 and brightness > 100, (
            f"the viewer did not draw ({colours}, {brightness:.0f})"
        )
    finally:
        started = children(run.pid) | (children(dash.pid) if dash is not None else set())
        for proc in (dash, run):
            if proc is not None:
                proc.send_signal(signal.SIGINT)
                proc.wait(timeout=30)
    time.sleep(1.0)
    left = running(started)
    assert not left, f"processes left running: {left}"
