"""The ``mosculp`` command line: a thin shell over :mod:`mosculp.pipeline`."""
from __future__ import annotations

import argparse
import sys

import numpy as np

from .errors import MosculpError


def _track(args) -> int:
    from .keypoints.blazepose import DetectorConfig
    from .keypoints.temporal import TemporalConfig
    from .pipeline import TrackConfig, track

    temporal = TemporalConfig.seed() if args.seed_hmm else TemporalConfig()
    if args.smoothing:
        temporal.smoothing = args.smoothing
    if args.sigma is not None:
        temporal.sigma_px = args.sigma
    if args.stride is not None:
        temporal.stride_px = args.stride
    cfg = TrackConfig(start=args.start, end=args.end, detector=DetectorConfig(person=args.person),
                      temporal=temporal, overlay=not args.no_overlay, image_fps=args.fps)
    trk = track(args.video, args.output, cfg, progress=not args.quiet)
    n, p = trk.num_frames, int(trk.present.sum())
    print(f"tracked a person in {p} of {n} frames; wrote {args.output}/keypoints.npz, track.json"
          + ("" if args.no_overlay else ", overlay.mp4"))
    return 0


def _fit(args) -> int:
    from .body.fit import FitConfig
    from .pipeline import fit

    cfg = FitConfig(device=args.device, focal_px=args.focal)
    if args.iters1:
        cfg.stage1_iters = args.iters1
    if args.iters2 is not None:
        cfg.stage2_iters = args.iters2
        cfg.stage2 = args.iters2 > 0
    res = fit(args.workdir, cfg, progress=not args.quiet)
    st = res.stats
    rep = np.nanmedian(np.linalg.norm(res.reprojected - _tracked(args.workdir), axis=-1))
    print(f"fitted {st['frames']} frames ({st['frames_with_data']} with keypoints) in {st['seconds']:.1f} s: "
          f"height {st['height_m']:.2f} m, median reprojection {rep:.1f} px; "
          f"wrote {args.workdir}/body.npz, body.glb, fit.json")
    return 0


def _tracked(workdir):
    from .keypoints.temporal import Track
    return Track.load(f"{workdir}/keypoints.npz").keypoints


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="mosculp", description="Motion sculptures from ordinary video.")
    ap.add_argument("--debug", action="store_true", help="show tracebacks")
    sub = ap.add_subparsers(dest="command", required=True)
    t = sub.add_parser("track", help="2D keypoints over time: video in, keypoints.npz + overlay.mp4 out")
    t.add_argument("video", help="video file (mp4, mov, avi, mkv, webm, gif) or a folder of images")
    t.add_argument("-o", "--output", required=True, help="work folder for the artifacts")
    t.add_argument("--start", type=int, default=0, help="first frame (0-based)")
    t.add_argument("--end", type=int, default=None, help="stop before this frame")
    t.add_argument("--person", type=int, default=None,
                   help="which person to follow: K-th of the first frame's detections, left to right "
                        "(1-based); default the largest")
    t.add_argument("--smoothing", choices=["forward", "forward_backward", "none"], default=None,
                   help="HMM marginal: forward (the paper), forward_backward (default), none (per-frame)")
    t.add_argument("--seed-hmm", action="store_true", help="the paper's exact HMM: forward, sigma 3 px, no swap fix")
    t.add_argument("--sigma", type=float, default=None, help="transition sigma in px (default: from the clip)")
    t.add_argument("--stride", type=float, default=None, help="HMM grid spacing in px")
    t.add_argument("--fps", type=float, default=30.0, help="frame rate of a folder of images (default 30)")
    t.add_argument("--no-overlay", action="store_true", help="skip overlay.mp4")
    t.add_argument("-q", "--quiet", action="store_true", help="no progress bars")
    t.set_defaults(func=_track)
    f = sub.add_parser("fit", help="3D body over time from the tracked keypoints: body.npz + body.glb")
    f.add_argument("workdir", help="work folder of `mosculp track`")
    f.add_argument("--device", default="auto", help="cpu, cuda or auto (cuda when available; default)")
    f.add_argument("--focal", type=float, default=None, help="focal length in px (default: the image diagonal)")
    f.add_argument("--iters1", type=int, default=None, help="stage 1 iterations (default 120)")
    f.add_argument("--iters2", type=int, default=None, help="stage 2 iterations (default 200; 0 = skip stage 2)")
    f.add_argument("-q", "--quiet", action="store_true", help="no progress bars")
    f.set_defaults(func=_fit)
    return ap


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except MosculpError as e:
        print(f"mosculp: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("mosculp: interrupted", file=sys.stderr)
        return 130
    except Exception as e:  # a bug, not bad input: still one line unless --debug
        if args.debug:
            raise
        print(f"mosculp: internal error: {type(e).__name__}: {e} (run with --debug for the traceback)",
              file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
