"""A real clip filmed by a panning camera through `mosculp run` (issue 25): does the sculpture live in
the world? Default clip: ``../shared/data/clips/run_track_panning.mp4`` (a runner on an indoor
track, the camera turning to follow her).

Checks, from the work folder's artifacts:

- the camera: ``track.json``'s kind (rotating), its pan over the clip (deg) and focal (px);
- the world path: the pelvis's displacement in the world over the clip (m, on the floor plane),
  bar > 3 m (a body running on the spot would give well under 1 m), and its path length;
- the panorama: ``still.png`` is wider than a frame and holds every frame's fitted keypoints
  (share of them inside the canvas, bar 1.0);
- the sculpture stays on the track: background corners tracked through the video by pyramidal
  KLT (outside the dilated person masks, forward-backward checked, independent of the
  estimator), from each of a few anchor frames to every later frame, against where the
  recovered cameras put the same world ray: ``|KLT(t) - H_t H_k^-1 x_k|`` px at the video's
  output size. Anything drawn through those cameras (the growing video's sculpture) moves with
  the background by this much; bar: median over points and frames <= 3 px (p95 printed).

    python benchmarks/panning_clip.py [--clip PATH] [--workdir DIR] [--end N] [--no-run]
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

import numpy as np

from mosculp.testing.data import SHARED_DATA

CLIP = SHARED_DATA / "clips" / "run_track_panning.mp4"
MIN_DISPLACEMENT_M = 3.0
MAX_DRIFT_PX = 3.0
L_HIP, R_HIP = 11, 12                   # COCO-23


def world_pelvis(fit) -> np.ndarray:
    """(T, 3) pelvis in the fit's world (m, floor z = 0)."""
    P = (fit.keypoints3d[:, L_HIP] + fit.keypoints3d[:, R_HIP]) / 2
    return P @ fit.world_from_camera[:3, :3].T + fit.world_from_camera[:3, 3]


def frame_homographies(fit, size: tuple[int, int]) -> np.ndarray:
    """(T, 3, 3) video output px of frame t -> reference output px (identity for a static camera)."""
    from mosculp.render.panorama import frame_intrinsics, frame_to_reference
    cam = fit.camera
    sx, sy = size[0] / cam.width, size[1] / cam.height
    K = cam.K.copy()
    K[0] *= sx
    K[1] *= sy
    if not fit.moving_camera:
        return np.repeat(np.eye(3)[None], fit.num_frames, 0)
    return frame_to_reference(K, frame_intrinsics(K, fit.camera_focal, sx, sy), fit.camera_rotation)


def homography_predictor(Hs: np.ndarray):
    """A :func:`klt_drift` predictor from (T, 3, 3) frame px -> reference px homographies."""
    def predict(k: int, t: int, p: np.ndarray):
        M = np.linalg.inv(Hs[t]) @ Hs[k]                                  # anchor frame px -> frame t px
        q = np.concatenate([p, np.ones((len(p), 1))], 1) @ M.T
        return q[:, :2] / q[:, 2:3], np.ones(len(p), bool)
    return predict


def floor_predictor(fit, size: tuple[int, int], reach: float = 2.0):
    """A :func:`klt_drift` predictor for a camera that travels: an anchor point is lifted onto the
    fitted floor through its frame's camera (rotation, focal, centre) and projected through frame
    t's. Only points on the floor within ``reach`` times the person's distance of the camera count
    (the floor the sculpture stands on; a wall's foot would lift past the wall)."""
    from mosculp.render.panorama import frame_intrinsics
    cam = fit.camera
    sx, sy = size[0] / cam.width, size[1] / cam.height
    K = cam.K.copy()
    K[0] *= sx
    K[1] *= sy
    Ks = frame_intrinsics(K, fit.camera_focal, sx, sy)
    n, d = fit.floor[:3], float(fit.floor[3])
    pel = (fit.keypoints3d[:, L_HIP] + fit.keypoints3d[:, R_HIP]) / 2

    def predict(k: int, t: int, p: np.ndarray):
        Rk, ck = np.asarray(fit.camera_rotation[k], np.float64), fit.frame_centre(k)
        rays = np.concatenate([p, np.ones((len(p), 1))], 1) @ np.linalg.inv(Ks[k]).T @ Rk   # R^T K^-1 x, rows
        lam = -(n @ ck + d) / (rays @ n)
        X = ck + lam[:, None] * rays
        ok = (lam > 0) & (np.linalg.norm(X - ck, axis=1) < reach * np.linalg.norm(pel[k] - ck))
        Rt, ct = np.asarray(fit.camera_rotation[t], np.float64), fit.frame_centre(t)
        q = (X - ct) @ Rt.T @ Ks[t].T
        return q[:, :2] / q[:, 2:3], ok & (q[:, 2] > 0)
    return predict


