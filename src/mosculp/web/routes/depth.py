"""The 3D window's limb depth (issue 22, point 4): ``GET /api/jobs/{id}/depth`` (the fit's unsure
stretches per limb and the user's flips and moves), ``POST /api/jobs/{id}/depth`` (a :class:`DepthFlip`)
and ``POST /api/jobs/{id}/refit`` (re-run from the fit on with the flips and moves; the track is reused).

Frames are 0-based within the job's span, as in the keypoint window; the job keeps its flips
in its options (``depth_corrections``) and :func:`mosculp.web.jobs.job_config` hands them to
the fit (:func:`mosculp.web.jobs.fit_corrections`) (``FitConfig.depth_corrections``, in video frames)."""
from __future__ import annotations

import json

from fastapi import APIRouter
from pydantic import BaseModel, ConfigDict, model_validator

from ...config import LIMB_CHAINS, LIMB_SEGMENTS, MAX_MOVE_M
from ...workdir import WorkDir
from ..api_errors import ApiError
from ..jobs import fresh_stages
from ..services import JobDep, ServicesDep

router = APIRouter(prefix="/api/jobs/{job_id}")

#: a frame's limb depth choice is unsure when its margin (fit loss units) is under this
UNSURE_MARGIN = 20.0


class DepthFlip(BaseModel):
    """Flip ``limb``'s ``segment`` (upper: the elbow or knee and what hangs from it; lower: the
    hand or foot) over ``frames`` [first, last] (0-based within the span, inclusive), or with
    ``move_m`` move that segment's joint that many metres away from the camera (negative:
    nearer; :func:`mosculp.body.limbdepth.moved`); ``clear`` drops every correction instead.
    Strict: unknown keys and strings for numbers are refused (400)."""
    model_config = ConfigDict(extra="forbid", strict=True)

    limb: str | None = None
    frames: list[int] | None = None
    segment: str = "upper"
    move_m: float | None = None
    clear: bool = False

    @model_validator(mode="after")
    def a_flip_or_clear(self) -> "DepthFlip":
        if self.clear:
            return self
        if self.limb not in LIMB_CHAINS or self.segment not in LIMB_SEGMENTS:
            raise ValueError(f"give 'limb' ({', '.join(LIMB_CHAINS)}) and 'segment' ({', '.join(LIMB_SEGMENTS)})")
        if self.frames is None or len(self.frames) != 2 or not 0 <= self.frames[0] <= self.frames[1]:
            raise ValueError("give 'frames': [first, last], 0-based within the span, first <= last")
        if self.move_m is not None and not 0 < abs(self.move_m) <= MAX_MOVE_M:
            raise ValueError(f"give 'move_m' in m away from the camera, 0 < |move_m| <= {MAX_MOVE_M:g}")
        return self


def unsure_stretches(margins: list[float], frames: list[int], limit: float = UNSURE_MARGIN) -> list[list[int]]:
    """A chain's margins at fit frames ``frames`` (fit.json's ``stage1.limb_depth``) -> the runs of
    consecutive frames whose margin is under ``limit``, as [first, last] frames."""
    low = [f for f, m in zip(frames, margins) if m < limit]
    out: list[list[int]] = []
    for f in low:
        if out and f == out[-1][1] + 1:
            out[-1][1] = f
        else:
            out.append([f, f])
    return out


@router.get("/depth")
def depth(job: JobDep, services: ServicesDep):
    """The fit's unsure stretches per limb (frames within the span) and the job's flips."""
    wd = WorkDir(services.store.workdir(job.id))
    if not wd.fit_json.exists():
        raise ApiError(409, f"the fit is not ready yet (job {job.status})")
    rec = json.loads(wd.fit_json.read_text()).get("stage1", {}).get("limb_depth", {})
    unsure = {c: unsure_stretches(rec[c]["margins"], rec["frames"]) for c in LIMB_CHAINS if c in rec}
    return {"unsure": unsure, "depth_corrections": job.options.get("depth_corrections", []),
            "unsure_margin": UNSURE_MARGIN}


@router.post("/depth")
def flip(body: DepthFlip, job: JobDep, services: ServicesDep):
    """Add one :class:`DepthFlip`, a flip or a move (or clear them all) -> the job's corrections."""
    n = job.options["frames"]
    if body.frames is not None and not body.clear and body.frames[1] >= n:
        raise ApiError(400, f"frames {body.frames} are outside 0-{n - 1}")
    flips = [] if body.clear else list(job.options.get("depth_corrections", []))
    if not body.clear:
        flips.append({"limb": body.limb, "frames": list(body.frames), "segment": body.segment,
                      **({} if body.move_m is None else {"move_m": float(body.move_m)})})
    services.store.update(job.id, options=dict(job.options, depth_corrections=flips))
    return {"depth_corrections": flips}


@router.post("/refit")
def refit(job: JobDep, services: ServicesDep):
    """Re-run the job from the fit on with its flips (the track and the detections are reused);
    the rendering window reads a copy of the last results meanwhile."""
    if job.status in ("queued", "running"):
        raise ApiError(409, "the job is still running: wait for it to finish, then refit")
    if job.status != "done":
        raise ApiError(409, f"the job is {job.status}: there is no fit to correct")
    services.keep_previous(job)
    st = fresh_stages()
    st["track"] = dict(st["track"], state="done")
    services.store.update(job.id, status="queued", stages=st, error=None)
    services.worker.submit(job.id)
    return services.view(services.store.get(job.id))


__all__ = ["router", "DepthFlip", "unsure_stretches", "UNSURE_MARGIN"]
