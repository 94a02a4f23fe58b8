"""The HTTP API and the UI of ``mosculp serve`` (FastAPI): a thin shell over the library.

Routes (all JSON unless said; errors are ``{"error": message}`` with a 4xx status):

- ``GET /``: the page (``static/index.html``); ``/static/*`` its files; ``/vendor/three/*`` three.js;
- ``GET /api/jobs``: the jobs, oldest first; ``POST /api/jobs?name=&start=&end=``: the video
  as the request body (streamed; refused past the size limit) -> a new job;
- ``GET /api/jobs/{id}``: state and stages; ``GET /api/jobs/{id}/events``: the same pushed as
  server-sent events whenever it changes, until the job ends;
- ``GET /api/jobs/{id}/files``, ``/files/{name}``: the downloads (:mod:`.artifacts`);
- ``GET /api/jobs/{id}/keypoints[?frame=t]``, ``GET /api/jobs/{id}/frames/{t}``: keypoints and the
  frame image (JPEG); ``POST /api/jobs/{id}/corrections``, ``POST /api/jobs/{id}/done``:
  the keypoint window;
- ``GET /api/jobs/{id}/style``, ``POST /api/jobs/{id}/preview``: the rendering window (PNG).
"""
from __future__ import annotations

import asyncio
import html
import json
import os
import threading
import time
from contextlib import asynccontextmanager
from pathlib import Path

import numpy as np
from fastapi import FastAPI, Request
from fastapi.responses import FileResponse, HTMLResponse, JSONResponse, Response, StreamingResponse
from fastapi.exceptions import RequestValidationError
from fastapi.staticfiles import StaticFiles
from starlette.exceptions import HTTPException as StarletteHTTPException

from ..errors import MosculpError
from .artifacts import ARTIFACTS, artifact_path, available, keypoints_json, stage_of
from .config import ServeConfig
from .jobs import STAGES, JobStore, Worker, fresh_stages
from .styles import Previews, check_style, default_style

STATIC = Path(__file__).parent / "static"
FRAME_CHUNK = 30           # frames decoded together for the keypoint window's images
FRAME_MAX_WIDTH = 960      # px of the frame images (the keypoints stay in video pixels)
#: container format (PyAV's name) -> the stored upload's suffix
SUFFIX = {"mov,mp4,m4a,3gp,3g2,mj2": ".mp4", "avi": ".avi", "matroska,webm": ".mkv", "gif": ".gif",
          "mpeg": ".mpg", "mpegts": ".ts", "flv": ".flv", "ogg": ".ogv"}


class ApiError(Exception):
    """An error answered to the client as ``{"error": message}`` with ``status``."""

    def __init__(self, status: int, message: str):
        super().__init__(message)
        self.status, self.message = status, message


def _display_name(name: str | None) -> str:
    """The client's file name, for display only: its last path part, printable, at most 80 chars."""
    base = (name or "").replace("\\", "/").rsplit("/", 1)[-1]
    base = "".join(c for c in base if c.isprintable()).strip() or "video"
    return base[:80] if base not in (".", "..") else "video"


