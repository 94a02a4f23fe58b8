"""The seed's temporal HMM for one joint's 2D location (supplementary eqs. 1-8).

State: the joint's location on a regular grid of image pixels (spacing
``stride`` px). Transition ``p(y^t | y^{t-1})``: isotropic Gaussian centred at
``y^{t-1}`` with standard deviation ``sigma`` px (the seed: 3 px), truncated
at ``truncate`` sigmas. Emission ``p(x^t | y^t)``: the joint's heatmap at
frame ``t`` resampled onto the grid. The forward recursion

    alpha_t(y) = e_t(y) * sum_{y'} T(y | y') alpha_{t-1}(y')          (eq. 8)

is computed with a separable convolution and normalised every frame (the
numerically safe form; the normalisers give the log-likelihood). The
estimate is the argmax of alpha_t (eq. 1), or of the smoothed marginal
``p(y^t | x^1..x^T)`` with forward-backward.

Messages are kept on the bounding box of their support: cells below
``prune`` times the message maximum are dropped, so a frame costs a few
thousand cells instead of the whole image. ``prune=0`` keeps every cell and
is exactly the dense algorithm.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

#: A box on the grid: (row0, row1, col0, col1), half-open.
Box = tuple[int, int, int, int]

#: emission(t, box) -> (row1-row0, col1-col0) float64, non-negative.
EmissionFn = Callable[[int, Box], np.ndarray]


@dataclass(frozen=True)
class ImageGrid:
    """A regular grid over the image: cell ``(r, c)`` is at ``(x0 + c*stride, y0 + r*stride)`` px."""

    x0: float
    y0: float
    stride: float
    rows: int
    cols: int

    @classmethod
    def over_image(cls, width: int, height: int, stride: float) -> "ImageGrid":
        """Cells every ``stride`` px covering a ``width x height`` image (continuous coords)."""
        cols = max(1, int(np.ceil(width / stride)))
        rows = max(1, int(np.ceil(height / stride)))
        return cls(stride / 2, stride / 2, float(stride), rows, cols)

    @property
    def full(self) -> Box:
        return (0, self.rows, 0, self.cols)

    def centres(self, box: Box) -> tuple[np.ndarray, np.ndarray]:
        """Image coordinates ``(xs (w,), ys (h,))`` px of the cells of ``box``."""
        r0, r1, c0, c1 = box
        return self.x0 + np.arange(c0, c1) * self.stride, self.y0 + np.arange(r0, r1) * self.stride

    def box_around(self, x0: float, y0: float, x1: float, y1: float) -> Box:
        """Smallest box holding the image rectangle ``[x0, x1] x [y0, y1]``, clipped to the grid."""
        c0 = int(np.floor((x0 - self.x0) / self.stride)); c1 = int(np.ceil((x1 - self.x0) / self.stride)) + 1
        r0 = int(np.floor((y0 - self.y0) / self.stride)); r1 = int(np.ceil((y1 - self.y0) / self.stride)) + 1
        return clip_box((r0, r1, c0, c1), self)


def clip_box(box: Box, grid: ImageGrid) -> Box:
    r0, r1, c0, c1 = box
    r0, c0 = max(r0, 0), max(c0, 0)
    r1, c1 = min(r1, grid.rows), min(c1, grid.cols)
    return (r0, max(r1, r0), c0, max(c1, c0))


def gaussian_kernel(sigma_px: float, stride: float, truncate: float = 4.0) -> np.ndarray:
    """``(2r+1,)`` 1-D transition kernel on the grid, summing to 1 (r = ceil(truncate*sigma/stride))."""
    s = sigma_px / stride
    r = max(1, int(np.ceil(truncate * s)))
    k = np.exp(-0.5 * (np.arange(-r, r + 1) / s) ** 2)
    return k / k.sum()


@dataclass(frozen=True)
class Transition:
    """A transition kernel: a mixture of separable, isotropic Gaussians on the grid.

    ``components``: ``((weight, kernel_1d), ...)``, weights summing to 1. The
    seed's transition is one Gaussian (sigma 3 px). A second, wide component
    with a small weight gives the heavy tail real motion has: a foot at rest
    for a second, then a step of 50 px in two frames.
    """

    components: tuple[tuple[float, np.ndarray], ...]

    @property
    def radius(self) -> int:
        return max(len(k) // 2 for _, k in self.components)


def transition(sigma_px: float, stride: float, truncate: float = 4.0, jump_fraction: float = 0.0,
               jump_sigma_px: float | None = None) -> Transition:
    """The seed's Gaussian (``sigma_px``), mixed with weight ``jump_fraction`` with a wide one."""
    comps = [(1.0 - jump_fraction, gaussian_kernel(sigma_px, stride, truncate))]
    if jump_fraction > 0 and jump_sigma_px:
        comps.append((jump_fraction, gaussian_kernel(jump_sigma_px, stride, truncate)))
    return Transition(tuple(comps))


