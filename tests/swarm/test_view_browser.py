"""The served web viewer loads in headless Chromium and draws the mission, not a blank page.

Needs Debian's ``chromium`` (``apt-get install chromium``) and Playwright's Python package
(the ``test`` extra), which drives the system browser; Playwright's own browser download is not
used. WebGPU is not available headless, so the viewer falls back to WebGL on SwiftShader (the
CPU rasteriser: ``--use-angle=swiftshader --enable-unsafe-swiftshader``).
"""

from __future__ import annotations

import shutil
import socket
import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("rerun")
playwright = pytest.importorskip("playwright.sync_api")
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
pytestmark = pytest.mark.skipif(CHROMIUM is None, reason="needs Debian's chromium package")

from swarm.cli import main  # noqa: E402
from swarm.view.content import robot_rgb  # noqa: E402
from swarm.view.session import replay  # noqa: E402

CHROMIUM_ARGS = ["--no-sandbox", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
                 "--ignore-gpu-blocklist"]  # fmt: skip
LOAD_LIMIT_S = 400.0  # a hang guard: the software rasteriser on a loaded 2-core box is slow
# (150 s ran out once while the box ran the whole suite ~5x slower than usual: 28 min)
SHOT_TIMEOUT_MS = 120_000  # one screenshot, same reason (Playwright's default is 30 s)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def robot_pixels(png: bytes, robot: int, tol: int = 10) -> int:
    """How many pixels of the screenshot have robot ``robot``'s colour."""
    from io import BytesIO

    from PIL import Image

    img = np.asarray(Image.open(BytesIO(png)).convert("RGB")).astype(int)
    return int((np.abs(img - np.array(robot_rgb(robot))).max(axis=2) <= tol).sum())


def screenshot(url: str, out: Path, *, min_pixels: int = 40, robots: int = 5) -> dict:
    """Open ``url`` in headless Chromium until the robots' colours show (or the hang guard);
    save the screenshot that showed them (or the last one) to ``out``; returns what was seen.

    The viewport is small (960 x 540): SwiftShader rasterises every pixel on the CPU, and the
    robots' markers and paths still cover hundreds of pixels each at that size."""
    errors: list[str] = []
    with playwright.sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, headless=True, args=CHROMIUM_ARGS)
        page = browser.new_page(viewport={"width": 960, "height": 540})
        page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
        page.goto(url)
        deadline = time.monotonic() + LOAD_LIMIT_S
        shown: list[int] = []
        while time.monotonic() < deadline:
            time.sleep(3.0)
            # software rendering of the viewer on a loaded 2-core box: a screenshot has taken
            # over Playwright's default 30 s while the rest of the suite ran beside it
            png = page.screenshot(timeout=SHOT_TIMEOUT_MS)
            shown = [robot_pixels(png, i) for i in range(robots)]
            if sum(c >= min_pixels for c in shown) >= robots - 1:
                break  # (each screenshot of the software-rendered page costs ~10 s)
        out.write_bytes(png)
        browser.close()
    return {"pixels": shown, "errors": errors}


@pytest.mark.slow
@pytest.mark.timeout(900)
def test_the_served_web_viewer_draws_the_mission_in_headless_chromium(tmp_path: Path) -> None:
    run = tmp_path / "run"
    argv = ["run", "case2", "--seed", "1", "--snapshot-at", "10", "--out", str(run), "--quiet",
            "--json"]  # fmt: skip
    assert main(argv) == 0
    options = {"serve": True, "web_port": _free_port(), "grpc_port": _free_port()}
    viewer, _counts = replay(run, sink_options=options)
    try:
        seen = screenshot(viewer.url, tmp_path / "viewer.png")
    finally:
        viewer.rec.disconnect()
    assert not [e for e in seen["errors"] if "Data source failed" in e], seen["errors"]
    # The map is drawn: at least four of the five robots' colours cover pixels of the page
    # (markers, paths, planned segments), which a blank or loading page does not have.
    assert sum(c >= 40 for c in seen["pixels"]) >= 4, seen["pixels"]
