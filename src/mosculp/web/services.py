"""The state the routes share (job store, worker, preview renderers, settings) and the
FastAPI dependencies that hand it, and a request's job, to them."""
from __future__ import annotations

import threading
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated

from fastapi import Depends, Request

from ..workdir import STAGES, WorkDir
from .api_errors import ApiError
from .artifacts import available
from .config import ServeConfig
from .estimate import job_estimate, server_table
from .jobs import Job, JobStore, Worker
from .styles import Previews


@dataclass
class Services:
    """What one app serves from: made once by :func:`mosculp.web.app.create_app`."""
    config: ServeConfig
    store: JobStore
    worker: Worker
    previews: Previews
    #: one decoder at a time writes a job's frame images
    frame_lock: threading.Lock = field(default_factory=threading.Lock)
    #: job id -> the folder its rendering window last read (its work folder, or the copy a re-run keeps)
    window_source: dict[str, Path] = field(default_factory=dict)
    #: (the finished jobs it was fitted over, :func:`mosculp.web.estimate.server_table`'s answer)
    _table: tuple = (None, None)

    @classmethod
    def build(cls, config: ServeConfig) -> "Services":
        """The store over ``config.data``, its worker (not started) and the preview renderers."""
        store = JobStore(config.data)
        services = cls(config, store, Worker(store, config), Previews(config.render_size, config.device))
        services.worker.on_done = services.job_done
        return services

    def job_done(self, job_id: str, timeout_s: float = 120.0) -> None:
        """A job's stages are done (the worker's call, before the job shows done): its rendering
        window reads its work folder from now on, through a renderer made here, ahead of the
        first style change (:meth:`Previews.prepare`, waited for up to ``timeout_s``)."""
        src = self.store.workdir(job_id)
        self.window_source[job_id] = src
        ready = self.previews.prepare(job_id, src)
        if ready is not None:
            ready.result(timeout_s)

    def finished(self, job: Job) -> set[str]:
        """The job's stages whose files are complete: those done and, while a re-run after Done
        goes, those it has not reached yet (their files are the last run's; a running stage's are not)."""
        rerun = job.retrack or job.hmm_runs > 0
        return {s for s in STAGES if job.stages[s]["state"] == "done" or (rerun and job.stages[s]["state"] == "pending")}

    def view(self, job: Job) -> dict:
        """The job as the API shows it: its public fields, whether Done re-runs it (``retrack``),
        its downloads so far and the estimated seconds of each stage (:func:`mosculp.web.estimate.job_estimate`)."""
        return dict(job.public(), retrack=job.retrack, files=available(self.store.workdir(job.id), self.finished(job)),
                    estimate=self.estimate(job.options["frames"]))

    def estimate(self, frames: int) -> dict:
        """:func:`mosculp.web.estimate.job_estimate` for ``frames`` frames at this server's render
        size, from its finished jobs' stage records (refitted when they change) or the measured table."""
        done = [j for j in self.store.all() if j.status == "done"]
        key = tuple((j.id, j.updated) for j in done)
        if self._table[0] != key:
            self._table = (key, server_table([self.store.workdir(j.id) for j in reversed(done)], self.config.render_size))
        table, size, basis = self._table[1]
        return job_estimate(frames, self.config.render_size, table, size, basis)

    def previous(self, job: Job) -> Path:
        """The copy of a job's results that its rendering window reads while Done re-runs it."""
        return self.store.folder(job.id) / "previous"

    def keep_previous(self, job: Job) -> None:
        """Before a re-run: copy the finished job's work folder to :meth:`previous`, so its
        rendering window works until the new results exist (the renderer reads the fit, the
        sculpture, the renders and the detector's masks)."""
        import shutil
        dst = self.previous(job)
        shutil.rmtree(dst, ignore_errors=True)
        shutil.copytree(self.store.workdir(job.id), dst)

    def need_done(self, job: Job, what: str) -> Path:
        """The folder ``what`` (the rendering window) reads: a finished job's work folder, or while
        Done re-runs it, the copy of its last results; 409 naming ``what`` otherwise. A job whose
        folder changed since its last preview has its preview renderer dropped."""
        if job.status == "done":
            src = self.store.workdir(job.id)
        elif job.status in ("queued", "running") and (job.retrack or job.hmm_runs > 0) and self.previous(job).is_dir():
            src = self.previous(job)
        else:
            raise ApiError(409, f"{what} needs a finished job; this one is {job.status}")
        if self.window_source.get(job.id, src) != src:
            self.previews.forget(job.id)
        self.window_source[job.id] = src
        return src

    def keypoints_ready(self, job: Job) -> Path:
        """The work folder once the job's keypoints are there and not being re-tracked; 409 otherwise."""
        wd = self.store.workdir(job.id)
        if not WorkDir(wd).keypoints.exists() or (job.retrack and job.status != "failed"):
            raise ApiError(409, f"the keypoints are not ready yet (job {job.status})")
        return wd


def get_services(request: Request) -> Services:
    """The app's :class:`Services` (set by ``create_app``)."""
    return request.app.state.services


ServicesDep = Annotated[Services, Depends(get_services)]


def job_or_404(job_id: str, services: ServicesDep) -> Job:
    """The path's job; 404 when there is none (checked before the request body)."""
    job = services.store.get(job_id)
    if job is None:
        raise ApiError(404, f"no job {job_id!r}")
    return job


JobDep = Annotated[Job, Depends(job_or_404)]
