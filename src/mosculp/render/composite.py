"""3D-aware compositing: the person's depth refined to the mask, front/behind by a Potts MRF,
a clean background plate, and the layers put together. Pure numpy/scipy on image arrays.

Images are ``(H, W, 3) float32`` sRGB 0-1; depths ``(H, W) float32`` metres along the
optical axis with ``inf`` where a layer is absent; masks ``(H, W) bool``.
"""
from __future__ import annotations

import math

import numpy as np
from scipy.ndimage import binary_erosion, distance_transform_edt


def refine_depth(body_depth: np.ndarray, mask: np.ndarray, max_fill_px: float) -> np.ndarray:
    """The fitted body's depth carried to the person mask: inside the mask every pixel within
    ``max_fill_px`` of the body's silhouette takes the depth of the nearest body pixel (hair,
    clothes, a body slightly off); body pixels outside the mask are dropped (background seen
    past a limb). Mask pixels farther than that from the body (other objects the segmenter
    took for the person) stay empty. Returns (H, W) depth, inf = not the person."""
    body = np.isfinite(body_depth)
    out = np.full(body_depth.shape, np.inf, np.float32)
    if not body.any() or not mask.any():
        return out
    # the transform over the box of body and mask only: every body pixel is in it, so each mask
    # pixel's nearest body pixel is too (the same answer; the whole 720p frame took 47 ms)
    y0, y1, x0, x1 = mask_box(body | mask)
    b, m, d = body[y0:y1, x0:x1], mask[y0:y1, x0:x1], body_depth[y0:y1, x0:x1]
    dist, (iy, ix) = distance_transform_edt(~b, return_indices=True)
    take = m & (dist <= max_fill_px)
    crop = out[y0:y1, x0:x1]
    crop[take] = d[iy[take], ix[take]]
    return out


def mask_box(m: np.ndarray, pad: int = 0) -> tuple[int, int, int, int]:
    """(H, W) bool, not all False -> y0, y1, x0, x1 (exclusive) of its True pixels' bounding box,
    grown by ``pad`` px on each side and clipped to the image."""
    rows, cols = np.flatnonzero(m.any(1)), np.flatnonzero(m.any(0))
    H, W = m.shape
    return (max(int(rows[0]) - pad, 0), min(int(rows[-1]) + 1 + pad, H),
            max(int(cols[0]) - pad, 0), min(int(cols[-1]) + 1 + pad, W))


def iou(a: np.ndarray, b: np.ndarray) -> float:
    """Intersection over union of two masks (1.0 when both are empty)."""
    u = np.logical_or(a, b).sum()
    return 1.0 if u == 0 else float(np.logical_and(a, b).sum() / u)


