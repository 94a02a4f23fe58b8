"""Whether a travelling camera's apparent turn is a turn (issue 25).

A camera that travels shows the background with parallax, and the rotation-only estimate
(:mod:`.adjust`) takes part of it as a turn. Once the fit stage knows the camera's path
(:mod:`mosculp.body.odometry`, from the person's resting feet), two explanations of the
background can be weighed: the estimated turns with the travel the feet give under them, or no
turn with the travel the feet give then (a dolly, a car, an operator walking straight
alongside; the fit stage fits the body both ways). Each background corner is a
point at its own depth seen from each frame's centre ``c_t``:

    x_t ~ K_t R_t (rho (c_a - c_t) + d),

``d`` its ray from the first frame ``a`` that saw it and ``rho`` its inverse depth, chosen per
corner from a grid (0, at infinity, where only a turn moves it, to 2 1/m). A scale of the travel
changes every depth alike, so only the path's shape weighs, not its length. The explanation
whose corners fit better (the 75th percentile of the corners' median residuals) is kept.

Pure functions (numpy); OpenCV axes, ``R`` camera_t_from_reference, px at the clip's image size.
"""
from __future__ import annotations

import numpy as np

#: 1/m: the inverse depths tried per corner (0: at infinity; 2: half a metre)
RHO_GRID = np.r_[0.0, np.geomspace(1e-3, 2.0, 60)]


def group_median(e: np.ndarray, group: np.ndarray, n: int) -> np.ndarray:
    """(n,) the median (the upper one of an even count) of ``e`` (m,) over each ``group`` (m,) id in 0..n-1."""
    order = np.lexsort((e, group))
    g, v = group[order], e[order]
    starts = np.searchsorted(g, np.arange(n))
    return v[np.minimum(starts + np.bincount(g, minlength=n) // 2, len(v) - 1)]


def background_fit(background: tuple, rotation: np.ndarray, focal: np.ndarray, principal: tuple[float, float],
                   centre: np.ndarray) -> np.ndarray:
    """Background corners ``(frame (n,), corner (n,), xy (n, 2) px)``, each frame's rotation
    (T, 3, 3), focal (T,) px, the principal point and camera ``centre`` (T, 3) m (reference
    camera's frame) -> (N,) px per corner: its median reprojection residual at its best depth."""
    frame, track, xy = (np.asarray(a) for a in background)
    frame, xy = frame.astype(np.int64), xy.astype(np.float64)
    track = np.unique(track, return_inverse=True)[1].ravel()
    N = int(track.max()) + 1 if len(track) else 0
    if N == 0:
        return np.zeros(0)
    R, f, pp, c = (np.asarray(a, np.float64) for a in (rotation, focal, principal, centre))
    first = np.unique(track, return_index=True)[1]
    a = frame[first]
    d = np.einsum("nji,nj->ni", R[a], np.column_stack([(xy[first] - pp) / f[a, None], np.ones(N)]))
    base = (c[a[track]] - c[frame])

    def err(rho: np.ndarray) -> np.ndarray:                 # (N,) inverse depth per corner -> (N,) median px
        q = np.einsum("nij,nj->ni", R[frame], rho[track, None] * base + d[track])
        u = q[:, :2] / np.maximum(q[:, 2:3], 1e-9) * f[frame, None] + pp
        return group_median(np.linalg.norm(u - xy, axis=1), track, N)

    best, rho = np.full(N, np.inf), np.zeros(N)
    for g in RHO_GRID:                                       # a coarse grid, then a finer one about its best
        e = err(np.full(N, g))
        rho, best = np.where(e < best, g, rho), np.minimum(e, best)
    step = RHO_GRID[2] / RHO_GRID[1]
    about = np.maximum(rho, RHO_GRID[1])
    for k in np.linspace(-1, 1, 21):
        best = np.minimum(err(about * step ** k), best)
    return best


def turn_or_travel(background: tuple, rotation: np.ndarray, centre: np.ndarray, travel_only: np.ndarray,
                   focal: np.ndarray, principal: tuple[float, float]) -> tuple[bool, dict]:
    """(keep the turns: True when the estimated ``rotation`` with its travel ``centre`` (T, 3) m
    explains the background at least as well as no turn with the travel ``travel_only`` (T, 3) m
    (each from its own fit), stats: each one's 75th-percentile corner residual px, the corners)."""
    T = len(rotation)
    turned = background_fit(background, rotation, focal, principal, centre)
    if len(turned) == 0:
        return True, {"corners": 0}
    straight = background_fit(background, np.repeat(np.eye(3)[None], T, 0), focal, principal, travel_only)
    a, b = float(np.percentile(turned, 75)), float(np.percentile(straight, 75))
    return a <= b, {"corners": int(len(turned)), "turned_p75_px": a, "travel_only_p75_px": b}


__all__ = ["background_fit", "turn_or_travel", "group_median", "RHO_GRID"]
