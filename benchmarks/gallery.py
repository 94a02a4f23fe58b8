"""The gallery (issue 21): `mosculp run` on every real clip and on `mosculp demo`, one contact
sheet and one HTML page of what a user gets, and the checks that say whether it is right.

Clips: every video in ../shared/data/clips/, the multiview clip
multiview/pose2sim_single/videos/cam01.mp4 (``pose2sim_cam01``) and the built-in demo
(``demo``: Anny dancing, the arms swept, as `mosculp demo` makes it). Each clip's first
``--frames`` frames go through the four stages (`mosculp.pipeline.stage_events`, the same cache
keys as `mosculp run CLIP --end N`) into ``OUT/CLIP/``; an up-to-date stage is reused, and its
seconds are the ones measured when it ran (``OUT/CLIP/gallery_times.json``).

Checks per clip, from the work folder's artifacts, and the bar each must meet:

- keyframe visibility: share of the keyframe people's pixels the still shows (not covered by
  the sculpture), >= 50 %;
- floor roll (the floor normal on the image plane against the image's up), < 10 degrees;
  floor pitch is reported;
- below floor: share of frames whose lowest keypoint is more than 5 cm under the floor, <= 5 %;
- on the floor: share of frames whose lowest keypoint is more than 25 cm above the floor,
  <= 25 % (leaps and flight phases are short; seen: a walker fitted rising up to 1.3 m over a
  floor fitted level with the camera, which the checks under the floor pass);
- heads visible: each keyframe's fitted head keypoints (nose, eyes, ears) show the person in
  the still at most of them; enforced on the demo, reported on the real clips;
- upright: share of frames whose head is above the ankles along the floor normal, >= 95 %
  (a body fitted upside down passes the floor checks when it stands on its head);
- scene bodies shown: share of the keyframe bodies' pixels ``scene.png`` shows, >= 50 %;
- sculpture in frame: share of the display sculpture's vertices in front of the camera and
  inside the image (the still and scene.png share that camera), >= 95 %;
- still not empty: the sculpture covers >= 1 % of the still and shows in front at >= 0.5 %;
- straight seams: share of the keyframe people's front/behind boundary in the still that runs
  straight along a row or column for >= 5 % of the image's longer side, <= 2 % (seen: box-shaped
  cuts through the people where a crop's edge decided the depth order);
- video person shown: the share of the current person's mask that ``growing.mp4`` shows at a
  quarter, half, three quarters and the end of the span (the lowest is the figure): reported;
- absent frames (no person found) and seconds per stage: reported.

Writes OUT/index.html and OUT/contact_sheet.png (a row per clip: still, scene, a turntable
frame, the checks). Prints PASS/FAIL per clip and check; exits 1 on any FAIL unless --no-fail.

    python benchmarks/gallery.py [--out gallery] [--frames 90] [--clips demo,taiji] [--fresh]
                                 [--no-run] [--no-fail] [-q]
"""
from __future__ import annotations

import argparse
import html
import json
import shutil
import sys
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from mosculp.testing.data import REPO, SHARED_DATA

MIN_SCENE_BODIES = 0.5     # keyframe bodies' pixels shown in scene.png
MIN_VISIBLE = 0.5          # keyframe people's pixels shown
MAX_ROLL_DEG = 10.0
MAX_BELOW_SHARE = 0.05     # frames with the body more than BELOW_TOL_M under the floor
BELOW_TOL_M = 0.05
MIN_UPRIGHT = 0.95
MAX_FLOATING_SHARE = 0.25  # frames with the body's lowest point more than FLOATING_M over the floor
FLOATING_M = 0.25
MIN_IN_FRAME = 0.95
MIN_SCULPTURE_SHARE = 0.01   # of the still's pixels
MIN_FRONT_SHARE = 0.005
MAX_STRAIGHT_SEAMS = 0.02     # of the front/behind boundary on straight runs of SEAM_RUN of the image's side
SEAM_RUN = 0.05
HEAD_KP = ("nose", "left_eye", "right_eye", "left_ear", "right_ear")
ANKLE_KP = ("left_ankle", "right_ankle")
VIDEO_SUFFIXES = (".mp4", ".mov", ".avi", ".mkv", ".webm")
THUMB_H = 240


