"""Latency of a style change in the rendering window, through the HTTP API of ``mosculp serve``.

20 style changes (parts, materials, lights, keyframes, transparency, specularity, background,
span) posted one after another to ``/api/jobs/{id}/preview`` of a finished job; prints each
time (request to decoded PNG, as the page sees it), the median and the 95th percentile
(target: median under 1 s at 1280x720). The first preview of a job (its renderer read from
the state the job saved, ``render/preview.npz``, or built) is reported apart, and against the
median (issue 23 target: within 2x).

    python benchmarks/web_latency.py                      # own server; runs a 30-frame job first (minutes)
    python benchmarks/web_latency.py --data DIR           # own server on a data folder with a finished job
    python benchmarks/web_latency.py --url http://127.0.0.1:8000 [--job ID]   # a running server
"""
from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

import numpy as np
import requests

from mosculp.testing.data import DANCE_CLIP


def changes(style: dict) -> list[dict]:
    """20 successive styles, each one change from the one before."""
    parts, span = style["parts"], style["span"]
    arms = [p for p in parts if p.split(".")[0] in ("upper_arm", "forearm", "hand")]
    seq, cur = [], dict(style)

    def step(**kw):
        cur.update(kw)
        seq.append({k: (dict(v) if isinstance(v, dict) else list(v) if isinstance(v, list) else v)
                    for k, v in cur.items()})

    step(parts=[p for p in parts if p != "torso"])
    step(materials=dict(cur["materials"], **{p: "metal" for p in arms}))
    step(lights=["left", "top"])
    step(keyframes=6)
    step(transparency=0.3)
    step(specular=False)
    step(background="scene")
    step(background="video")
    step(span=[span[0], (span[0] + span[1]) // 2])
    step(span=list(span))
    step(parts=arms or parts[:1])
    step(materials={p: "wood" for p in parts})
    step(lights=["right"])
    step(keyframes=2)
    step(transparency=0.0)
    step(specular=True)
    step(parts=list(parts))
    step(materials={p: "leather" for p in parts})
    step(lights=["left", "right", "top"])
    step(keyframes=4)
    return seq


def finished_job(url: str) -> str | None:
    jobs = requests.get(f"{url}/api/jobs", timeout=30).json()["jobs"]
    done = [j["id"] for j in jobs if j["status"] == "done"]
    return done[-1] if done else None


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--url", help="a running server (default: start one)")
    ap.add_argument("--data", help="data folder for the server started here (default: a new temp folder)")
    ap.add_argument("--job", help="job id (default: the newest finished job)")
    ap.add_argument("--frames", type=int, default=30, help="frames of the job run when there is none (default 30)")
    args = ap.parse_args()
    os.environ.setdefault("ANNY_CACHE_DIR", str(Path.home() / ".cache" / "mosculp" / "anny"))
    server = None
    url = args.url
    if url is None:
        from mosculp.web.process import ServerProcess
        server = ServerProcess(Path(args.data or tempfile.mkdtemp(prefix="mosculp-web-")))
        url = server.url
    try:
        job = args.job or finished_job(url)
        if job is None:
            print(f"no finished job: running {args.frames} frames of {DANCE_CLIP.name} (minutes) ...", flush=True)
            with open(DANCE_CLIP, "rb") as f:
                job = requests.post(f"{url}/api/jobs", params={"name": DANCE_CLIP.name, "end": args.frames}, data=f,
                                    timeout=120).json()["id"]
            t0 = time.perf_counter()
            while (j := requests.get(f"{url}/api/jobs/{job}", timeout=30).json())["status"] not in ("done", "failed"):
                time.sleep(2)
            if j["status"] == "failed":
                raise SystemExit(f"the job failed: {j['error']}")
            print(f"job {job} done in {time.perf_counter() - t0:.0f} s")
        style = requests.get(f"{url}/api/jobs/{job}/style", timeout=30).json()["style"]

        def post(st: dict) -> tuple[float, float, str, tuple]:
            import cv2
            t0 = time.perf_counter()
            r = requests.post(f"{url}/api/jobs/{job}/preview", json=st, timeout=600)
            r.raise_for_status()
            img = cv2.imdecode(np.frombuffer(r.content, np.uint8), cv2.IMREAD_COLOR)
            return (time.perf_counter() - t0, float(r.headers.get("X-Preview-Seconds", "nan")),
                    r.headers.get("X-Preview-Engine", "?"), img.shape)

        first, _, engine, shape = post(style)
        print(f"job {job}: preview {shape[1]}x{shape[0]} by {engine!r}; first preview (builds the renderer) "
              f"{first:.2f} s")
        times, server_s = [], []
        for i, st in enumerate(changes(style)):
            dt, srv, engine, _ = post(st)
            times.append(dt)
            server_s.append(srv)
            changed = [k for k in st if st[k] != (changes(style)[i - 1][k] if i else style[k])]
            print(f"  change {i + 1:2d} ({', '.join(changed)}): {dt:.3f} s (server {srv:.3f} s)")
        t = np.array(times)
        print(f"style change latency over {len(t)} changes: median {np.median(t):.3f} s, "
              f"p95 {np.percentile(t, 95):.3f} s, max {t.max():.3f} s (server side median "
              f"{np.nanmedian(server_s):.3f} s); target median < 1 s: {'met' if np.median(t) < 1 else 'NOT met'}")
        ratio = first / np.median(t)
        print(f"first preview after the job {first:.2f} s = {ratio:.2f}x the median style change; "
              f"target within 2x: {'met' if ratio <= 2 else 'NOT met'}")
    finally:
        if server is not None:
            server.stop()


if __name__ == "__main__":
    main()
