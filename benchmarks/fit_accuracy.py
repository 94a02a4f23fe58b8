"""3D fit accuracy on real mocap seen by a known camera (issue 3).

For each mocap clip (walk, run, dance, hop; ../shared/data/mocap/joints, resampled
to 30 fps): the 12 limb joints are projected through a known 1280x720 camera,
2D noise (sigma 3 px) and 5% dropped keypoints are added, and the body is
fitted. Printed per clip and stage: MPJPE and PA-MPJPE (mm, 12 shared joints,
pelvis-aligned / per-frame similarity-aligned), acceleration error (mm/frame^2,
pelvis-aligned joints) and foot sliding (mm per frame, 3D motion of the fitted
ankle while the true ankle rests on the ground); then per clip the root's depth
(the pelvis's camera z): its range over the clip against the truth's and its rms
error after the one scale that fits it best (the monocular size ambiguity), cm, and
the fitted floor's angle from the true one (deg).

    python benchmarks/fit_accuracy.py [--clips walk,run] [--frames N]
"""
from __future__ import annotations

import argparse
import sys
import time

import numpy as np

from mosculp.body.fit import FitConfig, fit_body
from mosculp.body.model import Body
from mosculp.testing import mocap
from mosculp.testing.fit_metrics import metrics


def root_depth(P: np.ndarray, G: np.ndarray) -> tuple[float, float, float]:
    """(T, 12, 3) fitted and true camera-frame joints (m; COCO's hips at 6 and 7 of the 12) ->
    (the fitted pelvis depth's range m, the true one's, its rms error m after the best scale)."""
    zp, zg = P[:, 6:8, 2].mean(1), G[:, 6:8, 2].mean(1)
    ok = np.isfinite(zp) & np.isfinite(zg)
    zp, zg = zp[ok], zg[ok]
    s = float(zp @ zg / (zp @ zp))
    return float(np.ptp(zp)), float(np.ptp(zg)), float(np.sqrt(np.mean((s * zp - zg) ** 2)))


def floor_angle(floor: np.ndarray, G: np.ndarray, G_world: np.ndarray) -> float:
    """Degrees between the fitted floor's up (camera frame) and the true up: the world's z turned
    into the camera frame by the rotation that best maps the true world joints onto the true
    camera-frame ones (Kabsch)."""
    a = G_world.reshape(-1, 3) - G_world.reshape(-1, 3).mean(0)
    b = G.reshape(-1, 3) - G.reshape(-1, 3).mean(0)
    U, _, Vt = np.linalg.svd(a.T @ b)
    R = (U @ np.diag([1, 1, np.sign(np.linalg.det(U @ Vt))]) @ Vt).T        # camera_from_world
    up = R @ np.array([0.0, 0.0, 1.0])
    return float(np.degrees(np.arccos(np.clip(abs(floor[:3] @ up) / np.linalg.norm(floor[:3]), -1, 1))))


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--clips", default=",".join(mocap.CLIPS))
    ap.add_argument("--frames", type=int, default=0, help="use only the first N frames of each clip")
    ap.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                    help="a FitConfig field to change (numbers), e.g. --set lam_global=0.1; repeatable")
    args = ap.parse_args()
    base = FitConfig()
    changes = {k: type(getattr(base, k))(float(v)) for k, v in (a.split("=", 1) for a in args.set)}
    if changes:
        print(f"FitConfig changes: {changes}")
    if not mocap.DATA.exists():
        print(f"skipped: {mocap.DATA} is absent")
        return 0
    body = Body()
    rows = []
    print(f"{'clip':6} {'frames':>6} {'stage':6} {'MPJPE':>7} {'PA-MPJPE':>9} {'accel':>7} {'slide':>7}  "
          f"{'iters':>5} {'final loss':>11} {'s':>6}")
    for name in args.clips.split(","):
        J, names, fps = mocap.load(name)
        if args.frames:
            J = J[:args.frames]
        trk, X, _ = mocap.synthetic_track(J, names, fps, sigma=3.0, drop=0.05, seed=0)
        ci = mocap.coco_index(names)
        t = time.perf_counter()
        fit = fit_body(trk, FitConfig(window=max(len(J), 300), **changes), body=body)   # one window: both stages kept
        el = time.perf_counter() - t
        for stage, P in (("1", fit.stage1_keypoints3d[:, ci]), ("2", fit.keypoints3d[:, ci])):
            m = metrics(P.astype(np.float64), X, J, fps)
            st = fit.stats["stage" + stage]
            rows.append((name, stage, m))
            print(f"{name:6} {len(J):6d} {stage:6} {m['mpjpe']:7.1f} {m['pa_mpjpe']:9.1f} {m['accel']:7.2f} "
                  f"{m['foot_slide']:7.2f}  {st['iterations']:5d} {st['final_loss']:11.1f} "
                  f"{st['seconds'] if stage == '2' else st['seconds']:6.1f}")
        print(f"       turned around (flip heuristic): {fit.stats['stage1']['turned_around']} of "
              f"{fit.stats['stage1']['ambiguous_frames']} ambiguous frames; total {el:.1f} s")
        zr, zt, zerr = root_depth(fit.keypoints3d[:, ci].astype(np.float64), X)
        print(f"       root depth range {zr:.2f} m (true {zt:.2f}), rms error after scale {zerr * 100:.1f} cm; "
              f"floor {floor_angle(fit.floor, X, J):.1f} deg off")
    ok = True
    print("\nstage 2 vs stage 1:")
    for name in args.clips.split(","):
        m1 = next(m for n, s, m in rows if n == name and s == "1")
        m2 = next(m for n, s, m in rows if n == name and s == "2")
        cut, pa = m1["accel"] / m2["accel"], m2["pa_mpjpe"] / m1["pa_mpjpe"]
        good = cut >= 3 and pa <= 1.05
        ok &= good
        print(f"  {name:6} accel cut {cut:5.2f}x (need >= 3), PA-MPJPE x{pa:5.3f} (need <= 1.05), "
              f"foot slide x{m2['foot_slide'] / m1['foot_slide']:5.2f}: {'PASS' if good else 'FAIL'}")
    print("all PASS" if ok else "some FAIL")
    return 0


if __name__ == "__main__":
    sys.exit(main())
