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


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("workdir")
    ap.add_argument("--frames", default="30,60,120,180,239")
    a = ap.parse_args()
    sc = Scene(a.workdir, RenderConfig())
    first = sc.frames_span[0]
    want = sorted(int(x) for x in a.frames.split(","))
    out = {first + i: f for i, f in enumerate(iter_frames(sc.wd.output("video"))) if first + i in want}
    for t, img in sc.video_frames([t for t in want if t in out]):
        m = sc.video_mask(t)
        same = np.abs(out[t].astype(int) - img.astype(int)).max(-1) < 40
        print(f"frame {t}: person {int(m.sum()):,} px, shown {same[m].mean():.2f}")
    sc.renderer.release()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
