"""Limb depth as an explicit choice (issue 22, point 3).

A monocular fit sees each limb segment's 2D projection and length, not the sign of its depth:
the distal joint reflected through the plane that contains the parent joint and faces the
camera (:func:`mirror_point`: the other point of its camera ray at the bone's length from the
parent) projects to the same pixel. Each limb is a chain of two segments (shoulder - elbow -
wrist, hip - knee - ankle), so it has 4 depth hypotheses per frame (:func:`chain_states`):
state ``2 a + b`` with ``a`` = the middle joint mirrored about the root joint, ``b`` = the end
joint's depth relative to the middle joint mirrored. State 0 is the fit's own.

The choice over time is a Viterbi per chain (:func:`choose`) whose unary costs are the cues
measured per frame and state, in the fit's loss units:

- ``prior``: the body model's pose prior and joint limits, and its interpenetration, of the
  hypothesis re-fitted with its joints as a target (the fit does that; see
  :func:`mosculp.body.fit.fit_body` with ``FitConfig.limb_depth``);
- ``blazepose``: disagreement with the sign of BlazePose's own relative depth
  (:func:`blazepose_cost`);
- ``occlusion``: a joint seen over the torso in 2D with a low BlazePose visibility should be
  behind it, one with a high visibility in front (:func:`occlusion_cost`);
- ``crossing``: the same where the joint crosses another limb's segment in 2D
  (:func:`crossing_cost`);

plus a fixed cost per segment mirrored from the fit's own state (its data chose it), and whose
transition cost is continuity, the jump of the chain's joints relative to its root
(:func:`continuity_cost`): stage 1 fits each frame alone, so a stretch mirrored between frames
that agree with each other costs two jumps. The chosen poses are re-fitted with their joints held
and stage 2 starts from them. Measured (benchmarks/limb_depth.py, issue 22): BlazePose's depth sign
and the pose prior hurt on some takes and are off by default; occlusion and crossing are on. Min-marginals (:func:`min_marginals`) give each frame's margin: how
much dearer the best path is when the frame takes another state.

Camera frame throughout (OpenCV: x right, y down, z forward, metres), camera at the origin.
"""
from __future__ import annotations

import numpy as np
import torch

from ..config import LIMB_CHAINS, LIMB_DEPTH_CUES, LIMB_SEGMENTS, MAX_MOVE_M
from ..errors import MosculpError
from .model import FREE_BONES, KP, Body, rotmat_to_rotvec

#: The limb chains: (root, middle, end) COCO-23 keypoints.
CHAINS = {"arm.L": ("left_shoulder", "left_elbow", "left_wrist"),
          "arm.R": ("right_shoulder", "right_elbow", "right_wrist"),
          "leg.L": ("left_hip", "left_knee", "left_ankle"),
          "leg.R": ("right_hip", "right_knee", "right_ankle")}
#: The free bones that carry each chain's upper and lower segment, and their free parents.
CHAIN_BONES = {"arm.L": ("upperarm01.L", "lowerarm01.L"), "arm.R": ("upperarm01.R", "lowerarm01.R"),
               "leg.L": ("upperleg01.L", "lowerleg01.L"), "leg.R": ("upperleg01.R", "lowerleg01.R")}
PARENT_BONE = {"upperarm01.L": "clavicle.L", "lowerarm01.L": "upperarm01.L", "upperarm01.R": "clavicle.R",
               "lowerarm01.R": "upperarm01.R", "upperleg01.L": "root", "lowerleg01.L": "upperleg01.L",
               "upperleg01.R": "root", "lowerleg01.R": "upperleg01.R"}
#: The cues :func:`choose` can weigh (continuity is always on).
CUES = LIMB_DEPTH_CUES
TORSO = ("left_shoulder", "right_shoulder", "right_hip", "left_hip")     # a polygon, in order


#: The state bit a correction of each segment flips (state = 2 a + b: a the middle joint, b the end).
SEGMENT_BIT = {"upper": 2, "lower": 1}
#: The keys a correction may have.
CORRECTION_KEYS = {"limb", "frames", "segment", "move_m"}
assert tuple(CHAINS) == LIMB_CHAINS and tuple(SEGMENT_BIT) == LIMB_SEGMENTS


