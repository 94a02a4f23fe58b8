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

from mosculp.testing.data import SHARED_DATA  # noqa: E402
from mosculp.web.process import ServerProcess  # noqa: E402

os.environ.setdefault("ANNY_CACHE_DIR", str(Path.home() / ".cache" / "mosculp" / "anny"))
CLIP = SHARED_DATA / "clips" / "dance_studio.mp4"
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


# ------------------------------------------------------------------ issue 26: the friendly first screen
FEW = 4             # frames of the job below: the stages in minutes on a loaded 2-core machine
SHOTS = Path(os.environ["MOSCULP_SCREENSHOTS"]) if os.environ.get("MOSCULP_SCREENSHOTS") else None   # a copy too


class App:
    """One server and one browser page for the tests below, which run in order on one real job
    (and copies of it: the stages take long on a loaded 2-core machine)."""

    def __init__(self, server, browser, shots: Path):
        self.server, self.browser, self.shots = server, browser, shots
        self.errors: list[str] = []
        self.pg = self.new_page()

    def new_page(self):
        pg = self.browser.new_page(viewport={"width": 1500, "height": 1300}, accept_downloads=True)
        pg.on("pageerror", lambda e: self.errors.append(str(e)))
        pg.goto(self.server.url + "/")
        return pg

    def shot(self, name: str, locator=None) -> Path:
        """A screenshot into the test's folder (and ``$MOSCULP_SCREENSHOTS`` when set)."""
        p = self.shots / name
        (locator.screenshot(path=str(p)) if locator is not None else self.pg.screenshot(path=str(p), full_page=True))
        if SHOTS is not None:
            SHOTS.mkdir(parents=True, exist_ok=True)
            shutil.copy(p, SHOTS / name)
        return p

    def api(self, path: str, method: str = "GET", **kw):
        import requests
        r = requests.request(method, self.server.url + path, timeout=120, **kw)
        assert r.ok, r.text
        return r.json()


@pytest.fixture(scope="module")
def app(tmp_path_factory):
    if not CLIP.exists():
        pytest.skip(f"{CLIP} is absent (the shared clips are not on this machine)")
    tmp = tmp_path_factory.mktemp("web-friendly")
    shots = tmp / "screenshots"
    shots.mkdir()
    print(f"\nbrowser test screenshots: {shots} (and {SHOTS})")
    with ServerProcess(tmp / "data", "--render-size", "640") as server, sync_api.sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=CHROMIUM, args=[
            "--no-sandbox", "--use-gl=angle", "--use-angle=swiftshader", "--enable-unsafe-swiftshader"])
        a = App(server, browser, shots)
        a.jobs = {}
        yield a
        browser.close()


def test_first_screen_explains(app):
    pg = app.pg
    pg.wait_for_function("document.querySelectorAll('#estimate-table tbody tr').length === 3", timeout=60000)
    works = pg.inner_text("#works")
    for words in ("One person", "whole body", "static camera", "turns or zooms", "walks with the person", "approximate"):
        assert words in works, works
    assert not pg.is_visible("main") and not pg.is_visible("#preview")       # no empty windows, no broken image
    assert pg.is_visible("#no-jobs")
    est = app.api("/api/jobs/estimate?frames=300")
    assert est["total"] > 0 and "measured" in est["basis"] and set(est["stages"]) == {"track", "fit", "sculpt", "render", "print"}
    assert "measured" in pg.inner_text("#estimate-basis")
    # the times shown for 3, 10 and 30 s clips grow with the clip's length
    rows = [app.api(f"/api/jobs/estimate?frames={30 * s}")["total"] for s in (3, 10, 30)]
    assert rows[0] < rows[1] < rows[2]
    # a picked clip gets its own estimate: FEW frames asked for
    pg.fill("#end", str(FEW))
    pg.fill("#person-height", "172")              # the dancer's height, for the fit (checked below)
    pg.set_input_files("#file", str(CLIP))
    pg.wait_for_selector("#estimate-total", timeout=30000)
    text = pg.inner_text("#estimate-pick")
    assert "dance_studio.mp4" in text and f"{FEW} frames" in text, text
    app.shot("first_screen.png")


