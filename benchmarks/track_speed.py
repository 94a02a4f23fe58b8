"""Speed of the tracking stage on a 10 s 1280x720 clip, phase by phase.

    python benchmarks/track_speed.py [--clip ../shared/data/clips/taiji.mp4] [--seconds 10]

Prints frames per second of decode, detection (BlazePose + ROI tracking),
the HMM (ours: forward-backward with the burst component and swap repair; the
seed's forward HMM) and the overlay; the HMM against a plain reference (the
same forward recursion over the whole image grid with scipy's Gaussian
filter, no pruning) timed on the same frames; and `mosculp.track` end to end.
"""
from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from mosculp.testing.data import SHARED_DATA

DEFAULT = SHARED_DATA / "clips" / "taiji.mp4"


def reference_forward(det, j: int, stride: float, sigma: float, frames: range) -> np.ndarray:
    """The plain implementation: full-grid emission and Gaussian filter every frame. ``(len(frames), 2)`` px."""
    import cv2
    from scipy.ndimage import gaussian_filter

    w, h = det.image_size
    cols, rows = int(np.ceil(w / stride)), int(np.ceil(h / stride))
    xs = stride / 2 + np.arange(cols) * stride
    ys = stride / 2 + np.arange(rows) * stride
    a = det.heatmap_to_image()
    out, alpha = [], None
    for t in frames:
        inv = cv2.invertAffineTransform(a[t])
        u = inv[0, 0] * xs[None] + inv[0, 1] * ys[:, None] + inv[0, 2] - 0.5
        v = inv[1, 0] * xs[None] + inv[1, 1] * ys[:, None] + inv[1, 2] - 0.5
        p = (1 / (1 + np.exp(-det.heatmaps[t, :, :, j].astype(np.float32))))
        e = cv2.remap(p, u.astype(np.float32), v.astype(np.float32), cv2.INTER_LINEAR,
                      borderMode=cv2.BORDER_CONSTANT, borderValue=1e-9).astype(np.float64)
        e = np.maximum(e, 1e-9)
        alpha = e if alpha is None else e * gaussian_filter(alpha, sigma / stride, mode="constant", truncate=4.0)
        alpha /= alpha.sum()
        r, c = np.unravel_index(alpha.argmax(), alpha.shape)
        out.append((xs[c], ys[r]))
    return np.array(out)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--clip", type=Path, default=DEFAULT)
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--reference-frames", type=int, default=40, help="frames the plain reference is timed on")
    args = ap.parse_args()
    if not args.clip.exists():
        raise SystemExit(f"{args.clip} is not here (real footage from ../shared/data)")

    from mosculp.keypoints.blazepose import BlazePose
    from mosculp.keypoints.temporal import TemporalConfig, refine
    from mosculp.keypoints.tracker import detect_clip
    from mosculp.pipeline import track
    from mosculp.stages.track import write_overlay
    from mosculp.video import iter_frames, probe_video

    info = probe_video(args.clip)
    n = min(info.num_frames, int(round(args.seconds * info.fps)))
    print(f"clip {args.clip.name}: {info.width}x{info.height}, {info.fps:.2f} fps, first {n} frames "
          f"({n / info.fps:.1f} s)")

    t0 = time.perf_counter()
    frames = list(iter_frames(args.clip, 0, n))
    t_decode = time.perf_counter() - t0

    model = BlazePose()
    t0 = time.perf_counter()
    det = detect_clip(frames, (info.width, info.height), info.fps, model=model)
    t_detect = time.perf_counter() - t0
    del frames

    t0 = time.perf_counter()
    ours = refine(det, TemporalConfig())
    t_ours = time.perf_counter() - t0
    t0 = time.perf_counter()
    seed = refine(det, TemporalConfig.seed())
    t_seed = time.perf_counter() - t0

    # The plain reference on the first frames of every joint, same grid and sigma as the seed run.
    m = min(args.reference_frames, n)
    stride = seed.config["stride_px"]
    t0 = time.perf_counter()
    ref = np.stack([reference_forward(det, j, stride, 3.0, range(m)) for j in range(33)], 1)
    t_ref = (time.perf_counter() - t0) * n / m
    seed_first = refine(type(det)(det.landmarks[:m], det.heatmaps[:m], det.crop_to_image[:m], det.mask[:m],
                                  det.present[:m], det.score[:m], det.image_size, det.fps), TemporalConfig.seed())
    agree = np.linalg.norm(seed_first.keypoints - ref, axis=-1)
    agree_cells = float(np.nanmax(agree) / stride)

    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        write_overlay(args.clip, ours, Path(tmp) / "overlay.mp4")
        t_overlay = time.perf_counter() - t0
        t0 = time.perf_counter()
        from mosculp.config import TrackConfig

        track(args.clip, tmp + "/w", TrackConfig(end=n), progress=False)
        t_whole = time.perf_counter() - t0

    mb = sum(getattr(det, k).nbytes for k in ("landmarks", "heatmaps", "crop_to_image", "mask")) / 2 ** 20
    fps = lambda s: n / s  # noqa: E731
    print(f"{'phase':<44} {'seconds':>8} {'frames/s':>9}")
    for name, s in [("decode (PyAV, RGB)", t_decode), ("detect (BlazePose + ROI tracking)", t_detect),
                    ("HMM ours (fwd-bwd, bursts, swap repair)", t_ours), ("HMM seed (forward, sigma 3 px)", t_seed),
                    (f"HMM plain reference (full grid; {m} frames, scaled)", t_ref), ("overlay (draw + encode)", t_overlay),
                    ("mosculp.track end to end (incl. overlay)", t_whole)]:
        print(f"{name:<44} {s:>8.2f} {fps(s):>9.1f}")
    print(f"detections in memory: {mb:.0f} MB for {n} frames ({mb / n:.2f} MB/frame)")
    print(f"seed HMM vs plain reference: {t_ref / t_seed:.1f}x faster; largest keypoint difference "
          f"{agree_cells:.2f} grid cells ({stride:.2f} px stride) over {m} frames x 33 joints")
    print(f"HMM (ours) / detection time: {t_ours / t_detect:.2f} -> {'PASS' if t_ours < t_detect else 'FAIL'} (< 1)")
    stage = t_decode + t_detect + t_ours
    print(f"whole stage decode+detect+HMM: {fps(stage):.1f} frames/s; with overlay {fps(stage + t_overlay):.1f}; "
          f"mosculp.track end to end {fps(t_whole):.1f} -> {'PASS' if fps(t_whole) >= 25 else 'FAIL'} (>= 25)")


if __name__ == "__main__":
    main()
