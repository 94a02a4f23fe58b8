"""The ``mosculp`` command line, generated from the config tree (:mod:`mosculp.config`).

Each option is an :class:`Option`: a flag, the config field it sets (a dotted path into the
command's base config, e.g. ``sculpt.tol``), and the factor from the option's unit to the
field's (``--tol`` is in cm, ``SculptConfig.tol`` in m). Its help text is the field's
docstring and its default is read from the base config, so the two cannot drift apart. An
option the user does not give leaves the base config's value untouched (argparse's SUPPRESS),
so a preset such as ``--seed-hmm`` or ``mosculp demo``'s arms stays as the preset says.
"""
from __future__ import annotations

import argparse
import dataclasses
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from .config import BatchConfig, RunConfig, TemporalConfig, TrackConfig, field_docs, span_frame
from .errors import MosculpError


@dataclass(frozen=True)
class Option:
    """One command-line option bound to a config field.

    ``path``: dotted field path in the command's base config; ``scale``: config value = option
    value x scale; ``negate``: a store-true flag that sets the (bool) field False; ``flag``: a
    store-true flag that sets it True; ``csv``: a comma-separated tuple; ``unit``: shown in help."""
    flag: str
    path: str
    scale: float = 1.0
    unit: str = ""
    type: Callable | None = None
    choices: tuple | None = None
    negate: bool = False
    flag_true: bool = False
    csv: bool = False
    help: str | None = None

    @property
    def dest(self) -> str:
        return "opt__" + self.path.replace(".", "__")

    def to_option(self, value):
        """Config field value -> what the user would type."""
        if self.csv:
            return ",".join(value)
        if value is None or self.scale == 1.0 or isinstance(value, str):
            return value
        return round(value / self.scale, 9)

    def to_config(self, value):
        """What argparse parsed -> the config field's value."""
        if self.negate:
            return False
        if self.flag_true:
            return True
        if self.csv:
            return tuple(v.strip() for v in value.split(",") if v.strip())
        if value is None or self.scale == 1.0 or isinstance(value, str):
            return value
        return value * self.scale


def get_path(cfg, path: str):
    """The value of a dotted field path in a nested config."""
    for name in path.split("."):
        cfg = getattr(cfg, name)
    return cfg


def set_path(cfg, path: str, value):
    """A copy of a nested frozen config with the dotted field path set (each level checked again)."""
    head, _, rest = path.partition(".")
    if not rest:
        return dataclasses.replace(cfg, **{head: value})
    return dataclasses.replace(cfg, **{head: set_path(getattr(cfg, head), rest, value)})


def field_help(cfg, path: str) -> str:
    """The docstring of the field a dotted path ends at."""
    *parents, name = path.split(".")
    owner = cfg
    for p in parents:
        owner = getattr(owner, p)
    return field_docs(type(owner)).get(name, "")


def _span(text: str) -> str | float:
    """--from/--to: a frame number (float) or seconds like '2.5s' (kept as text: the stage knows the rate)."""
    t = text.strip().lower()
    try:
        span_frame(t, 30.0)
    except MosculpError as e:
        raise argparse.ArgumentTypeError(str(e)) from None
    return t if t.endswith("s") else float(t)


TRACK_RANGE = (Option("--start", "start", type=int), Option("--end", "end", type=int),
               Option("--person", "detector.person", type=int),
               Option("--detector", "detector.model", choices=("full", "heavy")),
               Option("--camera", "camera.mode", choices=("auto", "static")))
TRACK = TRACK_RANGE + (
    Option("--smoothing", "temporal.smoothing", choices=("forward", "forward_backward", "none")),
    Option("--sigma", "temporal.sigma_px", type=float, unit="px"),
    Option("--stride", "temporal.stride_px", type=float, unit="px"),
    Option("--fps", "image_fps", type=float, help="frame rate of a folder of images, frames/s"),
    Option("--no-overlay", "overlay", negate=True, help="skip overlay.mp4"))
