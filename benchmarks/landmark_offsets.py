"""Where BlazePose puts its landmarks on a known Anny body, and how far the fitted trunk leans.

For work folders of clips the project renders from a known body (``demo_truth.npz`` beside
``keypoints.npz``: `benchmarks/end_to_end.py --workdir DIR`, or the gallery's ``demo/``):

- per landmark, the least-squares share ``a`` of the way from Anny's keypoint of that name
  towards a neighbour (its limb's parent; the nose towards the shoulders' midpoint, the eyes and
  ears towards the nose) that best explains the detected 2D point,
  ``detected ~ proj(keypoint + a (neighbour - keypoint))``, and the mean 2D error (px) before
  and after that shift (frames the tracker saw, landmark confidence > 0.5);
- when the folder holds a fit (``body.npz``), the trunk's lean (pelvis to shoulders' midpoint
  against the true floor's up, degrees, > 0 forward, towards the camera) of the fit and of the
  truth, averaged over the frames.

    python benchmarks/landmark_offsets.py DIR/demo DIR/walk DIR/run ...
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import torch

from mosculp.body.model import BLAZEPOSE_OF_COCO23, KP, Body

NEIGHBOUR: dict[str, tuple[str, ...]] = {"nose": ("left_shoulder", "right_shoulder")}
for _s in ("left", "right"):
    NEIGHBOUR.update({f"{_s}_hip": (f"{_s}_shoulder",), f"{_s}_shoulder": (f"{_s}_hip",),
                      f"{_s}_knee": (f"{_s}_hip",), f"{_s}_ankle": (f"{_s}_knee",),
                      f"{_s}_elbow": (f"{_s}_shoulder",), f"{_s}_wrist": (f"{_s}_elbow",),
                      f"{_s}_heel": (f"{_s}_ankle",), f"{_s}_big_toe": (f"{_s}_ankle",),
                      f"{_s}_eye": ("nose",), f"{_s}_ear": ("nose",)})


def true_keypoints(truth: dict, body: Body) -> np.ndarray:
    """(T, 23, 3) camera-frame COCO-23 keypoints (m) of a saved known body."""
    with torch.no_grad():
        p = torch.as_tensor(truth["pose"], dtype=body.dtype)
        ph = torch.as_tensor(truth["phenotype"][None], dtype=body.dtype).expand(len(p), -1)
        return body.forward(p, ph).keypoints.double().numpy() + truth["translation"][:, None]


def shares(X: np.ndarray, K: np.ndarray, track) -> dict[str, tuple[float, float, float]]:
    """(T, 23, 3) true keypoints, (3, 3) K, the folder's keypoints.npz -> {landmark: (share, px
    error before, px error after)} (module docstring)."""
    n = min(len(X), len(track["keypoints"]))
    uv = X[:n] @ K.T
    uv = uv[..., :2] / uv[..., 2:]
    col = BLAZEPOSE_OF_COCO23.clip(0)
    det = track["keypoints"][:n][:, col].astype(np.float64)
    conf = track["confidence"][:n][:, col]
    seen = track["present"][:n] & ~track["interpolated"][:n][:, col].all(1)
    out = {}
    for name, refs in NEIGHBOUR.items():
        j = KP[name]
        if BLAZEPOSE_OF_COCO23[j] < 0:
            continue
        d = uv[:, [KP[r] for r in refs]].mean(1) - uv[:, j]
        e = det[:, j] - uv[:, j]
        w = (conf[:, j] > 0.5) & seen
        if w.sum() < 5:
            continue
        a = float((e[w] * d[w]).sum() / (d[w] ** 2).sum())
        out[name] = (a, float(np.linalg.norm(e[w], axis=1).mean()), float(np.linalg.norm((e - a * d)[w], axis=1).mean()))
    return out


def trunk_lean(X: np.ndarray, up: np.ndarray) -> float:
    """(T, 23, 3) camera-frame keypoints, (3,) unit up -> mean lean of pelvis -> shoulders from up,
    degrees, > 0 towards the camera (-z)."""
    pel = (X[:, KP["left_hip"]] + X[:, KP["right_hip"]]) / 2
    sh = (X[:, KP["left_shoulder"]] + X[:, KP["right_shoulder"]]) / 2
    v = sh - pel
    v = v / np.linalg.norm(v, axis=1, keepdims=True)
    ang = np.degrees(np.arccos(np.clip(v @ up, -1, 1)))
    side = -(v[:, 2] - (v @ up) * up[2])
    return float((ang * np.sign(side)).mean())


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("workdirs", nargs="+")
    a = ap.parse_args()
    body = Body("cpu")
    table, leans = {}, {}
    for wd in map(Path, a.workdirs):
        truth = dict(np.load(wd / "demo_truth.npz"))
        X = true_keypoints(truth, body)
        table[wd.name] = shares(X, truth["K"], np.load(wd / "keypoints.npz"))
        n = truth["floor"][:3] / np.linalg.norm(truth["floor"][:3])
        up = n if n[1] < 0 else -n                                   # camera y is down
        if (wd / "body.npz").exists():
            fitted = np.load(wd / "body.npz")["keypoints3d"].astype(np.float64)
            leans[wd.name] = (trunk_lean(fitted, up), trunk_lean(X, up))
    names = list(table)
    print(f"{'landmark':16}" + "".join(f"{n:>24}" for n in names))
    for lm in NEIGHBOUR:
        cells = [table[n].get(lm) for n in names]
        if any(c is not None for c in cells):
            print(f"{lm:16}" + "".join(f"{c[0]:+8.3f} ({c[1]:4.1f}->{c[2]:4.1f} px)" if c else " " * 24 for c in cells))
    print("share: of the way from Anny's keypoint towards its neighbour that best explains BlazePose's point;"
          " px: mean 2D error before -> after that shift")
    for n, (fit, true) in leans.items():
        print(f"{n}: trunk lean, fit {fit:+.1f} deg, truth {true:+.1f} deg (> 0 towards the camera)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
