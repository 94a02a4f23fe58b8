"""The floor and the up direction of a clip, from the fitted body over the whole clip.

All in the camera frame (OpenCV: x right, y down, z forward, metres). A floor is a plane
``(n, d)`` (4,), ``n . x + d = 0``, ``n`` the unit up; ``n . x + d`` is a point's height (m).

The estimate (:func:`estimate_floor`) is a search over up directions of a cost with four parts:

- **contacts**: every frame's lowest body points (any keypoint: feet, hands, knees, head),
  each less its :data:`CONTACT_OFFSET` (a joint centre sits that far above the skin that
  touches the floor), are either on the floor (within a few cm, cheap) or above it (a capped
  cost: a raised hand or a jump costs the same whatever the plane), so the plane that most
  points of most frames rest on wins; a person upside down rests on the hands;
- **above**: a point under the floor costs four times as much as one as far above it, capped
  (one badly fitted frame cannot pull the floor down);
- **balance**: in the frames where the person is nearly still, the pelvis stands over the
  points that carry it (gravity), so the pelvis's offset from them across ``n`` costs;
- **lines**: where the camera stands still and the scene has straight edges, the up that their
  vanishing points support (:mod:`mosculp.camera.lines`); strong lines relax the roll prior;
- **prior**: the camera's roll near zero (10 deg), its pitch broad (40 deg looking down, 15 deg
  looking up), its height above the floor free up to 5 m (higher costs; under the floor:
  excluded).
  Without the pitch and height priors the plane of a planar motion's front or back (a
  cartwheel's, all at one depth) fits the lowest points as well as the floor.

Up is never taken from the body's own orientation, so a person upside down for part of the
clip (a handstand, a cartwheel) does not turn the world over, and the body's orientation is
never forced upright. The normal is searched on a grid of roll and pitch (:func:`floor_angles`)
over every camera the prior allows (up within the camera's upper half, a camera at floor level
up to one looking steeply down), then refined on finer grids.
"""
from __future__ import annotations

import math

import numpy as np

from ..errors import MosculpError
from .model import COCO23, KP

#: Height (m) of each COCO-23 keypoint above the floor when that body part rests on it: Anny's
#: rest pose measured for the feet (toes 1.5-1.8 cm, heel 3.4 cm, ankle 9 cm above the sole);
#: a wrist over a flat palm 4 cm; 5 cm (a joint centre under the skin) for the others.
CONTACT_OFFSET = np.array([{"ankle": 0.09, "big_toe": 0.018, "small_toe": 0.015, "heel": 0.034,
                            "wrist": 0.04}.get(n.split("_", 1)[-1], 0.05) for n in COCO23])
FOOT_POINTS = ([KP[f"left_{p}"] for p in ("ankle", "big_toe", "small_toe", "heel")],
               [KP[f"right_{p}"] for p in ("ankle", "big_toe", "small_toe", "heel")])
SIGMA = 0.03            # m: a contact's spread about the floor
CAP = 4.0               # a point more than 2 sigma above the floor: in the air
BELOW = 4.0             # a point under the floor costs this times more ...
CAP_BELOW = 25.0        # ... up to this
BALANCE_SIGMA = 0.15    # m: the pelvis's horizontal offset from its support
ROLL_SIGMA, PITCH_SIGMA = 10.0, 40.0   # deg; PITCH_SIGMA for a camera looking down, ...
PITCH_UP_SIGMA = 15.0                  # ... this for one looking up (rare; a planar motion's front is no floor)
CAMERA_HIGH = 5.0                      # m: cameras up to this height cost nothing
SECONDARY = 0.3                        # a frame's other low points count this much (its lowest: 1)
LOWEST = 8              # the lowest points per frame that can touch the floor


def floor_angles(floor: np.ndarray) -> tuple[float, float]:
    """(4,) floor plane (camera frame) -> (roll, pitch) in degrees.

    roll: the angle of the floor normal projected on the image plane from the image's up (-y),
    > 0 when it leans to the image right; pitch: the angle between the normal and the camera's -y
    in the y-z plane, > 0 when the camera looks down (the normal leans towards the camera)."""
    n = np.asarray(floor, np.float64)[:3]
    return math.degrees(math.atan2(n[0], -n[1])), math.degrees(math.atan2(-n[2], -n[1]))


