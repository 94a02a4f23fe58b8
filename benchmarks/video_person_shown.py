"""How much of the current person the growing video shows (issue 21, point 1: "the growing video
does the same for the current person against the trailing sculpture"): per frame, the share of
the person's mask pixels where ``growing.mp4`` still shows the video frame (every channel within
40 of it; encoding noise is a few levels).

    python benchmarks/video_person_shown.py WORKDIR [--frames 30,60,120,180,239]
"""
import argparse

import numpy as np

from mosculp.config import RenderConfig
from mosculp.render.scene import Scene
from mosculp.video import iter_frames


def person_shown(workdir, want) -> dict[int, float]:
    """{fit frame: share of the person's mask pixels where ``growing.mp4`` shows the video frame}
    for the fit frames ``want`` the video holds (every channel within 40 of the frame)."""
    sc = Scene(workdir, RenderConfig())
    first = sc.frames_span[0]
    want = set(int(t) for t in want)
    out = {first + i: f for i, f in enumerate(iter_frames(sc.wd.output("video"))) if first + i in want}
    shown = {}
    try:
        for t, img in sc.video_frames(sorted(out)):
            m = sc.video_mask(t)
            same = np.abs(out[t].astype(int) - img.astype(int)).max(-1) < 40
            shown[t] = float(same[m].mean()) if m.any() else float("nan")
    finally:
        sc.renderer.release()
    return shown


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("workdir")
    ap.add_argument("--frames", default="30,60,120,180,239")
    a = ap.parse_args()
    shown = person_shown(a.workdir, [int(x) for x in a.frames.split(",")])
    for t, share in shown.items():
        print(f"frame {t}: shown {share:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
