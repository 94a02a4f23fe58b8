"""Jobs of the web app: one per upload, kept in SQLite, run stage by stage by one worker.

A job's folder ``DATA/jobs/<id>/`` holds the upload (``input<.ext>``, a server-chosen name)
and the work folder ``work/`` of :func:`mosculp.pipeline.run`, which records each finished
stage in ``work/run.json``. The database row holds the job's state (queued, running, done,
failed), the state of each stage and the user's keypoint corrections. A server restart
re-queues unfinished jobs; the pipeline then skips the stages already finished.
"""
from __future__ import annotations

import dataclasses
import json
import queue
import re
import secrets
import sqlite3
import sys
import threading
import time
import traceback
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..config import RunConfig
from ..errors import MosculpError
from ..workdir import STAGES, WorkDir
from .config import ServeConfig

JOB_ID = re.compile(r"^[0-9a-f]{12}$")
_SCHEMA = """
CREATE TABLE IF NOT EXISTS jobs (
    id TEXT PRIMARY KEY,
    created REAL NOT NULL,
    name TEXT NOT NULL,          -- the client's file name, shown only, never a path
    input TEXT NOT NULL,         -- the stored upload's file name inside the job folder
    options TEXT NOT NULL,       -- JSON: start, end (frames)
    status TEXT NOT NULL,        -- queued | running | done | failed
    stages TEXT NOT NULL,        -- JSON: stage -> {state, phase, done, total}
    error TEXT,
    corrections TEXT NOT NULL,   -- JSON: frame -> {"all": (33, 2) px or null, "joints": {j: [x, y]}}
    retrack INTEGER NOT NULL,    -- 1: re-run the HMM with the corrections before the other stages
    hmm_runs INTEGER NOT NULL,   -- HMM runs with corrections finished so far
    updated REAL NOT NULL
)"""


def fresh_stages() -> dict:
    return {s: {"state": "pending", "phase": "", "done": 0, "total": 0} for s in STAGES}


def clamp_from_corrections(corrections: dict, num_joints: int = 33) -> dict[int, np.ndarray]:
    """Stored corrections -> the ``clamp`` of :func:`mosculp.pipeline.track`: frame (0-based
    within the range) -> ``(num_joints, 2)`` px, NaN for joints left to the HMM."""
    out = {}
    for t, c in corrections.items():
        arr = np.full((num_joints, 2), np.nan)
        if c.get("all") is not None:
            arr[:] = np.asarray(c["all"], float).reshape(num_joints, 2)
        for j, xy in c.get("joints", {}).items():
            arr[int(j)] = xy
        if np.isfinite(arr).any():
            out[int(t)] = arr
    return out


@dataclass
class Job:
    """One row of the jobs table, decoded."""
    id: str
    created: float
    name: str
    input: str
    options: dict
    status: str
    stages: dict
    error: str | None
    corrections: dict
    retrack: bool
    hmm_runs: int
    updated: float

    def public(self) -> dict:
        """What the API shows of a job (no server paths)."""
        return {"id": self.id, "name": self.name, "created": self.created, "status": self.status,
                "stages": self.stages, "error": self.error, "options": self.options,
                "corrections": len(self.corrections), "hmm_runs": self.hmm_runs,
                "stage": next((s for s in STAGES if self.stages[s]["state"] == "running"), None)}


class DataLock:
    """One server per data folder: an exclusive ``flock`` on ``DATA/server.lock`` for as long as
    the ``with`` block runs; a second server gets a one-line :class:`MosculpError`."""

    def __init__(self, data: Path):
        self.path = Path(data) / "server.lock"
        self._f = None

    def __enter__(self) -> "DataLock":
        import fcntl
        import os
        self.path.parent.mkdir(parents=True, exist_ok=True)
        f = open(self.path, "a+")
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            f.seek(0)
            pid = f.read().strip() or "?"
            f.close()
            raise MosculpError(f"another mosculp serve (pid {pid}) is using {self.path.parent}: stop it, "
                               f"or give this one another --data folder") from None
        f.seek(0)
        f.truncate()
        f.write(str(os.getpid()))
        f.flush()
        self._f = f
        return self

    def __exit__(self, *exc) -> None:
        if self._f is not None:
            self._f.close()
            self._f = None


