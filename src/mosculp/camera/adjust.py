"""A camera that turns and zooms about its centre, from followed background corners.

Every frame ``t`` has a rotation ``R[t]`` (camera_t_from_reference, OpenCV axes) and a focal
``f[t]`` px; a background point is a ray ``d`` in the reference camera and is seen at
``K_t R[t] d``. The frame-to-frame homographies of the corners give a first guess (each one,
``K_t R K_{t-1}^{-1}``, is a rotation and a change of focal); a small bundle adjustment over
the whole clip (per-frame rotation vectors and log-focals, per-corner ray directions) then
removes the drift of the chain. All positions are continuous px at the clip's ``image_size``.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .features import FeatureTracks


def centre_of(image_size: tuple[int, int]) -> tuple[float, float]:
    """The principal point the fit assumes: the image centre, px."""
    return image_size[0] / 2.0, image_size[1] / 2.0


def decompose(H: np.ndarray, f_prev: float, principal: tuple[float, float]) -> tuple[np.ndarray, float]:
    """A px homography ``H`` (3, 3) from a camera of focal ``f_prev`` to one turned and zoomed
    about its centre -> (the rotation (3, 3) from the first camera to the second, the second focal px)."""
    C = np.array([[1, 0, -principal[0]], [0, 1, -principal[1]], [0, 0, 1.0]])
    M = C @ H @ np.linalg.inv(C) @ np.diag([f_prev, f_prev, 1.0])
    if np.linalg.det(M) < 0:
        M = -M
    f = 0.5 * (np.linalg.norm(M[0]) + np.linalg.norm(M[1])) / max(np.linalg.norm(M[2]), 1e-12)
    U, _, Vt = np.linalg.svd(np.diag([1 / f, 1 / f, 1.0]) @ M)
    R = U @ Vt
    return (R if np.linalg.det(R) > 0 else -R), float(f)


def pair_homographies(tracks: FeatureTracks) -> list[np.ndarray | None]:
    """Per frame ``t`` the least-squares px homography from frame ``t-1`` over the corners followed
    between them (they already agree with one: RANSAC kept them); None at 0 and where under 8."""
    import cv2
    order = np.lexsort((tracks.frame, tracks.track))
    fr, tr, xy = tracks.frame[order], tracks.track[order], tracks.xy[order]
    step = (tr[1:] == tr[:-1]) & (fr[1:] == fr[:-1] + 1)
    out: list[np.ndarray | None] = [None] * tracks.num_frames
    to = fr[1:][step]
    a, b = xy[:-1][step], xy[1:][step]
    for t in np.unique(to):
        sel = to == t
        if sel.sum() >= 8:
            H, _ = cv2.findHomography(a[sel], b[sel], 0)
            out[int(t)] = H
    return out


def chained_motion(tracks: FeatureTracks, f0: float) -> tuple[np.ndarray, np.ndarray]:
    """The first guess: ``(R (T, 3, 3) camera_t_from_frame0, f (T,) px)`` from the chained frame-to-frame
    rotations and zooms, frame 0's focal ``f0``. A frame without a homography holds the camera still."""
    T = tracks.num_frames
    c = centre_of(tracks.image_size)
    R, f = np.tile(np.eye(3), (T, 1, 1)), np.full(T, float(f0))
    for t, H in enumerate(pair_homographies(tracks)):
        if t == 0:
            continue
        if H is None:
            R[t], f[t] = R[t - 1], f[t - 1]
            continue
        dR, f[t] = decompose(H, f[t - 1], c)
        R[t] = dR @ R[t - 1]
    return R, f


def middle_frame(R: np.ndarray, samples: int = 400) -> tuple[int, float]:
    """The frame whose optical axis is nearest, at worst, to every other's (the middle of a pan), and the
    widest angle between two frames' axes, degrees. ``R`` (T, 3, 3) camera_t_from_any."""
    T = len(R)
    idx = np.unique(np.linspace(0, T - 1, min(T, samples)).round().astype(int))
    axes = R[:, 2, :]                                   # each camera's optical axis, in the common frame
    cos = np.clip(axes @ axes[idx].T, -1.0, 1.0)
    worst = np.degrees(np.arccos(cos)).max(1)
    return int(np.argmin(worst)), float(worst.max())


