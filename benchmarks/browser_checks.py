"""A headless Chromium on the web viewer: start it, screenshot a page until it has drawn, and
measure the screenshots. Shared by tests/test_review_browser.py (which skips where
`find_browser` finds no browser) and benchmarks/bench_viewer.py (which times the open).

Chromium is Debian's package with software GL through SwiftShader, driven by Playwright.
"Drawn" is measured on the screenshots: the viewer's own interface is grey and white, so
what the data adds is colour (the Turbo depth maps, the map points).
"""
from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np

CHROMIUM_ARGS = ["--no-sandbox", "--disable-gpu", "--use-gl=angle", "--use-angle=swiftshader",
                 "--enable-unsafe-swiftshader", "--disable-quic", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update",
                 "--disable-sync", "--disable-dev-shm-usage"]
VIEWPORT = {"width": 1280, "height": 800}
#: Drawing under software GL on a busy machine takes long; the test waits this at most.
DRAW_TIMEOUT_S = 300.0


def chromium_path() -> str | None:
    for name in ("/usr/bin/chromium", shutil.which("chromium"), shutil.which("chromium-browser")):
        if name and Path(name).is_file() and os.access(name, os.X_OK):
            return name
    return None


class BrowserMissing(RuntimeError):
    """No Chromium or no Playwright here; the message says what to install."""


def find_browser():
    """(playwright's sync_playwright, chromium path), or BrowserMissing naming what is missing."""
    exe = chromium_path()
    if exe is None:
        raise BrowserMissing("no Chromium: `apt-get install chromium` (make setup does it where "
                             "apt can install packages); the browser review test needs it")
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        raise BrowserMissing("playwright is not installed: pip install -e '.[test]'") from None
    return sync_playwright, exe


def pixel_stats(png: Path, box: tuple[float, float, float, float] = (0, 0, 1, 1)) -> dict:
    """Statistics of a screenshot region (box: x0, y0, x1, y1 as fractions of the size).

    std: standard deviation of the luminance (0..255); colourful: share of pixels
    with HSV saturation > 0.35 and value > 0.25 (the data's colour maps, not the
    grey interface); colours: distinct RGB values (quantised to 4 bits a channel).
    """
    from PIL import Image

    img = np.asarray(Image.open(png).convert("RGB"), dtype=np.float32)
    H, W = img.shape[:2]
    x0, y0, x1, y1 = box
    img = img[int(y0 * H):int(y1 * H), int(x0 * W):int(x1 * W)]
    mx, mn = img.max(axis=2), img.min(axis=2)
    sat = np.where(mx > 0, (mx - mn) / np.maximum(mx, 1), 0)
    lum = img @ np.array([0.299, 0.587, 0.114], dtype=np.float32)
    q = (img.astype(np.uint32) >> 4)
    colours = len(np.unique(q[..., 0] << 8 | q[..., 1] << 4 | q[..., 2]))
    return {"std": float(lum.std()), "colourful": float(np.mean((sat > 0.35) & (mx > 64))),
            "colours": colours}


def screenshot_change(a: Path, b: Path) -> float:
    """Share of pixels that differ (by more than 8 of 255 in a channel) between two shots."""
    from PIL import Image

    x = np.asarray(Image.open(a).convert("RGB"), dtype=np.int16)
    y = np.asarray(Image.open(b).convert("RGB"), dtype=np.int16)
    if x.shape != y.shape:
        return 1.0
    return float(np.mean(np.abs(x - y).max(axis=2) > 8))


def wait_drawn(page, path: Path, ready, timeout: float = DRAW_TIMEOUT_S, every: float = 2.0
               ) -> tuple[dict, float]:
    """Screenshot `page` to `path` until `ready(path)` holds and the next screenshot is the
    same picture (under 0.2 % of the pixels changed: the data has stopped streaming in, the
    plots and the time line have stopped growing); (stats of the last shot, seconds)."""
    t0 = time.monotonic()
    prev = path.with_name(path.stem + ".previous.png")
    was_ready = False
    while True:
        page.screenshot(path=str(path), timeout=timeout * 1000)
        is_ready = ready(path)
        if is_ready and was_ready and screenshot_change(prev, path) < 0.002:
            prev.unlink(missing_ok=True)
            return pixel_stats(path), time.monotonic() - t0
        if time.monotonic() - t0 > timeout:
            raise AssertionError(f"not drawn within {timeout:.0f} s; last screenshot {path}: "
                                 f"{pixel_stats(path)}")
        was_ready = is_ready
        path.replace(prev)
        time.sleep(every)


#: Regions of the viewer's screenshot (fractions of the viewport), for its default layout
#: (blueprint panel on the left, the 3D map next to it, the 2D views on the right).
MAP_BOX = (0.20, 0.10, 0.55, 0.62)
FRAME_BOX = (0.62, 0.10, 0.98, 0.62)


def viewer_ready(png: Path) -> bool:
    return (pixel_stats(png, MAP_BOX)["colourful"] > 0.01
            and pixel_stats(png, FRAME_BOX)["colourful"] > 0.10)


@contextlib.contextmanager
def open_page(playwright, exe: str):
    """A page of a headless Chromium with a fresh profile in a temporary folder; on exit the
    browser is closed and its profile (megabytes of caches) removed."""
    with tempfile.TemporaryDirectory(prefix="afmap_chromium_", ignore_cleanup_errors=True) as profile:
        context = playwright.chromium.launch_persistent_context(
            profile, executable_path=exe, headless=True, args=CHROMIUM_ARGS, viewport=VIEWPORT)
        try:
            yield context.pages[0] if context.pages else context.new_page()
        finally:
            context.close()