class JobStore:
    """The jobs table (stdlib sqlite3, one connection guarded by a lock) and the job folders."""

    def __init__(self, data: Path):
        self.data = Path(data).resolve()
        (self.data / "jobs").mkdir(parents=True, exist_ok=True)
        self._lock = threading.Lock()
        self._db = sqlite3.connect(self.data / "jobs.sqlite", check_same_thread=False)
        self._db.execute("PRAGMA journal_mode=WAL")
        self._db.execute(_SCHEMA)
        self._db.commit()

    def folder(self, job_id: str) -> Path:
        return self.data / "jobs" / job_id

    def workdir(self, job_id: str) -> Path:
        return self.folder(job_id) / "work"

    def video(self, job: Job) -> Path:
        return self.folder(job.id) / job.input

    def new_id(self) -> str:
        while True:
            job_id = secrets.token_hex(6)
            if not self.folder(job_id).exists():
                return job_id

    def add(self, job_id: str, name: str, input_name: str, options: dict) -> Job:
        now = time.time()
        with self._lock:
            self._db.execute("INSERT INTO jobs VALUES (?,?,?,?,?,?,?,?,?,?,?,?)",
                             (job_id, now, name, input_name, json.dumps(options), "queued",
                              json.dumps(fresh_stages()), None, "{}", 0, 0, now))
            self._db.commit()
        return self.get(job_id)

    def get(self, job_id: str) -> Job | None:
        if not JOB_ID.match(job_id or ""):
            return None
        with self._lock:
            row = self._db.execute("SELECT * FROM jobs WHERE id = ?", (job_id,)).fetchone()
        return self._decode(row) if row else None

    def all(self) -> list[Job]:
        with self._lock:
            rows = self._db.execute("SELECT * FROM jobs ORDER BY created").fetchall()
        return [self._decode(r) for r in rows]

    def claim(self, job_id: str) -> bool:
        """Mark a queued job running, atomically: False when it was not queued (another
        claim, a deletion or a retry took it first)."""
        with self._lock:
            n = self._db.execute("UPDATE jobs SET status = 'running', updated = ? WHERE id = ? AND status = 'queued'",
                                 (time.time(), job_id)).rowcount
            self._db.commit()
        return n == 1

    def requeue(self, job_id: str) -> None:
        """A job stopped before its end (server shutdown, a crash): queued again, its running
        stage pending; the pipeline skips the stages it finished."""
        job = self.get(job_id)
        if job is None:
            return
        st = {s: dict(v, state="pending") if v["state"] in ("running", "failed") else v for s, v in job.stages.items()}
        self.update(job_id, status="queued", stages=st, error=None)

    def delete(self, job_id: str) -> None:
        """The job's row and folder, gone."""
        import shutil
        with self._lock:
            self._db.execute("DELETE FROM jobs WHERE id = ?", (job_id,))
            self._db.commit()
        shutil.rmtree(self.folder(job_id), ignore_errors=True)

    def update(self, job_id: str, **fields) -> None:
        enc = {k: json.dumps(v) if k in ("options", "stages", "corrections") else
               int(v) if k == "retrack" else v for k, v in fields.items()}
        enc["updated"] = time.time()
        cols = ", ".join(f"{k} = ?" for k in enc)
        with self._lock:
            self._db.execute(f"UPDATE jobs SET {cols} WHERE id = ?", (*enc.values(), job_id))
            self._db.commit()

    @staticmethod
    def _decode(row) -> Job:
        (job_id, created, name, inp, options, status, stages, error, corr, retrack, hmm_runs, updated) = row
        stages = json.loads(stages)
        for s in STAGES:        # a job from before the print stage: its print files came with the sculpture
            stages.setdefault(s, {"state": "done" if status == "done" else "pending", "phase": "", "done": 0,
                                  "total": 0})
        return Job(job_id, created, name, inp, json.loads(options), status, stages, error,
                   json.loads(corr), bool(retrack), hmm_runs, updated)


def _user_message(e: Exception, job: Job, store: JobStore) -> str:
    """An error for the user: the server's paths replaced by the file's own name."""
    msg = str(e)
    for p in (str(store.video(job)), str(store.folder(job.id))):
        msg = msg.replace(p, job.name)
    return msg if isinstance(e, MosculpError) else f"internal error: {type(e).__name__}: {msg}"