def create_app(config: ServeConfig | None = None) -> FastAPI:
    """The app over ``config.data``: the job store, its worker thread and the routes."""
    cfg = config or ServeConfig()
    store = JobStore(cfg.data)
    worker = Worker(store, cfg)
    previews = Previews(cfg.render_size, cfg.device)
    frame_lock = threading.Lock()

    @asynccontextmanager
    async def lifespan(app):
        worker.start()
        yield

    app = FastAPI(title="mosculp", lifespan=lifespan)
    app.state.store, app.state.worker, app.state.config = store, worker, cfg

    @app.exception_handler(ApiError)
    async def api_error(request: Request, e: ApiError):
        if "text/html" in request.headers.get("accept", "") and not request.url.path.startswith("/api/"):
            return HTMLResponse(f"<!doctype html><title>mosculp: error</title><h1>Error</h1>"
                                f"<p>{html.escape(e.message)}</p><p><a href='/'>back</a></p>", e.status)
        return JSONResponse({"error": e.message}, e.status)

    @app.exception_handler(StarletteHTTPException)
    async def http_error(request: Request, e: StarletteHTTPException):
        return JSONResponse({"error": f"{request.url.path}: {e.detail}"}, e.status_code)

    @app.exception_handler(RequestValidationError)
    async def bad_params(request: Request, e: RequestValidationError):
        what = "; ".join(f"{'.'.join(str(x) for x in err['loc'])}: {err['msg']}" for err in e.errors())
        return JSONResponse({"error": f"bad request: {what}"}, 400)

    def job_or_404(job_id: str):
        job = store.get(job_id)
        if job is None:
            raise ApiError(404, f"no job {job_id!r}")
        return job

    def finished(job) -> set[str]:
        return {s for s in STAGES if job.stages[s]["state"] == "done"}

    def view(job) -> dict:
        return dict(job.public(), files=available(store.workdir(job.id), finished(job)))

    def need_done(job, what: str) -> Path:
        wd = store.workdir(job.id)
        if job.status != "done":
            raise ApiError(409, f"{what} needs a finished job; this one is {job.status}")
        return wd

    # ---- the page
    @app.get("/", include_in_schema=False)
    def index():
        return FileResponse(STATIC / "index.html")

    app.mount("/static", StaticFiles(directory=STATIC), name="static")
    for sub in ("build", "examples/jsm"):
        if (cfg.three_dir / sub).is_dir():
            app.mount(f"/vendor/three/{sub}", StaticFiles(directory=cfg.three_dir / sub), name=f"three-{sub}")

    # ---- jobs
    @app.get("/api/jobs")
    def list_jobs():
        return {"jobs": [view(j) for j in store.all()]}

    @app.post("/api/jobs", status_code=201)
    async def upload(request: Request, name: str | None = None, start: int = 0, end: int | None = None):
        limit = cfg.max_upload_bytes
        length = request.headers.get("content-length")
        if length is not None and length.isdigit() and int(length) > limit:
            raise ApiError(413, f"the upload is {int(length) / 2**20:.1f} MB; the limit is {cfg.max_upload_mb:g} MB")
        if start < 0 or (end is not None and end <= start):
            raise ApiError(400, f"frame span [{start}, {end}) is empty or negative")
        job_id = store.new_id()
        folder = store.folder(job_id)
        folder.mkdir(parents=True)
        part = folder / "upload.part"
        size = 0
        try:
            with open(part, "wb") as f:
                async for chunk in request.stream():
                    size += len(chunk)
                    if size > limit:
                        raise ApiError(413, f"the upload is over the limit of {cfg.max_upload_mb:g} MB")
                    f.write(chunk)
            if size == 0:
                raise ApiError(400, "the upload is empty: send the video file as the request body")
            shown = _display_name(name)
            info, suffix = await asyncio.to_thread(_probe_upload, part, shown)
            if start >= info.num_frames:
                raise ApiError(400, f"{shown}: has {info.num_frames} frames; start {start} is past the end")
            stored = folder / f"input{suffix}"
            os.replace(part, stored)
        except BaseException:
            _remove_tree(folder)
            raise
        frames = min(end or info.num_frames, info.num_frames) - start
        job = store.add(job_id, shown, stored.name, {"start": start, "end": end, "frames": frames,
                                                      "width": info.width, "height": info.height,
                                                      "fps": info.fps})
        worker.submit(job_id)
        return view(job)

    @app.get("/api/jobs/{job_id}")
    def get_job(job_id: str):
        return view(job_or_404(job_id))

    @app.get("/api/jobs/{job_id}/events")
    async def events(job_id: str, request: Request):
        job_or_404(job_id)

        async def stream():
            last, quiet = None, 0.0
            while not await request.is_disconnected():
                job = store.get(job_id)
                data = json.dumps(view(job))
                if data != last:
                    yield f"data: {data}\n\n"
                    last, quiet = data, 0.0
                elif quiet > 15:
                    yield ": keep-alive\n\n"
                    quiet = 0.0
                if job.status in ("done", "failed"):
                    return
                await asyncio.sleep(0.3)
                quiet += 0.3

        return StreamingResponse(stream(), media_type="text/event-stream",
                                 headers={"Cache-Control": "no-cache", "X-Accel-Buffering": "no"})

    # ---- downloads
    @app.get("/api/jobs/{job_id}/files")
    def files(job_id: str):
        job = job_or_404(job_id)
        return {"files": available(store.workdir(job.id), finished(job))}

    @app.get("/api/jobs/{job_id}/files/{name}")
    def download(job_id: str, name: str):
        job = job_or_404(job_id)
        if name not in ARTIFACTS:
            raise ApiError(404, f"no file {name!r}: downloads are {', '.join(ARTIFACTS)}")
        p = artifact_path(store.workdir(job.id), name)
        if p is None or stage_of(name) not in finished(job):
            raise ApiError(404, f"{name} is not made yet (job {job.status})")
        if name == "keypoints.json":
            return JSONResponse(keypoints_json(store.workdir(job.id)),
                                headers={"Content-Disposition": f'attachment; filename="{name}"'})
        return FileResponse(p, media_type=ARTIFACTS[name][1], filename=name)

    # ---- the keypoint window
    def keypoints_ready(job) -> Path:
        wd = store.workdir(job.id)
        if not (wd / "keypoints.npz").exists() or (job.retrack and job.status != "failed"):
            raise ApiError(409, f"the keypoints are not ready yet (job {job.status})")
        return wd

    @app.get("/api/jobs/{job_id}/keypoints")
    def keypoints(job_id: str, frame: int | None = None):
        job = job_or_404(job_id)
        wd = keypoints_ready(job)
        n = job.options["frames"]
        if frame is not None and not 0 <= frame < n:
            raise ApiError(404, f"frame {frame} is outside 0-{n - 1}")
        out = keypoints_json(wd, frame)
        out.update(corrections=job.corrections, hmm_runs=job.hmm_runs)
        return out

    @app.get("/api/jobs/{job_id}/frames/{t}")
    def frame_image(job_id: str, t: int):
        job = job_or_404(job_id)
        n = job.options["frames"]
        if not 0 <= t < n:
            raise ApiError(404, f"frame {t} is outside 0-{n - 1}")
        p = store.folder(job.id) / "frames" / f"{t:06d}.jpg"
        with frame_lock:
            if not p.exists():
                _decode_chunk(store.video(job), p.parent, job.options["start"], t - t % FRAME_CHUNK,
                              min(n, t - t % FRAME_CHUNK + FRAME_CHUNK))
        if not p.exists():
            raise ApiError(404, f"frame {t} could not be decoded")
        return FileResponse(p, media_type="image/jpeg")

    @app.post("/api/jobs/{job_id}/corrections")
    async def corrections(job_id: str, request: Request):
        """Body: ``{"frame": t, "all_correct": true}`` (clamp every joint of frame t where it is),
        ``{"frame": t, "joint": j, "x": px, "y": px}`` (clamp joint j there; video pixels), or
        ``{"frame": t, "clear": true}``."""
        job = job_or_404(job_id)
        wd = keypoints_ready(job)
        body = await _json_body(request)
        try:
            t = int(body["frame"])
        except (KeyError, TypeError, ValueError):
            raise ApiError(400, "a correction needs 'frame' (0-based within the job's span)") from None
        n = job.options["frames"]
        if not 0 <= t < n:
            raise ApiError(400, f"frame {t} is outside 0-{n - 1}")
        corr = job.corrections
        c = corr.setdefault(str(t), {"all": None, "joints": {}})
        if body.get("clear"):
            corr.pop(str(t))
        if body.get("all_correct"):
            kp = np.asarray(keypoints_json(wd, t)["keypoints"][0], dtype=float)
            if not np.isfinite(kp).any():
                raise ApiError(400, f"frame {t} has no person to mark correct")
            c["all"] = np.where(np.isfinite(kp), kp, np.nan).tolist()
        if "joint" in body:
            from ..keypoints.skeleton import JOINT_NAMES
            j = body["joint"]
            j = JOINT_NAMES.index(j) if j in JOINT_NAMES else j
            try:
                j, x, y = int(j), float(body["x"]), float(body["y"])
            except (KeyError, TypeError, ValueError):
                raise ApiError(400, "moving a joint needs 'joint' (0-32 or a name), 'x' and 'y' in video px") from None
            W, H = job.options["width"], job.options["height"]
            if not (0 <= j < len(JOINT_NAMES) and 0 <= x <= W and 0 <= y <= H):
                raise ApiError(400, f"joint {j} at ({x}, {y}) is outside 0-32 / the {W}x{H} image")
            c["joints"][str(j)] = [x, y]
        store.update(job.id, corrections=corr)
        return {"corrections": corr}

    @app.post("/api/jobs/{job_id}/done")
    def done(job_id: str):
        """Re-run from the HMM on with the corrections as clamped observations."""
        job = job_or_404(job_id)
        keypoints_ready(job)
        if job.status in ("queued", "running"):
            raise ApiError(409, "the job is still running: wait for it to finish, then press Done")
        if not job.corrections:
            raise ApiError(400, "no corrections yet: mark a frame correct or drag a joint first")
        previews.forget(job.id)
        st = fresh_stages()
        st["track"]["state"] = "pending"
        store.update(job.id, status="queued", retrack=True, stages=st, error=None)
        worker.submit(job.id)
        return view(store.get(job.id))

    # ---- the rendering window
    @app.get("/api/jobs/{job_id}/style")
    def style(job_id: str):
        from ..render.materials import LIGHTS, MATERIALS
        job = job_or_404(job_id)
        wd = need_done(job, "the rendering window")
        return {"style": default_style(wd), "materials": list(MATERIALS), "lights": list(LIGHTS)}

    @app.post("/api/jobs/{job_id}/preview")
    async def preview(job_id: str, request: Request):
        import cv2
        job = job_or_404(job_id)
        wd = need_done(job, "a preview")
        try:
            st = check_style(await _json_body(request), wd)
        except MosculpError as e:
            raise ApiError(400, str(e)) from None
        t0 = time.perf_counter()
        try:
            img = await asyncio.wrap_future(previews.submit(job.id, wd, st))
        except MosculpError as e:
            raise ApiError(400, str(e)) from None
        ok, png = cv2.imencode(".png", cv2.cvtColor(img, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_PNG_COMPRESSION, 1])
        return Response(png.tobytes(), media_type="image/png",
                        headers={"X-Preview-Engine": str(previews.engine),
                                 "X-Preview-Seconds": f"{time.perf_counter() - t0:.3f}", "Cache-Control": "no-store"})

    return app


