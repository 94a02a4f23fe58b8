"""The downloads: ``GET /api/jobs/{id}/files`` (the list) and ``/files/{name}`` (one file).

``name`` is looked up in :data:`mosculp.web.artifacts.ARTIFACTS`, never joined to a path.
"""
from __future__ import annotations

from fastapi import APIRouter
from fastapi.responses import FileResponse, JSONResponse

from ..api_errors import ApiError
from ..artifacts import ARTIFACTS, artifact_path, available, keypoints_json
from ..services import JobDep, ServicesDep

router = APIRouter(prefix="/api/jobs/{job_id}/files")


@router.get("")
def files(job: JobDep, services: ServicesDep):
    """The downloads made so far by the job's finished stages."""
    return {"files": available(services.store.workdir(job.id), services.finished(job))}


@router.get("/{name}")
def download(name: str, job: JobDep, services: ServicesDep):
    """One download by its listed name; 404 for any other name or one not made yet."""
    if name not in ARTIFACTS:
        raise ApiError(404, f"no file {name!r}: downloads are {', '.join(ARTIFACTS)}")
    wd = services.store.workdir(job.id)
    p = artifact_path(wd, name)
    if p is None or ARTIFACTS[name].stage not in services.finished(job):
        raise ApiError(404, f"{name} is not made yet (job {job.status})")
    if name == "keypoints.json":
        return JSONResponse(keypoints_json(wd), headers={"Content-Disposition": f'attachment; filename="{name}"'})
    return FileResponse(p, media_type=ARTIFACTS[name].media_type, filename=name)
