"""The still of a clip filmed by a turning camera: a panorama in the reference camera's frame (issue 25).

The fit's world is the reference camera's frame. A camera that only turns and zooms sees every
frame as a homography of the reference view, so the frames warp into one wide view that shares
the reference camera's centre and orientation: the panorama. Its camera is the reference
camera with a wider image (the principal point moved to the canvas's origin) and, when the
canvas would be too large, a smaller scale. The plate, the keyframe people and their masks are
warped into it; the sculpture and the bodies render through its camera as through any other.

The growing video draws its sculpture into the panorama once and warps that view into each
frame (:func:`warp_buffers`): exact for a turning camera, and each frame draws only the new
samples, as with a static camera.

Pure functions (numpy and OpenCV). Homographies map output pixels (x right, y down) to output pixels.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..body.moving import frame_to_reference


@dataclass(frozen=True)
class Panorama:
    """The panorama's camera and how each frame lands in it.

    ``K`` (3, 3) px intrinsics (the reference camera's orientation); ``size`` (W, H) px;
    ``from_frame`` (T, 3, 3): a frame's output px -> panorama px (the person's and the sculpture's
    map); ``scale`` panorama px per reference output px (1 unless the canvas was capped);
    ``plate_from_frame``: the background's map when it differs (a camera that travels), else None."""
    K: np.ndarray
    size: tuple[int, int]
    from_frame: np.ndarray
    scale: float
    plate_from_frame: np.ndarray | None = None

    def plate_homographies(self) -> np.ndarray:
        """(T, 3, 3) a frame's output px -> panorama px for the background plate: ``from_frame``
        unless the camera travels (then the background's own registration, see :func:`panorama`)."""
        return self.from_frame if self.plate_from_frame is None else self.plate_from_frame

    def to_json(self) -> dict:
        """The camera as ``render.json`` records it."""
        return {"K": self.K.tolist(), "size": list(self.size), "scale": self.scale}


def frame_intrinsics(K_ref: np.ndarray, focal: np.ndarray, sx: float, sy: float) -> np.ndarray:
    """(T, 3, 3) each frame's K at output size: the reference K's principal point, frame focal
    ``focal`` (T,) px at fit size, scaled by ``sx``, ``sy`` (output px per fit px)."""
    K = np.repeat(K_ref[None].astype(np.float64), len(focal), 0)
    K[:, 0, 0] = np.asarray(focal, np.float64) * sx
    K[:, 1, 1] = np.asarray(focal, np.float64) * sy
    K[:, 0, 2] = K_ref[0, 2]
    K[:, 1, 2] = K_ref[1, 2]
    return K


def travelling_to_reference(K_ref: np.ndarray, K_frames: np.ndarray, rotation: np.ndarray, centre: np.ndarray,
                            depth: np.ndarray) -> np.ndarray:
    """(T, 3, 3) homographies frame t px -> reference px of a camera that also travels (centre
    ``centre`` (T, 3) m in the reference camera's frame), exact for points on the plane facing
    the reference camera at ``depth`` (T,) m: ``K_ref (I + c n^T / (d - c_z)) R_t^T K_t^-1``,
    n = (0, 0, 1). With the person's depth each frame, the person lands where the reference
    camera sees their body."""
    n = np.array([0.0, 0.0, 1.0])
    out = []
    for K, R, c, d in zip(K_frames, np.asarray(rotation, np.float64), np.asarray(centre, np.float64), depth):
        lift = np.eye(3) + np.outer(c, n) / max(float(d) - c[2], 1e-3)
        out.append(K_ref @ lift @ R.T @ np.linalg.inv(K))
    return np.stack(out)


def panorama(K_ref: np.ndarray, K_frames: np.ndarray, rotation: np.ndarray, size: tuple[int, int],
             max_side: int, centre: np.ndarray | None = None, depth: np.ndarray | None = None,
             hold: np.ndarray | None = None, plate_rotation: np.ndarray | None = None) -> Panorama:
    """The canvas holding every frame's footprint in the reference view (frames of ``size``
    (W, H) px at output size), scaled so its longer side is at most ``max_side`` px (even sizes).
    A camera that travels (``centre`` (T, 3) m, the person's ``depth`` (T,) m, as
    :func:`travelling_to_reference`): the person's frames map by the plane at their depth, the
    background plate by a rotation alone, ``plate_rotation`` (T, 3, 3) (the camera estimate's: the
    background's own registration; None: ``rotation``); the canvas holds the plate's footprints and
    the points ``hold`` ((n, 3) m in the reference camera's frame: the person's keypoints), with
    a margin of a tenth of a frame's height."""
    W, H = size
    Hs = frame_to_reference(K_ref, K_frames, rotation)
    plate = None
    if centre is not None:
        plate = Hs if plate_rotation is None else frame_to_reference(K_ref, K_frames, plate_rotation)
        Hs = travelling_to_reference(K_ref, K_frames, rotation, centre, depth)
    corners = np.array([[0, 0, 1], [W, 0, 1], [W, H, 1], [0, H, 1]], np.float64)
    p = corners @ np.transpose(Hs if plate is None else plate, (0, 2, 1))   # (T, 4, 3)
    p = (p[..., :2] / p[..., 2:3]).reshape(-1, 2)
    if plate is not None and hold is not None:
        q = np.asarray(hold, np.float64).reshape(-1, 3)
        q = q[np.isfinite(q).all(1) & (q[:, 2] > 0)] @ K_ref.T
        q = q[:, :2] / q[:, 2:3]
        p = np.concatenate([p, q - 0.1 * H, q + 0.1 * H])
    lo, hi = np.floor(p.min(0)), np.ceil(p.max(0))
    span = hi - lo
    s = min(1.0, max_side / float(span.max()))
    Wp, Hp = (max(2, int(round(v * s / 2)) * 2) for v in span)
    A = np.array([[s, 0, -lo[0] * s], [0, s, -lo[1] * s], [0, 0, 1.0]])
    to = lambda M: None if M is None else np.einsum("ij,tjk->tik", A, M)      # noqa: E731
    return Panorama(A @ K_ref, (Wp, Hp), to(Hs), float(s), to(plate))


