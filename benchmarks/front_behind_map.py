"""Where the still's front/behind decisions go wrong (issue 5), for a work folder made by
`benchmarks/end_to_end.py` (it holds ``demo_truth.npz``, the known body): the overlap pixels
of the true layers split by kind, the depth gaps there, and a map ``front_behind_map.png``.

Kinds, over the pixels where the true sculpture and the true person both are (ties within
3 cm left out, as in ``still_depth_order``):

- right (the still shows the sculpture exactly where it is truly nearer);
- wrong, our sculpture missing where it is truly in front (2D misalignment of the sweep);
- wrong, sculpture shown where it is truly behind / hidden where it is truly in front, with
  both our layers present (relative depth error of the fit);
- wrong, our person missing (the sculpture shown over pixels our person layer lacks).

Map colours: dark grey true person, dark red true sculpture, green right (bright: sculpture in
front), red our sculpture missing, magenta shown but behind, cyan hidden but in front, yellow
our person missing.

    python benchmarks/front_behind_map.py WORKDIR [--out PNG]
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("workdir")
    ap.add_argument("--out", default=None, help="map image (default WORKDIR/render/front_behind_map.png)")
    a = ap.parse_args()
    import cv2

    from mosculp.body.fit import BodyFit
    from mosculp.body.model import Body
    from mosculp.render.evaluate import still_truth_layers, true_overlap

    wd = Path(a.workdir)
    L, gt, gts = still_truth_layers(wd, BodyFit.load(wd / "demo_truth.npz"), Body("cpu"))
    H, W = L["sculpture_depth"].shape
    sd, pd = L["sculpture_depth"].astype(np.float32), L["person_depth"].astype(np.float32)
    has_s, has_p = np.isfinite(sd), np.isfinite(pd)
    front = L["sculpture_front"] & has_s
    both, tf = true_overlap(gt, gts)
    with np.errstate(invalid="ignore"):
        true_gap, our_gap = np.abs(gts - gt), np.abs(sd - pd)
    ok = both & (front == tf)
    kinds = {
        "right": ok,
        "wrong: our sculpture missing, truly in front": both & ~has_s & tf,
        "wrong: shown, truly behind (both ours)": both & has_s & has_p & front & ~tf,
        "wrong: hidden, truly in front (both ours)": both & has_s & has_p & ~front & tf,
        "wrong: our person missing, shown, truly behind": both & ~has_p & front & ~tf,
    }
    n = int(both.sum())
    print(f"{wd}: {n} overlap pixels, agreement {ok.sum() / max(n, 1):.4f}")
    for k, m in kinds.items():
        print(f"  {k:48} {int(m.sum()):8d} {m.sum() / max(n, 1):7.3f}")
    wrong_both = both & has_s & has_p & ~ok
    if wrong_both.any():
        print(f"  where both ours are and wrong: true gap median {np.median(true_gap[wrong_both]):.3f} m, "
              f"ours {np.median(our_gap[wrong_both]):.3f} m; where right: true gap median "
              f"{np.median(true_gap[ok & has_p]):.3f} m")
    img = np.zeros((H, W, 3), np.uint8)                 # BGR
    img[np.isfinite(gt)] = (60, 60, 60)
    img[np.isfinite(gts)] = (0, 0, 60)
    img[ok & tf], img[ok & ~tf] = (0, 160, 0), (0, 90, 0)
    for m, c in zip(list(kinds.values())[1:], [(0, 0, 255), (255, 0, 255), (255, 255, 0), (0, 255, 255)]):
        img[m] = c
    out = Path(a.out) if a.out else wd / "render" / "front_behind_map.png"
    cv2.imwrite(str(out), img)
    print(f"  map: {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