@dataclass(frozen=True)
class Check:
    """One figure of one clip: ``ok`` True/False against its bar, None when only reported."""
    name: str
    value: float | None
    text: str
    ok: bool | None = None

    @property
    def verdict(self) -> str:
        return "info" if self.ok is None else ("PASS" if self.ok else "FAIL")


# ----------------------------------------------------------------------------- the arithmetic

def _floor_angles(floor: np.ndarray) -> tuple[float, float]:
    """(4,) plane (n, d) in the camera frame, n = up -> (roll, pitch) degrees. Roll: the angle of
    n projected on the image plane from the image's up (-y); pitch: the angle between n and -y
    in the y-z plane (> 0: the camera looks down, n leans towards the camera), as
    ``mosculp.body.floor.floor_angles``."""
    n = np.asarray(floor, np.float64)[:3]
    return float(np.degrees(np.arctan2(n[0], -n[1]))), float(np.degrees(np.arctan2(-n[2], -n[1])))


def _below_floor_share(X: np.ndarray, floor: np.ndarray, tol: float = 0.05) -> float:
    """(T, J, 3) camera-frame keypoints (m), (4,) floor plane -> share of frames whose lowest
    keypoint is more than ``tol`` m under the plane (frames without finite keypoints left out)."""
    f = np.asarray(floor, np.float64)
    s = np.linalg.norm(f[:3])
    h = (np.asarray(X, np.float64) @ f[:3] + f[3]) / s            # (T, J) height over the floor, m
    h = np.where(np.isfinite(h), h, np.inf).min(1)
    h = h[np.isfinite(h)]
    return float((h < -tol).mean()) if len(h) else 0.0


def floor_functions():
    """(floor_angles, below_floor_share): mosculp.body.floor's when it exists, else the gallery's
    own of the same definitions."""
    try:
        from mosculp.body.floor import below_floor_share, floor_angles
        return floor_angles, below_floor_share
    except ImportError:
        return _floor_angles, _below_floor_share


def shown_masks(layers) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A still's layers (``still_layers.npz`` as a mapping) -> (H, W) bool (person present, person
    shown, sculpture shown). ``person_front`` when the layers have it, else present and not
    behind the sculpture."""
    present = np.isfinite(np.asarray(layers["person_depth"], np.float32))
    sculpture = np.isfinite(np.asarray(layers["sculpture_depth"], np.float32))
    s_front = np.asarray(layers["sculpture_front"], bool) & sculpture
    shown = np.asarray(layers["person_front"], bool) & present if "person_front" in layers else present & ~s_front
    return present, shown, s_front


def keyframe_visibility(layers) -> float:
    """Shown / present pixels of the keyframe people in the still (nan when none present)."""
    present, shown, _ = shown_masks(layers)
    return float(shown.sum() / present.sum()) if present.any() else float("nan")


def _long_runs(E: np.ndarray, min_len: int) -> int:
    """(A, B) bool -> how many of its True cells lie in runs along axis 0 of at least ``min_len``."""
    pad = np.zeros((1, E.shape[1]), np.int8)
    d = np.diff(np.concatenate([pad, E.astype(np.int8), pad]).T.ravel())
    L = np.nonzero(d == -1)[0] - np.nonzero(d == 1)[0]
    return int(L[L >= min_len].sum())


def straight_seam_share(present: np.ndarray, shown: np.ndarray, min_len: int) -> float:
    """(H, W) bool keyframe people present and shown -> share of the front/behind boundary inside
    the people (shown next to covered, 4-neighbours) that lies on horizontal or vertical straight
    runs of at least ``min_len`` px: a depth-order seam follows the body and the sculpture, a
    straight one follows a box (a crop's or a bounding box's edge)."""
    v = present[:, :-1] & present[:, 1:] & (shown[:, :-1] != shown[:, 1:])     # between columns x, x+1
    h = present[:-1] & present[1:] & (shown[:-1] != shown[1:])                 # between rows y, y+1
    n = int(v.sum() + h.sum())
    return (_long_runs(v, min_len) + _long_runs(h.T, min_len)) / n if n else 0.0


def project(P: np.ndarray, K: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(n, 3) camera-frame points (m), (3, 3) intrinsics -> ((n, 2) px, (n,) in front of the camera)."""
    P = np.asarray(P, np.float64)
    z = P[:, 2]
    front = z > 1e-6
    uv = (P @ np.asarray(K, np.float64).T)[:, :2] / np.where(front, z, 1.0)[:, None]
    return uv, front


