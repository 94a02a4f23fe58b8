"""How well the temporal stage recovers 2D joints: synthetic detections from real mocap.

For each mocap clip (``shared/data/mocap/joints/*.npz``), ``mosculp.testing.synthetic``
films the 33 BlazePose joints with a virtual 1280x720 camera at 30 fps and
builds BlazePose-like heatmaps with noise, dropped joints, spurious peaks
and injected left/right swaps. Each method turns those detections back into
keypoints; we score them against the mocap truth on the 13 joints that are
real mocap joints (``EVAL_JOINT_NAMES`` there).

Methods:

- ``argmax``: per-frame heatmap peak (sub-cell parabola), joints whose peak
  probability is under ``TemporalConfig.min_peak`` linearly interpolated
  from neighbouring frames (``refine`` with ``smoothing="none"``);
- ``argmax_raw``: the same peaks without the gap filling;
- ``one_euro``: Casiez et al. 2012 One Euro filter on ``argmax``;
- ``savgol``: Savitzky-Golay (window 9, order 2) on ``argmax``;
- ``seed_fwd``: the seed's HMM, ``TemporalConfig.seed()`` (forward marginal,
  one Gaussian of 3 px, no swap fix);
- ``fwd_bwd``: the same model with forward-backward marginals;
- ``ours``: ``TemporalConfig()`` (the defaults: forward-backward, transition
  from the clip's own motion, swap fix).

Metrics, per clip and pooled over clips: mean and 95th-percentile error
(px); mean error where the joint moves faster than ``FAST_PX`` px/frame;
share of joint-frames more than ``LOST_PX`` px off; left/right swaps left
(arm and leg pairs whose truth is at least ``--min-sep`` px apart: the
estimate is nearer the mirrored truth), among injected swaps and in all
frames; jitter (mean norm of the second difference, px/frame^2); lag (the
time shift of the truth, in frames, that best fits the estimate; > 0: the
estimate trails); seconds (the filters' include their per-frame argmax).

Run: ``python3 benchmarks/track_accuracy.py [--clips walk run] [--frames N] [--seed S]``.
"""
from __future__ import annotations

import argparse
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
from scipy.signal import savgol_filter

from mosculp.keypoints.skeleton import JOINT_NAMES
from mosculp.keypoints.temporal import TemporalConfig, heatmap_peaks, refine
from mosculp.testing.data import SHARED_DATA
from mosculp.testing.synthetic import (EVAL_JOINT_NAMES, EVAL_JOINTS, EVAL_PAIRS, mocap_clip, swapped_pairs,
                                       synth_detections)

DEFAULT_MOCAP = SHARED_DATA / "mocap" / "joints"
FAST_PX = 15.0  # px/frame: "fast" joint motion at 30 fps (450 px/s)
LOST_PX = 30.0  # px: an estimate this far off is on the wrong thing
# One Euro settings, tuned once on the walk clip (seed 0) with ``--tune-one-euro walk``: the error is
# flat (7.45 +- 0.05 px) for min_cutoff 1-8 Hz with beta 0.1-0.3 /px; beta 0.01 lags (11.2 px).
ONE_EURO = {"min_cutoff": 1.0, "beta": 0.3, "d_cutoff": 1.0}
SAVGOL = {"window": 9, "order": 2}


# ----------------------------------------------------------------------------- baselines


def one_euro(x: np.ndarray, fps: float, min_cutoff: float = 1.0, beta: float = 0.01,
             d_cutoff: float = 1.0) -> np.ndarray:
    """One Euro filter (Casiez, Roussel, Vogel 2012) over time of points ``x (T, N, 2)`` px.

    Cutoffs in Hz; ``beta`` in 1/px (cutoff grows by ``beta`` Hz per px/s of
    the point's filtered speed, shared by its two coordinates). NaN frames
    pass through and leave the filter state unchanged.
    """
    te = 1.0 / fps

    def alpha(cutoff):
        tau = 1.0 / (2 * np.pi * cutoff)
        return 1.0 / (1.0 + tau / te)

    out = np.full_like(x, np.nan, dtype=np.float64)
    x_hat = x[0].astype(np.float64)
    dx_hat = np.zeros_like(x_hat)
    out[0] = x_hat
    a_d = alpha(d_cutoff)
    for t in range(1, len(x)):
        ok = np.isfinite(x[t]).all(-1, keepdims=True) & np.isfinite(x_hat).all(-1, keepdims=True)
        dx = (x[t] - x_hat) / te
        dx_new = a_d * dx + (1 - a_d) * dx_hat
        cutoff = min_cutoff + beta * np.linalg.norm(dx_new, axis=-1, keepdims=True)
        a = alpha(cutoff)
        x_new = a * x[t] + (1 - a) * x_hat
        dx_hat = np.where(ok, dx_new, dx_hat)
        x_hat = np.where(ok, x_new, np.where(np.isfinite(x[t]), x[t], x_hat))
        out[t] = np.where(ok, x_hat, x[t])
    return out