def _depth_corrections(path: str) -> tuple:
    """``--depth-corrections FILE``: the JSON file's corrections (:func:`mosculp.body.limbdepth.read_corrections`)."""
    import json
    from pathlib import Path

    from .body.limbdepth import read_corrections
    try:
        return read_corrections(json.loads(Path(path).read_text()))
    except (OSError, ValueError) as e:
        raise argparse.ArgumentTypeError(f"{path}: {e.strerror if isinstance(e, OSError) else 'not JSON'}") from None
    except MosculpError as e:
        raise argparse.ArgumentTypeError(f"{path}: {e}") from None


DEPTH_CORRECTIONS = Option("--depth-corrections", "depth_corrections", type=_depth_corrections,
                           help="a JSON file of limb depth corrections: [{\"limb\": \"arm.L\", \"frames\": "
                                "[first, last], \"segment\": \"upper\"}] (video frames; upper or lower): "
                                "each flips that segment's depth over those frames; with \"move_m\": 0.1 it "
                                "moves that segment's joint and what hangs from it 0.1 m deeper instead (negative: "
                                "nearer)")
FIT = (Option("--device", "device", help="fit device: cpu, cuda or auto (cuda when available)"),
       Option("--focal", "focal_px", type=float, unit="px"),
       Option("--height", "height_m", 0.01, "cm", float,
              help="the person's standing height, cm, when known: the body's distance, its path and the "
                   "sculpture's size in metres are then the true ones (default: an adult's, 165 cm, held loosely)"),
       Option("--iters1", "stage1_iters", type=int),
       Option("--iters2", "stage2_iters", type=int, help="stage 2 iterations (0: skip stage 2)"),
       Option("--limb-depth", "limb_depth"), DEPTH_CORRECTIONS,
       Option("--no-scene-lines", "scene_lines", negate=True,
              help="the floor's up from the body alone, not the scene's straight lines too"))
SCULPT = (
    Option("--parts", "parts"),
    Option("--from", "start", type=_span, help="start of the span: frame number or seconds (e.g. 2.5s)"),
    Option("--to", "end", type=_span, help="end of the span (inclusive): frame number or seconds"),
    Option("--tol", "tol", 0.01, "cm", float, help="largest vertex step between samples, cm"),
    Option("--detail", "detail", 0.001, "mm", float, help="voxel size, mm at body scale"),
    Option("--method", "method", choices=("voxel", "manifold")),
    Option("--smooth", "smooth", type=float, unit="voxels"),
    Option("--smooth-rounds", "smooth_rounds", type=int,
           help="rounds of smoothing that take the voxel terraces out of the surface (0: off)"),
    Option("--simplify", "simplify_mm", type=float, unit="mm"),
    Option("--printer", "printer", type=str.lower),
    Option("--bed", "bed", unit="mm", help="print volume WxDxH, mm, e.g. 220x220x250 (overrides --printer's)"),
    Option("--print-size", "print_size", 0.01, "cm", float,
           help="longest side of the print, cm (default: the largest that fits the bed, 5 mm from its edges)"),
    Option("--upright", "upright", flag_true=True,
           help="print standing as in the video instead of turned to need the least support"),
    Option("--base", "base", flag_true=True, help="add a base plate joined to the sculpture"),
    Option("--format", "formats", csv=True), Option("--collection", "collection", type=int))


def _size(text: str) -> int:
    """An image side in px: a whole number of at least 64."""
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number of pixels") from None
    if v < 64:
        raise argparse.ArgumentTypeError(f"{v} px is too small (at least 64)")
    return v


RENDER = (
    Option("--material", "materials"), Option("--lights", "lights"),
    Option("--no-specular", "specular", negate=True, help="matte surfaces"),
    Option("--no-shadows", "shadows", negate=True, help="no shadows"),
    Option("--transparency", "transparency", type=float), Option("--keyframes", "keyframes", type=int),
    Option("--keyframe-place", "keyframe_place", choices=("visible", "even")),
    Option("--size", "size", type=_size, unit="px"), Option("--outputs", "outputs", csv=True),
    Option("--render-device", "device"))