def head_visibility(layers, X: np.ndarray, keyframes, radius: int = 3) -> np.ndarray:
    """(T, 23, 3) camera-frame keypoints, the still's keyframe frames -> (K,) share of each
    keyframe's head keypoints (:data:`HEAD_KP`) at which the still shows the person (a person
    pixel shown within ``radius`` px)."""
    from mosculp.body.model import KP
    _, shown, _ = shown_masks(layers)
    H, W = shown.shape
    idx = [KP[n] for n in HEAD_KP]
    out = []
    for t in keyframes:
        uv, front = project(np.asarray(X)[int(t), idx], layers["K"])
        hits = 0
        for (u, v), f in zip(uv, front):
            x, y = int(np.floor(u)), int(np.floor(v))
            if f and 0 <= x < W and 0 <= y < H:
                hits += bool(shown[max(y - radius, 0):y + radius + 1, max(x - radius, 0):x + radius + 1].any())
        out.append(hits / len(idx))
    return np.array(out, np.float64)


def upright_share(X: np.ndarray, floor: np.ndarray) -> float:
    """(T, 23, 3) camera-frame keypoints, floor plane -> share of frames whose head keypoints'
    mean is higher over the floor than the ankles' mean."""
    from mosculp.body.model import KP
    n = np.asarray(floor, np.float64)[:3]
    X = np.asarray(X, np.float64)
    head = X[:, [KP[k] for k in HEAD_KP]].mean(1) @ n
    feet = X[:, [KP[k] for k in ANKLE_KP]].mean(1) @ n
    ok = np.isfinite(head) & np.isfinite(feet)
    return float((head[ok] > feet[ok]).mean()) if ok.any() else float("nan")


def floating_share(X: np.ndarray, floor: np.ndarray, tol: float = FLOATING_M) -> float:
    """(T, K, 3) camera-frame points (m), (4,) floor -> the share of frames whose lowest point
    is more than ``tol`` m above the floor."""
    f = np.asarray(floor, np.float64)
    h = ((np.asarray(X, np.float64) @ f[:3] + f[3]) / np.linalg.norm(f[:3])).min(-1)
    ok = np.isfinite(h)
    return float((h[ok] > tol).mean()) if ok.any() else float("nan")


def in_frame_share(V: np.ndarray, world_from_camera: np.ndarray, K: np.ndarray, size: tuple[int, int]) -> float:
    """(n, 3) world vertices (m), (4, 4) world_from_camera, (3, 3) intrinsics and (W, H) px ->
    share of the vertices in front of the camera and inside the image."""
    cfw = np.linalg.inv(np.asarray(world_from_camera, np.float64))
    uv, front = project(np.asarray(V, np.float64) @ cfw[:3, :3].T + cfw[:3, 3], K)
    W, H = size
    inside = front & (uv[:, 0] >= 0) & (uv[:, 0] < W) & (uv[:, 1] >= 0) & (uv[:, 1] < H)
    return float(inside.mean()) if len(V) else 0.0


# ----------------------------------------------------------------------------- checks of a work folder

def _pct(x: float) -> str:
    return "n/a" if x is None or not np.isfinite(x) else f"{100 * x:.1f} %"


