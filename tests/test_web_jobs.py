"""Jobs that outlive the server process (issue 26, rows 1 and 2): a Ctrl-C on ``mosculp serve``
stops the running job cleanly and queues it again, a restart resumes it from its last finished
stage; one server per data folder; failed jobs retried, finished ones deleted. Real server
processes and real signals.
"""
from __future__ import annotations

import os
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import pytest

requests = pytest.importorskip("requests")
pytest.importorskip("fastapi")

from mosculp.testing.clips import level_frames, write_clip  # noqa: E402
from mosculp.testing.data import SHARED_DATA  # noqa: E402
from mosculp.web.process import ServerProcess, free_port  # noqa: E402

pytestmark = pytest.mark.slow


def job_row(data: Path, jid: str) -> tuple[str, str | None]:
    """(status, error) of a job, read from the store as a restarted server would."""
    with sqlite3.connect(data / "jobs.sqlite") as db:
        return db.execute("SELECT status, error FROM jobs WHERE id = ?", (jid,)).fetchone()


def wait_job(server: ServerProcess, jid: str, pred, timeout: float = 900) -> dict:
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end:
        j = requests.get(f"{server.url}/api/jobs/{jid}", timeout=30).json()
        if pred(j):
            return j
        time.sleep(0.5)
    raise AssertionError(f"job {jid} did not get there in {timeout} s: {j}")


def test_second_server_on_one_data_folder_exits_with_one_line(tmp_path):
    with ServerProcess(tmp_path):
        r = subprocess.run([sys.executable, "-m", "mosculp.cli", "serve", "--data", str(tmp_path),
                            "--port", str(free_port())], capture_output=True, text=True, timeout=120)
    assert r.returncode != 0
    lines = [x for x in r.stderr.splitlines() if x.strip()]
    assert len(lines) == 1 and "another mosculp serve" in lines[0], r.stderr


def test_ctrl_c_requeues_the_job_and_a_restart_resumes_it(tmp_path):
    clip = SHARED_DATA / "clips" / "dribble_portrait.mp4"
    if not clip.exists():
        pytest.skip(f"{clip} is absent (the shared clips are not on this machine)")
    data = tmp_path / "data"
    server = ServerProcess(data, "--render-size", "320")
    try:
        with open(clip, "rb") as f:
            r = requests.post(f"{server.url}/api/jobs", params={"name": "d.mp4", "start": 0, "end": 6},
                              data=f, timeout=120)
        jid = r.json()["id"]
        j = wait_job(server, jid, lambda j: j["stages"]["track"]["state"] == "done" or j["status"] != "queued"
                     and j["stage"] in ("fit", "sculpt", "render"))
        assert j["status"] == "running", j
        det = data / "jobs" / jid / "work" / "detections.npz"
        mtime = det.stat().st_mtime_ns
    finally:
        os.killpg(server.proc.pid, signal.SIGINT)              # what a Ctrl-C in the terminal sends
        server.proc.wait(timeout=120)
    status, error = job_row(data, jid)
    assert (status, error) == ("queued", None)
    with ServerProcess(data, "--render-size", "320") as again:
        done = wait_job(again, jid, lambda j: j["status"] in ("done", "failed"))
    assert done["status"] == "done", done["error"]
    assert det.stat().st_mtime_ns == mtime                      # the track was not redone


def test_failed_job_retry_and_delete(tmp_path):
    clip = write_clip(tmp_path / "empty.mp4", level_frames(6, 64, 48))     # no person: the track fails
    with ServerProcess(tmp_path / "data") as server:
        r = requests.post(f"{server.url}/api/jobs", params={"name": "empty.mp4"}, data=clip.read_bytes(), timeout=60)
        jid = r.json()["id"]
        j = wait_job(server, jid, lambda j: j["status"] == "failed")
        first_error = j["error"]
        r = requests.post(f"{server.url}/api/jobs/{jid}/retry", timeout=30)
        assert r.status_code == 200 and r.json()["status"] == "queued" and r.json()["error"] is None
        j = wait_job(server, jid, lambda j: j["status"] == "failed")
        assert j["error"] == first_error
        r = requests.delete(f"{server.url}/api/jobs/{jid}", timeout=30)
        assert r.status_code == 200
        assert requests.get(f"{server.url}/api/jobs", timeout=30).json()["jobs"] == []
        assert not (server.data / "jobs" / jid).exists()
        r = requests.post(f"{server.url}/api/jobs/{jid}/retry", timeout=30)
        assert r.status_code == 404
