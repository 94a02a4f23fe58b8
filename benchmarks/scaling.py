"""Time and peak memory of the whole pipeline against the clip's length (issue 7).

Clips of 150, 300, 600 and 1200 frames are cut from ../shared/data/clips/taiji.mp4 (1280x720,
412 frames), played forwards and backwards (a ping-pong loop, so the motion stays continuous
past the clip's end), and each goes through `mosculp run CLIP -o DIR` (every stage, every
output) in a child process. Peak memory is the largest sum, over the child and its worker
processes, of their proportional set sizes (Pss, /proc/PID/smaps_rollup: a page shared by n
processes counts 1/n to each), sampled every 0.2 s.

    python benchmarks/scaling.py [--frames 150,300,600,1200] [--source CLIP] [--workdir DIR]
    python benchmarks/scaling.py --frames 14400 --only track     # 10 minutes (taiji is 24 fps): track only
    python benchmarks/scaling.py --frames 14400 --per-stage --outputs still,scene,turntable
        # each stage in its own process, with its own seconds and peak (a table per clip)
    python benchmarks/scaling.py --frames 1200 --ray-workers 1,2
        # one run in its process, then one per count of local Ray workers (`mosculp run --workers K`:
        # the fit's windows as Ray tasks): wall times and their ratios, and the same artifacts
        # (joints against the in-process run's, the print checks)

Linear time: seconds / frame stays flat (the ratio column is seconds(N)/seconds(first) against
N/first). Flat memory: the peak does not grow with N.
"""
from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

from mosculp.testing.data import SHARED_DATA

SOURCE = SHARED_DATA / "clips" / "taiji.mp4"


def ping_pong(source: Path, n: int, out: Path) -> Path:
    """Write the first ``n`` frames of ``source`` played forwards, backwards, forwards ... to ``out``
    (H.264; the source's frames are decoded once and held, 412 x 2.7 MB for taiji). An ``out``
    already there with ``n`` frames is kept (a rerun in the same work folder)."""
    from mosculp.video import VideoWriter, iter_frames, probe_video
    if out.exists():
        try:
            if probe_video(out).num_frames == n:
                return out
        except Exception:                   # unreadable or partial: write it again
            pass
    info = probe_video(source)
    frames = list(iter_frames(source))
    order = list(range(len(frames))) + list(range(len(frames) - 2, 0, -1))
    with VideoWriter(out, info.fps) as w:
        for i in range(n):
            w.write(frames[order[i % len(order)]])
    return out


def descendants(pid: int) -> list[int]:
    """Process ``pid`` and every process below it (from /proc)."""
    kids: dict[int, list[int]] = {}
    for d in os.listdir("/proc"):
        if d.isdigit():
            try:
                ppid = int(Path(f"/proc/{d}/stat").read_text().rsplit(")", 1)[1].split()[1])
            except (OSError, IndexError, ValueError):
                continue
            kids.setdefault(ppid, []).append(int(d))
    out, todo = [], [pid]
    while todo:
        p = todo.pop()
        out.append(p)
        todo += kids.get(p, [])
    return out


def pss_kb(pid: int) -> int:
    """Process ``pid``'s proportional set size, kB (shared pages split among their users; 0: gone)."""
    try:
        for line in Path(f"/proc/{pid}/smaps_rollup").read_text().splitlines():
            if line.startswith("Pss:"):
                return int(line.split()[1])
    except OSError:
        pass
    return 0


def run_measured(cmd: list[str]) -> tuple[float, float, subprocess.CompletedProcess]:
    """Run ``cmd``; returns (seconds, peak GiB of the process tree's summed Pss, result)."""
    peak = [0]
    t0 = time.perf_counter()
    p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    done = threading.Event()

    def sample():
        while not done.is_set():
            peak[0] = max(peak[0], sum(pss_kb(q) for q in descendants(p.pid)))
            done.wait(0.2)
    th = threading.Thread(target=sample, daemon=True)
    th.start()
    out, err = p.communicate()
    dt = time.perf_counter() - t0
    done.set()
    th.join()
    return dt, peak[0] / 2 ** 20, subprocess.CompletedProcess(cmd, p.returncode, out, err)


def stage_seconds(stdout: str) -> dict:
    """Per-stage seconds from `mosculp run`'s last line ("stages run: track 3 s, fit 22 s, ...")."""
    m = re.search(r"stages run: (.*)", stdout)
    return {k: float(v) for k, v in re.findall(r"(\w+) ([\d.]+) s", m.group(1))} if m else {}


STAGES = ("track", "fit", "sculpt", "render")


