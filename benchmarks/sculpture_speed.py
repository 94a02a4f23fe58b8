"""Speed and peak memory of the sculpture (issue 4): display + printable, whole body,
300 frames of dance_studio, the union methods side by side.

Each method runs `mosculp sculpt` in a child process (so its peak memory is its
own: ru_maxrss of the child); the phases' seconds come from sculpture.json.
Input: a work folder with body.npz (--workdir), else dance_studio is tracked and
fitted into a temporary folder first (about a minute).

    python benchmarks/sculpture_speed.py [--workdir DIR] [--methods voxel,manifold] [--to 299]
        [--timeout 900]
"""
from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import time

from mosculp.testing.data import clip_workdir


def run(cmd, timeout):
    t = time.perf_counter()
    before = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    try:
        r = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)
        rc = r.returncode
        err = r.stderr.strip().splitlines()[-1:] if rc else []
    except subprocess.TimeoutExpired:
        rc, err = None, [f"did not finish in {timeout} s"]
    peak = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    return rc, time.perf_counter() - t, peak / 1024 ** 2 if peak > before else float("nan"), err


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--workdir", default=None)
    ap.add_argument("--methods", default="voxel,manifold")
    ap.add_argument("--to", default=None, help="last frame (default: the whole clip)")
    ap.add_argument("--timeout", type=int, default=900)
    args = ap.parse_args()
    wd = clip_workdir(args.workdir, "body.npz", ("track", "fit"), prefix="sculpt_speed_")
    if wd is None:
        return 0
    print(f"input: {wd}/body.npz; whole body, 5 mm voxels, 1 cm tolerance; peak memory = the child's max RSS "
          "(ru_maxrss is a high-water mark: a later method only shows when it exceeds an earlier one)")
    rows = []
    for method in args.methods.split(","):
        cmd = [sys.executable, "-m", "mosculp.cli", "sculpt", str(wd), "--parts", "all", "--method", method,
               "--format", "stl,3mf,glb", "--collection", "8", "-q"]
        if args.to is not None:
            cmd += ["--from", "0", "--to", str(args.to)]
        rc, wall, peak_gib, err = run(cmd, args.timeout)
        if rc != 0:
            print(f"{method:9s} FAILED ({'; '.join(err)}) after {wall:.0f} s")
            continue
        st = json.loads((wd / "sculpture" / "sculpture.json").read_text())
        s = st["seconds"]
        printable = s["densify_s"] + s["union_s"] + s.get("simplify_s", 0.0)
        rows.append((method, printable, peak_gib))
        print(f"{method:9s} samples {st['samples']}, triangles swept {st['triangles_swept'] / 1e6:.1f} M: densify "
              f"{s['densify_s']:.1f} s, union + surface {s['union_s']:.1f} s, simplify {s.get('simplify_s', 0):.1f} s "
              f"({st.get('triangles_marching_cubes', 0):,} -> {st['print']['triangles']:,} triangles; printable "
              f"{printable:.1f} s), print files + checks {s.get('print_files_and_checks_s', 0):.1f} s, display "
              f"{s['display_s']:.1f} s, whole command {wall:.1f} s, peak {peak_gib:.2f} GiB; print watertight "
              f"{st['print']['watertight']}, {st['print']['pieces']} piece(s), {st['print']['triangles']} triangles")
    for method, printable, peak in rows:
        ok = printable < 30 and peak < 8
        print(f"target printable < 30 s and < 8 GiB: {method} {printable:.1f} s, {peak:.2f} GiB: "
              f"{'PASS' if ok else 'FAIL'}")
    if len(rows) == 2:
        print(f"ratio {rows[1][0]} / {rows[0][0]} printable time: {rows[1][1] / rows[0][1]:.2f}x")
    return 0


if __name__ == "__main__":
    sys.exit(main())
