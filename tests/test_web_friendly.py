"""The API behind the friendly page (issue 26, section 5): the job estimate from measured stage
costs, undo of a keypoint correction, and Done keeping the last results until the new ones exist.

The routes' functions called in-process (no worker thread runs: Done only queues the job) over
a data folder holding one finished job whose work folder has a small keypoint track and a file
for every download. The HTTP side (strict bodies, 400s) is the guard's, tested in
``test_web_guard.py``; the page over a real server in ``test_web_browser.py``.
"""
from __future__ import annotations

import json

import numpy as np
import pytest

pytest.importorskip("fastapi")

from pydantic import ValidationError  # noqa: E402

from mosculp.keypoints.temporal import Track  # noqa: E402
from mosculp.web.api_errors import ApiError  # noqa: E402
from mosculp.web.artifacts import ARTIFACTS  # noqa: E402
from mosculp.web.config import ServeConfig  # noqa: E402
from mosculp.web.routes import corrections as corr_routes  # noqa: E402
from mosculp.web.routes import jobs as job_routes  # noqa: E402
from mosculp.web.routes import rendering  # noqa: E402
from mosculp.web.services import Services  # noqa: E402
from mosculp.web.estimate import (BASIS, MEASURED, MEASURED_RENDER_SIZE, START_S, job_estimate,  # noqa: E402
                                  observed_seconds, server_table)
from mosculp.web.jobs import JobStore, fresh_stages  # noqa: E402
from mosculp.workdir import STAGES, WorkDir  # noqa: E402

T, W, H = 6, 640, 360


def finished_job(data) -> str:
    """A done job of ``T`` frames: keypoints (33 joints on a line), a sculpture record and a
    stand-in file for each other download -> its id."""
    store = JobStore(data)
    jid = store.new_id()
    wd = WorkDir(store.workdir(jid)).make()
    kp = np.tile(np.stack([np.linspace(100, 420, 33), np.full(33, 180.0)], -1), (T, 1, 1)).astype(np.float32)
    Track(kp, np.ones((T, 33), np.float32), np.ones(T, bool), np.zeros((T, 33), bool), np.zeros((T, 3), bool),
          np.ones(33, np.float32), (W, H), 30.0).save(wd.keypoints)
    for a in ARTIFACTS.values():
        p = store.workdir(jid) / a.path
        p.parent.mkdir(parents=True, exist_ok=True)
        if not p.exists():
            p.write_bytes(b"x" * 100)
    wd.sculpture_json.write_text(json.dumps({"parts": ["torso", "head"], "frames": [0, T - 1]}))
    store.add(jid, "clip.mp4", "input.mp4", {"start": 0, "end": T, "frames": T, "width": W, "height": H, "fps": 30.0})
    stages = {s: dict(v, state="done") for s, v in fresh_stages().items()}
    store.update(jid, status="done", stages=stages)
    return jid


class Api:
    """The routes of one job, called as functions."""

    def __init__(self, data):
        self.jid = finished_job(data)
        self.services = Services.build(ServeConfig(data=data, render_size=640))

    @property
    def job(self):
        return self.services.store.get(self.jid)

    def correct(self, **body) -> dict:
        import asyncio
        c = corr_routes.Correction.model_validate({"frame": 2, **body})
        return asyncio.run(corr_routes.corrections(c, self.job, self.services))["corrections"]

    def files(self) -> set[str]:
        return {f["name"] for f in self.services.view(self.job)["files"]}

    def style_status(self) -> int:
        try:
            rendering.style(self.job, self.services)
            return 200
        except ApiError as e:
            return e.status


@pytest.fixture
def api(tmp_path):
    return Api(tmp_path)


def test_estimate_grows_with_the_clip_and_the_render_size():
    e30, e300 = job_estimate(30), job_estimate(300)
    assert e300["total"] > e30["total"] > 0
    assert e30["total"] == pytest.approx(sum(e30["stages"].values()), abs=0.2)
    # Done re-runs the HMM, not the detector: less than the whole job, more than the later stages
    later = sum(e300["stages"][s] for s in STAGES[1:])
    assert later < e300["rerun"] < e300["total"]
    fixed, per = MEASURED["render"]
    big = job_estimate(300, render_size=2 * MEASURED_RENDER_SIZE)["stages"]["render"]
    assert big == pytest.approx(fixed + 4 * per * 300, abs=0.1)      # 4x the pixels
    assert "measured" in e30["basis"]


def stage_records(wd: WorkDir, frames: int, seconds: dict[str, float], t0: float = 1.7e9) -> None:
    """The records a finished job's stages write, dated as if each took ``seconds[stage]``."""
    import os
    for p in (wd.track_json, wd.fit_json, wd.sculpture_json, wd.render_json, wd.print_json):
        p.parent.mkdir(parents=True, exist_ok=True)
    sec = {"detect_s": seconds["track"] - seconds["hmm"] - START_S, "hmm_s": seconds["hmm"]}
    wd.track_json.write_text(json.dumps({"frames": frames, "seconds": sec}))
    t = t0
    for stage, p in zip(STAGES, (wd.track_json, wd.fit_json, wd.sculpture_json, wd.render_json, wd.print_json)):
        t += seconds[stage] if stage != "track" else 0.0
        if not p.exists():
            p.write_text("{}")
        os.utime(p, (t, t))