@dataclass
class Adjusted:
    """What :func:`bundle_adjust` returns: ``rotation`` (T, 3, 3) camera_t_from_reference, ``focal`` (T,) px,
    ``residual`` (M,) px of each observation it used (outliers included) and ``frame`` (M,) its frame,
    ``iterations`` the solver's function evaluations."""
    rotation: np.ndarray
    focal: np.ndarray
    residual: np.ndarray
    frame: np.ndarray
    iterations: int

    def per_frame(self, T: int) -> np.ndarray:
        """(T,) median residual of each frame's observations, px (NaN for a frame without any)."""
        out = np.full(T, np.nan)
        order = np.argsort(self.frame, kind="stable")
        fr, r = self.frame[order], self.residual[order]
        cut = np.searchsorted(fr, np.arange(T + 1))
        for t in range(T):
            if cut[t + 1] > cut[t]:
                out[t] = np.median(r[cut[t]:cut[t + 1]])
        return out


def _skew(v: np.ndarray) -> np.ndarray:
    """(N, 3) -> (N, 3, 3) cross-product matrices ``[v]x``."""
    z = np.zeros(len(v))
    return np.stack([np.stack([z, -v[:, 2], v[:, 1]], 1), np.stack([v[:, 2], z, -v[:, 0]], 1),
                     np.stack([-v[:, 1], v[:, 0], z], 1)], 1)


def _right_jacobian(w: np.ndarray) -> np.ndarray:
    """(T, 3) rotation vectors -> (T, 3, 3) SO(3) right Jacobians, ``I - (1 - cos t)/t^2 W + (t - sin t)/t^3 W^2``
    (``W = [w]x``, ``t = |w|``)."""
    t = np.linalg.norm(w, axis=1)
    small = t < 1e-6
    ts = np.where(small, 1.0, t)
    a = np.where(small, 0.5, (1 - np.cos(ts)) / ts ** 2)
    b = np.where(small, 1.0 / 6.0, (ts - np.sin(ts)) / ts ** 3)
    W = _skew(w)
    return np.eye(3) - a[:, None, None] * W + b[:, None, None] * (W @ W)


def _rays(ang: np.ndarray) -> np.ndarray:
    """(N, 2) azimuth, elevation (rad) -> (N, 3) unit rays (OpenCV axes: x right, y down, z ahead)."""
    ce = np.cos(ang[:, 1])
    return np.stack([ce * np.sin(ang[:, 0]), np.sin(ang[:, 1]), ce * np.cos(ang[:, 0])], 1)


_GAUGE = 0.01          # weight of the reference rotation's pull to zero, working px per (focal px x radian)


def _focal(lf: np.ndarray) -> np.ndarray:
    """(T,) log focal lengths -> px; a trial step of the solver far out (e^30 px) stays finite."""
    return np.exp(np.clip(lf, -30.0, 30.0))