class Worker:
    """The single thread that runs queued jobs, one at a time, each in its own process (and
    process group: a Ctrl-C meant for the server does not reach it)."""

    def __init__(self, store: JobStore, config: ServeConfig):
        self.store, self.config = store, config
        self._queue: queue.Queue[str | None] = queue.Queue()
        self._thread = threading.Thread(target=self._loop, name="mosculp-worker", daemon=True)
        self.current: str | None = None
        self._proc = None
        self._stopping = False
        #: called with a job's id when its process ends with every stage done, before the job
        #: shows done (the server readies its rendering window there)
        self.on_done = None

    def start(self) -> None:
        """Re-queue unfinished jobs (oldest first; a job left running by a killed server runs
        again from its last finished stage), then start the thread."""
        for job in self.store.all():
            if job.status == "running":
                self.store.requeue(job.id)
            if job.status in ("queued", "running"):
                self._queue.put(job.id)
        self._thread.start()

    def submit(self, job_id: str) -> None:
        self._queue.put(job_id)

    def stop(self, timeout_s: float = 20.0) -> None:
        """Server shutdown: end the running job's process group (SIGTERM, then SIGKILL after
        ``timeout_s``) and queue that job again for the next start."""
        import os
        import signal
        self._stopping = True
        self._queue.put(None)
        proc = self._proc
        if proc is not None and proc.is_alive():
            for sig in (signal.SIGTERM, signal.SIGKILL):
                try:
                    os.killpg(proc.pid, sig)
                except (ProcessLookupError, PermissionError):
                    break
                proc.join(timeout_s)
                if not proc.is_alive():
                    break
        if self._thread.is_alive():
            self._thread.join(timeout_s)

    def _loop(self) -> None:
        import multiprocessing as mp
        ctx = mp.get_context("spawn")
        while not self._stopping:
            job_id = self._queue.get()
            if job_id is None or self._stopping:
                break
            if not self.store.claim(job_id):
                continue
            self.current = job_id
            # Each job runs in a fresh process: the library forks workers (the HMM's joints), and a
            # fork of this many-threaded server can hang; a crash there also cannot take the server.
            self._proc = proc = ctx.Process(target=_job_process, args=(str(self.store.data), job_id, self.config),
                                            name=f"mosculp-job-{job_id}")
            proc.start()
            proc.join()
            self._proc, self.current = None, None
            self._after(job_id, proc.exitcode)

    def _after(self, job_id: str, exitcode: int | None) -> None:
        """A job's process ended: stopped by a shutdown -> queued again; died -> failed; returned
        with the job still running (its stages run, a failure would show failed) -> :attr:`on_done`,
        then every stage and the job show done."""
        job = self.store.get(job_id)
        if job is None or job.status != "running":
            return
        if self._stopping:
            self.store.requeue(job_id)
        elif exitcode != 0:
            self.store.update(job_id, status="failed",
                              error=f"internal error: the job's process ended with exit code {exitcode}")
        else:
            if self.on_done is not None:
                try:
                    self.on_done(job_id)
                except Exception:                 # the window builds its renderer on first use
                    traceback.print_exc(file=sys.stderr)
            StageBoard(self.store, job).finish("done")


def fit_corrections(options: dict) -> tuple | None:
    """A job's options -> ``FitConfig.depth_corrections`` (video frames: the span's start added to
    the flips' and moves' frames, which are 0-based within it), None without any."""
    start = int(options.get("start", 0))
    flips = options.get("depth_corrections") or []
    return tuple((f["limb"], start + int(f["frames"][0]), start + int(f["frames"][1]), f["segment"])
                 + (() if f.get("move_m") is None else (float(f["move_m"]),)) for f in flips) or None


def job_config(job: Job, config: ServeConfig) -> RunConfig:
    """The job's settings: the library's defaults, its frame span, the person's height when the upload
    gave it, and the server's device and size."""
    o = job.options
    base = RunConfig()
    return base.replace(
        track=dataclasses.replace(base.track, start=int(o.get("start", 0)), end=o.get("end")),
        fit=dataclasses.replace(base.fit, device=config.device, depth_corrections=fit_corrections(o),
                                height_m=None if o.get("person_height_cm") is None else o["person_height_cm"] / 100),
        sculpt=dataclasses.replace(base.sculpt, formats=("stl", "3mf", "glb")),
        render=dataclasses.replace(base.render, size=config.render_size, device=config.device,
                                   turntable_size=min(base.render.turntable_size, config.render_size)))


def _job_process(data: str, job_id: str, config: ServeConfig) -> None:
    """The body of a job's process (a session of its own): run it, recording progress in the database."""
    import os
    os.setsid()
    _die_with_parent()
    store = JobStore(Path(data))
    job = store.get(job_id)
    if job is not None:
        run_job(store, config, job)