def prefixed(options: tuple[Option, ...], prefix: str) -> tuple[Option, ...]:
    """The options with their config paths under ``prefix`` (e.g. ``sculpt.``)."""
    return tuple(dataclasses.replace(o, path=prefix + o.path) for o in options)


RUN_STAGES = prefixed(TRACK_RANGE, "track.") + prefixed(FIT[:1] + FIT[2:3] + (DEPTH_CORRECTIONS,), "fit.") \
    + prefixed(SCULPT, "sculpt.") + prefixed(RENDER, "render.")
CLUSTER = (Option("--address", "address", help="an existing Ray cluster (ray://host:10001 or auto) for the fit's "
                                               "windows of a long clip"),
           Option("--workers", "workers", type=int), Option("--threads", "threads", type=int))
RUN = RUN_STAGES + prefixed(CLUSTER, "cluster.") + (
    Option("--print-after", "print_beside_render", negate=True,
           help="make the print files after the render, not in a second process beside it"),)
DEMO = prefixed(FIT[:1], "fit.") + prefixed(SCULPT, "sculpt.") + prefixed(RENDER, "render.")
BATCH = (Option("--address", "address", help="an existing Ray cluster (ray://host:10001 or auto); default: "
                                              "a local instance"),
         Option("--workers", "workers", type=int), Option("--threads", "threads", type=int)) \
    + prefixed(RUN_STAGES, "run.")


def add_options(p: argparse.ArgumentParser, options: tuple[Option, ...], base) -> None:
    """Add ``options`` to ``p``, with help and default read from the ``base`` config."""
    for o in options:
        default = o.to_option(get_path(base, o.path))
        text = o.help or field_help(base, o.path)
        if o.negate or o.flag_true:
            p.add_argument(o.flag, dest=o.dest, action="store_true", default=argparse.SUPPRESS, help=text)
            continue
        shown = "" if default is None else f" (default {default})"
        p.add_argument(o.flag, dest=o.dest, type=o.type, choices=o.choices, default=argparse.SUPPRESS,
                       metavar=None if o.choices else o.flag.lstrip("-").upper().replace("-", "_"),
                       help=f"{text}{shown}".replace("%", "%%"))
    p.set_defaults(options=options, base=base)


def config_from(args) -> object:
    """The command's base config with every option the user gave applied."""
    cfg = args.base
    if getattr(args, "seed_hmm", False):
        cfg = set_path(cfg, "temporal", TemporalConfig.seed())
    for o in args.options:
        if hasattr(args, o.dest):
            cfg = set_path(cfg, o.path, o.to_config(getattr(args, o.dest)))
            if o.path.endswith("stage2_iters"):      # --iters2 0 skips stage 2
                cfg = set_path(cfg, o.path.replace("stage2_iters", "stage2"), get_path(cfg, o.path) > 0)
    return cfg


# ----------------------------------------------------------------------------- commands

def _track(args) -> int:
    from .pipeline import track
    cfg = config_from(args)
    trk = track(args.video, args.output, cfg, progress=not args.quiet)
    n, p = trk.num_frames, int(trk.present.sum())
    print(f"tracked a person in {p} of {n} frames; wrote {args.output}/keypoints.npz, track.json"
          + (", overlay.mp4" if cfg.overlay else ""))
    return 0


def _fit(args) -> int:
    import numpy as np

    from .pipeline import fit
    from .workdir import WorkDir
    res = fit(args.workdir, config_from(args), progress=not args.quiet)
    st = res.stats
    rep = np.nanmedian(np.linalg.norm(res.reprojected - WorkDir(args.workdir).load_track().keypoints, axis=-1))
    cam = st.get("camera", {})
    travel = (f"the camera travelled {cam['travel_m']:.1f} m (from the resting feet), "
              if "travel_m" in cam else "")
    print(f"fitted {st['frames']} frames ({st['frames_with_data']} with keypoints) in {st['seconds']:.1f} s: "
          f"height {st['height_m']:.2f} m, median reprojection {rep:.1f} px; {travel}"
          f"wrote {args.workdir}/body.npz, body.glb, body.bvh, fit.json")
    return 0