def klt_drift(video: str, start: int, masks, predict, T: int, size: tuple[int, int], anchors: int = 4,
              max_corners: int = 300) -> np.ndarray:
    """(n,) px: per tracked background point and frame after its anchor, the distance between its
    KLT position and where the recovered cameras put it (``predict(anchor, t, points)`` -> (points
    (n, 2) px in frame t, which of them count); see the module docstring), over ``T`` frames."""
    import cv2

    from mosculp.video import iter_frames
    anchor_ts = set(np.linspace(0, T - 1, anchors + 1)[:-1].round().astype(int).tolist())
    tracks: list[dict] = []                     # each: anchor t, anchor points (n, 2), current points, alive
    errs, prev = [], None
    k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (31, 31))
    for t, img in enumerate(iter_frames(video, start, start + T)):
        g = cv2.cvtColor(cv2.resize(img, size, interpolation=cv2.INTER_AREA), cv2.COLOR_RGB2GRAY)
        free = (~cv2.dilate(masks(t).astype(np.uint8), k).astype(bool)).astype(np.uint8) * 255
        if prev is not None:
            for tr in tracks:
                if not len(tr["p"]):
                    continue
                p1, st, _ = cv2.calcOpticalFlowPyrLK(prev, g, tr["p"], None, winSize=(21, 21), maxLevel=3)
                p0, st2, _ = cv2.calcOpticalFlowPyrLK(g, prev, p1, None, winSize=(21, 21), maxLevel=3)
                ok = (st[:, 0] == 1) & (st2[:, 0] == 1) & (np.linalg.norm(p0 - tr["p"], axis=-1)[:, 0] < 0.5)
                inside = (p1[:, 0, 0] > 0) & (p1[:, 0, 1] > 0) & (p1[:, 0, 0] < size[0] - 1) & (p1[:, 0, 1] < size[1] - 1)
                ok &= inside
                ok[ok] &= free[p1[ok, 0, 1].astype(int), p1[ok, 0, 0].astype(int)] > 0
                tr["p"], tr["a"] = p1[ok], tr["a"][ok]
                q, use = predict(tr["t"], t, tr["a"][:, 0].astype(np.float64))
                errs.append(np.linalg.norm(q - tr["p"][:, 0], axis=1)[use])
        if t in anchor_ts:
            c = cv2.goodFeaturesToTrack(g, max_corners, 0.01, 12, mask=free)
            if c is not None:
                c = c.astype(np.float32)
                tracks.append({"t": t, "a": c.copy(), "p": c})
        prev = g
    return np.concatenate(errs) if errs else np.zeros(0)


