"""The web app's HTTP API against the real server process (``mosculp serve`` under uvicorn on a
free loopback port, its own data folder): a clip through all stages, every download checked,
keypoint corrections re-running from the HMM, bad input, and a restart in the middle of a job.
"""
from __future__ import annotations

import io
import json
import os
import time
from pathlib import Path

import numpy as np
import pytest

requests = pytest.importorskip("requests")
pytest.importorskip("fastapi")
pytest.importorskip("uvicorn")

from mosculp.testing.data import SHARED_DATA  # noqa: E402
from mosculp.web.process import ServerProcess  # noqa: E402

os.environ.setdefault("ANNY_CACHE_DIR", str(Path.home() / ".cache" / "mosculp" / "anny"))
CLIPS = SHARED_DATA / "clips"
CLIP = CLIPS / "dance_studio.mp4"
SMALL = CLIPS / "dribble_portrait.mp4"
SPAN = 12  # frames of the clip each job processes: the whole pipeline in about a minute on 2 cores
SIZE = ("--render-size", "640")   # renders and previews 640x360 (the default 1280 takes 4x the render time)
pytestmark = pytest.mark.slow


def wait_for(url: str, pred, poll: float = 1.0, what: str = "job") -> dict:
    """Poll ``GET url`` until ``pred(json)``; a job that fails ends the wait with its error."""
    while True:
        j = requests.get(url, timeout=30).json()
        if pred(j):
            return j
        if j.get("status") == "failed":
            pytest.fail(f"{what} failed: {j.get('error')}")
        time.sleep(poll)


def upload(server: ServerProcess, path: Path, end: int | None = SPAN, name: str | None = None):
    q = {"name": name or path.name, "start": 0}
    if end is not None:
        q["end"] = end
    with open(path, "rb") as f:
        return requests.post(f"{server.url}/api/jobs", params=q, data=f, timeout=120)


@pytest.fixture(scope="module")
def finished(tmp_path_factory):
    """A server with one job of ``SPAN`` frames of dance_studio run to the end: (server, job)."""
    if not CLIP.exists():
        pytest.skip(f"{CLIP} is absent (the shared clips are not on this machine)")
    data = tmp_path_factory.mktemp("web-data")
    server = ServerProcess(data, *SIZE)
    print(f"web API test data folder: {data}")
    try:
        r = upload(server, CLIP)
        assert r.status_code == 201, r.text
        done = wait_for(f"{server.url}/api/jobs/{r.json()['id']}", lambda j: j["status"] == "done")
        yield server, done
    finally:
        server.stop()


def get(server, path, **kw):
    return requests.get(server.url + path, timeout=60, **kw)


def test_job_runs_all_stages_and_reports_them(finished):
    server, job = finished
    assert job["name"] == "dance_studio.mp4" and job["options"]["frames"] == SPAN
    assert [job["stages"][s]["state"] for s in ("track", "fit", "sculpt", "render")] == ["done"] * 4
    listed = get(server, "/api/jobs").json()["jobs"]
    assert [j["id"] for j in listed] == [job["id"]]
    # the event stream of a finished job: one message, the job as JSON, then the stream ends
    r = get(server, f"/api/jobs/{job['id']}/events", stream=True)
    assert r.headers["content-type"].startswith("text/event-stream")
    msgs = [json.loads(line[5:]) for line in r.iter_lines(decode_unicode=True) if line.startswith("data:")]
    assert len(msgs) == 1 and msgs[0]["status"] == "done" and msgs[0]["id"] == job["id"]


