"""The keypoint window's edits: ``POST /api/jobs/{id}/corrections`` (a :class:`Correction`) and
``POST /api/jobs/{id}/done`` (re-run from the HMM on with the corrections as clamped observations)."""
from __future__ import annotations

import numpy as np
from fastapi import APIRouter
from pydantic import BaseModel, ConfigDict, field_validator, model_validator

from ...keypoints.skeleton import JOINT_NAMES
from ..api_errors import ApiError
from ..artifacts import keypoints_json
from ..jobs import Job, fresh_stages
from ..services import JobDep, ServicesDep

router = APIRouter(prefix="/api/jobs/{job_id}")


class Correction(BaseModel):
    """One edit of frame ``frame`` (0-based within the job's span): ``all_correct`` clamps every
    joint where it is; ``joint`` with ``x``, ``y`` (video px) clamps that joint there; ``clear``
    drops the frame's corrections. Undo: ``unset_all`` takes back the frame's "all correct",
    ``unset_joint`` (0-32 or a name) takes back that joint's move; a frame left with nothing
    corrected is dropped. A body with only ``frame`` records an empty correction.
    Strict: unknown keys, strings for numbers and non-finite numbers are refused (400)."""
    model_config = ConfigDict(extra="forbid", strict=True, allow_inf_nan=False)

    frame: int
    all_correct: bool = False
    clear: bool = False
    joint: int | None = None
    x: float | None = None
    y: float | None = None
    unset_all: bool = False
    unset_joint: int | None = None

    @field_validator("joint", "unset_joint", mode="before")
    @classmethod
    def joint_index(cls, j):
        """A joint name (``left_wrist``) -> its index; an index stays as given."""
        if isinstance(j, str) and not j.strip().isdigit():
            if j not in JOINT_NAMES:
                raise ValueError(f"no joint {j!r}: 'joint' is 0-32 or a name from the keypoints' 'joints'")
            return JOINT_NAMES.index(j)
        return j

    @model_validator(mode="after")
    def joint_with_position(self) -> "Correction":
        """Moving a joint takes both coordinates."""
        if self.joint is not None and (self.x is None or self.y is None):
            raise ValueError("moving a joint needs 'joint' (0-32 or a name), 'x' and 'y' in video px")
        return self


@router.post("/corrections")
async def corrections(body: Correction, job: JobDep, services: ServicesDep):
    """Apply one :class:`Correction` to the job's corrections -> all of them."""
    wd = services.keypoints_ready(job)
    t, n = body.frame, job.options["frames"]
    if not 0 <= t < n:
        raise ApiError(400, f"frame {t} is outside 0-{n - 1}")
    corr = job.corrections
    c = corr.setdefault(str(t), {"all": None, "joints": {}})
    if body.clear:
        corr.pop(str(t))        # what follows then edits a detached entry: clear wins
    if body.all_correct:
        kp = np.asarray(keypoints_json(wd, t)["keypoints"][0], dtype=float)
        if not np.isfinite(kp).any():
            raise ApiError(400, f"frame {t} has no person to mark correct")
        c["all"] = np.where(np.isfinite(kp), kp, np.nan).tolist()
    if body.joint is not None:
        c["joints"][str(body.joint)] = _joint_position(body, job)
    if body.unset_all or body.unset_joint is not None:
        _undo(corr, t, body)
    services.store.update(job.id, corrections=corr)
    return {"corrections": corr}


def _joint_position(body: Correction, job: Job) -> list[float]:
    """The dragged joint's ``[x, y]``; 400 when the joint or the point is outside the skeleton / image."""
    j, x, y = body.joint, body.x, body.y
    W, H = job.options["width"], job.options["height"]
    if not (0 <= j < len(JOINT_NAMES) and 0 <= x <= W and 0 <= y <= H):
        raise ApiError(400, f"joint {j} at ({x}, {y}) is outside 0-32 / the {W}x{H} image")
    return [x, y]


def _undo(corr: dict, t: int, body: Correction) -> None:
    """Take back frame ``t``'s "all correct" and / or one joint's move (in place); a frame left
    with nothing corrected is dropped. 400 for a joint index outside the skeleton."""
    if body.unset_joint is not None and not 0 <= body.unset_joint < len(JOINT_NAMES):
        raise ApiError(400, f"unset_joint {body.unset_joint} is outside 0-{len(JOINT_NAMES) - 1}")
    c = corr.get(str(t))
    if c is None:
        return
    if body.unset_all:
        c["all"] = None
    if body.unset_joint is not None:
        c["joints"].pop(str(body.unset_joint), None)
    if c["all"] is None and not c["joints"]:
        corr.pop(str(t))


@router.post("/done")
def done(job: JobDep, services: ServicesDep):
    """Re-run the job from the HMM on, with the corrections as clamped observations; the
    rendering window reads a copy of the last results meanwhile (:meth:`mosculp.web.services.Services.need_done`)."""
    services.keypoints_ready(job)
    if job.status in ("queued", "running"):
        raise ApiError(409, "the job is still running: wait for it to finish, then press Done")
    if not job.corrections:
        raise ApiError(400, "no corrections yet: mark a frame correct or drag a joint first")
    if job.status == "done":
        services.keep_previous(job)      # the rendering window and downloads stay until the new results exist
    st = fresh_stages()
    st["track"]["state"] = "pending"
    store = services.store
    store.update(job.id, status="queued", retrack=True, stages=st, error=None)
    services.worker.submit(job.id)
    return services.view(store.get(job.id))
