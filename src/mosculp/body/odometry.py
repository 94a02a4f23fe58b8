"""The travel of a camera that moves with the person, from the feet (issue 25).

A camera that travels (walking beside a runner, on a dolly, in a car) is not a rotation: no
homography of the background holds it, and one camera cannot tell from the background alone
how far it went. The person's feet can. While a foot carries the weight it rests on the floor,
still in the world; the fit, made in the camera's frame, sees it slide backwards by exactly the
camera's own motion. So the camera's path is what makes every resting foot still:

    min_c  sum_{feet, t} w_t rho(c_t - c_{t-1} + p_t - p_{t-1})
         + lam^2 sum_t |c_{t+1} - 2 c_t + c_{t-1}|^2 + eps^2 sum_t |c_t - c_{t-1}|^2,   c_ref = 0

with ``p_t`` a foot's horizontal position in the fit's world axes (floor at z = 0), ``w_t`` how
surely it rests (its lowest point near the floor at both ends of the step, and the foot the
slower of the two against the pelvis), ``rho`` Huber's, then Cauchy's (a foot low but still swinging, a slip), ``lam`` the ratio of a foot's per-frame noise to a
camera's per-frame change of velocity (:data:`ACCEL_SD`), ``eps`` a weak pull to standing still
(frames with no foot down, a flight phase, are bridged by the smoothness). The camera keeps its
height (a floor fitted in the camera's frame stays the world's only if it does). The person's
world position is then their position in the camera's frame plus the camera's: the runner
travels the track instead of running on the spot.

Pure functions (numpy, scipy.sparse); metres, world axes of the fit (floor z = 0, Z up).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .floor import CONTACT_OFFSET, FOOT_POINTS

#: a foot whose lowest point (less its contact offset) is within REST_M of the floor rests; at
#: LIFT_M above it, it does not (linear between): the fits' resting feet lie within +-2 cm
REST_M, LIFT_M = 0.025, 0.06
#: m: a foot this far above the other starts to lose its rest weight (at 3x it has none)
ABOVE_OTHER_M = 0.01
#: m: the fit's per-frame noise in a resting foot's position (Huber's threshold is twice it)
STEP_SD_M = 0.01
#: m/s: the fit's noise in a foot's speed against the pelvis (:func:`stance_share`)
STANCE_NOISE = 0.3
#: m/s^2: a travelling camera's typical change of velocity (a dolly, a walking operator)
ACCEL_SD = 0.5
#: m/s: the weak pull to standing still, per frame's velocity (against STEP_SD_M per step)
STILL_SD = 20.0


@dataclass(frozen=True)
class Travel:
    """The camera's path: ``centre`` (T, 3) m in the fit's world axes, the reference frame's at 0
    (z = 0: it keeps its height); ``resting`` (T, 2) the left/right foot's rest weight (0-1);
    ``steps`` how many foot steps carried evidence."""
    centre: np.ndarray
    resting: np.ndarray
    steps: int

    @property
    def length_m(self) -> float:
        """m: the path's length."""
        return float(np.linalg.norm(np.diff(self.centre, axis=0), axis=1).sum()) if len(self.centre) > 1 else 0.0

    @property
    def displacement_m(self) -> float:
        """m: first to last frame."""
        return float(np.linalg.norm(self.centre[-1] - self.centre[0]))


def rest_weights(W: np.ndarray) -> np.ndarray:
    """(T, 23, 3) world keypoints (m, floor z = 0) -> (T, 2) per foot (left, right) how surely it
    rests: 1 with its lowest point (less :data:`~.floor.CONTACT_OFFSET`) under :data:`REST_M`,
    0 over :data:`LIFT_M`, times 1 for a foot no more than :data:`ABOVE_OTHER_M` above the other
    falling to 0 at three times that (NaN frames: 0)."""
    h = W[..., 2] - CONTACT_OFFSET
    low = np.stack([h[:, ks].min(1) for ks in FOOT_POINTS], 1)                     # (T, 2) m
    out = np.clip((LIFT_M - low) / (LIFT_M - REST_M), 0, 1)
    above = low - low[:, ::-1] - ABOVE_OTHER_M                  # a walker's swinging toe clears by 1-2 cm only:
    out *= np.clip(1 - above / ABOVE_OTHER_M / 2, 0, 1)        # the higher foot's weight falls with its lead
    return np.nan_to_num(out)


def pivot_steps(F: np.ndarray, offset: np.ndarray) -> np.ndarray:
    """(T, k, 3) one foot's points (world, m), (k,) their contact offsets (m) -> (T-1, 2) the horizontal step of the point it
    rests on: at each step the point lowest (less its contact offset) at the step's end, so a
    foot rolling from heel to toe moves by its pivot, not by its middle."""
    h = F[..., 2] - offset
    low = np.nanargmin(np.where(np.isfinite(h), h, np.inf), axis=1)[1:]             # (T-1,)
    i = np.arange(len(low))
    return F[1:, :, :2][i, low] - F[:-1, :, :2][i, low]


