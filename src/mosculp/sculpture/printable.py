"""The sculpture as a print: the optional base plate, the checks.

Occupancies and body-scale meshes are in the fit's world frame (floor z = 0, Z up, metres);
the print mesh is in millimetres, oriented and placed on a printer's plate
(:mod:`~mosculp.sculpture.printer`).
"""
from __future__ import annotations

import numpy as np

from .voxel import VoxelGrid

PART_MM = 0.001          # sheets that touch are parted by 1 um: 60 float32 steps at 250 mm, far below a printer's


def base_thickness(base_mm: float, mm_per_m: float) -> float:
    """The world thickness (m) that prints as ``base_mm`` mm at ``mm_per_m`` print mm per world m."""
    return base_mm / mm_per_m


def add_base(occ: np.ndarray, grid: VoxelGrid, thickness: float) -> np.ndarray:
    """(nx, ny, nz) bool -> the same with a plate under the sculpture's footprint (+1 cm margin),
    ``thickness`` m below the floor (z = 0), joined by a post to the lowest point when the
    sculpture does not reach the floor."""
    occ = occ.copy()
    z = grid.origin[2] + np.arange(grid.shape[2]) * grid.h
    plate = (z >= -thickness) & (z <= 0)
    if not plate.any():
        plate[np.argmin(np.abs(z))] = True
    foot = occ.any(2)
    ii, jj = np.nonzero(foot)
    m = max(1, int(round(0.01 / grid.h)))
    i0, i1 = max(ii.min() - m, 0), min(ii.max() + m, grid.shape[0] - 1)
    j0, j1 = max(jj.min() - m, 0), min(jj.max() + m, grid.shape[1] - 1)
    occ[i0:i1 + 1, j0:j1 + 1][:, :, plate] = True
    kp = np.nonzero(plate)[0].max()
    lowest = np.argwhere(occ[..., kp + 1:])
    if len(lowest) and lowest[:, 2].min() > 0:      # floating: a post from the lowest point down
        i, j, k = lowest[np.argmin(lowest[:, 2])]
        r = max(1, int(round(0.015 / grid.h)))
        occ[max(i - r, 0):i + r + 1, max(j - r, 0):j + r + 1, kp:kp + 1 + k + 1] = True
    return occ


def print_summary(back, pieces: int, scale: float, thin: tuple[int, np.ndarray | None]) -> dict:
    """The checks of the print: ``back``, the print mesh read back from its file (mm); ``pieces``,
    solid pieces of the occupancy; ``scale``, print m per world m; ``thin``, (count, (3,) world m
    position of the thinnest or None) of spots under the thinnest printable wall."""
    n_thin, where = thin
    return {"longest_side_mm": float(back.extents.max()), "watertight": bool(back.is_watertight),
            "winding_consistent": bool(back.is_winding_consistent), "volume_mm3": float(back.volume),
            "pieces": pieces, "shells": int(back.body_count), "triangles": int(len(back.faces)),
            "scale": scale, "thin_spots": n_thin,
            "thinnest_at_m": None if where is None else [float(x) for x in where]}


def print_warnings(checks: dict, min_wall_mm: float) -> list[str]:
    """What is wrong with a print, from :func:`print_summary`'s checks, one line each."""
    out = []
    if checks["pieces"] > 1:
        out.append(f"the printable sculpture has {checks['pieces']} separate pieces")
    if checks["thin_spots"]:
        x, y, z = checks["thinnest_at_m"]
        out.append(f"{checks['thin_spots']} spots thinner than {min_wall_mm} mm at print size, the thinnest near "
                   f"({x:.2f}, {y:.2f}, {z:.2f}) m in the world frame")
    if not checks["watertight"] or checks["volume_mm3"] <= 0:
        out.append("the printable mesh is not a closed volume")
    if not checks.get("fits_bed", True):
        out.append(f"the print ({' x '.join(f'{x:.0f}' for x in checks['size_mm'])} mm) is outside the "
                   f"{checks['bed']['name']} bed")
    return out