def read_corrections(data) -> tuple[tuple, ...]:
    """The user's limb depth corrections from parsed JSON, a list of ``{"limb": "arm.L", "frames":
    [first, last], "segment": "upper"}`` (video frames, inclusive; ``segment`` upper by default),
    each a flip, or with ``"move_m": 0.1`` a move of that segment's joint and what hangs from it
    (upper: the elbow or knee and the hand or foot, lower: the hand or foot) by that many metres
    away from the camera (negative: nearer; :func:`moved`) -> ``FitConfig.depth_corrections``:
    (limb, first, last, segment) for a flip, (limb, first, last, segment, move_m) for a move; a
    one-line error for anything else, an unknown key too (a misspelt ``move_m`` would be a flip)."""
    if not isinstance(data, list):
        raise MosculpError("depth corrections: give a list of {\"limb\", \"frames\": [first, last], \"segment\"}")
    out = []
    for i, c in enumerate(data):
        ok = isinstance(c, dict) and c.get("limb") in CHAINS and c.get("segment", "upper") in SEGMENT_BIT
        fr = c.get("frames") if isinstance(c, dict) else None
        ok = ok and isinstance(fr, list) and len(fr) == 2 and all(isinstance(x, int) and x >= 0 for x in fr)
        mv = c.get("move_m") if isinstance(c, dict) else None
        ok = ok and (mv is None or (isinstance(mv, (int, float)) and not isinstance(mv, bool)
                                    and 0 < abs(mv) <= MAX_MOVE_M)) and set(c) <= CORRECTION_KEYS
        if not ok or fr[0] > fr[1]:
            raise MosculpError(f"depth correction {i + 1}: {c!r}: give limb ({', '.join(CHAINS)}), frames "
                               "[first, last] (video frames, first <= last), segment (upper or lower) and, "
                               f"for a move, move_m (m away from the camera, 0 < |move_m| <= {MAX_MOVE_M:g}); "
                               "no other keys")
        base = (c["limb"], int(fr[0]), int(fr[1]), c.get("segment", "upper"))
        out.append(base if mv is None else base + (float(mv),))
    return tuple(out)


def corrected(states: np.ndarray, frames: np.ndarray, chain: str, corrections) -> tuple[np.ndarray, np.ndarray]:
    """(n,) a chain's chosen states at (n,) video frames, ``FitConfig.depth_corrections`` -> ((n,)
    states with each flip of this chain flipping its segment's bit over its frames, (n,) bool
    frames a flip covers). Frames no flip covers keep their state: a correction changes what it
    covers (stage 2's temporal terms then blend its edges). Moves are :func:`moved`'s."""
    out = np.asarray(states).copy()
    covered = np.zeros(len(out), bool)
    for c, a, b, seg, *move in corrections:
        if c == chain and not move:
            on = (frames >= a) & (frames <= b)
            out[on] ^= SEGMENT_BIT[seg]
            covered |= on
    return out, covered


def moved(joints: np.ndarray, frames: np.ndarray, chain: str, corrections) -> tuple[np.ndarray, np.ndarray]:
    """(n, 3, 3) a chain's chosen (root, middle, end) joints (camera frame, m) at (n,) video
    frames, ``FitConfig.depth_corrections`` -> ((n, 3, 3) the joints the fit holds, nan where a
    component is free; (n, 2) m the middle's and the end's depth relative to the root that the
    fit holds, nan where no move asks). A move of a segment asks for its joint and what hangs
    from it (upper: the middle and the end, lower: the end), as a flip does, ``move_m`` deeper
    relative to the root than the chosen state has them (negative: nearer); moves over a frame
    add up. Only those depths are held: on a moved frame the pixels of the middle and the end,
    and the depth of a joint not moved, are left to the image (a joint's pixel and bone length
    fix its depth up to the mirror, so a depth asked for moves the pixel a little). The root
    stays."""
    joints = np.asarray(joints, np.float64)
    rel = np.full((len(joints), 2), np.nan)
    for c, a, b, seg, *move in corrections:
        if c == chain and move:
            on = (frames >= a) & (frames <= b)
            for k in ((0, 1) if seg == "upper" else (1,)):
                now = np.where(np.isfinite(rel[on, k]), rel[on, k], joints[on, k + 1, 2] - joints[on, 0, 2])
                rel[on, k] = now + move[0]
    out = joints.copy()
    some = np.isfinite(rel).any(1)
    out[some, 1:] = np.nan
    for k in (0, 1):
        on = np.isfinite(rel[:, k])
        out[on, k + 1, 2] = joints[on, 0, 2] + rel[on, k]
    return out, rel


