"""The whole run as a user waits for it (issue 23): ``mosculp run`` with the old code (a git
worktree of an earlier main, ``--base``) and this tree's, one after the other on the same clip,
each in a child process from an empty work folder. Per run: the time from the start to each
result (``still.png`` first: its file's last write less the start), the seconds per stage (the
command's own "stages run" line), the sculpture's phases (``sculpture.json``, and ``print.json``
where the print files are a stage of their own), the child's peak memory (its ru_maxrss, from
wait4: the largest of its processes), the peak of all its processes' memory together (sampled:
the print runs in a process beside the render) and CPU seconds. Then the ratios, old / new, and the same-result checks: the two stills'
mean absolute difference (0-255) and the print mesh's checks side by side. The two sides' stills
also differ by whatever else changed between the two mains (the fit, what the still shows), so
the still's path alone is measured on the new side's own track and fit: that folder copied, sculpted
by the old code and by this tree with the voxel terraces left in (``--smooth-rounds 0``, as the old
path leaves them), each still drawn by this tree's renderer (as ``sculpture_speed.py --still``
does), and compared; then the old path's still against the new side's, smoothing and all
(``--no-same-fit`` skips these).

Clips: ``taiji`` (the first 240 frames of ../shared/data/clips/taiji.mp4, 10 s of 720p) and
``cartwheel`` (Anny doing a cartwheel, rendered here: the body travels about 2.3 m and turns
upside down, the sweep that costs the sculpture stage most; ``--cartwheel-frames``).

Before the timing, each side builds its Anny cache once (an old main read ``~/.cache/anny``),
so neither pays it inside the run.

    git worktree add /tmp/rs_base ecfde69 && cp -r src/mosculp/keypoints/models /tmp/rs_base/src/mosculp/keypoints/
    python benchmarks/run_speed.py --base /tmp/rs_base [--clips taiji,cartwheel] [--out DIR]

On a shared machine read the CPU seconds beside the wall ones.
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
import time
from pathlib import Path

import numpy as np

from mosculp.testing.data import SHARED_DATA
from scaling import descendants, pss_kb

RESULTS = (("still", "render/still.png"), ("video", "render/growing.mp4"), ("scene", "render/scene.png"),
           ("turntable", "render/turntable.mp4"), ("view files", "sculpture/sculpture.glb"),
           ("print files", "sculpture/sculpture.3mf"))
CHECKS = ("watertight", "volume_mm3", "pieces", "shells", "thin_spots", "longest_side_mm", "triangles")


def env_for(src: Path | None) -> dict:
    env = dict(os.environ)
    if src is not None:
        env["PYTHONPATH"] = f"{src}{os.pathsep}{env['PYTHONPATH']}" if env.get("PYTHONPATH") else str(src)
    return env


#: what :func:`warm` runs: the body model, a small sculpture of a 5-frame body and a plate median,
#: so numba's kernels (skinning, sweep steps, union, volume, the plate's median) are compiled and
#: cached next to the code at ``src`` before the timing (a fresh worktree otherwise compiles them
#: inside its timed run: about 10 s before the still in runs 11-13 of docs/experiments.md)
WARM = """
import tempfile
import numpy as np
from mosculp.body.model import Body
body = Body('cpu')
try:                                    # (an older tree may lack a name here: it warms what it has)
    from mosculp.render.composite import masked_median
    masked_median(np.zeros((3, 4, 4, 3), np.uint8), np.ones((3, 4, 4), bool))
except Exception as e:
    print('warm: ' + type(e).__name__ + ': ' + str(e))
try:
    from mosculp.config import SculptConfig
    from mosculp.stages import sculpt
    from mosculp.testing.bodies import carried_fit
    from mosculp.workdir import WorkDir
    with tempfile.TemporaryDirectory() as d:
        wd = WorkDir(d).make()
        carried_fit(T=5, metres=0.3).save(wd.body)
        sculpt.run(wd, SculptConfig(parts='hand.R', formats=('stl',), collection=0), None, body)
except Exception as e:
    print('warm: ' + type(e).__name__ + ': ' + str(e))
"""


def warm(src: Path | None) -> None:
    """Build the Anny cache the code at ``src`` reads and numba's caches (:data:`WARM`), outside the timing."""
    subprocess.run([sys.executable, "-c", WARM], env=env_for(src), check=True, capture_output=True)


