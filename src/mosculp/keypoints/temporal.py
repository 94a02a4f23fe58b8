"""From per-frame heatmaps to temporally clean keypoints: gap filling, swap fix, HMM.

``refine(detections, config)`` runs, per stretch of frames where the person
is present:

1. per-frame heatmap peaks (argmax, refined to sub-cell);
2. joints whose heatmap has no confident peak are linearly interpolated from
   the neighbouring frames (the seed), and their emission becomes a blob at
   the interpolated place;
3. left/right swap repair (beyond the seed): for each group of paired joints
   (face, arms, legs) a two-state Viterbi over frames decides whether the
   detector's left/right labels are swapped, from how far the joints would
   jump between frames under each labelling; swapped frames read the other
   side's heatmap. A per-joint HMM cannot do this itself: when the left
   wrist's heatmap has no mass at the true place, no transition model can
   bring the left wrist there;
4. the per-joint HMM of :mod:`mosculp.keypoints.hmm`, forward (the seed) or
   forward-backward, with the transition sigma given (3 px in the seed) or
   estimated per joint from the clip's own frame-to-frame motion, and (beyond
   the seed) a wide second Gaussian with a small weight: real motion comes
   in bursts, and a single 3 px Gaussian cannot follow a 50 px step -- the
   seed's HMM stays behind for many frames.
"""
from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
from scipy.ndimage import map_coordinates

from ..config import TemporalConfig
from .detections import HEATMAP_SIZE, Detections
from .hmm import ImageGrid, argmax_location, backward_marginals, forward, transition
from .skeleton import NUM_JOINTS, SWAP_GROUPS


@dataclass
class Track:
    """Temporally refined 2D keypoints of one person.

    - ``keypoints``: ``(T, 33, 2) float32`` image px (continuous coords), NaN where absent.
    - ``confidence``: ``(T, 33) float32`` heatmap probability at the estimate (0..1).
    - ``present``: ``(T,) bool``; ``interpolated``: ``(T, 33) bool`` joints filled from neighbours.
    - ``swapped``: ``(T, 3) bool`` frames whose face / arms / legs labels were swapped back.
    - ``sigma_px``: ``(33,)`` transition sigma used per joint (the narrow component).
    - ``depth``: ``(T, 33) float32`` or None: BlazePose's own landmark depth (image px, relative
      to the hips' midpoint, > 0 = away from the camera), relabelled with the swap repair; NaN
      where absent. Its scale is not metric; the fit uses only its shape.
    """

    keypoints: np.ndarray
    confidence: np.ndarray
    present: np.ndarray
    interpolated: np.ndarray
    swapped: np.ndarray
    sigma_px: np.ndarray
    image_size: tuple[int, int]
    fps: float
    start: int = 0
    config: dict = field(default_factory=dict)
    depth: np.ndarray | None = None

    @property
    def num_frames(self) -> int:
        return int(self.present.shape[0])

    def save(self, path: str | Path) -> None:
        extra = {} if self.depth is None else {"depth": self.depth}
        np.savez(path, keypoints=self.keypoints, confidence=self.confidence, present=self.present,
                 interpolated=self.interpolated, swapped=self.swapped, sigma_px=self.sigma_px,
                 image_size=np.array(self.image_size), fps=self.fps, start=self.start,
                 config=json.dumps(self.config), **extra)

    @classmethod
    def load(cls, path: str | Path) -> "Track":
        with np.load(path) as z:
            return cls(z["keypoints"], z["confidence"], z["present"], z["interpolated"], z["swapped"],
                       z["sigma_px"], tuple(int(v) for v in z["image_size"]), float(z["fps"]), int(z["start"]),
                       json.loads(str(z["config"])), z["depth"] if "depth" in z.files else None)


def _sigmoid(x: np.ndarray) -> np.ndarray:
    return 1.0 / (1.0 + np.exp(-np.clip(x.astype(np.float64), -80, 80)))