def test_downloads(finished):
    import av
    import cv2
    import trimesh
    server, job = finished
    base = f"/api/jobs/{job['id']}/files"
    names = {f["name"] for f in get(server, base).json()["files"]}
    assert names >= {"still.png", "growing.mp4", "scene.png", "turntable.mp4", "sculpture.stl", "sculpture.3mf",
                     "sculpture.glb", "collection.glb", "body.glb", "body.npz", "keypoints.npz", "keypoints.json"}

    def fetch(name):
        r = get(server, f"{base}/{name}")
        assert r.status_code == 200, (name, r.text[:200])
        return r.content

    for name in ("still.png", "scene.png"):
        img = cv2.imdecode(np.frombuffer(fetch(name), np.uint8), cv2.IMREAD_COLOR)
        assert img.shape == (360, 640, 3), name                # 1920x1080 clip, longest side 640
        assert img.std() > 5, name                             # not blank (the scene is a pale room)
    with av.open(io.BytesIO(fetch("growing.mp4"))) as c:
        frames = [f for f in c.decode(video=0)]
    assert len(frames) == SPAN and (frames[0].width, frames[0].height) == (640, 360)
    with av.open(io.BytesIO(fetch("turntable.mp4"))) as c:
        assert sum(1 for _ in c.decode(video=0)) == 48
    stl = trimesh.load(io.BytesIO(fetch("sculpture.stl")), file_type="stl")
    assert stl.is_watertight and stl.volume > 0
    room = np.array([210.0, 210.0, 245.0])                   # mm: the default bed (Ender-3) less its margins
    assert (stl.extents <= room + 0.5).all() and (stl.extents / room).max() == pytest.approx(1, abs=3e-3)
    m3 = trimesh.load(io.BytesIO(fetch("sculpture.3mf")), file_type="3mf", force="mesh")
    assert abs(m3.volume - stl.volume) / stl.volume < 0.01
    glb = trimesh.load(io.BytesIO(fetch("sculpture.glb")), file_type="glb")
    assert len(glb.geometry) >= 9                              # a mesh per part
    assert fetch("body.glb")[:4] == b"glTF" and fetch("collection.glb")[:4] == b"glTF"
    kp = np.load(io.BytesIO(fetch("keypoints.npz")))
    assert kp["keypoints"].shape == (SPAN, 33, 2)
    kj = json.loads(fetch("keypoints.json"))
    np.testing.assert_allclose(np.array(kj["keypoints"], float), kp["keypoints"], atol=0.006)
    body = np.load(io.BytesIO(fetch("body.npz")))
    assert body["pose"].shape == (SPAN, 18, 3) and body["translation"].shape == (SPAN, 3)
    # only names from the fixed list reach the work folder
    for bad in ("run.json", "..%2Frun.json", "detections.npz", "..%2F..%2Fjobs.sqlite"):
        r = get(server, f"{base}/{bad}")
        assert r.status_code == 404 and "error" in r.json(), bad


def test_frames_and_keypoints(finished):
    import cv2
    server, job = finished
    jid = job["id"]
    kp = get(server, f"/api/jobs/{jid}/keypoints").json()
    assert kp["frames"] == SPAN and kp["image_size"] == [1920, 1080] and len(kp["joints"]) == 33
    assert np.array(kp["keypoints"], float).shape == (SPAN, 33, 2)
    one = get(server, f"/api/jobs/{jid}/keypoints", params={"frame": 7}).json()
    assert one["keypoints"] == [kp["keypoints"][7]]
    r = get(server, f"/api/jobs/{jid}/frames/{SPAN - 1}")
    assert r.headers["content-type"] == "image/jpeg"
    img = cv2.imdecode(np.frombuffer(r.content, np.uint8), cv2.IMREAD_COLOR)
    assert img.shape == (540, 960, 3)
    assert get(server, f"/api/jobs/{jid}/frames/{SPAN}").status_code == 404


def test_style_preview(finished):
    import cv2
    server, job = finished
    jid = job["id"]
    style = get(server, f"/api/jobs/{jid}/style").json()["style"]
    assert len(style["parts"]) == 14 and style["span"] == [0, SPAN - 1]

    def preview(**kw):
        r = requests.post(f"{server.url}/api/jobs/{jid}/preview", json=kw, timeout=300)
        return r, (cv2.imdecode(np.frombuffer(r.content, np.uint8), cv2.IMREAD_COLOR)
                   if r.status_code == 200 else None)

    r, full = preview()
    assert r.status_code == 200 and full.shape == (360, 640, 3), r.text[:200]
    r, body_only = preview(parts=["torso", "head"])
    assert body_only.shape == full.shape
    changed = (np.abs(full.astype(int) - body_only.astype(int)).max(-1) > 30).mean()
    assert changed > 0.005                              # the arms and legs are gone from the image
    r, metal = preview(materials={p: "metal" for p in style["parts"]})
    assert (np.abs(full.astype(int) - metal.astype(int)).max(-1) > 30).mean() > 0.005
    for bad, words in (({"parts": []}, "last part"), ({"lights": []}, "last light"),
                       ({"transparency": 0.9}, "0-0.8"), ({"materials": {"torso": "gold"}}, "materials"),
                       ({"span": [0, SPAN + 10]}, "span"), ({"colour": 1}, "unknown style keys")):
        r, _ = preview(**bad)
        assert r.status_code == 400 and words in r.json()["error"], (bad, r.text)


