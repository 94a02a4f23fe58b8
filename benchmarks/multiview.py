"""A real 3D reference for the monocular fit (issue 22, point 1): one take filmed by 4
synchronised, calibrated cameras (``../shared/data/multiview/pose2sim_single``).

1. Each view is tracked with our tracker (``mosculp track``, cached in ``--work``).
2. The keypoints are triangulated robustly: per joint and frame, the largest set of at least
   2 views whose DLT point reprojects within ``--gate`` px in every one of them (ties: the
   smaller mean error); the triangulation's own reprojection error is printed.
3. The monocular pipeline's fit of ``cam01`` alone (``mosculp fit``) is compared with the
   triangulated joints in cam01's camera frame: MPJPE and PA-MPJPE, per-joint depth error
   relative to the pelvis, the ordinal depth accuracy of the limb pairs that decide
   occlusion (each wrist, elbow, knee and ankle against the torso and against each other), and
   the body's size against the reference's (its limb and trunk segments summed: the height prior),
   and the fitted floor's roll and pitch against the calibrated camera's.

The calibration (Qualisys ``.qca.txt``): per camera a rotation r11..r33 and a position x, y, z in
mm, intrinsics in sensor sub-pixel units (1/64 px) and radial/tangential distortion. Which way
the rotation maps and where the image origin sits is not written in the file; the benchmark tries
the 8 readings (rotation or its transpose, with or without the camera's y/z flip, the principal
point from the top or the bottom) and keeps the one whose triangulation reprojects best, and
prints every reading's error.

    python benchmarks/multiview.py [--work /tmp/mosculp_multiview] [--gate 20]
"""
from __future__ import annotations

import argparse
import itertools
import subprocess
import sys
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mosculp.body.model import COCO23
from mosculp.keypoints.skeleton import JOINT
from mosculp.testing.data import SHARED_DATA

TAKE = SHARED_DATA / "multiview" / "pose2sim_single"
VIEWS = ("cam01", "cam02", "cam03", "cam04")
#: the joints compared (BlazePose names that are also COCO23 names)
NAMES = [n for n in COCO23 if n in JOINT]
LIMBS = ("left_wrist", "right_wrist", "left_elbow", "right_elbow", "left_knee", "right_knee", "left_ankle",
         "right_ankle")


@dataclass(frozen=True)
class View:
    """One calibrated camera: K (3, 3) px, dist (5,) OpenCV order (k1, k2, p1, p2, k3),
    R (3, 3) and t (3,) m world -> camera (x_cam = R x + t), size (W, H) px."""
    name: str
    K: np.ndarray
    dist: np.ndarray
    R: np.ndarray
    t: np.ndarray
    size: tuple[int, int]

    @property
    def P(self) -> np.ndarray:
        return np.hstack([self.R, self.t[:, None]])


def read_qca(path: Path, transpose: bool, flip: bool, v_from_bottom: bool) -> dict[str, View]:
    """The Qualisys calibration under one reading (see the module's docstring) -> views by name."""
    root = ET.parse(path).getroot()
    out = {}
    F = np.diag([1.0, -1.0, -1.0])
    for cam in root.iter("camera"):
        tr, it, fov = cam.find("transform"), cam.find("intrinsic"), cam.find("fov_video")
        g = lambda e, k: float(e.get(k))  # noqa: E731
        r = np.array([[g(tr, f"r{i}{j}") for j in (1, 2, 3)] for i in (1, 2, 3)])
        C = np.array([g(tr, "x"), g(tr, "y"), g(tr, "z")]) / 1000.0
        W, H = int(g(fov, "right")) - int(g(fov, "left")) + 1, int(g(fov, "bottom")) - int(g(fov, "top")) + 1
        fu, fv = g(it, "focalLengthU") / 64, g(it, "focalLengthV") / 64
        cu, cv = g(it, "centerPointU") / 64 - g(fov, "left"), g(it, "centerPointV") / 64 - g(fov, "top")
        if v_from_bottom:
            cv = H - cv
        R = r.T if transpose else r
        if flip:
            R = F @ R
        K = np.array([[fu, 0, cu], [0, fv, cv], [0, 0, 1.0]])
        dist = np.array([g(it, "radialDistortion1"), g(it, "radialDistortion2"), g(it, "tangentalDistortion1"),
                         g(it, "tangentalDistortion2"), g(it, "radialDistortion3")])
        out[cam.get("serial")] = View(cam.get("serial"), K, dist, R, -R @ C, (W, H))
    return out


