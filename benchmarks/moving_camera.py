"""A moving camera against a static one on the same known motion (issue 25, first "Must show").

Anny walks several metres across a tiled room (the AMP walk, its gait cycle repeated;
mosculp.testing.panning). Two clips are rendered by the project: a camera that stands still,
pans, tilts a little and zooms to follow the person ("panning"), and a static camera far enough
back to hold the whole path ("static"). `mosculp run` goes from each clip's pixels to the still;
then, against the known truth (``demo_truth.npz``: the body in the reference camera's frame;
``camera_truth.npz``: camera_t_from_reference and focal per frame):

- camera: per-frame rotation error (deg; max and median; bar: max < 0.5) and focal error (%,
  max; bar < 2) of ``camera.npz``; when a run wrote none, the estimator is run here on the clip
  with the true person masks, and the figures say so;
- trajectory: the fitted world pelvis path (floor plane, 15-frame moving average) against the
  truth's: length ratio (bar: within 10%) and straightness, the rms distance from the best-fit
  line over the path's extent (bar: fitted <= truth's + 0.02); the fitted body's height beside the
  truth's (a monocular fit's scale: the path's length follows it);
- MPJPE (mm, 12 mocap joints, pelvis-aligned; PA-MPJPE beside it, not a bar) of the fit in the reference camera's frame (the
  truth moved into the fit's reference frame), or in each frame's own camera when body.npz has no
  camera (then the truth is turned per frame by the true rotation); bar: panning <= 1.10 x static;
- the still's front/behind agreement (mosculp.render.evaluate.still_depth_order: the still's
  layers against the truth rendered with the still's camera, the panorama's K in the reference
  camera's orientation); bar: panning >= static - 0.03.

The "true camera" column is the panning clip's fit, sculpture and still made again with the known
camera in ``camera.npz`` (``WORKDIR/panning/true_camera``; the same tracks): what the fit and the
panorama give when the camera is exact, so that the camera's own error can be told from theirs.

    python benchmarks/moving_camera.py [--frames 90] [--size 1280x720] [--parts arms]
                                       [--workdir DIR] [--keep] [--reuse] [--no-true-camera]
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

SMOOTH = 15          # frames of the moving average over the pelvis path (half a gait cycle)


def load_camera_truth(path) -> dict:
    """``camera_truth.npz`` -> {kind, rotation (T, 3, 3), focal (T,), reference, image_size (W, H)}."""
    with np.load(path) as z:
        return {"kind": str(z["kind"]), "rotation": z["rotation"], "focal": z["focal"],
                "reference": int(z["reference"]), "image_size": tuple(int(v) for v in z["image_size"]),
                "world_from_camera": z["world_from_camera"]}


def camera_motion(wd: Path, truth, ct: dict, body):
    """The run's CameraMotion (``camera.npz``), or the estimator's on the clip with the true person
    masks when the run wrote none; and where it came from. None when mosculp.camera is absent."""
    try:
        from mosculp.camera.motion import CameraMotion, estimate_motion
    except ImportError:
        return None, "mosculp.camera is not importable"
    if (wd / "camera.npz").exists():
        return CameraMotion.load(wd / "camera.npz"), "the run's camera.npz"
    from mosculp.config import CameraConfig
    from mosculp.testing.panning import intrinsics, person_masks
    from mosculp.video import iter_frames
    masks = person_masks(truth, intrinsics(ct["focal"], ct["image_size"]), ct["world_from_camera"], body)
    frames = list(iter_frames(wd / "clip.mp4"))
    return estimate_motion(frames, list(masks), ct["image_size"], truth.fps, CameraConfig()), \
        "estimated here from the true masks (the run wrote no camera.npz)"


def camera_figures(cm, ct: dict) -> dict:
    """Rotation (deg) and focal (%) errors per frame of a CameraMotion against the truth,
    both referred to the estimate's reference frame and its image size."""
    from mosculp.testing.panning import focal_errors, rereferenced, rotation_errors
    R = rereferenced(ct["rotation"], cm.reference)
    e = rotation_errors(cm.rotation, R)
    fe = focal_errors(cm.focal, ct["focal"] * cm.image_size[0] / ct["image_size"][0])
    return {"kind": cm.kind, "reference": cm.reference, "rot_max": float(e.max()), "rot_median": float(np.median(e)),
            "rot_worst_frame": int(np.argmax(e)), "focal_max": float(fe.max()), "focal_worst_frame": int(np.argmax(fe))}