def stance_share(W: np.ndarray, fps: float) -> np.ndarray:
    """(T, 23, 3) world keypoints (m), frames/s -> (T-1, 2) per step and foot: 1 for the foot that
    moves least against the pelvis, falling to 0 for one moving twice as fast (plus
    :data:`STANCE_NOISE` m/s). Whatever the camera does, the foot that carries the weight moves
    back against the pelvis at the body's own speed and the swinging one forward, faster: in a
    walk the swinging toe clears the floor by a centimetre or two, so height alone cannot tell them."""
    from .floor import KP
    pelvis = (W[:, KP["left_hip"], :2] + W[:, KP["right_hip"], :2]) / 2
    rel = np.stack([np.linalg.norm(np.diff(W[:, ks, :2].mean(1) - pelvis, axis=0), axis=-1)
                    for ks in FOOT_POINTS], 1)                                       # (T-1, 2) m per frame (NaN: unseen)
    rel = np.where(np.isfinite(rel), rel, np.inf)
    low = rel.min(1, keepdims=True) + STANCE_NOISE / fps
    with np.errstate(invalid="ignore"):
        share = np.clip(2.0 - rel / low, 0.0, 1.0)
    return np.nan_to_num(share)                              # (no foot seen at a step: no evidence)


def camera_travel(W: np.ndarray, fps: float, reference: int = 0, rounds: int = 3) -> Travel:
    """(T, 23, 3) keypoints in the fit's world axes (m; the camera's frame turned and placed so
    the floor is z = 0), frames/s, the frame whose camera is the origin -> :class:`Travel` (the
    least squares in the module's docstring, Huber by reweighting over ``rounds``)."""
    import scipy.sparse as sp
    from scipy.sparse.linalg import spsolve

    W = np.asarray(W, np.float64)
    T = len(W)
    rest = rest_weights(W)
    if T < 2:
        return Travel(np.zeros((T, 3)), rest, 0)
    dp = np.stack([pivot_steps(W[:, ks], CONTACT_OFFSET[ks]) for ks in FOOT_POINTS], 1)                  # (T-1, 2 feet, 2)
    w = np.minimum(rest[1:], rest[:-1]) * stance_share(W, fps) * np.isfinite(dp).all(-1)   # (T-1, 2)
    w = np.nan_to_num(w)
    dp = np.nan_to_num(dp)
    # unknown c (T,) per axis; rows: steps (c_t - c_{t-1} = -dp), acceleration, velocity, gauge
    n = T - 1
    D1 = sp.diags([-np.ones(n), np.ones(n)], [0, 1], shape=(n, T))
    D2 = sp.diags([np.ones(T - 2), -2 * np.ones(T - 2), np.ones(T - 2)], [0, 1, 2], shape=(max(T - 2, 0), T))
    lam = STEP_SD_M / (ACCEL_SD / fps ** 2)
    eps = STEP_SD_M / (STILL_SD / fps)
    G = sp.csr_matrix(([1.0], ([0], [int(np.clip(reference, 0, T - 1))])), shape=(1, T))
    prior = (lam ** 2) * (D2.T @ D2) + (eps ** 2) * (D1.T @ D1) + 1e6 * (G.T @ G)
    c = np.zeros((T, 2))
    robust = np.ones_like(w)
    for _ in range(max(1, rounds)):
        ww = w * robust
        A = prior + sum(D1.T @ sp.diags(ww[:, s]) @ D1 for s in range(2))
        for k in range(2):
            b = sum(D1.T @ (ww[:, s] * -dp[:, s, k]) for s in range(2))
            c[:, k] = spsolve(A.tocsc(), b)
        r = np.linalg.norm(np.diff(c, axis=0)[:, None, :] + dp, axis=-1)              # (T-1, 2) m
        k = 2 * STEP_SD_M          # Huber's first (a convex start), then Cauchy's: a foot still swinging
        robust = np.where(r <= k, 1.0, k / np.maximum(r, 1e-12)) if _ == 0 else 1.0 / (1.0 + (r / k) ** 2)
    centre = np.concatenate([c, np.zeros((T, 1))], 1)
    return Travel(centre, rest, int((w > 0.5).sum()))


def to_camera_axes(centre_world: np.ndarray, world_from_camera: np.ndarray) -> np.ndarray:
    """(T, 3) displacements in the world's axes -> the same in the (reference) camera's axes."""
    return np.asarray(centre_world, np.float64) @ np.asarray(world_from_camera, np.float64)[:3, :3]


__all__ = ["Travel", "camera_travel", "rest_weights", "to_camera_axes", "REST_M", "LIFT_M", "STEP_SD_M",
           "ACCEL_SD"]
