"""The jobs: ``GET /api/jobs`` (oldest first), ``GET /api/jobs/{id}``,
``GET /api/jobs/{id}/events`` (the same pushed as server-sent events until the job ends),
``POST /api/jobs/{id}/retry`` (a failed job queued again: it resumes after its last finished
stage), ``DELETE /api/jobs/{id}`` (a job not running, with its folder) and
``GET /api/jobs/estimate?frames=N`` (how long a job of N frames takes on this machine, from
measured figures: :mod:`mosculp.web.estimate`)."""
from __future__ import annotations

import asyncio
import json

from fastapi import APIRouter, Request
from fastapi.responses import StreamingResponse

from ..api_errors import ApiError
from ..services import JobDep, Services, ServicesDep

POLL_S = 0.3          # how often the event stream looks at the job
KEEP_ALIVE_S = 15     # a comment line after this much quiet, so proxies keep the stream open

router = APIRouter(prefix="/api/jobs")


@router.get("")
def list_jobs(services: ServicesDep):
    """Every job, oldest first."""
    return {"jobs": [services.view(j) for j in services.store.all()]}


@router.get("/estimate")
def estimate(services: ServicesDep, frames: int):
    """Seconds per stage, in all and for a re-run after Done, of a job of ``frames`` frames."""
    if not 2 <= frames <= 1_000_000:
        raise ApiError(400, f"frames={frames}: give the clip's length in frames, 2 or more")
    return dict(services.estimate(frames), frames=frames)


@router.get("/{job_id}")
def get_job(job: JobDep, services: ServicesDep):
    """One job: state, stages, downloads."""
    return services.view(job)


@router.post("/{job_id}/retry")
def retry(job: JobDep, services: ServicesDep):
    """Queue a failed job again; the pipeline skips the stages it finished."""
    if job.status != "failed":
        raise ApiError(409, f"only a failed job can be retried; this one is {job.status}")
    services.store.requeue(job.id)
    services.worker.submit(job.id)
    return services.view(services.store.get(job.id))


@router.delete("/{job_id}")
def delete(job: JobDep, services: ServicesDep):
    """Remove a job that is not running, and its folder (upload and results)."""
    if job.status in ("queued", "running"):
        raise ApiError(409, f"the job is {job.status}: wait for it to end before deleting it")
    services.previews.forget(job.id)
    services.store.delete(job.id)
    return {"deleted": job.id}


@router.get("/{job_id}/events")
async def events(job: JobDep, services: ServicesDep, request: Request):
    """The job as server-sent events: a message whenever it changes, until it is done or failed."""
    return StreamingResponse(_changes(services, job.id, request), media_type="text/event-stream",
                             headers={"Cache-Control": "no-cache", "X-Accel-Buffering": "no"})


async def _changes(services: Services, job_id: str, request: Request):
    """The event stream's lines: ``data: <job JSON>`` on each change, keep-alive comments between."""
    last, quiet = None, 0.0
    while not await request.is_disconnected():
        job = services.store.get(job_id)
        data = json.dumps(services.view(job))
        if data != last:
            yield f"data: {data}\n\n"
            last, quiet = data, 0.0
        elif quiet > KEEP_ALIVE_S:
            yield ": keep-alive\n\n"
            quiet = 0.0
        if job.status in ("done", "failed"):
            return
        await asyncio.sleep(POLL_S)
        quiet += POLL_S