def truth_in_frames(truth, ct: dict, reference: int | None, body):
    """The truth (reference camera frame) moved into frame ``reference``'s camera frame (the fit's
    world), or, ``reference`` None, into each frame's own camera frame: (T, 12, 3) joints, m."""
    from mosculp.testing.panning import mocap_joints, transformed_fit
    if reference is not None:
        return mocap_joints(transformed_fit(truth, ct["rotation"][reference], np.zeros(3), body), body)
    return np.einsum("tij,tkj->tki", ct["rotation"], mocap_joints(truth, body))


def fit_figures(wd: Path, truth, ct: dict, cm, body) -> dict:
    """Trajectory and MPJPE of ``wd/body.npz`` against the truth (module docstring)."""
    from mosculp.body.fit import BodyFit
    from mosculp.testing.fit_metrics import pelvis_aligned, procrustes
    from mosculp.testing.panning import mocap_joints, path_length, pelvis_of, smoothed, straightness
    fit = BodyFit.load(wd / "body.npz")
    n = min(fit.num_frames, truth.num_frames)
    world = fit.camera_rotation is not None or ct["kind"] == "static"
    P = smoothed(pelvis_of(fit, body)[:n, :2], SMOOTH)
    G = smoothed(pelvis_of(truth, body)[:n, :2], SMOOTH)
    if fit.camera_rotation is not None:
        ref = cm.reference if cm is not None else int(np.argmin(np.abs(fit.camera_rotation - np.eye(3)).sum((1, 2))))
        J = truth_in_frames(truth, ct, ref, body)
    else:
        J = truth_in_frames(truth, ct, None, body)
    F = mocap_joints(fit, body)[:n]
    err = np.linalg.norm(pelvis_aligned(F) - pelvis_aligned(J[:n]), axis=-1)
    pa = np.linalg.norm(procrustes(F, J[:n]) - J[:n], axis=-1)
    return {"world_fit": world, "path": path_length(P), "path_truth": path_length(G),
            "net": float(np.linalg.norm(P[-1] - P[0])), "net_truth": float(np.linalg.norm(G[-1] - G[0])),
            "straight": straightness(P), "straight_truth": straightness(G), "mpjpe": float(err.mean() * 1000),
            "pa_mpjpe": float(pa.mean() * 1000), "height": height(fit, body), "height_truth": height(truth, body)}


def height(fit, body) -> float:
    """Standing height (m) of a fit's phenotype."""
    import torch
    from mosculp.body.model import height_of
    with torch.no_grad():
        return float(height_of(body, torch.as_tensor(fit.phenotype[None], dtype=body.dtype)))


def still_figures(wd: Path, truth, ct: dict, cm, body) -> dict:
    """Front/behind agreement of ``wd/render/still.png`` against the truth in the still's camera
    frame (the fit's reference camera's orientation)."""
    from mosculp.render.evaluate import still_depth_order
    from mosculp.testing.panning import transformed_fit
    ref = cm.reference if cm is not None else ct["reference"]
    seen = transformed_fit(truth, ct["rotation"][ref], np.zeros(3), body)
    ev = still_depth_order(wd, seen, body)
    return {"agreement": ev["agreement"], "pixels": ev["pixels"]}


def run(clip: Path, wd: Path, parts: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "mosculp.cli", "run", str(clip), "-o", str(wd), "--parts", parts,
                           "-q", "--outputs", "still"], capture_output=True, text=True)