class _Problem:
    """The bundle adjustment's unknowns and residuals.

    Unknowns: the rotation vectors of every frame (3 each), the free log-focals, an (azimuth, elevation)
    per corner. ``focal``: measured (every focal free, the reference's weakly pulled
    towards ``f_prior``), assumed (the reference's held at ``f_prior``, the zoom free) or fixed (every
    frame's held there: no zoom). Held focals are constants, not pulls: the robust loss would weaken a
    pull. Residuals, in working px (``unit`` image px each): the observations; second differences of the
    rotation vectors and log-focals (a weak smoothness that also carries a frame without corners); the
    reference's rotation vector, weakly (the gauge: pinning it instead let a reference frame whose
    corners came out as outliers part from the rest by 3 degrees; the caller re-references after).
    """

    def __init__(self, frame, track, xy, T, ref, principal, unit, f_prior, focal="measured", smooth=0.02):
        self.frame, self.track, self.xy = frame, track, xy
        self.T, self.ref, self.N = T, ref, int(track.max()) + 1 if len(track) else 0
        self.c, self.unit, self.f_prior, self.smooth, self.focal = np.array(principal), unit, f_prior, smooth, focal
        self.lf_free = np.full(T, focal != "fixed") & ((np.arange(T) != ref) | (focal == "measured"))
        self._csr = None

    def pack(self, rv, lf, ang) -> np.ndarray:
        return np.concatenate([rv.ravel(), lf[self.lf_free], ang.ravel()])

    def unpack(self, x):
        n, m = 3 * self.T, int(self.lf_free.sum())
        rv = x[:n].reshape(-1, 3)
        lf = np.full(self.T, np.log(self.f_prior))
        lf[self.lf_free] = x[n:n + m]
        return rv, lf, x[n + m:].reshape(-1, 2)

    def project(self, x) -> np.ndarray:
        """(M, 2) px where the model puts each observation."""
        from scipy.spatial.transform import Rotation
        rv, lf, ang = self.unpack(x)
        R = Rotation.from_rotvec(rv).as_matrix()
        X = (R[self.frame] @ _rays(ang)[self.track][:, :, None])[:, :, 0]
        z = np.maximum(X[:, 2], 1e-6)
        return _focal(lf)[self.frame, None] * X[:, :2] / z[:, None] + self.c

    def residuals(self, x) -> np.ndarray:
        rv, lf, _ = self.unpack(x)
        r = ((self.project(x) - self.xy) / self.unit).ravel()
        fw = self.f_prior / self.unit                   # px a radian, working px
        acc = (rv[2:] - 2 * rv[1:-1] + rv[:-2]).ravel() * self.smooth * fw
        accf = (lf[2:] - 2 * lf[1:-1] + lf[:-2]) * self.smooth * fw
        prior = [0.05 * (lf[self.ref] - np.log(self.f_prior))] if self.focal == "measured" else []
        return np.concatenate([r, acc, accf, prior, _GAUGE * fw * rv[self.ref]])

    def _columns(self):
        """Column of each frame's rotation-vector components (T, 3), log-focal (T,) (-1: not an unknown) and
        the first ray column."""
        T = self.T
        rot_col = np.arange(3 * T).reshape(-1, 3)
        lf_col = np.full(T, -1)
        lf_col[self.lf_free] = 3 * T + np.arange(self.lf_free.sum())
        return rot_col, lf_col, 3 * T + int(self.lf_free.sum())

    def jacobian(self, x):
        """The residuals' derivatives, a scipy sparse matrix (:attr:`shape`). A rotation
        vector's through SO(3)'s right Jacobian: ``d(R(w) v)/dw = -R [v]x J_r(w)``."""
        from scipy.sparse import csr_matrix
        from scipy.spatial.transform import Rotation
        rv, lf, ang = self.unpack(x)
        R = Rotation.from_rotvec(rv).as_matrix()
        d = _rays(ang)[self.track]
        Rm = R[self.frame]
        X = (Rm @ d[:, :, None])[:, :, 0]
        z = np.maximum(X[:, 2], 1e-6)
        f = _focal(lf)[self.frame] / self.unit
        # d residual / d ray (M, 2, 3): rows (f/z) R[k] - (f X_k / z^2) R[2], written out (stacked 3x3
        # matmuls are slow in numpy)
        g = (f / z)[:, None, None]
        dpR = g * Rm[:, :2, :] - (g[:, :, 0] * X[:, :2] / z[:, None])[:, :, None] * Rm[:, 2:3, :]
        Jr = _right_jacobian(rv)[self.frame]
        axd = np.cross(dpR, d[:, None, :])               # row a times [d]x is a x d
        d_rot = -(axd @ Jr)
        a = ang[self.track]
        ca, sa, ce, se = np.cos(a[:, 0]), np.sin(a[:, 0]), np.cos(a[:, 1]), np.sin(a[:, 1])
        d_ang = np.stack([dpR[:, :, 0] * (ce * ca)[:, None] - dpR[:, :, 2] * (ce * sa)[:, None],
                          -dpR[:, :, 0] * (se * sa)[:, None] + dpR[:, :, 1] * ce[:, None]
                          - dpR[:, :, 2] * (se * ca)[:, None]], 2)
        d_lf = f[:, None] * X[:, :2] / z[:, None]
        rot_col, lf_col, ang0 = self._columns()
        M, rows, cols, vals = len(z), [], [], []
        for k in range(2):
            r = 2 * np.arange(M) + k
            for c in range(3):
                rows.append(r), cols.append(rot_col[self.frame, c]), vals.append(d_rot[:, k, c])
            rows.append(r), cols.append(lf_col[self.frame]), vals.append(d_lf[:, k])
            for c in range(2):
                rows.append(r), cols.append(ang0 + 2 * self.track + c), vals.append(d_ang[:, k, c])
        w = self.smooth * self.f_prior / self.unit
        r0, t = 2 * M, np.arange(1, self.T - 1)
        for dt, coef in ((-1, 1.0), (0, -2.0), (1, 1.0)):
            for k in range(3):
                rows.append(r0 + 3 * (t - 1) + k), cols.append(rot_col[t + dt, k]), vals.append(np.full(len(t), coef * w))
            rows.append(r0 + 3 * (self.T - 2) + t - 1), cols.append(lf_col[t + dt]), vals.append(np.full(len(t), coef * w))
        n_prior = int(self.focal == "measured")
        if n_prior:
            rows.append([r0 + 4 * max(self.T - 2, 0)]), cols.append([lf_col[self.ref]]), vals.append([0.05])
        rows.append(r0 + 4 * max(self.T - 2, 0) + n_prior + np.arange(3)), cols.append(rot_col[self.ref])
        vals.append(np.full(3, _GAUGE * self.f_prior / self.unit))
        if self._csr is None:                            # the pattern is the same at every call
            rows, cols = np.concatenate(rows), np.concatenate(cols)
            ok = np.flatnonzero(cols >= 0)
            order = ok[np.lexsort((cols[ok], rows[ok]))]
            self._csr = order, cols[order], np.searchsorted(rows[order], np.arange(self.shape[0] + 1))
        order, indices, indptr = self._csr
        return csr_matrix((np.concatenate(vals)[order], indices, indptr), shape=self.shape)

    @property
    def shape(self) -> tuple[int, int]:
        """(residuals, unknowns)."""
        n_prior = int(self.focal == "measured")
        return 2 * len(self.frame) + 4 * max(self.T - 2, 0) + n_prior + 3, self._columns()[2] + 2 * self.N


