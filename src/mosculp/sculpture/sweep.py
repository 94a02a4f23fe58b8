"""Poses over a time span, densified until the sweep has no gaps.

Between two fitted frames the pose is interpolated (each moving bone's rotation
by slerp, the translation linearly) and sub-samples are added until no vertex
of the chosen parts moves more than ``tol`` metres between consecutive samples.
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
    frames = body._frames.cpu().numpy().astype(np.float64)                  # (F, 3, 3)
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
                   chunk: int = 64) -> np.ndarray:
    """(S, F, 3) pose, (S, 3) camera-frame translation -> (S, len(index), 3) float32 world vertices."""
    ph = torch.as_tensor(fit.phenotype[None], dtype=body.dtype, device=body.device)
    R = fit.world_from_camera[:3, :3]
    t = fit.world_from_camera[:3, 3]
    out = np.empty((len(pose), len(index), 3), np.float32)
    idx = torch.as_tensor(index, device=body.device)
    with torch.no_grad():
        for s in range(0, len(pose), chunk):
            p = torch.as_tensor(pose[s:s + chunk], dtype=body.dtype, device=body.device)
            V = body.vertices(p, ph)[:, idx]                                    # phenotype broadcast
            V = V + torch.as_tensor(trans[s:s + chunk, None], dtype=V.dtype, device=V.device)
            Rt = torch.as_tensor(R.T, dtype=V.dtype, device=V.device)
            out[s:s + chunk] = (V @ Rt + torch.as_tensor(t, dtype=V.dtype, device=V.device)).cpu().numpy()
    return out


def max_steps(V: np.ndarray, chunk: int = 128) -> np.ndarray:
    """(S, n, 3) -> (S-1,) largest vertex displacement between consecutive samples (m)."""
    out = np.empty(max(len(V) - 1, 0))
    for s in range(0, len(V) - 1, chunk):
        d = V[s + 1:s + chunk + 1] - V[s:s + chunk][:len(V[s + 1:s + chunk + 1])]
        out[s:s + len(d)] = np.sqrt(np.einsum("snk,snk->sn", d, d).max(1))
    return out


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
        Vn = np.empty((len(new_times),) + V.shape[1:], np.float32)
        Vn[:len(times)] = V
        if len(inner):
            Vn[len(times):] = world_vertices(fit, body, *interpolate(fit, body, inner), index)
        new_times, Vn = new_times[order], Vn[order]
        times, V = new_times, Vn
        if progress:
            progress(len(times))
    step = float(max_steps(V).max()) if len(times) > 1 else 0.0
    return Sweep(times, V, np.asarray(index), float(step), tol)
