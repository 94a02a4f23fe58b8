"""The fit again with other settings, on work folders of a clip with a known body (an
``end_to_end.py`` folder, or the gallery's ``demo/``, each with ``demo_truth.npz``): each
setting's fit, sculpture (arms) and still in ``WORKDIR/refit_TAG``, and per folder and setting
MPJPE and PA-MPJPE, the still's front/behind and time-aware agreement (``end_to_end.py``), the
keyframe people shown and the keyframe heads shown (``gallery.py``), the root's depth error
(mm) and its range of depth over the truth's (:func:`depth_range`), and the fitted floor's angle to the
truth's (deg). For trying a fit term on
the clips the project can check (docs/experiments.md, "The limb-plane prior").

    python benchmarks/refit.py WORKDIR[,WORKDIR...] '{}' '{"w_flat": 10000}' ...

Each later argument is a JSON object of :class:`~mosculp.config.FitConfig` fields; ``{}`` is
the default fit (the folder's own fit is not reused: a refit of the same track with this main).
"""
from __future__ import annotations

import json
import shutil
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))

COPIED = ("detections.npz", "detections.json", "track.json", "camera.npz", "keypoints.npz", "demo_truth.npz")


def tag_of(fields: dict) -> str:
    """FitConfig fields -> the sub-folder's name."""
    return "refit_" + ("_".join(f"{k}{v}" for k, v in sorted(fields.items())) or "default")


def refit(wd: Path, fields: dict, body) -> dict:
    """Fits, sculpts and renders the still of work folder ``wd``'s track with ``fields`` in
    ``wd / tag_of(fields)``; returns its figures."""
    import end_to_end as e2e
    import gallery
    from mosculp.body.fit import BodyFit
    from mosculp.config import FitConfig, RenderConfig, SculptConfig
    from mosculp.stages.fit import run as fit
    from mosculp.stages.render import run as render
    from mosculp.stages.sculpt import run as sculpt
    from mosculp.workdir import WorkDir
    dst = wd / tag_of(fields)
    dst.mkdir(exist_ok=True)
    for f in COPIED:
        if (wd / f).exists():
            shutil.copy(wd / f, dst / f)
    truth = BodyFit.load(wd / "demo_truth.npz")
    t0 = time.perf_counter()
    fit(dst, FitConfig(device="cpu", **fields), body=body)
    seconds = time.perf_counter() - t0
    sculpt(dst, SculptConfig(parts="arms", formats=("glb",), collection=0))
    render(dst, RenderConfig(outputs=("still",)), progress=False, body=body)
    row = e2e.evaluate(dst.name, dst, truth, body)
    row.update(e2e.time_aware_truth(dst, truth, body), fit_s=seconds)
    w = WorkDir(dst)
    with np.load(w.still_layers) as z:
        layers = {k: z[k] for k in z.files}
    heads = gallery.head_visibility(layers, w.load_body().keypoints3d, w.load_json(w.render_json)["still"]["keyframes"])
    row.update(heads=int((heads > 0.5).sum()), keyframes=len(heads), depth_range=depth_range(dst, truth, body))
    fit_floor = w.load_body().floor
    row["floor_deg"] = float(np.degrees(np.arccos(np.clip(np.dot(fit_floor[:3], truth.floor[:3]), -1.0, 1.0))))
    return row


def depth_range(wd: Path, truth, body) -> float:
    """The fitted root's range of depth (5th to 95th percentile) over the known body's: under 1,
    a motion towards or away from the camera fitted shorter than it is."""
    import end_to_end as e2e
    from mosculp.body.fit import BodyFit
    fit = BodyFit.load(wd / "body.npz")
    n = min(len(fit.pose), len(truth.pose))
    z = [(e2e.joints(b, body)[:n, e2e.L_HIP, 2] + e2e.joints(b, body)[:n, e2e.R_HIP, 2]) / 2 for b in (fit, truth)]
    span = [np.subtract(*np.percentile(v, [95, 5])) for v in z]
    return float(span[0] / max(span[1], 1e-9))


def main() -> int:
    if len(sys.argv) < 3:
        print("usage: python benchmarks/refit.py WORKDIR[,WORKDIR...] '{}' '{\"w_flat\": 10000}' ...")
        return 2
    from mosculp.body.model import Body
    body = Body("cpu")
    settings = [json.loads(s) for s in sys.argv[2:]]
    print(f"{'folder':10} {'setting':28} {'fit s':>6} {'MPJPE':>6} {'PA':>6} {'f/b':>6} {'time-aware':>10} "
          f"{'shown':>6} {'heads':>6} {'root mm':>7} {'z range':>7} {'floor deg':>9}")
    for fields in settings:
        for wd in (Path(p) for p in sys.argv[1].split(",")):
            r = refit(wd, fields, body)
            print(f"{wd.name:10} {json.dumps(fields):28} {r['fit_s']:6.0f} {r['mpjpe']:6.1f} {r['pa_mpjpe']:6.1f} "
                  f"{r['agreement']:6.3f} {r['time_aware']:10.3f} {r['shown']:6.3f} "
                  f"{r['heads']:>3}/{r['keyframes']} {r['root_depth_mm']:7.0f} {r['depth_range']:7.2f} {r['floor_deg']:9.2f}",
                  flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