def timed(cmd: list[str], src: Path | None, timeout: float) -> dict:
    """Run ``cmd`` -> rc, wall s, CPU s (with its children's), peak GiB (the largest ru_maxrss of
    the process and its children), the peak of the whole process tree's memory summed (PSS)
    (sampled every 0.2 s: the print runs in a second process beside the render), start time, output."""
    log = tempfile.TemporaryFile()
    t0 = time.time()
    p = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, env=env_for(src))
    deadline = t0 + timeout
    tree = 0
    while True:
        pid, status, ru = os.wait4(p.pid, os.WNOHANG)
        if pid:
            break
        tree = max(tree, sum(pss_kb(q) for q in descendants(p.pid)))
        if time.time() > deadline:
            p.kill()
            pid, status, ru = os.wait4(p.pid, 0)
            break
        time.sleep(0.2)
    wall = time.time() - t0
    log.seek(0)
    out = log.read().decode(errors="replace")
    return {"rc": os.waitstatus_to_exitcode(status), "wall": wall, "cpu": ru.ru_utime + ru.ru_stime,
            "peak": ru.ru_maxrss / 1024 ** 2, "tree_peak": tree / 1024 ** 2, "t0": t0, "out": out}


def stages_of(out: str) -> dict[str, float]:
    """The command's "stages run: track 16 s, fit 30 s, ..." line -> {stage: s}."""
    m = re.findall(r"stages run: (.*)", out)
    return {k: float(v) for k, v in re.findall(r"(\w+) (\d+) s", m[-1])} if m else {}


def sculpt_phases(wd: Path) -> dict[str, float]:
    """The sculpture's phases (s) from ``sculpture.json`` and, when there, ``print.json``."""
    out = {}
    for name in ("sculpture.json", "print.json"):
        p = wd / "sculpture" / name
        if p.exists():
            out.update(json.loads(p.read_text()).get("seconds", {}))
    return out


def print_checks(wd: Path) -> dict:
    for name in ("print.json", "sculpture.json"):          # the new print stage's, or the old sculpt stage's
        p = wd / "sculpture" / name
        st = json.loads(p.read_text()) if p.exists() else {}
        if "print" in st:
            return st["print"]
    return {}


def one_run(label: str, src: Path | None, clip: Path, end: int | None, wd: Path, timeout: float) -> dict:
    shutil.rmtree(wd, ignore_errors=True)
    cmd = [sys.executable, "-m", "mosculp.cli", "run", str(clip), "-o", str(wd), "-q"]
    if end is not None:
        cmd += ["--end", str(end)]
    r = timed(cmd, src, timeout)
    if r["rc"] != 0:
        print(f"  {label}: FAILED (rc {r['rc']}): {r['out'].strip().splitlines()[-1:]}")
        return r
    r["at"] = {name: (wd / f).stat().st_mtime - r["t0"] for name, f in RESULTS if (wd / f).exists()}
    r["stages"] = stages_of(r["out"])
    r["phases"] = sculpt_phases(wd)
    r["checks"] = print_checks(wd)
    r["wd"] = wd
    at = "  ".join(f"{k} {v:.0f}" for k, v in r["at"].items())
    st = "  ".join(f"{k} {v:.0f}" for k, v in r["stages"].items())
    ph = "  ".join(f"{k[:-2]} {v:.1f}" for k, v in r["phases"].items())
    print(f"  {label}: {r['wall']:.0f} s wall, {r['cpu']:.0f} CPU s, peak {r['peak']:.2f} GiB "
          f"(all its processes together {r['tree_peak']:.2f} GiB)\n"
          f"    ready after (s): {at}\n    stages (s): {st}\n    sculpture phases (s): {ph}")
    return r


def compare(old: dict, new: dict) -> None:
    import cv2
    if old.get("rc") != 0 or new.get("rc") != 0:
        return
    to_still = old["at"]["still"] / new["at"]["still"]
    every = max(old["at"].values()) / max(new["at"].values())
    so = old["stages"].get("sculpt", np.nan)
    sn = new["stages"].get("sculpt", np.nan)
    po, pn = (r["at"].get("print files", np.nan) for r in (old, new))
    print(f"  ratios old/new: time to still.png {to_still:.2f}x ({old['at']['still']:.0f} -> "
          f"{new['at']['still']:.0f} s); every output {every:.2f}x ({max(old['at'].values()):.0f} -> "
          f"{max(new['at'].values()):.0f} s); sculpt stage {so / sn:.2f}x ({so:.0f} -> {sn:.0f} s); print files "
          f"ready {po / pn:.2f}x ({po:.0f} -> {pn:.0f} s); whole run {old['wall'] / new['wall']:.2f}x wall, "
          f"{old['cpu'] / new['cpu']:.2f}x CPU; peak {old['peak']:.2f} -> {new['peak']:.2f} GiB, all processes "
          f"together {old['tree_peak']:.2f} -> {new['tree_peak']:.2f} GiB")
    a = cv2.imread(str(old["wd"] / "render" / "still.png")).astype(np.float64)
    b = cv2.imread(str(new["wd"] / "render" / "still.png")).astype(np.float64)
    same = a.shape == b.shape
    print(f"  still.png: mean |old - new| {np.abs(a - b).mean():.3f} / 255" if same else
          f"  still.png: sizes differ {a.shape} {b.shape}")
    for k in CHECKS:
        print(f"    print {k}: {old['checks'].get(k)} | {new['checks'].get(k)}")


