"""A synthetic moving-camera clip with known truth (issue 25): Anny walking across a tiled room,
filmed by a camera that pans, tilts a little and zooms to follow; and the same walk filmed by a
static camera that holds the whole path.

World: metres, Z up, floor z = 0; the walk runs along world +X through x = 0, y = 0. The panning
camera stands still at ``(0, -distance, eye_height)``; each frame it looks (no roll) at a smooth
fit of the pelvis path, with a small tilt wobble, and its focal grows with the distance to the
person (their height in the image stays roughly constant) times a slow zoom of +-``zoom``. The
reference camera is the middle frame's (``T // 2``), as the camera-motion estimator takes it.
The room's floor and back wall are tiles of random colours (background features to track).

Mocap: the AMP walk of ``../shared/data/mocap/joints`` (:mod:`mosculp.testing.mocap`), its gait
cycle repeated (with the root's advance per cycle) when more frames are asked than it has, and
Anny retargeted to it (:func:`mosculp.testing.mocap_clips.retarget`) in a level camera frame at the
panning camera's centre, then moved rigidly into each camera's frame (:func:`transformed_fit`).

Files beside a clip: ``demo_truth.npz`` (the :class:`~mosculp.body.fit.BodyFit` truth in the
reference camera's frame, its camera the reference camera; :func:`mosculp.demo.render_body_clip`
writes it) and ``camera_truth.npz`` (:func:`save_camera_truth`: ``kind``, ``rotation`` (T, 3, 3)
camera_t_from_reference, ``focal`` (T,) px, ``reference``, ``image_size`` (W, H),
``world_from_camera`` (T, 4, 4)).

The metrics for the benchmark and its test (rotation and focal errors, path length and
straightness of a world trajectory) are pure functions here.
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from ..body.fit import BodyFit, Camera
from ..sculpture.mesh import Mesh

#: level camera axes (x right = world X, y down = world -Z, z forward = world Y) from world axes
LEVEL_FROM_WORLD = np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]])
EYE_HEIGHT = 1.6


def extend_cycle(J: np.ndarray, frames: int, pelvis: np.ndarray, min_period: int = 20) -> np.ndarray:
    """(T, K, 3) world joints (z up), (T, 3) their pelvis -> (frames, K, 3): J itself if long
    enough, else J followed by its last gait cycle repeated, each repeat moved on by the cycle's
    horizontal advance. The period is the lag (>= ``min_period`` frames) at which the
    pelvis-relative pose matches itself best."""
    T = len(J)
    if frames <= T:
        return J[:frames]
    rel = J - pelvis[:, None]
    lags = range(min_period, T - 5)
    p = min(lags, key=lambda k: np.linalg.norm(rel[:T - k] - rel[k:], axis=-1).mean())
    step = (pelvis[p:] - pelvis[:T - p]).mean(0)
    step[2] = 0
    out = list(J)
    for t in range(T, frames):
        out.append(out[t - p] + step)
    return np.stack(out)


def walk_across(frames: int, fps: float = 30.0, name: str = "walk") -> tuple[np.ndarray, list[str]]:
    """(frames, 12, 3) world joints (m) of mocap clip ``name`` extended to ``frames``
    (:func:`extend_cycle`), turned about Z so that its pelvis path's best-fit line is world +X,
    and moved so that the path's midpoint is at x = y = 0; and the joints' COCO names."""
    from . import mocap
    J, names, fps = mocap.load(name, fps)
    li, ri = names.index("left_hip"), names.index("right_hip")
    J = extend_cycle(J, frames, (J[:, li] + J[:, ri]) / 2)
    P = ((J[:, li] + J[:, ri]) / 2)[:, :2]
    d = np.linalg.svd(P - P.mean(0))[2][0]
    d = d if d @ (P[-1] - P[0]) > 0 else -d
    c, s = d
    Rz = np.array([[c, s, 0], [-s, c, 0], [0, 0, 1.0]])        # d -> +X
    J = J @ Rz.T
    P = (J[:, li] + J[:, ri]) / 2
    J[..., :2] -= (P[:, :2].min(0) + P[:, :2].max(0)) / 2
    return J, names


def look_from(eye: np.ndarray, target: np.ndarray) -> np.ndarray:
    """(3,) eye, (3,) target (world, m) -> (4, 4) world_from_camera (OpenCV axes), no roll."""
    f = (target - eye) / np.linalg.norm(target - eye)
    r = np.cross(f, [0, 0, 1.0])
    r /= np.linalg.norm(r)
    wfc = np.eye(4)
    wfc[:3, :3] = np.stack([r, np.cross(f, r), f], 1)         # columns: camera x, y (down), z in world
    wfc[:3, 3] = eye
    return wfc


def follow_cameras(pelvis: np.ndarray, eye: np.ndarray, focal_ref: float, zoom: float = 0.08,
                   tilt_m: float = 0.1) -> tuple[np.ndarray, np.ndarray]:
    """(T, 3) world pelvis -> ((T, 4, 4) world_from_camera, (T,) focal px) of a camera at ``eye``
    following it: it looks at a cubic fit over time of the pelvis path at the mean pelvis height,
    raised by ``tilt_m`` sin(3 pi s) (s = 0..1 over the clip: a small tilt), and its focal is
    ``focal_ref`` x (distance to that point / the middle frame's) x (1 + ``zoom`` sin(2 pi (s -
    1/2))), so the middle frame has ``focal_ref``."""
    T = len(pelvis)
    s = np.linspace(0, 1, T)
    target = np.stack([np.polyval(np.polyfit(s, pelvis[:, k], min(3, T - 1)), s) for k in range(2)]
                      + [np.full(T, pelvis[:, 2].mean()) + tilt_m * np.sin(3 * np.pi * s)], 1)
    dist = np.linalg.norm(target - eye, axis=1)
    focal = focal_ref * dist / dist[T // 2] * (1 + zoom * np.sin(2 * np.pi * (s - s[T // 2])))
    return np.stack([look_from(eye, p) for p in target]), focal


def travelling_cameras(pelvis: np.ndarray, distance: float) -> np.ndarray:
    """(T, 3) world pelvis -> (T, 4, 4) world_from_camera of a camera that travels beside it: at
    eye height, ``distance`` m in front of the path (y), level and facing it, its x a cubic fit
    over time of the pelvis's (it keeps the person near the middle, no turn)."""
    T = len(pelvis)
    s = np.linspace(0, 1, T)
    x = np.polyval(np.polyfit(s, pelvis[:, 0], min(3, T - 1)), s)
    eyes = np.stack([x, np.full(T, -distance), np.full(T, EYE_HEIGHT)], 1)
    return np.stack([look_from(e, e + np.array([0.0, distance, pelvis[:, 2].mean() - EYE_HEIGHT])) for e in eyes])


