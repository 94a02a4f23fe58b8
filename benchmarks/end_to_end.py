"""The whole pipeline from pixels on clips the project renders from a known body (issue 5):
MPJPE, PA-MPJPE and acceleration error of the fitted joints against the known body's, the
depth error of the root, and the share of the still's pixels whose front/behind decision
matches the true depth order (the true sculpture vs the true person, ties within 3 cm left out).

Clips: Anny retargeted to the real mocap in ../shared/data/mocap (walk, run, dance, hop;
mosculp.testing.mocap_clips), seen by a known camera, rendered textured in a room; and the
built-in demo (authored dance, `mosculp demo`'s input). Each is rendered into a temporary
folder, then `mosculp run` goes from its pixels to the still.

The time-aware truth (issue 21) is the same rule the still follows, on the known body: a keyframe
person is in front of sculpture of their own moment (the nearest true sample's time within the
person's span for that part, from the true motion) and of sculpture no further in front of them
than its part's tolerance (`composite.tied`), elsewhere the true depth order decides (ties within
3 cm left out there). "time-aware" is the share of the still's overlap pixels
whose decision matches it; "shown" the share of the keyframe people's pixels the still shows.

The "truth as fit" column is the compositing's own ceiling: the same clip's tracks, masks and
video, but the known body saved as the fit (``WORKDIR/CLIP/truth_fit``), then sculpted and the
still rendered and checked the same way. What it lacks to 1 is the compositing's (mask
refinement, MRF, the display mesh); what the pipeline's figure lacks beyond it is the fit's.

The "perfect 2D" columns (``--perfect-2d``) are the fit's own ceiling: the same folder with the
track's points replaced by the known body's keypoints projected by the known camera (BlazePose's
confidences and visibility kept, ``WORKDIR/CLIP/perfect_2d``), fitted, sculpted and checked the
same way. What the pipeline lacks beyond it is the 2D's; what it lacks to 1 is the monocular fit's.

    python benchmarks/end_to_end.py [--clips demo,walk,run,dance,hop] [--frames 90] [--parts arms]
                                    [--no-truth-fit] [--perfect-2d] [--workdir DIR [--render-only]]
"""
from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from mosculp.testing.fit_metrics import procrustes

L_HIP, R_HIP = 11, 12                   # COCO order


def joints(fit, body) -> np.ndarray:
    """(T, 17, 3) camera-frame COCO body joints (m) of a BodyFit."""
    with torch.no_grad():
        kp = body.forward(torch.as_tensor(fit.pose, dtype=body.dtype),
                          torch.as_tensor(fit.phenotype[None], dtype=body.dtype).expand(len(fit.pose), -1)).keypoints
    return kp.numpy()[:, :17] + fit.translation[:, None]


def evaluate(name, wd, truth, body) -> dict:
    from mosculp.body.fit import BodyFit
    from mosculp.render.evaluate import still_depth_order
    fit = BodyFit.load(wd / "body.npz")
    n = min(len(fit.pose), len(truth.pose))
    G, P = joints(truth, body)[:n], joints(fit, body)[:n]
    pel = lambda X: X - (X[:, L_HIP:L_HIP + 1] + X[:, R_HIP:R_HIP + 1]) / 2  # noqa: E731
    pa, ga = pel(P), pel(G)
    root = (P[:, L_HIP] + P[:, R_HIP]) / 2 - (G[:, L_HIP] + G[:, R_HIP]) / 2
    ev = still_depth_order(wd, truth, body)
    return {"clip": name, "frames": n, "mpjpe": np.linalg.norm(pa - ga, axis=-1).mean() * 1000,
            "pa_mpjpe": np.linalg.norm(procrustes(P, G) - G, axis=-1).mean() * 1000,
            "accel": np.linalg.norm((pa[2:] - 2 * pa[1:-1] + pa[:-2]) - (ga[2:] - 2 * ga[1:-1] + ga[:-2]),
                                    axis=-1).mean() * 1000,
            "root_depth_mm": np.abs(root[:, 2]).mean() * 1000, **ev}