def _die_with_parent() -> None:
    """Linux: end this process when the server does (even killed), so a restarted server never
    finds a stale job process still writing into the work folder."""
    import ctypes
    import os
    import signal
    try:
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGKILL)     # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        return
    if os.getppid() == 1:                                                     # already orphaned
        os._exit(1)


class StageBoard:
    """A job's per-stage states as the API shows them, written to the store (at most every 0.3 s
    while a phase runs, at once when a stage or phase changes)."""

    def __init__(self, store: JobStore, job: Job):
        self.store, self.job, self.stages, self.last = store, job, job.stages, 0.0
        for s in STAGES:                   # a stage left running by a killed server runs again
            if self.stages[s]["state"] == "running":
                self.stages[s]["state"] = "pending"

    def set(self, stage: str, state: str, phase: str = "", done: int = 0, total: int = 0, force=True) -> None:
        """Set ``stage``'s state; every stage before it counts as done."""
        for s in STAGES[:STAGES.index(stage)]:
            if self.stages[s]["state"] != "done":
                self.stages[s].update(state="done", done=self.stages[s]["total"])
        self.stages[stage].update(state=state, phase=phase, done=done, total=total)
        now = time.monotonic()
        if force or now - self.last > 0.3:
            self.last = now
            self.store.update(self.job.id, stages=self.stages)

    def done(self, stage: str) -> None:
        """``stage`` finished (or was up to date): its progress shows complete."""
        st = self.stages[stage]
        self.set(stage, "done", st["phase"], st["total"], st["total"])

    def progress(self, stage: str, phase: str, done: int, total: int) -> None:
        """The library's progress callback (:class:`mosculp.progress.CallbackProgress`)."""
        if stage in STAGES:
            st = self.stages[stage]
            changed = st["phase"] != phase or st["state"] != "running"
            self.set(stage, "running", phase, int(done), int(total or 0), force=changed)

    def finish(self, status: str, error: str | None = None) -> None:
        """All stages done (``status`` done), or the running one failed."""
        for s in STAGES:
            if status == "done":
                self.stages[s].update(state="done", done=self.stages[s]["total"])
            elif self.stages[s]["state"] == "running":
                self.stages[s]["state"] = "failed"
        self.store.update(self.job.id, status=status, stages=self.stages, error=error)


def _prepare_preview(wd: WorkDir, config: ServeConfig) -> None:
    """The rendering window's state, saved beside the render (``render/preview.npz``), so that
    the job's first style change reads it; a failure leaves the window to build it then."""
    from ..render.preview import prepare
    from .styles import PREVIEW_KEYFRAMES
    try:
        prepare(wd, device=config.device, size=config.render_size, keyframe_counts=PREVIEW_KEYFRAMES)
    except Exception:
        traceback.print_exc(file=sys.stderr)


def run_job(store: JobStore, config: ServeConfig, job: Job) -> None:
    """Run a job's stages: the corrected HMM first when asked, then the pipeline's stage events
    (stages already finished come as ``cached``), then the rendering window's state (saved beside
    the render, as the render stage's last phase); progress and a failure go to ``store``; on
    success the job stays running, and the worker marks it done (:meth:`Worker._after`)."""
    from .. import pipeline
    from ..progress import CallbackProgress
    board = StageBoard(store, job)
    store.update(job.id, status="running", stages=board.stages, error=None)    # (claimed by the worker)
    video, wd = store.video(job), WorkDir(store.workdir(job.id))
    progress = CallbackProgress(board.progress)
    try:
        cfg = job_config(job, config)
        if job.retrack:
            board.set("track", "running", "hmm")
            progress.stage = "track"
            pipeline.track(video, wd, cfg.track, clamp=clamp_from_corrections(job.corrections), progress=progress)
            # the corrected track counts as made from these settings: fit, sculpt and render run again
            wd.mark_done("track", pipeline.stage_keys(video, cfg)["track"])
            job.hmm_runs += 1
            store.update(job.id, retrack=False, hmm_runs=job.hmm_runs)
        for ev in pipeline.stage_events(video, wd, cfg, progress):
            if ev.status == "started":
                board.set(ev.stage, "running", force=True)
            else:
                board.done(ev.stage)
        board.set("render", "running", "preview")
        _prepare_preview(wd, config)         # the worker then marks the job done (Worker._after)
    except Exception as e:               # the job fails with a message; the server goes on
        if not isinstance(e, MosculpError):
            traceback.print_exc(file=sys.stderr)
        board.finish("failed", _user_message(e, job, store))
