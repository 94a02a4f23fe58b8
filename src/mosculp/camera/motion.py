"""The camera's motion over a clip (the ``camera.npz`` artifact) and its estimate from the background.

:func:`estimate_motion` follows background corners (:mod:`.features`), names the cases where
the motion cannot be had (a person filling the frame, too few background corners, a cut: each
gives a one-line note and a static camera), tells a static camera from a turning one, and
otherwise fits a camera turning and zooming about its centre (:mod:`.adjust`). A camera that
also travels is fitted the same way and named ``moving``: its rotations are approximate.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Iterable

import numpy as np

from ..config import CameraConfig
from ..errors import MosculpError
from .adjust import bundle_adjust, centre_of, chained_motion, middle_frame, select
from .features import FeatureTracks, SampledPairs, sample_pairs, track_features

KINDS = ("static", "rotating", "moving")


def default_focal(image_size: tuple[int, int]) -> float:
    """The focal the fit assumes without one given: the image diagonal, px
    (:meth:`mosculp.body.fit.Camera.default`)."""
    return float(math.hypot(*image_size))


@dataclass(frozen=True)
class CameraMotion:
    """The camera of each of ``T`` frames, relative to the camera of frame ``reference``.

    - ``kind``: static, rotating (turns and/or zooms about its centre) or moving (it also travels: the
      rotation-only model's residuals are large, the rotations approximate);
    - ``rotation`` (T, 3, 3): camera_t_from_reference, ``x_cam_t = R[t] @ x_ref`` (OpenCV axes); I when static;
    - ``focal`` (T,) px and ``principal`` (cx, cy) px (the image centre), at ``image_size`` (w, h) px: the
      track's processing size;
    - ``reference``: frame (0-based within the range) whose camera is the world camera (the middle of a pan);
    - ``residual_px`` (T,): median background reprojection residual under the model, px (NaN: no corners);
    - ``shift_px`` (T,): median background motion from the previous frame, px (NaN: not measured);
    - ``notes``: one-line findings for the user;
    - ``background`` (a moving camera only, else None): the background corners the adjustment used,
      (frame (n,) int, corner (n,) int, xy (n, 2) px at ``image_size``), for the fit stage's
      estimate of the turns once the camera's travel is known (:mod:`.turns`).
    """

    kind: str
    rotation: np.ndarray
    focal: np.ndarray
    image_size: tuple[int, int]
    principal: tuple[float, float]
    reference: int
    residual_px: np.ndarray
    shift_px: np.ndarray
    notes: tuple[str, ...] = ()
    background: tuple | None = None

    def __post_init__(self):
        T = len(self.focal)
        if self.kind not in KINDS:
            raise MosculpError(f"camera kind {self.kind!r}: choose static, rotating or moving")
        if np.shape(self.rotation) != (T, 3, 3) or np.shape(self.residual_px) != (T,) or np.shape(self.shift_px) != (T,):
            raise MosculpError(f"camera motion: rotation {np.shape(self.rotation)}, residual "
                               f"{np.shape(self.residual_px)}, shift {np.shape(self.shift_px)}; wanted "
                               f"({T}, 3, 3), ({T},), ({T},) for {T} focals")
        if T and not 0 <= self.reference < T:
            raise MosculpError(f"camera reference frame {self.reference}: outside 0-{T - 1}")

    @property
    def num_frames(self) -> int:
        return len(self.focal)

    @property
    def is_static(self) -> bool:
        return self.kind == "static"

    def K(self, t: int) -> np.ndarray:
        """Frame ``t``'s intrinsics (3, 3), px."""
        return np.array([[self.focal[t], 0, self.principal[0]], [0, self.focal[t], self.principal[1]], [0, 0, 1.0]])

    def homography(self, t: int) -> np.ndarray:
        """(3, 3) frame-``t`` px -> reference px: ``K_ref R[t]^T K_t^-1``."""
        return self.K(self.reference) @ self.rotation[t].T @ np.linalg.inv(self.K(t))

    def to_reference(self, points: np.ndarray) -> np.ndarray:
        """``(T, J, 2)`` frame px -> reference px (NaN stays NaN; a point behind the reference camera is NaN)."""
        p = np.asarray(points, np.float64)
        if p.ndim != 3 or p.shape[0] != self.num_frames or p.shape[2] != 2:
            raise MosculpError(f"camera to_reference: points of shape {p.shape}; wanted ({self.num_frames}, J, 2)")
        H = np.stack([self.homography(t) for t in range(self.num_frames)])
        q = np.einsum("tij,tkj->tki", H, np.concatenate([p, np.ones(p.shape[:2] + (1,))], 2))
        w = q[..., 2:]
        return np.where(w > 1e-9, q[..., :2] / np.where(w > 1e-9, w, 1.0), np.nan)

    def angles_deg(self) -> np.ndarray:
        """(T,) each frame's rotation angle from the reference camera, degrees."""
        tr = np.clip((np.trace(self.rotation, axis1=1, axis2=2) - 1) / 2, -1.0, 1.0)
        return np.degrees(np.arccos(tr))

    @classmethod
    def static(cls, T: int, image_size: tuple[int, int], focal: float | None = None, notes: tuple[str, ...] = (),
               shift_px: np.ndarray | None = None) -> "CameraMotion":
        """The camera that does not move (the fallback): identity rotations, ``focal`` px (None: the
        image diagonal), reference the middle frame."""
        f = float(focal) if focal else default_focal(image_size)
        shift = np.zeros(T) if shift_px is None else np.asarray(shift_px, np.float64)
        return cls("static", np.tile(np.eye(3), (T, 1, 1)), np.full(T, f), tuple(int(v) for v in image_size),
                   centre_of(image_size), T // 2 if T else 0, np.zeros(T), shift, tuple(notes))

    def save(self, path, key: str = "") -> None:
        """To ``path`` (npz); ``key`` (optional) names the input it was made from (:func:`saved_key`)."""
        np.savez(path, kind=self.kind, rotation=self.rotation, focal=self.focal, image_size=np.array(self.image_size),
                 principal=np.array(self.principal), reference=self.reference, residual_px=self.residual_px,
                 shift_px=self.shift_px, notes=np.array(self.notes, dtype=str), key=key,
                 **({} if self.background is None else dict(zip(("bg_frame", "bg_track", "bg_xy"), self.background))))

    @classmethod
    def load(cls, path) -> "CameraMotion":
        with np.load(path) as z:
            return cls(str(z["kind"]), z["rotation"].astype(np.float64), z["focal"].astype(np.float64),
                       tuple(int(v) for v in z["image_size"]), tuple(float(v) for v in z["principal"]),
                       int(z["reference"]), z["residual_px"].astype(np.float64), z["shift_px"].astype(np.float64),
                       tuple(str(n) for n in z["notes"]),
                       (z["bg_frame"], z["bg_track"], z["bg_xy"].astype(np.float64)) if "bg_xy" in z.files else None)

    def summary(self, start: int = 0) -> dict:
        """The ``camera`` block of ``track.json``: kind, reference (video frame), per frame the angle from
        the reference (deg), focal, residual and shift (px; null where unmeasured), notes."""
        def nums(a, nd):
            return [None if not np.isfinite(v) else round(float(v), nd) for v in a]
        return {"kind": self.kind, "reference_frame": int(self.reference) + start,
                "image_size": list(self.image_size), "principal": [float(v) for v in self.principal],
                "angle_deg": nums(self.angles_deg(), 3), "focal_px": nums(self.focal, 1),
                "residual_px": nums(self.residual_px, 3), "shift_px": nums(self.shift_px, 3),
                "notes": list(self.notes)}


def saved_key(path) -> str | None:
    """The input key a saved camera motion was made from (None: no file, or an unreadable one)."""
    try:
        with np.load(path) as z:
            return str(z["key"]) if "key" in z else None
    except (OSError, ValueError, KeyError):
        return None


def _frames_text(frames: list[int]) -> str:
    shown = ", ".join(str(f) for f in frames[:5])
    return shown + (f" and {len(frames) - 5} more" if len(frames) > 5 else "")


def bad_case(tracks: FeatureTracks, cfg: CameraConfig, start: int = 0) -> str | None:
    """The one-line reason the motion cannot be estimated from these corners, or None: a person filling
    the frame, too few background corners (a plain wall), a cut (frames are video frame numbers)."""
    if tracks.num_frames and np.median(tracks.background) < 1.0 - cfg.fill_fraction:
        share = 100 * (1 - np.median(tracks.background))
        return f"the person fills the frame ({share:.0f}% of it in most frames): camera motion not estimated, assumed static"
    if tracks.num_frames and np.median(tracks.count) < cfg.min_features:
        return (f"too few background features to follow the camera (a plain wall? {np.median(tracks.count):.0f} "
                f"a frame, under {cfg.min_features}): camera assumed static")
    cuts = [int(t) + start for t in np.nonzero(tracks.lost)[0]]
    if cuts:
        return f"{'a cut' if len(cuts) == 1 else 'cuts'} at frame {_frames_text(cuts)}: camera motion not used, assumed static"
    return None


def is_static(tracks: FeatureTracks, cfg: CameraConfig) -> bool:
    """Whether the background moves under ``cfg.static_px`` a frame (the clip's mean) and stays within
    ``cfg.static_drift`` of the image diagonal of where it was in frame 0 (a tripod, or a phone held
    still: taiji.mp4's drifts 24 px at 1280x720 over 412 frames, 0.3 px a frame)."""
    shift = tracks.shift_px[1:]
    if not (np.isfinite(tracks.drift_px).all() and np.isfinite(shift).all()):
        return False
    return bool(len(shift) == 0 or shift.mean() < cfg.static_px)


def fit_motion(tracks: FeatureTracks, cfg: CameraConfig, focal_px: float | None = None, start: int = 0) -> CameraMotion:
    """The camera motion these followed corners show (see :func:`estimate_motion`)."""
    T, size = tracks.num_frames, tracks.image_size
    f_prior = float(focal_px) if focal_px else default_focal(size)
    shift = np.where(np.isfinite(tracks.shift_px), tracks.shift_px, np.nan)
    note = bad_case(tracks, cfg, start)
    if note or T < 2:
        return CameraMotion.static(T, size, f_prior, (note,) if note else (), shift_px=shift)
    if is_static(tracks, cfg):
        cam = CameraMotion.static(T, size, f_prior, shift_px=shift)
        return dataclasses.replace(cam, residual_px=tracks.drift_px.astype(np.float64))
    R0, f0 = chained_motion(tracks, f_prior)
    ref, extent = middle_frame(R0)
    R0 = R0 @ R0[ref].T
    f0 = f0 * (f_prior / f0[ref])
    measure = extent >= cfg.focal_min_deg
    unit = max(size) / max(1, min(max(size), cfg.max_side))
    adj = bundle_adjust(tracks, R0, f0, ref, f_prior, "measured" if measure else "assumed", unit, cfg.ba_points)
    residual = float(np.percentile(adj.residual, 75)) / unit
    notes = []
    kind = "moving" if residual > cfg.moving_px else "rotating"
    if kind == "moving":        # the parallax would run the focals away: a turning camera of the assumed focal
        adj = bundle_adjust(tracks, R0, np.full(T, f_prior), ref, f_prior, "fixed", unit, cfg.ba_points)
        notes.append(f"camera moves: results approximate (a quarter of the background is over {residual:.1f} px "
                     f"off a camera that only turns and zooms; {cfg.moving_px:g} px allowed)")
    elif not measure:
        notes.append(f"the camera turns {extent:.1f} deg, too little to measure its focal length: "
                     f"{f_prior:.0f} px assumed")
    bg = None
    if kind == "moving":
        i = select(tracks, cfg.ba_points)
        bg = (tracks.frame[i].astype(np.int32), tracks.track[i].astype(np.int32), tracks.xy[i].astype(np.float32))
    return CameraMotion(kind, adj.rotation, adj.focal, tuple(size), centre_of(size), ref, adj.per_frame(T),
                        shift, tuple(notes), bg)


#: the sampled check (:func:`sampled_motion`) measures the pair ending at every this-many-th frame ...
SAMPLE_EVERY = 8
#: ... at least this many pairs ...
SAMPLE_PAIRS = 8
#: ... and names the camera static, without the whole estimate, when the sampled background moves
#: under this share of ``static_px`` a frame on average (the whole estimate decides the rest)
SAMPLE_MARGIN = 0.5


def sampled_static(s: SampledPairs, cfg: CameraConfig, image_size: tuple[int, int],
                   focal_px: float | None = None) -> CameraMotion | None:
    """The static camera when the sampled pairs leave no doubt of it, else None: enough pairs, each
    followed (frame 0's corners too, within ``static_drift``), enough background corners on a
    background the person does not fill, and a mean motion under ``SAMPLE_MARGIN * static_px``. Its
    ``shift_px`` and ``residual_px`` (frame 0's corners' drift) are NaN where not sampled."""
    m = s.measured
    if m.sum() < SAMPLE_PAIRS:
        return None
    shift, drift = s.shift_px[m], s.drift_px[m]
    if not (np.isfinite(shift).all() and np.isfinite(drift).all()):
        return None
    if np.median(s.count[m]) < cfg.min_features or np.median(s.background[m]) < 1.0 - cfg.fill_fraction:
        return None
    if shift.mean() >= SAMPLE_MARGIN * cfg.static_px:
        return None
    first = np.arange(len(m)) == 0
    cam = CameraMotion.static(len(m), image_size, focal_px, shift_px=np.where(first, 0.0, s.shift_px))
    return dataclasses.replace(cam, residual_px=np.where(first, 0.0, s.drift_px))


def sampled_motion(frames: Iterable[np.ndarray], mask_of, num_frames: int, image_size: tuple[int, int],
                   config: CameraConfig, progress=None, *, focal_px: float | None = None) -> CameraMotion | None:
    """The static camera from a sample of frame pairs (:func:`~.features.sample_pairs`, every
    ``SAMPLE_EVERY``-th), a third of :func:`estimate_motion`'s cost on a static clip (taiji's 240
    frames: 1.7 s against 5.4 s), or None when the sample leaves a doubt, or the clip of
    ``num_frames`` has too few pairs to sample (then :func:`estimate_motion` decides). ``frames``
    and ``progress`` as there; ``mask_of(t)``: frame ``t``'s person mask or None."""
    if config.mode == "static" or num_frames < SAMPLE_EVERY * SAMPLE_PAIRS + 1:
        return None
    s = sample_pairs(frames, mask_of, image_size, config, SAMPLE_EVERY, progress)
    return sampled_static(s, config, image_size, focal_px)


def estimate_motion(frames: Iterable[np.ndarray], masks: Iterable | None, image_size: tuple[int, int], fps: float,
                    config: CameraConfig, progress=None, *, focal_px: float | None = None,
                    start: int = 0) -> CameraMotion:
    """The camera's rotation and zoom over ``frames`` ((H, W, 3) RGB or (H, W) uint8, any size of
    ``image_size``'s aspect) from the background outside the person's ``masks`` (per frame a bool mask of
    any size, or None; None: no person), expressed at ``image_size`` (w, h) px.

    ``focal_px``: the focal assumed when the turn is too small to measure it (None: the image diagonal,
    the fit's default); ``start``: the first frame's number in the video (for the notes); ``fps`` is
    the clip's rate (frames/s). ``config.mode`` static: no estimate, the frames are only counted.
    """
    if fps <= 0:
        raise MosculpError(f"camera motion: fps {fps}; give a positive frame rate")
    if config.mode == "static":
        return CameraMotion.static(sum(1 for _ in frames), image_size, focal_px)
    tracks = track_features(frames, masks, image_size, config, progress)
    return fit_motion(tracks, config, focal_px, start)