def test_stage_names_and_time_left(app):
    pg = app.pg
    pg.click("#upload")                        # the clip and span picked on the first screen
    pg.wait_for_selector("#stages li[data-stage=track]", timeout=60000)
    names, lefts, shot = set(), [], False
    while (status := pg.get_attribute("#job-status", "data-status")) not in ("done", "failed"):
        names |= set(pg.locator("#stages li b").all_inner_texts())
        if (s := pg.get_attribute("#time-left", "data-seconds")):
            lefts.append(int(s))
            assert "left" in pg.inner_text("#time-left")
        if not shot and pg.get_attribute("#stages li[data-stage=fit]", "class") == "running":
            assert "left" in pg.inner_text("#stages li[data-stage=fit]")
            app.shot("stages_running.png", pg.locator("#status"))
            shot = True
        pg.wait_for_timeout(500)
    assert status == "done", pg.inner_text("#error")
    assert names == {"finding the person", "fitting the body", "carving the sculpture", "rendering",
                     "making the print files"}
    assert shot and len(lefts) >= 3 and lefts[0] > lefts[-1] > 0       # the time left counts down
    assert pg.inner_text("#time-left") == ""                            # done: nothing left
    app.jobs["dance"] = pg.get_attribute("body", "data-job")
    row = pg.locator(f"#job-list tr[data-job='{app.jobs['dance']}']")
    assert "dance_studio.mp4" in row.inner_text() and row.get_attribute("data-status") == "done"
    # the height typed on the first screen reached the fit: the body is 1.72 m tall
    import requests
    import torch
    from mosculp.body.model import height_of, shared_body
    job = next(j for j in app.api("/api/jobs")["jobs"] if j["id"] == app.jobs["dance"])
    assert job["options"]["person_height_cm"] == 172
    r = requests.get(f"{app.server.url}/api/jobs/{app.jobs['dance']}/files/body.npz", timeout=60)
    body = shared_body("cpu")
    ph = torch.as_tensor(np.load(io.BytesIO(r.content))["phenotype"][None], dtype=body.dtype)
    assert abs(float(height_of(body, ph)) - 1.72) < 0.03
    assert row.locator("button.delete").count() == 1 and row.locator("button.retry").count() == 0


def joint_on_screen(pg, t: int, j: int) -> tuple[float, float]:
    return tuple(pg.evaluate("""([t, j]) => { const s = window.mosculp, c = document.querySelector('#kp-canvas');
        const r = c.getBoundingClientRect(), k = c.width / s.kp.image_size[0], p = s.kp.keypoints[t][j];
        return [r.left + p[0] * k * r.width / c.width, r.top + p[1] * k * r.height / c.height]; }""", [t, j]))


