"""A camera that travels over a floor: its pose per frame from floor points (ground-plane odometry).

A camera walking or driving beside the person (a tracking shot) is no rotation about its centre:
near and far background points move by different amounts, so no homography of the whole
background holds. The floor is the one surface whose 3D is known without a second view: the fit
gives it in the camera frame (``BodyFit.floor``, from the feet), so a floor pixel's ray meets it at
a known point. Floor corners are followed frame to frame (KLT, forward-backward checked,
:func:`track_floor`); each frame's pose comes from the world points of the corners seen before and
their pixels in it (RANSAC PnP, :func:`chain_poses`); a least-squares over all poses and the floor's
tilt refines them (:func:`refine_poses`); the feet fix the scale (:func:`feet_scale`).

Status: an experiment, not used by the pipeline (``benchmarks/travelling_camera.py`` measures
it). It recovers travel and turn on synthetic floors and leaves a still or turning camera in
place, but on ``run_track_panning.mp4`` floor points alone cannot tell a turn from a sideways
move (off-floor points miss by 14.9 px median): docs/experiments.md, "Moving cameras".

Conventions: OpenCV camera axes (x right, y down, z forward), metres; the world is the first
frame's camera (:func:`in_reference` re-expresses it in another frame's); a pose ``(R, t)`` is
camera_t_from_world, ``x_cam = R @ X + t``; a floor is ``(n, d)`` (4,) with ``n . X + d = 0``, ``n`` up
and ``d`` the reference camera's height (m); pixels are continuous image px (pixel ``(i, j)``
covers ``[i, i+1) x [j, j+1)``; ``K``'s principal point in the same px, the image centre at
``(w/2, h/2)``) at the tracks' image size.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Iterable

import numpy as np

from ..errors import MosculpError

# pyramidal Lucas-Kanade as the background follower (:mod:`.features`): 21 px windows, 4 levels
_LK = dict(winSize=(21, 21), maxLevel=4, criteria=(3, 30, 0.01))
_FB_PX = 0.5            # forward-backward disagreement above which a followed corner is dropped, px
_MIN_DISTANCE = 10      # between corners, px
_PNP_PX = 2.0           # RANSAC PnP inlier distance, px
_MIN_POINTS = 12        # floor points a frame's pose needs


@dataclass
class FloorTracks:
    """Floor corners followed over ``T`` frames, ``M`` observations: ``frame`` (M,) int, ``track``
    (M,) int (which followed corner), ``xy`` (M, 2) float64 px at ``image_size`` (w, h)."""

    frame: np.ndarray
    track: np.ndarray
    xy: np.ndarray
    image_size: tuple[int, int]
    num_frames: int


def intersect_floor(xy: np.ndarray, K: np.ndarray, R: np.ndarray, t: np.ndarray, floor: np.ndarray) -> np.ndarray:
    """(N, 2) px seen by the camera ``K`` (3, 3), pose ``(R, t)`` -> (N, 3) world points (m) where
    their rays meet ``floor`` (4,) (world frame); NaN for rays parallel to it or meeting it behind."""
    xy = np.asarray(xy, np.float64).reshape(-1, 2)
    rays = np.concatenate([xy, np.ones((len(xy), 1))], 1) @ np.linalg.inv(K).T @ R   # world directions
    centre = -R.T @ t
    n, d = floor[:3], floor[3]
    denom = rays @ n
    with np.errstate(all="ignore"):
        s = -(centre @ n + d) / denom
    s = np.where((np.abs(denom) > 1e-9) & (s > 0), s, np.nan)
    return centre + s[:, None] * rays


def project(X: np.ndarray, K: np.ndarray, R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """(N, 3) world points (m) -> (N, 2) px in the camera ``K``, pose ``(R, t)`` (NaN behind it)."""
    c = np.asarray(X, np.float64) @ R.T + t
    with np.errstate(all="ignore"):
        uv = c @ K.T
        out = uv[:, :2] / uv[:, 2:3]
    return np.where(c[:, 2:3] > 1e-6, out, np.nan)


def _follow(prev: np.ndarray, cur: np.ndarray, pts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """KLT ``pts`` (N, 2) float32 pixel-index px from ``prev`` to ``cur`` (grey): (new (N, 2), ok (N,))
    with the forward-backward check."""
    import cv2
    if not len(pts):
        return pts, np.zeros(0, bool)
    p1, st, _ = cv2.calcOpticalFlowPyrLK(prev, cur, pts.reshape(-1, 1, 2), None, **_LK)
    p0, st2, _ = cv2.calcOpticalFlowPyrLK(cur, prev, p1, None, **_LK)
    p1, p0 = p1.reshape(-1, 2), p0.reshape(-1, 2)
    ok = (st.ravel() == 1) & (st2.ravel() == 1) & (np.linalg.norm(p0 - pts, axis=1) < _FB_PX)
    return p1, ok


def _inside(region: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """(N,) bool: pixel-index points ``pts`` (N, 2) fall in ``region`` (H, W) bool."""
    h, w = region.shape
    xi, yi = np.round(pts[:, 0]).astype(int), np.round(pts[:, 1]).astype(int)
    ok = (xi >= 0) & (yi >= 0) & (xi < w) & (yi < h)
    ok[ok] = region[yi[ok], xi[ok]]
    return ok


def track_floor(frames: Iterable[np.ndarray], regions: Iterable[np.ndarray], max_corners: int = 400,
                quality: float = 0.005, keep: Iterable[np.ndarray] | None = None) -> FloorTracks:
    """Follow corners of the floor through ``frames`` ((H, W) uint8 grey or (H, W, 3) RGB): ``regions``
    per frame (H, W) bool, where floor corners may be (the floor, less the person). A corner is followed
    while KLT there and back agrees and it stays in the region; each frame is topped up to
    ``max_corners`` new corners (GFTT, ``quality`` of the strongest). ``keep``: per frame (H, W) bool
    where a corner already followed may go on (default ``regions``: a floor corner that walks out of
    the region below the feet is still on the floor while the person does not cover it)."""
    import cv2
    pts, ids, next_id, prev = np.zeros((0, 2), np.float32), np.zeros(0, int), 0, None
    obs_f, obs_i, obs_xy, size, T = [], [], [], None, 0
    keep = iter(keep) if keep is not None else None
    for t, (img, region) in enumerate(zip(frames, regions)):
        g = cv2.cvtColor(img, cv2.COLOR_RGB2GRAY) if img.ndim == 3 else np.asarray(img, np.uint8)
        region = np.asarray(region, bool)
        if region.shape != g.shape:
            raise MosculpError(f"track_floor: frame {t}'s region is {region.shape}, its image {g.shape}")
        size, T = (g.shape[1], g.shape[0]), t + 1
        stay = region if keep is None else np.asarray(next(keep), bool)
        if prev is not None:
            p1, ok = _follow(prev, g, pts)
            ok &= _inside(stay, p1)
            pts, ids = p1[ok], ids[ok]
        m = region.astype(np.uint8) * 255
        for x, y in np.round(pts).astype(int):
            cv2.circle(m, (int(x), int(y)), _MIN_DISTANCE, 0, -1)
        n = max_corners - len(pts)
        c = cv2.goodFeaturesToTrack(g, n, quality, _MIN_DISTANCE, mask=m, blockSize=7) if n > 0 else None
        if c is not None:
            c = c.reshape(-1, 2).astype(np.float32)
            pts, ids = np.concatenate([pts, c]), np.concatenate([ids, np.arange(next_id, next_id + len(c))])
            next_id += len(c)
        obs_f.append(np.full(len(pts), t))
        obs_i.append(ids.copy())
        obs_xy.append(pts.astype(np.float64) + 0.5)
        prev = g
    if not T:
        raise MosculpError("track_floor: no frames")
    return FloorTracks(np.concatenate(obs_f), np.concatenate(obs_i), np.concatenate(obs_xy), size, T)


def _pnp(X: np.ndarray, x: np.ndarray, K: np.ndarray, R0: np.ndarray, t0: np.ndarray):
    """RANSAC PnP from world points ``X`` (N, 3) and their px ``x`` (N, 2), started at ``(R0, t0)``:
    ``(R, t, inliers (N,) bool)`` or None when it fails."""
    import cv2
    rv0, _ = cv2.Rodrigues(R0)
    ok, rv, tv, inl = cv2.solvePnPRansac(X, x, K, None, rv0.copy(), t0.reshape(3, 1).copy(), useExtrinsicGuess=True,
                                         iterationsCount=200, reprojectionError=_PNP_PX, confidence=0.999,
                                         flags=cv2.SOLVEPNP_ITERATIVE)
    if not ok or inl is None or len(inl) < _MIN_POINTS:
        return None
    mask = np.zeros(len(X), bool)
    mask[inl.ravel()] = True
    rv, tv = cv2.solvePnPRefineLM(X[mask], x[mask], K, None, rv, tv)
    return cv2.Rodrigues(rv)[0], tv.ravel(), mask


def frame_intrinsics(K: np.ndarray, T: int) -> np.ndarray:
    """``K`` (3, 3) (one camera) or (T, 3, 3) (a zoom: one per frame), px -> (T, 3, 3)."""
    K = np.asarray(K, np.float64)
    if K.shape == (3, 3):
        return np.repeat(K[None], T, 0)
    if K.shape != (T, 3, 3):
        raise MosculpError(f"camera travel: intrinsics must be (3, 3) or ({T}, 3, 3), got {K.shape}")
    return K


def chain_poses(tracks: FloorTracks, K: np.ndarray, floor: np.ndarray):
    """Each frame's pose from the floor corners seen before it: ``(R (T, 3, 3), t (T, 3) m, inlier (M,)
    bool per observation, lost (T,) bool)``; ``K`` (3, 3) or (T, 3, 3) px. Frame 0 is the world (identity); a corner's world point is
    its ray's meeting with ``floor`` (4,) in the first frame with a pose that sees it; frame t's pose
    is RANSAC PnP of the corners seen in it with a world point. A frame without enough (``lost``)
    keeps the previous pose (a camera at rest over it)."""
    T = tracks.num_frames
    K = frame_intrinsics(K, T)
    R, t = np.repeat(np.eye(3)[None], T, 0), np.zeros((T, 3))
    world = np.full((int(tracks.track.max(initial=-1)) + 1, 3), np.nan)
    inlier, lost = np.zeros(len(tracks.frame), bool), np.zeros(T, bool)
    order = np.argsort(tracks.frame, kind="stable")
    bounds = np.searchsorted(tracks.frame[order], np.arange(T + 1))
    for f in range(T):
        rows = order[bounds[f]:bounds[f + 1]]
        ids, xy = tracks.track[rows], tracks.xy[rows]
        if f:
            known = np.isfinite(world[ids]).all(1)
            got = _pnp(world[ids[known]], xy[known], K[f], R[f - 1], t[f - 1]) if known.sum() >= _MIN_POINTS else None
            if got is None:
                R[f], t[f], lost[f] = R[f - 1], t[f - 1], True
            else:
                R[f], t[f], m = got
                inlier[rows[np.flatnonzero(known)[m]]] = True
        new = ~np.isfinite(world[ids]).all(1)
        world[ids[new]] = intersect_floor(xy[new], K[f], R[f], t[f], floor)
        inlier[rows[new]] = np.isfinite(world[ids[new]]).all(1)
    return R, t, inlier, lost


def _rotations(rv: np.ndarray) -> np.ndarray:
    """(N, 3) rotation vectors (rad) -> (N, 3, 3) matrices (Rodrigues)."""
    from scipy.spatial.transform import Rotation
    return Rotation.from_rotvec(rv).as_matrix()


def _plane_basis(n: np.ndarray) -> np.ndarray:
    """(2, 3) two unit vectors orthogonal to the unit ``n`` (3,) and to each other."""
    a = np.eye(3)[int(np.argmin(np.abs(n)))]
    u = np.cross(n, a)
    u /= np.linalg.norm(u)
    return np.stack([u, np.cross(n, u)])


def _unpack(p: np.ndarray, T: int, floor: np.ndarray, basis: np.ndarray):
    """Parameters -> (R (T, 3, 3), t (T, 3), floor (4,), focal factor, k1): frame 0 fixed at identity,
    the floor's height fixed (the scale), its tilt two parameters; then, when the lens is fitted, the
    log of the focal's factor and the radial distortion k1 (1 and 0 otherwise)."""
    R = np.concatenate([np.eye(3)[None], _rotations(p[:6 * (T - 1)].reshape(-1, 6)[:, :3])])
    t = np.concatenate([np.zeros((1, 3)), p[:6 * (T - 1)].reshape(-1, 6)[:, 3:]])
    g = p[6 * (T - 1):]
    n = floor[:3] + g[:2] @ basis
    lens = (float(np.exp(g[2])), float(g[3])) if len(g) > 2 else (1.0, 0.0)
    return R, t, np.concatenate([n / np.linalg.norm(n), floor[3:4]]), *lens


