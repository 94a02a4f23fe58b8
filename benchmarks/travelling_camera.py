"""A camera that travels with the person (issue 25): ground-plane odometry
(:mod:`mosculp.camera.travel`) on a fitted clip, measured.

Reads a work folder fitted with a static camera (``mosculp run CLIP -o DIR --camera static`` or
``mosculp track`` + ``mosculp fit``): its body in each frame's camera, its floor (from the feet),
its person masks. Floor corners in front of the person (below the lowest row of the person's
mask, outside the dilated mask) are followed and each frame's pose solved; then:

1. the camera: its travel (m, on the floor) over the clip, its path length, its turn (deg), and its
   direction against the runner's;
2. the runner's world path: the pelvis of each frame's camera-frame body moved to the world by the
   poses: displacement (bar > 3 m with ``--min-travel 3``), path length, straightness
   (displacement / path length) and largest sideways deviation from the straight line (m);
3. drift: floor corners followed by an independent KLT (other window, pyramid and corner spacing)
   from a few anchor frames to every later frame, against where the recovered poses put the
   anchor's floor point: median and p95 px at 1280 px wide; bar median <= 3 px. Other background
   corners (walls, furniture; depth unknown): triangulated from all their sightings through the
   poses, their reprojection residual (median, p95; printed).

    python benchmarks/travelling_camera.py --workdir DIR [--clip PATH] [--min-travel M] [--max-travel M] [--save NPZ]
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from panning_clip import drift_row  # noqa: E402

SIZE_W = 1280
L_HIP, R_HIP = 11, 12                     # COCO-23
ANCHORS = 4


def frames_and_regions(video: str, start: int, T: int, det, size: tuple[int, int], grow: int = 31):
    """(T, h, w) grey frames at ``size`` and (T, h, w) bool floor regions (below the person mask's lowest
    row + 4 px, outside the mask grown by ``grow`` px), (T, h, w) bool background (outside the grown mask)."""
    import cv2

    from mosculp.video import iter_frames
    k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (grow, grow))
    G, F, B = [], [], []
    for t, img in enumerate(iter_frames(video, start, start + T)):
        G.append(cv2.cvtColor(cv2.resize(img, size, interpolation=cv2.INTER_AREA), cv2.COLOR_RGB2GRAY))
        m = det.person_mask(t + start - det.start, size=size)
        bg = ~cv2.dilate(m.astype(np.uint8), k).astype(bool)
        rows = np.flatnonzero(m.any(1))
        floor = bg.copy()
        floor[: (rows.max() + 4 if len(rows) else 0)] = False
        F.append(floor)
        B.append(bg)
    return np.stack(G), np.stack(F), np.stack(B)


def camera_frame_fit(fit):
    """``(keypoints3d (T, 23, 3) m in each frame's own camera, floor (4,) in frame 0's camera, K (T, 3, 3)
    px at the fit's size)``: as fitted for a static camera; moved out of the reference camera through the
    recorded rotations (and zoom) for one fitted as turning (issue 25)."""
    X = np.asarray(fit.keypoints3d, np.float64)
    Ks = np.stack([fit.frame_camera(k)[0] for k in range(fit.num_frames)])
    floor = np.asarray(fit.floor, np.float64)
    if fit.moving_camera:
        Rc = np.asarray(fit.camera_rotation, np.float64)
        X = np.einsum("tij,tkj->tki", Rc, X)
        floor = np.concatenate([Rc[0] @ floor[:3], floor[3:]])
    return X, floor, Ks


def odometry(fit, frames, regions, keep, size):
    """Poses ``(R (T, 3, 3), t (T, 3) m, floor (4,), K (T, 3, 3), stats dict)`` of frame 0's world, at the
    body's scale (:func:`~mosculp.camera.travel.feet_scale`)."""
    from mosculp.body.floor import CONTACT_OFFSET, FOOT_POINTS
    from mosculp.camera import travel
    T = len(frames)
    X, floor0, K = camera_frame_fit(fit)
    X, K = X[:T], K[:T].copy()
    K[:, 0] *= size[0] / fit.camera.width
    K[:, 1] *= size[1] / fit.camera.height
    t0 = time.perf_counter()
    tracks = travel.track_floor(frames, regions, max_corners=200, quality=0.02, keep=keep)
    t1 = time.perf_counter()
    R0, tt0, inl, lost = travel.chain_poses(tracks, K, floor0)
    t2 = time.perf_counter()
    R, t, floor, res, _ = travel.refine_poses(tracks, K, R0, tt0, floor0, inl)
    t3 = time.perf_counter()
    feet = FOOT_POINTS[0] + FOOT_POINTS[1]
    s = travel.feet_scale(X[:, feet], CONTACT_OFFSET[feet], R, t, floor)
    tilt = np.degrees(np.arccos(np.clip(floor[:3] @ (floor0[:3] / np.linalg.norm(floor0[:3])), -1, 1)))
    C0 = travel.camera_centres(R0, tt0)
    stats = dict(corners=int(tracks.track.max() + 1), observations=len(tracks.frame), lost=int(lost.sum()),
                 inlier_share=float(inl.mean()), chain_travel=float(np.linalg.norm(C0[-1] - C0[0]) * s),
                 refine_median_px=float(np.nanmedian(res)), refine_p95_px=float(np.nanpercentile(res, 95)),
                 floor_tilt_deg=float(tilt), camera_height_m=float(floor[3] * s), scale=s,
                 seconds=dict(track=t1 - t0, chain=t2 - t1, refine=t3 - t2))
    return R, t * s, np.concatenate([floor[:3], [floor[3] * s]]), K, X, stats


def horizontal(P: np.ndarray, up: np.ndarray) -> np.ndarray:
    """(T, 3) world points -> (T, 3) their component along the floor (``up`` removed)."""
    return P - np.outer(P @ up, up)


def path_figures(P: np.ndarray) -> dict:
    """(T, 3) horizontal path (m) -> displacement, path length (of a 5-frame running mean, so a bob
    is not length), straightness and the largest sideways deviation from the end-to-end line (m)."""
    k = 5
    Ps = np.stack([np.convolve(P[:, i], np.ones(k) / k, mode="valid") for i in range(3)], 1) if len(P) > k else P
    disp = float(np.linalg.norm(P[-1] - P[0]))
    length = float(np.linalg.norm(np.diff(Ps, axis=0), axis=1).sum())
    d = (Ps[-1] - Ps[0]) / max(np.linalg.norm(Ps[-1] - Ps[0]), 1e-9)
    off = (Ps - Ps[0]) - np.outer((Ps - Ps[0]) @ d, d)
    return dict(disp=disp, length=length, straight=disp / max(length, 1e-9), side=float(np.linalg.norm(off, axis=1).max()),
                vec=P[-1] - P[0])


def follow_from_anchors(frames, starts, keep, anchors: int = ANCHORS, max_corners: int = 300):
    """Independent KLT (15 px windows, 3 levels, corners 12 px apart): corners of ``starts[a]`` (h, w) bool
    at each of ``anchors`` anchor frames, followed forward while there-and-back agrees within 0.5 px and
    they stay in ``keep[t]``; returns a list of (anchor frame, (n, 2) anchor px, {t: ((n,) alive, (n, 2) px)})."""
    import cv2
    lk = dict(winSize=(15, 15), maxLevel=3)
    T = len(frames)
    out = []
    for a in np.linspace(0, T - 1, anchors + 1)[:-1].round().astype(int):
        c = cv2.goodFeaturesToTrack(frames[a], max_corners, 0.005, 12, mask=starts[a].astype(np.uint8) * 255)
        if c is None:
            continue
        p, alive, seen = c.astype(np.float32), np.ones(len(c), bool), {}
        for t in range(a + 1, T):
            p1, st, _ = cv2.calcOpticalFlowPyrLK(frames[t - 1], frames[t], p, None, **lk)
            p0, st2, _ = cv2.calcOpticalFlowPyrLK(frames[t], frames[t - 1], p1, None, **lk)
            ok = (st[:, 0] == 1) & (st2[:, 0] == 1) & (np.linalg.norm(p0 - p, axis=-1)[:, 0] < 0.5)
            h, w = frames[t].shape
            xi, yi = np.round(p1[:, 0, 0]).astype(int), np.round(p1[:, 0, 1]).astype(int)
            inside = (xi >= 0) & (yi >= 0) & (xi < w) & (yi < h)
            ok &= inside
            ok[ok] &= keep[t][yi[ok], xi[ok]]
            alive &= ok
            p = p1
            if not alive.any():
                break
            seen[t] = (alive.copy(), p1[:, 0].astype(np.float64) + 0.5)
        out.append((int(a), c[:, 0].astype(np.float64) + 0.5, seen))
    return out


def floor_drift(follows, K, R, t, floor) -> np.ndarray:
    """(n,) px: each followed floor corner's KLT position against the projection of its anchor's floor
    point through frame t's pose (``K`` (T, 3, 3)), over all corners and frames after their anchor."""
    from mosculp.camera import travel
    errs = []
    for a, xy, seen in follows:
        X = travel.intersect_floor(xy, K[a], R[a], t[a], floor)
        for f, (alive, p) in seen.items():
            e = np.linalg.norm(travel.project(X, K[f], R[f], t[f]) - p, axis=1)[alive]
            errs.append(e[np.isfinite(e)])
    return np.concatenate(errs) if errs else np.zeros(0)


def triangulated_drift(follows, K, R, t, min_frames: int = 15) -> np.ndarray:
    """(n,) px: background corners of unknown depth, each triangulated (linear least squares) from all its
    sightings through the poses (``K`` (T, 3, 3)), and its reprojection residual in each of them (inf where
    the point lands behind the camera)."""
    from mosculp.camera import travel
    errs = []
    for a, xy, seen in follows:
        obs = {a: (np.ones(len(xy), bool), xy)} | seen
        fr = sorted(obs)
        alive = np.stack([obs[f][0] for f in fr])                         # (F, n)
        pts = np.stack([obs[f][1] for f in fr])                           # (F, n, 2)
        P = np.stack([K[f] @ np.concatenate([R[f], t[f][:, None]], 1) for f in fr])   # (F, 3, 4)
        for j in np.flatnonzero(alive.sum(0) >= min_frames):
            fs = np.flatnonzero(alive[:, j])
            A = np.concatenate([pts[fs, j, 0:1] * P[fs, 2] - P[fs, 0], pts[fs, j, 1:2] * P[fs, 2] - P[fs, 1]])
            X = np.linalg.svd(A)[2][-1]
            if abs(X[3]) < 1e-9:
                continue
            X = X[:3] / X[3]
            e = np.array([np.linalg.norm(travel.project(X[None], K[fr[f]], R[fr[f]], t[fr[f]])[0] - pts[f, j])
                          for f in fs])
            errs.append(np.where(np.isfinite(e), e, np.inf))          # behind a camera: a miss
    return np.concatenate(errs) if errs else np.zeros(0)


def measure(workdir: Path, clip: str | None, end: int | None):
    """All the figures of one work folder: a list of (name, pass/None, text)."""
    from mosculp.camera import travel
    from mosculp.keypoints.detections import Detections
    from mosculp.workdir import WorkDir
    w = WorkDir(workdir)
    fit = w.load_body()
    track = json.loads(w.track_json.read_text())
    video = clip or track["video"]
    T = fit.num_frames if end is None else min(end, fit.num_frames)
    size = (SIZE_W, int(round(SIZE_W * fit.camera.height / fit.camera.width)))
    det = Detections.load(w.detections)
    frames, regions, bg = frames_and_regions(video, fit.start, T, det, size)
    R, t, floor, K, Xcam, st = odometry(fit, frames, regions, bg, size)
    up = floor[:3]
    C = travel.camera_centres(R, t)
    cam = path_figures(horizontal(C, up))
    ang = np.degrees(np.arccos(np.clip((np.trace(R, axis1=1, axis2=2) - 1) / 2, -1, 1)))
    rows = [("odometry", None, f"{st['corners']} floor corners, {st['observations']} sightings, inliers "
                               f"{st['inlier_share']:.2f}, lost frames {st['lost']}; refined residual median "
                               f"{st['refine_median_px']:.2f} px, p95 {st['refine_p95_px']:.2f}; travel before the refinement "
                               f"{st['chain_travel']:.2f} m; floor re-tilted "
                               f"{st['floor_tilt_deg']:.2f} deg; feet scale {st['scale']:.3f}; camera height "
                               f"{st['camera_height_m']:.2f} m; seconds " +
                               ", ".join(f"{k} {v:.1f}" for k, v in st["seconds"].items()))]
    rows.append(("camera travel", None, f"{cam['disp']:.2f} m over {T} frames (path {cam['length']:.2f} m, "
                                        f"straightness {cam['straight']:.3f}); turn up to {ang.max():.2f} deg"))
    Xc = (Xcam[:, L_HIP] + Xcam[:, R_HIP]) / 2
    Pw = np.einsum("tji,tj->ti", R, Xc - t)                              # R^T (x - t): the world
    run = path_figures(horizontal(Pw, up))
    cosang = cam["vec"] @ run["vec"] / max(np.linalg.norm(cam["vec"]) * np.linalg.norm(run["vec"]), 1e-9)
    rows.append(("camera vs runner", None, f"angle between the camera's and the runner's displacement "
                                           f"{np.degrees(np.arccos(np.clip(cosang, -1, 1))):.1f} deg; ratio "
                                           f"{cam['disp'] / max(run['disp'], 1e-9):.2f}"))
    return rows, dict(R=R, t=t, floor=floor, K=K, run=run, pelvis=Pw, frames=frames, regions=regions, bg=bg, T=T)


def checks(rows, ctx, min_travel: float | None, max_travel: float | None):
    """The PASS/FAIL rows: the runner's world path and the drift."""
    run = ctx["run"]
    text = (f"pelvis displacement {run['disp']:.2f} m, path {run['length']:.2f} m, straightness "
            f"{run['straight']:.3f}, sideways at most {run['side']:.2f} m")
    ok = None if min_travel is None else run["disp"] > min_travel
    rows.append(("runner's world path", ok, text + (f" (bar > {min_travel:g} m)" if min_travel is not None else "")))
    if max_travel is not None:
        from mosculp.camera import travel
        C = travel.camera_centres(ctx["R"], ctx["t"])
        rows.append(("camera at rest", float(np.linalg.norm(C - C[0], axis=1).max()) <= max_travel,
                     f"camera centre at most {np.linalg.norm(C - C[0], axis=1).max():.3f} m from frame 0's "
                     f"(bar <= {max_travel:g} m)"))
    R, t, floor, K = ctx["R"], ctx["t"], ctx["floor"], ctx["K"]
    fl = follow_from_anchors(ctx["frames"], ctx["regions"], ctx["bg"])
    e = floor_drift(fl, K, R, t, floor)
    rows.append(drift_row("floor drift", f"floor corners from {ANCHORS} anchors vs the poses", e, f" at {SIZE_W} px"))
    other = ctx["bg"] & ~ctx["regions"]
    e2 = triangulated_drift(follow_from_anchors(ctx["frames"], other, ctx["bg"]), K, R, t)
    fin = e2[np.isfinite(e2)]
    rows.append(("other background", None,
                 f"triangulated off-floor corners' reprojection: median {np.median(e2) if len(e2) else float('nan'):.2f}"
                 f" px, p95 of the finite {np.percentile(fin, 95) if len(fin) else float('nan'):.2f} px over {len(e2)} "
                 f"point-frames ({1 - len(fin) / max(len(e2), 1):.3f} behind a camera)"))
    return rows


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--workdir", required=True, help="work folder fitted with --camera static")
    ap.add_argument("--clip", default=None, help="the video (default: track.json's)")
    ap.add_argument("--end", type=int, default=None, help="first N frames only")
    ap.add_argument("--min-travel", type=float, default=None, help="bar: the pelvis's world displacement > this, m")
    ap.add_argument("--max-travel", type=float, default=None, help="bar: the camera stays within this of frame 0, m")
    ap.add_argument("--save", default=None, help="write the poses (R, t, floor, K at 1280 px) and paths here (.npz)")
    a = ap.parse_args()
    wd = Path(a.workdir)
    if not (wd / "body.npz").exists():
        print(f"travelling_camera: {wd}/body.npz not found: run `mosculp run CLIP -o {wd} --camera static` first")
        return 2
    rows, ctx = measure(wd, a.clip, a.end)
    if a.save:
        from mosculp.camera import travel
        np.savez(a.save, R=ctx["R"], t=ctx["t"], floor=ctx["floor"], K=ctx["K"], pelvis=ctx["pelvis"],
                 centres=travel.camera_centres(ctx["R"], ctx["t"]))
    rows = checks(rows, ctx, a.min_travel, a.max_travel)
    for name, ok, text in rows:
        print(f"{'info' if ok is None else 'PASS' if ok else 'FAIL'}  {name}: {text}")
    return 0 if all(ok is not False for _, ok, _ in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