def select(tracks: FeatureTracks, per_frame: int) -> np.ndarray:
    """Indices of the observations the adjustment uses: in each frame the ``per_frame`` of the longest-lived
    corners, then only corners still seen in two frames or more."""
    life = np.bincount(tracks.track)[tracks.track]
    order = np.lexsort((-life, tracks.frame))
    fr = tracks.frame[order]
    rank = np.arange(len(fr)) - np.searchsorted(fr, fr)
    keep = np.sort(order[rank < per_frame])
    seen = np.bincount(tracks.track[keep], minlength=tracks.track.max() + 1 if len(keep) else 0)
    return keep[seen[tracks.track[keep]] >= 2]


def _first_rays(frame, track, xy, R, f, principal) -> np.ndarray:
    """(N, 2) azimuth, elevation of each corner's ray from its first observation (reference camera)."""
    first = np.unique(track, return_index=True)[1]
    t = frame[first]
    v = np.column_stack([(xy[first] - principal) / f[t, None], np.ones(len(first))])
    d = np.einsum("nji,nj->ni", R[t], v)               # R^T v: the ray in the reference camera
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    return np.column_stack([np.arctan2(d[:, 0], d[:, 2]), np.arcsin(np.clip(d[:, 1], -1, 1))])


def bundle_adjust(tracks: FeatureTracks, R0: np.ndarray, f0: np.ndarray, ref: int, f_prior: float,
                  focal: str, unit: float, per_frame: int = 150, rounds: int = 2) -> Adjusted:
    """Refine rotations ``R0`` (T, 3, 3, camera_t_from_reference, ``R0[ref]`` = I) and focals ``f0`` (T,) px
    over the corners' reprojections (soft-L1 at 1 working px of ``unit`` image px; each round after the
    first leaves out observations over 3 working px and 4x the median). ``focal``: measured (the turn makes
    it observable), assumed (the reference's is ``f_prior`` px, the zoom is measured) or fixed (every
    frame's is ``f_prior``: for a travelling camera, whose parallax free focals would take up: on
    run_track_panning.mp4 they ran to 9x the prior)."""
    from scipy.optimize import least_squares
    from scipy.spatial.transform import Rotation
    from threadpoolctl import threadpool_limits
    T, c = len(R0), np.array(centre_of(tracks.image_size))
    idx = select(tracks, per_frame)
    frame, xy = tracks.frame[idx], tracks.xy[idx]
    track = np.unique(tracks.track[idx], return_inverse=True)[1].ravel()
    rv, lf = Rotation.from_matrix(R0).as_rotvec(), np.log(f0)
    ang = _first_rays(frame, track, xy, R0, f0, c)
    use, nfev = np.ones(len(idx), bool), 0
    for _ in range(rounds):
        sub_track = np.unique(track[use], return_inverse=True)
        prob = _Problem(frame[use], sub_track[1].ravel(), xy[use], T, ref, c, unit, f_prior, focal)
        with threadpool_limits(1):      # BLAS threads on vectors this size only contend (4x slower on 2 cores)
            sol = least_squares(prob.residuals, prob.pack(rv, lf, ang[sub_track[0]]), jac=prob.jacobian,
                                method="trf", loss="soft_l1", f_scale=1.0, x_scale="jac", tr_solver="lsmr",
                                max_nfev=60, xtol=1e-10, ftol=1e-10)
        nfev += sol.nfev
        rv, lf, a = prob.unpack(sol.x)
        ang[sub_track[0]] = a
        full = _Problem(frame, track, xy, T, ref, c, unit, f_prior, focal)
        res = np.linalg.norm(full.project(full.pack(rv, lf, ang)) - xy, axis=1)
        use = res / unit < max(3.0, 4.0 * float(np.median(res[use])) / unit)
    R = Rotation.from_rotvec(rv).as_matrix()
    return Adjusted(R @ R[ref].T, _focal(lf), res, frame, nfev)
