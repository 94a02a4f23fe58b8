"""The space-time body fit (seed eqs. 9-13) with Anny in place of SMPL.

Unknowns: one phenotype (shape) for the clip; per frame the pose of
:data:`~mosculp.body.model.FREE_BONES` (root = global orientation) and the
global translation T^t, all in **camera coordinates** (OpenCV: x right, y
down, z forward, metres); a static pinhole camera at the origin.

Stage 1 (per frame, all frames in one batch): Geman-McClure robust,
confidence-weighted reprojection error + alpha1 (pose prior + interpenetration)
+ shape prior. The seed's pose-flip heuristic: where the shoulders or the hips
are less than ``flip_px`` apart in the image (px at a 1469 px diagonal), the frame is fitted facing the
camera and facing away, and the lower pose prior wins.

Stage 2 (all frames jointly): the same plus
``alpha2 * sum_t (l1 L_global + l2 L_local + l3 L_rotation)`` exactly as eqs.
10-13: ||T^t - T^t+1||^2, ||V(theta^t) - V(theta^t+1)||_F^2 over every vertex
(from bone transforms and precomputed vertex moments, no skinning), and
||[cos theta^t - cos theta^t+1; sin theta^t - sin theta^t+1]||^2 over the pose
parameters. Solver: L-BFGS with a strong-Wolfe line search on the whole
problem (stage 1 is block-separable, so this is the batched per-frame fit).

After the fit, the floor and up from the whole clip (:func:`mosculp.body.floor.fit_floor`):
the plane the body rests on in every frame, never from the body's own orientation.
"""
from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass, field

import numpy as np
import torch

from ..config import DEPTH_NAMES, FitConfig
from ..errors import MosculpError
from ..keypoints.temporal import Track
from . import limbdepth
from .floor import CONTACT_OFFSET, fit_floor, on_floor
from .model import BLAZEPOSE_OF_COCO23, FREE_BONES, KP, Body, PoseOut, height_of, shared_body
from .optim import lbfgs

#: COCO-23 keypoints the fit compares with BlazePose (those BlazePose has).
FIT_KP = np.nonzero(BLAZEPOSE_OF_COCO23 >= 0)[0]
TORSO_KP = [KP[n] for n in ("left_shoulder", "right_shoulder", "left_hip", "right_hip")]
FOOT_KP = [KP[n] for n in ("left_ankle", "right_ankle", "left_big_toe", "right_big_toe", "left_heel", "right_heel")]
#: COCO-23 keypoints given BlazePose's depth when the term is on: head, arms and hips. The legs'
#: depth is left to the 2D data (BlazePose's knee and ankle depth was no better than the fit's).
# Anny rest pose in camera axes facing the camera: model Z (up) -> -y, model -Y (face) -> -z.
FACING = (math.pi / 2, 0.0, 0.0)
W_MOVE = 1e6             # per m^2: stage 2's hold of a user's depth move (1 cm off costs 100: 1e5 reached half of it)


@dataclass
class Camera:
    """Static pinhole camera at the origin (OpenCV axes). ``f`` px, principal point (cx, cy) px."""
    f: float
    cx: float
    cy: float
    width: int
    height: int

    @classmethod
    def default(cls, width: int, height: int, focal_px: float | None = None) -> "Camera":
        """Principal point at the centre; focal = the image diagonal (a 53 deg diagonal field of view,
        a phone's main camera) unless given."""
        f = float(focal_px) if focal_px else float(math.hypot(width, height))
        return cls(f, width / 2.0, height / 2.0, int(width), int(height))

    @property
    def K(self) -> np.ndarray:
        return np.array([[self.f, 0, self.cx], [0, self.f, self.cy], [0, 0, 1.0]])

    def project(self, X: torch.Tensor) -> torch.Tensor:
        """(..., 3) camera-frame points (m) -> (..., 2) px."""
        z = X[..., 2:3].clamp_min(1e-3)
        return X[..., :2] / z * self.f + X.new_tensor([self.cx, self.cy])


@dataclass
class BodyFit:
    """The fitted body over time (the ``body.npz`` artifact).

    - ``phenotype`` (6,) Anny phenotypes; ``pose`` (T, F, 3) anatomical rotation vectors of
      :data:`FREE_BONES`; ``translation`` (T, 3) m, camera frame;
    - ``keypoints3d`` (T, 23, 3) COCO-23 keypoints, camera frame (m); ``reprojected`` (T, 33, 2) px
      (BlazePose joints the body has, NaN others);
    - ``valid`` (T,) frames with 2D keypoints (others are filled by the temporal terms or held);
    - ``camera``; ``floor`` (4,) plane (n, d) with n . x + d = 0 in the camera frame, n = up;
      ``world_from_camera`` (4, 4): world = floor at z = 0, Z up;
    - ``fps``, ``start``, ``stats`` (iterations, losses, times, chosen flips);
    - a moving camera (issue 25; None for a static one): ``camera_rotation`` (T, 3, 3)
      camera_t_from_reference, where ``camera`` is the reference camera (the world's: every 3D field
      is in its frame), and ``camera_focal`` (T,) px of each frame's camera (principal point as
      ``camera``'s); ``reprojected`` is then in each frame's own pixels; a camera that also travels
      (:mod:`~mosculp.body.odometry`): ``camera_centre`` (T, 3) m, each frame's camera centre in the
      reference camera's frame (None: every frame's is the reference's, the origin);
    - from :func:`fit_body` on one window only (not saved): ``stage1_keypoints3d`` (T, 23, 3) stage 1's
      keypoints (m), ``flips`` the facing choice on the ambiguous frames: ``frames`` (m,), ``prior`` and
      ``data`` (m, 2) as initialised / turned around, ``turned`` (m,) bool.
    """
    phenotype: np.ndarray
    pose: np.ndarray
    translation: np.ndarray
    keypoints3d: np.ndarray
    reprojected: np.ndarray
    valid: np.ndarray
    camera: Camera
    floor: np.ndarray
    world_from_camera: np.ndarray
    fps: float
    start: int = 0
    stats: dict = field(default_factory=dict)
    camera_rotation: np.ndarray | None = None
    camera_focal: np.ndarray | None = None
    camera_centre: np.ndarray | None = None
    stage1_keypoints3d: np.ndarray | None = field(default=None, repr=False, compare=False)
    flips: dict | None = field(default=None, repr=False, compare=False)

    @property
    def num_frames(self) -> int:
        return int(self.pose.shape[0])

    @property
    def moving_camera(self) -> bool:
        """True when each frame has its own camera (:attr:`camera_rotation`)."""
        return self.camera_rotation is not None

    def frame_centre(self, t: int) -> np.ndarray:
        """(3,) m: fit frame ``t``'s camera centre in the reference camera's frame (0 unless it travels)."""
        return np.zeros(3) if self.camera_centre is None else np.asarray(self.camera_centre[t], np.float64)

    def reference_from_frame(self, t: int) -> np.ndarray:
        """(4, 4) fit frame ``t``'s camera -> the reference camera's frame (identity for a static camera)."""
        M = np.eye(4)
        if self.moving_camera:
            M[:3, :3] = np.asarray(self.camera_rotation[t], np.float64).T
            M[:3, 3] = self.frame_centre(t)
        return M

    def frame_camera(self, t: int) -> tuple[np.ndarray, np.ndarray]:
        """Fit frame ``t``'s camera at the fit's image size: (K (3, 3) px, R (3, 3)
        camera_t_from_reference); the reference camera and identity for a static camera."""
        K = self.camera.K
        if not self.moving_camera:
            return K, np.eye(3)
        K = K.copy()
        K[0, 0] = K[1, 1] = float(self.camera_focal[t])
        return K, np.asarray(self.camera_rotation[t], np.float64)

    def save(self, path, body: Body | None = None) -> None:
        import json
        extra = {}
        if body is not None:   # Anny local-ref deltas as rotation vectors, for users of anny alone
            with torch.no_grad():
                p = torch.as_tensor(self.pose, dtype=body.dtype, device=body.device)
                extra["deltas_rotvec"] = body.world_rotvecs(p).cpu().numpy()
        if self.moving_camera:
            extra.update(camera_rotation=self.camera_rotation, camera_focal=self.camera_focal)
        if self.camera_centre is not None:
            extra.update(camera_centre=self.camera_centre)
        np.savez(path, phenotype=self.phenotype, pose=self.pose, translation=self.translation,
                 keypoints3d=self.keypoints3d, reprojected=self.reprojected, valid=self.valid,
                 K=self.camera.K, image_size=np.array([self.camera.width, self.camera.height]),
                 floor=self.floor, world_from_camera=self.world_from_camera, fps=self.fps, start=self.start,
                 free_bones=np.array(FREE_BONES), stats=json.dumps(self.stats), **extra)


    @classmethod
    def load(cls, path) -> "BodyFit":
        import json
        with np.load(path) as z:
            K, (w, h) = z["K"], z["image_size"]
            cam = Camera(float(K[0, 0]), float(K[0, 2]), float(K[1, 2]), int(w), int(h))
            moving = "camera_rotation" in z.files
            return cls(z["phenotype"], z["pose"], z["translation"], z["keypoints3d"], z["reprojected"],
                       z["valid"], cam, z["floor"], z["world_from_camera"], float(z["fps"]), int(z["start"]),
                       json.loads(str(z["stats"])), z["camera_rotation"] if moving else None,
                       z["camera_focal"] if moving else None,
                       z["camera_centre"] if "camera_centre" in z.files else None)