def normal_of_angles(roll_deg, pitch_deg) -> np.ndarray:
    """Inverse of :func:`floor_angles` for the normal: (...) roll, pitch (deg, |.| < 90) ->
    (..., 3) unit normals n proportional to (tan roll, -1, -tan pitch)."""
    r, p = np.radians(np.asarray(roll_deg, np.float64)), np.radians(np.asarray(pitch_deg, np.float64))
    n = np.stack(np.broadcast_arrays(np.tan(r), -np.ones_like(r + p), -np.tan(p)), -1)
    return n / np.linalg.norm(n, axis=-1, keepdims=True)


def below_floor_share(X: np.ndarray, floor: np.ndarray, tol: float = 0.05) -> float:
    """(T, K, 3) camera-frame points (m), (4,) floor -> the share of frames whose lowest point
    is more than ``tol`` m under the floor."""
    X = np.asarray(X, np.float64)
    h = (X @ np.asarray(floor, np.float64)[:3] + floor[3]).min(-1)
    return float((h < -tol).mean()) if len(h) else 0.0


def point_cost(r: np.ndarray) -> np.ndarray:
    """(...) heights above the floor, less the contact offsets (m) -> (...) the contact cost:
    (r / SIGMA)^2 capped at CAP above the floor, BELOW times that capped at CAP_BELOW under it."""
    q = (r / SIGMA) ** 2
    return np.where(r >= 0, np.minimum(q, CAP), np.minimum(BELOW * q, CAP_BELOW))


def solve_level(x: np.ndarray, level: np.ndarray, rounds: int = 4) -> np.ndarray:
    """(N, P) points' heights along each of N normals (less offsets), (N,) start levels ->
    (N,) floor levels f (m) that lower sum point_cost(x - f): rounds of the weighted mean of the
    points on the quadratic parts of the cost (a point on a cap does not move f)."""
    f = np.asarray(level, np.float64).copy()
    for _ in range(rounds):
        r = x - f[:, None]
        up = (r >= 0) & (r < SIGMA * math.sqrt(CAP))
        down = (r < 0) & (r > -SIGMA * math.sqrt(CAP_BELOW / BELOW))
        w = up + BELOW * down
        ok = w.sum(1) > 0
        f = np.where(ok, (w * x).sum(1) / np.maximum(w.sum(1), 1e-12), f)
    return f


def _levels_grid(m: np.ndarray, x: np.ndarray, count: int = 32) -> np.ndarray:
    """(N, T) per-frame lowest heights, (N, P) all candidate heights -> (N,) the level, of
    ``count`` between the frames' lowest and their median, that costs the frames' lowest points
    least, refined by :func:`solve_level` on all the candidates."""
    lo = np.percentile(m, 1, axis=1) - 0.05
    hi = np.percentile(m, 50, axis=1) + 0.02
    grid = lo[:, None] + (hi - lo)[:, None] * np.linspace(0, 1, count)[None]          # (N, G)
    cost = point_cost(m[:, None, :] - grid[..., None]).sum(-1)                         # (N, G)
    return solve_level(x, grid[np.arange(len(grid)), cost.argmin(1)])


def floor_cost(X: np.ndarray, pelvis: np.ndarray, still: np.ndarray, roll: np.ndarray, pitch: np.ndarray,
               chunk: int = 64, lines=None) -> tuple[np.ndarray, np.ndarray]:
    """The cost of N candidate up directions (the module docstring's parts).

    (T, 23, 3) keypoints, (T, 3) pelvis (m, camera frame), (T,) stillness weights in [0, 1],
    (N,) roll and pitch (deg), ``lines`` a :class:`~mosculp.camera.lines.SceneLines` or None ->
    ((N,) cost, (N,) floor level f (m): the plane n . x = f)."""
    T = len(X)
    n_all = normal_of_angles(roll, pitch)
    roll, pitch = np.asarray(roll, np.float64), np.asarray(pitch, np.float64)
    prior = T * (roll_prior_share(lines) * (roll / ROLL_SIGMA) ** 2
                 + (pitch / np.where(pitch < 0, PITCH_UP_SIGMA, PITCH_SIGMA)) ** 2)
    if lines is not None:
        prior = prior + T * lines.cost(n_all)
    cost, level = np.empty(len(n_all)), np.empty(len(n_all))
    L = min(LOWEST, X.shape[1])
    for a in range(0, len(n_all), chunk):
        n = n_all[a:a + chunk]
        H = np.einsum("tkc,nc->ntk", X, n) - CONTACT_OFFSET[None, None]                 # (N, T, 23)
        idx = np.argpartition(H, L - 1, axis=2)[..., :L]
        x = np.take_along_axis(H, idx, 2)                                               # (N, T, L)
        f = _levels_grid(x.min(2), x.reshape(len(n), -1))
        r = x - f[:, None, None]
        w = np.where(x == x.min(2, keepdims=True), 1.0, SECONDARY)                     # the frame's lowest: 1
        c = (w * point_cost(r)).sum((1, 2))
        sup = r < 2 * SIGMA                                                             # carrying points
        P = X[np.arange(T)[None, :, None], idx]                                          # (N, T, L, 3)
        s = (sup[..., None] * P).sum(2) / np.maximum(sup.sum(2), 1)[..., None]
        v = pelvis[None] - s
        across = (v ** 2).sum(-1) - np.einsum("ntc,nc->nt", v, n) ** 2
        bal = np.minimum(across / BALANCE_SIGMA ** 2, CAP) * (still[None] * sup.any(2))
        cost[a:a + chunk], level[a:a + chunk] = c + bal.sum(1) + T * height_prior(-f), f
    return cost + prior, level