def true_camera_run(wd: Path, parts: str, reuse: bool = False) -> Path:
    """``wd``'s tracks with the known camera as ``camera.npz``, fitted, sculpted and rendered (the
    still) in ``wd / "true_camera"`` (``reuse``: kept if that still exists); returns that folder."""
    from mosculp.camera.motion import CameraMotion
    dst = wd / "true_camera"
    if reuse and (dst / "render" / "still_layers.npz").exists():
        return dst
    dst.mkdir(exist_ok=True)
    for f in ("keypoints.npz", "track.json", "detections.npz", "detections.json", "demo_truth.npz",
              "camera_truth.npz", "clip.mp4"):
        if (wd / f).exists():
            shutil.copy(wd / f, dst / f)
    ct, run_cam = load_camera_truth(wd / "camera_truth.npz"), CameraMotion.load(wd / "camera.npz")
    T, (w, h) = len(ct["focal"]), run_cam.image_size
    CameraMotion(ct["kind"], ct["rotation"], ct["focal"] * w / ct["image_size"][0], (w, h), (w / 2.0, h / 2.0),
                 ct["reference"], np.zeros(T), np.zeros(T)).save(dst / "camera.npz")
    for cmd in (["fit", str(dst), "-q"], ["sculpt", str(dst), "--parts", parts, "-q"],
                ["render", str(dst), "--outputs", "still", "-q"]):
        r = subprocess.run([sys.executable, "-m", "mosculp.cli", *cmd], capture_output=True, text=True)
        if r.returncode:
            print(f"true camera: mosculp {cmd[0]} failed: {r.stderr.strip()[-400:]}")
            break
    return dst


def evaluate(wd: Path, body) -> dict:
    """Every figure of one clip's work folder (those it cannot have are missing, with a note)."""
    from mosculp.body.fit import BodyFit
    truth = BodyFit.load(wd / "demo_truth.npz")
    ct = load_camera_truth(wd / "camera_truth.npz")
    row, notes = {}, []
    cm, source = camera_motion(wd, truth, ct, body)
    notes.append(f"camera: {source}")
    if cm is not None:
        row.update(camera_figures(cm, ct))
    if (wd / "body.npz").exists():
        row.update(fit_figures(wd, truth, ct, cm, body))
        if not row["world_fit"]:
            notes.append("body.npz has no camera: the fit is in each frame's camera, its 'world' turns with it")
    else:
        notes.append("no body.npz")
    try:
        row.update(still_figures(wd, truth, ct, cm, body))
    except (OSError, KeyError) as e:                        # no still, or one without its layers
        notes.append(f"no still figures ({type(e).__name__}: {e})")
    row["notes"] = notes
    return row


def verdicts(pan: dict, static: dict, camera: bool = True) -> list[tuple[str, str, bool]]:
    """(figure, text, passed) per bar of the issue that was measured (``camera``: with the camera's)."""
    def has(*k):
        return all(x in pan for x in k)
    out = []
    if camera and has("rot_max"):
        out.append(("rotation error (deg)", f"max {pan['rot_max']:.3f} (frame {pan['rot_worst_frame']}), median "
                    f"{pan['rot_median']:.3f}; bar max < 0.5", pan["rot_max"] < 0.5))
        out.append(("focal error (%)", f"max {pan['focal_max']:.2f} (frame {pan['focal_worst_frame']}); bar < 2",
                    pan["focal_max"] < 2))
    if has("path"):
        r = pan["path"] / pan["path_truth"]
        out.append(("path length (m)", f"fit {pan['path']:.2f} / truth {pan['path_truth']:.2f} = {r:.3f} (net "
                    f"{pan['net']:.2f} / {pan['net_truth']:.2f}); bar within 10%", abs(r - 1) <= 0.10))
        out.append(("straightness", f"fit {pan['straight']:.4f} vs truth {pan['straight_truth']:.4f}; bar fit <= "
                    "truth + 0.02", pan["straight"] <= pan["straight_truth"] + 0.02))
    if has("mpjpe") and "mpjpe" in static:
        r = pan["mpjpe"] / static["mpjpe"]
        out.append(("MPJPE (mm)", f"panning {pan['mpjpe']:.1f} / static {static['mpjpe']:.1f} = {r:.3f}; bar <= 1.10",
                    r <= 1.10))
    if has("agreement") and "agreement" in static:
        d = pan["agreement"] - static["agreement"]
        out.append(("front/behind", f"panning {pan['agreement']:.3f} ({pan['pixels']} px) / static "
                    f"{static['agreement']:.3f} ({static['pixels']} px), difference {d:+.3f}; bar >= -0.03",
                    d >= -0.03))
    return out