def check(wd: Path, clip: str) -> list[tuple[str, bool | None, str]]:
    """The checks of one work folder: (name, pass or None for info, text)."""
    import cv2

    from mosculp.keypoints.detections import Detections
    from mosculp.workdir import WorkDir
    w = WorkDir(wd)
    fit = w.load_body()
    track = json.loads(w.track_json.read_text())
    render = json.loads(w.render_json.read_text())
    cam = track.get("camera", {})
    rows = [("camera", None, f"kind {cam.get('kind', 'static')}; notes {cam.get('notes', [])}")]
    if fit.moving_camera:
        ang = np.degrees(np.arccos(np.clip((np.trace(fit.camera_rotation, axis1=1, axis2=2) - 1) / 2, -1, 1)))
        rows.append(("pan", None, f"{ang.max():.1f} deg from the reference at most; focal "
                                  f"{fit.camera_focal.min():.0f}-{fit.camera_focal.max():.0f} px"))
    P = world_pelvis(fit)
    disp = float(np.linalg.norm((P[-1] - P[0])[:2]))
    path = float(np.linalg.norm(np.diff(P[:, :2], axis=0), axis=1).sum())
    rows.append(("world path", disp > MIN_DISPLACEMENT_M, f"pelvis displacement {disp:.2f} m (bar > "
                                                         f"{MIN_DISPLACEMENT_M:g}), path {path:.2f} m"))
    still = cv2.imread(str(w.output("still")))
    vw, vh = render["video"]["size"] if "size" in render.get("video", {}) else render["size"]
    pano = render["still"].get("panorama")
    inside = 1.0
    if pano:
        Kp = np.array(pano["K"])
        X = fit.keypoints3d.reshape(-1, 3)
        u = X @ Kp.T
        u = u[:, :2] / u[:, 2:3]
        inside = float(((u >= 0) & (u < np.array(pano["size"]))).all(1).mean())
    rows.append(("panorama", bool(pano) and inside >= 1.0,
                 f"still {still.shape[1]}x{still.shape[0]} vs frames {vw}x{vh}; keypoints inside {inside:.3f}"))
    det = Detections.load(w.detections)
    masks = lambda t: det.person_mask(t + fit.start - det.start, size=(vw, vh))  # noqa: E731
    if fit.camera_centre is not None:
        rows.append(("camera travel", None, f"{np.linalg.norm(np.diff(fit.camera_centre, axis=0), axis=1).sum():.2f} m "
                                            f"from the resting feet"))
        predict, what = floor_predictor(fit, (vw, vh)), "floor drift under the recovered travelling cameras"
    else:
        predict, what = homography_predictor(frame_homographies(fit, (vw, vh))), "background drift under the recovered cameras"
    e = klt_drift(clip, int(track.get("start", fit.start)), masks, predict, fit.num_frames, (vw, vh))
    rows.append(drift_row("sticks to the track", what, e))
    return rows


def drift_row(name: str, what: str, e: np.ndarray, where: str = "") -> tuple[str, bool, str]:
    """A check row of point drifts ``e`` (px): passes when their median is at most MAX_DRIFT_PX."""
    med = float(np.median(e)) if len(e) else float("nan")
    p95 = float(np.percentile(e, 95)) if len(e) else float("nan")
    return (name, med <= MAX_DRIFT_PX, f"{what}: median {med:.2f} px, p95 {p95:.2f} px over {len(e)} point-frames"
            f"{where} (bar median <= {MAX_DRIFT_PX:g})")


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--clip", default=str(CLIP))
    ap.add_argument("--workdir", default="/tmp/mosculp_panning")
    ap.add_argument("--end", type=int, default=None, help="last frame (default: the whole clip)")
    ap.add_argument("--no-run", action="store_true", help="check the work folder as it is")
    a = ap.parse_args()
    if not Path(a.clip).exists():
        print(f"panning_clip: {a.clip} not found")
        return 2
    wd = Path(a.workdir)
    if not a.no_run:
        cmd = [sys.executable, "-m", "mosculp.cli", "run", a.clip, "-o", str(wd), "-q"]
        cmd += ["--end", str(a.end)] if a.end else []
        r = subprocess.run(cmd)
        if r.returncode:
            return r.returncode
    rows = check(wd, a.clip)
    for name, ok, text in rows:
        print(f"{'info' if ok is None else 'PASS' if ok else 'FAIL'}  {name}: {text}")
    return 0 if all(ok is not False for _, ok, _ in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