def _sculpt(args) -> int:
    from .progress import as_progress
    from .stages import sculpt
    from .workdir import WorkDir
    wd = WorkDir(args.workdir)
    wd.require("fit")
    cfg = config_from(args)
    st = sculpt.run(wd, cfg, as_progress(not args.quiet)).stats
    _report_sculpt(st, cfg, wd)
    return 0


def _report_sculpt(st: dict, cfg, wd) -> None:
    pr = st["print"]
    print(f"swept {', '.join(st['parts'])} over frames {st['frames'][0]:g}-{st['frames'][1]:g}: {st['samples']} "
          f"samples, largest vertex step {st['max_step_m'] * 100:.2f} cm (tolerance {cfg.tol * 100:g} cm); "
          f"print {pr['longest_side_mm']:.0f} mm, {'watertight' if pr['watertight'] else 'NOT watertight'}, "
          f"{pr['volume_mm3'] / 1000:.0f} cm^3, {pr['pieces']} piece(s), {pr['shells']} shell(s), "
          f"{pr['triangles']:,} triangles")
    for w in st["warnings"]:
        print(f"mosculp: warning: {w}", file=sys.stderr)
    print("wrote " + ", ".join(Path(p).name for p in st["files"].values()) + f" in {wd.sculpture_dir}/")


def _render(args) -> int:
    from .progress import as_progress
    from .stages import render
    from .workdir import WorkDir
    wd = WorkDir(args.workdir)
    config = config_from(args)
    render.run(wd, config, as_progress(not args.quiet))
    _report_render(wd, config.outputs)
    return 0


def _report_render(wd, asked) -> None:
    """The outputs ``asked`` for that ``render.json`` records (it also keeps earlier ones)."""
    from .config import OUTPUTS
    st = wd.load_json(wd.render_json)
    made = [wd.output(k).name for k in OUTPUTS if k in st and k in asked]
    if "video" in st and "video" in asked:
        v = st["video"]
        print(f"person depth vs mask: IoU {v['person_iou_refined']:.3f} refined ({v['person_iou_raw']:.3f} raw body)")
    print(f"wrote {', '.join(made)} in {wd.render_dir}/")


def _run(args) -> int:
    from .pipeline import run
    from .workdir import WorkDir
    wd = WorkDir(args.output)
    config = config_from(args)
    times = run(args.video, wd, config, progress=not args.quiet,
                log=(lambda m: None) if args.quiet else print)
    _report_render(wd, config.render.outputs)
    from .stages.sculpt import SculptResult
    pr = SculptResult.load(wd.sculpture_json).stats["print"]
    beside = config.print_beside_render and "render" in times and "print" in times   # (its seconds overlap the render's)
    print(f"printable: {wd.sculpture_file('stl')} ({pr['longest_side_mm']:.0f} mm, "
          f"{'watertight' if pr['watertight'] else 'NOT watertight'}); stages run: "
          + (", ".join(f"{k} {v:.0f} s" + (" beside the render" if beside and k == "print" else "")
                       for k, v in times.items()) or "none (all up to date)"))
    return 0


def _demo(args) -> int:
    from .demo import make_demo_clip
    clip = Path(args.output) / "demo_clip.mp4"
    if not clip.exists():
        if not args.quiet:
            print(f"mosculp demo: rendering the input clip {clip} (Anny dancing)", file=sys.stderr)
        make_demo_clip(clip, device=config_from(args).render.device)
    args.video = str(clip)
    return _run(args)


def _batch(args) -> int:
    from .batch import format_summary, run_batch
    rows = run_batch(args.clips, args.output, config_from(args), progress=not args.quiet)
    print(format_summary(rows))
    print(f"summary: {args.output}/summary.csv")
    return 0 if all(r["status"] == "done" for r in rows) else 1