def heatmap_peaks(det: Detections) -> tuple[np.ndarray, np.ndarray]:
    """Per-frame heatmap maxima: ``(T, 33, 2)`` image px and ``(T, 33)`` probability.

    The peak is refined to sub-cell by a parabola through the log-probability
    (at most half a cell). NaN / 0 in absent frames.
    """
    t_n = det.num_frames
    xy = np.full((t_n, NUM_JOINTS, 2), np.nan)
    prob = np.zeros((t_n, NUM_JOINTS))
    a = det.heatmap_to_image()
    n = HEATMAP_SIZE
    j = np.arange(NUM_JOINTS)
    block, heat, b0 = 256, None, 0
    for t in np.nonzero(det.present)[0]:
        if heat is None or not (b0 <= t < b0 + len(heat)):        # read the heatmaps a block at a time
            b0 = t - t % block
            heat = det.frames("heatmaps", b0, min(b0 + block, t_n))
        logit = heat[t - b0].astype(np.float32)
        r, c = np.divmod(logit.reshape(n * n, NUM_JOINTS).argmax(0), n)
        ls = lambda rr, cc: -np.logaddexp(0.0, -logit[rr, cc, j].astype(np.float64))  # noqa: E731  log sigmoid
        mid = ls(r, c)
        cl, cr = np.clip(c - 1, 0, n - 1), np.clip(c + 1, 0, n - 1)
        ru, rd = np.clip(r - 1, 0, n - 1), np.clip(r + 1, 0, n - 1)
        dc = np.where((c > 0) & (c < n - 1), _parabola(ls(r, cl), mid, ls(r, cr)), 0.0)
        dr = np.where((r > 0) & (r < n - 1), _parabola(ls(ru, c), mid, ls(rd, c)), 0.0)
        hc = np.stack([c + 0.5 + dc, r + 0.5 + dr], -1)
        xy[t] = hc @ a[t, :, :2].T + a[t, :, 2]
        prob[t] = np.exp(mid)
    return xy, prob