def per_stage(clip: Path, wd: Path, outputs: str | None, stages=STAGES) -> dict:
    """Each stage of ``clip`` in its own `mosculp` process: {stage: seconds, stage_gib: peak GiB,
    seconds: total, peak_gib: the largest}; {} when a stage fails (its stderr is printed)."""
    row: dict = {}
    for st in stages:
        args = {"track": ["track", str(clip), "-o", str(wd), "--no-overlay"], "fit": ["fit", str(wd)],
                "sculpt": ["sculpt", str(wd)],
                "render": ["render", str(wd)] + (["--outputs", outputs] if outputs else [])}[st]
        dt, peak, r = run_measured([sys.executable, "-m", "mosculp.cli", *args, "-q"])
        if r.returncode:
            print(f"mosculp {st} failed ({r.returncode}): {r.stderr.strip()[-600:]}")
            return {}
        row[st], row[st + "_gib"] = dt, peak
        print(f"  {st}: {dt:.0f} s, peak {peak:.2f} GiB", flush=True)
    row["seconds"] = sum(row[k] for k in stages)
    row["peak_gib"] = max(row[k + "_gib"] for k in stages)
    return row


PRINT_CHECKS = ("watertight", "volume_mm3", "pieces", "shells", "thin_spots", "longest_side_mm", "triangles")


def video_difference(a: Path, b: Path) -> tuple[tuple[int, int], float]:
    """Two videos' frame counts and their decoded frames' mean absolute difference (/255)."""
    import itertools

    import numpy as np

    from mosculp.video import iter_frames
    n, total, both = [0, 0], 0.0, 0
    for x, y in itertools.zip_longest(iter_frames(a), iter_frames(b)):
        n[0] += x is not None
        n[1] += y is not None
        if x is not None and y is not None:
            total += float(np.abs(x.astype(np.int16) - y).mean())
            both += 1
    return (n[0], n[1]), total / max(both, 1)


def ray_rows(clip: Path, root: Path, n: int, outputs: str | None, workers: list[int]) -> None:
    """``mosculp run`` of ``clip`` in its process, then with ``--workers K`` for each K: wall
    seconds, peak, stages; the ratios; joints (body.npz) and print checks against the first."""
    import numpy as np
    runs = {}
    for label, extra in [("in-process", [])] + [(f"ray {k}", ["--workers", str(k)]) for k in workers]:
        wd = root / f"run_{n}_{label.replace(' ', '')}"
        shutil.rmtree(wd, ignore_errors=True)
        cmd = [sys.executable, "-m", "mosculp.cli", "run", str(clip), "-o", str(wd), "-q", *extra]
        if outputs:
            cmd += ["--outputs", outputs]
        dt, peak, r = run_measured(cmd)
        if r.returncode:
            print(f"{n} frames, {label}: mosculp run failed ({r.returncode}): {r.stderr.strip()[-600:]}")
            return
        with np.load(wd / "body.npz") as z:
            joints = z["keypoints3d"]
        checks = json.loads((wd / "sculpture" / "print.json").read_text())["print"]
        rj = json.loads((wd / "render" / "render.json").read_text())
        runs[label] = {"seconds": dt, "peak": peak, "stages": stage_seconds(r.stdout), "joints": joints,
                       "checks": checks, "video_s": rj["seconds"].get("video_s"), "wd": wd,
                       "ranges": rj.get("video", {}).get("ranges", 1)}
        st = "  ".join(f"{k} {v:.0f}" for k, v in runs[label]["stages"].items())
        vs = runs[label]["video_s"]
        video = f"; growing video {vs:.0f} s in {runs[label]['ranges']} range(s)" if vs else ""
        print(f"{n} frames, {label}: {dt:.0f} s, peak {peak:.2f} GiB; stages (s): {st}{video}", flush=True)
    ref = runs["in-process"]
    for label, r in runs.items():
        if label == "in-process":
            continue
        err = np.linalg.norm(r["joints"] - ref["joints"], axis=-1)
        same = all(r["checks"].get(k) == ref["checks"].get(k) for k in PRINT_CHECKS)
        print(f"  {label}: wall {ref['seconds'] / r['seconds']:.2f}x the in-process run's speed, fit "
              f"{ref['stages'].get('fit', float('nan')) / r['stages'].get('fit', float('nan')):.2f}x; joints against "
              f"in-process: {err.mean() * 1000:.3f} mm mean, {err.max() * 1000:.3f} mm max; print checks "
              f"{'the same' if same else 'DIFFER: ' + str({k: (ref['checks'].get(k), r['checks'].get(k)) for k in PRINT_CHECKS})}")
        if r.get("video_s") and ref.get("video_s"):
            nf, d = video_difference(ref["wd"] / "render" / "growing.mp4", r["wd"] / "render" / "growing.mp4")
            print(f"    growing video: {ref['video_s'] / r['video_s']:.2f}x ({ref['video_s']:.0f} -> "
                  f"{r['video_s']:.0f} s, {r['ranges']} ranges); frames {nf[0]} and {nf[1]}, decoded {d:.3f}/255 "
                  f"mean apart (the encoder's noise: the frames composited are equal, tests/test_render.py)")
    labels = [f"ray {k}" for k in workers]
    if len(labels) >= 2:
        a, b = runs[labels[0]], runs[labels[-1]]
        print(f"  {labels[0]} / {labels[-1]} wall: {a['seconds'] / b['seconds']:.2f}x "
              f"({a['seconds']:.0f} -> {b['seconds']:.0f} s); fit {a['stages'].get('fit', 0):.0f} -> "
              f"{b['stages'].get('fit', 0):.0f} s")


