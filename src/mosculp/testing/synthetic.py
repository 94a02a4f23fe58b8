"""Synthetic BlazePose detections from motion capture, with known ground truth.

Two halves:

- **mocap -> 2D truth**: ``mocap_clip(path)`` reads a joints ``.npz`` (see
  ``shared/data/README.md``), maps its skeleton to the 33 BlazePose joints
  (``blazepose_from_mocap``), resamples it to video rate (``resample``) and
  films it with a virtual pinhole camera that dollies along with the person
  (``project_tracking_camera``).
- **2D truth -> detections**: ``synth_detections(joints_2d, ...)`` builds the
  per-frame heatmap logits the landmark model would give, on a MediaPipe-like
  square crop that follows the person, with localisation noise, dropped
  joints, spurious second peaks and injected left/right swaps.

The blob's shape was calibrated on real BlazePose heatmaps (60 frames of
``clips/dance_studio.mp4``): below the peak logit (median 1-5), the logit
falls by about ``d**2`` for ``d < 2`` cells and then by about 4 per cell,
i.e. a logit-space Gaussian of sigma ~0.7 cells with a linear tail. Its
probability map ``sigmoid(logit)`` is flat-topped, with a half-maximum
radius of ~1.8 cells (it looks like a ~1.5-cell Gaussian).

Last, ``swapped_pairs`` scores an estimate's left/right swaps against that truth.

Only numpy and scipy; all functions are pure given their ``rng``.
"""
from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.ndimage import gaussian_filter, gaussian_filter1d

from mosculp.keypoints.blazepose import PersonROI
from mosculp.keypoints.detections import CROP_SIZE, HEATMAP_SIZE, Detections, heatmap_to_image
from mosculp.keypoints.skeleton import FLIP, JOINT, LR_PAIRS, NUM_JOINTS, SWAP_GROUPS

#: BlazePose joints that are real mocap joints (plus the nose, a rigid offset
#: from the mocap head): the only ones scored.
EVAL_JOINT_NAMES: tuple[str, ...] = (
    "nose", "left_shoulder", "right_shoulder", "left_elbow", "right_elbow", "left_wrist", "right_wrist",
    "left_hip", "right_hip", "left_knee", "right_knee", "left_ankle", "right_ankle",
)
EVAL_JOINTS: tuple[int, ...] = tuple(JOINT[n] for n in EVAL_JOINT_NAMES)
#: Arm and leg left/right pairs among the scored joints (for counting swaps).
EVAL_PAIRS: tuple[tuple[int, int], ...] = tuple(p for p in LR_PAIRS if p[0] in EVAL_JOINTS and p[0] >= 11)

#: Injected swap kinds: which SWAP_GROUPS each swaps ("body" = all of them).
SWAP_KINDS: dict[str, tuple[str, ...]] = {"arms": ("arms",), "legs": ("legs",), "face": ("face",),
                                          "body": tuple(SWAP_GROUPS)}
SWAP_KIND_P: dict[str, float] = {"arms": 0.35, "legs": 0.35, "face": 0.1, "body": 0.2}
SWAP_RUN_P: tuple[float, ...] = (0.5, 0.3, 0.2)  # run of 1, 2, 3 frames


# ----------------------------------------------------------------------------- mocap


@dataclass
class Mocap:
    """Joint positions of one mocap clip: ``joints (T, J, 3)`` in the file's units and axes."""

    joints: np.ndarray
    names: tuple[str, ...]
    parents: np.ndarray
    fps: float


def load_mocap(path: str | Path) -> Mocap:
    """Read a ``joints/*.npz`` file (keys ``joints``, ``names``, ``parents``, ``fps`` or ``frame_time``)."""
    with np.load(path) as z:
        fps = float(z["fps"]) if "fps" in z.files else 1.0 / float(z["frame_time"])
        return Mocap(z["joints"].astype(np.float64), tuple(str(n) for n in z["names"]),
                     z["parents"].astype(int), fps)


_SIDE = re.compile(r"^(left|right|l|r)_?(.+)$", re.IGNORECASE)