def usable(cues: tuple[str, ...], have_visibility: bool) -> bool:
    """Whether the choice has evidence to run on: some cue of :func:`parse_cues`, and not only
    the visibility cues (occlusion, crossing) without BlazePose's visibility (continuity alone,
    asked for by name, runs)."""
    return bool(cues) and (have_visibility or any(c not in ("occlusion", "crossing") for c in cues))


def chain_index(chain: str) -> list[int]:
    """A chain's name -> its 3 COCO-23 keypoint indices (root, middle, end)."""
    if chain not in CHAINS:
        raise MosculpError(f"limb chain {chain!r}: use one of {', '.join(CHAINS)}")
    return [KP[n] for n in CHAINS[chain]]


def parse_cues(spec: str) -> tuple[str, ...]:
    """``FitConfig.limb_depth`` -> the cues: '' or 'off' none (the choice is off), 'all' every cue,
    else a comma-separated subset of :data:`CUES` or 'continuity' (continuity alone)."""
    s = spec.strip().lower()
    if s in ("", "off", "none"):
        return ()
    if s == "all":
        return CUES
    cues = tuple(c.strip() for c in s.split(",") if c.strip())
    bad = [c for c in cues if c not in CUES + ("continuity",)]
    if bad:
        raise MosculpError(f"limb_depth {spec!r}: unknown cue {bad[0]!r}; use off, all, continuity or of {CUES}")
    return tuple(c for c in cues if c != "continuity") or ("continuity",)


def track_visibility(visibility: np.ndarray, swapped: np.ndarray) -> np.ndarray:
    """(T, 33) BlazePose's landmark visibility as detected, (T, 3) the track's swap repair
    (:attr:`~mosculp.keypoints.temporal.Track.swapped`: face, arms, legs) -> (T, 33) the
    visibility under the track's left/right labels (as the track's depth is relabelled)."""
    from ..keypoints.skeleton import SWAP_GROUPS
    v = np.asarray(visibility, np.float64).copy()
    sw = np.asarray(swapped, bool)
    if v.ndim != 2 or v.shape[1] != 33 or sw.shape != (len(v), len(SWAP_GROUPS)):
        raise MosculpError(f"visibility {v.shape} and swaps {sw.shape}: want (T, 33) and (T, {len(SWAP_GROUPS)})")
    for g, pairs in enumerate(SWAP_GROUPS.values()):
        rows = sw[:, g]
        for a, b in pairs:
            v[rows, a], v[rows, b] = v[rows, b].copy(), v[rows, a].copy()
    return v


# --- geometry ------------------------------------------------------------------------------

def mirror_point(parent: np.ndarray, distal: np.ndarray) -> np.ndarray:
    """(..., 3) parent and distal joints (m, camera frame) -> (..., 3) the distal joint mirrored:
    the other point of its camera ray at the same distance from the parent (exactly the same
    projection and bone length; the reflection through the plane that contains the parent and
    faces the camera, up to perspective). The distance along the ray is s' = 2 r.P - s for the
    unit ray r and s = |distal| (the two roots of |s r - P| = L). Kept in front of the camera
    (s' >= 1 cm: where the other root is behind it, the nearest point in front)."""
    P, D = np.asarray(parent, np.float64), np.asarray(distal, np.float64)
    s = np.linalg.norm(D, axis=-1, keepdims=True)
    r = D / np.maximum(s, 1e-9)
    s2 = 2 * (r * P).sum(-1, keepdims=True) - s
    return r * np.maximum(s2, 1e-2)


def _end_on_ray(mid: np.ndarray, end: np.ndarray, length: np.ndarray, sign: np.ndarray) -> np.ndarray:
    """(N, 3) middle joints, (N, 3) end joints (only their rays are used), (N,) bone lengths (m),
    (N,) +-1 -> (N, 3) the point of each end's ray at ``length`` from ``mid``, beyond (+1) or before
    (-1) ``mid``'s foot on the ray (the foot itself where no point is that far)."""
    r = end / np.linalg.norm(end, axis=-1, keepdims=True)
    b = (r * mid).sum(-1)
    disc = np.sqrt(np.maximum(b * b - (mid * mid).sum(-1) + length ** 2, 0.0))
    roots = np.stack([b - disc, b + disc], -1)                                   # nearer, farther
    pick = np.where(sign > 0, roots[:, 1], roots[:, 0])
    return r * np.maximum(pick, 1e-2)[:, None]