def _as_transition(kernel) -> Transition:
    return kernel if isinstance(kernel, Transition) else Transition(((1.0, np.asarray(kernel)),))


def dense_transition(grid: ImageGrid, kernel) -> np.ndarray:
    """``(N, N)`` transition matrix ``T[i, j] = p(y=i | y'=j)`` over all ``N = rows*cols`` cells.

    The reference for tests: the product of the 1-D kernels, zero beyond
    their radius, no renormalisation at the image border (as the convolution).
    """
    rr, cc = np.meshgrid(np.arange(grid.rows), np.arange(grid.cols), indexing="ij")
    rr, cc = rr.ravel(), cc.ravel()
    dr = rr[:, None] - rr[None, :]
    dc = cc[:, None] - cc[None, :]
    out = np.zeros((rr.size, rr.size))
    for w, k in _as_transition(kernel).components:
        r = len(k) // 2
        inside = (np.abs(dr) <= r) & (np.abs(dc) <= r)
        out += w * np.where(inside, k[np.clip(dr + r, 0, 2 * r)] * k[np.clip(dc + r, 0, 2 * r)], 0.0)
    return out


def _grow(box: Box, r: int, grid: ImageGrid) -> Box:
    r0, r1, c0, c1 = box
    return clip_box((r0 - r, r1 + r, c0 - r, c1 + r), grid)


def _intersect(a: Box, b: Box) -> Box:
    r0, c0 = max(a[0], b[0]), max(a[2], b[2])
    return (r0, max(r0, min(a[1], b[1])), c0, max(c0, min(a[3], b[3])))


def _band(dst0: int, dst_n: int, src0: int, src_n: int, kernel: np.ndarray) -> np.ndarray:
    """``(dst_n, src_n)`` banded matrix ``B[i, k] = kernel[r + (dst0 + i) - (src0 + k)]`` (0 beyond r)."""
    r = len(kernel) // 2
    padded = np.concatenate([[0.0], kernel, [0.0]])  # index 0 and 2r+2 are the zeros beyond the radius
    d = np.subtract.outer(np.arange(dst0 - src0 + r + 1, dst0 - src0 + r + 1 + dst_n), np.arange(src_n))
    return padded.take(np.clip(d, 0, 2 * r + 2))


def _blur_into(values: np.ndarray, src: Box, dst: Box, kernel: Transition) -> np.ndarray:
    """Convolve ``values`` (on box ``src``, zero elsewhere) with the separable kernel, on box ``dst``.

    As two small matrix products (rows, then columns): the message is
    compact, so this costs far less than filtering a padded buffer.
    """
    out = None
    for w, k in kernel.components:
        ky = _band(dst[0], dst[1] - dst[0], src[0], src[1] - src[0], k)
        kx = _band(dst[2], dst[3] - dst[2], src[2], src[3] - src[2], k)
        part = w * (ky @ values @ kx.T)
        out = part if out is None else out + part
    return out


def _prune(values: np.ndarray, box: Box, prune: float) -> tuple[np.ndarray, Box]:
    if prune <= 0:
        return values, box
    keep = values > prune * values.max()
    rows = np.nonzero(keep.any(1))[0]
    cols = np.nonzero(keep.any(0))[0]
    r0, r1, c0, c1 = rows[0], rows[-1] + 1, cols[0], cols[-1] + 1
    return values[r0:r1, c0:c1], (box[0] + r0, box[0] + r1, box[2] + c0, box[2] + c1)


@dataclass
class Messages:
    """Per-frame messages of one joint: ``values[t]`` on ``boxes[t]``, each summing to 1."""

    values: list[np.ndarray]
    boxes: list[Box]
    log_likelihood: float
    restarts: list[int]