def normalised(view: View, px: np.ndarray) -> np.ndarray:
    """(N, 2) distorted px -> (N, 2) undistorted normalised image coordinates."""
    import cv2
    ok = np.isfinite(px).all(-1)
    out = np.full(px.shape, np.nan)
    if ok.any():
        out[ok] = cv2.undistortPoints(px[ok].reshape(-1, 1, 2).astype(np.float64), view.K, view.dist).reshape(-1, 2)
    return out


def dlt(Ps: list[np.ndarray], xs: np.ndarray) -> np.ndarray:
    """Linear triangulation: (3, 4) normalised projections and (n, 2) normalised points -> (3,)."""
    A = np.concatenate([np.stack([x[0] * P[2] - P[0], x[1] * P[2] - P[1]]) for P, x in zip(Ps, xs)])
    _, _, vt = np.linalg.svd(A)
    X = vt[-1]
    return X[:3] / X[3]


def project(view: View, X: np.ndarray) -> np.ndarray:
    """(N, 3) world m -> (N, 2) distorted px (inf behind the camera)."""
    import cv2
    Xc = X @ view.R.T + view.t
    px = cv2.projectPoints(X.reshape(-1, 1, 3), cv2.Rodrigues(view.R)[0], view.t, view.K, view.dist)[0].reshape(-1, 2)
    return np.where(Xc[:, 2:3] > 0, px, np.inf)


def triangulate(views: list[View], kps: list[np.ndarray], conf: list[np.ndarray], gate_px: float,
                min_conf: float = 0.3) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per view (T, J, 2) px and (T, J) confidence -> (X (T, J, 3) world m, NaN where fewer than 2
    views agree; err (T, J) mean reprojection px of the views used; n (T, J) views used)."""
    T, J = kps[0].shape[:2]
    X, err, nv = np.full((T, J, 3), np.nan), np.full((T, J), np.nan), np.zeros((T, J), int)
    norm = [normalised(v, k.reshape(-1, 2)).reshape(T, J, 2) for v, k in zip(views, kps)]
    subsets = [s for n in range(len(views), 1, -1) for s in itertools.combinations(range(len(views)), n)]
    for t in range(T):
        for j in range(J):
            have = {i for i in range(len(views)) if np.isfinite(kps[i][t, j]).all() and conf[i][t, j] >= min_conf}
            best = None
            for s in subsets:
                if not set(s) <= have or (best is not None and len(s) < len(best[0])):
                    continue
                P = dlt([views[i].P for i in s], np.array([norm[i][t, j] for i in s]))
                e = np.array([np.linalg.norm(project(views[i], P[None])[0] - kps[i][t, j]) for i in s])
                if e.max() < gate_px and (best is None or e.mean() < best[2]):
                    best = (s, P, e.mean())
            if best is not None:
                X[t, j], err[t, j], nv[t, j] = best[1], best[2], len(best[0])
    return X, err, nv


def load_views(work: Path) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Each view tracked (``mosculp track``, cached) -> per view (T, 33, 2) px and (T, 33) confidence."""
    from mosculp.workdir import WorkDir
    kps, conf = [], []
    for name in VIEWS:
        wd = WorkDir(work / name)
        if not wd.keypoints.exists():
            subprocess.run([sys.executable, "-m", "mosculp.cli", "track", str(TAKE / "videos" / f"{name}.mp4"),
                            "-o", str(wd.root), "--no-overlay", "-q"], check=True)
        tr = wd.load_track()
        kps.append(tr.keypoints.astype(np.float64))
        conf.append(tr.confidence.astype(np.float64))
    return kps, conf


def best_reading(kps, conf, gate_px: float, frames: np.ndarray) -> tuple[dict[str, View], list[tuple]]:
    """The calibration reading whose triangulation (on ``frames``) reprojects best -> (views, table)."""
    path = TAKE / "calibration" / "Calib.qca.txt"
    table = []
    for tr, fl, vb in itertools.product((False, True), (False, True), (False, True)):
        views = read_qca(path, tr, fl, vb)
        vs = [views[n] for n in VIEWS]
        X, err, nv = triangulate(vs, [k[frames] for k in kps], [c[frames] for c in conf], 1e9)
        ok = np.isfinite(err)
        table.append(((tr, fl, vb), float(np.nanmedian(err)) if ok.any() else np.inf, views))
    table.sort(key=lambda r: r[1])
    return table[0][2], table


