"""The HTTP API and the UI of ``mosculp serve`` (FastAPI): a thin shell over the library.

Routes (all JSON unless said; errors are ``{"error": message}`` with a 4xx status), one
router per concern in :mod:`.routes`:

- ``GET /``: the page (``static/index.html``); ``/static/*`` its files; ``/vendor/three/*`` three.js
  (:mod:`.routes.pages`);
- ``GET /api/jobs``: the jobs, oldest first; ``GET /api/jobs/{id}``: state and stages;
  ``GET /api/jobs/estimate?frames=N``: how long a job of N frames takes on this machine;
  ``POST /api/jobs/{id}/retry``, ``DELETE /api/jobs/{id}``;
  ``GET /api/jobs/{id}/events``: the same pushed as server-sent events whenever it changes,
  until the job ends (:mod:`.routes.jobs`);
- ``POST /api/jobs?name=&start=&end=``: the video as the request body (streamed; refused past
  the size limit) -> a new job (:mod:`.routes.uploads`);
- ``GET /api/jobs/{id}/files``, ``/files/{name}``: the downloads (:mod:`.routes.files`, :mod:`.artifacts`);
- ``GET /api/jobs/{id}/keypoints[?frame=t]``, ``GET /api/jobs/{id}/frames/{t}``: keypoints and the
  frame image (JPEG) (:mod:`.routes.keypoints`); ``POST /api/jobs/{id}/corrections``,
  ``POST /api/jobs/{id}/done``: the keypoint window's edits (:mod:`.routes.corrections`);
- ``GET /api/jobs/{id}/style``, ``POST /api/jobs/{id}/preview``: the rendering window (PNG)
  (:mod:`.routes.rendering`).

The shared state (store, worker, preview renderers, settings) is one
:class:`~.services.Services` on ``app.state.services``, handed to the routes as a dependency.
"""
from __future__ import annotations

import asyncio
import dataclasses

from contextlib import asynccontextmanager
from pathlib import Path

from fastapi import FastAPI

from ..workdir import STAGES
from . import api_errors
from .config import ServeConfig
from .guard import Guard, Policy
from .jobs import DataLock
from .routes import ROUTERS
from .routes.pages import mount_static
from .services import Services


def create_app(config: ServeConfig | None = None) -> FastAPI:
    """The app over ``config.data``: the job store, its worker thread (started with the app) and the routes."""
    services = Services.build(config or ServeConfig())

    @asynccontextmanager
    async def lifespan(app):
        services.worker.start()
        services.previews.warm()                           # the previews' Anny body, ahead of the first
        yield
        await asyncio.to_thread(services.worker.stop)     # the running job is queued again for the next start

    app = FastAPI(title="mosculp", lifespan=lifespan, docs_url=None, redoc_url=None,
                  openapi_url="/api/openapi.json")           # no docs pages: they load from a CDN
    app.state.services = services
    cfg = services.config
    app.add_middleware(Guard, policy=Policy.of(cfg.host, cfg.allow_hosts, cfg.token, cfg.body_timeout_s))
    api_errors.install(app)
    for router in ROUTERS:
        app.include_router(router)
    mount_static(app, services.config.three_dir)
    return app


def serve(config: ServeConfig) -> None:
    """Run the app with uvicorn until interrupted."""
    import uvicorn
    config = dataclasses.replace(config, data=Path(config.data).resolve())
    query = f"?token={config.token}" if config.token else ""
    print(f"mosculp serve: http://{config.host}:{config.port}/{query} (data in {config.data})", flush=True)
    if not config.loopback:
        print(f"mosculp serve: warning: listening on {config.host}: other machines can reach this server"
              + ("" if config.token else "; it has no accounts: give --token SECRET"), flush=True)
    with DataLock(config.data):
        uvicorn.run(create_app(config), host=config.host, port=config.port, log_level="warning",
                    timeout_graceful_shutdown=5)


__all__ = ["create_app", "serve", "STAGES"]