def same_fit_still(base_src: Path, new: dict, timeout: float) -> None:
    """The still's path alone: the new side's work folder without its sculpture and render, sculpted
    by the old code at ``base_src``, and again by this tree with the terraces left in
    (``--smooth-rounds 0``: the surface as the old path made it), each still drawn by this tree's
    renderer -> the mean absolute differences (0-255) from each other (the speed path alone: the
    same track, fit and compositing) and of the old path's from the new side's still (the path and
    the smoothing, a change of what is shown)."""
    import cv2
    if new.get("rc") != 0:
        return
    stills = {}
    for label, sculpt_args, src in (("old", [], base_src), ("terraced", ["--smooth-rounds", "0"], None)):
        copy = new["wd"].with_name(f"{new['wd'].name}_{label}_sculpt")
        shutil.rmtree(copy, ignore_errors=True)
        shutil.copytree(new["wd"], copy, ignore=shutil.ignore_patterns("sculpture", "render"))
        for step, args, code in (("sculpt", ["sculpt", *sculpt_args], src), ("still", ["render", "--outputs", "still"], None)):
            r = timed([sys.executable, "-m", "mosculp.cli", *args, str(copy), "-q"], code, timeout)
            if r["rc"] != 0:
                print(f"  same fit: the {label} {step} FAILED (rc {r['rc']}): {r['out'].strip().splitlines()[-1:]}")
                return
        stills[label] = cv2.imread(str(copy / "render" / "still.png")).astype(np.float64)
    stills["new"] = cv2.imread(str(new["wd"] / "render" / "still.png")).astype(np.float64)
    for a, b, what in (("old", "terraced", "the speed path alone (both with the terraces)"),
                       ("old", "new", "the path and the terraces' smoothing")):
        if stills[a].shape != stills[b].shape:
            print(f"  same fit, {what}: the stills' sizes differ {stills[a].shape} {stills[b].shape}")
            continue
        d = np.abs(stills[a] - stills[b])
        print(f"  same fit, {what}: still.png mean |{a} - {b}| {d.mean():.3f} / 255, pixels differing by > 8: "
              f"{(d.max(-1) > 8).mean() * 100:.2f} %")


def cartwheel_clip(out: Path, frames: int) -> Path:
    path = out / f"cartwheel_{frames}.mp4"
    if not path.exists():
        from mosculp.body.model import Body
        from mosculp.testing.acrobatics import make_cartwheel_clip
        make_cartwheel_clip(path, Body("cpu"), frames=frames)
    return path


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--base", type=Path, required=True, help="a git worktree of the old main")
    ap.add_argument("--clips", default="taiji,cartwheel")
    ap.add_argument("--cartwheel-frames", type=int, default=72)
    ap.add_argument("--out", type=Path, default=Path(tempfile.gettempdir()) / "run_speed")
    ap.add_argument("--timeout", type=float, default=2400)
    ap.add_argument("--no-same-fit", action="store_true", help="skip the still's path on the new side's fit")
    a = ap.parse_args()
    a.out.mkdir(parents=True, exist_ok=True)
    base_src = a.base / "src"
    for src in (base_src, None):
        warm(src)
    for clip in a.clips.split(","):
        if clip == "taiji":
            path, end = SHARED_DATA / "clips" / "taiji.mp4", 240
            if not path.exists():
                print(f"taiji: skipped ({path} not found)")
                continue
        elif clip == "cartwheel":
            path, end = cartwheel_clip(a.out, a.cartwheel_frames), None
        else:
            raise SystemExit(f"unknown clip {clip!r}: taiji or cartwheel")
        print(f"{clip}: {path.name}" + (f", frames 0-{end - 1}" if end else ""))
        old = one_run("old", base_src, path, end, a.out / f"{clip}_old", a.timeout)
        new = one_run("new", None, path, end, a.out / f"{clip}_new", a.timeout)
        compare(old, new)
        if not a.no_same_fit:
            same_fit_still(base_src, new, a.timeout)


if __name__ == "__main__":
    main()