async def _json_body(request: Request) -> dict:
    try:
        body = await request.json()
    except ValueError:
        raise ApiError(400, "the request body is not JSON") from None
    if not isinstance(body, dict):
        raise ApiError(400, "the request body must be a JSON object")
    return body


def _probe_upload(path: Path, shown: str):
    """Check an uploaded file by its content (PyAV): -> (VideoInfo, suffix for the stored name).
    Raises :class:`ApiError` 400 with the reason for anything that is not a usable video."""
    import av

    from ..video import probe_video
    try:
        info = probe_video(path)
    except MosculpError as e:
        raise ApiError(400, str(e).replace(str(path), shown) + " (upload a video: mp4, mov, avi, mkv, webm, gif)") from None
    if info.num_frames < 2:
        raise ApiError(400, f"{shown}: a single image, not a video: a motion sculpture needs frames over time")
    with av.open(str(path)) as c:
        fmt = c.format.name
    return info, SUFFIX.get(fmt, ".video")


def _decode_chunk(video: Path, folder: Path, start: int, a: int, b: int) -> None:
    """Frames ``[a, b)`` of the job's span (video frames ``start + a ...``) -> JPEGs in ``folder``,
    at most ``FRAME_MAX_WIDTH`` px wide."""
    import cv2

    from ..video import iter_frames
    folder.mkdir(exist_ok=True)
    for i, img in enumerate(iter_frames(video, start + a, start + b)):
        h, w = img.shape[:2]
        if w > FRAME_MAX_WIDTH:
            img = cv2.resize(img, (FRAME_MAX_WIDTH, round(h * FRAME_MAX_WIDTH / w)), interpolation=cv2.INTER_AREA)
        tmp = folder / f"{a + i:06d}.tmp.jpg"
        cv2.imwrite(str(tmp), cv2.cvtColor(img, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, 85])
        os.replace(tmp, folder / f"{a + i:06d}.jpg")


def _remove_tree(folder: Path) -> None:
    import shutil
    shutil.rmtree(folder, ignore_errors=True)


def serve(config: ServeConfig) -> None:
    """Run the app with uvicorn until interrupted."""
    import uvicorn
    config.data = Path(config.data).resolve()
    print(f"mosculp serve: http://{config.host}:{config.port}/ (data in {config.data})", flush=True)
    uvicorn.run(create_app(config), host=config.host, port=config.port, log_level="warning")


__all__ = ["create_app", "serve", "STAGES"]