def time_aware_truth(wd, truth, body, margin: float = 0.03) -> dict:
    """The still of work folder ``wd`` against the time-aware truth (module docstring), from
    the known motion ``truth``: agreement over the pixels where both true layers are (apart from
    depth ties away from the person's own moment), the share of those that are own-moment
    pixels, and the share of our keyframe people's pixels that the still shows."""
    from mosculp.render.composite import own_moment, own_spans, own_tolerance, part_motion, tied
    from mosculp.render.gl import MAX_PARTS, NearestTags, Renderer
    from mosculp.render.scene import part_of_vertex
    from mosculp.sculpture.parts import PartSet
    from mosculp.sculpture.sweep import densify, world_vertices
    from mosculp.workdir import as_workdir
    wd = as_workdir(wd)
    L = np.load(wd.still_layers)
    ts = np.asarray(wd.load_json(wd.render_json)["still"]["keyframes"], int)
    sj = wd.load_json(wd.sculpture_json)
    a, b = int(round(sj["frames"][0])), int(round(sj["frames"][1]))
    H, W = L["sculpture_depth"].shape
    K, wfc = L["K"], truth.world_from_camera
    parts = PartSet.from_body(body)
    whole, sel = parts.part("all"), parts.part(list(sj["parts"]))
    part_v = part_of_vertex(whole.faces, whole.part_id, len(whole.vertices) + len(whole.loops))
    V = whole.close(world_vertices(truth, body, truth.pose[a:b + 1], truth.translation[a:b + 1], whole.vertices))
    r = Renderer(W, H)
    person_d, person_k = np.full((H, W), np.inf, np.float32), np.full((H, W), -1)
    for k, t in enumerate(ts):
        d = r.depth_map(K, wfc, V[t - a], whole.faces)
        near = d < person_d
        person_d[near], person_k[near] = d[near], k
    sw = densify(truth, body, sel.vertices, a, b, 0.02)
    lookup = np.full(int(sel.vertices.max()) + 1, -1)
    lookup[sw.index] = np.arange(len(sw.index))
    S = sel.close(sw.vertices[:, lookup[sel.vertices]])
    n = S.shape[1]
    faces = (sel.faces[None] + n * np.arange(len(S))[:, None, None]).reshape(-1, 3)
    sel_part = part_of_vertex(sel.faces, sel.part_id, n)
    tagger = NearestTags(W, H, r.ctx)
    tagger.begin(K, wfc)
    tagger.draw(S.reshape(-1, 3), faces, np.stack([np.repeat(sw.times, n), np.tile(sel_part, len(S))], 1))
    tags, s_d = tagger.read(), r.depth_map(K, wfc, S.reshape(-1, 3), faces)
    r.release()
    tol = own_tolerance(V[ts[0] - a], part_v, MAX_PARTS, max(float(sj.get("detail_m", 0.005)), 0.02))
    spans = np.stack([own_spans(part_motion(V, V[t - a], part_v, MAX_PARTS), t - a, tol) + a for t in ts])
    own = own_moment(person_k, tags, spans) | tied(person_d, s_d, tags, tol)
    with np.errstate(invalid="ignore"):
        valid = np.isfinite(s_d) & np.isfinite(person_d) & (own | (np.abs(s_d - person_d) > margin))
        true_front = ~own & (s_d < person_d)
    ours = L["sculpture_front"] & np.isfinite(L["sculpture_depth"].astype(np.float32))
    person = np.isfinite(L["person_depth"].astype(np.float32))
    return {"time_aware": float((ours[valid] == true_front[valid]).mean()) if valid.any() else 1.0,
            "time_aware_pixels": int(valid.sum()), "own_share": float(own[valid].mean()) if valid.any() else 0.0,
            "shown": float((person & ~ours).sum() / max(person.sum(), 1))}


def render_only(wd: Path) -> subprocess.CompletedProcess:
    """Renders the still again in an existing work folder (its clip, track, fit and sculpture
    kept): for compositing changes, which the stage keys do not see."""
    return subprocess.run([sys.executable, "-m", "mosculp.cli", "render", str(wd), "-q", "--outputs", "still"],
                          capture_output=True, text=True)


def truth_fit_agreement(wd: Path, parts: str, body) -> float:
    """Front/behind agreement of the still made with the known body as the fit (see the module
    docstring), in ``wd / "truth_fit"``."""
    from mosculp.body.fit import BodyFit
    from mosculp.render.evaluate import still_depth_order
    from mosculp.config import RenderConfig
    from mosculp.stages.render import run as render
    from mosculp.config import SculptConfig
    from mosculp.stages.sculpt import run as sculpt
    dst = wd / "truth_fit"
    dst.mkdir(exist_ok=True)
    for f in ("detections.npz", "track.json"):                   # what sculpt and render read besides the fit
        if (wd / f).exists():
            shutil.copy(wd / f, dst / f)
    truth = BodyFit.load(wd / "demo_truth.npz")
    truth.save(dst / "body.npz", body)
    sculpt(dst, SculptConfig(parts=parts, formats=("glb",), collection=0))
    render(dst, RenderConfig(outputs=("still",)), progress=False, body=body)
    return {"truth_fit": still_depth_order(dst, truth, body)["agreement"],
            "truth_fit_time_aware": time_aware_truth(dst, truth, body)["time_aware"]}