def transformed_fit(fit: BodyFit, R: np.ndarray, t: np.ndarray, body, camera: Camera | None = None) -> BodyFit:
    """A BodyFit moved rigidly into another camera frame, x' = R x + t ((3, 3), (3,) m): the root
    orientation turned by R, the translation chosen so that every keypoint lands on R kp + t,
    ``floor`` and ``world_from_camera`` carried over (the same world); ``camera`` if given."""
    import torch
    from scipy.spatial.transform import Rotation
    pose = fit.pose.copy()
    pose[:, 0] = (Rotation.from_matrix(R) * Rotation.from_rotvec(pose[:, 0].astype(np.float64))).as_rotvec()
    ph = torch.as_tensor(fit.phenotype[None], dtype=body.dtype).expand(len(pose), -1)
    with torch.no_grad():
        kp0 = body.forward(torch.as_tensor(fit.pose, dtype=body.dtype), ph).keypoints.double().numpy()
        kp1 = body.forward(torch.as_tensor(pose, dtype=body.dtype), ph).keypoints.double().numpy()
    moved = (kp0 + fit.translation[:, None]) @ R.T + t
    trans = (moved - kp1).mean(1)
    inv = np.eye(4)
    inv[:3, :3], inv[:3, 3] = R.T, -R.T @ t                        # old camera from new
    n = R @ fit.floor[:3]
    return BodyFit(fit.phenotype.copy(), pose.astype(np.float32), trans.astype(np.float32),
                   (kp1 + trans[:, None]).astype(np.float32), fit.reprojected.copy(), fit.valid.copy(),
                   camera or fit.camera, np.r_[n, fit.floor[3] - n @ t], fit.world_from_camera @ inv, fit.fps,
                   fit.start)