def front_mrf(front_depth: np.ndarray, back_depth: np.ndarray, sigma: float = 0.03, beta: float = 1.5) -> np.ndarray:
    """Where layer A (``front_depth``) is in front of layer B: a binary MRF over the pixels where
    both are present, unary cost from the depth difference (logistic, ``sigma`` m: -log of the
    probability that A is nearer), Potts pairwise cost ``beta`` per pair of 4-neighbours with
    different labels. Where only one layer is present the answer is that layer, and those pixels
    are fixed neighbours of the overlap; pixels with neither layer have no neighbours.

    The binary Potts energy is submodular, so its exact minimum is one s-t minimum cut
    (PyMaxflow's Boykov-Kolmogorov solver) over the overlap's bounding box. (Checkerboard ICM,
    used before, stopped at local minima that keep speckles: benchmarks/end_to_end.py's
    front/behind agreement with it was 0.3-3.5 points lower, docs/render.md.)
    Returns (H, W) bool: A wins."""
    import maxflow

    a, b = np.isfinite(front_depth), np.isfinite(back_depth)
    win = a & ~b
    both = a & b
    if not both.any():
        return win
    # A pixel whose unary costs differ by more than all its pairwise costs together (4 beta) takes
    # its own choice in every minimum (flipping it gains more than any neighbour can cost), so the
    # cut is only needed over the box of the others, with the settled ones as fixed neighbours.
    # The two costs below differ by exactly d: a pixel is settled when |depth gap| > 4 beta sigma.
    with np.errstate(invalid="ignore"):
        gap = np.where(both, back_depth - front_depth, 0.0)
    settled = both & (np.abs(gap) > 4 * beta * sigma) & (4 * beta < 50)      # (d is clipped to 50 below)
    win |= settled & (gap > 0)
    a, b = a & ~(settled & (gap < 0)), b & ~(settled & (gap > 0))            # settled: one layer
    both = both & ~settled
    if not both.any():
        return win
    y0, y1, x0, x1 = mask_box(both, 1)                                       # the box and a fixed rim
    fa, fb, m = a[y0:y1, x0:x1], b[y0:y1, x0:x1], both[y0:y1, x0:x1]
    d = np.clip(gap[y0:y1, x0:x1][m] / sigma, -50, 50)                       # > 0: A nearer
    # one node per open pixel (the box is mostly other pixels: the sculpture's gaps); a pair with
    # one fixed pixel adds beta to the open one's cost of the other label, a pair of open ones an
    # edge, pixels with neither layer nothing
    n = int(m.sum())
    node = np.full(m.shape, -1, np.int64)
    node[m] = np.arange(n)
    src, snk = np.zeros(n), np.zeros(n)
    i_e, j_e = [], []
    for p, q in (((slice(None), slice(None, -1)), (slice(None), slice(1, None))),
                 ((slice(None, -1), slice(None)), (slice(1, None), slice(None)))):
        for here, there in ((p, q), (q, p)):
            for fixed_there, cap in (((fa & ~fb)[there], src), ((fb & ~fa)[there], snk)):
                np.add.at(cap, node[here][m[here] & fixed_there], beta)
        pair = m[p] & m[q]
        i_e.append(node[p][pair])
        j_e.append(node[q][pair])
    g = maxflow.Graph[float](n, 2 * n)
    ids = g.add_nodes(n)
    i_e, j_e = np.concatenate(i_e), np.concatenate(j_e)
    if len(i_e):
        w = np.full(len(i_e), beta)
        g.add_edges(ids[i_e], ids[j_e], w, w)
    # source side = A. A node on the sink side (B) cuts its source capacity: the cost of B.
    g.add_grid_tedges(ids, src + np.logaddexp(0, d), snk + np.logaddexp(0, -d))
    g.maxflow()
    crop = win[y0:y1, x0:x1]
    crop[m] |= ~g.get_grid_segments(ids)
    return win


def part_motion(V: np.ndarray, ref: np.ndarray, part_v: np.ndarray, n_parts: int) -> np.ndarray:
    """How far each part is from where it is in ``ref``: (T, n, 3) vertices over frames, (n, 3)
    the same vertices at the reference frame, (n,) part slot per vertex -> (T, n_parts) m, the
    largest vertex distance of each part (0 for a part with no vertices)."""
    order = np.argsort(part_v, kind="stable")
    ps = np.asarray(part_v)[order]
    starts = np.r_[0, np.nonzero(np.diff(ps))[0] + 1]
    d = np.linalg.norm(np.asarray(V, np.float32)[:, order] - np.asarray(ref, np.float32)[order], axis=-1)
    out = np.zeros((len(d), n_parts), np.float32)
    out[:, ps[starts]] = np.maximum.reduceat(d, starts, axis=1)
    return out


def part_half_widths(V: np.ndarray, part_v: np.ndarray, n_parts: int) -> np.ndarray:
    """Each part's half-width: (n, 3) posed vertices m, (n,) part slot per vertex -> (n_parts,) m,
    the 95th percentile of the distance of a part's vertices from its long axis (its first
    principal axis through its centroid): a limb's radius, the torso's half-width; 0 for a part
    with no vertices."""
    out = np.zeros(n_parts, np.float32)
    for j in np.unique(part_v):
        P = np.asarray(V[part_v == j], np.float64)
        if len(P) < 3:
            continue
        P = P - P.mean(0)
        axis = np.linalg.svd(P, full_matrices=False)[2][0]
        out[j] = np.percentile(np.linalg.norm(P - np.outer(P @ axis, axis), axis=1), 95)
    return out