def roll_prior_share(lines) -> float:
    """How much of the roll prior stands (1: all) given the scene's lines: the prior says a camera
    is held level when nothing says otherwise; lines of full strength
    (:attr:`~mosculp.camera.lines.SceneLines.strength`) say otherwise, and keep a quarter of it."""
    return 1.0 if lines is None else 1.0 - 0.75 * float(lines.strength)


def height_prior(h: np.ndarray) -> np.ndarray:
    """(...) camera heights above the floor (m) -> (...) the per-frame prior cost: 0 up to
    :data:`CAMERA_HIGH`, then log-normal with a factor-2 spread (twice as high costs 1),
    :data:`CAP_BELOW` for a camera under the floor (the floor cannot hide the camera)."""
    q = (np.log(np.maximum(h, CAMERA_HIGH) / CAMERA_HIGH) / math.log(2.0)) ** 2
    return np.where(h > 0, np.minimum(q, CAP_BELOW), CAP_BELOW)


def stillness(pelvis: np.ndarray, fps: float, speed: float = 0.4) -> np.ndarray:
    """(T, 3) pelvis (m) -> (T,) weights exp(-(v / speed)^2) of its speed v (m/s, central
    differences of the pelvis averaged over 0.3 s): 1 where the person is still (balanced over
    what carries them), ~0 in motion."""
    from scipy.ndimage import uniform_filter1d
    if len(pelvis) < 2:
        return np.ones(len(pelvis))
    smooth = uniform_filter1d(pelvis, max(1, int(round(0.3 * fps))), axis=0, mode="nearest")   # fit jitter
    v = np.linalg.norm(np.gradient(smooth, axis=0), axis=-1) * fps
    return np.exp(-(v / speed) ** 2)


def search_up(X: np.ndarray, pelvis: np.ndarray, still: np.ndarray, lines=None) -> tuple[float, float]:
    """(T, 23, 3) keypoints, (T, 3) pelvis, (T,) stillness, the scene's lines (or None) -> the (roll, pitch) in deg of the
    least :func:`floor_cost`: a 4 deg grid over roll -44..44 and pitch -76..88 (a camera at floor
    level up to one looking almost straight down), then 1 and 0.2 deg grids around each of the 3 best."""
    r, p = np.meshgrid(np.arange(-44.0, 44.01, 4.0), np.arange(-76.0, 88.01, 4.0), indexing="ij")
    cost, _ = floor_cost(X, pelvis, still, r.ravel(), p.ravel(), lines=lines)
    starts = [(float(a), float(b)) for a, b in zip(r.ravel()[np.argsort(cost)[:3]], p.ravel()[np.argsort(cost)[:3]])]
    best, best_cost = starts[0], np.inf
    for start in starts:                               # the cost is rugged: refine the 3 best
        at = start
        for step, span in ((1.0, 4.0), (0.2, 1.0)):
            off = np.arange(-span, span + step / 2, step)
            dr, dp = np.meshgrid(off, off, indexing="ij")
            rr, pp = at[0] + dr.ravel(), np.clip(at[1] + dp.ravel(), -89.0, 89.0)
            c, _ = floor_cost(X, pelvis, still, rr, pp, lines=lines)
            k = int(np.argmin(c))
            at = (float(rr[k]), float(pp[k]))
        if c[k] < best_cost:
            best, best_cost = at, float(c[k])
    return best


