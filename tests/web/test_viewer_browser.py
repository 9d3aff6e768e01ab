"""The live view in Debian's headless chromium: the canvas is drawn, and changes as the map grows."""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import numpy as np
import pytest

from viewer_runs import free_port, map_desk

CHROMIUM = os.environ.get("FUSEMAP_CHROMIUM", "/usr/bin/chromium")
FLAGS = ["--headless", "--no-sandbox", "--use-gl=swiftshader", "--enable-unsafe-swiftshader", "--disable-gpu",
         "--disable-quic", "--no-first-run", "--disable-background-networking", "--disable-component-update",
         "--disable-sync"]

pytestmark = pytest.mark.skipif(
    not Path(CHROMIUM).is_file(),
    reason=f"no chromium at {CHROMIUM}: `apt-get install -y chromium` (or set FUSEMAP_CHROMIUM) for the browser tests",
)


def _artifacts(tmp_path: Path) -> Path:
    """Screenshots go to $FUSEMAP_ARTIFACTS (kept, git-ignored by the caller's choice) or the test's tmp dir."""
    p = Path(os.environ.get("FUSEMAP_ARTIFACTS", tmp_path))
    p.mkdir(parents=True, exist_ok=True)
    return p


def _canvas(page) -> np.ndarray:
    import cv2

    png = page.locator("canvas").first.screenshot()
    img = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR)
    assert img is not None and img.size > 0
    return img


def _drawn_fraction(img: np.ndarray) -> float:
    """Share of pixels that differ from the most common colour (the background)."""
    flat = img.reshape(-1, 3).astype(np.int32)
    packed = (flat[:, 0] << 16) | (flat[:, 1] << 8) | flat[:, 2]
    values, counts = np.unique(packed, return_counts=True)
    return float(1.0 - counts.max() / len(packed))


def test_viewer_canvas_is_drawn_and_follows_the_map(tmp_path):
    sync_api = pytest.importorskip("playwright.sync_api", reason="playwright is not installed (pip install playwright)")
    import importlib.util, pathlib, sys
    sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1]))
    from shared_data import dataset
    from web.viewer import LiveViewer

    run = map_desk(dataset("tum_fr1_desk_9"))
    viewer = LiveViewer("127.0.0.1", free_port(), map_interval_s=0.0, frame_interval_s=0.0)
    out = _artifacts(tmp_path)
    try:
        view = viewer.session("desk", "TUM fr1_desk")
        for fv, d in zip(run.views[:4], run.deltas[:4]):
            view.update_frame(fv)
            view.update_map(d)
        assert viewer.flush(30.0)
        with sync_api.sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=CHROMIUM, args=FLAGS, headless=True)
            try:
                page = browser.new_page(viewport={"width": 960, "height": 640})
                page.goto(viewer.url, wait_until="domcontentloaded", timeout=60000)
                page.wait_for_selector("canvas", state="visible", timeout=60000)
                page.wait_for_timeout(4000)  # the backlog arrives and software WebGL draws it
                first = _canvas(page)
                page.screenshot(path=str(out / "viewer_desk_4_frames.png"))
                assert _drawn_fraction(first) > 0.01, "the viewer's canvas is blank"
                for fv, d in zip(run.views[4:], run.deltas[4:]):
                    view.update_frame(fv)
                    view.update_map(d)
                assert viewer.flush(30.0)
                page.wait_for_timeout(3000)
                second = _canvas(page)
                page.screenshot(path=str(out / "viewer_desk_9_frames.png"))
                assert first.shape == second.shape
                changed = np.abs(first.astype(int) - second.astype(int)).max(axis=2) > 8
                assert changed.mean() > 0.001, "the canvas did not change as the map grew"
            finally:
                browser.close()
    finally:
        viewer.close()
    assert not viewer.errors
    if shutil.which("true"):
        assert (out / "viewer_desk_9_frames.png").is_file()