def own_spans(motion: np.ndarray, at: int, tol: np.ndarray) -> np.ndarray:
    """The span of frames around frame index ``at`` in which each part is still its own surface
    there: (T, P) :func:`part_motion` from frame ``at``, (P,) tolerance m -> (P, 2) float32 first
    and last frame index of the contiguous run around ``at`` where the part stays within its
    tolerance, each end carried (linearly) to where the motion crosses the tolerance (swept
    samples fall between frames)."""
    T, P = motion.shape
    out = np.empty((P, 2), np.float32)
    for j in range(P):
        m = motion[:, j]
        far = np.nonzero(m > tol[j])[0]
        before, after = far[far < at], far[far > at]
        lo, hi = 0.0, float(T - 1)
        if len(before):
            o = before[-1]
            lo = o + 1 - (tol[j] - m[o + 1]) / max(m[o] - m[o + 1], 1e-9)
        if len(after):
            o = after[0]
            hi = o - 1 + (tol[j] - m[o - 1]) / max(m[o] - m[o - 1], 1e-9)
        out[j] = lo, hi
    return out


def own_tolerance(V: np.ndarray, part_v: np.ndarray, n_parts: int, resolution: float) -> np.ndarray:
    """(n_parts,) m: how far a part may move from its pose at a person's moment and still be
    that person's own surface, from the whole body's vertices ``V`` (n, 3) at one frame and
    their part slots ``part_v`` (n,): the part's half-width (:func:`part_half_widths`), at least
    ``resolution`` m (what the display mesh and the sample tags can tell apart).

    Why the half-width: the sculpture is the union of the part over time, so over a pixel at
    distance x from the part's axis the nearest sample is often the part moved by about x (its
    thickest middle over that pixel). Counting moves up to the half-width as the person's own
    moment reaches every pixel of the part; what moved farther (another pass, another limb)
    is compared by depth. A resolution-sized tolerance (2 cm) left 47-60% of an unoccluded
    sideways-carried body shown (tests/test_time_aware.py), the half-width 87-93%."""
    return np.maximum(part_half_widths(V, part_v, n_parts), resolution).astype(np.float32)


def own_moment(person_k: np.ndarray, tags: np.ndarray, spans: np.ndarray) -> np.ndarray:
    """Where a person is before sculpture of their own moment: ``person_k`` (H, W) int index of
    the person shown at each pixel (-1: none), ``tags`` (H, W, 2) time (frames) and part slot of
    the nearest sculpture sample (nan: none), ``spans`` (K, P, 2) frames, each person's own span
    per part (:func:`own_spans`) -> (H, W) bool: the nearest sample's time is within person
    k's span for the sample's part."""
    t, j = tags[..., 0], np.rint(tags[..., 1])
    K, P = spans.shape[:2]
    with np.errstate(invalid="ignore"):                 # (nan compares False: no sample there)
        ok = (person_k >= 0) & (person_k < K) & np.isfinite(t) & (j >= 0) & (j < P)
    out = np.zeros(person_k.shape, bool)
    if ok.any():
        k, jj = person_k[ok], j[ok].astype(np.int64)
        out[ok] = (t[ok] >= spans[k, jj, 0]) & (t[ok] <= spans[k, jj, 1])
    return out