def _parse(name: str) -> tuple[str, str]:
    """``(side, base)``: side ``'left'``/``'right'``/``''``; base lower-case without ``_``.

    ``'right_upper_arm' -> ('right', 'upperarm')``, ``'LeftToe_end' -> ('left', 'toeend')``,
    ``'lhand' -> ('left', 'hand')``, ``'Head_end' -> ('', 'headend')``.
    """
    base = name.lower()
    m = _SIDE.match(name)
    side = ""
    if m and m.group(2).lower().replace("_", "") in _SIDED_BASES:
        side = "left" if m.group(1).lower().startswith("l") else "right"
        base = m.group(2).lower()
    return side, base.replace("_", "")


# Base names, by priority, that name each joint across the AMP / CMU-BVH / fairmotion conventions.
_ALIASES: dict[str, tuple[str, ...]] = {
    "elbow": ("elbow", "lowerarm", "forearm"),
    "wrist": ("wrist", "hand"),
    "knee": ("knee", "shin", "leg"),
    "ankle": ("ankle", "foot"),
    "toe": ("toe", "toebase"),
    "toe_end": ("toeend", "toebaseend"),
}
_SIDED_BASES = {b for v in _ALIASES.values() for b in v}


def _find(names: tuple[str, ...], side: str, key: str) -> int | None:
    parsed = [_parse(n) for n in names]
    for alias in _ALIASES[key]:
        for i, (s, b) in enumerate(parsed):
            if s == side and b == alias:
                return i
    return None


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-9)


def _up_rotation(axis: int, sign: float) -> np.ndarray:
    """``(3, 3)`` proper rotation taking world axis ``sign * e_axis`` to ``+z``."""
    z = np.zeros(3); z[axis] = sign
    x = np.zeros(3); x[(axis + 1) % 3] = 1.0
    y = np.cross(z, x)
    return np.stack([x, y, z])  # rows: new x, y, z in old coordinates; det = +1


def _skeleton_joints(mocap: Mocap) -> tuple[dict[tuple[str, str], int | None], int, int | None]:
    """Mocap joint indices: ``{(side, key): index}`` for the limbs, then the head and head-end.

    Shoulder = parent of the elbow and hip = parent of the knee, so clavicle and hip-root
    joints are skipped whatever their names; toes may be None, the other limbs may not.
    """
    names, par = mocap.names, mocap.parents
    idx = {}
    for side in ("left", "right"):
        for key in ("elbow", "wrist", "knee", "ankle", "toe", "toe_end"):
            idx[side, key] = _find(names, side, key)
        for key in ("elbow", "wrist", "knee", "ankle"):
            if idx[side, key] is None:
                raise ValueError(f"mocap skeleton has no {side} {key} among {names}")
        idx[side, "shoulder"] = int(par[idx[side, "elbow"]])
        idx[side, "hip"] = int(par[idx[side, "knee"]])
    base = [_parse(n)[1] for n in names]
    if "head" not in base:
        raise ValueError(f"mocap skeleton has no head joint among {names}")
    head = base.index("head")
    head_end = base.index("headend") if "headend" in base else None
    return idx, head, head_end


def _upright_metres(x: np.ndarray, idx: dict, head: int, leg_length_m: float) -> np.ndarray:
    """Mocap joints ``(T, J, 3)`` turned so ankles-to-head is ``+z``, scaled so the mean leg
    (hip-knee-ankle, first frame) is ``leg_length_m`` metres."""
    ankles = (x[:, idx["left", "ankle"]] + x[:, idx["right", "ankle"]]) / 2
    rise = np.mean(x[:, head] - ankles, axis=0)
    axis = int(np.argmax(np.abs(rise)))
    x = x @ _up_rotation(axis, float(np.sign(rise[axis]))).T
    leg = np.mean([np.linalg.norm(x[0, idx[s, "hip"]] - x[0, idx[s, "knee"]])
                   + np.linalg.norm(x[0, idx[s, "knee"]] - x[0, idx[s, "ankle"]]) for s in ("left", "right")])
    return x * (leg_length_m / leg)


# Face points (forward, left, up) metres from the head centre; mirrored for the right side.
_FACE = {"nose": (0.10, 0.0, -0.01), "eye_inner": (0.085, 0.015, 0.03), "eye": (0.08, 0.032, 0.03),
         "eye_outer": (0.07, 0.048, 0.03), "ear": (0.0, 0.075, 0.0), "mouth": (0.085, 0.025, -0.05)}


