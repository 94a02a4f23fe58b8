"""The ``mosculp`` command line: a thin shell over :mod:`mosculp.pipeline`."""
from __future__ import annotations

import argparse
import json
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


def _span_value(text: str | None, fps: float) -> float | None:
    """'120' (frame) or '4.5s' (seconds) -> frame position."""
    if text is None:
        return None
    t = text.strip().lower()
    try:
        return float(t[:-1]) * fps if t.endswith("s") else float(t)
    except ValueError:
        from .errors import MosculpError
        raise MosculpError(f"--from/--to: {text!r} is neither a frame number nor seconds like 2.5s") from None


def _sculpt(args) -> int:
    from pathlib import Path

    from .body.fit import BodyFit
    from .errors import MosculpError
    from .sculpture.build import sculpt

    bp = Path(args.workdir) / "body.npz"
    if not bp.exists():
        raise MosculpError(f"{bp} not found: run `mosculp fit {args.workdir}` first")
    fps = BodyFit.load(bp).fps
    cfg = _sculpt_config(args, fps)
    st = sculpt(args.workdir, cfg, progress=not args.quiet)
    pr = st["print"]
    print(f"swept {', '.join(st['parts'])} over frames {st['frames'][0]:g}-{st['frames'][1]:g}: {st['samples']} "
          f"samples, largest vertex step {st['max_step_m'] * 100:.2f} cm (tolerance {cfg.tol * 100:g} cm); "
          f"print {pr['longest_side_mm']:.0f} mm, {'watertight' if pr['watertight'] else 'NOT watertight'}, "
          f"{pr['volume_mm3'] / 1000:.0f} cm^3, {pr['pieces']} piece(s), {pr['shells']} shell(s), "
          f"{pr['triangles']:,} triangles")
    for w in st["warnings"]:
        print(f"mosculp: warning: {w}", file=sys.stderr)
    print("wrote " + ", ".join(Path(p).name for p in st["files"].values()) + f" in {args.workdir}/sculpture/")
    return 0


def _sculpt_config(args, fps):
    from .sculpture.build import SculptConfig
    return SculptConfig(parts=args.parts, start=_span_value(args.from_, fps), end=_span_value(args.to, fps),
                        tol=args.tol / 100, detail=args.detail / 1000, method=args.method, smooth=args.smooth,
                        simplify_mm=args.simplify, print_size=args.print_size / 100, base=args.base,
                        formats=tuple(f.strip() for f in args.format.split(",") if f.strip()),
                        collection=args.collection)


def _render_config(args):
    from .render.stage import RenderConfig
    return RenderConfig(materials=args.material, lights=args.lights, specular=not args.no_specular,
                        shadows=not args.no_shadows, transparency=args.transparency, keyframes=args.keyframes,
                        size=args.size, outputs=tuple(o.strip() for o in args.outputs.split(",") if o.strip()),
                        device=args.render_device)


def _render(args) -> int:
    from pathlib import Path

    from .render.stage import render
    st = render(args.workdir, _render_config(args), progress=not args.quiet)
    _report_render(Path(args.workdir), st)
    return 0


def _report_render(wd, st) -> None:
    names = {"still": "still.png", "video": "growing.mp4", "scene": "scene.png", "turntable": "turntable.mp4"}
    made = [names[k] for k in names if k in st]
    if "video" in st:
        v = st["video"]
        print(f"person depth vs mask: IoU {v['person_iou_refined']:.3f} refined ({v['person_iou_raw']:.3f} raw body)")
    print(f"wrote {', '.join(made)} in {wd}/render/")


def _run(args) -> int:
    from pathlib import Path

    from .body.fit import FitConfig
    from .pipeline import TrackConfig, run
    from .video import probe_video

    from .keypoints.blazepose import DetectorConfig
    fps = probe_video(args.video).fps
    tc = TrackConfig(start=getattr(args, "start", 0), end=getattr(args, "end", None),
                     detector=DetectorConfig(person=getattr(args, "person", None)))
    times = run(args.video, args.output, tc, FitConfig(device=args.device), _sculpt_config(args, fps),
                _render_config(args), progress=not args.quiet, log=(lambda m: None) if args.quiet else print)
    st = json.loads((Path(args.output) / "render" / "render.json").read_text())
    _report_render(Path(args.output), st)
    pr = json.loads((Path(args.output) / "sculpture" / "sculpture.json").read_text())["print"]
    print(f"printable: {args.output}/sculpture/sculpture.stl ({pr['longest_side_mm']:.0f} mm, "
          f"{'watertight' if pr['watertight'] else 'NOT watertight'}); stages run: "
          + (", ".join(f"{k} {v:.0f} s" for k, v in times.items()) or "none (all up to date)"))
    return 0