def savgol(x: np.ndarray, window: int = 9, order: int = 2) -> np.ndarray:
    """Savitzky-Golay smoothing over time of ``x (T, N, 2)`` (window shrunk to an odd size <= T)."""
    w = min(window, len(x) if len(x) % 2 else len(x) - 1)
    if w <= order:
        return x.astype(np.float64)
    return savgol_filter(x.astype(np.float64), w, order, axis=0, mode="interp")


def argmax_track(det) -> np.ndarray:
    """Per-frame peaks with gaps (low-confidence joints) filled: ``(T, 33, 2)`` px."""
    return refine(det, TemporalConfig(smoothing="none", fix_swaps=False)).keypoints.astype(np.float64)


METHODS = {
    "argmax_raw": lambda det: heatmap_peaks(det)[0],
    "argmax": argmax_track,
    "one_euro": lambda det: one_euro(argmax_track(det), det.fps, **ONE_EURO),
    "savgol": lambda det: savgol(argmax_track(det), **SAVGOL),
    "seed_fwd": lambda det: refine(det, TemporalConfig.seed()).keypoints,
    # The seed's model (one Gaussian, 3 px, no swap fix) with smoothed instead of forward marginals.
    "fwd_bwd": lambda det: refine(det, replace(TemporalConfig.seed(), smoothing="forward_backward")).keypoints,
    "ours": lambda det: refine(det, TemporalConfig()).keypoints,
}


# ----------------------------------------------------------------------------- metrics