def main() -> int:
    ap = argparse.ArgumentParser(allow_abbrev=False)      # (--out is not --outputs)
    ap.add_argument("--frames", default="150,300,600,1200")
    ap.add_argument("--source", default=str(SOURCE))
    ap.add_argument("--workdir", default=None)
    ap.add_argument("--only", choices=("track",), default=None,
                    help="run only `mosculp track --no-overlay` (detection and HMM) instead of `mosculp run`")
    ap.add_argument("--per-stage", action="store_true",
                    help="run `mosculp track`, `fit`, `sculpt` and `render` one by one, each measured")
    ap.add_argument("--stages", default=",".join(STAGES),
                    help="with --per-stage: which (the work folder holds the earlier ones' artifacts)")
    ap.add_argument("--outputs", default=None, help="render outputs (default: all of `mosculp run`'s)")
    ap.add_argument("--ray-workers", default=None,
                    help="comma-separated local Ray worker counts: `mosculp run` in its process, then with each")
    a = ap.parse_args()
    src = Path(a.source)
    if not src.exists():
        print(f"{src} not found (the shared data folder is not here)")
        return 1
    root = Path(a.workdir) if a.workdir else Path(tempfile.mkdtemp(prefix="scaling_"))
    root.mkdir(parents=True, exist_ok=True)
    rows = []
    for n in [int(x) for x in a.frames.split(",")]:
        clip = ping_pong(src, n, root / f"clip_{n}.mp4")
        wd = root / f"run_{n}"
        if a.ray_workers:
            ray_rows(clip, root, n, a.outputs, [int(k) for k in a.ray_workers.split(",")])
            continue
        if a.per_stage:
            row = per_stage(clip, wd, a.outputs, a.stages.split(","))
            if row:
                rows.append({"frames": n, **row})
                print(f"{n} frames: {row['seconds']:.0f} s, peak {row['peak_gib']:.2f} GiB ({wd})", flush=True)
            continue
        cmd = ["run"] if a.only is None else ["track", "--no-overlay"]
        if a.outputs and a.only is None:
            cmd += ["--outputs", a.outputs]
        dt, peak, r = run_measured([sys.executable, "-m", "mosculp.cli", *cmd, str(clip), "-o", str(wd), "-q"])
        if r.returncode:
            print(f"{n} frames: mosculp run failed ({r.returncode}): {r.stderr.strip()[-600:]}")
            continue
        st = stage_seconds(r.stdout) if a.only is None else {"track": dt}
        rows.append({"frames": n, "seconds": dt, "peak_gib": peak, **st})
        print(f"{n} frames: {dt:.0f} s, peak {peak:.2f} GiB ({wd})", flush=True)
    if a.ray_workers:
        return 0
    if not rows:
        return 1
    f0, s0 = rows[0]["frames"], rows[0]["seconds"]
    print(f"\n{'frames':>6} {'seconds':>8} {'s/frame':>8} {'time ratio':>10} {'frames ratio':>12} "
          f"{'track':>7} {'fit':>7} {'sculpt':>7} {'render':>7} {'peak GiB':>9}")
    for r in rows:
        print(f"{r['frames']:6d} {r['seconds']:8.0f} {r['seconds'] / r['frames']:8.3f} {r['seconds'] / s0:10.2f} "
              f"{r['frames'] / f0:12.2f} " + " ".join(f"{r.get(k, float('nan')):7.0f}" for k in
                                                    ("track", "fit", "sculpt", "render")) + f" {r['peak_gib']:9.2f}")
    if a.per_stage:
        print(f"\n{'frames':>6} " + " ".join(f"{k + ' s':>9} {k + ' GiB':>11}" for k in STAGES))
        for r in rows:
            print(f"{r['frames']:6d} " + " ".join(f"{r.get(k, float('nan')):9.0f} {r.get(k + '_gib', float('nan')):11.2f}"
                                                    for k in STAGES))
        print("per stage: wall clock of its own `mosculp STAGE` process (s) and that process tree's peak summed Pss")
    else:
        print("seconds: wall clock of `mosculp run` (all stages, all outputs); stage columns: each stage's own "
              "timers (s); peak: the largest summed Pss of the run's processes")
    (root / "scaling.json").write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