def _demo(args) -> int:
    from pathlib import Path

    from .demo import make_demo_clip
    out = Path(args.output)
    clip = out / "demo_clip.mp4"
    if not clip.exists():
        if not args.quiet:
            print(f"mosculp demo: rendering the input clip {clip} (Anny dancing)", file=sys.stderr)
        make_demo_clip(clip, device=args.render_device)
    args.video = str(clip)
    return _run(args)


def _add_sculpt_args(s, parts_default="all"):
    s.add_argument("--parts", default=parts_default,
                   help="comma-separated parts or groups: all, body, arms, legs, upper_arm.L/R, lower_arm.L/R, "
                        f"upper_leg.L/R, lower_leg.L/R, torso, head, hand.L/R, foot.L/R, ... (default {parts_default})")
    s.add_argument("--from", dest="from_", default=None, help="start: frame number or seconds (e.g. 2.5s)")
    s.add_argument("--to", default=None, help="end (inclusive): frame number or seconds")
    s.add_argument("--tol", type=float, default=1.0, help="largest vertex step between samples, cm (default 1)")
    s.add_argument("--detail", type=float, default=5.0, help="voxel size, mm at body scale (default 5)")
    s.add_argument("--method", choices=["voxel", "manifold"], default="voxel", help="union method")
    s.add_argument("--smooth", type=float, default=0.0, help="extra smoothing of the surface, voxels")
    s.add_argument("--simplify", type=float, default=0.1,
                   help="simplify the print mesh while no point moves more than this, mm at print size "
                        "(default 0.1; 0: off)")
    s.add_argument("--print-size", type=float, default=30.0, help="longest side of the print, cm (default 30)")
    s.add_argument("--base", action="store_true", help="add a base plate joined to the sculpture")
    s.add_argument("--format", default="stl,3mf,glb", help="stl, 3mf, obj, ply, glb (comma-separated)")
    s.add_argument("--collection", type=int, default=8, help="bodies in collection.glb (0: none)")


def _add_render_args(r):
    r.add_argument("--material", default="marble",
                   help="leather, tarp, wood, marble, metal, glass, original, plain; per part: "
                        "'marble,arms=metal,torso=wood' (default marble)")
    r.add_argument("--lights", default="left,right,top", help="any of left, right, top (default all three)")
    r.add_argument("--no-specular", action="store_true", help="matte surfaces")
    r.add_argument("--no-shadows", action="store_true", help="no shadows")
    r.add_argument("--transparency", type=float, default=0.0, help="sculpture transparency 0-0.8 (default 0)")
    r.add_argument("--keyframes", type=int, default=4, help="copies of the person in the still (default 4)")
    r.add_argument("--size", type=int, default=1280, help="longest side of the images and video, px")
    r.add_argument("--outputs", default="still,video,scene,turntable",
                   help="any of still, video, scene, turntable (default all)")
    r.add_argument("--render-device", default="auto", help="OpenGL over EGL: auto (GPU if any), cpu")


def _positive_size(text: str) -> int:
    """An image side in px for argparse: an integer of at least 64."""
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number of pixels") from None
    if v < 64:
        raise argparse.ArgumentTypeError(f"{v} px is too small (at least 64)")
    return v


def _serve(args) -> int:
    from pathlib import Path

    from .web.app import serve
    from .web.config import ServeConfig
    serve(ServeConfig(host=args.host, port=args.port, data=Path(args.data), max_upload_mb=args.max_upload_mb,
                      device=args.device, render_size=args.render_size))
    return 0