def print_rows(rows: dict) -> None:
    """The clips' figures side by side, then the notes."""
    keys = ["kind", "reference", "rot_max", "rot_median", "focal_max", "path", "path_truth", "net", "net_truth",
            "straight", "straight_truth", "height", "height_truth", "mpjpe", "pa_mpjpe", "agreement", "pixels"]
    print(f"\n{'figure':16}" + "".join(f" {name:>12}" for name in rows))
    for k in keys:
        cells = []
        for name in rows:
            v = rows[name].get(k, "n/a")
            cells.append(f"{v:12.4f}" if isinstance(v, float) else f"{v!s:>12}")
        print(f"{k:16} " + " ".join(cells))
    for name, r in rows.items():
        for n in r["notes"]:
            print(f"{name}: {n}")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--frames", type=int, default=90, help="frames of the walk (30 fps)")
    ap.add_argument("--size", default="1280x720", help="clip size WxH px")
    ap.add_argument("--parts", default="arms")
    ap.add_argument("--workdir", default=None, help="parent folder of the clips' work folders (kept)")
    ap.add_argument("--keep", action="store_true", help="keep the temporary work folders")
    ap.add_argument("--reuse", action="store_true", help="reuse the clips and runs already in --workdir")
    ap.add_argument("--no-true-camera", action="store_true", help="skip the run with the known camera")
    a = ap.parse_args()
    from mosculp.body.model import Body
    from mosculp.testing.panning import make_panning_clip, panning_scenes, truth_summary

    W, H = (int(v) for v in a.size.lower().split("x"))
    root = Path(a.workdir) if a.workdir else Path(tempfile.mkdtemp(prefix="moving_camera_"))
    body = Body("cpu")
    rows = {}
    scenes = None
    for name in ("panning", "static"):
        wd = root / name
        t0 = time.perf_counter()
        if not (a.reuse and (wd / "clip.mp4").exists()):
            scenes = scenes or panning_scenes(body, a.frames, W, H)
            make_panning_clip(wd / "clip.mp4", *scenes[name], body)
        t1 = time.perf_counter()
        if not (a.reuse and (wd / "body.npz").exists()):
            r = run(wd / "clip.mp4", wd, a.parts)
            if r.returncode:
                print(f"{name}: mosculp run failed: {r.stderr.strip()[-400:]}")
        t2 = time.perf_counter()
        print(f"{name}: {truth_summary(wd)}; clip {t1 - t0:.0f} s, `mosculp run` {t2 - t1:.0f} s ({wd})", flush=True)
        rows[name] = evaluate(wd, body)
    if not a.no_true_camera and (root / "panning" / "camera.npz").exists():
        rows["true camera"] = evaluate(true_camera_run(root / "panning", a.parts, a.reuse), body)
    print_rows(rows)
    for name in [n for n in rows if n != "static"]:
        print(f"\n{name}:")
        for label, text, ok in verdicts(rows[name], rows["static"], name != "true camera"):
            print(f"{'PASS' if ok else 'FAIL'}  {label}: {text}")
    if not (a.workdir or a.keep):
        shutil.rmtree(root, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
