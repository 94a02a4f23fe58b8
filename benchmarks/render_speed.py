"""Speed of the render stage (issue 5), on these 2 cores:

- the still at 1280x720 once the earlier stages are cached (first render builds the background
  plate; the second reuses it, as a re-render with another style does);
- the growing video for 100, 200 and 300 frames (each frame draws only the samples it adds, so
  the time should grow linearly: the ratios to 100 frames are printed beside 2 and 3);
- optionally the whole `mosculp run` on a 10 s 720p clip (taiji.mp4, first 240 frames).

Input: a work folder with body.npz, detections.npz and sculpture/ (--workdir); else
dance_studio is tracked, fitted and sculpted into a temporary folder first (a few minutes).

    python benchmarks/render_speed.py [--workdir DIR] [--frames 100,200,300] [--run-clip]
"""
from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from mosculp.testing.data import SHARED_DATA

DATA = SHARED_DATA / "clips"


def cli(*a, timeout=3600):
    r = subprocess.run([sys.executable, "-m", "mosculp.cli", *a], capture_output=True, text=True, timeout=timeout)
    if r.returncode:
        sys.exit(f"mosculp {a[0]} failed: {r.stderr.strip().splitlines()[-1:]}")
    return r


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--workdir", default=None)
    ap.add_argument("--frames", default="100,200,300")
    ap.add_argument("--run-clip", action="store_true", help="also time `mosculp run` on taiji's first 10 s")
    a = ap.parse_args()
    from mosculp.config import RenderConfig
    from mosculp.render.outputs import growing, still
    from mosculp.render.scene import Scene

    wd = Path(a.workdir) if a.workdir else Path(tempfile.mkdtemp(prefix="render_speed_"))
    if not (wd / "sculpture" / "display.npz").exists():
        if not (wd / "body.npz").exists():
            print(f"tracking and fitting {DATA / 'dance_studio.mp4'} into {wd} ...", flush=True)
            cli("track", str(DATA / "dance_studio.mp4"), "-o", str(wd), "--no-overlay", "-q")
            cli("fit", str(wd), "-q")
        cli("sculpt", str(wd), "-q", "--format", "stl,glb")
    cfg = RenderConfig(outputs=("still",))
    print(f"work folder {wd}")
    print("still at 1280x720 (all three lights, shadows, marble):")
    for label in ("first (builds the plate)", "cached plate"):
        sc = Scene(wd, cfg)
        times = {}
        t0 = time.perf_counter()
        still(sc, times)
        total = time.perf_counter() - t0
        sc.renderer.release()
        print(f"  {label:26s} {total:6.2f} s   " + ", ".join(f"{k[:-2]} {v:.2f}" for k, v in times.items()))
    print("growing video (frames, seconds, s/frame, ratio to the first):")
    first = None
    for n in (int(x) for x in a.frames.split(",") if x.strip()):
        sc = Scene(wd, RenderConfig(outputs=("video",)))
        n = min(n, sc.fit.num_frames)
        sc.frames_span = (0, n - 1)
        times = {}
        t0 = time.perf_counter()
        st = growing(sc, times)
        dt = time.perf_counter() - t0
        sc.renderer.release()
        first = first or (n, dt)
        print(f"  {n:4d} frames  {dt:7.1f} s  {dt / n:5.2f} s/frame  x{dt / first[1]:.2f} time for "
              f"x{n / first[0]:.1f} frames ({st['samples']} samples)", flush=True)
    if a.run_clip:
        clip = DATA / "taiji.mp4"
        out = Path(tempfile.mkdtemp(prefix="run_taiji_"))
        t0 = time.perf_counter()
        cli("run", str(clip), "-o", str(out), "--end", "240", "-q")
        print(f"mosculp run on taiji.mp4 frames 0-239 (10 s, 1280x720): {time.perf_counter() - t0:.0f} s "
              f"(work folder {out})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
