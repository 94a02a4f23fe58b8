"""Where the views of the sculpture in its world look from: the scene's camera and the
turntable's orbit, framed from the sculpture's points in the world (Z up, floor at z = 0).

A camera looks at a target from an azimuth and an elevation (radians) about the world's up
axis; its distance is the smallest at which the points' projection fits the frame with
:data:`MARGIN` clear at each side and fills at most :data:`FILL` of its height (so the
framing follows the sculpture's extent in width as in height). Pure numpy; the points are
best a convex hull's vertices (:func:`hull_points`): the projection's box is then the
sculpture's silhouette box.
"""
from __future__ import annotations

import numpy as np

MARGIN = 0.05
"""share of the frame's width and height kept clear of the sculpture at each side"""
FILL = 0.65
"""share of the frame's height the framed points fill at most (issue 21: about half to three quarters)"""
SCENE_ELEVATION = (np.radians(12.0), np.radians(25.0))
"""the scene looks down from the video camera's elevation clipped into this range, radians"""
TURNTABLE_ELEVATION = np.radians(15.0)
"""the turntable's camera elevation, radians"""
TURNTABLE_FOV = np.radians(40.0)
"""the turntable's field of view across its height, radians"""


def hull_points(P: np.ndarray) -> np.ndarray:
    """(n, 3) points -> (m, 3) the vertices of their convex hull (all of them when flat or few)."""
    from scipy.spatial import ConvexHull, QhullError
    P = np.asarray(P, np.float64)
    if len(P) < 8:
        return P
    try:
        return P[ConvexHull(P).vertices]
    except QhullError:
        return P