def _add_face(out: np.ndarray, x: np.ndarray, head: int, head_end: int | None, parents: np.ndarray,
              body_fwd: np.ndarray) -> None:
    """Fill the face joints of ``out (T, 33, 3)`` in place: rigid offsets in a head frame.

    The frame sits at the head centre (midpoint of head and head-end joints, or 0.175 m above
    the neck-base head joint), up along the neck, forward from ``body_fwd (T, 3)``.
    """
    neck_up = _unit(x[:, head] - x[:, parents[head]])
    centre = (x[:, head] + x[:, head_end]) / 2 if head_end is not None else x[:, head] + 0.175 * neck_up
    u = neck_up
    f = _unit(body_fwd - (body_fwd * u).sum(-1, keepdims=True) * u)
    lft = np.cross(u, f)
    for part, (a, b, c) in _FACE.items():
        if part == "nose":
            out[:, JOINT["nose"]] = centre + a * f + c * u
            continue
        for s, sgn in (("left", 1.0), ("right", -1.0)):
            name = f"mouth_{s}" if part == "mouth" else f"{s}_{part}"
            out[:, JOINT[name]] = centre + a * f + sgn * b * lft + c * u


def _add_hands_and_feet(out: np.ndarray, x: np.ndarray, idx: dict, body_fwd: np.ndarray) -> None:
    """Fill the hand and foot joints of ``out (T, 33, 3)`` in place from its wrists and ankles.

    Hands are offsets along the forearm; heels and foot tips come from the ankle and toe
    joints, or from the body's facing ``body_fwd (T, 3)`` when the skeleton has no toes.
    """
    up = np.array([0.0, 0.0, 1.0])
    p = lambda n: out[:, JOINT[n]]  # noqa: E731
    for s in ("left", "right"):
        # Hand: along the forearm, the thumb towards the body's front (arms-down rest pose).
        w, e = p(f"{s}_wrist"), p(f"{s}_elbow")
        d = _unit(w - e)
        perp = lambda v: v - (v * d).sum(-1, keepdims=True) * d  # noqa: E731
        # Forward when the arm hangs, up when it points forward: never degenerate for long.
        side = _unit(perp(body_fwd) + 0.5 * perp(np.broadcast_to(up, d.shape)))
        out[:, JOINT[f"{s}_thumb"]] = w + 0.03 * d + 0.035 * side
        out[:, JOINT[f"{s}_index"]] = w + 0.085 * d + 0.02 * side
        out[:, JOINT[f"{s}_pinky"]] = w + 0.075 * d - 0.025 * side
        # Foot: heel behind and below the ankle, index at the toe tip.
        a = p(f"{s}_ankle")
        tip = idx[s, "toe_end"] if idx[s, "toe_end"] is not None else idx[s, "toe"]
        if tip is not None:
            fd = _unit(x[:, tip] - a)
            out[:, JOINT[f"{s}_foot_index"]] = x[:, tip]
        else:
            fd = body_fwd
            out[:, JOINT[f"{s}_foot_index"]] = a + 0.15 * fd - 0.06 * up
        out[:, JOINT[f"{s}_heel"]] = a - 0.05 * fd - 0.06 * up


def blazepose_from_mocap(mocap: Mocap, leg_length_m: float = 0.85) -> np.ndarray:
    """The 33 BlazePose joints ``(T, 33, 3)``, metres, z up, from a mocap skeleton.

    Shoulders, elbows, wrists, hips, knees and ankles are mocap joints
    (shoulder = parent of the elbow, hip = parent of the knee, so clavicle
    and hip-root joints are skipped whatever their names). The face is a
    rigid offset from the head centre (midpoint of head and head-end joints,
    or 0.175 m above the neck-base head joint), oriented by the neck and the
    shoulder line; hands are offsets along the forearm; heels and foot tips
    come from the ankle and toe joints (or the body's facing when there are
    none). The up axis is the one from ankles to head; the scale makes the
    mean leg (hip-knee-ankle) ``leg_length_m`` long, so files in any unit work.
    """
    idx, head, head_end = _skeleton_joints(mocap)
    x = _upright_metres(mocap.joints, idx, head, leg_length_m)
    out = np.zeros((len(x), NUM_JOINTS, 3))
    for s in ("left", "right"):
        for key in ("shoulder", "elbow", "wrist", "hip", "knee", "ankle"):
            out[:, JOINT[f"{s}_{key}"]] = x[:, idx[s, key]]
    p = lambda n: out[:, JOINT[n]]  # noqa: E731
    left = (p("left_shoulder") - p("right_shoulder")) + (p("left_hip") - p("right_hip"))
    body_fwd = _unit(np.cross(left, np.array([0.0, 0.0, 1.0])))  # facing, horizontal (left x up = forward)
    _add_face(out, x, head, head_end, mocap.parents, body_fwd)
    _add_hands_and_feet(out, x, idx, body_fwd)
    return out