def true_track(wd: Path, truth, body):
    """The work folder's track with its points replaced by the known body's keypoints projected
    by the known camera (its confidences, visibility and presence kept): perfect 2D."""
    from mosculp.body.model import BLAZEPOSE_OF_COCO23
    from mosculp.keypoints.temporal import Track
    track = Track.load(wd / "keypoints.npz")
    with torch.no_grad():
        X = body.forward(torch.as_tensor(truth.pose, dtype=body.dtype),
                         torch.as_tensor(truth.phenotype[None], dtype=body.dtype).expand(len(truth.pose), -1)
                         ).keypoints.numpy().astype(np.float64) + truth.translation[:, None]
    uv = X @ truth.camera.K.T
    uv = uv[..., :2] / uv[..., 2:]
    n, cols = min(len(uv), track.num_frames), BLAZEPOSE_OF_COCO23 >= 0
    kp = track.keypoints.copy()
    kp[:n, BLAZEPOSE_OF_COCO23[cols]] = uv[:n, cols]
    track.keypoints = kp.astype(track.keypoints.dtype)
    return track


def perfect_2d_agreement(wd: Path, parts: str, body) -> dict:
    """The fit's own ceiling: the clip's work folder with perfect 2D (:func:`true_track`) in
    ``wd / "perfect_2d"``, fitted with the default settings, sculpted, the still rendered and
    checked as the pipeline's; returns its MPJPE, front/behind and time-aware agreement."""
    from mosculp.body.fit import BodyFit
    from mosculp.config import FitConfig, RenderConfig, SculptConfig
    from mosculp.stages.fit import run as fit
    from mosculp.stages.render import run as render
    from mosculp.stages.sculpt import run as sculpt
    dst = wd / "perfect_2d"
    dst.mkdir(exist_ok=True)
    for f in ("detections.npz", "detections.json", "track.json", "camera.npz"):    # what the stages read besides
        if (wd / f).exists():
            shutil.copy(wd / f, dst / f)
    truth = BodyFit.load(wd / "demo_truth.npz")
    true_track(wd, truth, body).save(dst / "keypoints.npz")
    fit(dst, FitConfig(device="cpu"), body=body)
    sculpt(dst, SculptConfig(parts=parts, formats=("glb",), collection=0))
    render(dst, RenderConfig(outputs=("still",)), progress=False, body=body)
    row = evaluate("perfect_2d", dst, truth, body)
    return {"perfect_2d_mpjpe": row["mpjpe"], "perfect_2d": row["agreement"],
            "perfect_2d_time_aware": time_aware_truth(dst, truth, body)["time_aware"]}


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--clips", default="demo,walk,run,dance,hop")
    ap.add_argument("--frames", type=int, default=90, help="frames per mocap clip (30 fps)")
    ap.add_argument("--parts", default="arms")
    ap.add_argument("--workdir", default=None, help="parent folder for the clips' work folders")
    ap.add_argument("--no-truth-fit", action="store_true", help="skip the still made from the known body")
    ap.add_argument("--perfect-2d", action="store_true",
                    help="also fit each clip from the known body's projected keypoints (the fit's ceiling)")
    ap.add_argument("--render-only", action="store_true",
                    help="reuse the clips and runs in --workdir, render only the still again")
    a = ap.parse_args()
    from mosculp.body.model import Body
    from mosculp.demo import make_demo_clip, render_body_clip
    from mosculp.testing.mocap_clips import mocap_truth

    root_dir = Path(a.workdir) if a.workdir else Path(tempfile.mkdtemp(prefix="e2e_"))
    body = Body("cpu")
    rows = []
    for name in a.clips.split(","):
        wd = root_dir / name
        t0 = time.perf_counter()
        if a.render_only:
            err = float("nan")
        elif name == "demo":
            clip = make_demo_clip(wd / "clip.mp4", body=body)
            err = 0.0
        else:
            truth, err = mocap_truth(name, body, a.frames)
            clip = render_body_clip(truth, wd / "clip.mp4", body)
        t1 = time.perf_counter()
        r = render_only(wd) if a.render_only else subprocess.run(
            [sys.executable, "-m", "mosculp.cli", "run", str(clip), "-o", str(wd), "--parts", a.parts, "-q",
             "--outputs", "still"], capture_output=True, text=True)
        if r.returncode:
            print(f"{name}: mosculp run failed: {r.stderr.strip()[-400:]}")
            continue
        from mosculp.body.fit import BodyFit
        truth = BodyFit.load(wd / "demo_truth.npz")
        row = evaluate(name, wd, truth, body)
        row.update(retarget_mm=err, render_s=t1 - t0, run_s=time.perf_counter() - t1, **time_aware_truth(wd, truth, body))
        row.update({"truth_fit": float("nan"), "truth_fit_time_aware": float("nan")} if a.no_truth_fit
                   else truth_fit_agreement(wd, a.parts, body))
        row.update(perfect_2d_agreement(wd, a.parts, body) if a.perfect_2d else
                   {"perfect_2d_mpjpe": float("nan"), "perfect_2d": float("nan"), "perfect_2d_time_aware": float("nan")})
        rows.append(row)
        print(f"{name}: clip rendered in {row['render_s']:.0f} s, `mosculp run` {row['run_s']:.0f} s "
              f"(retarget error {err:.0f} mm; {wd}); front/behind {row['agreement']:.3f}, time-aware "
              f"{row['time_aware']:.3f} (truth as fit {row['truth_fit']:.3f} / {row['truth_fit_time_aware']:.3f}), "
              f"shown {row['shown']:.3f}", flush=True)
    print_tables(rows)
    return 0