def world_from_floor(floor: np.ndarray, origin: np.ndarray) -> np.ndarray:
    """(4,) floor, (3,) a camera-frame point (m) -> (4, 4) world_from_camera: the floor at z = 0
    with the world origin under ``origin``, Z up, X along the camera's x laid on the floor."""
    n, d = np.asarray(floor[:3], np.float64), float(floor[3])
    o = origin - (origin @ n + d) * n
    x = np.array([1.0, 0, 0]) - n[0] * n
    x /= np.linalg.norm(x)
    Rwc = np.stack([x, np.cross(n, x), n])                             # rows: world axes in camera coords
    wfc = np.eye(4)
    wfc[:3, :3] = Rwc
    wfc[:3, 3] = -Rwc @ o
    return wfc


def foot_contacts(X: np.ndarray, floor: np.ndarray, fps: float, height: float = 0.05,
                  speed: float = 0.5) -> np.ndarray:
    """(T, 23, 3) keypoints (m), (4,) floor -> (T, 2) bool, left/right foot resting: its lowest
    point (less :data:`CONTACT_OFFSET`) within ``height`` m of the floor and the foot (the mean
    of its points: the lowest one may switch from toe to heel) moving less than ``speed`` m/s."""
    T = len(X)
    h = X @ floor[:3] + floor[3] - CONTACT_OFFSET
    out = np.zeros((T, 2), bool)
    for s, ks in enumerate(FOOT_POINTS):
        foot = X[:, ks].mean(1)
        v = np.zeros(T)
        if T > 1:
            step = np.linalg.norm(np.diff(foot, axis=0), axis=-1) * fps
            v[1:], v[0] = step, step[0]
        out[:, s] = (h[:, ks].min(1) < height) & (v < speed)
    return out


def fit_floor(X: np.ndarray, fps: float, max_frames: int = 400, lines=None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(T, 23, 3) camera-frame keypoints (m) of the whole clip, frame rate (frames/s), the scene's
    straight lines (:class:`~mosculp.camera.lines.SceneLines`, None: none) ->
    floor plane (4,) (n up, n . x + d = 0), world_from_camera (4, 4) (floor at z = 0 under the
    first frame's pelvis, Z up), contact (T, 2) bool (left/right foot resting).

    The up direction is the least :func:`floor_cost` (:func:`search_up`) over at most
    ``max_frames`` frames spread over the clip; the floor's level is then solved on every frame."""
    X = np.asarray(X, np.float64)
    if X.ndim != 3 or X.shape[1:] != (len(COCO23), 3) or len(X) == 0:
        raise MosculpError(f"fit_floor: keypoints must be (T, {len(COCO23)}, 3) with T >= 1, got {X.shape}")
    ok = np.isfinite(X).all((1, 2))
    if not ok.any():
        raise MosculpError("fit_floor: no frame has finite keypoints")
    Xo = X[ok]
    pelvis = (Xo[:, KP["left_hip"]] + Xo[:, KP["right_hip"]]) / 2
    still = stillness(pelvis, fps)
    sub = np.unique(np.linspace(0, len(Xo) - 1, min(len(Xo), max_frames)).round().astype(int))
    roll, pitch = search_up(Xo[sub], pelvis[sub], still[sub], lines)
    _, f0 = floor_cost(Xo[sub], pelvis[sub], still[sub], np.array([roll]), np.array([pitch]), lines=lines)
    n = normal_of_angles(roll, pitch)
    H = Xo @ n - CONTACT_OFFSET
    x = np.take_along_axis(H, np.argsort(H, 1)[:, :LOWEST], 1).reshape(1, -1)
    f = float(solve_level(x, f0)[0])
    return on_floor(X, fps, np.array([*n, -f]))


def on_floor(X: np.ndarray, fps: float, floor: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(T, 23, 3) camera-frame keypoints (m; NaN rows: no data), frame rate, (4,) a floor ->
    (floor, world_from_camera, contact) as :func:`fit_floor` returns them for that floor."""
    X = np.asarray(X, np.float64)
    ok = np.isfinite(X).all((1, 2))
    if not ok.any():
        raise MosculpError("fit_floor: no frame has finite keypoints")
    pelvis = (X[ok][0, KP["left_hip"]] + X[ok][0, KP["right_hip"]]) / 2
    Xf = np.where(ok[:, None, None], X, X[ok][np.clip(np.cumsum(ok) - 1, 0, None)])    # gaps: the last good frame
    floor = np.asarray(floor, np.float64)
    return floor, world_from_floor(floor, pelvis), foot_contacts(Xf, floor, fps)


__all__ = ["fit_floor", "on_floor", "floor_angles", "below_floor_share", "normal_of_angles", "floor_cost", "search_up",
           "world_from_floor", "foot_contacts", "CONTACT_OFFSET"]