def body_checks(fit) -> list[Check]:
    """The fit's checks: floor roll and pitch, frames under and far above the floor, upright frames."""
    angles, below = floor_functions()
    roll, pitch = angles(fit.floor)
    share = below(fit.keypoints3d, fit.floor, tol=BELOW_TOL_M)
    up = upright_share(fit.keypoints3d, fit.floor)
    air = floating_share(fit.keypoints3d, fit.floor)
    return [Check("floor roll", roll, f"{roll:+.1f} deg (bar |roll| < {MAX_ROLL_DEG:g})", abs(roll) < MAX_ROLL_DEG),
            Check("floor pitch", pitch, f"{pitch:+.1f} deg"),
            Check("below floor", share, f"{_pct(share)} of frames > {BELOW_TOL_M * 100:g} cm under "
                  f"(bar <= {MAX_BELOW_SHARE * 100:g} %)", share <= MAX_BELOW_SHARE),
            Check("on the floor", air, f"{_pct(air)} of frames > {FLOATING_M * 100:g} cm above "
                  f"(bar <= {MAX_FLOATING_SHARE * 100:g} %)", bool(air <= MAX_FLOATING_SHARE)),
            Check("upright", up, f"{_pct(up)} of frames head above ankles (bar >= {MIN_UPRIGHT * 100:g} %)",
                  bool(up >= MIN_UPRIGHT))]


def still_checks(layers, fit, keyframes, enforce_heads: bool) -> list[Check]:
    """The still's checks: keyframe visibility, heads visible, sculpture coverage."""
    vis = keyframe_visibility(layers)
    heads = head_visibility(layers, fit.keypoints3d, keyframes)
    seen = int((heads > 0.5).sum())
    present, shown, s_front = shown_masks(layers)
    n_pix = s_front.size
    run = max(2, round(SEAM_RUN * max(s_front.shape)))
    seams = straight_seam_share(present, shown, run)
    cover = float(np.isfinite(np.asarray(layers["sculpture_depth"], np.float32)).sum() / n_pix)
    front = float(s_front.sum() / n_pix)
    return [Check("keyframe visibility", vis, f"{_pct(vis)} of keyframe people's pixels shown "
                  f"(bar >= {MIN_VISIBLE * 100:g} %)", bool(vis >= MIN_VISIBLE)),
            Check("heads visible", seen / max(len(heads), 1),
                  f"{seen} of {len(heads)} keyframe heads shown ("
                  + ", ".join(f"{h:.0%}" for h in heads) + " of head points)",
                  (seen == len(heads)) if enforce_heads else None),
            Check("still not empty", cover, f"sculpture {_pct(cover)} of the still, {_pct(front)} in front "
                  f"(bar >= {MIN_SCULPTURE_SHARE * 100:g} % / {MIN_FRONT_SHARE * 100:g} %)",
                  cover >= MIN_SCULPTURE_SHARE and front >= MIN_FRONT_SHARE),
            Check("straight seams", seams, f"{_pct(seams)} of the people's front/behind boundary on straight "
                  f"runs >= {run} px (bar <= {MAX_STRAIGHT_SEAMS * 100:g} %)", seams <= MAX_STRAIGHT_SEAMS)]


def frame_check(wd, fit, K: np.ndarray, size: tuple[int, int]) -> Check:
    """Whether the display sculpture lies inside the camera's image (the still's and scene.png's)."""
    with np.load(wd.display) as d:
        V = d["vertices"]
    share = in_frame_share(V, fit.world_from_camera, K, size)
    return Check("sculpture in frame", share, f"{_pct(share)} of its vertices inside the image "
                 f"(bar >= {MIN_IN_FRAME * 100:g} %)", share >= MIN_IN_FRAME)