# --- loss terms (pure functions; tests check each against hand values) -----------------

def geman_mcclure(residual: torch.Tensor, sigma: float) -> torch.Tensor:
    """(..., 2) residuals -> (...) rho(e) = sigma^2 e^2 / (sigma^2 + e^2), e = |residual|."""
    e2 = (residual ** 2).sum(-1)
    return sigma ** 2 * e2 / (sigma ** 2 + e2)


def data_term(projected: torch.Tensor, target: torch.Tensor, weight: torch.Tensor, sigma: float,
              scale: float) -> torch.Tensor:
    """(B, K, 2) projected px, (B, K, 2) target px, (B, K) weights -> (B,)
    sum_k w_k rho((proj - target) / scale). ``scale`` = image diagonal / 1469."""
    r = (projected - target) / scale
    return (weight * geman_mcclure(r, sigma)).sum(-1)


def shape_prior(phenotype: torch.Tensor, reduce: bool = True) -> torch.Tensor:
    """(B, 6) phenotypes -> sum(((p - 0.5) / s)^2) (scalar, or (B,) with ``reduce=False``),
    s = 0.25 (age and height: 0.1: adults; a monocular fit cannot see the absolute size)."""
    s = phenotype.new_tensor([0.25, 0.1, 0.25, 0.25, 0.1, 0.25])
    v = (((phenotype - 0.5) / s) ** 2).sum(-1)
    return v.sum() if reduce else v


#: The height prior when the person's height is not given (``FitConfig.height_m`` None): an adult
#: of either sex, m (the mean of typical men's and women's heights, 1.71 and 1.59), and its spread
#: (the two sexes pooled). A monocular fit cannot see the absolute size; without this the data
#: term's small preferences in the body's proportions set it (fits 3-14 % too tall, docs/body-fit.md).
ADULT_HEIGHT_M, ADULT_HEIGHT_SD_M = 1.65, 0.09
KNOWN_HEIGHT_SD_M = 0.01       # a height the user gave: held within about this


def height_term(height: torch.Tensor, known: float | None) -> torch.Tensor:
    """The height prior: (B,) standing heights m -> (B,) ((h - mu) / sd)^2, mu and sd the
    user's ``known`` height (m) and :data:`KNOWN_HEIGHT_SD_M`, else :data:`ADULT_HEIGHT_M` and
    :data:`ADULT_HEIGHT_SD_M`."""
    mu, sd = (known, KNOWN_HEIGHT_SD_M) if known else (ADULT_HEIGHT_M, ADULT_HEIGHT_SD_M)
    return ((height - mu) / sd) ** 2


#: The limb segments of :func:`flat_term`: (parent, child) COCO-23 keypoint indices.
SEGMENTS = tuple((KP[c[i]], KP[c[i + 1]]) for c in limbdepth.CHAINS.values() for i in (0, 1))
_SEGMENT_ENDS = tuple(np.array(SEGMENTS).T)    # (S,) parents, (S,) children: indices for any device
#: Left/right pairs of :data:`SEGMENTS` (the chains' order: arm.L, arm.R, leg.L, leg.R; upper, lower).
PAIRS = ((0, 2), (1, 3), (4, 6), (5, 7))


#: :func:`flat_weights`: a segment within this share of its longest image length is taken to lie
#: near the image plane
FLAT_SHARE = 0.85


def flat_weights(tgt: np.ndarray, w: np.ndarray, depth: np.ndarray, f: float,
                 share: float = FLAT_SHARE) -> np.ndarray:
    """Where a limb segment lies near the image plane, on the 2D evidence: (T, 23, 2) px targets,
    (T, 23) weights, (T, 23) camera depth of the keypoints m (stage 1's), focal px -> (T, S) weights
    0-1 for :data:`SEGMENTS`. A segment's image length times its depth over f is its length
    projected on the image plane, m; at most its 3D length, which it reaches only in the plane.
    Each left/right pair's longest such length over the clip (the 95th percentile, both sides
    pooled: the two sides are as long) stands for that 3D length; a frame within ``share`` of it
    weighs 0 rising to 1 at it, so the frames where the limb shows longest are pulled into the
    plane, and the rest keep the depth the 2D and the priors give them."""
    out = np.zeros((len(tgt), len(SEGMENTS)), np.float32)
    r = np.full(out.shape, np.nan)
    for i, (a, b) in enumerate(SEGMENTS):
        ok = (w[:, a] > 0) & (w[:, b] > 0)
        zz = 0.5 * (depth[:, a] + depth[:, b])
        r[ok, i] = np.linalg.norm(tgt[ok, b] - tgt[ok, a], axis=-1) * zz[ok] / f
    for left, right in PAIRS:
        both = r[:, [left, right]]
        if not np.isfinite(both).any():
            continue
        m = np.nanpercentile(both, 95)
        out[:, [left, right]] = np.nan_to_num(np.clip((both / m - share) / (1 - share), 0, 1))
    return out


def flat_term(X: torch.Tensor, weight: torch.Tensor) -> torch.Tensor:
    """The limb-plane prior: (T, 23, 3) camera-frame keypoints m, (T, S) weights (:func:`flat_weights`)
    -> (T,) sum over the limb segments (:data:`SEGMENTS`) of weight times their depth span squared, m^2."""
    a, b = _SEGMENT_ENDS
    return (weight * (X[:, b, 2] - X[:, a, 2]) ** 2).sum(-1)


def global_term(translation: torch.Tensor) -> torch.Tensor:
    """Eq. 11: (T, 3) -> (T-1,) ||T^t - T^t+1||^2."""
    return ((translation[1:] - translation[:-1]) ** 2).sum(-1)


def global_accel_term(translation: torch.Tensor) -> torch.Tensor:
    """(T, 3) -> (T-2,) ||T^t-1 - 2 T^t + T^t+1||^2: the root's acceleration (eq. 11 costs its
    velocity, which pulls a walk towards standing still where only depth sees it)."""
    return ((translation[2:] - 2 * translation[1:-1] + translation[:-2]) ** 2).sum(-1)


def rotation_term(pose: torch.Tensor) -> torch.Tensor:
    """Eq. 13: (T, F, 3) pose parameters -> (T-1,)
    sum ||[cos th^t - cos th^t+1; sin th^t - sin th^t+1]||^2 over all components."""
    c, s = torch.cos(pose), torch.sin(pose)
    return ((c[1:] - c[:-1]) ** 2 + (s[1:] - s[:-1]) ** 2).sum((1, 2))


def floor_term(X: torch.Tensor, floor: torch.Tensor, offset: torch.Tensor, unit: float = 0.01) -> torch.Tensor:
    """(T, 23, 3) keypoints m, (4,) floor plane (n up, n . x + d = 0), (23,) each keypoint's
    contact offset m (:data:`~mosculp.body.floor.CONTACT_OFFSET`) -> (T,) sum over keypoints of
    (how far it is under the floor / ``unit``)^2: 0 for a body on or above it."""
    h = X @ floor[:3] + floor[3] - offset
    return ((torch.relu(-h) / unit) ** 2).sum(-1)


