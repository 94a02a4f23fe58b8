"""The API's routers, one per concern; :func:`mosculp.web.app.create_app` includes them all.

- :mod:`.pages`: the page and its static files;
- :mod:`.jobs`: the job list, one job, its event stream;
- :mod:`.uploads`: a new job from an uploaded video;
- :mod:`.files`: the downloads;
- :mod:`.keypoints`: the keypoint window's data (keypoints, frame images);
- :mod:`.corrections`: the keypoint window's edits (corrections, Done);
- :mod:`.rendering`: the rendering window (style, preview);
- :mod:`.depth`: the 3D window's limb depth (unsure stretches, flips, refit).
"""
from __future__ import annotations

from . import corrections, depth, files, jobs, keypoints, pages, rendering, uploads

ROUTERS = (pages.router, jobs.router, uploads.router, files.router, keypoints.router, corrections.router,
           rendering.router, depth.router)

__all__ = ["ROUTERS"]