def video_check(wd, at=(0.25, 0.5, 0.75, 1.0)) -> Check:
    """How much of the current person ``growing.mp4`` shows (reported): the share of the person's
    mask where the video frame shows through, at fractions ``at`` of the span, its lowest (seen:
    taiji's man behind his own earlier stance, by the depth order of the fit; experiments.md, "The
    growing video's own moment from any earlier pass")."""
    sys.path.insert(0, str(Path(__file__).parent))
    from video_person_shown import person_shown
    a, b = wd.load_json(wd.sculpture_json)["frames"]
    shown = person_shown(wd.root, [round(a + f * (b - a)) for f in at])
    low = float(np.nanmin(list(shown.values()))) if shown else float("nan")
    return Check("video person shown", low, "growing.mp4: " + "/".join(f"{v * 100:.0f}" for v in shown.values())
                 + " % of the person at frames " + "/".join(str(t) for t in shown))


def absent_check(wd) -> Check:
    """Frames where the tracker found no person (reported)."""
    tr = wd.load_json(wd.track_json)
    absent = tr.get("absent_frames", [])
    shown = ", ".join(str(a) for a in absent[:8]) + (", ..." if len(absent) > 8 else "")
    return Check("absent frames", len(absent), f"{len(absent)} of {tr.get('frames', '?')}"
                 + (f" ({shown})" if absent else ""))


def scene_check(rj: dict) -> Check | None:
    """How much of the keyframe bodies ``scene.png`` shows (render.json's ``bodies_shown_share``;
    seen: the bodies buried in their own sculpture but for stripes of skin, before the scene
    followed the still's rule); None when the scene was not rendered or has no bodies."""
    share = (rj.get("scene") or {}).get("bodies_shown_share")
    if share is None:
        return None
    return Check("scene bodies shown", share, f"{_pct(share)} of the keyframe bodies' pixels shown in scene.png "
                 f"(bar >= {MIN_SCENE_BODIES * 100:g} %)", bool(share >= MIN_SCENE_BODIES))


def workdir_checks(wd, enforce_heads: bool) -> list[Check]:
    """Every check a work folder (a :class:`~mosculp.workdir.WorkDir`) has the artifacts for: the
    still's when it is rendered, the fit's when it is fitted, the absent frames when it is tracked."""
    checks = []
    fit = wd.load_body() if wd.body.exists() else None
    if fit is not None and wd.render_json.exists() and wd.still_layers.exists():
        rj = wd.load_json(wd.render_json)
        with np.load(wd.still_layers) as z:
            layers = {k: z[k] for k in z.files}
        checks += still_checks(layers, fit, rj["still"]["keyframes"], enforce_heads)
        checks.append(frame_check(wd, fit, layers["K"], tuple(rj["size"])))
        scene = scene_check(rj)
        if scene is not None:
            checks.append(scene)
    if fit is not None and wd.output("video").exists() and wd.sculpture_json.exists():
        checks.append(video_check(wd))
    if fit is not None:
        checks += body_checks(fit)
    if wd.track_json.exists():
        checks.append(absent_check(wd))
    return checks


def times_check(times: dict[str, float]) -> Check:
    """Seconds per stage (reported; "?" for a stage made before the gallery timed it). The print
    runs beside the render (``RunConfig.print_beside_render``): its seconds overlap the render's,
    so the total leaves them out when both ran."""
    beside = "render" in times and "print" in times
    total = float(np.nansum([v for k, v in times.items() if not (beside and k == "print")]))
    return Check("seconds", total, ", ".join(f"{k} {v:.0f}" if np.isfinite(v) else f"{k} ?" for k, v in times.items())
                 + f" (total {total:.0f} s" + (", the print beside the render" if beside else "") + ")")


# ----------------------------------------------------------------------------- running the clips

@dataclass(frozen=True)
class Clip:
    """A gallery entry: ``name``, its ``video`` (None for the demo, made in the work folder)."""
    name: str
    video: Path | None


def gallery_clips() -> list[Clip]:
    """The real clips, the multiview clip and the demo."""
    clips = [Clip(p.stem, p) for p in sorted((SHARED_DATA / "clips").glob("*")) if p.suffix.lower() in VIDEO_SUFFIXES]
    mv = SHARED_DATA / "multiview" / "pose2sim_single" / "videos" / "cam01.mp4"
    if mv.exists():
        clips.append(Clip("pose2sim_cam01", mv))
    return clips + [Clip("demo", None)]