def level_truth(body, frames: int, fps: float = 30.0, eye=(0.0, -3.5, EYE_HEIGHT)) -> BodyFit:
    """Anny retargeted to :func:`walk_across` in the level camera frame at ``eye`` (world, m;
    :data:`LEVEL_FROM_WORLD`), lifted so that the lowest vertex over the clip touches the floor."""
    from ..sculpture.parts import PartSet
    from ..sculpture.sweep import world_vertices
    from .mocap_clips import retarget
    J, names = walk_across(frames, fps)
    eye = np.asarray(eye, float)
    pose, trans = retarget((J - eye) @ LEVEL_FROM_WORLD.T, names, body)
    wfc = np.eye(4)
    wfc[:3, :3], wfc[:3, 3] = LEVEL_FROM_WORLD.T, eye
    T = len(pose)
    n = LEVEL_FROM_WORLD @ np.array([0, 0, 1.0])
    fit = BodyFit(np.full(6, 0.5, np.float32), pose.astype(np.float32), trans.astype(np.float32),
                  np.zeros((T, 23, 3), np.float32), np.zeros((T, 33, 2), np.float32), np.ones(T, bool),
                  Camera.default(1280, 720), np.r_[n, eye[2]], wfc, float(fps))
    whole = PartSet.from_body(body).part("all")
    lowest = float(world_vertices(fit, body, fit.pose, fit.translation, whole.vertices)[..., 2].min())
    fit.translation[:, 1] += lowest                                 # level y is down: raise by -lowest
    return fit


def pelvis_of(fit: BodyFit, body, world: bool = True) -> np.ndarray:
    """(T, 3) the hips' midpoint per frame (m): in the fit's world (floor z = 0) or its camera frame."""
    from .fit_metrics import L_HIP, R_HIP
    J = mocap_joints(fit, body)
    p = (J[:, L_HIP] + J[:, R_HIP]) / 2
    return p @ fit.world_from_camera[:3, :3].T + fit.world_from_camera[:3, 3] if world else p


def tiled_room(x_half: float = 24.0, y_near: float = -8.0, y_wall: float = 3.0, wall_height: float = 6.0,
               tile: float = 0.25, wall_tile: float = 0.4, seed: int = 0) -> list[Mesh]:
    """The room as world-frame meshes of square tiles with random colours (flat per tile, each
    linear RGB channel uniform in 0.02-0.35 on the floor, 0.08-0.4 on the wall: muted, so that the
    person stands out; material slot 0, which draws vertex colours): a floor (z = 0) over |x| <=
    ``x_half``, ``y_near`` <= y <= ``y_wall``, and a wall in the plane y = ``y_wall`` up to
    ``wall_height`` m; tile sides ``tile`` and ``wall_tile`` m."""
    rng = np.random.default_rng(seed)

    def grid(nu: int, nv: int, corner, du, dv, normal, lo: float, hi: float) -> Mesh:
        i, j = np.meshgrid(np.arange(nu), np.arange(nv), indexing="ij")
        o = corner + i.reshape(-1, 1) * du + j.reshape(-1, 1) * dv                 # (n, 3) tile corners
        v = np.stack([o, o + du, o + du + dv, o + dv], 1).reshape(-1, 3)
        q = 4 * np.arange(len(o))[:, None]
        f = np.concatenate([q + [0, 1, 2], q + [0, 2, 3]])
        col = np.repeat(rng.uniform(lo, hi, (len(o), 3)), 4, 0)
        return Mesh(v.astype(np.float32), f, np.zeros(len(v)), col.astype(np.float32),
                    np.tile(np.asarray(normal, np.float32), (len(v), 1)))
    nx, nf, nw = int(round(2 * x_half / tile)), int(round((y_wall - y_near) / tile)), int(round(2 * x_half / wall_tile))
    floor = grid(nx, nf, np.array([-x_half, y_near, 0.0]), np.array([tile, 0, 0]), np.array([0, tile, 0]), (0, 0, 1), 0.02, 0.35)
    wall = grid(nw, int(round(wall_height / wall_tile)), np.array([-x_half, y_wall, 0.0]),
                np.array([wall_tile, 0, 0]), np.array([0, 0, wall_tile]), (0, -1, 0), 0.08, 0.4)
    return [floor, wall]


