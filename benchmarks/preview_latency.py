"""Latency of a style change in the rendering window (render/preview.py) against a full still.

    ANNY_CACHE_DIR=/work/anny_cache python benchmarks/preview_latency.py --workdir WORKDIR

WORKDIR: a folder where ``mosculp render`` has run (the still's plate and keyframes cached). Times
the construction of a Preview, then ``--changes`` style changes (cycling part toggles, materials,
lights, transparency, specularity, keyframes, span, background), each a new style; prints the
median and 95th percentile, and the ratio to one full render stage (``outputs=("still",)``)
measured in the same run (on a copy of the folder, so WORKDIR is not rewritten), and the mean
absolute difference of the default style against that still. With ``--state`` it then saves
the preview's state to ``WORKDIR/render/preview.npz`` and times a second construction that reads
it (the web app's first style change after a job, issue 23), checking it restyles to the same bytes.
"""
from __future__ import annotations

import argparse
import json
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np


def style_changes(n: int, parts=None, span: tuple[int, int] = (0, 299)) -> list[dict]:
    """``n`` successive styles, each differing from the one before in one or two settings, for a
    sculpture of atomic ``parts`` (default all) over fit frames ``span``."""
    from mosculp.sculpture.parts import ATOMIC_NAMES
    names = list(parts or ATOMIC_NAMES)

    def some(want):
        return [p for p in want if p in names] or names[:1]
    a, b = span
    steps = [("parts", some([q for q in names if q not in ("forearm.R", "hand.R")])),
             ("materials", "wood"), ("lights", ["left", "top"]), ("transparency", 0.4), ("specular", False),
             ("keyframes", 6), ("parts", some(["torso", "head", "thigh.L", "thigh.R"])), ("materials", "marble,arms=metal"),
             ("lights", ["right"]), ("transparency", 0.0), ("specular", True), ("keyframes", 2),
             ("parts", names), ("materials", {"torso": "leather", "head": "glass"}),
             ("shadows", False), ("lights", ["left", "right", "top"]), ("span", [a, (a + b) // 2]), ("keyframes", 4),
             ("shadows", True), ("background", "scene"), ("span", [a + (b - a) // 3, b]), ("background", "video")]
    style, out = {}, []
    for i in range(n):
        k, v = steps[i % len(steps)]
        style = dict(style, **{k: v})
        out.append(dict(style))
    return out


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--workdir", required=True)
    ap.add_argument("--changes", type=int, default=20)
    ap.add_argument("--device", default="auto")
    ap.add_argument("--size", type=int, default=1280)
    ap.add_argument("--still-repeats", type=int, default=1, help="full still renders to time (median)")
    ap.add_argument("--state", action="store_true", help="also save the state and time a construction reading it")
    a = ap.parse_args(argv)

    from mosculp.render.preview import Preview
    from mosculp.config import RenderConfig
    from mosculp.stages.render import run as render

    t0 = time.perf_counter()
    pv = Preview(a.workdir, device=a.device, size=a.size)
    construct = time.perf_counter() - t0
    default = pv.image({})
    lat = []
    changes = style_changes(a.changes, pv.sc.atomic, pv.sc.frames_span)
    for style in changes:
        t0 = time.perf_counter()
        img = pv.image(style)
        lat.append(time.perf_counter() - t0)
        print(f"{lat[-1]:6.3f} s  {json.dumps(style)[:150]}", flush=True)
    assert img.shape == (pv.H, pv.W, 3)
    state = {}
    if a.state:
        pv.save()
        t0 = time.perf_counter()
        pv2 = Preview(a.workdir, device=a.device, size=a.size, body=pv.sc.body)
        state = {"construct_from_state_s": time.perf_counter() - t0, "read_state": pv2.loaded}
        t0 = time.perf_counter()
        first = pv2.image({})
        state["first_image_from_state_s"] = time.perf_counter() - t0
        same = [np.array_equal(first, default)] + [np.array_equal(pv2.image(st), pv.image(st))
                                                   for st in changes]
        state["state_same_bytes"] = f"{sum(same)}/{len(same)} styles"
        pv2.release()
    pv.release()

    still_s, still_only = [], []
    with tempfile.TemporaryDirectory() as tmp:
        wd = Path(tmp) / "wd"
        shutil.copytree(a.workdir, wd, ignore=shutil.ignore_patterns("*.mp4", "*.stl", "*.3mf", "*.glb"))
        for _ in range(a.still_repeats):
            t0 = time.perf_counter()
            st = render(wd, RenderConfig(outputs=("still",), device=a.device, size=a.size))
            still_s.append(time.perf_counter() - t0)
            still_only.append(sum(st.seconds.values()))
        import cv2
        still = cv2.cvtColor(cv2.imread(str(wd / "render" / "still.png")), cv2.COLOR_BGR2RGB)
    mad = float(np.abs(default.astype(int) - still).mean())
    out = {"construct_s": construct, "changes": len(lat), "median_s": float(np.median(lat)),
           "p95_s": float(np.percentile(lat, 95)), "max_s": float(np.max(lat)),
           "full_still_s": float(np.median(still_s)), "still_stage_s": float(np.median(still_only)), "size": [pv.W, pv.H],
           "default_vs_still_mean_abs_diff": mad, **state}
    out["median_over_still"] = out["median_s"] / out["full_still_s"]
    out["median_over_still_stage"] = out["median_s"] / out["still_stage_s"]
    print(json.dumps(out, indent=2))
    return out


if __name__ == "__main__":
    main()