def scaled_focal(K: np.ndarray, factor: float) -> np.ndarray:
    """(T, 3, 3) intrinsics with the focal lengths times ``factor`` (principal point kept)."""
    K = np.array(K, np.float64)
    K[:, 0, 0] *= factor
    K[:, 1, 1] *= factor
    return K


def _distort(u: np.ndarray, k1: float) -> np.ndarray:
    """(N, 2) ideal normalised coordinates -> as seen through a lens of radial distortion ``k1``."""
    return u * (1 + k1 * (u ** 2).sum(1, keepdims=True))


def _undistort(u: np.ndarray, k1: float) -> np.ndarray:
    """The inverse of :func:`_distort` (fixed-point: 1e-4 px at |k1| r^2 < 0.1)."""
    v = u
    for _ in range(8):
        v = u / (1 + k1 * (v ** 2).sum(1, keepdims=True))
    return v


def _anchors(tracks: FloorTracks, use: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(M,) index of each used observation's track's first used observation, and (M,) bool: the
    observation is a residual (used and not that first one)."""
    first = np.full(int(tracks.track.max(initial=-1)) + 1, -1)
    idx = np.flatnonzero(use)
    idx = idx[np.lexsort((tracks.frame[idx], tracks.track[idx]))]
    tr = tracks.track[idx]
    head = np.r_[True, tr[1:] != tr[:-1]]
    first[tr[head]] = idx[head]
    anchor = np.where(use, first[tracks.track], -1)
    return anchor, use & (anchor >= 0) & (anchor != np.arange(len(use)))


def floor_residuals(tracks: FloorTracks, K: np.ndarray, R: np.ndarray, t: np.ndarray, floor: np.ndarray,
                    anchor: np.ndarray, rows: np.ndarray, k1: float = 0.0) -> np.ndarray:
    """(len(rows), 2) px: observation ``rows``' pixels less the projection, through their frame's pose,
    of the floor point their track's ``anchor`` observation sees (its ray through its frame's pose
    meeting ``floor``). ``K`` (T, 3, 3) px, ``R`` (T, 3, 3), ``t`` (T, 3) m, ``floor`` (4,); ``k1``: the
    lens's radial distortion (normalised coordinates)."""
    a = anchor[rows]
    fa, fb = tracks.frame[a], tracks.frame[rows]
    Ki = np.linalg.inv(K)
    u = np.einsum("nij,nj->ni", Ki[fa], np.concatenate([tracks.xy[a], np.ones((len(a), 1))], 1))[:, :2]
    rays = np.concatenate([_undistort(u, k1) if k1 else u, np.ones((len(a), 1))], 1)
    rays = np.einsum("nij,ni->nj", R[fa], rays)                       # world directions (R^T ray)
    centre = -np.einsum("nij,ni->nj", R[fa], t[fa])
    with np.errstate(all="ignore"):
        s = -(centre @ floor[:3] + floor[3]) / (rays @ floor[:3])
        X = centre + s[:, None] * rays
        c = np.einsum("nij,nj->ni", R[fb], X) + t[fb]
        u = c[:, :2] / c[:, 2:3]
        u = _distort(u, k1) if k1 else u
        uv = np.einsum("nij,nj->ni", K[fb], np.concatenate([u, np.ones((len(u), 1))], 1))
        return uv[:, :2] - tracks.xy[rows]