def forward(
    emission: EmissionFn, num_frames: int, grid: ImageGrid, kernel, start_boxes: list[Box],
    prune: float = 1e-9, clamp: dict[int, tuple[float, float]] | None = None,
    support: Callable[[int], Box] | None = None,
) -> tuple[Messages, list[np.ndarray]]:
    """Forward recursion (eq. 8) for one joint over ``num_frames`` frames.

    ``start_boxes[t]``: where frame ``t``'s emission may be non-zero (the
    detector's crop); used at the first frame and to restart a chain whose
    mass vanished. ``clamp[t] = (x, y)``: frame ``t`` is known to be at that
    image location; its observation becomes a delta on the nearest cell.

    Returns the forward messages (normalised alpha) and the emissions on the
    same boxes (for the backward pass).

    ``support(t)``: a box outside which frame ``t``'s emission is negligible
    (the heatmap's blob). Given, the wide components of the transition are
    evaluated only where they meet it: far from the blob, emission x tail is
    below ``prune`` anyway, and the wide reach would otherwise cost most of
    the time. Without it the recursion is exact.
    """
    kernel = _as_transition(kernel)
    r = kernel.radius
    r_narrow = len(kernel.components[0][1]) // 2
    values, boxes, ems, restarts = [], [], [], []
    loglik = 0.0
    for t in range(num_frames):
        if t == 0:
            box = start_boxes[0]
            prior = np.ones((box[1] - box[0], box[3] - box[2]))
        else:
            box = _grow(boxes[-1], r, grid)
            if support is not None and r > r_narrow:
                box = _union(_grow(boxes[-1], r_narrow, grid), _intersect(box, support(t)))
            prior = _blur_into(values[-1], boxes[-1], box, kernel)
        if clamp and t in clamp:
            e = _delta(grid, box, clamp[t])
            if not e.any():  # the clamp lies outside the prior's reach: restart there
                restarts.append(t)
                box = _cell_box(grid, clamp[t])
                prior = np.ones((1, 1))
                e = np.ones((1, 1))
        else:
            e = emission(t, box)
        a = prior * e
        s = a.sum()
        if not np.isfinite(s) or s <= 0:  # no mass where the prior reaches: restart the chain
            restarts.append(t)
            box = start_boxes[t]
            e = emission(t, box)
            a = e.copy()
            s = a.sum()
            if s <= 0:
                a = np.ones_like(a)
                s = a.sum()
        loglik += float(np.log(s))
        a = a / s
        a, pbox = _prune(a, box, prune)
        e = e[pbox[0] - box[0]:pbox[1] - box[0], pbox[2] - box[2]:pbox[3] - box[2]]
        values.append(a)
        boxes.append(pbox)
        ems.append(e)
    return Messages(values, boxes, loglik, restarts), ems


def backward_marginals(fwd: Messages, ems: list[np.ndarray], grid: ImageGrid, kernel) -> Messages:
    """Smoothed marginals ``p(y^t | x^1..x^T)`` from the forward messages (forward-backward).

    beta_t(y) = sum_{y''} T(y'' | y) e_{t+1}(y'') beta_{t+1}(y''), restricted
    to the forward messages' boxes; gamma_t = alpha_t * beta_t, normalised.
    """
    kernel = _as_transition(kernel)
    n = len(fwd.values)
    out_v: list[np.ndarray] = [None] * n  # type: ignore[list-item]
    beta = np.ones_like(fwd.values[-1])
    out_v[-1] = fwd.values[-1]
    for t in range(n - 2, -1, -1):
        if t + 1 in fwd.restarts:  # the chain was cut here: no information flows back
            beta = np.ones_like(fwd.values[t])
        else:
            b = ems[t + 1] * beta
            beta = _blur_into(b, fwd.boxes[t + 1], fwd.boxes[t], kernel)
            m = beta.max()
            beta = beta / m if m > 0 else np.ones_like(beta)
        g = fwd.values[t] * beta
        s = g.sum()
        out_v[t] = g / s if s > 0 else fwd.values[t]
    return Messages(out_v, list(fwd.boxes), fwd.log_likelihood, list(fwd.restarts))


def _union(a: Box, b: Box) -> Box:
    if b[1] <= b[0] or b[3] <= b[2]:
        return a
    return (min(a[0], b[0]), max(a[1], b[1]), min(a[2], b[2]), max(a[3], b[3]))


def _cell_box(grid: ImageGrid, xy: tuple[float, float]) -> Box:
    c = int(round((xy[0] - grid.x0) / grid.stride)); r = int(round((xy[1] - grid.y0) / grid.stride))
    c = min(max(c, 0), grid.cols - 1); r = min(max(r, 0), grid.rows - 1)
    return (r, r + 1, c, c + 1)


def _delta(grid: ImageGrid, box: Box, xy: tuple[float, float]) -> np.ndarray:
    e = np.zeros((box[1] - box[0], box[3] - box[2]))
    r0, _, c0, _ = _cell_box(grid, xy)
    if box[0] <= r0 < box[1] and box[2] <= c0 < box[3]:
        e[r0 - box[0], c0 - box[2]] = 1.0
    return e


def argmax_location(values: np.ndarray, box: Box, grid: ImageGrid, subcell: bool = True) -> tuple[float, float, float]:
    """Image location ``(x, y)`` px of a message's maximum and its value.

    With ``subcell``, the peak is refined by fitting a parabola to the log
    message through the maximum and its row/column neighbours (at most half
    a cell).
    """
    idx = int(np.argmax(values))
    r, c = divmod(idx, values.shape[1])
    dr = dc = 0.0
    if subcell:
        def offset(lo, mid, hi):
            lo, mid, hi = (np.log(max(v, 1e-300)) for v in (lo, mid, hi))
            den = lo - 2 * mid + hi
            return float(np.clip(0.5 * (lo - hi) / den, -0.5, 0.5)) if den < 0 else 0.0
        if 0 < c < values.shape[1] - 1:
            dc = offset(values[r, c - 1], values[r, c], values[r, c + 1])
        if 0 < r < values.shape[0] - 1:
            dr = offset(values[r - 1, c], values[r, c], values[r + 1, c])
    x = grid.x0 + (box[2] + c + dc) * grid.stride
    y = grid.y0 + (box[0] + r + dr) * grid.stride
    return x, y, float(values[r, c])
