"""BlazePose full against heavy (issue 22, point 2): 2D error of the elbows and wrists, and
seconds per frame, on a clip with a known body and on the 4-camera take.

- **demo**: `mosculp demo`'s clip (Anny dancing, rendered by the project), its true keypoints
  projected by its known camera. Anny's joint centres are not BlazePose's, so part of the error
  is that offset, the same for both models.
- **multiview**: ``../shared/data/multiview/pose2sim_single``. cam01 is tracked by each model; the
  reference is the triangulation of cam02-cam04 (benchmarks/multiview.py's robust DLT, 20 px
  gate) tracked by the *same* model, and by the *other* model, reprojected into cam01: each row
  gives both, so neither model grades itself alone.

Each clip is tracked by `mosculp track --detector full|heavy` (cached in ``--work``), the time
being the track stage's own detector seconds per frame (``track.json``). Error: the median and
95th percentile over the joint-frames where the reference exists, px.

    python benchmarks/detector_models.py [--work /tmp/mosculp_detectors] [--demo-frames 90]
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))

JOINTS = ("left_elbow", "right_elbow", "left_wrist", "right_wrist")
MODELS = ("full", "heavy")


def track(video: Path, wd: Path, model: str) -> tuple[np.ndarray, np.ndarray, float]:
    """``mosculp track`` of ``video`` with ``model`` into ``wd`` (kept when done) -> ((T, 33, 2)
    px, (T, 33) confidence, seconds a frame of the detector phase)."""
    from mosculp.workdir import WorkDir
    w = WorkDir(wd)
    if not w.keypoints.exists():
        subprocess.run([sys.executable, "-m", "mosculp.cli", "track", str(video), "-o", str(wd), "--detector", model,
                        "--camera", "static", "--no-overlay", "-q"], check=True)
    tr = w.load_track()
    info = json.loads(w.track_json.read_text())
    sec = info.get("seconds", {})
    det = sec.get("detect_s", sec.get("detect", sec.get("blazepose_s", float("nan"))))
    return tr.keypoints.astype(np.float64), tr.confidence.astype(np.float64), float(det) / max(tr.num_frames, 1)


def errors(est: np.ndarray, ref: np.ndarray) -> tuple[float, float, int]:
    """(T, J, 2) px estimate and reference (NaN: none) -> (median, 95th percentile, count)."""
    e = np.linalg.norm(est - ref, axis=-1)
    e = e[np.isfinite(e)]
    return (float(np.median(e)), float(np.percentile(e, 95)), int(e.size)) if e.size else (np.nan, np.nan, 0)


def demo_rows(work: Path, frames: int) -> list[tuple]:
    """The demo clip rendered once, tracked by both models; its true elbows and wrists."""
    import torch

    from mosculp.body.fit import BodyFit
    from mosculp.body.model import KP, Body
    from mosculp.demo import make_demo_clip
    from mosculp.keypoints.skeleton import JOINT
    work.mkdir(parents=True, exist_ok=True)
    clip = work / "demo.mp4"
    body = Body()
    if not clip.exists():
        make_demo_clip(clip, frames=frames, device="cpu", body=body)
    truth = BodyFit.load(clip.with_name("demo_truth.npz"))
    with torch.no_grad():
        p = torch.as_tensor(truth.pose, dtype=body.dtype)
        kp = body.forward(p, torch.as_tensor(truth.phenotype[None], dtype=body.dtype).expand(len(p), -1)).keypoints
    X = kp.numpy().astype(np.float64) + truth.translation[:, None]
    uvw = X[:, [KP[j] for j in JOINTS]] @ truth.camera.K.T
    ref = uvw[..., :2] / uvw[..., 2:]
    rows = []
    for m in MODELS:
        kps, _, spf = track(clip, work / f"demo_{m}", m)
        est = kps[:len(ref), [JOINT[j] for j in JOINTS]]
        rows.append(("demo", m, "known body", *errors(est, ref[:len(est)]), spf))
    return rows


def multiview_rows(work: Path) -> list[tuple]:
    """cam01 by each model against cam02-04's triangulation by each model, reprojected."""
    import multiview as M
    from mosculp.keypoints.skeleton import JOINT
    if not M.TAKE.exists():
        return []
    tracks = {m: [track(M.TAKE / "videos" / f"{v}.mp4", work / f"{v}_{m}", m) for v in M.VIEWS] for m in MODELS}
    T = min(len(t[0]) for m in MODELS for t in tracks[m])
    views = None
    rows = []
    sel = [JOINT[j] for j in JOINTS]
    for ref_model in MODELS:
        kps = [t[0][:T] for t in tracks[ref_model]]
        conf = [t[1][:T] for t in tracks[ref_model]]
        if views is None:
            views, _ = M.best_reading(kps, conf, 20.0, np.arange(0, T, 10))
        vs = [views[n] for n in M.VIEWS]
        X, err, _ = M.triangulate(vs[1:], [k[:, sel] for k in kps[1:]], [c[:, sel] for c in conf[1:]], 20.0)
        ref = M.project(vs[0], X.reshape(-1, 3)).reshape(T, len(sel), 2)
        ref[~np.isfinite(X).all(-1)] = np.nan
        for m in MODELS:
            est = tracks[m][0][0][:T, sel]
            rows.append(("multiview cam01", m, f"cam02-04 by {ref_model}", *errors(est, ref), tracks[m][0][2]))
    return rows


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--work", type=Path, default=Path("/tmp/mosculp_detectors"))
    ap.add_argument("--demo-frames", type=int, default=90)
    a = ap.parse_args()
    rows = demo_rows(a.work, a.demo_frames) + multiview_rows(a.work)
    print(f"{'clip':18}{'model':7}{'reference':22}{'median px':>10}{'95% px':>9}{'n':>7}{'s/frame':>9}")
    for clip, m, ref, med, p95, n, spf in rows:
        print(f"{clip:18}{m:7}{ref:22}{med:10.2f}{p95:9.2f}{n:7d}{spf:9.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