def _sparsity(tracks: FloorTracks, anchor: np.ndarray, rows: np.ndarray, T: int, G: int = 2):
    """The Jacobian's pattern of :func:`refine_poses`: 2 residuals per row, touching its frame's
    and its anchor's frame's 6 parameters (none for frame 0) and the ``G`` shared ones (floor, lens)."""
    from scipy.sparse import coo_matrix
    r, c = [], []
    rr = np.arange(2 * len(rows)).reshape(-1, 2)
    for f in (tracks.frame[rows], tracks.frame[anchor[rows]]):
        sel = f > 0
        cols = 6 * (f[sel, None] - 1) + np.arange(6)                          # (n, 6)
        r.append(np.repeat(rr[sel], 6, axis=1).ravel())
        c.append(np.tile(cols, 2).ravel())
    nc = 6 * (T - 1)
    r.append(np.repeat(np.arange(2 * len(rows)), G))
    c.append(np.tile(nc + np.arange(G), 2 * len(rows)))
    r, c = np.concatenate(r), np.concatenate(c)
    J = coo_matrix((np.ones(len(r), np.int8), (r, c)), shape=(2 * len(rows), nc + G)).tocsr()
    J.data[:] = 1
    return J


def refine_poses(tracks: FloorTracks, K: np.ndarray, R: np.ndarray, t: np.ndarray, floor: np.ndarray,
                 use: np.ndarray, rounds: int = 2, outlier_px: float = 3.0, max_nfev: int = 30, lens: bool = False):
    """Least squares over every frame's pose and the floor's tilt: each used observation of a corner
    against the floor point its track's first used observation sees (:func:`floor_residuals`),
    Huber at 1 px. Frame 0 and the floor's height stay fixed (the world and the scale). ``use`` (M,)
    bool: the observations to use (:func:`chain_poses`' inliers); after each round those over
    ``outlier_px`` are dropped. ``lens``: fit a factor on every frame's focal and a radial distortion
    too. Returns ``(R (T, 3, 3), t (T, 3) m, floor (4,), residual (M,) px`` (NaN for the unused and the
    anchors)``, lens (focal factor, k1))``."""
    from scipy.optimize import least_squares
    T = len(R)
    K = frame_intrinsics(K, T)
    n0 = np.asarray(floor[:3], np.float64) / np.linalg.norm(floor[:3])
    basis, fl = _plane_basis(n0), np.concatenate([n0, np.asarray(floor[3:4], np.float64)])
    from scipy.spatial.transform import Rotation
    p = np.concatenate([np.concatenate([Rotation.from_matrix(R[1:]).as_rotvec(), t[1:]], 1).ravel(),
                        np.zeros(4 if lens else 2)])
    use = np.asarray(use, bool).copy()
    res = np.full(len(use), np.nan)
    for _ in range(rounds):
        anchor, rows_m = _anchors(tracks, use)
        rows = np.flatnonzero(rows_m)
        if T < 2 or len(rows) < _MIN_POINTS:
            break

        def fun(q):
            Rq, tq, fq, fs, k1 = _unpack(q, T, fl, basis)
            e = floor_residuals(tracks, scaled_focal(K, fs), Rq, tq, fq, anchor, rows, k1).ravel()
            return np.nan_to_num(e, nan=1e3)

        sol = least_squares(fun, p, jac_sparsity=_sparsity(tracks, anchor, rows, T, len(p) - 6 * (T - 1)),
                            loss="huber", f_scale=1.0, x_scale="jac", method="trf", tr_solver="lsmr", max_nfev=max_nfev)
        p = sol.x
        res[:] = np.nan
        res[rows] = np.linalg.norm(fun(p).reshape(-1, 2), axis=1)
        use[rows[~(res[rows] <= outlier_px)]] = False
    R, t, fl, fs, k1 = _unpack(p, T, fl, basis)
    return R, t, fl, res, (fs, k1)