def monocular_fit(work: Path, *flags: str) -> "object":
    """cam01's fit by the monocular pipeline (``mosculp fit`` on its track, cached; ``flags``:
    more of the command's options, fitted in a folder of its own beside cam01's)."""
    import shutil

    from mosculp.workdir import WorkDir
    wd = WorkDir(work / "cam01")
    if flags:
        alt = WorkDir(work / ("cam01" + "".join(f.replace("-", "_") for f in flags)))
        alt.make()
        for f in ("detections.npz", "detections.json", "track.json", "keypoints.npz", "camera.npz"):
            if (wd.root / f).exists() and not (alt.root / f).exists():
                shutil.copy(wd.root / f, alt.root / f)
        wd = alt
    if not wd.body.exists():
        subprocess.run([sys.executable, "-m", "mosculp.cli", "fit", str(wd.root), "-q", *flags], check=True)
    return wd.load_body()


def depth_scores(P: np.ndarray, G: np.ndarray, min_gap_m: float = 0.05) -> dict:
    """P, G (T, J, 3) camera-frame joints in :data:`NAMES` order (fit / reference, NaN where the
    reference is missing) -> per-joint rms depth error relative to the pelvis (mm) and the
    ordinal depth accuracy of the limb pairs (limb joint vs torso, limb joint vs limb joint),
    counting only pairs the reference separates by more than ``min_gap_m``."""
    ix = {n: i for i, n in enumerate(NAMES)}
    pel = lambda X: (X[:, ix["left_hip"], 2] + X[:, ix["right_hip"], 2]) / 2  # noqa: E731
    torso = lambda X: X[:, [ix[n] for n in ("left_shoulder", "right_shoulder", "left_hip", "right_hip")], 2].mean(1)  # noqa: E731
    dz_p, dz_g = P[..., 2] - pel(P)[:, None], G[..., 2] - pel(G)[:, None]
    per_joint = {n: float(np.sqrt(np.nanmean((dz_p[:, i] - dz_g[:, i]) ** 2)) * 1000) for n, i in ix.items()}
    pairs = [(a, "torso") for a in LIMBS] + list(itertools.combinations(LIMBS, 2))
    agree = {"vs_torso": [], "limb_limb": []}
    for a, b in pairs:
        za_p, za_g = P[:, ix[a], 2], G[:, ix[a], 2]
        zb_p, zb_g = (torso(P), torso(G)) if b == "torso" else (P[:, ix[b], 2], G[:, ix[b], 2])
        gap = za_g - zb_g
        ok = np.isfinite(gap) & (np.abs(gap) > min_gap_m)
        agree["vs_torso" if b == "torso" else "limb_limb"].extend((np.sign(za_p - zb_p)[ok] == np.sign(gap[ok])).tolist())
    return {"depth_rms_mm": per_joint, "ordinal_vs_torso": float(np.mean(agree["vs_torso"])),
            "ordinal_limb_limb": float(np.mean(agree["limb_limb"])),
            "ordinal_pairs": len(agree["vs_torso"]) + len(agree["limb_limb"])}


def pose_scores(P: np.ndarray, G: np.ndarray) -> dict:
    """MPJPE (pelvis-aligned) and PA-MPJPE (per-frame similarity) in mm over the joints and
    frames the reference has (frames with all of them only, for the Procrustes)."""
    from mosculp.testing.fit_metrics import procrustes
    ix = {n: i for i, n in enumerate(NAMES)}
    pel = lambda X: (X[:, ix["left_hip"]] + X[:, ix["right_hip"]])[:, None] / 2  # noqa: E731
    e = np.linalg.norm((P - pel(P)) - (G - pel(G)), axis=-1)
    full = np.isfinite(G).all((1, 2))
    pa = np.linalg.norm(procrustes(P[full], G[full]) - G[full], axis=-1).mean() * 1000 if full.any() else np.nan
    return {"mpjpe_mm": float(np.nanmean(e) * 1000), "pa_mpjpe_mm": float(pa), "frames_full": int(full.sum())}


#: the limb and trunk segments whose summed length compares the fitted body's size with the reference's
SEGMENTS = [(f"{s}_{a}", f"{s}_{b}") for s in ("left", "right")
            for a, b in (("shoulder", "elbow"), ("elbow", "wrist"), ("hip", "knee"), ("knee", "ankle"), ("shoulder", "hip"))]