def clip_config(clip: Clip, video: Path, frames: int):
    """The RunConfig `mosculp run VIDEO --end N` (or `mosculp demo`) uses, N = min(frames, the clip's)."""
    from mosculp.config import RunConfig
    from mosculp.video import probe_video
    base = RunConfig.demo() if clip.video is None else RunConfig()
    end = min(frames, probe_video(video).num_frames)
    return base.replace(track=replace(base.track, end=end)), end


class NotRun(Exception):
    """A clip whose stages are not all up to date, under --no-run."""


def run_clip(clip: Clip, wd, frames: int, quiet: bool, run: bool = True) -> tuple[dict[str, float], int]:
    """Run (or reuse) ``clip``'s stages into the work folder; returns ({stage: seconds}, frames
    used). ``run`` False: run nothing, raise :class:`NotRun` when a stage is not up to date."""
    from mosculp.pipeline import STAGES, stage_events, stage_keys, up_to_date
    wd.make()
    times_path = wd.root / "gallery_times.json"
    old = _recorded_times(wd)
    times = {}
    video = clip.video
    if video is None:                                            # the demo's input, as `mosculp demo` makes it
        video = wd.root / "demo_clip.mp4"
        if not video.exists() and not run:
            raise NotRun("no demo clip yet")
        if not video.exists():
            from mosculp.demo import make_demo_clip
            t0 = time.perf_counter()
            make_demo_clip(video)
            old["clip"] = ["", time.perf_counter() - t0]
            times_path.write_text(json.dumps(old, indent=1))
        times["clip"] = old.get("clip", ["", float("nan")])[1]
    config, end = clip_config(clip, video, frames)
    keys = stage_keys(video, config)
    if not run:                                  # what is there, up to date with these settings or not
        done = [s for s in STAGES if up_to_date(video, wd, s, config)]
        made = [s for s in STAGES if wd.artifact(s).exists()]
        if len(made) < len(STAGES) or len(done) < len(STAGES):
            raise NotRun(f"not run (--no-run); up to date: {', '.join(done) or 'none'}; "
                         f"made, possibly with other settings or code: {', '.join(made) or 'none'}")
    for ev in stage_events(video, wd, config, progress=not quiet) if run else ():
        if ev.status == "done":
            old[ev.stage] = [keys[ev.stage], ev.seconds]
            times_path.write_text(json.dumps(old, indent=1))
            print(f"gallery: {clip.name}: {ev.stage} {ev.seconds:.0f} s", flush=True)
    for stage in STAGES:
        rec = old.get(stage)
        times[stage] = rec[1] if rec and rec[0] == keys[stage] else float("nan")
    return times, end


# ----------------------------------------------------------------------------- pictures and the page

