"""Speed and peak memory of the sculpt stage (issues 4 and 23): the old code (a git worktree of
the main this started from, ``--base``) and this tree's, one after the other on the same fit,
each in a child process (so its peak memory is its own: ru_maxrss of the child), the phases'
seconds from each ``sculpture.json``, and the ratios. Then the same-result checks: the print
mesh's checks (watertight, volume, pieces, shells, thin spots, size) side by side, and, with
``--still``, ``mosculp render --outputs still`` on both (this tree's renderer for both, so only the
sculpture differs) and the mean absolute difference of the two ``still.png`` (0-255). On a shared
machine compare the CPU seconds: the wall times follow the other jobs' load.

Input: a work folder with body.npz (--workdir; copied, never written), else dance_studio is
tracked and fitted into a temporary folder first (about a minute).

    git worktree add /tmp/hbase HEAD          # the old code, once
    python benchmarks/sculpture_speed.py [--workdir DIR] [--base /tmp/hbase] [--parts all]
        [--methods voxel] [--to 299] [--still] [--timeout 1800]
"""
from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from mosculp.testing.data import clip_workdir

CHECKS = ("watertight", "winding_consistent", "volume_mm3", "pieces", "shells", "thin_spots", "thinnest_at_m",
          "longest_side_mm", "size_mm", "triangles")


def run(cmd, timeout, src=None):
    """Run ``cmd`` (with ``src`` first on PYTHONPATH when given) -> (rc, wall s, peak GiB, last stderr
    line, CPU s: the child's user + system time, steadier than the wall time on a shared machine)."""
    env = dict(os.environ)
    if src is not None:
        env["PYTHONPATH"] = f"{src}{os.pathsep}{env['PYTHONPATH']}" if env.get("PYTHONPATH") else str(src)
    t = time.perf_counter()
    r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    before = r0.ru_maxrss
    try:
        r = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, env=env)
        rc, err = r.returncode, (r.stderr.strip().splitlines()[-1:] if r.returncode else [])
    except subprocess.TimeoutExpired:
        rc, err = None, [f"did not finish in {timeout} s"]
    r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = r1.ru_utime + r1.ru_stime - r0.ru_utime - r0.ru_stime
    peak = r1.ru_maxrss
    return rc, time.perf_counter() - t, peak / 1024 ** 2 if peak > before else float("nan"), err, cpu


def sculpt(label, src, wd, args, method):
    """One `mosculp sculpt` of ``wd`` with the code at ``src`` (None: this tree) -> its row or None."""
    cmd = [sys.executable, "-m", "mosculp.cli", "sculpt", str(wd), "--parts", args.parts, "--method", method,
           "--format", "stl,3mf,glb", "--collection", "8", "-q"]
    if args.to is not None:
        cmd += ["--from", "0", "--to", str(args.to)]
    rc, wall, peak, err, cpu = run(cmd, args.timeout, src)
    if rc != 0:
        print(f"{label:4s} {method}: FAILED ({'; '.join(err)}) after {wall:.0f} s")
        return None
    st = summary(wd)
    s = st["seconds"]
    phases = "  ".join(f"{k[:-2]} {v:.1f}" for k, v in s.items())
    print(f"{label:4s} {method}: whole command {wall:.1f} s ({cpu:.1f} CPU s), stage {sum_stage(s):.1f} s, "
          f"peak {peak:.2f} GiB; "
          f"samples {st['samples']}, triangles swept {st['triangles_swept'] / 1e6:.1f} M, marching cubes "
          f"{st.get('triangles_marching_cubes', 0):,} -> print {st['print']['triangles']:,}\n     phases (s): {phases}")
    return {"wall": wall, "cpu": cpu, "stage": sum_stage(s), "peak": peak, "stats": st, "wd": wd}


def summary(wd: Path) -> dict:
    """``sculpture.json`` with, where the print files are a stage of their own, ``print.json`` merged in."""
    from mosculp.stages.sculpt import with_print
    return with_print(json.loads((wd / "sculpture" / "sculpture.json").read_text()), wd / "sculpture" / "print.json")