def camera_centres(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """(T, 3, 3), (T, 3) poses -> (T, 3) camera centres in the world, m (``-R^T t``)."""
    return -np.einsum("tji,tj->ti", R, t)


def in_reference(R: np.ndarray, t: np.ndarray, reference: int) -> tuple[np.ndarray, np.ndarray]:
    """Poses re-expressed with frame ``reference``'s camera as the world: ``(R' (T, 3, 3), t' (T, 3))``
    with ``x_t = R'_t x_ref + t'_t``."""
    Rr, tr = R[reference], t[reference]
    R2 = R @ Rr.T
    return R2, t - np.einsum("tij,j->ti", R2, tr)


def floor_in_reference(floor: np.ndarray, R: np.ndarray, t: np.ndarray, reference: int) -> np.ndarray:
    """(4,) world floor -> (4,) the same plane in frame ``reference``'s camera."""
    n = R[reference] @ floor[:3]
    return np.concatenate([n, [floor[3] - n @ t[reference]]])


def feet_scale(points: np.ndarray, offsets: np.ndarray, R: np.ndarray, t: np.ndarray, floor: np.ndarray,
               contact_share: float = 0.5) -> float:
    """The factor that brings the odometry's scale to the body's: ``points`` (T, K, 3) m, the body's
    lowest points (feet) in each frame's own camera, ``offsets`` (K,) m their height over a floor they
    rest on; frame t's lowest point (less its offset) rests at its camera height ``s * h_t`` below it
    in the frames of contact. ``contact_share`` of the frames with the lowest feet (relative to h_t)
    are taken as contacts; returns the median ``s`` over them."""
    n_t = np.einsum("tij,j->ti", R, floor[:3])                         # up in each camera
    h_t = floor[3] - np.einsum("ti,ti->t", n_t, t)                      # camera heights, odometry's scale
    low = np.nanmin(np.einsum("tkj,tj->tk", points, n_t) - offsets, axis=1)   # lowest point's level, m
    s = -low / h_t
    s = s[np.isfinite(s)]
    if not len(s):
        raise MosculpError("feet_scale: no frame with finite feet")
    return float(np.median(np.sort(s)[::-1][:max(1, int(round(contact_share * len(s))))]))


def undistort_px(xy: np.ndarray, K: np.ndarray, k1: float) -> np.ndarray:
    """(N, 2) px seen through a lens of radial distortion ``k1`` (intrinsics ``K`` (3, 3)) -> (N, 2) px
    of the ideal pinhole (:func:`refine_poses` with ``lens``)."""
    xy = np.asarray(xy, np.float64).reshape(-1, 2)
    if not k1:
        return xy
    u = (xy - K[:2, 2]) / np.diag(K)[:2]
    return _undistort(u, k1) * np.diag(K)[:2] + K[:2, 2]