def tied(person_depth: np.ndarray, sculpture_depth: np.ndarray, tags: np.ndarray, tol: np.ndarray) -> np.ndarray:
    """Where the sculpture is no more than its part's tolerance in front of the person: (H, W)
    depths m (inf: absent), ``tags`` (H, W, 2) the nearest sample's time and part slot (nan:
    none), ``tol`` (P,) m (:func:`own_tolerance`) -> (H, W) bool, both present and the
    sculpture's depth >= the person's less the tolerance of the sample's part. Over a pixel the
    union's surface lies up to a part's half-width in front of the person's own surface from the
    part only turning or shifting by its own thickness, and a monocular fit cannot place a body's
    depth from frame to frame better than that (the pelvis 0.13 m rms on the demo, experiments.md):
    within it, depth cannot say which is in front."""
    j = np.rint(tags[..., 1])
    P = len(tol)
    with np.errstate(invalid="ignore"):
        ok = np.isfinite(person_depth) & np.isfinite(sculpture_depth) & (j >= 0) & (j < P)
    out = np.zeros(person_depth.shape, bool)
    if ok.any():
        out[ok] = sculpture_depth[ok] >= person_depth[ok] - tol[j[ok].astype(np.int64)]
    return out


def time_aware_front(sculpture_depth: np.ndarray, person_depth: np.ndarray, own: np.ndarray,
                     beta: float = 1.5, teeth: int = 0, gaps: int = 0) -> np.ndarray:
    """Where the sculpture is shown over the person: (H, W) depths m (inf: absent) and ``own``
    (H, W) bool (:func:`own_moment`) -> (H, W) bool. At ``own`` pixels the person is shown
    (the sculpture there is their own surface); elsewhere :func:`front_mrf` decides by depth,
    with the own pixels as the person's fixed neighbours. ``teeth`` > 0 (px, :func:`teeth_px`):
    the sweep's teeth at the edge of the own moment give way to the person too (:func:`give_way`);
    ``gaps`` > 0 (px, :func:`gap_px`): so does sculpture in a gap that narrow between the person's
    shown pixels (:func:`person_gaps`)."""
    front = front_mrf(np.where(own, np.inf, sculpture_depth), person_depth, beta=beta) & ~own
    return front & ~yielded(front, person_depth, sculpture_depth, own, teeth, gaps)


def yielded(front: np.ndarray, person_depth: np.ndarray, sculpture_depth: np.ndarray, own: np.ndarray,
            teeth: int, gaps: int) -> np.ndarray:
    """Where sculpture shown over a person gives way to them: (H, W) bool where the depth rule
    shows the sculpture over the person, both layers' depths m (inf: absent), the own moment,
    the :func:`teeth_px` and :func:`gap_px` widths (0: off) -> (H, W) bool, the sweep's teeth at
    the edge of the own moment (:func:`give_way`) and then the sculpture in narrow gaps between
    the person's shown pixels (:func:`person_gaps`)."""
    person = np.isfinite(person_depth)
    out = give_way(front, person, own, teeth) if teeth else np.zeros(front.shape, bool)
    if gaps:
        out |= person_gaps(front & ~out, person & np.isfinite(sculpture_depth), gaps)
    return out


#: sculpture in front of a person, at the edge of their own moment, narrower than this share of the
#: image's diagonal gives way to them (:func:`give_way`): 13 px at 1280x720, where 7 px left a comb
#: of teeth along the edge of a sweep
TEETH_SHARE = 0.009


#: sculpture over a person in a gap narrower than this share of the image's diagonal between pixels
#: where the person is shown goes to the person (:func:`person_gaps`): 33 px at 1280x720
GAP_SHARE = 0.0225


def teeth_px(width: int, height: int, share: float = TEETH_SHARE) -> int:
    """The :func:`give_way` width (odd px) for an image of ``width`` x ``height`` px (another
    ``share`` of its diagonal: that width)."""
    return 2 * int(share * math.hypot(width, height) / 2) + 1


def gap_px(width: int, height: int) -> int:
    """The :func:`person_gaps` width (odd px) for an image of ``width`` x ``height`` px."""
    return teeth_px(width, height, GAP_SHARE)