def joint_errors(est: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """``(T, K)`` px distance on the scored joints (NaN where the estimate is)."""
    j = list(EVAL_JOINTS)
    return np.linalg.norm(np.asarray(est, np.float64)[:, j] - truth[:, j], axis=-1)


def separable_pairs(truth: np.ndarray, min_sep: float) -> np.ndarray:
    """``(T, P) bool``: the pair's true left and right joints are at least ``min_sep`` px apart."""
    li, ri = [p[0] for p in EVAL_PAIRS], [p[1] for p in EVAL_PAIRS]
    return np.linalg.norm(truth[:, li] - truth[:, ri], axis=-1) >= min_sep


def jitter(x: np.ndarray) -> float:
    """Mean norm of the second difference over time of scored joints, px/frame^2."""
    x = np.asarray(x, np.float64)[:, list(EVAL_JOINTS)]
    if len(x) < 3:
        return float("nan")
    return float(np.nanmean(np.linalg.norm(x[2:] - 2 * x[1:-1] + x[:-2], axis=-1)))


def lag_frames(est: np.ndarray, truth: np.ndarray, max_lag: float = 3.0, step: float = 0.25) -> float:
    """The shift ``s`` (frames) minimising the mean error of ``est(t)`` against ``truth(t - s)``."""
    j = list(EVAL_JOINTS)
    t_n = len(truth)
    if t_n < 4 * max_lag:
        return float("nan")
    ts = np.arange(t_n, dtype=float)
    keep = slice(int(np.ceil(max_lag)), t_n - int(np.ceil(max_lag)))
    flat = truth[:, j].reshape(t_n, -1)
    best, best_s = np.inf, 0.0
    for s in np.arange(-max_lag, max_lag + 1e-9, step):
        shifted = np.stack([np.interp(ts - s, ts, flat[:, k]) for k in range(flat.shape[1])], 1)
        e = np.nanmean(np.linalg.norm(est[keep][:, j] - shifted[keep].reshape(-1, len(j), 2), axis=-1))
        if e < best:
            best, best_s = e, s
    return float(best_s)


def true_speed(truth: np.ndarray) -> np.ndarray:
    """``(T, K)`` px/frame central-difference speed of the scored joints."""
    x = truth[:, list(EVAL_JOINTS)]
    return np.linalg.norm(np.gradient(x, axis=0), axis=-1)


def score(est: np.ndarray, truth: np.ndarray, injected: np.ndarray, min_sep: float) -> dict:
    """All per-clip figures of one method; raw sums kept so clips can be pooled."""
    est = np.asarray(est, np.float64)
    err = joint_errors(est, truth)
    fast = true_speed(truth) > FAST_PX
    sep = separable_pairs(truth, min_sep)
    sw = swapped_pairs(est, truth) & sep
    return {
        "err": err[np.isfinite(err)], "err_fast": err[fast & np.isfinite(err)],
        "nan": int((~np.isfinite(err)).sum()),
        "swaps_injected": int((sw & injected & sep).sum()), "injected": int((injected & sep).sum()),
        "swaps_total": int(sw.sum()), "pairs": int(sep.sum()),
        "jitter": jitter(est), "frames": len(est), "lag": lag_frames(est, truth),
    }


def summary(rows: list[dict]) -> dict:
    """Pool per-clip scores (errors concatenated, counts summed, jitter/lag frame-weighted)."""
    err = np.concatenate([r["err"] for r in rows])
    fast = np.concatenate([r["err_fast"] for r in rows])
    w = np.array([r["frames"] for r in rows], float)
    avg = lambda k: float(np.nansum([r[k] * wi for r, wi in zip(rows, w)]) / w.sum())  # noqa: E731
    return {
        "mean": float(err.mean()), "p95": float(np.percentile(err, 95)),
        "fast": float(fast.mean()) if fast.size else float("nan"), "n_fast": int(fast.size),
        "lost": float((err > LOST_PX).mean() * 100),
        "swaps_injected": sum(r["swaps_injected"] for r in rows), "injected": sum(r["injected"] for r in rows),
        "swaps_total": sum(r["swaps_total"] for r in rows), "pairs": sum(r["pairs"] for r in rows),
        "jitter": avg("jitter"), "lag": avg("lag"), "sec": sum(r["sec"] for r in rows),
        "nan": sum(r["nan"] for r in rows),
    }


# ----------------------------------------------------------------------------- running


def clip_paths(folder: Path, names: list[str]) -> list[Path]:
    """Mocap files matching each name (a substring of the file stem; ``all``: every file)."""
    files = sorted(folder.glob("*.npz"))
    if names == ["all"]:
        return files
    out = []
    for n in names:
        hits = [f for f in files if n in f.stem]
        if not hits:
            raise SystemExit(f"no mocap file in {folder} matches {n!r}; there are: {[f.stem for f in files]}")
        out.extend(h for h in hits if h not in out)
    return out


def injected_pairs(channel: np.ndarray) -> np.ndarray:
    """``(T, P) bool``: the pair's heatmap channels were swapped by the synthesiser."""
    return np.stack([channel[:, l] != l for l, _ in EVAL_PAIRS], 1)


def short_name(path: Path) -> str:
    return path.stem.removesuffix("_joints")


def make_clip(path: Path, seed: int, frames: int | None, azimuth_deg: float = 45.0):
    """Ground truth ``(T, 33, 2)`` px and synthetic detections of one mocap file."""
    truth = mocap_clip(path, azimuth_deg=azimuth_deg)
    if frames:
        truth = truth[:frames]
    rng = np.random.default_rng([seed, sum(path.stem.encode())])  # per-clip stream, fixed by the seed
    det, info = synth_detections(truth, image_size=(1280, 720), fps=30.0, rng=rng)
    return truth, det, info


def fmt_row(name: str, s: dict) -> str:
    inj = f"{s['swaps_injected']}/{s['injected']}"
    pct = 100.0 * s["swaps_injected"] / max(s["injected"], 1)
    return (f"  {name:<11}{s['mean']:7.2f}{s['p95']:7.2f}{s['fast']:7.2f}{s['lost']:7.2f}"
            f"{inj:>10}{pct:6.1f}%{s['swaps_total']:7d}{s['jitter']:8.2f}{s['lag']:6.2f}{s['sec']:7.1f}")


HEADER = (f"  {'method':<11}{'mean':>7}{'p95':>7}{'fast':>7}{'>30px%':>7}"
          f"{'sw_inj':>10}{'%':>7}{'sw_all':>7}{'jitter':>8}{'lag':>6}{'sec':>7}")


def tune_one_euro(path: Path, seed: int, frames: int | None, azimuth_deg: float) -> None:
    """Grid-search One Euro's min_cutoff and beta on one clip and print the mean errors."""
    truth, det, _ = make_clip(path, seed, frames, azimuth_deg)
    base = argmax_track(det)
    print(f"One Euro mean error (px) on {short_name(path)}, d_cutoff 1.0; rows min_cutoff Hz, columns beta 1/px")
    betas = (0.0, 0.003, 0.01, 0.03, 0.1, 0.3, 1.0)
    print("        " + "".join(f"{b:>8}" for b in betas))
    best = (np.inf, None)
    for mc in (0.5, 1.0, 2.0, 4.0, 8.0, 16.0):
        errs = [float(np.nanmean(joint_errors(one_euro(base, det.fps, mc, b, 1.0), truth))) for b in betas]
        print(f"  {mc:5.1f} " + "".join(f"{e:8.2f}" for e in errs))
        k = int(np.argmin(errs))
        if errs[k] < best[0]:
            best = (errs[k], (mc, betas[k]))
    print(f"best: min_cutoff {best[1][0]} Hz, beta {best[1][1]} -> {best[0]:.2f} px")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--clips", nargs="+", default=["all"],
                    help="substrings of mocap file names, or 'all' (default); e.g. walk run dance hop")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--frames", type=int, default=None, help="truncate each clip to N frames (30 fps)")
    ap.add_argument("--mocap", type=Path, default=DEFAULT_MOCAP, help="folder of joints/*.npz")
    ap.add_argument("--min-sep", type=float, default=20.0,
                    help="px: only left/right pairs at least this far apart count for swaps")
    ap.add_argument("--azimuth", type=float, default=45.0,
                    help="camera direction, degrees from the person's mean facing (0 front, 90 side)")
    ap.add_argument("--methods", nargs="+", default=list(METHODS), choices=list(METHODS))
    ap.add_argument("--tune-one-euro", metavar="CLIP", help="grid-search One Euro on one clip and exit")
    args = ap.parse_args(argv)

    if not args.mocap.is_dir():
        print(f"no mocap folder at {args.mocap} (shared/data is not here): nothing to measure")
        return 0
    if args.tune_one_euro:
        tune_one_euro(clip_paths(args.mocap, [args.tune_one_euro])[0], args.seed, args.frames, args.azimuth)
        return 0
    paths = clip_paths(args.mocap, args.clips)

    print(f"Synthetic BlazePose detections from mocap, 1280x720 at 30 fps, camera {args.azimuth:g} deg "
          f"from the person's facing, seed {args.seed}.")
    print(f"Scored joints ({len(EVAL_JOINTS)}): {', '.join(EVAL_JOINT_NAMES)}.")
    print(f"Swaps counted on pairs {', '.join(JOINT_NAMES[l][5:] for l, _ in EVAL_PAIRS)} "
          f"when the true joints are >= {args.min_sep:g} px apart.")
    print(f"One Euro {ONE_EURO} (tuned once on walk); Savitzky-Golay {SAVGOL}.")
    print("Columns: mean / p95 error px; fast: mean error where the joint moves > "
          f"{FAST_PX:g} px/frame; >30px%: share of joint-frames > {LOST_PX:g} px off; sw_inj: injected swaps "
          "left / injected; sw_all: swapped pair-frames in all frames; jitter px/frame^2; lag frames "
          "(> 0: trails the truth); sec.")
    per_method: dict[str, list[dict]] = {m: [] for m in args.methods}
    t_start = time.perf_counter()
    for path in paths:
        truth, det, info = make_clip(path, args.seed, args.frames, args.azimuth)
        injected = injected_pairs(info["channel"])
        gt_jit = jitter(truth)
        speed = true_speed(truth)
        print(f"\n{short_name(path)}: {len(truth)} frames, {len(info['events'])} swap events "
              f"({int(info['swapped'].any(1).sum())} frames), truth jitter {gt_jit:.2f} px/frame^2, "
              f"speed median {np.median(speed):.1f} / p95 {np.percentile(speed, 95):.1f} px/frame")
        print(HEADER)
        for m in args.methods:
            t0 = time.perf_counter()
            est = METHODS[m](det)
            sec = time.perf_counter() - t0
            s = score(est, truth, injected, args.min_sep)
            s["sec"] = sec
            per_method[m].append(s)
            print(fmt_row(m, summary([s])))

    total = {m: summary(rows) for m, rows in per_method.items()}
    frames = sum(r["frames"] for r in next(iter(per_method.values())))
    print(f"\nAll {len(paths)} clips, {frames} frames (pooled; jitter and lag frame-weighted):")
    print(HEADER)
    for m, s in total.items():
        print(fmt_row(m, s))
    print(f"(wall time {time.perf_counter() - t_start:.0f} s)")

    if "ours" in total:
        o = total["ours"]
        pct = 100.0 * o["swaps_injected"] / max(o["injected"], 1)
        print(f"\nours leaves {o['swaps_injected']} of {o['injected']} injected swaps ({pct:.1f}%) "
              f"-> target < 5%: {'PASS' if pct < 5 else 'FAIL'}")
        if "argmax" in total and "one_euro" in total:
            a, e = total["argmax"]["mean"], total["one_euro"]["mean"]
            ok = o["mean"] < a and o["mean"] < e
            print(f"ours mean error {o['mean']:.2f} px vs argmax {a:.2f} px, One Euro {e:.2f} px "
                  f"-> {'PASS' if ok else 'FAIL'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