def test_undo_of_a_correction(app):
    pg = app.pg
    jid = app.jobs["dance"]
    pg.wait_for_function("window.mosculp.kp && window.mosculp.img", timeout=0)
    pg.evaluate("(t) => { const s = document.querySelector('#scrub'); s.value = t; s.dispatchEvent(new Event('input')); }", 2)
    pg.wait_for_function("window.mosculp.frame === 2 && window.mosculp.img.src.endsWith('/frames/2')", timeout=0)
    assert pg.evaluate("window.mosculp.JOINT_R") >= 6 and pg.evaluate("window.mosculp.GRAB_R") >= 14
    before = pg.evaluate("window.mosculp.kp.keypoints[2][15]")
    x, y = joint_on_screen(pg, 2, 15)
    pg.mouse.move(x + 9, y + 7)                                    # 11 px off the joint: within the grab radius
    pg.wait_for_function("window.mosculp.hover === 15", timeout=5000)
    assert pg.evaluate("document.querySelector('#kp-canvas').style.cursor") == "grab"
    app.shot("keypoints_hover.png", pg.locator("#kp-window"))
    pg.mouse.down()
    pg.mouse.move(x + 40, y + 25, steps=5)
    pg.mouse.up()
    pg.wait_for_function("document.querySelector('#n-corrections').textContent === '1'", timeout=30000)
    moved = app.api(f"/api/jobs/{jid}/keypoints?frame=2")["corrections"]["2"]["joints"]["15"]
    assert np.hypot(moved[0] - before[0], moved[1] - before[1]) > 5
    pg.click("#all-correct")
    pg.wait_for_function("window.mosculp.kp.corrections['2'] && window.mosculp.kp.corrections['2'].all", timeout=30000)
    assert "re-runs" in pg.inner_text("#done-hint") and "about" in pg.inner_text("#done")
    app.shot("keypoints_corrected.png", pg.locator("#kp-window"))
    pg.click("#undo")                                              # takes back "all correct"
    pg.wait_for_function("!window.mosculp.kp.corrections['2'].all", timeout=30000)
    assert app.api(f"/api/jobs/{jid}/keypoints?frame=2")["corrections"]["2"]["joints"]["15"] == moved
    pg.keyboard.press("Control+z")                                 # takes back the move
    pg.wait_for_function("document.querySelector('#n-corrections').textContent === '0'", timeout=30000)
    assert app.api(f"/api/jobs/{jid}/keypoints?frame=2")["corrections"] == {}
    assert pg.evaluate("window.mosculp.kp.keypoints[2][15]") == before          # the joint is drawn back
    assert pg.is_disabled("#undo") and pg.is_disabled("#done")
    app.shot("keypoints_undone.png", pg.locator("#kp-window"))


def copy_job(app, job_id: str, name: str) -> str:
    """A done copy of job ``job_id`` (its folder copied into a new record of the server's store)."""
    from mosculp.web.jobs import JobStore
    store = JobStore(app.server.data)
    src = store.get(job_id)
    jid = store.new_id()
    shutil.copytree(store.folder(job_id), store.folder(jid), ignore=shutil.ignore_patterns("frames", "previous"))
    store.add(jid, name, src.input, src.options)
    store.update(jid, status="done", stages=src.stages)
    return jid


def test_retry_of_a_failed_job(app):
    from mosculp.web.jobs import JobStore
    pg = app.pg
    jid = app.jobs["dance"]
    # the job's render failed (as a renderer crash would leave it): its stages before stay finished
    store = JobStore(app.server.data)
    stages = store.get(jid).stages
    stages["render"]["state"] = "failed"
    store.update(jid, status="failed", stages=stages, error="render: the GL context was lost")
    pg.reload()
    row = pg.locator(f"#job-list tr[data-job='{jid}']")
    row.wait_for(timeout=30000)
    assert row.get_attribute("data-status") == "failed" and row.locator("button.retry").count() == 1
    assert row.locator("button.delete").count() == 1
    pg.wait_for_function("document.querySelector('#error').textContent.includes('GL context')", timeout=30000)
    app.shot("job_failed.png")
    row.locator("button.retry").click()
    pg.wait_for_selector("#job-status[data-status=queued], #job-status[data-status=running]", state="attached",
                         timeout=30000)
    assert pg.locator(f"#job-list tr[data-job='{jid}'] button.retry").count() == 0
    wait_job(pg)
    assert pg.locator(f"#job-list tr[data-job='{jid}']").get_attribute("data-status") == "done"
    assert pg.get_attribute("#stages li[data-stage=render]", "class") == "done"
    assert pg.is_hidden("#error")
    app.shot("job_retried_done.png")


SLOW_PREVIEWS = """
// before the page's own scripts: the previews of job window.slowJob reach the page 4 s late (as a
// job's first preview can) and as a 7x5 image, and each preview image drawn is logged with the
// job selected then
(() => {
  const TINY_PNG = "data:image/png;base64,iVBORw0KGgoAAAANSUhEUgAAAAcAAAAFCAIAAAAG+GGPAAAAHklEQVQIHWXBAQEAAAABIP4fa5YBqsgpcoqcIqfIGe/WC77JHjvgAAAAAElFTkSuQmCC";
  const real = window.fetch;
  window.fetch = async (url, opts) => {
    const r = await real(url, opts);
    if (!window.slowJob || !String(url).includes(`/jobs/${window.slowJob}/preview`)) return r;
    await new Promise((s) => setTimeout(s, 4000));
    const tiny = await (await real(TINY_PNG)).blob();
    return new Response(tiny, { status: 200, headers: r.headers });
  };
  window.loads = [];
  document.addEventListener('load', (e) => {
    if (e.target.id === 'preview') window.loads.push({w: e.target.naturalWidth, h: e.target.naturalHeight,
                                                      shown: document.querySelector('#jobs').value});
  }, true);
})();
"""