def ground_term(X: torch.Tensor, floor: torch.Tensor, offset: torch.Tensor, tol: float = 0.05,
                unit: float = 0.05) -> torch.Tensor:
    """(T, 23, 3) keypoints m, (4,) floor, (23,) contact offsets m -> (T,) (how far the frame's
    lowest point is more than ``tol`` m above the floor / ``unit``)^2: 0 for a body that touches
    it. Used only for a clip fitted floating (:func:`_floor_pass`)."""
    h = (X @ floor[:3] + floor[3] - offset).min(-1).values
    return (torch.relu(h - tol) / unit) ** 2


def depth_term(X: torch.Tensor, depth_px: torch.Tensor, weight: torch.Tensor, f: float,
               sigma: float) -> torch.Tensor:
    """Agreement with BlazePose's own relative depth: (T, 23, 3) camera-frame keypoints (m),
    (T, 23) BlazePose depth (px, relative to the hips' midpoint), (T, 23) weights -> scalar.

    Our depth relative to the hips, ``d = Z_k - Z_hips`` (m), is compared with ``s * m``,
    ``m = depth_px * Z_hips / f`` (px to m at the hips' depth). BlazePose's depth has no metric
    scale, so ``s`` is the clip's least-squares scale (weighted, taken as a constant in the
    gradient: at the optimum of s the gradient through it is zero): the term constrains the
    shape of the depth profile (which joints are nearer, in proportion), not its size.
    Returns sum_k w_k rho(d_k - s m_k), rho = Geman-McClure with scale ``sigma`` (m)."""
    hips = (X[:, KP["left_hip"], 2] + X[:, KP["right_hip"], 2]) / 2
    d = X[..., 2] - hips[:, None]
    m = depth_px * hips.detach()[:, None] / f
    with torch.no_grad():
        s = ((weight * d * m).sum() / (weight * m * m).sum().clamp_min(1e-12)).clamp(0.02, 2.0)
    return (weight * geman_mcclure((d - s * m)[..., None], sigma)).sum()


# --- setup ---------------------------------------------------------------------------------

def depth_targets(track: Track, w: np.ndarray, smooth: float = 2.0,
                  names: tuple[str, ...] = DEPTH_NAMES) -> tuple[np.ndarray, np.ndarray] | None:
    """Track, (T, 23) 2D weights -> ((T, 23) BlazePose depth px, (T, 23) weights) for the
    keypoints ``names`` (weight 0 elsewhere and where the depth is missing), or None when the
    track has no depth (tracks made before it was stored). The depth is smoothed over time
    (Gaussian, ``smooth`` frames, missing values left out): per frame it jitters by a few cm."""
    from scipy.ndimage import gaussian_filter1d
    if track.depth is None:
        return None
    z = track.depth[:, BLAZEPOSE_OF_COCO23[FIT_KP]].astype(np.float64)
    if smooth > 0 and len(z) > 1:
        ok = np.isfinite(z)
        num = gaussian_filter1d(np.where(ok, z, 0.0), smooth, axis=0, mode="nearest")
        den = gaussian_filter1d(ok.astype(np.float64), smooth, axis=0, mode="nearest")
        z = np.where(ok, num / np.maximum(den, 1e-6), np.nan)
    out = np.zeros(w.shape, np.float32)
    out[:, FIT_KP] = np.nan_to_num(z)
    wd = np.zeros(w.shape, np.float32)
    kp = [KP[n] for n in names]
    wd[:, kp] = w[:, kp]
    wd[:, FIT_KP] *= np.isfinite(z)
    return out, wd


def targets_from_track(track: Track, cfg: FitConfig) -> tuple[np.ndarray, np.ndarray]:
    """Track -> ((T, 23, 2) px targets for the COCO-23 keypoints, (T, 23) weights)."""
    T = track.num_frames
    tgt = np.zeros((T, 23, 2), np.float32)
    w = np.zeros((T, 23), np.float32)
    bp = BLAZEPOSE_OF_COCO23
    k = FIT_KP
    xy = track.keypoints[:, bp[k]]
    conf = np.nan_to_num(track.confidence[:, bp[k]]).astype(np.float32)
    ok = np.isfinite(xy).all(-1) & (conf >= cfg.min_confidence) & track.present[:, None]
    wk = np.where(track.interpolated[:, bp[k]], cfg.interpolated_weight, 1.0) * np.clip(conf, 0, 1)
    tgt[:, k] = np.where(ok[..., None], xy, 0)
    w[:, k] = np.where(ok, wk, 0)
    return tgt, w


def initial_guess(tgt: np.ndarray, w: np.ndarray, cam: Camera) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per frame: root rotation vector facing the camera (rolled to the image torso), the
    translation from the torso's size in px (a 0.48 m shoulder-hip distance), and the
    image separation of the shoulders/hips (px, signed: > 0 when the person's left is on
    the image right, i.e. facing the camera). Returns ((T, 3), (T, 3), (T,))."""
    from scipy.spatial.transform import Rotation
    T = len(tgt)
    ls, rs, lh, rh = (tgt[:, KP[n]] for n in ("left_shoulder", "right_shoulder", "left_hip", "right_hip"))
    sh, hp = (ls + rs) / 2, (lh + rh) / 2
    torso = np.linalg.norm(sh - hp, axis=-1)
    good = (w[:, TORSO_KP] > 0).all(-1) & (torso > 1)
    up = sh - hp
    roll = np.where(good, np.arctan2(up[:, 0], -up[:, 1]), 0.0)       # 0 = upright, > 0 leaning image-right
    z = np.where(good, cam.f * 0.48 / np.maximum(torso, 1), np.nan)
    zmed = np.nanmedian(z) if np.isfinite(z).any() else 3.0
    z = np.where(np.isfinite(z), z, zmed)
    centre = np.where(good[:, None], hp, np.array([cam.cx, cam.cy]))
    trans = np.stack([(centre[:, 0] - cam.cx) * z / cam.f, (centre[:, 1] - cam.cy) * z / cam.f, z], -1)
    # the root sits at the pelvis, a bit above the hip keypoints (hips are at z = -0.03 in Anny)
    base = Rotation.from_rotvec(FACING)
    rolls = Rotation.from_rotvec(np.stack([np.zeros(T), np.zeros(T), roll], -1))
    root = (rolls * base).as_rotvec()
    c, s = np.cos(-roll), np.sin(-roll)
    sep_x = lambda a, b: c * (a[:, 0] - b[:, 0]) - s * (a[:, 1] - b[:, 1])  # noqa: E731
    sep = np.where(np.abs(sep_x(ls, rs)) > np.abs(sep_x(lh, rh)), sep_x(ls, rs), sep_x(lh, rh))
    sep = np.where(good, sep, 0.0)
    return root.astype(np.float32), trans.astype(np.float32), sep.astype(np.float32)


def choose_turned(prior_a: np.ndarray, prior_b: np.ndarray, data_a: np.ndarray, data_b: np.ndarray,
                  n_kp: np.ndarray) -> np.ndarray:
    """The seed's pose-flip choice between two fits of the same frames (a: as initialised,
    b: turned around): (N,) True where b wins, i.e. has the lower pose prior.

    A fit whose data term is more than twice the other's plus 25 px^2 per keypoint has
    not explained the image (it got stuck) and cannot win on its prior.
    """
    a_ok, b_ok = explained(data_a, data_b, n_kp)
    return np.where(a_ok & b_ok, prior_b < prior_a, b_ok & ~a_ok)


def explained(data_a: np.ndarray, data_b: np.ndarray, n_kp: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(N,) data terms of two fits of the same frames, (N,) keypoints -> (a_ok, b_ok): a fit whose
    data term is more than twice the other's plus 25 px^2 per keypoint got stuck."""
    slack = 25.0 * n_kp
    return data_a <= 2 * data_b + slack, data_b <= 2 * data_a + slack