def _serve(args) -> int:
    from .web.app import serve
    cfg = config_from(args)
    serve(cfg)
    return 0


# ----------------------------------------------------------------------------- the parser

def serve_options() -> tuple[Option, ...]:
    return (Option("--host", "host", help="address to listen on (127.0.0.1: this machine only)"),
            Option("--port", "port", type=int, help="port"),
            Option("--data", "data", help="folder for the jobs", type=Path),
            Option("--max-upload-mb", "max_upload_mb", type=float, help="largest upload, MB"),
            Option("--device", "device", help="fit and render device: cpu, cuda or auto"),
            Option("--render-size", "render_size", type=_size,
                   help="longest side of each job's renders and previews, px (smaller is faster)"),
            Option("--allow-host", "allow_hosts", csv=True, help="other host names the page may be opened as, comma-separated"),
            Option("--token", "token", help="a secret every request must carry (printed in the address)"),
            Option("--body-timeout", "body_timeout_s", type=float, help="cut request bodies that stall this long, s"))


def _command(sub, name: str, helptext: str, func, options, base, positional=(), quiet="no progress output"):
    p = sub.add_parser(name, help=helptext)
    for args, kw in positional:
        p.add_argument(*args, **kw)
    add_options(p, options, base)
    if quiet:
        p.add_argument("-q", "--quiet", action="store_true", help=quiet)
    p.set_defaults(func=func)
    return p


def build_parser() -> argparse.ArgumentParser:
    """The parser of every command; options and defaults from the config tree."""
    from .web.config import ServeConfig
    ap = argparse.ArgumentParser(prog="mosculp", description="Motion sculptures from ordinary video.")
    ap.add_argument("--debug", action="store_true", help="show tracebacks")
    sub = ap.add_subparsers(dest="command", required=True)
    video = (("video",), dict(help="video file (mp4, mov, avi, mkv, webm, gif) or a folder of images"))
    out = (("-o", "--output"), dict(required=True, help="work folder for the artifacts"))
    t = _command(sub, "track", "2D keypoints over time: video in, keypoints.npz + overlay.mp4 out", _track,
                 TRACK, TrackConfig(), (video, out), quiet="no progress bars")
    t.add_argument("--seed-hmm", action="store_true", help="the paper's exact HMM: forward, sigma 3 px, no swap fix")
    work = (("workdir",), dict(help="work folder of the previous stage"))
    run_cfg = RunConfig()
    _command(sub, "fit", "3D body over time from the tracked keypoints: body.npz + body.glb", _fit, FIT,
             run_cfg.fit, (work,), quiet="no progress bars")
    _command(sub, "sculpt", "the motion sculpture from the fitted body: print and view files", _sculpt, SCULPT,
             run_cfg.sculpt, (work,))
    _command(sub, "render", "the sculpture in the video, in a synthetic scene and on a turntable", _render,
             RENDER, run_cfg.render, (work,))
    _command(sub, "run", "the whole job on a video: track, fit, sculpt, render (cached stages)", _run, RUN,
             run_cfg, (video, (("-o", "--output"), dict(required=True, help="work folder"))))
    _command(sub, "demo", "render a built-in clip of Anny dancing, then run the whole job on it", _demo, DEMO,
             RunConfig.demo(), ((("-o", "--output"), dict(default="mosculp-demo", help="work folder (default mosculp-demo)")),))
    _command(sub, "batch", "many clips on Ray: each clip's stages as Ray tasks, resumable, with a summary",
             _batch, BATCH, BatchConfig(), ((("clips",), dict(nargs="+", help="video files or image folders")),
                                            (("-o", "--output"), dict(required=True, help="folder for the "
                                                                      "clips' work folders and the summary"))),
             quiet="no progress bar")
    _command(sub, "serve", "the interactive app in the browser: upload, correct keypoints, orbit, style", _serve,
             serve_options(), ServeConfig(), quiet=None)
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
