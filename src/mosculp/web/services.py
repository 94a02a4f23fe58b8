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

    @classmethod
    def build(cls, config: ServeConfig) -> "Services":
        """The store over ``config.data``, its worker (not started) and the preview renderers."""
        store = JobStore(config.data)
        return cls(config, store, Worker(store, config), Previews(config.render_size, config.device))

    def finished(self, job: Job) -> set[str]:
        """The job's stages that are done."""
        return {s for s in STAGES if job.stages[s]["state"] == "done"}

    def view(self, job: Job) -> dict:
        """The job as the API shows it: its public fields and its downloads so far."""
        return dict(job.public(), files=available(self.store.workdir(job.id), self.finished(job)))

    def need_done(self, job: Job, what: str) -> Path:
        """The work folder of a finished job; 409 naming ``what`` otherwise."""
        if job.status != "done":
            raise ApiError(409, f"{what} needs a finished job; this one is {job.status}")
        return self.store.workdir(job.id)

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