def panning_scenes(body, frames: int = 90, width: int = 1280, height: int = 720, fps: float = 30.0,
                   distance: float = 3.5, height_share: float = 0.55, zoom: float = 0.08) -> dict:
    """The walk (:func:`level_truth`) filmed three ways: {"panning": ..., "static": ...,
    "travelling": ...}, each a
    tuple (truth BodyFit in that clip's reference camera frame, (T, 3, 3) K px, (T, 4, 4)
    world_from_camera). Panning: the camera ``distance`` m in front of the path follows it
    (:func:`follow_cameras`), the middle frame's focal making a 1.75 m person ``height_share``
    of the image height. Static: focal = the image diagonal (what ``mosculp fit`` assumes), as
    far back on the same line as the whole path needs (0.35 m beyond the pelvis within 84% of the
    width, 2 m within 85% of the height). Travelling: a camera on a dolly ``distance`` m in front
    of the path, beside the person (:func:`travelling_cameras`), the panning clip's middle focal."""
    eye = np.array([0.0, -distance, EYE_HEIGHT])
    level = level_truth(body, frames, fps, eye)
    L = level.world_from_camera
    T = level.num_frames
    pelvis = pelvis_of(level, body)
    f_ref = height_share * height * np.linalg.norm(pelvis[T // 2] - eye) / 1.75
    wfc_p, focal = follow_cameras(pelvis, eye, f_ref, zoom)
    out = {}
    f_static = math.hypot(width, height)
    reach = np.abs(pelvis[:, 0]).max() + 0.35
    eye_s = np.array([0.0, -max(distance, reach * f_static / (0.42 * width), 2.0 * f_static / (0.85 * height)),
                      EYE_HEIGHT])
    wfc_s = np.repeat(look_from(eye_s, np.array([0.0, 0.0, pelvis[:, 2].mean()]))[None], T, 0)
    wfc_t = travelling_cameras(pelvis, distance)
    for name, wfcs, fs in (("panning", wfc_p, focal), ("static", wfc_s, np.full(T, f_static)),
                           ("travelling", wfc_t, np.full(T, f_ref))):
        ref = wfcs[T // 2]
        R = ref[:3, :3].T @ L[:3, :3]                                  # reference camera from level camera
        t = ref[:3, :3].T @ (L[:3, 3] - ref[:3, 3])
        cam = Camera(float(fs[T // 2]), width / 2.0, height / 2.0, int(width), int(height))
        out[name] = (transformed_fit(level, R, t, body, cam), intrinsics(fs, (width, height)), wfcs)
    return out


def intrinsics(focal: np.ndarray, image_size: tuple[int, int]) -> np.ndarray:
    """(T,) focal px, (W, H) -> (T, 3, 3) K with the principal point at the image centre."""
    K = np.tile(np.eye(3), (len(focal), 1, 1))
    K[:, 0, 0] = K[:, 1, 1] = focal
    K[:, 0, 2], K[:, 1, 2] = image_size[0] / 2.0, image_size[1] / 2.0
    return K

def camera_truth(K: np.ndarray, world_from_camera: np.ndarray, reference: int) -> dict:
    """(T, 3, 3) K, (T, 4, 4) world_from_camera -> the camera-motion truth: ``rotation`` (T, 3, 3)
    camera_t_from_reference (x_cam_t = R[t] x_ref), ``focal`` (T,) px, ``reference``, ``centre``
    (T, 3) m each camera's centre in the reference camera's frame, ``kind`` ("static" when every
    frame's camera is the reference's, "travelling" when the centre moves, else "rotating")."""
    Rw = world_from_camera[:, :3, :3]
    R = np.einsum("tji,jk->tik", Rw, Rw[reference])
    centre = (world_from_camera[:, :3, 3] - world_from_camera[reference, :3, 3]) @ Rw[reference]    # reference axes
    moving = not (np.allclose(R, np.eye(3), atol=1e-9) and np.allclose(K[:, 0, 0], K[reference, 0, 0]))
    kind = "travelling" if np.abs(centre).max() > 1e-6 else "rotating" if moving else "static"
    return {"kind": kind, "rotation": R, "focal": K[:, 0, 0].copy(), "reference": int(reference), "centre": centre}


def save_camera_truth(path, K: np.ndarray, world_from_camera: np.ndarray, reference: int,
                      image_size: tuple[int, int]) -> None:
    """Writes :func:`camera_truth` and ``image_size`` (W, H), ``world_from_camera`` (T, 4, 4) to ``path`` (npz)."""
    c = camera_truth(K, world_from_camera, reference)
    np.savez(path, kind=np.array(c["kind"]), rotation=c["rotation"], focal=c["focal"], reference=c["reference"],
             centre=c["centre"], image_size=np.array(image_size), world_from_camera=world_from_camera)


def make_panning_clip(path, truth: BodyFit, K: np.ndarray, world_from_camera: np.ndarray, body,
                      device: str = "auto") -> Path:
    """Renders one of :func:`panning_scenes`' clips in the :func:`tiled_room` to ``path`` (mp4),
    with ``demo_truth.npz`` and ``camera_truth.npz`` beside it."""
    from ..demo import render_body_clip
    path = Path(path)
    render_body_clip(truth, path, body, device, cameras=(K, world_from_camera), backdrop=tiled_room())
    save_camera_truth(path.with_name("camera_truth.npz"), K, world_from_camera, truth.num_frames // 2,
                      (truth.camera.width, truth.camera.height))
    return path


def person_masks(truth: BodyFit, K: np.ndarray, world_from_camera: np.ndarray, body, device: str = "auto") -> np.ndarray:
    """(T, H, W) bool: where the known body covers each frame of a clip rendered with these
    cameras ((T, 3, 3) K px, (T, 4, 4) world_from_camera; the truth camera's image size)."""
    from ..render.gl import Renderer
    from ..sculpture.parts import PartSet
    from ..sculpture.sweep import world_vertices
    whole = PartSet.from_body(body).part("all")
    V = whole.close(world_vertices(truth, body, truth.pose, truth.translation, whole.vertices))
    r = Renderer(truth.camera.width, truth.camera.height, device)
    try:
        return np.stack([np.isfinite(r.depth_map(K[t], world_from_camera[t], V[t], whole.faces)) for t in range(len(V))])
    finally:
        r.release()


def truth_summary(folder) -> str:
    """One line on a rendered clip's known camera and path (``camera_truth.npz`` and
    ``demo_truth.npz`` in ``folder``): frames, size, pan and tilt ranges (deg), focal range
    (% of the reference's) and the pelvis's floor path (m)."""
    from ..body.model import KP
    folder = Path(folder)
    with np.load(folder / "camera_truth.npz") as z:
        fwd, f, ref, size = z["world_from_camera"][:, :3, 2], z["focal"], int(z["reference"]), z["image_size"]
    truth = BodyFit.load(folder / "demo_truth.npz")
    pel = (truth.keypoints3d[:, KP["left_hip"]] + truth.keypoints3d[:, KP["right_hip"]]) / 2
    pel = pel @ truth.world_from_camera[:3, :3].T + truth.world_from_camera[:3, 3]
    pan, tilt = np.degrees(np.arctan2(fwd[:, 0], fwd[:, 1])), np.degrees(np.arcsin(-fwd[:, 2]))
    return (f"{len(f)} frames {size[0]}x{size[1]}, pan {np.ptp(pan):.1f} deg, tilt {tilt.min():.1f} to "
            f"{tilt.max():.1f} deg down, focal {100 * (f.min() / f[ref] - 1):+.0f}% to {100 * (f.max() / f[ref] - 1):+.0f}% "
            f"of {f[ref]:.0f} px, pelvis path {path_length(pel[:, :2]):.2f} m")


def mocap_joints(fit: BodyFit, body) -> np.ndarray:
    """(T, 12, 3) camera-frame joints (m) of a BodyFit at the mocap's 12 joints
    (:data:`mosculp.testing.mocap.AMP_TO_COCO` order)."""
    import torch
    from .mocap import AMP_TO_COCO, coco_index
    ph = torch.as_tensor(fit.phenotype[None], dtype=body.dtype).expand(fit.num_frames, -1)
    with torch.no_grad():
        kp = body.forward(torch.as_tensor(fit.pose, dtype=body.dtype), ph).keypoints.double().numpy()
    return kp[:, coco_index(list(AMP_TO_COCO.values()))] + fit.translation[:, None]

# --- metrics (pure) ---------------------------------------------------------------------------

def rotation_errors(R_est: np.ndarray, R_true: np.ndarray) -> np.ndarray:
    """(T, 3, 3), (T, 3, 3) rotations -> (T,) the angle of R_est R_true^T (degrees)."""
    D = np.einsum("tij,tkj->tik", R_est, R_true)
    c = (np.trace(D, axis1=1, axis2=2) - 1) / 2
    return np.degrees(np.arccos(np.clip(c, -1.0, 1.0)))


def rereferenced(R: np.ndarray, reference: int) -> np.ndarray:
    """(T, 3, 3) camera_t_from_reference -> the same motion from frame ``reference``'s camera:
    R[t] R[reference]^T."""
    return np.einsum("tij,kj->tik", R, R[reference])


def focal_errors(f_est: np.ndarray, f_true: np.ndarray) -> np.ndarray:
    """(T,), (T,) px -> (T,) |f_est / f_true - 1| in percent."""
    return np.abs(np.asarray(f_est, float) / np.asarray(f_true, float) - 1) * 100


def smoothed(P: np.ndarray, window: int) -> np.ndarray:
    """(T, D) -> (T, D) centred moving average over ``window`` frames (shorter and still centred
    near the ends, so a straight uniform path stays as it is)."""
    c = np.cumsum(np.vstack([np.zeros((1, P.shape[1])), P]), 0)
    i = np.arange(len(P))
    h = np.minimum(np.minimum(window // 2, i), len(P) - 1 - i)
    lo, hi = i - h, i + h + 1
    return (c[hi] - c[lo]) / (hi - lo)[:, None]


def path_length(P: np.ndarray) -> float:
    """(T, D) positions -> the polyline's length (their units)."""
    return float(np.linalg.norm(np.diff(P, axis=0), axis=1).sum())


def straightness(P: np.ndarray) -> float:
    """(T, D) positions -> rms distance from their best-fit line / their extent along it (0: a
    straight path)."""
    Q = P - P.mean(0)
    d = np.linalg.svd(Q, full_matrices=False)[2][0]
    along = Q @ d
    off = Q - along[:, None] * d
    return float(np.sqrt((off ** 2).sum(1).mean()) / max(np.ptp(along), 1e-9))