def consistent_turns(prior_a: np.ndarray, prior_b: np.ndarray, data_a: np.ndarray, data_b: np.ndarray,
                     n_kp: np.ndarray, root_a: np.ndarray, root_b: np.ndarray, switch_cost: float) -> np.ndarray:
    """The seed's pose-flip choice, consistent over time: (N,) True where b (turned around) wins.

    Over the N ambiguous frames in time order, the cheapest path (Viterbi) of: each frame's
    pose prior of its choice (a fit that got stuck, as in :func:`choose_turned`, cannot win),
    plus ``switch_cost * (angle / pi)^2`` for the turn of the root between consecutive frames'
    choices (``root_a``, ``root_b``: (N, 3) rotation vectors). A real turn spreads over many
    frames and costs little; an isolated flip to the other facing costs about twice
    ``switch_cost``, so it must lower the prior by that much. ``switch_cost = 0`` is the
    seed's per-frame rule (:func:`choose_turned`)."""
    from scipy.spatial.transform import Rotation

    from ..keypoints.temporal import viterbi
    N = len(prior_a)
    if N == 0:
        return np.zeros(0, bool)
    a_ok, b_ok = explained(data_a, data_b, n_kp)
    big = 1e9
    unary = np.stack([prior_a + big * (~a_ok & b_ok), prior_b + big * ~b_ok], 1).astype(np.float64)   # (N, 2)
    if switch_cost <= 0 or N == 1:
        return unary[:, 1] < unary[:, 0]
    rots = [Rotation.from_rotvec(root_a), Rotation.from_rotvec(root_b)]
    pair = np.zeros((N - 1, 2, 2))
    for c in range(2):
        for d in range(2):
            pair[:, c, d] = switch_cost * ((rots[c][:-1].inv() * rots[d][1:]).magnitude() / math.pi) ** 2
    return viterbi(unary, pair) == 1


def turn_around(root: np.ndarray) -> np.ndarray:
    """(N, 3) root rotation vectors -> the same bodies turned 180 deg about their own up axis."""
    from scipy.spatial.transform import Rotation
    return (Rotation.from_rotvec(root) * Rotation.from_rotvec([0, 0, math.pi])).as_rotvec().astype(np.float32)


def resolve_device(device: str | None) -> str:
    """``auto``/None -> ``cuda`` when torch sees a GPU, else ``cpu``; others as given (checked)."""
    if device in (None, "auto"):
        return "cuda" if torch.cuda.is_available() else "cpu"
    if str(device).startswith("cuda") and not torch.cuda.is_available():
        raise MosculpError(f"--device {device}: torch sees no CUDA device here (use --device cpu)")
    return str(device)


# --- the fit -------------------------------------------------------------------------------

NF = len(FREE_BONES)
NP = 3 * NF + 3          # per frame: root + bone rotation vectors, then (x/z, y/z) * XY_SCALE, log z
XY_SCALE = 10.0          # so that a unit step moves the image by ~150 px, like a unit rotation


def pack(pose: np.ndarray, trans: np.ndarray) -> np.ndarray:
    """(B, F, 3) full pose (root first), (B, 3) translation (m) -> (B, NP) parameters."""
    z = np.maximum(trans[:, 2:3], 1e-3)
    return np.concatenate([pose.reshape(len(pose), -1), trans[:, :2] / z * XY_SCALE, np.log(z)], 1).astype(np.float32)