def _batch(args) -> int:
    from .batch import BatchConfig, format_summary, run_batch
    from .keypoints.blazepose import DetectorConfig
    from .body.fit import FitConfig
    from .pipeline import TrackConfig
    cfg = BatchConfig(address=args.address, workers=args.workers, threads=args.threads,
                      track=TrackConfig(start=args.start, end=args.end, detector=DetectorConfig(person=args.person)),
                      fit=FitConfig(device=args.device),
                      sculpt=_sculpt_config(args, 30.0), render=_render_config(args))
    rows = run_batch(args.clips, args.output, cfg, progress=not args.quiet)
    print(format_summary(rows))
    print(f"summary: {args.output}/summary.csv")
    return 0 if all(r["status"] == "done" for r in rows) else 1


def _tracked(workdir):
    from .keypoints.temporal import Track
    return Track.load(f"{workdir}/keypoints.npz").keypoints


PERSON_HELP = ("which person to follow: K-th of the first frame's detections, left to right (1-based); "
               "default the largest")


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
                   help=PERSON_HELP)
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
    s = sub.add_parser("sculpt", help="the motion sculpture from the fitted body: print and view files")
    s.add_argument("workdir", help="work folder of `mosculp fit`")
    _add_sculpt_args(s)
    s.add_argument("-q", "--quiet", action="store_true", help="no progress output")
    s.set_defaults(func=_sculpt)
    r = sub.add_parser("render", help="the sculpture in the video, in a synthetic scene and on a turntable")
    r.add_argument("workdir", help="work folder of `mosculp sculpt`")
    _add_render_args(r)
    r.add_argument("-q", "--quiet", action="store_true", help="no progress output")
    r.set_defaults(func=_render)
    for name, helptext in (("run", "the whole job on a video: track, fit, sculpt, render (cached stages)"),
                           ("demo", "render a built-in clip of Anny dancing, then run the whole job on it")):
        p = sub.add_parser(name, help=helptext)
        if name == "run":
            p.add_argument("video", help="video file or folder of images")
            p.add_argument("-o", "--output", required=True, help="work folder")
            p.add_argument("--start", type=int, default=0, help="first frame of the video (0-based)")
            p.add_argument("--end", type=int, default=None, help="stop before this frame")
            p.add_argument("--person", type=int, default=None,
                           help=PERSON_HELP)
        else:
            p.add_argument("-o", "--output", default="mosculp-demo", help="work folder (default ./mosculp-demo)")
        p.add_argument("--device", default="auto", help="fit device: cpu, cuda or auto")
        _add_sculpt_args(p, "arms" if name == "demo" else "all")
        _add_render_args(p)
        p.add_argument("-q", "--quiet", action="store_true", help="no progress output")
        p.set_defaults(func=_run if name == "run" else _demo)
    b = sub.add_parser("batch", help="many clips on Ray: each clip's stages as Ray tasks, resumable, with a summary")
    b.add_argument("clips", nargs="+", help="video files or image folders")
    b.add_argument("-o", "--output", required=True, help="folder for the clips' work folders and the summary")
    b.add_argument("--address", default=None, help="an existing Ray cluster (ray://host:10001 or auto); "
                                                  "default: a local instance")
    b.add_argument("--workers", type=int, default=2, help="CPUs of the local Ray instance (default 2)")
    b.add_argument("--threads", type=int, default=1, help="threads per task (default 1)")
    b.add_argument("--start", type=int, default=0, help="first frame of each clip")
    b.add_argument("--end", type=int, default=None, help="stop each clip before this frame")
    b.add_argument("--person", type=int, default=None, help="which person to follow in each clip (see track)")
    b.add_argument("--device", default="auto", help="fit device: cpu, cuda or auto")
    _add_sculpt_args(b)
    _add_render_args(b)
    b.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    b.set_defaults(func=_batch)
    w = sub.add_parser("serve", help="the interactive app in the browser: upload, correct keypoints, orbit, style")
    w.add_argument("--host", default="127.0.0.1", help="address to listen on (default 127.0.0.1: this machine only)")
    w.add_argument("--port", type=int, default=8000, help="port (default 8000)")
    w.add_argument("--data", default="mosculp-data", help="folder for the jobs (default ./mosculp-data)")
    w.add_argument("--max-upload-mb", type=float, default=500.0, help="largest upload, MB (default 500)")
    w.add_argument("--device", default="auto", help="fit and render device: cpu, cuda or auto")
    w.add_argument("--render-size", type=_positive_size, default=1280,
                   help="longest side of each job's renders and previews, px (default 1280; smaller is faster)")
    w.set_defaults(func=_serve)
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