def test_the_job_saves_its_preview_state(finished):
    """Issue 23 point 3: the job process saves the rendering window's state beside the render;
    a preview of the same folder and settings reads it, and restyles to the server's bytes."""
    import cv2
    from mosculp.render.preview import Preview
    from mosculp.web.styles import PREVIEW_KEYFRAMES
    server, job = finished
    wd = Path(server.data) / "jobs" / job["id"] / "work"
    assert (wd / "render" / "preview.npz").is_file()
    r = requests.post(f"{server.url}/api/jobs/{job['id']}/preview", json={"transparency": 0.3}, timeout=300)
    served = cv2.cvtColor(cv2.imdecode(np.frombuffer(r.content, np.uint8), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
    pv = Preview(wd, device="auto", size=640, keyframe_counts=PREVIEW_KEYFRAMES)
    try:
        assert pv.loaded
        assert np.array_equal(pv.image({"transparency": 0.3}), served)
    finally:
        pv.release()


def test_corrections_rerun_from_the_hmm(finished):
    server, job = finished
    jid = job["id"]
    kp0 = np.array(get(server, f"/api/jobs/{jid}/keypoints").json()["keypoints"], float)
    det_mtime = (server.data / "jobs" / jid / "work" / "detections.npz").stat().st_mtime_ns
    r = requests.post(f"{server.url}/api/jobs/{jid}/done", timeout=30)
    assert r.status_code == 400 and "no corrections" in r.json()["error"]
    for bad in ({"frame": SPAN}, {"frame": 3, "joint": 40, "x": 1, "y": 1}, {"frame": 3, "joint": 15, "x": 5000, "y": 1}):
        r = requests.post(f"{server.url}/api/jobs/{jid}/corrections", json=bad, timeout=30)
        assert r.status_code == 400, bad
    target = kp0[5, 15] + [25.0, -15.0]                   # the left wrist of frame 5, dragged
    r = requests.post(f"{server.url}/api/jobs/{jid}/corrections", timeout=30,
                      json={"frame": 5, "joint": "left_wrist", "x": target[0], "y": target[1]})
    assert r.status_code == 200
    r = requests.post(f"{server.url}/api/jobs/{jid}/corrections", json={"frame": 9, "all_correct": True}, timeout=30)
    assert set(r.json()["corrections"]) == {"5", "9"}
    r = requests.post(f"{server.url}/api/jobs/{jid}/done", timeout=30)
    assert r.status_code == 200 and r.json()["status"] == "queued"
    after = wait_for(f"{server.url}/api/jobs/{jid}", lambda j: j["status"] == "done" and j["hmm_runs"] == 1)
    assert all(after["stages"][s]["state"] == "done" for s in ("track", "fit", "sculpt", "render"))
    kp1 = np.array(get(server, f"/api/jobs/{jid}/keypoints").json()["keypoints"], float)
    np.testing.assert_allclose(kp1[5, 15], target, atol=0.01)       # the clamped joint is where it was put
    np.testing.assert_allclose(kp1[9], kp0[9], atol=0.01)          # the frame marked correct is unchanged
    assert np.abs(kp1[[4, 6], 15] - kp0[[4, 6], 15]).max() > 1     # the HMM moved its neighbours
    # the detections were reused (only the HMM and later stages ran again)
    assert (server.data / "jobs" / jid / "work" / "detections.npz").stat().st_mtime_ns == det_mtime


def test_depth_flips_refit_from_the_fit(finished):
    """Issue 22 point 4 (the API): the 3D window's data lists each limb's unsure stretches; a
    flip is stored with the job (bad ones refused), and Refit re-runs from the fit on: the
    detections and the track are reused, the fit's record says which frames were flipped."""
    server, job = finished
    jid = job["id"]
    wait_for(f"{server.url}/api/jobs/{jid}", lambda j: j["status"] == "done")
    work = server.data / "jobs" / jid / "work"
    r = get(server, f"/api/jobs/{jid}/depth")
    assert r.status_code == 200
    d = r.json()
    assert set(d["unsure"]) == {"arm.L", "arm.R", "leg.L", "leg.R"} and d["depth_corrections"] == []
    for stretches in d["unsure"].values():
        assert all(0 <= a <= b < SPAN for a, b in stretches)
    for bad in ({"limb": "arm.X", "frames": [1, 2]}, {"limb": "arm.L", "frames": [4, 2]},
                {"limb": "arm.L", "frames": [2, SPAN]}, {"limb": "arm.L", "frames": [1, 2], "segment": "middle"},
                {"limb": "arm.L", "frames": ["1", 2]}, {"limb": "arm.L", "frames": [1, 2], "move_m": 0},
                {"limb": "arm.L", "frames": [1, 2], "move_m": 1.5}, {"limb": "arm.L", "frames": [1, 2], "move_m": "0.1"}):
        r = requests.post(f"{server.url}/api/jobs/{jid}/depth", json=bad, timeout=30)
        assert r.status_code == 400, (bad, r.text)
    r = requests.post(f"{server.url}/api/jobs/{jid}/depth", json={"limb": "arm.L", "frames": [3, 7]}, timeout=30)
    assert r.status_code == 200 and r.json()["depth_corrections"] == [{"limb": "arm.L", "frames": [3, 7],
                                                                      "segment": "upper"}]
    r = requests.post(f"{server.url}/api/jobs/{jid}/depth", json={"limb": "leg.R", "frames": [1, 2], "segment": "lower",
                                                                   "move_m": -0.1}, timeout=30)     # a move
    assert r.status_code == 200 and r.json()["depth_corrections"][1] == {"limb": "leg.R", "frames": [1, 2],
                                                                         "segment": "lower", "move_m": -0.1}
    det, keys = (work / "detections.npz").stat().st_mtime_ns, (work / "keypoints.npz").stat().st_mtime_ns
    r = requests.post(f"{server.url}/api/jobs/{jid}/refit", timeout=30)
    assert r.status_code == 200 and r.json()["status"] == "queued"
    after = wait_for(f"{server.url}/api/jobs/{jid}", lambda j: j["status"] == "done")
    assert all(after["stages"][s]["state"] == "done" for s in ("track", "fit", "sculpt", "render"))
    fit = json.loads((work / "fit.json").read_text())
    assert fit["stage1"]["limb_depth"]["arm.L"]["corrected"] == [3, 4, 5, 6, 7]
    assert fit["stage1"]["limb_depth"]["leg.R"]["moved"] == [1, 2] and fit["stage1"]["limb_depth"]["arm.L"]["moved"] == []
    assert (work / "detections.npz").stat().st_mtime_ns == det and (work / "keypoints.npz").stat().st_mtime_ns == keys
    assert get(server, f"/api/jobs/{jid}/depth").json()["depth_corrections"][0]["frames"] == [3, 7]


@pytest.fixture
def small_limit(tmp_path):
    """A server refusing uploads over 1 MB."""
    with ServerProcess(tmp_path / "data", "--max-upload-mb", "1") as s:
        yield s


def job_folders(server):
    return sorted(p.name for p in (server.data / "jobs").iterdir())


def test_not_a_video(small_limit):
    s = small_limit
    r = requests.post(f"{s.url}/api/jobs", params={"name": "notes.mp4"}, data=b"hello, not a video\n" * 100)
    assert r.status_code == 400 and "notes.mp4" in r.json()["error"] and "not a readable video" in r.json()["error"]
    if CLIP.exists():                                   # a video cut short: refused with the reason
        r = requests.post(f"{s.url}/api/jobs", params={"name": "cut.mp4"}, data=CLIP.read_bytes()[:60000])
        assert r.status_code == 400 and "truncated" in r.json()["error"]
    import cv2
    png = cv2.imencode(".png", np.full((64, 64, 3), 128, np.uint8))[1].tobytes()
    r = requests.post(f"{s.url}/api/jobs", params={"name": "still.png"}, data=png)
    assert r.status_code == 400 and "single image" in r.json()["error"]
    assert job_folders(s) == [] and get(s, "/api/jobs").json()["jobs"] == []


def test_oversized_upload(small_limit):
    s = small_limit
    big = os.urandom(3 * 2 ** 20)
    r = requests.post(f"{s.url}/api/jobs", data=big)                    # announced by Content-Length
    assert r.status_code == 413 and "limit is 1 MB" in r.json()["error"]
    chunks = (big[i:i + 65536] for i in range(0, len(big), 65536))     # chunked: refused while it streams
    r = requests.post(f"{s.url}/api/jobs", data=chunks)
    assert r.status_code == 413 and "over the limit" in r.json()["error"]
    assert job_folders(s) == []


def test_client_file_name_never_reaches_the_file_system(small_limit, tmp_path):
    if not SMALL.exists():
        pytest.skip(f"{SMALL} is absent")
    s = small_limit
    r = upload(s, SMALL, end=4, name="../../etc/passwd")
    assert r.status_code == 201, r.text
    job = r.json()
    assert job["name"] == "passwd"
    folder = s.data / "jobs" / job["id"]
    assert sorted(p.name for p in folder.iterdir() if p.is_file()) == ["input.mp4"]
    assert (folder / "input.mp4").read_bytes() == SMALL.read_bytes()
    assert not (s.data.parent / "etc").exists() and not (s.data / "etc").exists()
    r = requests.post(f"{s.url}/api/jobs", params={"name": "../../etc/passwd"}, data=b"root:x:0:0")
    assert r.status_code == 400 and "passwd" in r.json()["error"] and "../" not in r.json()["error"]


def test_unknown_job(small_limit):
    s = small_limit
    for path in ("/api/jobs/0123456789ab", "/api/jobs/nosuchjob/files/still.png", "/api/jobs/0123456789ab/keypoints",
                 "/api/jobs/..%2F..%2Fetc/events", "/api/jobs/0123456789ab/frames/0"):
        r = get(s, path)
        assert r.status_code == 404 and "error" in r.json(), path
    r = requests.post(f"{s.url}/api/jobs/0123456789ab/preview", json={})
    assert r.status_code == 404 and "no job" in r.json()["error"]


def test_restart_resumes_unfinished_jobs(finished):
    """Kill the server in the middle of a job (after its track stage); a new server on the same
    data folder finishes it from there, and the earlier job is still listed with its files."""
    server, first = finished
    r = upload(server, CLIP, end=SPAN - 6)
    jid = r.json()["id"]
    wait_for(f"{server.url}/api/jobs/{jid}", lambda j: j["stages"]["track"]["state"] == "done"
             and j["stage"] in ("fit", "sculpt"), poll=0.5)
    server.kill()
    work = server.data / "jobs" / jid / "work"
    kp_mtime = (work / "keypoints.npz").stat().st_mtime_ns
    again = ServerProcess(server.data, *SIZE)
    try:
        listed = {j["id"]: j for j in get(again, "/api/jobs").json()["jobs"]}
        assert set(listed) == {first["id"], jid}
        assert listed[first["id"]]["status"] == "done"
        done = wait_for(f"{again.url}/api/jobs/{jid}", lambda j: j["status"] == "done")
        assert done["options"]["frames"] == SPAN - 6
        assert (work / "keypoints.npz").stat().st_mtime_ns == kp_mtime      # track was not run again
        assert np.load(work / "body.npz")["pose"].shape[0] == SPAN - 6
        r = get(again, f"/api/jobs/{first['id']}/files/sculpture.stl")
        assert r.status_code == 200 and len(r.content) > 10000
    finally:
        again.stop()
