"""The web app in real Chromium (Debian's ``chromium``, driven by Playwright; no browser is
downloaded): upload a clip, wait for the stages, drag a joint and mark a frame correct, see the
HMM re-run, toggle a body part and see the preview change, see the 3D canvas draw, download the
STL. Screenshots of each window are saved in a folder the test prints.
"""
from __future__ import annotations

import io
import os
import shutil
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("fastapi")
sync_api = pytest.importorskip("playwright.sync_api", reason="playwright (pip) is not installed")

from mosculp.web.process import ServerProcess  # noqa: E402

os.environ.setdefault("ANNY_CACHE_DIR", str(Path.home() / ".cache" / "mosculp" / "anny"))
CLIP = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "clips" / "dance_studio.mp4"
SPAN = 12
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
BACKGROUND = np.array([0x20, 0x24, 0x28])   # the 3D window's clear colour
pytestmark = [pytest.mark.slow,
              pytest.mark.skipif(CHROMIUM is None, reason="Debian's chromium is not installed (apt-get install chromium)")]


def png_pixels(data: bytes) -> np.ndarray:
    import cv2
    return cv2.cvtColor(cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)


@pytest.fixture
def page(tmp_path):
    if not CLIP.exists():
        pytest.skip(f"{CLIP} is absent (the shared clips are not on this machine)")
    shots = Path(os.environ.get("MOSCULP_SCREENSHOTS", tmp_path / "screenshots"))
    shots.mkdir(parents=True, exist_ok=True)
    print(f"\nbrowser test screenshots: {shots}")
    with ServerProcess(tmp_path / "data", "--render-size", "640") as server, sync_api.sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=CHROMIUM, args=[
            "--no-sandbox", "--use-gl=angle", "--use-angle=swiftshader", "--enable-unsafe-swiftshader"])
        pg = browser.new_page(viewport={"width": 1500, "height": 1300}, accept_downloads=True)
        errors: list[str] = []
        pg.on("pageerror", lambda e: errors.append(str(e)))
        pg.goto(server.url + "/")
        yield pg, shots, server, errors
        browser.close()


def wait_job(pg, status: str = "done") -> None:
    """Until the job shown ends (no time limit: the stages take minutes on 2 cores)."""
    pg.wait_for_selector("#job-status[data-status=done], #job-status[data-status=failed]", state="attached", timeout=0)
    assert pg.get_attribute("#job-status", "data-status") == status, pg.inner_text("#error")


def preview_version(pg) -> int:
    return int(pg.get_attribute("#preview", "data-version") or 0)


def wait_preview(pg, after: int) -> np.ndarray:
    """Until the preview image is newer than version ``after``; -> its pixels as drawn."""
    pg.wait_for_function(f"Number(document.querySelector('#preview').dataset.version || 0) > {after}"
                         " && document.querySelector('#preview').dataset.state === 'ready'", timeout=0)
    return png_pixels(pg.locator("#preview").screenshot())