def test_wrong_job_preview_is_dropped(app):
    dance = app.jobs["dance"]
    other = copy_job(app, dance, "copy_of_dance.mp4")
    pg = app.browser.new_page(viewport={"width": 1500, "height": 1300})
    pg.on("pageerror", lambda e: app.errors.append(str(e)))
    pg.add_init_script(f"window.slowJob = '{other}';" + SLOW_PREVIEWS)
    pg.goto(app.server.url + "/")                                          # opens the newest job: the copy
    pg.wait_for_function(f"document.querySelector('#jobs').value === '{other}' && window.mosculp.previewBusy",
                         timeout=0)                                        # its preview is on its way
    pg.wait_for_timeout(300)
    assert pg.is_visible("#preview-spinner")
    app.shot("preview_in_flight.png", pg.locator("#render-window"))
    pg.select_option("#jobs", dance)                                       # switch while it is in flight
    pg.wait_for_function(f"window.loads.some((l) => l.shown === '{dance}')", timeout=0)
    pg.wait_for_function("!window.mosculp.previewBusy", timeout=0)
    pg.wait_for_timeout(4500)                                              # past any late reply
    loads = pg.evaluate("window.loads")
    assert loads and all(l["shown"] == dance for l in loads), loads
    assert all((l["w"], l["h"]) == (640, 360) for l in loads), loads      # the dance job's previews only
    assert pg.evaluate("window.mosculp.dropped") >= 1
    assert not pg.is_visible("#preview-spinner")
    app.shot("preview_after_switch.png", pg.locator("#render-window"))
    pg.close()


