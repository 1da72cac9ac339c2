"""End to end in headless Chromium: ``dancingbox live --web`` on the synthetic scene, the page
loaded, every part clicked on a frozen frame (at the most interior pixel of its ground-truth
mask in that very frame), Track pressed; skeleton frames must reach the page, both canvases
must draw, and a screenshot is kept (tmp path; with DANCINGBOX_UPDATE_FIGURES=1 also
rt/web/figures/web_preview.png, the README's picture).

Needs Debian's ``chromium`` and ``chromium-driver`` (``.ci/run`` installs them) and selenium
(the ``test`` extra); never downloads a browser.
"""

from __future__ import annotations

import base64
import os
import shutil
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np
import pytest

from rt.sources import synthetic_scene

CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
DRIVER = shutil.which("chromedriver") or "/usr/bin/chromedriver"
FIGURE = Path(__file__).resolve().parents[3] / "rt" / "web" / "figures" / "web_preview.png"
# A light scene (2 cores, maybe shared): 480x360 at 15 fps.
W, H, FPS = 480, 360, 15
SCENE = {"preset": "humanoid6", "width": W, "height": H, "fps": FPS}
FLAGS = ("--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync",
         "--window-size=1200,820")


def wait_for(fn, timeout_s: float, what: str, diag=None):  # noqa: ANN001, ANN201
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        value = fn()
        if value:
            return value
        time.sleep(0.2)
    raise AssertionError(f"timed out after {timeout_s:g} s waiting for {what}"
                         + (f"; state: {diag()}" if diag else ""))


@pytest.fixture
def live_url(tmp_path: Path) -> Iterator[str]:
    """A running ``dancingbox live --source synthetic --web 127.0.0.1:0``; yields its URL.

    On a busy machine box frames reach the generator late and it drops those older than
    ``max_age_ms`` (250); this test is about the page, not latency, so it keeps them."""
    config = tmp_path / "graph.toml"
    config.write_text('[stages.generator]\nkind = "generator"\nparams = { max_age_ms = 60000 }\n')
    err = tempfile.TemporaryFile()
    proc = subprocess.Popen([sys.executable, "-m", "rt.cli", "live", "--source", "synthetic",
                             "--width", str(W), "--height", str(H), "--fps", str(FPS),
                             "--config", str(config),
                             "--web", "127.0.0.1:0", "--quiet", "--seconds", "150"],
                            stdout=subprocess.DEVNULL, stderr=err)

    def url() -> str | None:
        err.seek(0)
        for line in err.read().decode(errors="replace").splitlines():
            if line.startswith("web preview: "):
                return line.split(": ", 1)[1].strip()
        assert proc.poll() is None, "dancingbox live exited early"
        return None

    try:
        yield wait_for(url, 60, "the web preview URL")
    finally:
        proc.terminate()
        try:
            proc.wait(15)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
        err.close()


@pytest.fixture
def browser() -> Iterator:
    if not (Path(CHROMIUM).exists() and Path(DRIVER).exists()):
        pytest.fail("Chromium is not installed: apt-get install -y chromium chromium-driver")
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    profile = tempfile.mkdtemp(prefix="dbx-chromium-")
    opts = webdriver.ChromeOptions()
    opts.binary_location = CHROMIUM
    for flag in (*FLAGS, f"--user-data-dir={profile}"):
        opts.add_argument(flag)
    driver = webdriver.Chrome(options=opts, service=Service(DRIVER))
    try:
        yield driver
    finally:
        driver.quit()
        shutil.rmtree(profile, ignore_errors=True)


def interior_points(scene, frame_id: int) -> list[tuple[int, int, int]]:  # noqa: ANN001
    """(part, x, y): each visible part's most interior pixel in the scene's frame."""
    labels = scene.render(frame_id).gt.labels
    out = []
    for k in range(1, int(labels.max()) + 1):
        mask = (labels == k).astype(np.uint8)
        if mask.any():
            dist = cv2.distanceTransform(mask, cv2.DIST_L2, 5)
            y, x = np.unravel_index(int(np.argmax(dist)), dist.shape)
            out.append((k - 1, int(x), int(y)))
    return out


