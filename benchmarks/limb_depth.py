"""Limb depth as an explicit choice (issue 22, point 3): each cue's contribution.

For each work folder (an end-to-end clip's, with the known body ``demo_truth.npz``; or the
multiview take's ``cam01`` with the triangulated reference of ``benchmarks/multiview.py``), the
saved fit's frames are given to :func:`mosculp.body.limbdepth.choose_limbs` as stage 1 would
give them, once per cue set, and the chosen joints are scored against the reference: ordinal
depth accuracy of the limb pairs (vs torso, limb vs limb), per-joint depth error relative to the
pelvis, MPJPE and PA-MPJPE (``multiview.py``'s scores). Stage 2 is not re-run here (the fit's
own hook does that): this measures the choice itself, on the fit's final frames. With
``--refit`` each cue set fits the track again as the fit stage does (stage 1, the choice, then
stage 2 from it): the figures of the pipeline.

    python benchmarks/limb_depth.py WORKDIR... [--cues "off;oracle;continuity;occlusion,crossing"] [--refit]
                                   [--multiview-work /tmp/mosculp_multiview]
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
import multiview as mv  # noqa: E402


def reference(wd: Path, mv_work: Path | None, T: int, body) -> np.ndarray:
    """(T, J, 3) reference joints in :data:`multiview.NAMES` order, camera frame (m)."""
    from mosculp.body.fit import BodyFit
    from mosculp.body.model import KP
    if (wd / "demo_truth.npz").exists():             # its keypoints3d are not stored: from its pose
        tr = BodyFit.load(wd / "demo_truth.npz")
        with torch.no_grad():
            X = body.forward(torch.as_tensor(tr.pose[:T], dtype=body.dtype),
                             torch.as_tensor(tr.phenotype[None], dtype=body.dtype)).keypoints.numpy()
        return (X + tr.translation[:T, None])[:, [KP[n] for n in mv.NAMES]].astype(np.float64)
    cache = wd / "limb_depth_reference.npy"
    if cache.exists():
        return np.load(cache)[:T]
    from mosculp.keypoints.skeleton import JOINT
    kps, conf = mv.load_views(mv_work or wd.parent)
    n = min(len(k) for k in kps)
    kps, conf = [k[:n] for k in kps], [c[:n] for c in conf]
    views, _ = mv.best_reading(kps, conf, 20.0, np.arange(0, n, 10))
    X, _, _ = mv.triangulate([views[v] for v in mv.VIEWS], kps, conf, 20.0)
    c1 = views["cam01"]
    G = X[:, [JOINT[n] for n in mv.NAMES]] @ c1.R.T + c1.t
    np.save(cache, G)
    return G[:T]


def run_cues(wd: Path, cues: str, body):
    """The saved fit of ``wd`` with its limb depth chosen by ``cues`` -> ((T, 23, 3) keypoints m, choice)."""
    from mosculp.body import limbdepth
    from mosculp.body.fit import BLAZEPOSE_OF_COCO23, FIT_KP, BodyFit, frame_loss, targets_from_track
    from mosculp.config import FitConfig
    from mosculp.workdir import WorkDir
    fit, track = BodyFit.load(wd / "body.npz"), WorkDir(wd).load_track()
    cfg = FitConfig()
    T = min(fit.num_frames, track.num_frames)
    tgt, w = targets_from_track(track, cfg)
    t = lambda a: torch.as_tensor(np.asarray(a)[:T], dtype=body.dtype)  # noqa: E731
    pose, trans, ph = t(fit.pose), t(fit.translation), torch.as_tensor(fit.phenotype[None], dtype=body.dtype)
    conf = np.zeros((T, 23))
    conf[:, FIT_KP] = np.nan_to_num(track.confidence[:T][:, BLAZEPOSE_OF_COCO23[FIT_KP]])
    dpx = np.full((T, 23), np.nan)
    if track.depth is not None:
        dpx[:, FIT_KP] = track.depth[:T][:, BLAZEPOSE_OF_COCO23[FIT_KP]]
    if cues == "oracle":
        return oracle(fit.keypoints3d[:T].astype(np.float64), reference(wd, None, T, body))
    c = limbdepth.parse_cues(cues)
    if not c:
        return fit.keypoints3d[:T].astype(np.float64), {}
    new, chosen = limbdepth.choose_limbs(body, frame_loss(body, fit.camera, cfg), pose, trans, ph, t(tgt), t(w),
                                         conf, dpx, fit.camera.f, track.fps, c, visibility=visibility(wd, T))
    with torch.no_grad():
        X = (body.forward(new, ph).keypoints + trans[:, None]).numpy().astype(np.float64)
    return X, chosen


def refit(wd: Path, cues: str, body):
    """``wd``'s track fitted again (both stages) with ``FitConfig(limb_depth=cues)``, as the fit
    stage runs it (BlazePose's visibility from the detections) -> ((T, 23, 3) keypoints m, choice)."""
    from mosculp.body.fit import fit_body
    from mosculp.config import FitConfig
    from mosculp.stages.fit import limb_visibility
    from mosculp.workdir import WorkDir
    track = WorkDir(wd).load_track()
    cfg = FitConfig(limb_depth=cues, device="cpu")
    fit = fit_body(track, cfg, body=body, visibility=limb_visibility(WorkDir(wd), track, cfg))
    rec = fit.stats["stage1"].get("limb_depth", {})
    chosen = {c: {"states": np.asarray(rec[c]["states"])} for c in ("arm.L", "arm.R", "leg.L", "leg.R") if c in rec}
    return fit.keypoints3d.astype(np.float64), chosen


def visibility(wd: Path, T: int) -> np.ndarray | None:
    """(T, 23) BlazePose's visibility of the COCO-23 keypoints from ``wd``'s detections (0 where
    BlazePose has none), or None without detections."""
    from mosculp.body.fit import BLAZEPOSE_OF_COCO23, FIT_KP
    if not (wd / "detections.npz").exists():
        return None
    with np.load(wd / "detections.npz") as z:
        lm = z["landmarks"][:T]
    out = np.zeros((len(lm), 23))
    out[:, FIT_KP] = np.nan_to_num(lm[:, BLAZEPOSE_OF_COCO23[FIT_KP], 3])
    return out


def oracle(X: np.ndarray, G: np.ndarray):
    """The best the choice could do: per frame and chain the state whose middle and end depths
    relative to the root are nearest the reference's (``G`` in NAMES order), no re-fit."""
    from mosculp.body import limbdepth
    from mosculp.body.model import KP
    X = X.copy()
    ix = {n: i for i, n in enumerate(mv.NAMES)}
    chosen = {}
    for c, names in limbdepth.CHAINS.items():
        H = limbdepth.chain_states(X, c)
        g = G[:, [ix[n] for n in names], 2]
        err = np.nan_to_num(((H[..., 1:, 2] - H[..., :1, 2]) - (g[:, None, 1:] - g[:, None, :1])) ** 2).sum(-1)
        s = err.argmin(1)
        X[:, [KP[n] for n in names]] = H[np.arange(len(H)), s]
        chosen[c] = {"states": s}
    return X, chosen


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("workdirs", nargs="+", type=Path)
    ap.add_argument("--cues", default="off;oracle;continuity;prior;blazepose;occlusion;crossing;occlusion,crossing;all",
                    help="cue sets, ';'-separated (a set: FitConfig.limb_depth, e.g. 'occlusion,crossing'; "
                         "'oracle': the reference's nearest state, no re-fit)")
    ap.add_argument("--multiview-work", type=Path, default=None, help="the multiview views' work folders")
    ap.add_argument("--refit", action="store_true",
                    help="fit each folder's track again per cue set (stage 1, the choice, stage 2) instead of "
                         "choosing on its saved fit")
    a = ap.parse_args()
    from mosculp.body.model import KP, Body
    body = Body("cpu")
    sets = a.cues.split(";")
    print(f"{'folder':28} {'cues':28} {'vs torso':>8} {'limb-limb':>9} {'MPJPE':>6} {'PA':>6} "
          f"{'wrists':>6} {'elbows':>6} {'knees':>6} {'ankles':>6} {'flipped':>7}")
    for wd in a.workdirs:
        for cues in sets:
            X, chosen = (refit(wd, cues, body) if a.refit and cues != "oracle" else run_cues(wd, cues, body))
            G = reference(wd, a.multiview_work, len(X), body)
            P = X[:len(G), [KP[n] for n in mv.NAMES]]
            s, d = mv.pose_scores(P, G), mv.depth_scores(P, G)
            r = d["depth_rms_mm"]
            pair = lambda n: (r[f"left_{n}"] + r[f"right_{n}"]) / 2  # noqa: E731
            flipped = sum(int((v["states"] != 0).sum()) for v in chosen.values())
            print(f"{str(wd)[-28:]:28} {cues:28} {d['ordinal_vs_torso']:8.3f} {d['ordinal_limb_limb']:9.3f} "
                  f"{s['mpjpe_mm']:6.1f} {s['pa_mpjpe_mm']:6.1f} {pair('wrist'):6.0f} {pair('elbow'):6.0f} "
                  f"{pair('knee'):6.0f} {pair('ankle'):6.0f} {flipped:7d}", flush=True)
    print("vs torso / limb-limb: ordinal depth accuracy (pairs > 5 cm apart in the reference); MPJPE, PA: mm;"
          " wrists ... ankles: rms depth error relative to the pelvis, mm (mean of left and right);"
          " flipped: chain-frames whose chosen state is not the fit's own")
    return 0


if __name__ == "__main__":
    sys.exit(main())