def resample(x: np.ndarray, fps_in: float, fps_out: float) -> np.ndarray:
    """Linear resampling over time of ``(T, ...)`` from ``fps_in`` to ``fps_out`` (frames start at t=0)."""
    t_in = np.arange(len(x)) / fps_in
    t_out = np.arange(int(np.floor(t_in[-1] * fps_out)) + 1) / fps_out
    flat = x.reshape(len(x), -1)
    out = np.stack([np.interp(t_out, t_in, flat[:, k]) for k in range(flat.shape[1])], 1)
    return out.reshape((len(t_out),) + x.shape[1:])


def project_tracking_camera(points: np.ndarray, fps: float, image_size: tuple[int, int] = (1280, 720),
                            focal_px: float = 1000.0, height_frac: float = 0.6, azimuth_deg: float = 45.0,
                            follow_s: float = 0.5) -> np.ndarray:
    """Film ``points (T, N, 3)`` (metres, z up, BlazePose order) with a level pinhole camera: ``(T, N, 2)`` px.

    The camera looks horizontally at the person from ``azimuth_deg`` off
    their mean facing (0: frontal, 90: their left side), at the distance
    that makes a standing person ``height_frac`` of the image height (~4 m
    for 1280x720, f = 1000 px), at the height of the body's median centre.
    It dollies along with the hips' ground position smoothed over
    ``follow_s`` seconds, so travelling clips stay in frame while the
    person's own speed changes still show.
    """
    w, h = image_size
    up = np.array([0.0, 0.0, 1.0])
    extent = points[..., 2].max(1) - points[..., 2].min(1)
    stature = float(np.percentile(extent, 90))
    dist = focal_px * stature / (height_frac * h)
    hips = (points[:, JOINT["left_hip"]] + points[:, JOINT["right_hip"]]) / 2
    left = (points[:, JOINT["left_shoulder"]] - points[:, JOINT["right_shoulder"]]
            + points[:, JOINT["left_hip"]] - points[:, JOINT["right_hip"]])
    facing = _unit(np.cross(left, up)).sum(0)
    phi = np.arctan2(facing[1], facing[0]) + np.radians(azimuth_deg)
    to_cam = np.array([np.cos(phi), np.sin(phi), 0.0])
    view, right = -to_cam, np.cross(-to_cam, up)
    track = gaussian_filter1d(hips, follow_s * fps, axis=0, mode="nearest") if len(hips) > 1 else hips
    cam = track + dist * to_cam
    cam[:, 2] = float(np.median(points[..., 2].mean(1)))
    rel = points - cam[:, None, :]
    depth = rel @ view
    return np.stack([w / 2 + focal_px * (rel @ right) / depth, h / 2 - focal_px * (rel @ up) / depth], -1)


def trim_jumps(points: np.ndarray, fps: float, max_speed: float = 10.0) -> np.ndarray:
    """Drop leading / trailing frames of ``(T, N, 3)`` metres from which some joint jumps faster
    than ``max_speed`` m/s (a rest pose stored as the first frame of a BVH, say)."""
    speed = np.linalg.norm(np.diff(points, axis=0), axis=-1).max(1) * fps  # (T-1,)
    a, b = 0, len(points)
    while b - a > 2 and speed[a] > max_speed:
        a += 1
    while b - a > 2 and speed[b - 2] > max_speed:
        b -= 1
    return points[a:b]


