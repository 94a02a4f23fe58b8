"""The page: ``GET /`` (``static/index.html``), ``/static/*`` its files, ``/vendor/three/*`` three.js."""
from __future__ import annotations

from pathlib import Path

from fastapi import APIRouter, FastAPI
from fastapi.responses import FileResponse
from fastapi.staticfiles import StaticFiles

STATIC = Path(__file__).resolve().parents[1] / "static"

router = APIRouter()


@router.get("/", include_in_schema=False)
def index():
    """The single page of the UI."""
    return FileResponse(STATIC / "index.html")


def mount_static(app: FastAPI, three_dir: Path) -> None:
    """Mount the page's files and, where installed, the parts of three.js it loads."""
    app.mount("/static", StaticFiles(directory=STATIC), name="static")
    for sub in ("build", "examples/jsm"):
        if (three_dir / sub).is_dir():
            app.mount(f"/vendor/three/{sub}", StaticFiles(directory=three_dir / sub), name=f"three-{sub}")
