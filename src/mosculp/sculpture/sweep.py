"""Poses over a time span, densified until the sweep has no gaps.

Between two fitted frames the pose is interpolated (each moving bone's rotation
by slerp, the translation linearly) and sub-samples are added until no vertex
of the chosen parts moves more than ``tol`` metres between consecutive samples.
Long spans are swept in time chunks (:func:`time_chunks`), so memory does not grow with the
clip; :func:`thin_steps` keeps, per part, only the samples that part needs.
Coordinates: the fit's world frame (floor at z = 0, Z up, metres).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch
from scipy.spatial.transform import Rotation, Slerp

from ..body.fit import BodyFit
from ..body.model import Body


@dataclass
class Sweep:
    """``times`` (S,) frame positions (fractional, relative to the fit's first frame),
    ``vertices`` (S, V, 3) float32 world-frame vertices of the selected mesh vertices
    ``index`` (V,) (indices into Anny's mesh), ``max_step`` (m) the largest vertex step
    between consecutive samples, ``tol`` the requested bound."""
    times: np.ndarray
    vertices: np.ndarray
    index: np.ndarray
    max_step: float
    tol: float


def interpolate(fit: BodyFit, body: Body, times: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Fractional frame times (S,) -> ((S, F, 3) anatomical pose, (S, 3) translation) by slerp /
    linear interpolation between the neighbouring fitted frames."""
    T = fit.num_frames
    times = np.clip(np.asarray(times, np.float64), 0, T - 1)
    frames = body.anatomical_frames.cpu().numpy().astype(np.float64)        # (F, 3, 3)
    world = np.einsum("fij,tfj->tfi", frames, fit.pose.astype(np.float64))  # (T, F, 3) world rotvecs
    F = world.shape[1]
    out = np.empty((len(times), F, 3))
    key = np.arange(T)
    for f in range(F):
        if T == 1:
            out[:, f] = world[0, f]
            continue
        out[:, f] = Slerp(key, Rotation.from_rotvec(world[:, f]))(times).as_rotvec()
    pose = np.einsum("fji,sfj->sfi", frames, out)                            # back to anatomical axes
    k0 = np.floor(times).astype(int).clip(0, max(T - 2, 0))
    a = (times - k0)[:, None]
    tr = fit.translation.astype(np.float64)
    trans = tr[k0] * (1 - a) + tr[np.minimum(k0 + 1, T - 1)] * a
    return pose, trans


def world_vertices(fit: BodyFit, body: Body, pose: np.ndarray, trans: np.ndarray, index: np.ndarray,
                   chunk: int = 256) -> np.ndarray:
    """(S, F, 3) pose, (S, 3) camera-frame translation -> (S, len(index), 3) float32 world vertices.

    The rest mesh and rest bones of the fit's phenotype are built once; per chunk of samples
    only the bone transforms are computed (Anny's kinematics), and the selected vertices are
    skinned (linear blend, Anny's weights) straight into world coordinates: on CPU by a
    compiled kernel over the non-zero weights, elsewhere by Anny's own skinning."""
    m = body.m
    out = np.empty((len(pose), len(index), 3), np.float32)
    if len(pose) == 0:
        return out
    R = torch.as_tensor(fit.world_from_camera[:3, :3], dtype=torch.float64, device=body.device)
    t = torch.as_tensor(fit.world_from_camera[:3, 3], dtype=torch.float64, device=body.device)
    idx = torch.as_tensor(np.asarray(index), device=body.device)
    with torch.no_grad():
        ph = torch.as_tensor(fit.phenotype[None], dtype=body.dtype, device=body.device)
        rest = m.get_rest_model(body.coefficients(ph))
        rv = rest["rest_vertices"][0, idx]                                      # (n, 3)
        compiled = body.device.type == "cpu"
        if compiled:
            w = m.vertex_bone_weights[idx].float().cpu().numpy()
            bi = m.vertex_bone_indices[idx].cpu().numpy().astype(np.int32)
            rv_np = rv.float().cpu().numpy()
        for s in range(0, len(pose), chunk):
            p = torch.as_tensor(pose[s:s + chunk], dtype=body.dtype, device=body.device)
            T, _ = m.get_bone_transforms(body.deltas(p), rest["rest_bone_poses"])   # (B, 104, 4, 4)
            tr = torch.as_tensor(trans[s:s + chunk], dtype=torch.float64, device=body.device)
            if compiled:                               # world = R (T v + trans) + t, folded per bone
                T = T.double()
                lin = R @ T[..., :3, :3]
                off = (T[..., :3, 3] + tr[:, None]) @ R.T + t
                W = torch.cat([lin, off[..., None]], -1).float().cpu().numpy()      # (B, 104, 3, 4)
                _skin_kernel()(W, rv_np, w, bi, out[s:s + chunk])
            else:
                V = m.get_skinned_vertices(rv[None].expand(len(p), -1, -1), T).double() + tr[:, None]
                out[s:s + chunk] = (V @ R.T + t).float().cpu().numpy()
    return out


_SKIN = None


def _skin_kernel():
    """Compiled linear blend skinning: (B, J, 3, 4) transforms, (n, 3) rest vertices, (n, K)
    weights and bone indices -> writes (B, n, 3) into ``out`` (zero weights skipped)."""
    global _SKIN
    if _SKIN is None:
        import numba

        @numba.njit(parallel=True, cache=True, nogil=True)
        def kernel(W, rv, w, bi, out):                                      # pragma: no cover - compiled
            for b in numba.prange(W.shape[0]):
                for v in range(rv.shape[0]):
                    x, y, z = rv[v, 0], rv[v, 1], rv[v, 2]
                    o0 = o1 = o2 = np.float32(0.0)
                    for k in range(w.shape[1]):
                        wk = w[v, k]
                        if wk == 0:
                            continue
                        M = W[b, bi[v, k]]
                        o0 += wk * (M[0, 0] * x + M[0, 1] * y + M[0, 2] * z + M[0, 3])
                        o1 += wk * (M[1, 0] * x + M[1, 1] * y + M[1, 2] * z + M[1, 3])
                        o2 += wk * (M[2, 0] * x + M[2, 1] * y + M[2, 2] * z + M[2, 3])
                    out[b, v, 0], out[b, v, 1], out[b, v, 2] = o0, o1, o2
        _SKIN = kernel
    return _SKIN


def max_steps(V: np.ndarray, index: np.ndarray | None = None, parallel: bool = True) -> np.ndarray:
    """(S, n, 3) -> (S-1,) largest displacement between consecutive samples (m) over the
    vertices ``index`` (default: all). ``parallel=False`` when called from several threads."""
    if len(V) < 2:
        return np.zeros(0)
    index = np.arange(V.shape[1]) if index is None else np.asarray(index)
    return np.sqrt(_steps_kernel(parallel)(np.ascontiguousarray(V, np.float32), index.astype(np.int64)))


_STEPS: dict = {}


def _steps_kernel(parallel: bool):
    if parallel not in _STEPS:
        import numba

        def kernel(V, index):                                               # pragma: no cover - compiled
            out = np.zeros(V.shape[0] - 1)
            for s in numba.prange(V.shape[0] - 1):
                best = 0.0
                for q in range(index.shape[0]):
                    v = index[q]
                    d0 = V[s + 1, v, 0] - V[s, v, 0]
                    d1 = V[s + 1, v, 1] - V[s, v, 1]
                    d2 = V[s + 1, v, 2] - V[s, v, 2]
                    d = float(d0 * d0 + d1 * d1 + d2 * d2)
                    if d > best:
                        best = d
                out[s] = best
            return out
        _STEPS[parallel] = numba.njit(parallel=parallel, cache=True, nogil=True)(kernel)
    return _STEPS[parallel]


def densify(fit: BodyFit, body: Body, index: np.ndarray, start: float = 0, end: float | None = None,
            tol: float = 0.01, max_rounds: int = 4, progress=None) -> Sweep:
    """Samples of the span [start, end] (fit frames, inclusive) such that no vertex in
    ``index`` moves more than ``tol`` m between consecutive samples."""
    T = fit.num_frames
    end = T - 1 if end is None else min(float(end), T - 1)
    start = max(0.0, float(start))
    if end < start:
        raise ValueError(f"empty time span [{start}, {end}]")
    knots = np.unique(np.r_[start, np.arange(math.ceil(start), math.floor(end) + 1), end])
    times = knots
    V = world_vertices(fit, body, *interpolate(fit, body, times), index)
    for _ in range(max_rounds):
        if len(times) < 2:
            break
        step = max_steps(V)                                                 # (S-1,)
        if step.max() <= tol:
            break
        n = np.maximum(1, np.ceil(step / tol * 1.05)).astype(int)
        inner = np.concatenate([times[i] + (times[i + 1] - times[i]) * np.arange(1, n[i]) / n[i]
                                for i in range(len(times) - 1)])
        new_times = np.concatenate([times, inner])
        order = np.argsort(new_times, kind="stable")
        where = np.empty(len(order), np.int64)
        where[order] = np.arange(len(order))                               # sorted position of each
        Vn = np.empty((len(new_times),) + V.shape[1:], np.float32)
        Vn[where[:len(times)]] = V
        if len(inner):
            Vn[where[len(times):]] = world_vertices(fit, body, *interpolate(fit, body, inner), index)
        times, V = new_times[order], Vn
        if progress:
            progress(len(times))
    step = float(max_steps(V).max()) if len(times) > 1 else 0.0
    return Sweep(times, V, np.asarray(index), float(step), tol)


def time_chunks(start: float, end: float, frames: int) -> list[tuple[float, float]]:
    """The span [start, end] (frames) cut into consecutive pieces of about ``frames`` frames
    that share their ends: [(start, b1), (b1, b2), ..., (bk, end)]; one piece if it is short."""
    n = max(1, int(math.ceil((end - start) / max(frames, 1))))
    cuts = np.linspace(start, end, n + 1)
    if n > 1:                                    # cut at whole frames, where the fit has its samples
        cuts[1:-1] = np.round(cuts[1:-1])
    return [(float(a), float(b)) for a, b in zip(cuts[:-1], cuts[1:]) if b > a or n == 1]


def thin_steps(step: np.ndarray, tol: float) -> np.ndarray:
    """(S-1,) largest vertex steps (m) between consecutive samples -> indices of a subset of the
    S samples, first and last kept, such that no vertex moves more than ``tol`` m between kept
    samples: a sample is dropped while the summed largest steps since the last kept one stay
    within ``tol`` (the triangle inequality bounds the true move)."""
    if len(step) < 2:
        return np.arange(len(step) + 1)
    keep, acc = [0], 0.0
    for i, d in enumerate(step.tolist()):
        if acc + d > tol:
            if keep[-1] != i:
                keep.append(i)
            acc = d
        else:
            acc += d
    keep.append(len(step))
    return np.unique(np.array(keep))
