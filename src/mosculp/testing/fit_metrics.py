"""Scores of a fitted body against mocap truth: MPJPE, PA-MPJPE, acceleration error, foot sliding.

Joints are ``(T, 12, 3)`` metres in :data:`mosculp.testing.mocap.AMP_TO_COCO` order (its
values are the names), unless a function says otherwise.
"""
from __future__ import annotations

import numpy as np

from mosculp.testing.mocap import AMP_TO_COCO

_NAMES = list(AMP_TO_COCO.values())
L_HIP, R_HIP = _NAMES.index("left_hip"), _NAMES.index("right_hip")
ANKLES = (_NAMES.index("left_ankle"), _NAMES.index("right_ankle"))


def pelvis_aligned(P: np.ndarray) -> np.ndarray:
    """``P (T, 12, 3)`` less each frame's pelvis (the hips' midpoint)."""
    return P - (P[:, L_HIP:L_HIP + 1] + P[:, R_HIP:R_HIP + 1]) / 2


def procrustes(P: np.ndarray, G: np.ndarray) -> np.ndarray:
    """Per frame similarity transform of P (T, J, 3) onto G (any joints, the same for both)."""
    out = np.empty_like(P)
    for t in range(len(P)):
        p, g = P[t] - P[t].mean(0), G[t] - G[t].mean(0)
        U, S, Vt = np.linalg.svd(p.T @ g)
        D = np.diag([1, 1, np.sign(np.linalg.det(U @ Vt))])
        R = U @ D @ Vt
        s = (S * np.diag(D)).sum() / (p ** 2).sum()
        out[t] = s * p @ R + G[t].mean(0)
    return out


def metrics(P: np.ndarray, G: np.ndarray, G_world: np.ndarray, fps: float) -> dict:
    """P, G (T, 12, 3) camera-frame prediction / truth (m), G_world (T, 12, 3) z-up truth.

    Returns ``mpjpe`` and ``pa_mpjpe`` (mm, pelvis-aligned / per-frame similarity-aligned),
    ``accel`` (mm/frame^2, pelvis-aligned), ``foot_slide`` (mm per frame the fitted ankle moves
    while the true one rests on the ground) and ``contact_frames`` (ankle-frames at rest).
    """
    pa, ga = pelvis_aligned(P), pelvis_aligned(G)
    mpjpe = np.linalg.norm(pa - ga, axis=-1).mean() * 1000
    pampjpe = np.linalg.norm(procrustes(P, G) - G, axis=-1).mean() * 1000
    acc = np.linalg.norm((pa[2:] - 2 * pa[1:-1] + pa[:-2]) - (ga[2:] - 2 * ga[1:-1] + ga[:-2]), axis=-1).mean() * 1000
    slides = []
    for a in ANKLES:
        h = G_world[:, a, 2]
        v = np.linalg.norm(np.diff(G_world[:, a], axis=0), axis=-1) * fps
        contact = (h[1:] < h.min() + 0.05) & (v < 0.3)                   # truth: foot resting
        d = np.linalg.norm(np.diff(P[:, a], axis=0), axis=-1)[contact]
        slides.extend(d.tolist())
    return {"mpjpe": mpjpe, "pa_mpjpe": pampjpe, "accel": acc,
            "foot_slide": float(np.mean(slides) * 1000) if slides else float("nan"), "contact_frames": len(slides)}