def print_tables(rows: list[dict]) -> None:
    """The benchmark's three tables, one row per clip."""
    print(f"\n{'clip':6} {'frames':>6} {'MPJPE':>7} {'PA-MPJPE':>9} {'accel':>7} {'root z err':>10} "
          f"{'front/behind':>13} {'truth as fit':>12} {'overlap px':>10} {'shows nearer':>13}")
    for m in rows:
        print(f"{m['clip']:6} {m['frames']:6d} {m['mpjpe']:7.1f} {m['pa_mpjpe']:9.1f} {m['accel']:7.2f} "
              f"{m['root_depth_mm']:7.0f} mm {m['agreement']:13.3f} {m['truth_fit']:12.3f} {m['pixels']:10d} "
              f"{min(m['sculpture_nearer_shows_sculpture'], m['person_nearer_shows_person']):13.4f}")
    print(f"\n{'clip':6} {'front/behind':>13} {'time-aware':>11} {'truth as fit':>12} {'overlap px':>10} "
          f"{'own moment':>10} {'shown':>6} {'perfect 2D: MPJPE':>17} {'front/behind':>12} {'time-aware':>10}")
    for m in rows:
        print(f"{m['clip']:6} {m['agreement']:13.3f} {m['time_aware']:11.3f} {m['truth_fit_time_aware']:12.3f} "
              f"{m['time_aware_pixels']:10d} {m['own_share']:10.3f} {m['shown']:6.3f} {m['perfect_2d_mpjpe']:14.1f} mm "
              f"{m['perfect_2d']:12.3f} {m['perfect_2d_time_aware']:10.3f}")
    print("time-aware: share of the overlap pixels whose decision matches the time-aware truth (the known body's"
          " own order: a keyframe person before sculpture of their own moment, else depth; target >= 0.95),"
          " beside today's front/behind (depth only); truth as fit: the same with the known body as the fit;"
          " own moment: share of those pixels that are the person's own moment in the truth; shown: share of"
          " the keyframe people's pixels the still shows; perfect 2D (--perfect-2d): the same clip fitted from the"
          " known body's projected keypoints, what the fit reaches with no 2D error")
    print("MPJPE / PA-MPJPE: mm (pelvis-aligned / similarity-aligned per frame); accel: mm/frame^2; root z err:"
          " mean |depth error| of the pelvis; front/behind: share of the still's overlap pixels whose decision"
          " matches the true order (target >= 0.98); truth as fit: the same with the known body as the fit"
          " (the compositing's own ceiling); shows nearer: share of pixels showing the nearer of our"
          " own layers (margin 3 cm)")
    print(f"\n{'clip':6} {'ours overlap':>12} {'agree there':>11} {'w/ true person':>14} {'w/ true sculpt':>14} "
          f"{'person dz':>9} {'sculpt dz':>9}")
    for m in rows:
        print(f"{m['clip']:6} {m['ours_overlap_share']:12.3f} {m['agreement_where_ours_overlap']:11.3f} "
              f"{m['agreement_with_true_person']:14.3f} {m['agreement_with_true_sculpture']:14.3f} "
              f"{m['person_depth_bias_m']:8.3f}m {m['sculpture_depth_bias_m']:8.3f}m")
    print("where the front/behind errors come from, over the same overlap pixels: ours overlap: share where both"
          " our layers exist; agree there: agreement on those; w/ true person (sculpture): our sculpture"
          " (the true sculpture) against the true person (our person depth); dz: median signed depth error of"
          " our person depth and our sculpture (> 0: too far)")


if __name__ == "__main__":
    sys.exit(main())