def _parabola(lo: np.ndarray, mid: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Offset (cells, within +-0.5) of the vertex of the parabola through three samples."""
    den = lo - 2 * mid + hi
    with np.errstate(divide="ignore", invalid="ignore"):
        o = np.where(den < 0, 0.5 * (lo - hi) / den, 0.0)
    return np.clip(np.nan_to_num(o), -0.5, 0.5)


def _apply_clamp(peaks: np.ndarray, valid: np.ndarray, clamp: dict[int, np.ndarray]) -> None:
    """In place: clamped joints' peaks ``(T, 33, 2)`` become the clamp, and count as confident."""
    for t, kp in clamp.items():
        ok = np.isfinite(kp).all(-1)
        peaks[t, ok] = kp[ok]
        valid[t, ok] = True


def _segments(present: np.ndarray) -> list[tuple[int, int]]:
    """Half-open runs ``[a, b)`` of consecutive True."""
    p = np.concatenate([[False], present.astype(bool), [False]])
    d = np.diff(p.astype(int))
    return list(zip(np.nonzero(d == 1)[0], np.nonzero(d == -1)[0]))


def _interpolate(xy: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Linear interpolation over frames of ``(T, 2)`` where ``valid``; constant beyond the ends."""
    out = xy.copy()
    idx = np.nonzero(valid)[0]
    if idx.size == 0:
        return out
    ts = np.arange(len(xy))
    for k in range(2):
        out[:, k] = np.interp(ts, idx, xy[idx, k])
    return out


def viterbi(unary: np.ndarray, pairwise: np.ndarray) -> np.ndarray:
    """The cheapest path of states: (T, S) costs per frame and state, (T-1, S, S) transition
    costs ``[t, previous state, state]`` -> (T,) int states (ties: the lower state)."""
    t_n = len(unary)
    cost = np.asarray(unary[0], np.float64).copy()
    back = np.zeros(unary.shape, int)
    for t in range(1, t_n):
        tot = cost[:, None] + pairwise[t - 1]
        back[t] = tot.argmin(0)
        cost = tot.min(0) + unary[t]
    s = np.zeros(t_n, int)
    s[-1] = int(cost.argmin())
    for t in range(t_n - 1, 0, -1):
        s[t - 1] = back[t, s[t]]
    return s


def swap_viterbi(peaks: np.ndarray, valid: np.ndarray, scale: np.ndarray, pairs, penalty: float,
                 fixed: np.ndarray | None = None) -> np.ndarray:
    """Which frames have their left/right labels swapped, for one group of pairs.

    ``peaks (T, 33, 2)`` px, ``valid (T, 33)``, ``scale (T,)`` px per frame;
    ``fixed (T,) bool``: frames known correct (state 0). Cost of a labelling:
    ``penalty`` per swapped frame, plus per pair and side the squared jump
    between consecutive frames over ``scale^2``, capped at 9 (robust to a
    single bad joint). Returns ``(T,) bool``.
    """
    t_n = len(peaks)
    if t_n < 2:
        return np.zeros(t_n, bool)
    li = np.array([p[0] for p in pairs]); ri = np.array([p[1] for p in pairs])
    unary = np.array([0.0, penalty])
    if fixed is not None:
        unary_t = np.where(fixed[:, None], np.array([0.0, 1e9]), unary)
    else:
        unary_t = np.broadcast_to(unary, (t_n, 2))
    trans = np.zeros((t_n - 1, 2, 2))
    for t in range(1, t_n):
        s2 = max(scale[t], 1.0) ** 2

        def d(a_idx, b_idx):
            diff = peaks[t, a_idx] - peaks[t - 1, b_idx]
            ok = valid[t, a_idx] & valid[t - 1, b_idx]
            return np.where(ok, np.minimum((diff ** 2).sum(-1) / s2, 9.0), 0.0).sum()

        same = d(li, li) + d(ri, ri)  # labels kept (or both frames swapped)
        cross = d(li, ri) + d(ri, li)  # labels flip between the frames
        trans[t - 1] = [[same, cross], [cross, same]]  # [prev state, state]
    return viterbi(unary_t, trans).astype(bool)


def estimate_motion(peaks: np.ndarray, valid: np.ndarray, segments, floor: float, cap: float
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-joint transition parameters from the clip's own frame-to-frame peak motion.

    Returns ``(sigma, jump_fraction, jump_sigma)``, each ``(33,)``: ``sigma``
    (px) is the 68th percentile of per-axis steps (a Gaussian's sigma), at
    least ``floor``; the steps beyond ``3 sigma`` are the bursts (a step, a
    swing): their share is ``jump_fraction`` (within [0.01, 0.3]) and their
    RMS, at most ``cap`` px, is ``jump_sigma``. A joint whose bursts are not
    at least twice as wide as ``sigma`` gets no burst component (fraction 0):
    its narrow Gaussian already covers them.
    """
    sigma = np.full(NUM_JOINTS, floor)
    frac = np.zeros(NUM_JOINTS)
    big = np.zeros(NUM_JOINTS)
    for j in range(NUM_JOINTS):
        steps = []
        for a, b in segments:
            p, v = peaks[a:b, j], valid[a:b, j]
            ok = v[1:] & v[:-1]
            steps.append(np.abs(np.diff(p, axis=0))[ok].ravel())
        steps = np.concatenate(steps) if steps else np.zeros(0)
        if steps.size < 4:
            continue
        sigma[j] = max(floor, float(np.percentile(steps, 68.27)))
        jumps = steps[steps > 3 * sigma[j]]
        wide = min(float(np.sqrt(np.mean(jumps ** 2))) if jumps.size else 0.0, cap)
        if wide >= 2 * sigma[j]:
            frac[j] = float(np.clip(jumps.size / steps.size, 0.01, 0.3))
            big[j] = wide
    return sigma, frac, big


def _swap_channels(peaks: np.ndarray, valid: np.ndarray, segs, crop_px: np.ndarray, clamp: dict,
                   cfg: TemporalConfig) -> tuple[np.ndarray, np.ndarray]:
    """Left/right swap repair (:func:`swap_viterbi` per group and present stretch) on ``peaks``
    (T, 33, 2) px, ``valid`` (T, 33), ``crop_px`` (T,) crop sides. Returns ((T, 33) the heatmap
    channel each joint reads, (T, 3) bool frames whose face / arms / legs labels are swapped)."""
    t_n = len(peaks)
    channel = np.tile(np.arange(NUM_JOINTS), (t_n, 1))
    swapped = np.zeros((t_n, len(SWAP_GROUPS)), bool)
    if not cfg.fix_swaps:
        return channel, swapped
    fixed = np.zeros(t_n, bool)
    fixed[list(clamp)] = True
    for g, pairs in enumerate(SWAP_GROUPS.values()):
        for a, b in segs:
            # Without marks, the penalty makes the detector's labels win ties. Marked frames
            # anchor the labelling themselves: then continuity alone decides the rest.
            penalty = cfg.swap_penalty * (0.01 if fixed[a:b].any() else 1.0)
            swapped[a:b, g] = swap_viterbi(peaks[a:b], valid[a:b], cfg.swap_scale * crop_px[a:b], pairs,
                                           penalty, fixed[a:b])
        for l, r in pairs:
            sw = swapped[:, g]
            channel[sw, l], channel[sw, r] = r, l
    return channel, swapped


def _fill_gaps(peaks: np.ndarray, valid: np.ndarray, segs) -> tuple[np.ndarray, np.ndarray]:
    """Missing joints linearly interpolated from the neighbouring frames (the seed), within each
    present stretch: (T, 33, 2) px peaks, (T, 33) confident -> ((T, 33, 2) px, (T, 33) bool filled in)."""
    filled = peaks.copy()
    interpolated = np.zeros(valid.shape, bool)
    for a, b in segs:
        for j in range(NUM_JOINTS):
            v = valid[a:b, j]
            if v.any() and not v.all():
                filled[a:b, j] = _interpolate(peaks[a:b, j], v)
                interpolated[a:b, j] = ~v
    return filled, interpolated


def _transition_params(filled: np.ndarray, segs, crop_px: np.ndarray, present: bool,
                       cfg: TemporalConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Each joint's transition: ((33,) sigma px, (33,) burst fraction, (33,) burst sigma px), as
    configured or, where the config says None, from the clip (:func:`estimate_motion`)."""
    est = estimate_motion(filled, np.isfinite(filled).all(-1), segs, cfg.sigma_min_px,
                          cfg.jump_max * float(np.nanmedian(crop_px)) if present else 0.0)
    sigma = est[0] if cfg.sigma_px is None else np.full(NUM_JOINTS, float(cfg.sigma_px))
    jump_frac = est[1] if cfg.jump_fraction is None else np.full(NUM_JOINTS, float(cfg.jump_fraction))
    jump_sigma = est[2] if cfg.jump_sigma_px is None else np.full(NUM_JOINTS, float(cfg.jump_sigma_px))
    return sigma, jump_frac, jump_sigma


@dataclass
class _JointHMM:
    """What one joint's HMM reads, for every joint: the detections, the grid (spacing ``stride``
    px), the present stretches ``segs``, per frame and joint the heatmap ``channel`` (T, 33), the
    gap-filled peaks ``filled`` (T, 33, 2) px and ``interpolated`` (T, 33), the ``clamp``, the
    transition parameters (33,) each, the heatmap-to-image affines and their inverses (T, 2, 3),
    the crop boxes (T) and the interpolated joints' blob sigma (T,) px."""
    det: Detections
    cfg: TemporalConfig
    grid: ImageGrid
    stride: float
    segs: list
    channel: np.ndarray
    filled: np.ndarray
    interpolated: np.ndarray
    clamp: dict
    sigma: np.ndarray
    jump_frac: np.ndarray
    jump_sigma: np.ndarray
    hm_to_image: np.ndarray
    to_heat: np.ndarray
    crop_boxes: list
    blob_sigma: np.ndarray

    def __call__(self, j: int) -> tuple[int, np.ndarray, np.ndarray]:
        """Joint ``j`` through every HMM pass -> (j, (T, 2) px keypoints, NaN where absent,
        (T,) heatmap probability there)."""
        cfg, t_n = self.cfg, self.det.num_frames
        kp, conf = np.full((t_n, 2), np.nan), np.zeros(t_n)
        kernel = transition(self.sigma[j], self.stride, cfg.truncate, self.jump_frac[j], self.jump_sigma[j])
        for a, b, ka, kb in _windows(self.segs, cfg.window, cfg.window_overlap):
            prob = _sigmoid(self.det.joint_heatmaps(self.channel[a:b, j], start=a)).astype(np.float32)
            if cfg.smoothing == "none":
                kp[ka:kb] = self.filled[ka:kb, j]
            else:
                kp[ka:kb] = self._window(j, kernel, prob, a, b, ka, kb)
            for t in range(ka, kb):
                conf[t] = _heat_at(prob[t - a], self.to_heat[t], kp[t])
        return j, kp, conf

    def _window(self, j: int, kernel, prob: np.ndarray, a: int, b: int, ka: int, kb: int) -> np.ndarray:
        """Joint ``j`` through the HMM over frames ``a:b`` of one present stretch, ``prob``
        (b - a, 64, 64) its heatmap probabilities -> (kb - ka, 2) px estimates of frames ``ka:kb``."""
        cfg, grid = self.cfg, self.grid
        supports = _supports(prob, self.hm_to_image[a:b], grid, self.interpolated[a:b, j], self.filled[a:b, j],
                             self.blob_sigma[a:b])

        def emission(k, box):
            t = a + k
            if self.interpolated[t, j]:
                return _blob(grid, box, self.filled[t, j], self.blob_sigma[t], cfg.outside)
            return _heat_emission(prob[k], self.to_heat[t], grid, box, cfg.outside)

        cl = {t - a: tuple(c[j]) for t, c in self.clamp.items() if a <= t < b and np.isfinite(c[j]).all()}
        msgs, ems = forward(emission, b - a, grid, kernel, self.crop_boxes[a:b], cfg.prune, cl,
                            support=lambda k: supports[k])
        if cfg.smoothing == "forward_backward":
            msgs = backward_marginals(msgs, ems, grid, kernel)
        del ems
        out = np.empty((kb - ka, 2))
        for k in range(ka - a, kb - a):
            out[a + k - ka] = argmax_location(msgs.values[k], msgs.boxes[k], grid)[:2]
        for k, xy in cl.items():  # a clamped joint is where the user put it, not on the grid
            if ka <= a + k < kb:
                out[a + k - ka] = xy
        return out


def _smooth_joints(hmm: _JointHMM, workers: int, progress=None) -> tuple[np.ndarray, np.ndarray]:
    """Every joint through :class:`_JointHMM` -> ((T, 33, 2) px keypoints, (T, 33) confidence).
    ``progress(n)``: called with the number of joints finished."""
    t_n = hmm.det.num_frames
    keypoints = np.full((t_n, NUM_JOINTS, 2), np.nan)
    confidence = np.zeros((t_n, NUM_JOINTS))
    # Joints are independent. The per-frame work is many small numpy calls, so
    # threads serialise on the GIL; forked workers (sharing the detections
    # copy-on-write) use both cores.
    for n, (j, kp, cf) in enumerate(_parallel_map(hmm, range(NUM_JOINTS), workers)):
        keypoints[:, j], confidence[:, j] = kp, cf
        if progress:
            progress(n + 1)
    return keypoints, confidence


def refine(det: Detections, config: TemporalConfig | None = None,
           clamp: dict[int, np.ndarray] | None = None, progress=None) -> Track:
    """Temporally refined keypoints from a clip's detections.

    ``clamp``: frame index (0-based, within the detections) -> ``(33, 2)``
    image px of joints known to be right (NaN for joints not clamped): a frame
    the user marked correct, or a joint the user dragged. Clamped joints are
    taken as exact observations and pull the neighbouring frames.
    ``progress(n)``: called with the number of joints finished.
    """
    cfg = config or TemporalConfig()
    if cfg.smoothing not in ("forward", "forward_backward", "none"):
        raise ValueError(f"smoothing must be 'forward', 'forward_backward' or 'none', got {cfg.smoothing!r}")
    clamp = clamp or {}
    segs = _segments(det.present)
    crop_px = np.linalg.norm(det.crop_to_image[:, :, 0], axis=1) * 256.0  # crop side, px (NaN if absent)
    # A grid finer than ~1/2.5 of a heatmap cell (crop / 64) holds no more information.
    stride = cfg.stride_px or max(2.0, float(np.nanmedian(crop_px)) / 160.0 if det.present.any() else 2.0)
    grid = ImageGrid.over_image(*det.image_size, stride)

    peaks, prob = heatmap_peaks(det)
    valid = prob >= cfg.min_peak
    _apply_clamp(peaks, valid, clamp)
    channel, swapped = _swap_channels(peaks, valid, segs, crop_px, clamp, cfg)
    depth = det.landmarks[:, :NUM_JOINTS, 2].astype(np.float32)
    if cfg.fix_swaps:
        rows = np.arange(det.num_frames)[:, None]
        peaks, valid, depth = peaks[rows, channel], valid[rows, channel], depth[rows, channel]
        _apply_clamp(peaks, valid, clamp)  # clamps name joints, not channels
    filled, interpolated = _fill_gaps(peaks, valid, segs)

    hm_to_image = det.heatmap_to_image()
    hmm = _JointHMM(det, cfg, grid, stride, segs, channel, filled, interpolated, clamp,
                    *_transition_params(filled, segs, crop_px, bool(det.present.any()), cfg),
                    hm_to_image, _inverse_affines(hm_to_image), _crop_boxes(det, grid), crop_px / HEATMAP_SIZE)
    keypoints, confidence = _smooth_joints(hmm, cfg.workers, progress)
    return Track(keypoints.astype(np.float32), confidence.astype(np.float32), det.present.copy(), interpolated,
                 swapped, hmm.sigma.astype(np.float32), det.image_size, det.fps, det.start,
                 {**asdict(cfg), "stride_px": stride}, depth)


def _windows(segs, window: int, overlap: int) -> list[tuple[int, int, int, int]]:
    """``(a, b, ka, kb)`` per HMM pass: run frames ``a:b``, keep ``ka:kb``. A present stretch of at
    most ``window`` frames is one pass; a longer one is cut into kept parts of ``window - 2 overlap``
    frames, each run with ``overlap`` more frames on both sides (within the stretch), where the
    start-up of a chain has faded. ``segs``: the present stretches ``(a, b)``."""
    keep = max(1, window - 2 * overlap)
    out = []
    for a, b in segs:
        if b - a <= window:
            out.append((a, b, a, b))
            continue
        for ka in range(a, b, keep):
            kb = min(b, ka + keep)
            out.append((max(a, ka - overlap), min(b, kb + overlap), ka, kb))
    return out


_TASK = None


def _run_task(i):
    return _TASK(i)


def _child_init():
    """A pool child's SIGTERM back to the default (exit). A forked child inherits its parent's
    handler; inside a Ray worker that handler does not end the child, so ``Pool.terminate`` would
    wait on it forever."""
    import signal
    signal.signal(signal.SIGTERM, signal.SIG_DFL)


def _parallel_map(fn, items, workers: int):
    """``map(fn, items)`` over ``workers`` forked processes (in order); serial where fork is unavailable."""
    import multiprocessing as mp

    global _TASK
    items = list(items)
    if workers <= 1 or "fork" not in mp.get_all_start_methods():
        yield from map(fn, items)
        return
    import cv2
    from threadpoolctl import threadpool_limits

    _TASK = fn
    cv_threads = cv2.getNumThreads()
    try:
        # One BLAS / OpenCV thread per worker, or their thread pools fight over the cores. Set
        # before the fork (the children inherit it); touching a copied thread pool after fork can hang.
        with threadpool_limits(1):
            cv2.setNumThreads(1)
            with mp.get_context("fork").Pool(workers, initializer=_child_init) as pool:
                yield from pool.imap(_run_task, items)
    finally:
        cv2.setNumThreads(cv_threads)
        _TASK = None


def _inverse_affines(a: np.ndarray) -> np.ndarray:
    """``(T, 2, 3)`` inverses of ``(T, 2, 3)`` affines (NaN stays NaN)."""
    out = np.full_like(a, np.nan)
    for t in range(len(a)):
        if np.isfinite(a[t]).all():
            m = np.linalg.inv(a[t, :, :2])
            out[t, :, :2] = m
            out[t, :, 2] = -m @ a[t, :, 2]
    return out


def _crop_boxes(det: Detections, grid: ImageGrid) -> list:
    boxes = []
    corners = np.array([[0, 0], [256, 0], [0, 256], [256, 256]], float)
    for t in range(det.num_frames):
        a = det.crop_to_image[t].astype(np.float64)
        if not np.isfinite(a).all():
            boxes.append(grid.full)
            continue
        p = corners @ a[:, :2].T + a[:, 2]
        box = grid.box_around(p[:, 0].min(), p[:, 1].min(), p[:, 0].max(), p[:, 1].max())
        boxes.append(box if box[1] > box[0] and box[3] > box[2] else grid.full)
    return boxes


def _supports(prob: np.ndarray, to_image: np.ndarray, grid: ImageGrid, interpolated: np.ndarray,
              filled: np.ndarray, blob_sigma: np.ndarray, rel: float = 1e-4) -> list:
    """Per frame, the grid box holding a joint's heatmap cells above ``rel`` x its maximum
    (or 4 sigma around an interpolated joint's blob). ``prob (T, 64, 64)``; returns ``T`` boxes."""
    keep = prob >= rel * prob.reshape(len(prob), -1).max(1)[:, None, None]
    rows, cols = keep.any(2), keep.any(1)
    out = []
    for t in range(len(prob)):
        if interpolated[t] and np.isfinite(filled[t]).all():
            x, y = filled[t]
            rad = 4 * blob_sigma[t]
            out.append(grid.box_around(x - rad, y - rad, x + rad, y + rad))
            continue
        r, c = np.nonzero(rows[t])[0], np.nonzero(cols[t])[0]
        if r.size == 0 or not np.isfinite(to_image[t]).all():
            out.append((0, 0, 0, 0))
            continue
        corners = np.array([[c[0] - 1, r[0] - 1], [c[-1] + 2, r[0] - 1], [c[0] - 1, r[-1] + 2], [c[-1] + 2, r[-1] + 2]], float)
        p = corners @ to_image[t, :, :2].T + to_image[t, :, 2]
        out.append(grid.box_around(p[:, 0].min(), p[:, 1].min(), p[:, 0].max(), p[:, 1].max()))
    return out


def _heat_emission(prob: np.ndarray, to_heat: np.ndarray, grid: ImageGrid, box, outside: float) -> np.ndarray:
    """A joint's heatmap probability ``prob (64, 64)`` on grid ``box``: ``(rows, cols)``, bilinear,
    ``outside`` beyond the crop. The grid's cells map to heatmap cells by an affine, so cv2 does it in one call."""
    import cv2

    r0, r1, c0, c1 = box
    # box index (col, row) -> image px -> heatmap continuous -> heatmap index (- 0.5)
    g = np.array([[grid.stride, 0, grid.x0 + c0 * grid.stride], [0, grid.stride, grid.y0 + r0 * grid.stride]])
    m = to_heat[:, :2] @ g
    m[:, 2] += to_heat[:, 2] - 0.5
    e = cv2.warpAffine(prob, m, (c1 - c0, r1 - r0), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                       borderMode=cv2.BORDER_CONSTANT, borderValue=float(outside))
    return np.maximum(e.astype(np.float64), outside)


def _heat_at(prob: np.ndarray, to_heat: np.ndarray, xy: np.ndarray) -> float:
    """Bilinear heatmap probability at image point ``xy`` (0 outside the crop)."""
    if not np.isfinite(xy).all() or not np.isfinite(to_heat).all():
        return 0.0
    u = to_heat[0, :2] @ xy + to_heat[0, 2] - 0.5
    v = to_heat[1, :2] @ xy + to_heat[1, 2] - 0.5
    return float(map_coordinates(prob, [[v], [u]], order=1, mode="constant", cval=0.0)[0])


def _blob(grid: ImageGrid, box, xy: np.ndarray, sigma: float, outside: float) -> np.ndarray:
    xs, ys = grid.centres(box)
    d2 = (xs[None, :] - xy[0]) ** 2 + (ys[:, None] - xy[1]) ** 2
    return np.exp(-0.5 * d2 / max(sigma, 1.0) ** 2) + outside