def mocap_clip(path: str | Path, fps: float = 30.0, image_size: tuple[int, int] = (1280, 720),
               **camera) -> np.ndarray:
    """``(T, 33, 2)`` px ground-truth BlazePose joints of a mocap file, filmed at ``fps``."""
    m = load_mocap(path)
    pts = resample(trim_jumps(blazepose_from_mocap(m), m.fps), m.fps, fps)
    return project_tracking_camera(pts, fps, image_size, **camera)


# ----------------------------------------------------------------------------- detections


def _roi(joints: np.ndarray, rng: np.random.Generator, scale: float = 1.25) -> PersonROI:
    """MediaPipe-like ROI from ``(33, 2)`` px: centre at the hips, side ``scale * 2 * radius``,
    rotated by the hips-to-shoulders lean; small jitter as from noisy previous landmarks."""
    hips = (joints[JOINT["left_hip"]] + joints[JOINT["right_hip"]]) / 2
    shoulders = (joints[JOINT["left_shoulder"]] + joints[JOINT["right_shoulder"]]) / 2
    radius = np.linalg.norm(joints - hips, axis=1).max()
    side = 2 * radius * scale * (1 + rng.normal(0, 0.02))
    centre = hips + rng.normal(0, 0.01 * side, 2)
    d = shoulders - hips
    lean = np.arctan2(d[0], -d[1])  # 0 when upright; image y points down
    return PersonROI(float(centre[0]), float(centre[1]), float(side), float(lean + rng.normal(0, np.radians(1))))


def _profile(d: np.ndarray, sigma: float, knee: float = 2.0) -> np.ndarray:
    """Logit drop at ``d`` cells from a blob centre: ``d^2 / 2 sigma^2``, linear beyond ``knee``."""
    k2 = knee * knee / (2 * sigma * sigma)
    slope = knee / (sigma * sigma)
    return np.where(d < knee, d * d / (2 * sigma * sigma), k2 + (d - knee) * slope)


def _swap_events(t_n: int, frac: float, rng: np.random.Generator) -> list[tuple[int, int, str]]:
    """Non-overlapping ``(start, length, kind)`` runs covering about ``frac`` of ``t_n`` frames."""
    target = int(round(frac * t_n))
    busy = np.zeros(t_n + 2, bool)  # padded: runs keep a free frame between them
    events, covered = [], 0
    kinds, kp = list(SWAP_KIND_P), np.array(list(SWAP_KIND_P.values()))
    for _ in range(100 * max(target, 1)):
        if covered >= target:
            break
        n = int(rng.choice(len(SWAP_RUN_P), p=SWAP_RUN_P)) + 1
        n = min(n, target - covered, t_n)
        s = int(rng.integers(0, t_n - n + 1))
        if busy[s:s + n + 2].any():
            continue
        busy[s:s + n + 2] = True
        events.append((s, n, kinds[int(rng.choice(len(kinds), p=kp / kp.sum()))]))
        covered += n
    return sorted(events)


_PATCH = 11  # patch radius (cells): a wide bump reaches the -20 floor within ~10 cells


def _patches(centre: np.ndarray, height: np.ndarray, widen: np.ndarray, sigma: float,
             rng: np.random.Generator, noise: float):
    """Logit patches of blobs at ``centre (F, K, 2)`` heatmap coords with peak ``height (F, K)``,
    spatially widened by ``widen (F, K)``, plus smooth noise of std ``noise`` logits.

    Returns ``rows, cols (F, K, P, P) int`` (may lie off the grid) and ``logit (F, K, P, P)``.
    """
    k = np.arange(-_PATCH, _PATCH + 1)
    base = np.floor(centre).astype(int)  # the cell holding the centre
    cols = base[..., 0, None, None] + k[None, :]
    rows = base[..., 1, None, None] + k[:, None]
    rows, cols = np.broadcast_arrays(rows, cols)
    d = np.hypot(cols + 0.5 - centre[..., 0, None, None], rows + 0.5 - centre[..., 1, None, None])
    logit = height[..., None, None] - _profile(d / widen[..., None, None], sigma)
    field = gaussian_filter(rng.normal(0, 1, logit.shape), (0, 0, 1.0, 1.0))
    field *= noise / max(float(field.std()), 1e-9)
    return rows, cols, (logit + field).astype(np.float32)