def canvas_pixels(driver, element_id: str) -> np.ndarray:  # noqa: ANN001
    data = driver.execute_script(
        f"return document.getElementById('{element_id}').toDataURL('image/png');")
    png = base64.b64decode(data.split(",", 1)[1])
    return cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR)


def test_page_prompts_parts_and_shows_the_skeleton(live_url: str, browser,  # noqa: ANN001
                                                   tmp_path: Path) -> None:
    from selenium.webdriver.common.by import By

    d = browser
    d.get(live_url)
    stat = lambda key: d.execute_script(f"return window.dbx && window.dbx.stats.{key};")  # noqa: E731
    wait_for(lambda: stat("frames"), 30, "video frames on the page")
    scene = synthetic_scene(SCENE)
    d.find_element(By.ID, "freeze").click()
    fid = d.execute_script("return window.dbx.state.prompt.frameId;")
    assert isinstance(fid, int)
    points = interior_points(scene, fid)
    assert len(points) >= 4, points
    # The synthetic puppet never stops moving and the tracker keeps ~1 s of frames, so the
    # clicks (real DOM events into the page's handlers) and Track go in one script; a person
    # holds the puppet still instead.
    d.execute_script("""
        const [points, w, h] = arguments;
        const video = document.getElementById('video');
        const r = video.getBoundingClientRect();
        for (const [part, x, y] of points) {
          document.querySelector(`#parts button[data-part="${part}"]`).click();
          video.dispatchEvent(new MouseEvent('click', {bubbles: true,
            clientX: r.left + (x + 0.5) * r.width / w, clientY: r.top + (y + 0.5) * r.height / h}));
        }
        document.getElementById('start').click();
    """, points, W, H)
    sent = d.execute_script("return window.dbx.state.lastPrompt;")
    assert sent["frame_id"] == fid
    assert [p["part"] for p in sent["points"]] == [p for p, _, _ in points]
    for p, (_, x, y) in zip(sent["points"], points, strict=True):  # each click hit its pixel
        assert abs(p["x"] - x) <= 1.5 and abs(p["y"] - y) <= 1.5, (p, x, y)
    wait_for(lambda: d.execute_script("return window.dbx.state.prompt.frameId === null;"), 10,
             "the prompt to be accepted")
    assert d.execute_script("return window.dbx.stats.errors;") == []
    page_state = lambda: d.execute_script(  # noqa: E731
        "return [window.dbx.stats, document.getElementById('hud').textContent, "
        "document.getElementById('message').textContent];")
    wait_for(lambda: (stat("skeletonFrames") or 0) >= 5, 90,
             "5 skeleton frames on the page", page_state)
    wait_for(lambda: (stat("statsMessages") or 0) >= 1, 10, "a stats message")
    assert stat("boxFrames") > 0
    assert "glass-to-skeleton" in d.find_element(By.ID, "hud").text
    time.sleep(1.0)  # a few more frames with overlays
    img = canvas_pixels(d, "video")
    assert img.shape[:2] == (H, W) and img.std() > 10  # the picture, not a blank canvas
    view = canvas_pixels(d, "view3d")
    bg = np.array([0x14, 0x10, 0x0E])  # the scene's background colour (BGR)
    drawn = np.abs(view.astype(int) - bg).sum(axis=2) > 30
    assert drawn.mean() > 0.002  # grid, boxes and skeleton lines
    shot = tmp_path / "web_preview.png"
    d.save_screenshot(str(shot))
    page = cv2.imread(str(shot))
    assert page is not None and page.std() > 10
    small = cv2.resize(page, (page.shape[1] * 3 // 4, page.shape[0] * 3 // 4),
                       interpolation=cv2.INTER_AREA)
    if os.environ.get("DANCINGBOX_UPDATE_FIGURES"):  # refresh the docs' copy on request only
        FIGURE.parent.mkdir(parents=True, exist_ok=True)
        cv2.imwrite(str(FIGURE), small, [cv2.IMWRITE_PNG_COMPRESSION, 9])
        # headless screenshots can miss the WebGL layer; the canvas read back is what it drew
        cv2.imwrite(str(FIGURE.with_name("web_view3d.png")), view,
                    [cv2.IMWRITE_PNG_COMPRESSION, 9])