def unpack(x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """(B, NP) -> ((B, F, 3) pose, (B, 3) translation m). Depth is exp(log z): always in front."""
    pose = x[:, :3 * NF].reshape(-1, NF, 3)
    z = torch.exp(x[:, 3 * NF + 2:3 * NF + 3])
    return pose, torch.cat([x[:, 3 * NF:3 * NF + 2] * (z / XY_SCALE), z], 1)


@dataclass
class FitTerms:
    """The fit's loss terms and the values they were computed from, for a batch of B frames.

    - ``terms``: name -> loss, summed by :meth:`total` in this order. Per frame, (B,): ``data``
      (:func:`data_term`), ``pose`` (pose prior) and ``pen`` (interpenetration), weighted. For the
      whole clip (stage 2), scalars: those summed over the frames, then ``shape``, ``global``,
      ``local`` and ``rotation`` (more than one frame) and ``depth`` (when on);
    - ``X``: (B, 23, 3) camera-frame keypoints (m); ``proj``: (B, 23, 2) their projections (px);
    - ``posed``: the bodies' :class:`~mosculp.body.model.PoseOut` (model axes).
    """
    terms: dict[str, torch.Tensor]
    X: torch.Tensor
    proj: torch.Tensor
    posed: PoseOut

    def total(self) -> torch.Tensor:
        """The sum of :attr:`terms`: (B,) per frame, or a scalar for the clip."""
        return sum(self.terms.values())


class _FrameLoss:
    """The fit's per-frame loss terms for a batch of frames (shapes in :meth:`__call__`)."""

    def __init__(self, body: Body, cam: Camera, cfg: FitConfig):
        self.body, self.cam, self.cfg = body, cam, cfg
        self.scale = math.hypot(cam.width, cam.height) / 1469.0

    def __call__(self, pose, trans, phenotype, tgt, w) -> FitTerms:
        """(B, F, 3) pose, (B, 3) translation (m), (B or 1, 6) phenotypes, (B, 23, 2) px targets,
        (B, 23) weights -> :class:`FitTerms` with the (B,) ``data``, ``pose`` and ``pen`` terms."""
        b, cfg = self.body, self.cfg
        out = b.forward(pose, phenotype)
        X = out.keypoints + trans[:, None]
        proj = self.cam.project(X)
        terms = {"data": data_term(proj, tgt, w, cfg.gm_sigma_px, self.scale),
                 "pose": cfg.w_pose * b.pose_prior(pose),
                 "pen": cfg.w_pen * b.interpenetration(out.heads)}
        return FitTerms(terms, X, proj, out)


def frame_loss(body: Body, cam: Camera, cfg: FitConfig) -> _FrameLoss:
    """The fit's per-frame loss (data, pose prior, interpenetration), for callers outside the fit
    (benchmarks/limb_depth.py gives it to :func:`limbdepth.choose_limbs` as stage 1 does)."""
    return _FrameLoss(body, cam, cfg)


@dataclass
class _Problem:
    """One clip's fit: the body, the camera, the per-frame loss and the 2D data, ``tgt`` (T, 23, 2)
    px targets, ``w`` (T, 23) weights and ``valid`` (T,) frames with three torso keypoints."""
    body: Body
    cam: Camera
    loss: _FrameLoss
    tgt: np.ndarray
    w: np.ndarray
    valid: np.ndarray

    @property
    def num_frames(self) -> int:
        return len(self.tgt)

    def tensor(self, x) -> torch.Tensor:
        """An array as a tensor in the body's dtype, on its device."""
        return torch.as_tensor(np.asarray(x), dtype=self.body.dtype, device=self.body.device)

    def mean_body(self) -> torch.Tensor:
        """(1, 6) the mean phenotype (0.5 each)."""
        return torch.full((1, 6), 0.5, dtype=self.body.dtype, device=self.body.device)


def _problem(track: Track, cfg: FitConfig, body: Body) -> _Problem:
    """The fit's camera, targets and loss for ``track``; an error when no frame has data."""
    cam = Camera.default(*track.image_size, cfg.focal_px)
    tgt, w = targets_from_track(track, cfg)
    valid = (w[:, TORSO_KP] > 0).sum(-1) >= 3
    if valid.sum() == 0:
        raise MosculpError("no frame has the shoulders and hips tracked: nothing to fit a body to")
    return _Problem(body, cam, _FrameLoss(body, cam, cfg), tgt, w, valid)


@dataclass
class _Stage1:
    """Stage 1's outcome for the n frames with data, ``idx`` (n,): ``x`` (n, NP) parameters, with
    (n, 6) phenotype logits after them when ``stage1_shape``, each frame's facing chosen; ``X``
    (n, 23, 3) their keypoints (m); ``flips`` (:attr:`BodyFit.flips`); ``stats``."""
    x: torch.Tensor
    idx: np.ndarray
    X: np.ndarray
    flips: dict
    stats: dict
    depth_holds: np.ndarray | None = None
    """(n, 4, 2) m: each limb chain's middle and end depth relative to its root that the user's
    moves ask for (:func:`limbdepth.moved`; chains in :data:`limbdepth.CHAINS`' order; nan: free)"""


def _stage1_start(p: _Problem, cfg: FitConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Stage 1's problems: every frame with data as :func:`initial_guess` has it, then the
    ambiguous ones (shoulders and hips under ``flip_px`` apart, px at the 1469 px reference diagonal
    like the residuals: a fixed px threshold called every frame of a small video ambiguous and fitted
    it twice) turned around. Returns ((n,) frames with data, (m,) ambiguous frames, (n + m, NP + 6)
    start parameters, phenotype logits 0)."""
    root0, trans0, sep = initial_guess(p.tgt, p.w, p.cam)
    root0 = np.where((sep < 0)[:, None], turn_around(root0), root0)
    idx = np.nonzero(p.valid)[0]
    amb = np.nonzero(p.valid & (np.abs(sep) < cfg.flip_px * p.loss.scale))[0]
    rows = np.concatenate([idx, amb])
    pose0 = np.zeros((len(rows), NF, 3), np.float32)
    pose0[:, 0] = np.concatenate([root0[idx], turn_around(root0[amb])])
    x0 = np.concatenate([pack(pose0, trans0[rows]), np.zeros((len(rows), 6), np.float32)], 1)
    return idx, amb, x0


def _stage1_solve(p: _Problem, cfg: FitConfig, rows: np.ndarray, x0: np.ndarray,
                  progress=None) -> tuple[torch.Tensor, dict, FitTerms]:
    """Stage 1's batched L-BFGS for frames ``rows`` (R,) from (R, NP + 6) ``x0``: first the global
    orientation and translation on the torso keypoints (20 iterations), then every parameter. With
    ``stage1_shape`` each frame has its own phenotype, else the mean body's (and no logits).
    Returns ((R, NP [+ 6]) parameters, the solver's stats, the final :class:`FitTerms`)."""
    tg, wg = p.tensor(p.tgt[rows]), p.tensor(p.w[rows])
    torso = torch.zeros_like(wg)
    torso[:, TORSO_KP] = 1
    mean_body = p.mean_body()

    def loss(x, weights):
        pose, trans = unpack(x[:, :NP])
        if not cfg.stage1_shape:
            return p.loss(pose, trans, mean_body, tg, weights).total()
        ph = torch.sigmoid(x[:, NP:])
        return p.loss(pose, trans, ph, tg, weights).total() + cfg.w_shape * shape_prior(ph, reduce=False)

    phase = progress.phase("fit stage 1", cfg.stage1_iters + 20) if progress else None
    glob = torch.zeros(x0.shape[1], dtype=torch.bool, device=p.body.device)
    glob[:3] = True
    glob[3 * NF:NP] = True
    x = p.tensor(x0)
    if not cfg.stage1_shape:    # the mean body; one shared phenotype is fitted in stage 2
        x, glob = x[:, :NP], glob[:NP]
    xg, _ = lbfgs(lambda z: loss(torch.where(glob, z, x), wg * torso), x, 20, progress=phase)
    x = torch.where(glob, xg, x)
    x, stats = lbfgs(lambda z: loss(z, wg), x, cfg.stage1_iters, history=cfg.history1,
                     progress=(lambda i: phase(20 + i)) if phase else None)
    if progress:
        progress.close()
    with torch.no_grad():
        pose, trans = unpack(x[:, :NP])
        ph = torch.sigmoid(x[:, NP:]) if cfg.stage1_shape else mean_body
        final = p.loss(pose, trans, ph, tg, wg)
    return x, stats, final


def _stage1(p: _Problem, cfg: FitConfig, progress=None) -> _Stage1:
    """Stage 1: every frame with data fitted on its own, the ambiguous ones twice (as initialised
    and turned around); of the two the seed's flip heuristic keeps the one with the lower pose
    prior, consistently over time (:func:`consistent_turns`)."""
    t0 = time.perf_counter()
    idx, amb, x0 = _stage1_start(p, cfg)
    x, s1, final = _stage1_solve(p, cfg, np.concatenate([idx, amb]), x0, progress)
    n = len(idx)
    prior, data = final.terms["pose"].cpu().numpy(), final.terms["data"].cpu().numpy()
    per_frame = s1["final_losses"].cpu().numpy()
    pos = np.searchsorted(idx, amb)
    roots = x[:, :3].detach().cpu().numpy().astype(np.float64)
    turned = consistent_turns(prior[pos], prior[n:], data[pos], data[n:], (p.w[amb] > 0).sum(-1), roots[pos],
                              roots[n:], cfg.flip_switch_cost)
    sel = np.arange(n)
    sel[pos[turned]] = n + np.nonzero(turned)[0]
    stats = {k: v for k, v in s1.items() if k not in ("loss_history", "final_losses")}
    stats.update(seconds=time.perf_counter() - t0, ambiguous_frames=int(len(amb)), bodies=int(len(x)),
                 turned_around=int(turned.sum()), per_frame_loss_mean=float(per_frame[sel].mean()))
    flips = {"frames": amb, "prior": np.stack([prior[pos], prior[n:]], 1),
             "data": np.stack([data[pos], data[n:]], 1), "turned": turned}
    xs = x[torch.as_tensor(sel, device=p.body.device)].detach()
    return _Stage1(xs, idx, final.X.cpu().numpy()[sel], flips, stats)


def _limb_depth(p: _Problem, cfg: FitConfig, track: Track, s1: _Stage1,
                visibility: np.ndarray | None = None) -> _Stage1:
    """Stage 1's frames with each limb's depth chosen over time (:func:`limbdepth.choose_limbs`
    with the cues of ``cfg.limb_depth``; ``visibility`` (T, 33) BlazePose's landmark visibility, for
    the occlusion cue): the chosen poses replace stage 1's, and ``stats`` gains ``limb_depth``: per
    chain the frames' states and margins (fit loss units)."""
    t0 = time.perf_counter()
    idx = s1.idx
    pose, trans = unpack(s1.x[:, :NP])
    ph = torch.sigmoid(s1.x[:, NP:].median(0).values[None]) if cfg.stage1_shape else p.mean_body()
    conf = np.zeros((len(idx), 23))
    conf[:, FIT_KP] = np.nan_to_num(track.confidence[idx][:, BLAZEPOSE_OF_COCO23[FIT_KP]])
    dpx, vis = None, None
    if visibility is not None:
        vis = np.zeros((len(idx), 23))
        vis[:, FIT_KP] = np.nan_to_num(np.asarray(visibility)[idx][:, BLAZEPOSE_OF_COCO23[FIT_KP]])
    if track.depth is not None:
        dpx = np.full((len(idx), 23), np.nan)
        dpx[:, FIT_KP] = track.depth[idx][:, BLAZEPOSE_OF_COCO23[FIT_KP]]
    new, chosen = limbdepth.choose_limbs(p.body, p.loss, pose.detach(), trans.detach(), ph, p.tensor(p.tgt[idx]),
                                         p.tensor(p.w[idx]), conf, dpx, p.cam.f, track.fps,
                                         limbdepth.parse_cues(cfg.limb_depth), visibility=vis,
                                         frames=idx + track.start, corrections=cfg.depth_corrections or ())
    x = s1.x.clone()
    x[:, :3 * NF] = new.reshape(len(idx), -1)
    with torch.no_grad():
        X = (p.body.forward(new, ph).keypoints + trans[:, None]).cpu().numpy()
    rec = {c: {"states": v["states"].tolist(), "margins": np.round(v["margins"], 3).tolist(),
               "corrected": idx[v["corrected"]].tolist(), "moved": idx[v["moved"]].tolist()}
           for c, v in chosen.items()}
    stats = dict(s1.stats, limb_depth={"cues": cfg.limb_depth, "seconds": time.perf_counter() - t0,
                                       "frames": idx.tolist(), **rec})
    holds = np.stack([chosen[c]["depth"] for c in limbdepth.CHAINS], 1)
    return dataclasses.replace(s1, x=x, X=X, stats=stats, depth_holds=holds if np.isfinite(holds).any() else None)


def nearest_rows(idx: np.ndarray, num_frames: int) -> np.ndarray:
    """(n,) sorted frame indices (n >= 1) -> (num_frames,) for each frame the position in ``idx``
    of the nearest of them (ties: the later)."""
    ar = np.arange(num_frames)
    n = len(idx)
    j = np.clip(np.searchsorted(idx, ar), 0, n - 1)
    jp = np.clip(j - 1, 0, n - 1)
    return np.where(np.abs(idx[jp] - ar) < np.abs(idx[j] - ar), jp, j)


class _ClipLoss:
    """Stage 2's loss of the clip's parameters z (1, T NP + 6): the frames' terms summed, the shape
    prior, the temporal terms (eqs. 10-13) and, when on, :func:`depth_term`. ``shape_u`` (1, 6):
    the phenotype logits the vertex moments of eq. 12 are taken at; ``phenotype`` (6,): a fixed
    body shape (z's logits are then ignored)."""

    def __init__(self, p: _Problem, cfg: FitConfig, track: Track, shape_u: torch.Tensor,
                 phenotype: np.ndarray | None = None):
        self.p, self.cfg, self.T = p, cfg, p.num_frames
        self.w = p.tensor(p.w * p.valid[:, None])
        self.tgt = p.tensor(p.tgt)
        self.nvalid = int(p.valid.sum())
        self.k_temporal = cfg.alpha2 * (track.fps / 30.0) ** 2
        self.fps_scale2 = (track.fps / 30.0) ** 2       # an acceleration's square goes as fps^-4
        self.moments = p.body.vertex_moments(torch.sigmoid(shape_u))
        self.stature0 = float(p.body.stature(p.mean_body())[0])
        # standing height over the skeleton's head-to-heel span: within 1.5 % of 1.157 over the
        # phenotypes, so the height prior costs no skinning per step
        self.height_per_stature = float(height_of(p.body, p.mean_body())) / self.stature0
        self.fixed = None if phenotype is None else p.tensor(np.asarray(phenotype, np.float32)[None])
        dtg = (depth_targets(track, p.w * p.valid[:, None], names=tuple(cfg.depth_kp)) if cfg.w_depth > 0
               else None)
        self.depth = None if dtg is None else (p.tensor(dtg[0]), p.tensor(dtg[1]))
        self.floor: torch.Tensor | None = None          # (4,) plane: the floor pass's (set_floor)
        self.ground = False                             # with ground_term (set_floor)
        self.holds: tuple | None = None                 # the user's depth moves (set_depth_holds)
        self.offset = p.tensor(CONTACT_OFFSET.astype(np.float32))
        self.flat: torch.Tensor | None = None           # (T, S) the limb-plane prior's (set_flat)

    def set_flat(self, X1: np.ndarray) -> None:
        """Turns on :func:`flat_term` (weight ``cfg.w_flat``) with :func:`flat_weights` from the
        targets and stage 1's (T, 23, 3) keypoints ``X1`` m."""
        wts = flat_weights(self.p.tgt, self.p.w * self.p.valid[:, None], np.asarray(X1)[..., 2], self.p.cam.f)
        self.flat = self.p.tensor(wts)

    def set_depth_holds(self, rows: np.ndarray, holds: np.ndarray) -> None:
        """Turns on the user's depth moves (:data:`W_MOVE`): ``holds`` (n, 4, 2) m each limb chain's
        middle and end depth relative to its root at frames ``rows`` (n,) (nan: free)."""
        r, c, k = np.nonzero(np.isfinite(holds))
        idx = [limbdepth.chain_index(name) for name in limbdepth.CHAINS]
        joint = np.array([idx[ci][ki + 1] for ci, ki in zip(c, k)], np.int64)
        root = np.array([idx[ci][0] for ci in c], np.int64)
        self.holds = (torch.as_tensor(np.asarray(rows)[r]), torch.as_tensor(joint), torch.as_tensor(root),
                      self.p.tensor(holds[r, c, k].astype(np.float32)))

    def set_floor(self, floor: np.ndarray, ground: bool = False) -> None:
        """Turns on :func:`floor_term` (weight ``cfg.w_floor``) for the (4,) plane ``floor``, and
        with ``ground`` :func:`ground_term` too (weight ``cfg.w_ground``)."""
        self.floor = self.p.tensor(np.asarray(floor, np.float32))
        self.ground = ground

    def motion(self, z: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """z -> ((T, F, 3) pose, (T, 3) translation m)."""
        return unpack(z[0, :self.T * NP].reshape(self.T, NP))

    def phenotype(self, z: torch.Tensor) -> torch.Tensor:
        """z -> (1, 6) the clip's phenotype."""
        return torch.sigmoid(z[:, self.T * NP:]) if self.fixed is None else self.fixed

    def __call__(self, z: torch.Tensor) -> FitTerms:
        """z -> :class:`FitTerms` of the clip (scalar terms, (T, ...) values)."""
        cfg, body, k_temporal = self.cfg, self.p.body, self.k_temporal
        pose, trans = self.motion(z)
        ph = self.phenotype(z)
        frames = self.p.loss(pose, trans, ph, self.tgt, self.w)
        terms = {k: v.sum() for k, v in frames.terms.items()}
        terms["shape"] = cfg.w_shape * self.nvalid * shape_prior(ph)
        stature = body.stature(ph)[0]
        if cfg.w_height > 0 and self.fixed is None:
            terms["height"] = cfg.w_height * self.nvalid * height_term(stature * self.height_per_stature, cfg.height_m)
        if self.T > 1:
            # in units of the body's size: a smaller body must not make the motion cheaper
            size2 = (stature / self.stature0) ** 2
            terms["global"] = k_temporal * cfg.lam_global * global_term(trans).sum() / size2
            if cfg.lam_global_accel > 0 and self.T > 2:
                terms["global_accel"] = (k_temporal * self.fps_scale2 * cfg.lam_global_accel
                                         * global_accel_term(trans).sum() / size2)
            terms["local"] = k_temporal * cfg.lam_local / size2 * body.local_vertex_loss(
                frames.posed, self.moments).sum()
            terms["rotation"] = k_temporal * cfg.lam_rotation * rotation_term(pose).sum()
        if self.depth is not None:
            terms["depth"] = cfg.w_depth * depth_term(frames.X, *self.depth, self.p.cam.f, cfg.depth_sigma_m)
        if self.flat is not None:
            unit = self.stature0 / stature                  # in units of the body's size, as the moves
            terms["flat"] = cfg.w_flat * unit ** 2 * flat_term(frames.X, self.flat).sum()
        if self.floor is not None:
            terms["floor"] = cfg.w_floor * floor_term(frames.X, self.floor, self.offset).sum()
            if self.ground:
                terms["ground"] = cfg.w_ground * ground_term(frames.X, self.floor, self.offset).sum()
        if self.holds is not None:
            f, j, r, want = self.holds
            # in units of the body's size, as the temporal terms: a bigger body must not be the way
            # to a deeper joint (at 1e6 per m^2 it was: 1.63 -> 1.86 m tall)
            unit = self.stature0 / stature
            terms["moves"] = W_MOVE * (((frames.X[f, j, 2] - frames.X[f, r, 2]) * unit - want) ** 2).sum()
        return FitTerms(terms, frames.X, frames.proj, frames.posed)


def _stage2_start(s1: _Stage1, num_frames: int, stage1_shape: bool) -> tuple[torch.Tensor, torch.Tensor, np.ndarray]:
    """Stage 2's start from stage 1: frames without data take the nearest frame with data; one
    phenotype for the clip, stage 1's median (``stage1_shape``) or the mean body's (logits 0).
    Returns ((1, T NP + 6) parameters, (1, 6) phenotype logits, (T,) each frame's stage 1 row)."""
    row = nearest_rows(s1.idx, num_frames)
    xs = s1.x
    xf = xs[torch.as_tensor(row, device=xs.device), :NP]
    shape_u = (xs[:, NP:].median(0).values[None] if stage1_shape
               else torch.zeros(1, 6, dtype=xs.dtype, device=xs.device))
    return torch.cat([xf.reshape(1, -1), shape_u], 1), shape_u, row


def _stage2(loss: _ClipLoss, z: torch.Tensor, cfg: FitConfig, progress=None,
            name: str = "fit stage 2") -> tuple[torch.Tensor, dict]:
    """Stage 2: L-BFGS on the whole clip from (1, T NP + 6) ``z`` -> (the solution, its stats)."""
    t1 = time.perf_counter()
    phase = progress.phase(name, cfg.stage2_iters) if progress else None
    z, s2 = lbfgs(lambda v: loss(v).total()[None], z, cfg.stage2_iters, history=cfg.history2, tol=1e-9,
                  progress=phase)
    if progress:
        progress.close()
    with torch.no_grad():
        fin = loss(z)
    stats = {k: v for k, v in s2.items() if k not in ("loss_history", "final_losses")}
    stats.update(seconds=time.perf_counter() - t1, terms={k: float(v) for k, v in fin.terms.items()})
    return z, stats


def lowest_under_floor(X: np.ndarray, floor: np.ndarray) -> np.ndarray:
    """(T, 23, 3) keypoints m, (4,) floor -> (T,) m how far each frame's lowest point (less its
    contact offset) is under the floor (negative: above it)."""
    return -(np.asarray(X, np.float64) @ floor[:3] + floor[3] - CONTACT_OFFSET).min(1)


def floating_share(X: np.ndarray, fps: float, float_m: float, lines=None) -> float:
    """(T, 23, 3) keypoints m (NaN rows: no data) -> the share of the frames with data whose lowest
    point (less its contact offset) is more than ``float_m`` above the floor fitted to them (with
    the scene's ``lines``, :func:`fit_floor`)."""
    ok = np.isfinite(X).all((1, 2))
    if not ok.any():
        return 0.0
    floor, _, _ = fit_floor(X, fps, lines=lines)
    return float((lowest_under_floor(X[ok], floor) < -float_m).mean())


def _float_pass(loss: _ClipLoss, z: torch.Tensor, z0: torch.Tensor, track: Track, cfg: FitConfig, stats: dict,
                progress=None, lines=None) -> torch.Tensor:
    """Stage 2 again from its start ``z0`` (stage 1's result; from stage 2's own result ``z`` it
    stays near it), with the root's smoothness ``cfg.ground_smoothing`` (its acceleration
    rather than eq. 11's velocity) for ``cfg.ground_iters``, when more than ``cfg.float_share``
    of the frames are fitted more than ``cfg.float_m`` above the floor: eq. 11 costs steady
    motion, and a far walker's walk away from the camera, seen only in depth, was shortened into
    a rise over a floor fitted level with a camera that looks down. The loss keeps that
    smoothness for the floor pass. ``stats`` gains ``float_pass`` (the share before and after)."""
    if cfg.w_ground == 0 or cfg.ground_iters == 0:
        return z
    with torch.no_grad():
        X = loss(z).X.cpu().numpy().astype(np.float64)
    before = floating_share(X, track.fps, cfg.float_m, lines)
    if before <= cfg.float_share:
        return z
    lam, accel = cfg.ground_smoothing
    loss.cfg = dataclasses.replace(loss.cfg, lam_global=lam, lam_global_accel=accel)
    z, st = _stage2(loss, z0, dataclasses.replace(cfg, stage2_iters=cfg.ground_iters), progress, "fit the walk in depth")
    with torch.no_grad():
        X = loss(z).X.cpu().numpy().astype(np.float64)
    st.update(floating_before=before, floating_after=floating_share(X, track.fps, cfg.float_m, lines))
    stats["float_pass"] = st
    return z


def _floor_pass(loss: _ClipLoss, z: torch.Tensor, track: Track, cfg: FitConfig, stats: dict,
                progress=None, lines=None) -> tuple[torch.Tensor, np.ndarray | None]:
    """Stage 2 continued with :func:`floor_term` for the floor of the fitted motion
    (:func:`fit_floor`), when some frame lies more than ``cfg.floor_tol_m`` under it: the body
    is on or above the floor in every frame (a monocular fit cannot see the depth, the floor
    can). When more than ``cfg.float_share`` of the frames are fitted more than ``cfg.float_m``
    above it (a far walker whose walk away from the camera was fitted as a rise: the depth is
    weak there, the floor is not), :func:`ground_term` too: each frame touches the floor, so the
    body moves along its rays onto it (after :func:`_float_pass`). The floor is fitted with the
    scene's ``lines``. ``stats`` gains ``floor_pass`` (its stats, the frames under and floating
    before and after). Returns z and the floor the body was held to (None: no pass needed)."""
    if cfg.floor_iters == 0 or cfg.w_floor == 0:
        return z, None
    with torch.no_grad():
        X = loss(z).X.cpu().numpy().astype(np.float64)
    ok = np.isfinite(X).all((1, 2))
    if not ok.any():
        return z, None
    floor, _, _ = fit_floor(X, track.fps, lines=lines)
    under = lowest_under_floor(X[ok], floor)
    floating = float((under < -cfg.float_m).mean())
    ground = cfg.w_ground > 0 and floating > cfg.float_share
    if not ((under > cfg.floor_tol_m).any() or ground):
        return z, None
    loss.set_floor(floor, ground)
    # a clip held onto the floor moves along its rays, further than frames lifted out of it: a longer pass
    iters = max(cfg.floor_iters, cfg.ground_iters) if ground else cfg.floor_iters
    z, st = _stage2(loss, z, dataclasses.replace(cfg, stage2_iters=iters), progress, "fit on the floor")
    with torch.no_grad():
        after = lowest_under_floor(loss(z).X.cpu().numpy()[ok], floor)
    st.update(frames_under_before=int((under > cfg.floor_tol_m).sum()), frames_under_after=int(
        (after > cfg.floor_tol_m).sum()), most_under_before_m=float(under.max()), most_under_after_m=float(after.max()),
        floating_before=floating, floating_after=float((after < -cfg.float_m).mean()), ground=ground)
    stats["floor_pass"] = st
    loss.floor = None
    return z, floor


def _body_fit(loss: _ClipLoss, z: torch.Tensor, track: Track, stats: dict, t0: float, lines=None,
              floor: np.ndarray | None = None) -> BodyFit:
    """The :class:`BodyFit` of the clip's parameters z (1, T NP + 6), with its floor (``floor``:
    that one, the floor passes'; None: fitted with the scene's ``lines``); ``stats`` gains the
    height, the contact frames and the seconds since ``t0``."""
    p = loss.p
    with torch.no_grad():
        fin = loss(z)
        X = fin.X.cpu().numpy().astype(np.float64)
        proj = fin.proj.cpu().numpy()
        ph = loss.phenotype(z)
        stats["height_m"] = float(height_of(p.body, ph))
        pose, trans = (v.cpu().numpy() for v in loss.motion(z))
        ph = ph[0].cpu().numpy()
    reproj = np.full((p.num_frames, 33, 2), np.nan, np.float32)
    reproj[:, BLAZEPOSE_OF_COCO23[FIT_KP]] = proj[:, FIT_KP]
    floor, wfc, contact = fit_floor(X, track.fps, lines=lines) if floor is None else on_floor(X, track.fps, floor)
    stats["contact_frames"] = int(contact.any(-1).sum())
    stats["seconds"] = time.perf_counter() - t0
    return BodyFit(ph.astype(np.float32), pose.astype(np.float32), trans.astype(np.float32), X.astype(np.float32),
                   reproj, p.valid, p.cam, floor, wfc, float(track.fps), int(track.start), stats)


def fit_body(track: Track, config: FitConfig | None = None, progress=None, body: Body | None = None,
             phenotype: np.ndarray | None = None, visibility: np.ndarray | None = None, map_windows=None,
             lines=None) -> BodyFit:
    """Track (2D keypoints over time) -> :class:`BodyFit` (stage 1, then stage 2).

    ``progress``: an object with ``phase(name, total) -> callable(i)`` and ``close()``
    (:class:`mosculp.progress.Progress`), or None. ``phenotype`` (6,): keep this body shape
    (not fitted). ``visibility`` (T, 33): BlazePose's landmark visibility (the detections'), for
    the limb depth choice's occlusion cues (``config.limb_depth``). A clip longer than
    ``config.window`` frames is fitted window by window (:func:`fit_windows`), so memory does not
    grow with its length; ``map_windows`` as there. ``lines``: the scene's straight lines
    (:class:`~mosculp.camera.lines.SceneLines`), evidence for the floor's up (None: none).
    """
    cfg = config or FitConfig()
    body = body or Body(resolve_device(cfg.device))
    if track.num_frames > cfg.window:
        return fit_windows(track, cfg, progress, body, visibility, map_windows, lines)
    p = _problem(track, cfg, body)
    T = p.num_frames
    stats: dict = {"frames": int(T), "frames_with_data": int(p.valid.sum()), "camera_f_px": p.cam.f}
    t0 = time.perf_counter()
    s1 = _stage1(p, cfg, progress)
    if cfg.depth_corrections or limbdepth.usable(limbdepth.parse_cues(cfg.limb_depth), visibility is not None):
        s1 = _limb_depth(p, cfg, track, s1, visibility)
    stats["stage1"] = s1.stats
    z, shape_u, row = _stage2_start(s1, T, cfg.stage1_shape)
    loss = _ClipLoss(p, cfg, track, shape_u, phenotype)
    if s1.depth_holds is not None:
        loss.set_depth_holds(s1.idx, s1.depth_holds)
    if cfg.w_flat > 0:
        loss.set_flat(s1.X[row])
    pass_floor = None
    if cfg.stage2 and T > 1:
        z0 = z.clone()
        z, stats["stage2"] = _stage2(loss, z, cfg, progress)
        z = _float_pass(loss, z, z0, track, cfg, stats, progress, lines)
        z, pass_floor = _floor_pass(loss, z, track, cfg, stats, progress, lines)
        # with the scene's lines the floor's cost can have near-equal minima (a ridge along one family of
        # lines): searched again on the result, the floor can move to another, under which the frames the pass
        # just lifted lie again; the floor the body was held to stays the clip's then. Without lines the floor
        # is fitted again on the result, where the resting feet now are.
        pass_floor = pass_floor if lines is not None and lines.strength > 0 else None
    fit = _body_fit(loss, z, track, stats, t0, lines, pass_floor)
    fit.stage1_keypoints3d = s1.X[row]
    fit.flips = s1.flips
    return fit


def window_spans(T: int, window: int, overlap: int) -> list[tuple[int, int]]:
    """Frame spans [a, b) of length ``window`` (the last one shorter) covering 0..T, consecutive
    ones overlapping by ``overlap`` frames."""
    if T <= window:
        return [(0, T)]
    step = max(1, window - overlap)
    spans = []
    a = 0
    while a + window < T:
        spans.append((a, a + window))
        a += step
    spans.append((a, T))                       # longer than the overlap: the last span ended past a + overlap
    return spans


def _track_slice(track: Track, a: int, b: int) -> Track:
    """Frames [a, b) of a track (fit-frame indices), as a track of its own."""
    return Track(track.keypoints[a:b], track.confidence[a:b], track.present[a:b], track.interpolated[a:b],
                 track.swapped[a:b], track.sigma_px, track.image_size, track.fps, track.start + a, track.config,
                 None if track.depth is None else track.depth[a:b])


def fit_window(track: Track, cfg: FitConfig, phenotype: np.ndarray | None, visibility: np.ndarray | None,
               lines=None, body: Body | None = None, progress=None) -> BodyFit | None:
    """One window of :func:`fit_windows` (its frames as a track of their own; ``phenotype``: the
    first window's body shape, None for the first) -> its :class:`BodyFit`, or None when it has
    nobody to fit. Runs anywhere: a Ray task builds its own body model."""
    body = body if body is not None else shared_body(resolve_device(cfg.device))
    try:
        return fit_body(track, cfg, progress, body, phenotype=phenotype, visibility=visibility, lines=lines)
    except MosculpError:
        if phenotype is None or not track.present.any():
            raise
        return None


def fit_windows(track: Track, cfg: FitConfig, progress=None, body: Body | None = None,
                visibility: np.ndarray | None = None, map_windows=None, lines=None) -> BodyFit:
    """A long clip fitted in overlapping windows of ``cfg.window`` frames (each the two stages of
    :func:`fit_body`), one body shape for all (the first window's), joined smoothly: across each
    overlap the poses are slerped and the translations and keypoints interpolated linearly
    from one window's solution to the next. The floor is fitted once, on the joined motion.
    Peak memory is that of one window.

    The first window is fitted here; the others, which then depend only on its body shape, go
    through ``map_windows(fn, [args, ...]) -> [fn(*args), ...]`` in order (None: one after the
    other in this process; :func:`mosculp.cluster.task_mapper`: as Ray tasks), each
    ``fit_window(track slice, cfg, phenotype, visibility slice, lines)``."""
    from scipy.spatial.transform import Rotation

    T = track.num_frames
    spans = window_spans(T, cfg.window, cfg.overlap)
    sub_cfg = dataclasses.replace(cfg, window=max(cfg.window, T))         # no recursion
    pose = np.zeros((T, NF, 3), np.float32)
    trans = np.zeros((T, 3), np.float32)
    X = np.zeros((T, 23, 3), np.float32)
    reproj = np.full((T, 33, 2), np.nan, np.float32)
    valid = np.zeros(T, bool)
    stats_w, end_prev = [], 0
    t0 = time.perf_counter()

    def args(a, b, phen):
        return (_track_slice(track, a, b), sub_cfg, phen, None if visibility is None else visibility[a:b], lines)

    first = fit_window(*args(*spans[0], None), body=body, progress=progress)
    phen = first.phenotype
    rest = [args(a, b, phen) for a, b in spans[1:]]
    if map_windows is None:
        fits = [fit_window(*x, body=body, progress=progress) for x in rest]
    else:
        fits = list(map_windows(fit_window, rest))
    for (a, b), f in zip(spans, [first] + fits):
        if f is None:
            continue
        n_ov = max(0, end_prev - a)                                        # frames shared with the last window
        w = (np.arange(b - a) + 0.5) / max(n_ov, 1)
        w = np.clip(w, 0, 1) if n_ov else np.ones(b - a)
        w[n_ov:] = 1.0
        for i in range(b - a):
            t = a + i
            if w[i] >= 1.0:
                pose[t], trans[t], X[t], reproj[t] = f.pose[i], f.translation[i], f.keypoints3d[i], f.reprojected[i]
            else:                                                          # blend into the new window
                r0, r1 = Rotation.from_rotvec(pose[t].astype(np.float64)), Rotation.from_rotvec(f.pose[i])
                pose[t] = (r0 * Rotation.from_rotvec((r0.inv() * r1).as_rotvec() * w[i])).as_rotvec()
                trans[t] = (1 - w[i]) * trans[t] + w[i] * f.translation[i]
                X[t] = (1 - w[i]) * X[t] + w[i] * f.keypoints3d[i]
                reproj[t] = (1 - w[i]) * reproj[t] + w[i] * f.reprojected[i]
            valid[t] = valid[t] or f.valid[i]
        end_prev = b
        stats_w.append({"span": [a + track.start, b + track.start], "stage1": f.stats.get("stage1"),
                        "stage2": f.stats.get("stage2"), "seconds": f.stats.get("seconds")})
        cam = f.camera
    floor, wfc, contact = fit_floor(X.astype(np.float64), track.fps, lines=lines)
    stats = {"frames": int(T), "frames_with_data": int(valid.sum()), "camera_f_px": cam.f, "windows": stats_w,
             "window": cfg.window, "overlap": cfg.overlap, "height_m": float(height_of(body, torch.as_tensor(
                 phen[None], dtype=body.dtype, device=body.device))),
             "contact_frames": int(contact.any(-1).sum()), "seconds": time.perf_counter() - t0}
    return BodyFit(phen.astype(np.float32), pose, trans, X, reproj, valid, cam, floor, wfc, float(track.fps),
                   int(track.start), stats)


__all__ = ["Camera", "FitConfig", "BodyFit", "FitTerms", "fit_body", "fit_window", "fit_windows", "fit_floor", "geman_mcclure", "data_term",
           "shape_prior", "global_term", "global_accel_term", "ground_term", "rotation_term", "depth_term"]
