"""The rendering window: ``GET /api/jobs/{id}/style`` (the job's style and the choices) and
``POST /api/jobs/{id}/preview`` (a :class:`StyleBody` -> the still restyled, PNG)."""
from __future__ import annotations

import asyncio
import time
from typing import Any

from fastapi import APIRouter
from fastapi.responses import Response
from pydantic import RootModel

from ...errors import MosculpError
from ..api_errors import ApiError
from ..services import JobDep, ServicesDep
from ..styles import check_style, default_style

router = APIRouter(prefix="/api/jobs/{job_id}")


class StyleBody(RootModel[dict[str, Any]]):
    """A posted style: a JSON object with any subset of the style's keys. Only its shape is
    checked here: :func:`mosculp.web.styles.check_style` (:meth:`mosculp.config.Style.parse`)
    is the one place that checks its keys and values."""


@router.get("/style")
def style(job: JobDep, services: ServicesDep):
    """The style the job was rendered with, and the materials and lights to choose from."""
    from ...render.materials import LIGHTS, MATERIALS
    wd = services.need_done(job, "the rendering window")
    return {"style": default_style(wd), "materials": list(MATERIALS), "lights": list(LIGHTS)}


@router.post("/preview")
async def preview(body: StyleBody, job: JobDep, services: ServicesDep):
    """The still in ``body``'s style, rendered by the job's preview renderer (PNG, not cached)."""
    import cv2
    wd = services.need_done(job, "a preview")
    try:
        st = check_style(body.root, wd)
        t0 = time.perf_counter()
        img = await asyncio.wrap_future(services.previews.submit(job.id, wd, st))
    except MosculpError as e:
        raise ApiError(400, str(e)) from None
    ok, png = cv2.imencode(".png", cv2.cvtColor(img, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_PNG_COMPRESSION, 1])
    return Response(png.tobytes(), media_type="image/png",
                    headers={"X-Preview-Engine": str(services.previews.engine),
                             "X-Preview-Seconds": f"{time.perf_counter() - t0:.3f}", "Cache-Control": "no-store"})