def chain_states(X: np.ndarray, chain: str) -> np.ndarray:
    """(T, 23, 3) keypoints (m) -> (T, 4, 3, 3) the chain's (root, middle, end) joints in each of
    its 4 depth states (module docstring): every state has the same 2D projections and bone lengths
    (the end's where the mirrored middle joint leaves it a point at that length on its ray)."""
    i, j, k = chain_index(chain)
    R, M, E = (np.asarray(X[:, n], np.float64) for n in (i, j, k))
    L2 = np.linalg.norm(E - M, axis=-1)
    r = E / np.linalg.norm(E, axis=-1, keepdims=True)
    sign = np.where(((E - M) * r).sum(-1) >= 0, 1.0, -1.0)          # along the end's ray
    out = np.empty((len(X), 4, 3, 3))
    for a in (0, 1):
        Ma = M if a == 0 else mirror_point(R, M)
        for b in (0, 1):
            out[:, 2 * a + b] = np.stack([R, Ma, _end_on_ray(Ma, E, L2, sign * (1 - 2 * b))], 1)
    return out


# --- cues (T, 4) and continuity (T-1, 4, 4) ------------------------------------------------------

def continuity_cost(H: np.ndarray, sigma_m: float) -> np.ndarray:
    """(T, 4, 3, 3) :func:`chain_states` -> (T-1, 4, 4) ``[t, s, s']`` the squared jump of the
    middle and end joints relative to the root between frame t in state s and t+1 in state s',
    over ``sigma_m^2`` (m)."""
    rel = H[:, :, 1:] - H[:, :, :1]                                              # (T, 4, 2, 3)
    d = rel[:-1, :, None] - rel[1:, None]                                        # (T-1, 4, 4, 2, 3)
    return (d ** 2).sum((-1, -2)) / sigma_m ** 2


def blazepose_cost(H: np.ndarray, depth_px: np.ndarray, weight: np.ndarray, f: float,
                   sigma_m: float = 0.1, cap: float = 9.0) -> np.ndarray:
    """(T, 4, 3, 3) states, (T, 3) BlazePose depth of the chain's joints (px, > 0 away from the
    camera; NaN: none), (T, 3) weights (0-1), focal ``f`` px -> (T, 4): per segment, where the
    state's relative depth dz (m) and BlazePose's (px to m at the root's depth) disagree in sign,
    ``min(-dz * dz_bp / sigma^2, cap)`` times the lower weight of the segment's joints."""
    z = H[..., 2]                                                                # (T, 4, 3)
    bp = np.nan_to_num(depth_px)[:, None] * (z[:, :1, :1] / f)                   # (T, 1, 3) m
    w = np.where(np.isfinite(depth_px), weight, 0.0)
    cost = np.zeros(H.shape[:2])
    for p, c in ((0, 1), (1, 2)):
        prod = (z[..., c] - z[..., p]) * (bp[..., c] - bp[..., p])
        cost += np.minimum(np.maximum(-prod, 0.0) / sigma_m ** 2, cap) * np.minimum(w[:, p], w[:, c])[:, None]
    return cost


def inside_polygon(pts: np.ndarray, poly: np.ndarray) -> np.ndarray:
    """(T, 2) points, (T, n, 2) convex polygons (either winding) -> (T,) True inside."""
    e = np.roll(poly, -1, 1) - poly
    v = pts[:, None] - poly
    cross = e[..., 0] * v[..., 1] - e[..., 1] * v[..., 0]
    return (cross >= 0).all(1) | (cross <= 0).all(1)


