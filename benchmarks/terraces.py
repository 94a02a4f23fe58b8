"""The voxel terraces and their smoothing (docs/sculpture.md, "Terraces"): the surface the sculpt
stage makes (marching cubes of the occupancy blurred by 0.8 voxel) of four voxelised shapes whose
true normals are known, then each smoothing variant, and the normals' error against the truth
(degrees rms) and the radius kept (voxels; a smoothing that shrinks thins every arm):

- ``slab``: a sheet 3 voxels thick at a slope of 0.12 and 0.05 (one-voxel steps 8 voxels apart),
  its top away from the rims;
- ``ball r20`` and ``ball r5``: balls of 20 and 5 voxels' radius;
- ``arm r3``: a cylinder of 3 voxels' radius along a slanted axis, away from its ends.

Variants: the marching cubes as they are; the display's normals averaged
(``smooth_normals``, 10 rounds); the surface's Taubin rounds (``taubin``, 10); both (the sculpt
stage's default), and with 20 Taubin rounds; and plain Laplacian rounds (lambda 0.5, no inflating step) clamped to half a
voxel, the variant dropped for shrinking.

    python benchmarks/terraces.py
"""
from __future__ import annotations

import numpy as np

from mosculp.sculpture.mesh import vertex_normals
from mosculp.sculpture.smoothing import smooth_normals, taubin
from mosculp.sculpture.voxel import VoxelGrid, surface


def _shapes():
    """{name: (vertices, faces, error(v, normals) -> (deg rms, radius or nan))}."""
    out = {}
    g = np.indices((80, 80, 80)).astype(float)
    z0 = 40 + 0.12 * g[0] + 0.05 * g[1]
    occ = (np.abs(g[2] - z0) < 1.5) & (g[0] > 5) & (g[0] < 74) & (g[1] > 5) & (g[1] < 74)
    up = np.array([-0.12, -0.05, 1.0]) / np.linalg.norm([-0.12, -0.05, 1.0])

    def slab(v, n):
        top = (n[:, 2] > 0.5) & (np.abs(v[:, :2] - 40).max(1) < 25)
        return _rms(n[top], up), np.nan
    out["slab"] = (*_surface(occ), slab)
    for r, size in ((20.0, 60), (5.0, 30)):
        c = np.full(3, size / 2) + [0.3, 0.1, -0.3]
        g = np.moveaxis(np.indices((size,) * 3).astype(float), 0, -1)

        def ball(v, n, c=c):
            d = v - c
            rad = np.linalg.norm(d, axis=1)
            return _rms(n, d / rad[:, None]), rad.mean()
        out[f"ball r{r:g}"] = (*_surface(np.linalg.norm(g - c, axis=-1) <= r), ball)
    axis, c = np.array([1.0, 0.3, 0.15]) / np.linalg.norm([1.0, 0.3, 0.15]), np.array([30.2, 29.9, 30.1])
    p = np.moveaxis(np.indices((60, 60, 60)).astype(float), 0, -1) - c
    along = p @ axis
    occ = (np.linalg.norm(p - along[..., None] * axis, axis=-1) <= 3.0) & (np.abs(along) < 20)

    def arm(v, n):
        q = v - c
        t = q @ axis
        r = q - t[:, None] * axis
        rad = np.linalg.norm(r, axis=1)
        keep = np.abs(t) < 15
        return _rms(n[keep], (r / rad[:, None])[keep]), rad[keep].mean()
    out["arm r3"] = (*_surface(occ), arm)
    return out


def _surface(occ):
    return surface(occ, VoxelGrid(np.zeros(3), 1.0, occ.shape), 0.8)


def _rms(n, want) -> float:
    return float(np.sqrt((np.degrees(np.arccos(np.clip((n * want).sum(1), -1, 1))) ** 2).mean()))


def _variants(v, f):
    """{name: (vertices, normals)} of each smoothing of the surface (v, f)."""
    sv, sv20 = taubin(v, f, 1.0, rounds=10), taubin(v, f, 1.0, rounds=20)
    lap = taubin(v, f, 1.0, rounds=20, lam=0.5, mu=0.0)
    return {"marching cubes": (v, vertex_normals(v, f)),
            "normals 10": (v, smooth_normals(vertex_normals(v, f), f)),
            "Taubin 10": (sv, vertex_normals(sv, f)),
            "Taubin 10 + normals 10 (kept)": (sv, smooth_normals(vertex_normals(sv, f), f)),
            "Taubin 20 + normals 10": (sv20, smooth_normals(vertex_normals(sv20, f), f)),
            "Laplacian 20, clamped (dropped)": (lap, vertex_normals(lap, f))}


def main() -> None:
    shapes = _shapes()
    print("normal error, degrees rms (radius kept, voxels)")
    print(f"{'variant':34s}" + "".join(f"{name:>20s}" for name in shapes))
    rows = {name: _variants(v, f) for name, (v, f, _) in shapes.items()}
    for variant in next(iter(rows.values())):
        cells = []
        for name, (_, _, err) in shapes.items():
            deg, rad = err(*rows[name][variant])
            cells.append(f"{deg:.2f}" + (f" (r {rad:.2f})" if np.isfinite(rad) else ""))
        print(f"{variant:34s}" + "".join(f"{c:>20s}" for c in cells))


if __name__ == "__main__":
    main()