def warp_into(img: np.ndarray, H: np.ndarray, size: tuple[int, int], nearest: bool = False,
              fill: float = 0.0) -> np.ndarray:
    """Image ``img`` (h, w[, c]) warped by homography ``H`` (its px -> the target's px) onto a
    target of ``size`` (W, H); outside its footprint ``fill``."""
    import cv2
    flags = cv2.INTER_NEAREST if nearest else cv2.INTER_LINEAR
    half = np.array([[1, 0, 0.5], [0, 1, 0.5], [0, 0, 1.0]])
    H = np.linalg.inv(half) @ H @ half                  # OpenCV's pixel centres are at integers, ours at +0.5
    a = np.ascontiguousarray(img)
    if a.dtype == bool:
        a = a.astype(np.uint8)
    out = cv2.warpPerspective(a, H, size, flags=flags, borderMode=cv2.BORDER_CONSTANT,
                              borderValue=(fill, fill, fill, fill))
    return out.astype(bool) if img.dtype == bool else out


def footprint(H: np.ndarray, frame_size: tuple[int, int], size: tuple[int, int]) -> np.ndarray:
    """(H, W) bool: the pixels of a target of ``size`` that a frame of ``frame_size`` covers under ``H``."""
    w, h = frame_size
    return warp_into(np.ones((h, w), np.uint8), H, size, nearest=True) > 0


def box_of(H: np.ndarray, frame_size: tuple[int, int], size: tuple[int, int], pad: int = 2) -> tuple[int, int, int, int]:
    """[x0, y0, x1, y1) px of the target (``size``) that holds a frame's footprint under ``H``, padded."""
    w, h = frame_size
    c = np.array([[0, 0, 1], [w, 0, 1], [w, h, 1], [0, h, 1]], np.float64) @ H.T
    c = c[:, :2] / c[:, 2:3]
    x0, y0 = np.maximum(np.floor(c.min(0)).astype(int) - pad, 0)
    x1, y1 = np.minimum(np.ceil(c.max(0)).astype(int) + pad, size)
    return int(x0), int(y0), int(max(x1, x0 + 1)), int(max(y1, y0 + 1))


def depth_factor(K_frame: np.ndarray, R: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """(H, W) factor from the reference camera's depth (z along its axis) to frame's: along the
    ray of frame pixel p, ``z_frame = z_ref / (R^T K^-1 p)_z``."""
    W, H = size
    u, v = np.meshgrid(np.arange(W) + 0.5, np.arange(H) + 0.5)
    rays = np.stack([u, v, np.ones_like(u)], -1) @ np.linalg.inv(K_frame).T
    z_ref = rays @ np.asarray(R, np.float64)[:, 2]                  # (R^T r)_z = r . R[:, 2]
    return (1.0 / np.maximum(z_ref, 1e-6)).astype(np.float32)


def warp_buffers(buf, tags: np.ndarray, box: tuple[int, int, int, int], H_frame: np.ndarray,
                 size: tuple[int, int], factor: np.ndarray):
    """The panorama's sculpture buffers (a :class:`~mosculp.render.gl.Buffers` of the ``box``
    [x0, y0, x1, y1) crop) and their (crop) time tags, seen by a frame: -> (Buffers at ``size``,
    (H, W, 2) tags). ``H_frame``: frame px -> panorama px; ``factor``: :func:`depth_factor`."""
    from .gl import Buffers
    x0, y0 = box[0], box[1]
    M = np.linalg.inv(np.array([[1, 0, -x0], [0, 1, -y0], [0, 0, 1.0]]) @ H_frame)     # crop px -> frame px
    rgb = warp_into(buf.rgb, M, size)
    alpha = warp_into(buf.alpha, M, size)
    depth = warp_into(buf.depth, M, size, nearest=True, fill=np.inf) * factor
    part = warp_into(buf.part.astype(np.float32), M, size, nearest=True, fill=-1).astype(np.int16)
    t = warp_into(tags, M, size, nearest=True, fill=np.nan)
    return Buffers(rgb, alpha, depth.astype(np.float32), part), t