def person_gaps(front: np.ndarray, overlap: np.ndarray, width_px: int) -> np.ndarray:
    """Where sculpture shown over a person fills a gap between the person's shown pixels: (H, W)
    bool where the sculpture is shown over the person, where both layers are (``overlap``), a width
    (odd px) -> (H, W) bool, the pixels of ``front & overlap`` that a morphological closing of
    that diameter adds to the person's shown pixels there. Where a person's own moment and
    sculpture of the moments beside it interleave rib by rib (a hand that turns over its own
    sweep), the still showed the person in slivers, fingers and stripes of the shirt cut by
    sculpture (taiji's hands); the person now shows whole there, and sculpture wider than the
    gap, or with no person on both sides, stays in front."""
    import cv2
    shown = overlap & ~front
    if width_px < 3 or not shown.any() or not (front & overlap).any():
        return np.zeros(front.shape, bool)
    k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (width_px, width_px))
    closed = cv2.morphologyEx(shown.astype(np.uint8), cv2.MORPH_CLOSE, k).astype(bool)
    return closed & front & overlap


def give_way(front: np.ndarray, person: np.ndarray, own: np.ndarray, width_px: int) -> np.ndarray:
    """Where the sculpture's teeth at the edge of a person's own moment give way to the person:
    (H, W) bool where the sculpture is shown over a person, the person, their own moment
    (:func:`own_moment`), a width (px) -> (H, W) bool, the sculpture over the person narrower than
    ``width_px`` (what a morphological opening of that diameter removes) within ``width_px`` of
    the own moment. There the swept samples' ribs alternate between the person's own time and
    the next and leave a comb of sculpture teeth over them; the time-aware rule shows the
    person there as in the own moment itself (``front & ~give_way(...)``)."""
    import cv2
    none = np.zeros(front.shape, bool)
    if width_px < 3 or not (front & person).any() or not own.any():
        return none
    k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (width_px, width_px))
    opened = cv2.morphologyEx(front.astype(np.uint8), cv2.MORPH_OPEN, k).astype(bool)
    reach = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * width_px + 1, 2 * width_px + 1))
    near = cv2.dilate(own.astype(np.uint8), reach).astype(bool)
    return front & ~opened & person & near


def background_plate(frames: np.ndarray, masks: np.ndarray, dilate_px: int = 9,
                     seen: np.ndarray | None = None, apart: np.ndarray | None = None,
                     reach: float = np.inf) -> np.ndarray:
    """(N, H, W, 3) frames and (N, H, W) person masks -> (H, W, 3) clean background: the per-pixel
    temporal median of the frames where the (dilated) person is absent; pixels the person never
    leaves are inpainted from their surroundings. ``seen`` (N, H, W) bool: the pixels each frame
    holds at all (a panorama's footprints; default all); pixels no frame holds stay black.
    ``apart`` (N,): how far each frame's view is from the plate's (a travelling camera's distance
    from the reference camera, m); per pixel only the frames within ``reach`` of the nearest one
    that shows it free count (frames far apart disagree by their parallax)."""
    import cv2
    N, H, W, _ = frames.shape
    k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * dilate_px + 1, 2 * dilate_px + 1))
    free = np.stack([~cv2.dilate(m.astype(np.uint8), k).astype(bool) for m in masks])      # (N, H, W)
    if seen is not None:
        free &= seen
    if apart is not None and np.isfinite(reach):
        d = np.asarray(apart, np.float64)[:, None, None]
        nearest = np.where(free, d, np.inf).min(0)                                         # (H, W)
        free &= d <= nearest + reach
    plate = masked_median(frames, free)
    hole = ~free.any(0) if seen is None else ~free.any(0) & seen.any(0)
    plate = np.where(np.isfinite(plate), plate, 0).astype(np.uint8 if frames.dtype == np.uint8 else np.float32)
    if hole.any():
        u8 = plate if plate.dtype == np.uint8 else np.clip(plate * 255, 0, 255).astype(np.uint8)
        u8 = cv2.inpaint(np.ascontiguousarray(u8), hole.astype(np.uint8) * 255, 5, cv2.INPAINT_TELEA)
        plate = u8 if frames.dtype == np.uint8 else u8.astype(np.float32) / 255
    return plate