def _scatter_max(grid: np.ndarray, rows, cols, logit, channel, frames=None) -> None:
    """``grid[f, r, c, channel] = max(grid, logit)`` for the on-grid cells of the patches (in place).

    ``grid (F, 64, 64, 33)``; patches ``(F', K, P, P)``; ``channel (F', K)``; ``frames (F',)``
    the grid frame of each patch row (default ``0..F'-1``).
    """
    n = grid.shape[1]
    f = np.arange(len(rows)) if frames is None else frames
    f = np.broadcast_to(f[:, None, None, None], rows.shape)
    ch = np.broadcast_to(channel[:, :, None, None], rows.shape)
    ok = (rows >= 0) & (rows < n) & (cols >= 0) & (cols < n)
    np.maximum.at(grid, (f[ok], rows[ok], cols[ok], ch[ok]), logit[ok])


def _crop_frames(joints_2d: np.ndarray, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Each frame's crop, placed from the previous frame's joints ``(T, 33, 2)`` px (as MediaPipe tracks).

    Returns ``crop_to_image (T, 2, 3) float32``, ``heat_to_image (T, 2, 3)`` (heatmap cells to
    image px) and the cell size ``(T,)`` px.
    """
    rois = [_roi(joints_2d[max(t - 1, 0)], rng) for t in range(len(joints_2d))]
    crop_to_image = np.stack([r.crop_to_image() for r in rois]).astype(np.float32)
    return crop_to_image, heatmap_to_image(crop_to_image), np.array([r.size for r in rois]) / HEATMAP_SIZE


@dataclass
class _Blobs:
    """Where each joint's blobs go (image px) and how high they peak (logits); all ``(T, 33, ...)``."""

    centres: np.ndarray      # (T, 33, 2) the joint's blob, with localisation noise
    peak: np.ndarray         # (T, 33) its peak logit
    dropped: np.ndarray      # (T, 33) bool: the blob is missing, a weak bump at ``bump`` instead
    bump: np.ndarray         # (T, 33, 2)
    spurious: np.ndarray     # (T, 33) bool: a second blob at ``second``
    second: np.ndarray       # (T, 33, 2)
    second_peak: np.ndarray  # (T, 33)


def _blob_places(joints_2d: np.ndarray, cell_px: np.ndarray, noise_px: float, peak_logit: tuple[float, float],
                 max_logit: float, drop: float, spurious: float, rng: np.random.Generator) -> _Blobs:
    """Blob places and heights for true joints ``(T, 33, 2)`` px (see :func:`synth_detections`)."""
    t_n = len(joints_2d)
    centres = joints_2d + rng.normal(0, noise_px, joints_2d.shape)
    peak = np.clip(rng.normal(*peak_logit, (t_n, NUM_JOINTS)), 0.5, max_logit)
    dropped = rng.random((t_n, NUM_JOINTS)) < drop
    spur = (rng.random((t_n, NUM_JOINTS)) < spurious) & ~dropped

    # Dropped: a weak, wide bump displaced by ~2 cells.
    bump = centres + rng.normal(0, 2.0, joints_2d.shape) * cell_px[:, None, None]
    # Spurious: half at the mirror joint, half at a random place within the person's radius.
    flip = np.array(FLIP)
    hips = (joints_2d[:, JOINT["left_hip"]] + joints_2d[:, JOINT["right_hip"]]) / 2
    radius = np.linalg.norm(joints_2d - hips[:, None], axis=2).max(1)
    ang = rng.uniform(0, 2 * np.pi, (t_n, NUM_JOINTS))
    rad = np.sqrt(rng.random((t_n, NUM_JOINTS))) * radius[:, None]
    elsewhere = hips[:, None] + np.stack([np.cos(ang), np.sin(ang)], -1) * rad[..., None]
    mirror = joints_2d[:, flip] + rng.normal(0, noise_px, joints_2d.shape)
    second = np.where((rng.random((t_n, NUM_JOINTS)) < 0.5)[..., None], mirror, elsewhere)
    second_peak = np.clip(peak + rng.uniform(-1.5, 1.0, (t_n, NUM_JOINTS)), 0.5, max_logit)
    return _Blobs(centres, peak, dropped, bump, spur, second, second_peak)


def _swap_channels(t_n: int, swap_frac: float,
                   rng: np.random.Generator) -> tuple[list[tuple[int, int, str]], np.ndarray, np.ndarray]:
    """Injected left/right swaps: ``events``, ``swapped (T, 3) bool`` per SWAP_GROUP and
    ``channel (T, 33) int``, the heatmap channel that shows joint j's blob at frame t."""
    events = _swap_events(t_n, swap_frac, rng)
    group_names = list(SWAP_GROUPS)
    swapped = np.zeros((t_n, len(group_names)), bool)
    for s, k, kind in events:
        for g in SWAP_KINDS[kind]:
            swapped[s:s + k, group_names.index(g)] = True
    # A swap is its own inverse, so joint j also reads channel[t, j].
    channel = np.tile(np.arange(NUM_JOINTS), (t_n, 1))
    for g, pairs in enumerate(SWAP_GROUPS.values()):
        for l, r in pairs:
            sw = swapped[:, g]
            channel[sw, l], channel[sw, r] = r, l
    return events, swapped, channel


def _draw_heatmaps(heat_to_image: np.ndarray, blobs: _Blobs, channel: np.ndarray, blob_sigma: float,
                   background_noise: float, logit_range: tuple[float, float], chunk: int,
                   rng: np.random.Generator) -> np.ndarray:
    """The logit heatmaps ``(T, 64, 64, 33) float16`` of ``blobs``, ``chunk`` frames at a time.

    Blobs are drawn on patches around their centres (beyond ~10 cells every logit is at the
    floor) and max-combined into a floor-valued grid, then clipped to ``logit_range``.
    """
    t_n, n = len(channel), HEATMAP_SIZE
    inv = np.linalg.inv(heat_to_image[:, :, :2])  # (T, 2, 2) image -> heatmap (linear part)

    def to_heat(p):  # (T, K, 2) image px -> heatmap coords
        return np.einsum("tij,tkj->tki", inv, p - heat_to_image[:, None, :, 2])

    c_true, c_bump, c_second = to_heat(blobs.centres), to_heat(blobs.bump), to_heat(blobs.second)
    lo, hi = logit_range
    height = np.where(blobs.dropped, rng.uniform(-6, -3, (t_n, NUM_JOINTS)), blobs.peak)
    heat = np.empty((t_n, n, n, NUM_JOINTS), np.float16)
    for a in range(0, t_n, chunk):
        b = min(a + chunk, t_n)
        grid = np.full((b - a, n, n, NUM_JOINTS), lo, np.float32)
        main = _patches(np.where(blobs.dropped[a:b, :, None], c_bump[a:b], c_true[a:b]), height[a:b],
                        np.where(blobs.dropped[a:b], 2.0, 1.0), blob_sigma, rng, background_noise)
        _scatter_max(grid, *main, channel[a:b])
        t_s, j_s = np.nonzero(blobs.spurious[a:b])
        if t_s.size:
            extra = _patches(c_second[a:b][t_s, j_s][:, None], blobs.second_peak[a:b][t_s, j_s][:, None],
                             np.ones((t_s.size, 1)), blob_sigma, rng, background_noise)
            _scatter_max(grid, *extra, channel[a:b][t_s, j_s][:, None], frames=t_s)
        heat[a:b] = np.clip(grid, lo, hi).astype(np.float16)
    return heat


def _argmax_landmarks(heat: np.ndarray, heat_to_image: np.ndarray) -> np.ndarray:
    """Landmarks ``(T, 33, 5) float32``: each heatmap's argmax cell centre in image px (x, y; z 0)
    and its probability as visibility and presence."""
    t_n, n = len(heat), heat.shape[1]
    flat = heat.reshape(t_n, n * n, NUM_JOINTS)
    idx = flat.argmax(1)
    best = np.take_along_axis(flat, idx[:, None], 1)[:, 0].astype(np.float32)
    r_, c_ = np.divmod(idx, n)
    hc = np.stack([c_ + 0.5, r_ + 0.5], -1)
    lm = np.zeros((t_n, NUM_JOINTS, 5), np.float32)
    lm[..., :2] = np.einsum("tij,tkj->tki", heat_to_image[:, :, :2], hc) + heat_to_image[:, None, :, 2]
    lm[..., 3] = lm[..., 4] = 1.0 / (1.0 + np.exp(-best))
    return lm


def synth_detections(joints_2d: np.ndarray, image_size: tuple[int, int] = (1280, 720), fps: float = 30.0,
                     rng: np.random.Generator | None = None, noise: float = 3.0, drop: float = 0.05,
                     spurious: float = 0.03, swap_frac: float = 0.05, blob_sigma: float = 0.7,
                     peak_logit: tuple[float, float] = (2.8, 0.8), background_noise: float = 0.7,
                     logit_range: tuple[float, float] = (-20.0, 4.0), chunk: int = 64,
                     ) -> tuple[Detections, dict]:
    """BlazePose-like detections of a person whose true joints are ``joints_2d (T, 33, 2)`` image px.

    Per frame: a square crop around the person (from the previous frame's
    joints, as MediaPipe's tracking), and per joint a logit blob on the
    64x64 grid (``blob_sigma`` cells, see the module docstring) whose centre
    carries Gaussian localisation noise of ``noise`` px (given for a 720-px
    high image; scaled with the height), peak logit ~ N(``peak_logit``),
    plus smooth background noise (``background_noise`` logits), clipped to
    ``logit_range``. Then:

    - ``drop``: fraction of joint-frames whose blob is missing; a weak, wide
      bump (peak logit -6..-3) sits somewhere near the joint instead;
    - ``spurious``: fraction with a second blob of similar height, half at
      the mirror joint's place, half elsewhere inside the person's radius;
    - ``swap_frac``: fraction of frames whose left/right heatmap channels are
      swapped, for one SWAP_GROUP or the whole body, in runs of 1-3 frames.

    The mask is empty (zeros), every frame is present with score 1, and the
    landmarks are the heatmap argmax cells mapped to the image.

    Returns ``(detections, info)``; ``info`` holds ``truth (T, 33, 2)`` px,
    ``centres (T, 33, 2)`` px (noisy blob centres, the labelled joint's),
    ``dropped``/``spurious (T, 33) bool`` (by joint, before swapping),
    ``swapped (T, 3) bool`` per SWAP_GROUP (face, arms, legs),
    ``events`` ``[(start, length, kind)]`` and ``channel (T, 33) int``
    (heatmap channel that holds joint j's blob at frame t).
    """
    rng = rng if rng is not None else np.random.default_rng(0)
    joints_2d = np.asarray(joints_2d, np.float64)
    t_n = len(joints_2d)
    if joints_2d.shape != (t_n, NUM_JOINTS, 2):
        raise ValueError(f"joints_2d must be (T, {NUM_JOINTS}, 2) px, got {joints_2d.shape}")
    w, h = image_size
    # The draws keep one order (crops, blobs, swaps, heights, patches): a seed gives the same clip.
    crop_to_image, heat_to_image, cell_px = _crop_frames(joints_2d, rng)
    blobs = _blob_places(joints_2d, cell_px, noise * h / 720.0, peak_logit, logit_range[1], drop, spurious, rng)
    events, swapped, channel = _swap_channels(t_n, swap_frac, rng)
    heat = _draw_heatmaps(heat_to_image, blobs, channel, blob_sigma, background_noise, logit_range, chunk, rng)
    det = Detections(
        landmarks=_argmax_landmarks(heat, heat_to_image), heatmaps=heat, crop_to_image=crop_to_image,
        mask=np.zeros((t_n, CROP_SIZE, CROP_SIZE), np.uint8), present=np.ones(t_n, bool),
        score=np.ones(t_n, np.float32), image_size=(int(w), int(h)), fps=float(fps),
    )
    info = {"truth": joints_2d, "centres": blobs.centres, "dropped": blobs.dropped, "spurious": blobs.spurious,
            "swapped": swapped, "events": events, "channel": channel, "cell_px": cell_px}
    return det, info



# ----------------------------------------------------------------------------- scoring


def swapped_pairs(est: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """``(T, P) bool``: for each of EVAL_PAIRS, the estimate is nearer the mirrored truth:
    ``|L - R*| + |R - L*| < |L - L*| + |R - R*|``."""
    li, ri = [p[0] for p in EVAL_PAIRS], [p[1] for p in EVAL_PAIRS]
    d = lambda a, b: np.linalg.norm(est[:, a] - truth[:, b], axis=-1)  # noqa: E731
    return d(li, ri) + d(ri, li) < d(li, li) + d(ri, ri)