def test_estimate_from_the_servers_own_jobs(tmp_path):
    truth = {"track": (12.0, 0.1), "hmm": (0.5, 0.02), "fit": (20.0, 2.0), "sculpt": (5.0, 1.5), "render": (40.0, 0.5),
             "print": (30.0, 0.2)}
    folders = []
    for i, n in enumerate((10, 40, 90)):
        wd = WorkDir(tmp_path / f"job{i}").make()
        stage_records(wd, n, {s: f + p * n for s, (f, p) in truth.items()})
        folders.append(wd.root)
    assert observed_seconds(folders[1])["fit"] == pytest.approx(20 + 2 * 40, abs=0.01)
    table, size, basis = server_table(folders, 640)
    for s, (f, p) in truth.items():
        assert table[s] == pytest.approx((f, p), abs=0.02), s
    assert size == 640 and "last 3 finished job(s)" in basis and "10-90 frames" in basis
    one, _, _ = server_table(folders[2:], 640)               # one span: the measured split, scaled to it
    e = job_estimate(90, 640, one, 640)
    assert e["stages"]["fit"] == pytest.approx(20 + 2 * 90, abs=0.2)
    import os                                               # a print beside the render that ended first
    t_render = (folders[0] / "render" / "render.json").stat().st_mtime
    os.utime(folders[0] / "sculpture" / "print.json", (t_render - 5, t_render - 5))
    assert observed_seconds(folders[0])["print"] == 0.0 and observed_seconds(folders[0])["render"] > 0
    (folders[0] / "fit.json").unlink()                      # a job without its records is left out
    assert observed_seconds(folders[0]) is None
    assert server_table([], 640) == (MEASURED, MEASURED_RENDER_SIZE, BASIS)


def test_estimate_route_and_job_view(api):
    r = job_routes.estimate(api.services, 90)
    assert r["stages"] == job_estimate(90, 640)["stages"] and r["frames"] == 90
    for bad in (1, -5, 10 ** 9):
        with pytest.raises(ApiError) as e:
            job_routes.estimate(api.services, bad)
        assert e.value.status == 400
    assert api.services.view(api.job)["estimate"]["stages"] == job_estimate(T, 640)["stages"]
    empty = Services.build(ServeConfig(data=api.services.store.data / "empty", render_size=640))
    assert empty.estimate(90) == job_estimate(90, 640)                # no job yet: the measured table


def test_undo_of_each_correction(api):
    moved = api.correct(joint="left_wrist", x=300.5, y=200.0)
    assert moved == {"2": {"all": None, "joints": {"15": [300.5, 200.0]}}}
    both = api.correct(all_correct=True)
    assert len(both["2"]["all"]) == 33
    assert api.correct(unset_all=True) == moved
    assert api.correct(unset_joint=15) == {}
    assert api.correct(frame=4, unset_joint="nose") == {}            # nothing to take back
    assert api.services.view(api.job)["corrections"] == 0
    for bad in ({"unset_all": "yes"}, {"unset_joint": "tail"}, {"unset": 3}, {"unset_joint": 1.5}):
        with pytest.raises(ValidationError):
            api.correct(**bad)
    with pytest.raises(ApiError) as e:
        api.correct(unset_joint=40)
    assert e.value.status == 400 and "outside 0-32" in e.value.message


def test_done_keeps_the_last_results_until_the_new_ones(api):
    before = api.files()
    assert {"sculpture.stl", "still.png", "body.glb", "keypoints.json"} <= before
    api.correct(all_correct=True)
    r = corr_routes.done(api.job, api.services)
    assert r["status"] == "queued" and r["retrack"]
    assert api.files() == before                                      # nothing vanishes
    assert api.style_status() == 200                                  # the rendering window still works
    assert api.services.need_done(api.job, "a preview") == api.services.previous(api.job)
    assert (api.services.previous(api.job) / "sculpture" / "sculpture.json").exists()
    # the re-run reaches the fit: its files are being rewritten, the later stages' stay
    st = fresh_stages()
    st["track"]["state"], st["fit"]["state"] = "done", "running"
    api.services.store.update(api.jid, status="running", stages=st)
    now = api.files()
    assert "body.glb" not in now and {"sculpture.stl", "still.png", "keypoints.json"} <= now
    assert api.style_status() == 200
    # done again: the window reads the work folder, and the renderer built from the copy is dropped
    forgot = []
    api.services.previews.forget = forgot.append
    api.services.store.update(api.jid, status="done", stages={s: dict(v, state="done") for s, v in st.items()})
    assert api.services.need_done(api.job, "a preview") == api.services.store.workdir(api.jid)
    assert forgot == [api.jid]
    # a first run (no Done before) offers nothing of a stage not finished, and no rendering window
    api.services.store.update(api.jid, status="running", stages=st, retrack=False, hmm_runs=0)
    assert "still.png" not in api.files() and api.style_status() == 409