def test_limb_depth_flip(app):
    """Issue 22 point 4: the 3D window lists the fit's unsure stretches per limb; a stretch picked
    fills the flip form, Flip stores the flip with the job, the depth slider dragged and Move store
    a move, Refit re-runs the job and the fit's record has the flipped and the moved frames (that
    the track is reused is test_web_api's: this job is a copy, whose video path, and so its
    track's key, is new)."""
    import json

    from mosculp.web.jobs import JobStore
    pg = app.pg
    jid = copy_job(app, app.jobs["dance"], "dance_depth.mp4")
    pg.reload()
    pg.locator(f"#job-list tr[data-job='{jid}']").wait_for(timeout=30000)
    pg.select_option("#jobs", jid)
    # this job's table and timeline (opening a job clears the last one's)
    pg.wait_for_function("document.querySelectorAll('#unsure tbody tr').length === 4"
                         " && document.querySelectorAll('#unsure-bar .lane').length === 4", timeout=60000)
    assert pg.is_disabled("#refit") and pg.inner_text("#flips") == "none"
    runs = pg.locator("#unsure a.unsure-run")
    bars = pg.locator("#unsure-bar .unsure-seg")      # the timeline: one lane per limb, a bar per stretch
    assert bars.count() == runs.count()
    if runs.count():                                  # a stretch picked fills the form
        runs.first.click()
        assert pg.input_value("#flip-limb") == runs.first.get_attribute("data-limb")
        assert pg.input_value("#flip-from") == runs.first.get_attribute("data-from")
        bars.last.click()                             # and so does one on the timeline
        assert pg.input_value("#flip-from") == bars.last.get_attribute("data-from")
        assert pg.locator("#unsure-bar .picked").count() == 1
    pg.select_option("#flip-limb", "arm.L")
    pg.fill("#flip-from", "1")
    pg.fill("#flip-to", "2")
    pg.click("#flip")
    pg.wait_for_function("document.querySelector('#flips').textContent.includes('left arm')"
                         " || !document.querySelector('#error').hidden", timeout=30000)
    assert "1-2" in pg.inner_text("#flips") and not pg.is_disabled("#refit"), pg.inner_text("#error")
    flip = pg.locator("#unsure-bar .lane[data-limb='arm.L'] .flip-seg")      # the flip on the left arm's lane
    assert flip.count() == 1 and (flip.get_attribute("data-from"), flip.get_attribute("data-to")) == ("1", "2")
    # a move: the right foot dragged farther over frames 2-3 (the slider dragged by the mouse)
    pg.select_option("#flip-limb", "leg.R")
    pg.select_option("#flip-segment", "lower")
    pg.fill("#flip-from", "2")
    pg.fill("#flip-to", "3")
    assert pg.is_disabled("#move")                    # nothing to move by yet
    box = pg.locator("#move-cm").bounding_box()
    pg.mouse.move(box["x"] + box["width"] / 2, box["y"] + box["height"] / 2)
    pg.mouse.down()
    pg.mouse.move(box["x"] + 0.8 * box["width"], box["y"] + box["height"] / 2, steps=5)
    pg.mouse.up()
    cm = int(pg.input_value("#move-cm"))
    assert 5 <= cm <= 30 and "farther" in pg.inner_text("#move-cm-value") and not pg.is_disabled("#move"), cm
    pg.click("#move")
    pg.wait_for_function("document.querySelector('#flips').textContent.includes('moved')"
                         " || !document.querySelector('#error').hidden", timeout=30000)
    assert f"2-3 moved {cm} cm farther" in pg.inner_text("#flips"), pg.inner_text("#error")
    assert pg.locator("#unsure-bar .lane[data-limb='leg.R'] .move-seg").count() == 1
    work = JobStore(app.server.data).workdir(jid)
    app.shot("limb_depth_flip.png", pg.locator("#view3d"))
    pg.click("#refit")
    pg.wait_for_selector("#job-status[data-status=queued], #job-status[data-status=running]", state="attached",
                         timeout=30000)
    wait_job(pg)
    fit = json.loads((work / "fit.json").read_text())
    assert fit["stage1"]["limb_depth"]["arm.L"]["corrected"] == [1, 2]
    assert fit["stage1"]["limb_depth"]["leg.R"]["moved"] == [2, 3]
    pg.wait_for_function("document.querySelector('#flips').textContent.includes('1-2')", timeout=60000)
    app.shot("limb_depth_refitted.png", pg.locator("#view3d"))
    assert app.errors == [], app.errors


def test_done_keeps_the_old_results(app):
    pg = app.pg
    jid = app.jobs["dance"]
    pg.select_option("#jobs", jid)
    pg.wait_for_function(f"window.mosculp.job && window.mosculp.job.id === '{jid}' && window.mosculp.kp"
                         " && window.mosculp.img && window.mosculp.style", timeout=0)
    wait_preview(pg, 0)
    v = preview_version(pg)
    pg.click("#all-correct")
    pg.wait_for_function("!document.querySelector('#done').disabled", timeout=30000)
    hint = pg.inner_text("#done-hint")
    assert "re-runs" in hint and "fitting the body, carving the sculpture and rendering" in hint and "stay" in hint
    pg.click("#done")
    pg.wait_for_selector("#job-status[data-status=queued], #job-status[data-status=running]", state="attached", timeout=30000)
    files = [a.get_attribute("download") for a in pg.locator("#files a").all()]
    assert "sculpture.stl" in files and "still.png" in files                # the last results stay
    pg.uncheck("input.part[value=torso]")                                 # a style change while it re-runs
    wait_preview(pg, v)
    assert "torso" not in pg.evaluate("window.mosculp.goodStyle.parts")
    assert pg.get_attribute("#job-status", "data-status") in ("queued", "running")
    assert "left" in pg.inner_text("#time-left")
    app.shot("rerun_keeps_results.png")
    assert app.errors == [], app.errors