def camera_at(eye: np.ndarray, target: np.ndarray) -> np.ndarray:
    """(4, 4) world_from_camera (OpenCV axes: x right, y down, z forward) for a camera at ``eye``
    looking at ``target``, without roll (its x axis horizontal, world Z up)."""
    z = np.asarray(target, float) - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, [0, 0, 1.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    M = np.eye(4)
    M[:3, 0], M[:3, 1], M[:3, 2], M[:3, 3] = x, y, z, eye
    return M


def orbit_eye(target: np.ndarray, azimuth: float, elevation: float, dist: float) -> np.ndarray:
    """(3,) world position ``dist`` m from ``target`` at ``azimuth`` (about Z, from world +x) and
    ``elevation`` (above the horizontal), radians."""
    ce = np.cos(elevation)
    return np.asarray(target, float) + dist * np.array([np.cos(azimuth) * ce, np.sin(azimuth) * ce, np.sin(elevation)])


def azimuth_elevation(eye: np.ndarray, target: np.ndarray) -> tuple[float, float]:
    """The (azimuth, elevation) radians at which ``eye`` sees ``target`` (see :func:`orbit_eye`)."""
    d = np.asarray(eye, float) - target
    return float(np.arctan2(d[1], d[0])), float(np.arctan2(d[2], np.hypot(d[0], d[1])))


def project(P: np.ndarray, K: np.ndarray, world_from_camera: np.ndarray) -> np.ndarray:
    """(n, 3) world points -> (n, 2) px (continuous: pixel (i, j) spans [i, i+1) x [j, j+1))."""
    cfw = np.linalg.inv(world_from_camera)
    X = P @ cfw[:3, :3].T + cfw[:3, 3]
    z = np.maximum(X[:, 2:3], 1e-6)
    return (X[:, :2] / z) @ K[:2, :2].T + K[:2, 2]


def pixel_box(P: np.ndarray, K: np.ndarray, world_from_camera: np.ndarray) -> np.ndarray:
    """(n, 3) world points -> (4,) float [x0, y0, x1, y1] px: the box of their projection."""
    uv = project(P, K, world_from_camera)
    return np.concatenate([uv.min(0), uv.max(0)])


def int_box(box: np.ndarray, width: int, height: int) -> list[int]:
    """(4,) float box px -> [x0, y0, x1, y1] whole px (x1, y1 exclusive) of the pixels it
    touches, clipped to a ``width`` x ``height`` frame."""
    x0, y0 = np.clip(np.floor(box[:2]), 0, [width, height])
    x1, y1 = np.clip(np.ceil(box[2:]), 0, [width, height])
    return [int(x0), int(y0), int(x1), int(y1)]


def smallest_distance(fits, lo: float, hi: float, iters: int = 40) -> float:
    """The smallest distance in [lo, hi] m at which ``fits(dist)`` holds (``fits`` false below
    some distance, true above it), by bisection; ``hi`` when it never holds."""
    if fits(lo):
        return lo
    for _ in range(iters):
        mid = 0.5 * (lo + hi)
        lo, hi = (lo, mid) if fits(mid) else (mid, hi)
    return hi


def _reach(P: np.ndarray, target: np.ndarray) -> tuple[float, float]:
    """Distances (lo, hi) m to search: just outside the points' sphere about ``target``, and far."""
    r = float(np.linalg.norm(P - target, axis=1).max()) + 0.05
    return 1.02 * r + 0.1, 200.0 * r + 10.0


def scene_camera(P: np.ndarray, target: np.ndarray, azimuth: float, elevation: float, f: float,
                 width: int, height: int, fill: float = FILL, margin: float = MARGIN
                 ) -> tuple[np.ndarray, np.ndarray]:
    """A camera of focal ``f`` px and ``width`` x ``height`` px looking at ``target`` from
    ``azimuth``, ``elevation`` (radians), as near as the points ``P`` (n, 3) allow: their
    projection's box at most ``fill`` of the height and ``1 - 2 margin`` of the width, centred
    in the frame (the principal point shifted). -> (K (3, 3), world_from_camera (4, 4))."""
    K0 = np.array([[f, 0, width / 2], [0, f, height / 2], [0, 0, 1.0]])

    def box(d):
        return pixel_box(P, K0, camera_at(orbit_eye(target, azimuth, elevation, d), target))

    def fits(d):
        b = box(d)
        return b[3] - b[1] <= fill * height and b[2] - b[0] <= (1 - 2 * margin) * width

    d = smallest_distance(fits, *_reach(P, target))
    b = box(d)
    K = K0.copy()
    K[0, 2] += width / 2 - (b[0] + b[2]) / 2
    K[1, 2] += height / 2 - (b[1] + b[3]) / 2
    return K, camera_at(orbit_eye(target, azimuth, elevation, d), target)


def orbit_cameras(P: np.ndarray, target: np.ndarray, azimuths: np.ndarray, elevation: float, f: float,
                  width: int, height: int, fill: float = FILL, margin: float = MARGIN
                  ) -> tuple[np.ndarray, np.ndarray]:
    """Cameras orbiting ``target`` about the world's up axis at ``azimuths`` (k,) and one
    ``elevation`` (radians) and one distance: the nearest at which the points ``P`` (n, 3) stay
    ``margin`` inside the frame in every view and fill at most ``fill`` of its height; the
    axis through ``target`` at the frame's centre column, the views' mean box centred in height.
    -> (K (3, 3), world_from_camera (k, 4, 4))."""
    K0 = np.array([[f, 0, width / 2], [0, f, height / 2], [0, 0, 1.0]])

    def boxes(d):
        return np.array([pixel_box(P, K0, camera_at(orbit_eye(target, a, elevation, d), target)) for a in azimuths])

    def shift(b):
        return height / 2 - float(np.mean((b[:, 1] + b[:, 3]) / 2))

    def fits(d):
        b = boxes(d)
        v0, v1 = b[:, 1] + shift(b), b[:, 3] + shift(b)
        return bool((b[:, 3] - b[:, 1]).max() <= fill * height and b[:, 0].min() >= margin * width
                    and b[:, 2].max() <= (1 - margin) * width and v0.min() >= margin * height
                    and v1.max() <= (1 - margin) * height)

    d = smallest_distance(fits, *_reach(P, target))
    K = K0.copy()
    K[1, 2] += shift(boxes(d))
    return K, np.stack([camera_at(orbit_eye(target, a, elevation, d), target) for a in azimuths])