def turntable_frame(wd, out: Path) -> Path | None:
    """The turntable's frame an eighth of a turn in, as a PNG at ``out`` (None without the video)."""
    from mosculp.video import iter_frames, probe_video
    from PIL import Image
    src = wd.output("turntable")
    if not src.exists():
        return None
    k = max(probe_video(src).num_frames // 8, 0)
    for img in iter_frames(src, k, k + 1):
        Image.fromarray(img).save(out)
        return out
    return None


def _thumb(path: Path | None, height: int):
    """The image at ``path`` fitted into a 16:9 cell ``height`` px high, centred on grey (all grey
    when missing), so every row's columns line up whatever the clip's aspect."""
    from PIL import Image
    W = height * 16 // 9
    cell = Image.new("RGB", (W, height), (60, 60, 60))
    if path is None or not Path(path).exists():
        return cell
    im = Image.open(path).convert("RGB")
    s = min(W / im.width, height / im.height)
    im = im.resize((max(1, round(im.width * s)), max(1, round(im.height * s))), Image.LANCZOS)
    cell.paste(im, ((W - im.width) // 2, (height - im.height) // 2))
    return cell


_COLOURS = {"PASS": (40, 150, 60), "FAIL": (200, 40, 40), "info": (90, 90, 90)}


def _text_strip(title: str, checks: list[Check], width: int, height: int):
    """A white panel with the clip's title and one line per check, coloured by its verdict."""
    from PIL import Image, ImageDraw, ImageFont
    im = Image.new("RGB", (width, height), (255, 255, 255))
    dr = ImageDraw.Draw(im)
    big, small = ImageFont.load_default(size=16), ImageFont.load_default(size=12)
    dr.text((8, 6), title, fill=(0, 0, 0), font=big)
    y = 30
    for c in checks:
        dr.text((8, y), f"{c.verdict:4s} {c.name}: {c.text}", fill=_COLOURS[c.verdict], font=small)
        y += 15
    return im


def contact_sheet(rows: list[dict], path: Path, height: int = THUMB_H, text_w: int = 620) -> Path:
    """One PNG: per row (a clip) its still, scene and turntable frame at ``height`` px, and its checks."""
    from PIL import Image
    strips = []
    for r in rows:
        ims = [_thumb(r["images"].get(k), height) for k in ("still", "scene", "turntable")]
        h = max(height, 36 + 15 * len(r["checks"]))
        strip = Image.new("RGB", (sum(i.width for i in ims) + 4 * len(ims) + text_w, h), (255, 255, 255))
        x = 0
        for im in ims:
            strip.paste(im, (x, 0))
            x += im.width + 4
        strip.paste(_text_strip(r["title"], r["checks"], text_w, h), (x, 0))
        strips.append(strip)
    sheet = Image.new("RGB", (max(s.width for s in strips), sum(s.height + 6 for s in strips)), (200, 200, 200))
    y = 0
    for s in strips:
        sheet.paste(s, (0, y))
        y += s.height + 6
    sheet.save(path)
    return path


def _rel(p: Path | None, root: Path) -> str | None:
    return None if p is None or not Path(p).exists() else Path(p).resolve().relative_to(root.resolve()).as_posix()


def index_html(rows: list[dict], out: Path, frames: int) -> Path:
    """``out/index.html``: the contact sheet's rows with links to the full images and videos."""
    css = ("body{font-family:sans-serif;margin:1em}img{height:200px;margin-right:4px}td{vertical-align:top}"
           ".PASS{color:#286}.FAIL{color:#c22;font-weight:bold}.info{color:#555}table.c td{padding:0 .6em 0 0}")
    parts = [f"<!doctype html><html><head><meta charset='utf-8'><title>mosculp gallery</title><style>{css}</style>"
             f"</head><body><h1>mosculp gallery</h1><p>Each clip's first {frames} frames (or all, when shorter), "
             "`mosculp run` defaults. <a href='contact_sheet.png'>contact sheet</a></p>"]
    for r in rows:
        e = html.escape
        imgs = "".join(f"<a href='{e(u)}'><img src='{e(u)}' alt='{k}'></a>" for k in ("still", "scene", "turntable")
                       if (u := _rel(r["images"].get(k), out)))
        vids = " ".join(f"<a href='{e(u)}'>{k}</a>" for k, u in r["links"].items() if u)
        table = "".join(f"<tr><td class='{c.verdict}'>{c.verdict}</td><td>{e(c.name)}</td><td>{e(c.text)}</td></tr>"
                        for c in r["checks"])
        parts.append(f"<h2 id='{e(r['name'])}'>{e(r['title'])}</h2><div>{imgs}</div><p>{vids}</p>"
                     f"<table class='c'>{table}</table>")
    (out / "index.html").write_text("".join(parts) + "</body></html>")
    return out / "index.html"


# ----------------------------------------------------------------------------- one clip, all clips

def gallery_row(clip: Clip, out: Path, frames: int, fresh: bool, quiet: bool, run: bool = True) -> dict:
    """Run one clip and check it; its row of the sheet and the page (a failed stage is a FAIL, a
    clip not run under --no-run is reported with the checks its finished stages allow)."""
    from mosculp.workdir import WorkDir
    wd = WorkDir(out / clip.name)
    if fresh and wd.root.exists():
        shutil.rmtree(wd.root)
    end = frames
    try:
        times, end = run_clip(clip, wd, frames, quiet, run)
        checks = workdir_checks(wd, enforce_heads=clip.video is None) + [times_check(times)]
    except NotRun as e:
        times = {k: v[1] for k, v in _recorded_times(wd).items()}
        checks = ([Check("run", None, str(e))] + workdir_checks(wd, enforce_heads=clip.video is None)
                  + ([times_check(times)] if times else []))
    except Exception as e:                                   # the gallery shows a failing clip, it does not stop
        checks = [Check("run", None, f"{type(e).__name__}: {str(e).splitlines()[0] if str(e) else ''}", False)]
        try:
            checks += workdir_checks(wd, enforce_heads=clip.video is None)
        except Exception:                                    # a half-written artifact: the FAIL says enough
            pass
    tt = turntable_frame(wd, wd.root / "gallery_turntable.png") if wd.render_dir.exists() else None
    n = _clip_frames(clip, wd)
    title = f"{clip.name}: frames 0-{min(end, n or end) - 1}" + (f" of {n}" if n else "")
    links = {"still": wd.output("still"), "scene": wd.output("scene"), "growing video": wd.output("video"),
             "turntable": wd.output("turntable"), "sculpture (stl)": wd.sculpture_file("stl"),
             "body (glb)": wd.body_glb}
    return {"name": clip.name, "title": title, "checks": checks,
            "images": {"still": wd.output("still"), "scene": wd.output("scene"), "turntable": tt},
            "links": {k: _rel(p, out) for k, p in links.items()}}


def _recorded_times(wd) -> dict[str, list]:
    """``gallery_times.json``: {stage: [key, seconds]} of the stages the gallery ran in this folder."""
    p = wd.root / "gallery_times.json"
    return json.loads(p.read_text()) if p.exists() else {}


def _clip_frames(clip: Clip, wd) -> int | None:
    from mosculp.video import probe_video
    video = clip.video or wd.root / "demo_clip.mp4"
    return probe_video(video).num_frames if Path(video).exists() else None


def print_row(row: dict) -> None:
    for c in row["checks"]:
        print(f"{row['name']:24s} {c.verdict:4s} {c.name:20s} {c.text}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", default=str(REPO / "gallery"), help="gallery folder (default: gallery/ in the repo)")
    ap.add_argument("--frames", type=int, default=90, help="first frames of each clip to use (default 90)")
    ap.add_argument("--clips", help="comma-separated clip names (default: all); e.g. demo,taiji")
    ap.add_argument("--fresh", action="store_true", help="redo every stage (remove the clips' work folders)")
    ap.add_argument("--no-fail", action="store_true", help="exit 0 even when a check fails")
    ap.add_argument("--no-run", action="store_true",
                    help="run nothing: check and show what the work folders hold (made with these settings or not)")
    ap.add_argument("-q", "--quiet", action="store_true", help="no progress bars")
    a = ap.parse_args(argv)
    if a.frames < 2:
        ap.error(f"--frames {a.frames}: give at least 2")
    clips = gallery_clips()
    if a.clips:
        want = a.clips.split(",")
        unknown = sorted(set(want) - {c.name for c in clips})
        if unknown:
            ap.error(f"unknown clip(s) {', '.join(unknown)}; known: {', '.join(c.name for c in clips)}")
        clips = [c for c in clips if c.name in want]
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    rows = []
    for clip in clips:
        rows.append(gallery_row(clip, out, a.frames, a.fresh, a.quiet, not a.no_run))
        print_row(rows[-1])
        contact_sheet(rows, out / "contact_sheet.png")
        index_html(rows, out, a.frames)
    fails = [(r["name"], c.name) for r in rows for c in r["checks"] if c.ok is False]
    print(f"gallery: {len(rows)} clips in {time.perf_counter() - t0:.0f} s, {len(fails)} FAIL; "
          f"{out / 'index.html'}, {out / 'contact_sheet.png'}")
    return 1 if fails and not a.no_fail else 0


if __name__ == "__main__":
    sys.exit(main())
