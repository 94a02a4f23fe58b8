"""The keypoint window's data: ``GET /api/jobs/{id}/keypoints[?frame=t]`` (the track as JSON,
with the corrections) and ``GET /api/jobs/{id}/frames/{t}`` (the frame image, JPEG)."""
from __future__ import annotations

import os
from pathlib import Path

from fastapi import APIRouter
from fastapi.responses import FileResponse

from ..api_errors import ApiError
from ..artifacts import keypoints_json
from ..services import JobDep, ServicesDep

FRAME_CHUNK = 30           # frames decoded together for the keypoint window's images
FRAME_MAX_WIDTH = 960      # px of the frame images (the keypoints stay in video pixels)

router = APIRouter(prefix="/api/jobs/{job_id}")


@router.get("/keypoints")
def keypoints(job: JobDep, services: ServicesDep, frame: int | None = None):
    """The keypoints of every frame (or of ``frame``), the corrections and the HMM runs so far."""
    wd = services.keypoints_ready(job)
    n = job.options["frames"]
    if frame is not None and not 0 <= frame < n:
        raise ApiError(404, f"frame {frame} is outside 0-{n - 1}")
    out = keypoints_json(wd, frame)
    out.update(corrections=job.corrections, hmm_runs=job.hmm_runs)
    return out


@router.get("/frames/{t}")
def frame_image(t: int, job: JobDep, services: ServicesDep):
    """Frame ``t`` of the job's span as a JPEG, decoded with its chunk on first request."""
    n = job.options["frames"]
    if not 0 <= t < n:
        raise ApiError(404, f"frame {t} is outside 0-{n - 1}")
    store = services.store
    p = store.folder(job.id) / "frames" / f"{t:06d}.jpg"
    a = t - t % FRAME_CHUNK
    with services.frame_lock:
        if not p.exists():
            decode_chunk(store.video(job), p.parent, job.options["start"], a, min(n, a + FRAME_CHUNK))
    if not p.exists():
        raise ApiError(404, f"frame {t} could not be decoded")
    return FileResponse(p, media_type="image/jpeg")


def decode_chunk(video: Path, folder: Path, start: int, a: int, b: int) -> None:
    """Frames ``[a, b)`` of the job's span (video frames ``start + a ...``) -> JPEGs in ``folder``,
    at most ``FRAME_MAX_WIDTH`` px wide."""
    import cv2

    from ...video import iter_frames
    folder.mkdir(exist_ok=True)
    for i, img in enumerate(iter_frames(video, start + a, start + b)):
        h, w = img.shape[:2]
        if w > FRAME_MAX_WIDTH:
            img = cv2.resize(img, (FRAME_MAX_WIDTH, round(h * FRAME_MAX_WIDTH / w)), interpolation=cv2.INTER_AREA)
        tmp = folder / f"{a + i:06d}.tmp.jpg"
        cv2.imwrite(str(tmp), cv2.cvtColor(img, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, 85])
        os.replace(tmp, folder / f"{a + i:06d}.jpg")