def occlusion_cost(H: np.ndarray, chain: str, X: np.ndarray, xy: np.ndarray, vis: np.ndarray,
                   thickness_m: float = 0.1, neutral: float = 0.5) -> np.ndarray:
    """(T, 4, 3, 3) states of ``chain``, (T, 23, 3) the fit's keypoints (m), (T, 23, 2) 2D keypoints
    px, (T, 23) visibility (0-1; NaN none) -> (T, 4): for the chain's middle and end joints seen
    inside the torso's 2D outline (shoulders and hips), ``|v - neutral| / (1 - neutral)`` where a
    visible joint (v > neutral) is behind the torso's front (mean torso depth - ``thickness_m``) or
    a hidden one (v < neutral) in front of its back (+ ``thickness_m``)."""
    torso = [KP[n] for n in TORSO]
    zt = X[:, torso, 2].mean(1)
    poly = xy[:, torso]
    cost = np.zeros(H.shape[:2])
    for slot, kp in ((1, chain_index(chain)[1]), (2, chain_index(chain)[2])):
        c = np.nan_to_num(vis[:, kp], nan=neutral)
        inside = inside_polygon(xy[:, kp], poly) & np.isfinite(poly).all((1, 2))
        strength = np.where(inside, np.abs(c - neutral) / (1 - neutral), 0.0)[:, None]
        z = H[:, :, slot, 2]
        wrong = np.where((c > neutral)[:, None], z > (zt - thickness_m)[:, None], z < (zt + thickness_m)[:, None])
        cost += strength * wrong
    return cost


def segment_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(T, 2) points, (T, 2) segment ends a and b (px) -> ((T,) distance px, (T,) position 0-1 of
    the nearest point along a-b)."""
    ab = b - a
    u = np.clip(((p - a) * ab).sum(-1) / np.maximum((ab * ab).sum(-1), 1e-9), 0.0, 1.0)
    return np.linalg.norm(p - (a + u[:, None] * ab), axis=-1), u


def crossing_cost(H: np.ndarray, chain: str, X: np.ndarray, xy: np.ndarray, vis: np.ndarray,
                  radius: float = 0.1, margin_m: float = 0.03, neutral: float = 0.5) -> np.ndarray:
    """Where two limbs cross in 2D: (T, 4, 3, 3) states of ``chain``, (T, 23, 3) the fit's
    keypoints (m; the other chains as fitted), (T, 23, 2) px, (T, 23) visibility (0-1) -> (T, 4):
    for the chain's middle and end joints within ``radius`` torso lengths (shoulders' to hips'
    midpoints, px) of another chain's segment in 2D, ``|v - neutral| / (1 - neutral)`` where a
    visible joint is behind that segment (its depth there + ``margin_m``) or a hidden one in front."""
    sh = (xy[:, KP["left_shoulder"]] + xy[:, KP["right_shoulder"]]) / 2
    hp = (xy[:, KP["left_hip"]] + xy[:, KP["right_hip"]]) / 2
    r_px = radius * np.linalg.norm(sh - hp, axis=-1)
    cost = np.zeros(H.shape[:2])
    for slot in (1, 2):
        kp = chain_index(chain)[slot]
        v = np.nan_to_num(vis[:, kp], nan=neutral)
        strength = np.abs(v - neutral) / (1 - neutral)
        for other in CHAINS:
            if other == chain:
                continue
            oi = chain_index(other)
            for a, b in ((oi[0], oi[1]), (oi[1], oi[2])):
                d, u = segment_distance(xy[:, kp], xy[:, a], xy[:, b])
                near = (d < r_px) & np.isfinite(d)
                z_o = X[:, a, 2] + u * (X[:, b, 2] - X[:, a, 2])
                z = H[:, :, slot, 2]
                wrong = np.where((v > neutral)[:, None], z > (z_o + margin_m)[:, None], z < (z_o - margin_m)[:, None])
                cost += (near * strength)[:, None] * wrong
    return cost


# --- the choice --------------------------------------------------------------------------------

def min_marginals(unary: np.ndarray, pair: np.ndarray) -> np.ndarray:
    """(T, S) unary costs, (T-1, S, S) transitions -> (T, S) the cost of the cheapest path through
    each frame's state (forward-backward min-sum). Its row minimum is the Viterbi path's cost."""
    T = len(unary)
    fwd, bwd = np.empty_like(unary, dtype=np.float64), np.zeros_like(unary, dtype=np.float64)
    fwd[0] = unary[0]
    for t in range(1, T):
        fwd[t] = (fwd[t - 1][:, None] + pair[t - 1]).min(0) + unary[t]
    for t in range(T - 2, -1, -1):
        bwd[t] = (pair[t] + (unary[t + 1] + bwd[t + 1])[None]).min(1)
    return fwd + bwd


def choose(unary: np.ndarray, pair: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(T, S) unary, (T-1, S, S) transition costs -> ((T,) the Viterbi states, (T,) margins: how
    much the cheapest path whose frame t takes another state costs more, >= 0)."""
    from ..keypoints.temporal import viterbi
    if unary.ndim != 2 or pair.shape != (max(len(unary) - 1, 0),) + unary.shape[1:] * 2:
        raise MosculpError(f"limb depth choice: unary {unary.shape} and transitions {pair.shape} do not match")
    states = viterbi(unary, pair) if len(unary) > 1 else unary.argmin(1)
    mm = min_marginals(unary, pair)
    best = mm[np.arange(len(mm)), states]
    other = np.where(np.arange(mm.shape[1])[None] == states[:, None], np.inf, mm).min(1)
    return states, np.maximum(other - best, 0.0)