def sum_stage(s: dict) -> float:
    """The stage's seconds from its phases: densify, union (parts, clean, surface), orient, simplify,
    print files and checks, display (as both the old and the new ``sculpture.json`` record them)."""
    return sum(s.get(k, 0.0) for k in ("densify_s", "union_s", "orient_s", "simplify_s", "print_files_and_checks_s",
                                        "display_s", "view_files_s", "solid_save_s"))


def compare(old, new, still: bool, timeout: int) -> None:
    """Print the two runs' print checks side by side, and the stills' difference."""
    po, pn = old["stats"]["print"], new["stats"]["print"]
    for k in CHECKS:
        if k in po or k in pn:
            print(f"  {k:20s} old {po.get(k)}  new {pn.get(k)}")
    print(f"  display triangles    old {display_triangles(old['wd']):,}  new {display_triangles(new['wd']):,}")
    if not still:
        return
    ims = []
    for label, row in (("old", old), ("new", new)):            # this tree's renderer for both: the sculpt differs
        rc, wall, _, err, _ = run([sys.executable, "-m", "mosculp.cli", "render", str(row["wd"]), "--outputs",
                                   "still", "-q"], timeout)
        print(f"  render still ({label}): {'ok' if rc == 0 else 'FAILED ' + '; '.join(err)} in {wall:.0f} s")
        if rc == 0:
            ims.append(read_png(next((row["wd"] / "render").glob("still*.png"))))
    if len(ims) == 2:
        d = np.abs(ims[0].astype(float) - ims[1].astype(float))
        print(f"  still.png mean abs difference {d.mean():.3f} / 255 (target <= 1), pixels differing by > 8: "
              f"{(d.max(-1) > 8).mean() * 100:.2f} %")


def display_triangles(wd: Path) -> int:
    with np.load(wd / "sculpture" / "display.npz") as d:
        return int(len(d["faces"]))


def read_png(path: Path) -> np.ndarray:
    import imageio.v3 as iio
    return np.asarray(iio.imread(path))[..., :3]


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--workdir", default=None)
    ap.add_argument("--base", default="/tmp/hbase", help="a git worktree of the old main ('' : this tree only)")
    ap.add_argument("--parts", default="all")
    ap.add_argument("--methods", default="voxel")
    ap.add_argument("--to", default=None, help="last frame (default: the whole clip)")
    ap.add_argument("--still", action="store_true", help="render the still from both and compare the pixels")
    ap.add_argument("--timeout", type=int, default=1800)
    args = ap.parse_args()
    wd = clip_workdir(args.workdir, "body.npz", ("track", "fit"), prefix="sculpt_speed_")
    if wd is None:
        return 0
    base = Path(args.base) / "src" if args.base else None
    if base is not None and not base.is_dir():
        print(f"--base {args.base}: no src/ there; make one with `git worktree add {args.base} HEAD`")
        return 2
    print(f"input: {wd}/body.npz; parts {args.parts}, 5 mm voxels, 1 cm tolerance; peak memory = the child's max "
          "RSS (a high-water mark over the children: a later run only shows when it exceeds an earlier one)")
    tmp = Path(tempfile.mkdtemp(prefix="sculpt_speed_cmp_"))
    for method in args.methods.split(","):
        rows = {}
        for label, src in (("old", base), ("new", None)):
            if label == "old" and base is None:
                continue
            copy = tmp / f"{label}_{method}"
            shutil.copytree(wd, copy, ignore=shutil.ignore_patterns("sculpture", "render"), dirs_exist_ok=True)
            rows[label] = sculpt(label, src, copy, args, method)
            if rows[label] is not None:
                rows[label]["src"] = src
        if rows.get("old") and rows.get("new"):
            o, n = rows["old"], rows["new"]
            print(f"ratio old / new ({method}): stage {o['stage'] / n['stage']:.2f}x, whole command "
                  f"{o['wall'] / n['wall']:.2f}x, whole command CPU {o['cpu'] / n['cpu']:.2f}x")
            so, sn = o["stats"]["seconds"], n["stats"]["seconds"]
            for k in sorted(set(so) | set(sn)):
                print(f"  {k:26s} old {so.get(k, 0):7.1f} s  new {sn.get(k, 0):7.1f} s")
            compare(o, n, args.still, args.timeout)
    print(f"work folders: {tmp}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