def test_three_windows(page):
    import trimesh
    pg, shots, server, errors = page
    pg.set_input_files("#file", str(CLIP))
    pg.fill("#end", str(SPAN))
    pg.click("#upload")
    pg.wait_for_selector("#stages li[data-stage=track]", timeout=60000)
    wait_job(pg)
    states = [pg.get_attribute(f"#stages li[data-stage={s}]", "class") for s in ("track", "fit", "sculpt", "render")]
    assert states == ["done"] * 4
    pg.screenshot(path=str(shots / "page.png"), full_page=True)

    # 3D window: the sculpture drawn over the background
    pg.wait_for_selector("#three[data-state=ready]", state="attached", timeout=0)
    pg.wait_for_timeout(500)
    canvas = png_pixels(pg.locator("#three canvas").screenshot(path=str(shots / "3d_sculpture.png")))
    drawn = (np.abs(canvas.astype(int) - BACKGROUND).max(-1) > 40).mean()
    assert drawn > 0.02, f"only {drawn:.4f} of the 3D canvas differs from the background"
    pg.check("input[name=show3d][value=body]")
    pg.wait_for_selector("#three[data-model=body][data-state=ready]", state="attached", timeout=0)
    assert pg.is_enabled("#play")                              # the fitted body is animated
    pg.locator("#three").screenshot(path=str(shots / "3d_body.png"))

    # rendering window: toggling a part changes the preview; the last part stays
    first = wait_preview(pg, 0)
    pg.locator("#render-window").screenshot(path=str(shots / "render_all_parts.png"))
    v = preview_version(pg)
    pg.uncheck("input.part[value=torso]")
    no_torso = wait_preview(pg, v)
    changed = (np.abs(first.astype(int) - no_torso.astype(int)).max(-1) > 30).mean()
    assert changed > 0.003, f"the preview changed in only {changed:.4f} of its pixels"
    pg.locator("#render-window").screenshot(path=str(shots / "render_no_torso.png"))
    values = [b.get_attribute("value") for b in pg.locator("input.part:checked").all()]
    for v in values[1:]:
        pg.uncheck(f"input.part[value='{v}']")
    last = pg.locator("input.part:checked")
    assert last.count() == 1
    last.first.click()                                         # refused: stays checked, says why
    assert last.count() == 1 and "cannot be deselected" in pg.inner_text("#preview-status")

    # downloads: the printable STL
    with pg.expect_download() as dl:
        pg.click("#files a[download='sculpture.stl']")
    stl = trimesh.load(io.BytesIO(Path(dl.value.path()).read_bytes()), file_type="stl")
    assert stl.is_watertight
    room = np.array([210.0, 210.0, 245.0])                   # mm: the default bed (Ender-3) less its margins
    assert (stl.extents <= room + 0.5).all() and (stl.extents / room).max() == pytest.approx(1, abs=3e-3)

    # 2D keypoint window: drag a joint, mark a frame correct, Done re-runs the HMM
    pg.wait_for_function("window.mosculp.kp && window.mosculp.img", timeout=0)
    pg.evaluate("(t) => { const s = document.querySelector('#scrub'); s.value = t;"
                " s.dispatchEvent(new Event('input')); }", 6)
    pg.wait_for_function("window.mosculp.frame === 6 && window.mosculp.img.src.endsWith('/frames/6')", timeout=0)
    x, y = pg.evaluate("""() => { const s = window.mosculp, c = document.querySelector('#kp-canvas');
        const r = c.getBoundingClientRect(), k = c.width / s.kp.image_size[0], p = s.kp.keypoints[6][15];
        return [r.left + p[0] * k * r.width / c.width, r.top + p[1] * k * r.height / c.height]; }""")
    pg.mouse.move(x, y)
    pg.mouse.down()
    pg.mouse.move(x + 15, y + 10, steps=4)
    pg.mouse.up()
    pg.wait_for_function("document.querySelector('#n-corrections').textContent === '1'", timeout=0)
    pg.click("#all-correct")
    pg.wait_for_function("window.mosculp.kp.corrections['6'] && window.mosculp.kp.corrections['6'].all",
                         timeout=0)
    pg.locator("#kp-window").screenshot(path=str(shots / "keypoints_marked.png"))
    assert pg.inner_text("#hmm-runs") == "0"
    pg.click("#done")
    pg.wait_for_function("document.querySelector('#hmm-runs').textContent === '1'", timeout=0)
    pg.wait_for_function("window.mosculp.kp && window.mosculp.kp.hmm_runs === 1", timeout=0)
    pg.locator("#kp-window").screenshot(path=str(shots / "keypoints_after_hmm.png"))
    status = pg.get_attribute("#job-status", "data-status")
    assert status in ("queued", "running", "done")             # fit, sculpt and render follow the HMM
    assert errors == [], errors
