"""Silhouette IoU of the person depth against the person mask (issue 5), averaged over frames:
the raw fitted body's support, and the depth refined to the mask (mosculp.render.composite.
refine_depth: nearest body depth inside the mask within 8% of the body's height in px).
The paper reports 0.61 raw, 0.94 after warping, 0.96 after hole filling.

Clips: ../shared/data/clips/dance_studio.mp4 and taiji.mp4, tracked and fitted into temporary
folders unless --workdirs gives folders with body.npz + detections.npz.

    python benchmarks/silhouette_iou.py [--workdirs DIR1,DIR2] [--every 1]
"""
from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

from mosculp.testing.data import SHARED_DATA

DATA = SHARED_DATA / "clips"


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--workdirs", default=None)
    ap.add_argument("--every", type=int, default=1, help="use every k-th frame")
    a = ap.parse_args()
    from mosculp.body.fit import BodyFit
    from mosculp.body.model import Body
    from mosculp.keypoints.detections import Detections
    from mosculp.render.composite import iou, refine_depth
    from mosculp.render.gl import LightRig, Mesh, Renderer
    from mosculp.render.materials import MATERIALS
    from mosculp.sculpture.parts import PartSet
    from mosculp.sculpture.sweep import interpolate, world_vertices

    clips = ["dance_studio.mp4", "taiji.mp4"]
    wds = [Path(p) for p in a.workdirs.split(",")] if a.workdirs else [None] * len(clips)
    body = Body("cpu")
    whole = PartSet.from_body(body).part("all")
    print(f"{'clip':16s} {'frames':>6s} {'IoU raw':>8s} {'IoU refined':>12s}")
    for clip, wd in zip(clips, wds):
        if wd is None:
            wd = Path(tempfile.mkdtemp(prefix="iou_"))
            for cmd in (["track", str(DATA / clip), "-o", str(wd), "--no-overlay", "-q"], ["fit", str(wd), "-q"]):
                r = subprocess.run([sys.executable, "-m", "mosculp.cli", *cmd], capture_output=True, text=True)
                if r.returncode:
                    sys.exit(f"{clip}: mosculp {cmd[0]} failed: {r.stderr.strip()[-300:]}")
        fit, det = BodyFit.load(wd / "body.npz"), Detections.load(wd / "detections.npz")
        W, H = fit.camera.width, fit.camera.height
        ren = Renderer(W, H)
        rig = LightRig.around(np.zeros(3), 1.0, fit.world_from_camera, ("top",))
        ts = np.arange(0, fit.num_frames, a.every)
        V = whole.close(world_vertices(fit, body, *interpolate(fit, body, ts), whole.vertices))
        raw_i, ref_i = [], []
        for k, t in enumerate(ts):
            i = t + fit.start - det.start
            if not det.present[i]:
                continue
            mask = det.person_mask(i)
            ren.begin(fit.camera.K, fit.world_from_camera, rig, [MATERIALS["plain"]], shadows=False)
            ren.draw(Mesh(V[k], whole.faces, np.zeros(len(V[k]))), cast_shadows=False)
            d = ren.read().depth
            rows = np.nonzero(np.isfinite(d).any(1))[0]
            h = rows.max() - rows.min() if len(rows) else H
            raw_i.append(iou(np.isfinite(d), mask))
            ref_i.append(iou(np.isfinite(refine_depth(d, mask, 0.08 * h)), mask))
        ren.release()
        print(f"{clip:16s} {len(raw_i):6d} {np.mean(raw_i):8.3f} {np.mean(ref_i):12.3f}   (min refined "
              f"{np.min(ref_i):.3f}; work folder {wd})", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