# --- hypotheses as poses (torch; the body model's parameters) ------------------------------------

def min_rotation(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(N, 3), (N, 3) vectors -> (N, 3, 3) the smallest rotations taking a's direction to b's."""
    from scipy.spatial.transform import Rotation
    a = a / np.maximum(np.linalg.norm(a, axis=-1, keepdims=True), 1e-12)
    b = b / np.maximum(np.linalg.norm(b, axis=-1, keepdims=True), 1e-12)
    axis = np.cross(a, b)
    s = np.linalg.norm(axis, axis=-1, keepdims=True)
    ang = np.arctan2(s[:, 0], (a * b).sum(-1))
    return Rotation.from_rotvec(axis / np.maximum(s, 1e-12) * ang[:, None]).as_matrix()


def rotate_bone(body: Body, pose: torch.Tensor, phenotype: torch.Tensor, bone: str,
                delta: np.ndarray) -> torch.Tensor:
    """(B, F, 3) pose, (1, 6) phenotype, a free bone, (B, 3, 3) rotations in camera axes -> (B, F, 3)
    the pose with the bone (and what hangs from it) turned by ``delta`` about the bone's head; the
    other bones' parameters are kept. Anny's chain: N_f = N_parent [Q_f | .], Q_f = O U^T D U O^T
    (:meth:`Body.posed_transforms`); the new Q_f is N_parent^T delta N_f."""
    k, kp = FREE_BONES.index(bone), FREE_BONES.index(PARENT_BONE[bone])
    with torch.no_grad():
        _, W0 = body.rest_transforms(body.coefficients(phenotype))
        N, _ = body.posed_transforms(pose, W0)
        Rp = N[:, kp, :, :3].double().cpu().numpy()
        Rf = N[:, k, :, :3].double().cpu().numpy()
        j = int(body.free[k])
        O = W0[0, j, :3, :3].double().cpu().numpy()
        U = body.m.reference_bone_orientations[j].double().cpu().numpy()
        frame = body.anatomical_frames[k].double().cpu().numpy()
    Q = np.swapaxes(Rp, -1, -2) @ delta @ Rf
    G = O.T @ Q @ O
    Rw = U @ G @ U.T
    out = pose.detach().clone()
    out[:, k] = torch.as_tensor(rotmat_to_rotvec(Rw) @ frame, dtype=pose.dtype, device=pose.device)
    return out


def pose_states(body: Body, pose: torch.Tensor, trans: torch.Tensor, phenotype: torch.Tensor, chain: str,
                H: np.ndarray, states: np.ndarray) -> torch.Tensor:
    """(B, F, 3) poses, (B, 3) translations (m), (1, 6) phenotype, a chain, (B, 4, 3, 3) its
    :func:`chain_states`, (B,) a state per row -> (B, F, 3) poses that put the chain's middle and end
    joints near that state's (the upper then the lower bone turned about its head; exact up to the
    keypoints' offset from the bone heads, which the fit's refinement removes)."""
    up, low = CHAIN_BONES[chain]
    _, j, k = chain_index(chain)
    rows = np.arange(len(states))
    target = H[rows, states]                                                      # (B, 3, 3)
    for bone, slot, kp in ((up, 1, j), (low, 2, k)):
        with torch.no_grad():
            out = body.forward(pose, phenotype)
        head = (out.heads[:, body.labels.index(bone)] + trans).double().cpu().numpy()
        now = (out.keypoints[:, kp] + trans).double().cpu().numpy()
        pose = rotate_bone(body, pose, phenotype, bone, min_rotation(now - head, target[:, slot] - head))
    return pose


def refine(frame_loss, pose: torch.Tensor, trans: torch.Tensor, phenotype: torch.Tensor, tgt: torch.Tensor,
           w: torch.Tensor, kp: list[int], target: torch.Tensor, iters: int = 30,
           w_target: float = 1e5) -> tuple[torch.Tensor, dict, np.ndarray]:
    """The fit's per-frame problem with joints held near a hypothesis: ``frame_loss(pose, trans,
    phenotype, tgt, w)`` -> an object with ``terms`` {name: (B,)}, ``X`` (B, 23, 3) and ``total()``
    (the fit's per-frame loss); (B, F, 3) start poses, (B, 3) translations (m, kept), (1, 6)
    phenotype, (B, 23, 2) px targets, (B, 23) weights, the keypoints ``kp`` (k,) held near
    (B, k, 3) ``target`` (m) with ``w_target`` per m^2 (a nan component is free). Returns ((B, F,
    3) poses, the fit's terms {name: (B,) numpy} at them (the target left out), (B, 23, 3)
    keypoints m)."""
    from .optim import lbfgs
    B, F = pose.shape[:2]

    held = torch.isfinite(target)
    target = torch.where(held, target, torch.zeros_like(target))

    def loss(z, final=False):
        out = frame_loss(z.reshape(B, F, 3), trans, phenotype, tgt, w)
        hold = w_target * torch.where(held, (out.X[:, kp] - target) ** 2, torch.zeros_like(target)).sum((1, 2))
        return out if final else out.total() + hold

    z, _ = lbfgs(loss, pose.reshape(B, -1), iters, history=10)
    with torch.no_grad():
        out = loss(z, final=True)
    return z.reshape(B, F, 3).detach(), {k: v.cpu().numpy() for k, v in out.terms.items()}, out.X.cpu().numpy()


def prior_costs(body: Body, frame_loss, pose, trans, phenotype, tgt, w, Hs: dict, iters: int = 30,
                slack_px2: float = 25.0) -> dict:
    """Each chain's 4 states re-fitted with their joints held (:func:`pose_states`, :func:`refine`;
    one batch of every state and frame per chain; arguments as :func:`refine`'s, T rows): ``Hs``
    {chain: (T, 4, 3, 3)} -> {chain: (T, 4)} the fit's pose prior plus interpenetration there (its
    loss units). A state whose data term exceeds twice state 0's plus ``slack_px2`` per keypoint did
    not explain the image and costs 1e6 more (as the facing choice's stuck fits)."""
    T = len(pose)
    rr, ss = np.tile(np.arange(T), 4), np.repeat(np.arange(4), T)
    nkp = (w > 0).sum(-1).cpu().numpy()[:, None]
    out = {}
    for c, H in Hs.items():
        start = pose_states(body, pose[rr], trans[rr], phenotype, c, H[rr], ss)
        target = torch.as_tensor(H[rr, ss], dtype=pose.dtype, device=pose.device)
        _, terms, _ = refine(frame_loss, start, trans[rr], phenotype, tgt[rr], w[rr], chain_index(c), target, iters)
        cost = (terms["pose"] + terms["pen"]).reshape(4, T).T
        data = terms["data"].reshape(4, T).T
        out[c] = cost + 1e6 * (data > 2 * data[:, :1] + slack_px2 * nkp)
    return out


def unary_costs(cues: tuple[str, ...], Hs: dict, X: np.ndarray, prior: dict | None, depth_px: np.ndarray | None,
                xy: np.ndarray, conf: np.ndarray, f: float, k_blazepose: float = 20.0,
                k_occlusion: float = 50.0, k_flip: float = 10.0, visibility: np.ndarray | None = None,
                k_prior: float = 1.0) -> dict:
    """{chain: (T, 4)} the summed unary costs of ``cues`` (fit loss units): ``k_prior`` x ``prior``
    {chain: (T, 4)} (:func:`prior_costs`, used when 'prior' is a cue), ``k_blazepose`` x :func:`blazepose_cost` of
    ``depth_px`` (T, 23) (COCO-23, px; None: no cue), ``k_occlusion`` x :func:`occlusion_cost` of the
    (T, 23, 2) px keypoints and (T, 23) ``visibility`` (BlazePose's, 0-1; None: no occlusion cue:
    the keypoints' heatmap confidences tell a hidden joint far less well), and ``k_occlusion`` x
    :func:`crossing_cost` ('crossing');
    X (T, 23, 3) the fit's keypoints (m); and
    ``k_flip`` per segment mirrored from the fit's own state (which its data chose: the cues must
    outweigh that)."""
    out = {}
    for c, H in Hs.items():
        u = np.zeros(H.shape[:2]) + k_flip * np.array([0, 1, 1, 2])
        if "prior" in cues and prior is not None:
            u += k_prior * (prior[c] - prior[c][:, :1])      # relative to the fit's own: only differences matter
        ix = chain_index(c)
        if "blazepose" in cues and depth_px is not None:
            u += k_blazepose * blazepose_cost(H, depth_px[:, ix], np.nan_to_num(conf[:, ix]), f)
        if "occlusion" in cues and visibility is not None:
            u += k_occlusion * occlusion_cost(H, c, X, xy, visibility)
        if "crossing" in cues and visibility is not None:
            u += k_occlusion * crossing_cost(H, c, X, xy, visibility)
        out[c] = u
    return out


def choose_limbs(body: Body, frame_loss, pose, trans, phenotype, tgt, w, conf: np.ndarray,
                 depth_px: np.ndarray | None, f: float, fps: float, cues: tuple[str, ...],
                 k_continuity: float = 5.0, sigma_m: float = 0.05, iters: int = 30,
                 visibility: np.ndarray | None = None, frames: np.ndarray | None = None,
                 corrections=()) -> tuple[torch.Tensor, dict]:
    """The limb depth choice on a fit's frames (T rows; arguments as :func:`refine`'s and
    :func:`unary_costs`'): each chain's states chosen by :func:`choose` with ``k_continuity`` x
    :func:`continuity_cost` (``sigma_m`` at 30 fps, scaled by 30 / fps) as the transition, then the
    frames where any chain changed re-fitted with every chain's chosen joints held; ``corrections``
    (``FitConfig.depth_corrections``, at ``frames`` (T,) the rows' video frames) flip the chosen
    states where they say (:func:`corrected`) and move the held joints where they say (:func:`moved`).
    Returns ((T, F, 3) poses, {chain: {"states": (T,) int, "margins": (T,) fit loss units,
    "corrected": (T,) bool, "moved": (T,) bool, "depth": (T, 2) m the middle's and the end's
    depth relative to the root that stage 2 keeps holding (:func:`moved`; nan: none)}})."""
    with torch.no_grad():
        X = (body.forward(pose, phenotype).keypoints + trans[:, None]).cpu().numpy().astype(np.float64)
    Hs = {c: chain_states(X, c) for c in CHAINS}
    prior = prior_costs(body, frame_loss, pose, trans, phenotype, tgt, w, Hs, iters) if "prior" in cues else None
    xy = tgt.cpu().numpy().astype(np.float64)
    unary = unary_costs(cues, Hs, X, prior, depth_px, xy, conf, f, visibility=visibility)
    sig = sigma_m * 30.0 / max(fps, 1e-3)
    out, new = {}, pose.clone()
    changed = np.zeros(len(pose), bool)
    kp, target = [], []
    rows = np.arange(len(pose)) if frames is None else np.asarray(frames)
    for c, H in Hs.items():
        states, margins = choose(unary[c], k_continuity * continuity_cost(H, sig))
        states, covered = corrected(states, rows, c, corrections)
        held, depth = moved(H[np.arange(len(H)), states], rows, c, corrections)
        shifted = np.isfinite(depth).any(1)
        out[c] = {"states": states, "margins": margins, "corrected": covered, "moved": shifted, "depth": depth}
        changed |= (states != 0) | shifted
        new = pose_states(body, new, trans, phenotype, c, H, states)
        kp += chain_index(c)
        target.append(held)
    if changed.any():
        r = np.nonzero(changed)[0]
        tt = torch.as_tensor(np.concatenate(target, 1)[r], dtype=pose.dtype, device=pose.device)
        new[r], _, _ = refine(frame_loss, new[r], trans[r], phenotype, tgt[r], w[r], kp, tt, iters)
    return new, out

__all__ = ["CHAINS", "CUES", "chain_states", "mirror_point", "continuity_cost", "blazepose_cost",
           "occlusion_cost", "min_marginals", "choose", "rotate_bone", "pose_states", "parse_cues",
           "refine", "prior_costs", "unary_costs", "choose_limbs", "crossing_cost", "segment_distance",
           "track_visibility", "usable", "read_corrections", "corrected", "moved", "SEGMENT_BIT", "MAX_MOVE_M"]
