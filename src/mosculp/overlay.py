"""Drawing keypoints over frames, to check a track by eye."""
from __future__ import annotations

import numpy as np

from .keypoints.skeleton import EDGES, JOINT_NAMES

_LEFT, _RIGHT, _MID = (255, 140, 0), (0, 160, 255), (240, 240, 240)


def _colour(j: int) -> tuple[int, int, int]:
    n = JOINT_NAMES[j]
    return _LEFT if "left" in n else _RIGHT if "right" in n else _MID


def draw_skeleton(image: np.ndarray, keypoints: np.ndarray, confidence: np.ndarray | None = None,
                  min_confidence: float = 0.05) -> np.ndarray:
    """A copy of ``image (H, W, 3) uint8`` RGB with ``keypoints (33, 2)`` px drawn: left orange, right blue.

    Joints with NaN or ``confidence < min_confidence`` are left out.
    """
    import cv2

    out = image.copy()
    h, w = out.shape[:2]
    th = max(2, int(round(min(h, w) / 240)))
    ok = np.isfinite(keypoints).all(-1)
    if confidence is not None:
        ok &= confidence >= min_confidence
    sh = 4  # sub-pixel drawing
    p = np.nan_to_num((keypoints - 0.5) * (1 << sh)).astype(np.int64)  # continuous -> pixel index
    for a, b in EDGES:
        if ok[a] and ok[b]:
            col = _colour(b) if _colour(a) == _colour(b) else _MID
            cv2.line(out, tuple(p[a]), tuple(p[b]), col, th, cv2.LINE_AA, sh)
    for j in np.nonzero(ok)[0]:
        cv2.circle(out, tuple(p[j]), int(th * 1.6 * (1 << sh)), _colour(j), -1, cv2.LINE_AA, sh)
    return out