def masked_median(frames: np.ndarray, free: np.ndarray) -> np.ndarray:
    """(N, H, W, C) frames and (N, H, W) bool -> (H, W, C) float32: per pixel and channel the
    median of the frames where ``free`` holds (the mean of the two middle values for an even
    count; nan where no frame is free): ``np.nanmedian`` over the masked frames, which took 11 s
    of the still's 30 on 40 frames of 720p through numpy's masked sort; a compiled kernel when
    numba is there (same values)."""
    frames = np.ascontiguousarray(frames)
    free = np.ascontiguousarray(free, dtype=bool)
    try:
        kernel = _median_kernel()
    except ImportError:                                                 # pragma: no cover - numba is a dependency
        data = np.where(free[..., None], frames.astype(np.float32), np.nan)
        with np.errstate(all="ignore"):
            import warnings
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)
                return np.nanmedian(data, axis=0).astype(np.float32)
    return kernel(frames, free)


_MEDIAN_KERNEL = None


def _median_kernel():
    global _MEDIAN_KERNEL
    if _MEDIAN_KERNEL is None:
        import numba

        @numba.njit(parallel=True, cache=True, nogil=True)
        def kernel(frames, free):                                       # pragma: no cover - compiled
            N, H, W, C = frames.shape
            out = np.empty((H, W, C), np.float32)
            for y in numba.prange(H):
                buf = np.empty(N, np.float32)
                for x in range(W):
                    for c in range(C):
                        n = 0
                        for i in range(N):
                            if free[i, y, x]:
                                v = np.float32(frames[i, y, x, c])
                                j = n                                   # insertion sort: N is at most tens
                                while j > 0 and buf[j - 1] > v:
                                    buf[j] = buf[j - 1]
                                    j -= 1
                                buf[j] = v
                                n += 1
                        if n == 0:
                            out[y, x, c] = np.nan
                        elif n % 2:
                            out[y, x, c] = buf[n // 2]
                        else:
                            out[y, x, c] = (buf[n // 2 - 1] + buf[n // 2]) / np.float32(2)
            return out
        _MEDIAN_KERNEL = kernel
    return _MEDIAN_KERNEL


def vertex_colours_from_image(P_cam: np.ndarray, K: np.ndarray, image: np.ndarray, depth: np.ndarray,
                              mask: np.ndarray, erode_px: int = 4, tol: float = 0.05) -> np.ndarray:
    """The "original texture": (n, 3) camera-frame vertices -> (n, 3) colours (0-1) cast from the
    image. A vertex takes the pixel it projects to when it is visible there (its depth within
    ``tol`` m of the rendered body depth) and the pixel is inside the eroded person mask;
    otherwise the colour of the nearest pixel inside that mask."""
    H, W = mask.shape
    img = image.astype(np.float32) / (255.0 if image.dtype == np.uint8 else 1.0)
    z = np.maximum(P_cam[:, 2], 1e-3)
    u = np.clip(np.rint(P_cam[:, 0] / z * K[0, 0] + K[0, 2]), 0, W - 1).astype(int)
    v = np.clip(np.rint(P_cam[:, 1] / z * K[1, 1] + K[1, 2]), 0, H - 1).astype(int)
    inner = binary_erosion(mask, iterations=erode_px) if erode_px else mask
    if not inner.any():
        inner = mask
    if not inner.any():
        return np.full((len(P_cam), 3), 0.6, np.float32)
    _, (iy, ix) = distance_transform_edt(~inner, return_indices=True)
    visible = inner[v, u] & (np.abs(depth[v, u] - P_cam[:, 2]) < tol)
    vv = np.where(visible, v, iy[v, u])
    uu = np.where(visible, u, ix[v, u])
    return img[vv, uu]


def over(base: np.ndarray, top: np.ndarray, alpha: np.ndarray) -> np.ndarray:
    """``top`` over ``base`` with per-pixel opacity (H, W)."""
    a = alpha[..., None]
    return base * (1 - a) + top * a