def size_ratio(P: np.ndarray, G: np.ndarray) -> float:
    """(T, J, 3) fitted and reference joints (NAMES order, m) -> the median over frames of the fit's
    summed :data:`SEGMENTS` lengths over the reference's (1: the same size; frames where the
    reference lacks a joint are left out). One camera cannot see the size; this says how far
    the fit's assumed height is from this person's."""
    ix = {n: i for i, n in enumerate(NAMES)}
    def total(X):
        return sum(np.linalg.norm(X[:, ix[a]] - X[:, ix[b]], axis=-1) for a, b in SEGMENTS)
    r = total(P) / total(G)
    return float(np.nanmedian(r))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--work", type=Path, default=Path("/tmp/mosculp_multiview"), help="work folders of the views")
    ap.add_argument("--gate", type=float, default=20.0, help="reprojection gate of a view, px")
    a = ap.parse_args()
    if not TAKE.exists():
        print(f"skipped: {TAKE} is absent")
        return 0
    kps, conf = load_views(a.work)
    T = min(len(k) for k in kps)
    kps, conf = [k[:T] for k in kps], [c[:T] for c in conf]
    views, table = best_reading(kps, conf, a.gate, np.arange(0, T, 10))
    print("calibration readings (transpose, flip y/z, principal point from the bottom): median 4-view reprojection px")
    for (tr, fl, vb), e, _ in table:
        print(f"  {tr!s:5} {fl!s:5} {vb!s:5}  {e:10.2f}")
    vs = [views[n] for n in VIEWS]
    X, err, nv = triangulate(vs, kps, conf, a.gate)
    ok = np.isfinite(err)
    print(f"triangulation: {ok.mean():.1%} of joint-frames with >= 2 views within {a.gate:g} px; reprojection "
          f"mean {np.nanmean(err):.2f} px, median {np.nanmedian(err):.2f}, 95th {np.nanpercentile(err, 95):.2f}; "
          f"views used {', '.join(f'{k}: {(nv == k).sum()}' for k in (2, 3, 4))}")
    fit = monocular_fit(a.work)
    from mosculp.body.model import KP
    c1 = views["cam01"]
    sel = [JOINT[n] for n in NAMES]
    G = X[:, sel] @ c1.R.T + c1.t                                       # reference in cam01's frame, m
    P = fit.keypoints3d[:T, [KP[n] for n in NAMES]].astype(np.float64)
    s = pose_scores(P, G)
    d = depth_scores(P, G)
    print(f"monocular cam01 vs the triangulated reference ({s['frames_full']} frames with every joint): "
          f"MPJPE {s['mpjpe_mm']:.1f} mm, PA-MPJPE {s['pa_mpjpe_mm']:.1f} mm; body size fit / reference "
          f"{size_ratio(P, G):.3f} (limb and trunk segments summed)")
    print(f"ordinal depth accuracy (pairs apart > 5 cm in the reference, {d['ordinal_pairs']} pair-frames): "
          f"limb joint vs torso {d['ordinal_vs_torso']:.3f}, limb joint vs limb joint {d['ordinal_limb_limb']:.3f}")
    print("depth error relative to the pelvis, rms mm: "
          + ", ".join(f"{n} {v:.0f}" for n, v in d["depth_rms_mm"].items() if n in LIMBS or n == "nose"))
    print(floor_report(fit.floor, c1))
    alone = monocular_fit(a.work, "--no-scene-lines")
    P = alone.keypoints3d[:T, [KP[n] for n in NAMES]].astype(np.float64)
    print(f"the same fit with the floor from the body alone (--no-scene-lines): MPJPE {pose_scores(P, G)['mpjpe_mm']:.1f} "
          f"mm; {floor_report(alone.floor, c1)}")
    return 0


def floor_report(floor: np.ndarray, view: View) -> str:
    """The fitted floor's roll and pitch (cam01's frame) against the calibration's: the
    calibration's world Z is up (the four cameras stand 1.7-2.1 m above Z = 0 and look down
    18-25 deg); its height is not compared (the man stands on a raised platform)."""
    from mosculp.body.floor import floor_angles
    up = view.R @ np.array([0.0, 0.0, 1.0])
    (r0, p0), (r1, p1) = floor_angles(np.array([*up, 0.0])), floor_angles(np.asarray(floor, np.float64))
    tilt = np.degrees(np.arccos(np.clip(up @ np.asarray(floor[:3], np.float64), -1, 1)))
    return (f"floor: fitted roll {r1:+.1f} / pitch {p1:+.1f} deg, calibrated {r0:+.1f} / {p0:+.1f}; "
            f"the normals {tilt:.1f} deg apart")


if __name__ == "__main__":
    sys.exit(main())
