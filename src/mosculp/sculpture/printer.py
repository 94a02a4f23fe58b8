"""The sculpture on a printer's plate: bed presets, the orientation that needs the least support, the
largest size that fits, and the placement.

Frames: the input mesh is in the fit's world frame (Z up, metres) or any frame in any unit; a
rotation ``R`` takes it to the print frame (Z up, the bed at z = 0), and the print mesh is
``p = mm_per_m * R @ x + t`` in millimetres, the bed's corner at the origin, the print centred
on it. Areas are in the squared unit of the vertices they come from.
"""
from __future__ import annotations

import math
import re
from dataclasses import dataclass

import numpy as np

from ..errors import MosculpError


@dataclass(frozen=True)
class Bed:
    """A print volume: ``name`` (a printer's, or the size for a custom bed), ``mm`` (W, D, H)
    millimetres, ``printer`` the preset key (None for a custom ``--bed``)."""
    name: str
    mm: tuple[float, float, float]
    printer: str | None = None

    def usable(self, margin_mm: float) -> np.ndarray:
        """(3,) mm: the room left for the print, ``margin_mm`` from every edge of the plate and
        below the top of the volume."""
        w, d, h = self.mm
        return np.array([w - 2 * margin_mm, d - 2 * margin_mm, h - margin_mm])

    def as_dict(self, margin_mm: float) -> dict:
        """The bed as ``sculpture.json`` records it."""
        return {"printer": self.printer, "name": self.name, "mm": [float(x) for x in self.mm],
                "margin_mm": margin_mm}


PRINTERS: dict[str, Bed] = {k: Bed(n, mm, k) for k, n, mm in (
    ("ender-3", "Creality Ender-3", (220.0, 220.0, 250.0)),
    ("prusa-mk4", "Prusa MK4", (250.0, 210.0, 220.0)),
    ("prusa-mk3s", "Prusa i3 MK3S+", (250.0, 210.0, 210.0)),
    ("prusa-mini", "Prusa MINI+", (180.0, 180.0, 180.0)),
    ("bambu-x1", "Bambu Lab X1", (256.0, 256.0, 256.0)),
    ("bambu-p1", "Bambu Lab P1", (256.0, 256.0, 256.0)),
    ("bambu-a1-mini", "Bambu Lab A1 mini", (180.0, 180.0, 180.0)),
    ("form-3", "Formlabs Form 3", (145.0, 145.0, 185.0)))}
DEFAULT_PRINTER = "ender-3"           # the smallest of the common desktop FDM beds: fits the others too
MARGIN_MM = 5.0                       # clear of the plate's edges and clips, and of the gantry at the top
OVERHANG_DEG = 45.0                   # steeper than this from below needs support (the FDM rule of thumb)
CONTACT_MM = 0.2                      # within the first layer: the face lies on the plate
MIN_FOOT_MM2 = 2.0                    # PrusaSlicer finds no first layer under a foot of ~0.3 mm^2: 6x that
YAW_STEP_DEG = 1.0


def bed_of(printer: str, bed=None) -> Bed:
    """The print volume of preset ``printer`` (a key of :data:`PRINTERS`), or of ``bed`` when
    given: 'WxDxH' mm (e.g. '220x220x250') or three numbers. One-line error for a bad one."""
    if bed is None:
        if printer not in PRINTERS:
            raise MosculpError(f"--printer {printer!r}: unknown printer; choose from {', '.join(PRINTERS)} "
                               "or give --bed WxDxH in mm")
        return PRINTERS[printer]
    if isinstance(bed, str):
        parts = re.split(r"\s*[x×X*,]\s*", bed.strip())
    else:
        parts = list(bed)
    try:
        mm = tuple(float(p) for p in parts)
    except (TypeError, ValueError):
        mm = ()
    if len(mm) != 3 or not all(math.isfinite(x) for x in mm):
        raise MosculpError(f"--bed {bed!r}: give width x depth x height in mm, e.g. 220x220x250")
    if min(mm[:2]) <= 2 * MARGIN_MM + 1 or mm[2] <= MARGIN_MM + 1:
        raise MosculpError(f"--bed {bed!r}: too small for a print with a {MARGIN_MM:g} mm margin")
    return Bed(f"{mm[0]:g}x{mm[1]:g}x{mm[2]:g} mm", mm)


def face_normals_areas(v: np.ndarray, f: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(n, 3) vertices, (m, 3) faces -> ((m, 3) unit outward normals, (m,) areas)."""
    c = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    norm = np.linalg.norm(c, axis=1)
    return c / np.maximum(norm, 1e-300)[:, None], 0.5 * norm


def support_areas(v: np.ndarray, f: np.ndarray, downs: np.ndarray, contact_tol: float,
                  overhang_deg: float = OVERHANG_DEG,
                  lowest: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """For each of ``downs`` (c, 3) unit directions, the mesh ((n, 3) vertices, (m, 3) faces)
    resting with that direction towards the plate -> ((c,) overhang area, (c,) contact area).
    Overhang: faces whose outward normal is within ``overhang_deg`` of straight down and that do
    not lie on the plate; contact: those that do (every vertex within ``contact_tol``, vertex
    units, of the plate; a number or one per direction). ``lowest`` (c,): the plate's height
    along each direction, when the faces are a sample and may miss the lowest vertex (default:
    the vertices' own)."""
    n, a = face_normals_areas(v, f)
    lim = math.cos(math.radians(overhang_deg))
    tol = np.broadcast_to(np.asarray(contact_tol, float), (len(downs),))
    over, contact = np.zeros(len(downs)), np.zeros(len(downs))
    for i, d in enumerate(np.asarray(downs, float)):
        down = n @ d > lim
        h = v @ d
        plate = h.max() if lowest is None else lowest[i]
        on_plate = (plate - h)[f[down]].max(1) <= tol[i]           # height above the plate
        contact[i] = a[down][on_plate].sum()
        over[i] = a[down][~on_plate].sum()
    return over, contact


def contact_areas(v: np.ndarray, f: np.ndarray, downs: np.ndarray, contact_tol,
                  overhang_deg: float = OVERHANG_DEG) -> np.ndarray:
    """:func:`support_areas`'s contact alone -> (c,), on every face but cheaply: only the faces
    whose centre lies within ``contact_tol`` (a number or (c,)) of the plate are looked at."""
    tol = np.broadcast_to(np.asarray(contact_tol, float), (len(downs),))
    lim = math.cos(math.radians(overhang_deg))
    centre = v.astype(np.float32)[f].mean(1)
    out = np.zeros(len(downs))
    for i, d in enumerate(np.asarray(downs, float)):
        h = v @ d
        plate = h.max()
        near = f[centre @ d.astype(np.float32) >= plate - tol[i] - 1e-6 * abs(plate)]   # float32 slack
        low = near[(plate - h[near]).max(1) <= tol[i]]
        if len(low):
            n, a = face_normals_areas(v, low)
            out[i] = a[n @ d > lim].sum()
    return out


def hull_candidates(v: np.ndarray, hull_facets: int = 24) -> tuple[np.ndarray, np.ndarray]:
    """(n, 3) vertices -> ((k, 3) the convex hull's vertices, (c, 3) unit directions to try
    towards the plate): the six axes, then the outward normals of the hull's largest flat faces
    (where the mesh can rest), no two within a degree of each other."""
    from scipy.spatial import ConvexHull
    axes = np.vstack([np.eye(3), -np.eye(3)])[[5, 2, 0, 3, 1, 4]]    # -z (as it stands) first
    try:
        hull = ConvexHull(v)
    except Exception:                                                # flat or degenerate: axes only
        return v, axes
    nrm = hull.equations[:, :3]
    tri = v[hull.simplices]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    key, inv = np.unique(np.round(nrm, 3), axis=0, return_inverse=True)   # qhull splits flat faces
    inv = inv.ravel()
    first = np.full(len(key), len(inv))
    np.minimum.at(first, inv, np.arange(len(inv)))
    out = list(axes)
    for j in np.argsort(-np.bincount(inv, area, len(key)))[:4 * hull_facets]:
        d = nrm[first[j]] / np.linalg.norm(nrm[first[j]])
        if len(out) < 6 + hull_facets and (np.array(out) @ d).max() < math.cos(math.radians(1.0)):
            out.append(d)
    return v[hull.vertices], np.array(out)


def choose_down(over: np.ndarray, contact: np.ndarray, total_area: float, allowed: np.ndarray | None = None,
                tie: float = 0.005) -> int:
    """The candidate that needs the least support for what it stands on: the least overhang area
    less contact area ((c,) each), so of two rests with equal overhang the widest low face wins,
    and a wide face on the plate outweighs as much overhang elsewhere. Of those within ``tie`` of
    the mesh's ``total_area`` of the least, the first: candidates come as it stands first. Only
    ``allowed`` (c,) bool ones, when given and any is."""
    score = over - contact
    if allowed is not None and allowed.any():
        score = np.where(allowed, score, np.inf)
    return int(np.flatnonzero(score <= score.min() + tie * total_area)[0])


def rotation_to_down(d: np.ndarray) -> np.ndarray:
    """(3,) unit direction -> the (3, 3) smallest rotation taking it to straight down (0, 0, -1)."""
    d = np.asarray(d, float) / np.linalg.norm(d)
    b = np.array([0.0, 0.0, -1.0])
    c = float(d @ b)
    if c > 1 - 1e-12:
        return np.eye(3)
    if c < -1 + 1e-12:                                # straight up: turn over about x
        return np.diag([1.0, -1.0, -1.0])
    k = np.cross(d, b)
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + K + K @ K / (1 + c)


def rot_z(deg: float) -> np.ndarray:
    """(3, 3) rotation by ``deg`` degrees about the vertical."""
    c, s = math.cos(math.radians(deg)), math.sin(math.radians(deg))
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def fit_on_bed(p: np.ndarray, room_mm: np.ndarray, step_deg: float = YAW_STEP_DEG) -> tuple[float, float]:
    """(k, 3) points standing in the print frame (any unit u), (3,) mm of room -> (the turn about
    the vertical, degrees in [0, 180), and the largest scale, mm per u, at which the turned points'
    box fits the room). The first best turn wins, so a print that fits square stays unturned."""
    from scipy.spatial import ConvexHull
    xy = p[:, :2] - p[:, :2].mean(0)
    try:
        xy = xy[ConvexHull(xy).vertices]                     # the box of a turned set is its hull's
    except Exception:
        pass
    deg = np.arange(0.0, 180.0, step_deg)
    c, s = np.cos(np.radians(deg)), np.sin(np.radians(deg))
    x = xy[:, :1] * c - xy[:, 1:] * s                         # (k, turns)
    y = xy[:, :1] * s + xy[:, 1:] * c
    ext = np.stack([np.ptp(x, 0), np.ptp(y, 0), np.full(len(deg), np.ptp(p[:, 2]))], 1)
    scale = (room_mm / np.maximum(ext, 1e-300)).min(1)
    best = int(np.argmax(scale))
    return float(deg[best]), float(scale[best])


@dataclass(frozen=True)
class Placement:
    """How the world mesh goes on the plate: ``rotation`` (3, 3) world -> print frame (``down``
    (3,), a world direction, to straight down, then ``yaw_deg`` about the vertical); ``mm_per_m``
    print mm per world m; ``largest_m`` the longest side of the largest print that fits, m;
    ``overhang``/``contact`` world m^2 in that orientation; ``candidates`` the orientations tried."""
    rotation: np.ndarray
    down: np.ndarray
    yaw_deg: float
    mm_per_m: float
    largest_m: float
    overhang: float
    contact: float
    candidates: int

    def as_dict(self, translation_mm: np.ndarray) -> dict:
        """The orientation as ``sculpture.json`` records it, with the placement ``translation_mm``
        (3,): print mm = mm_per_m * rotation @ world m + translation_mm."""
        from scipy.spatial.transform import Rotation
        rv = Rotation.from_matrix(self.rotation).as_rotvec()
        angle = float(np.linalg.norm(rv))
        axis = rv / angle if angle > 1e-12 else np.array([0.0, 0.0, 1.0])
        return {"rotation": self.rotation.tolist(), "axis": axis.tolist(), "angle_deg": math.degrees(angle),
                "down_world": self.down.tolist(), "upright": bool(self.down[2] < -1 + 1e-9),
                "yaw_deg": self.yaw_deg, "mm_per_m": self.mm_per_m,
                "translation_mm": [float(x) for x in translation_mm], "candidates": self.candidates}


def candidate_fits(hull: np.ndarray, downs: np.ndarray, room_mm: np.ndarray) -> tuple[np.ndarray, ...]:
    """For each of ``downs`` (c, 3), the hull ((k, 3) world m) resting on it: ((c,) turn about
    the vertical, degrees; (c,) largest scale that fits ``room_mm``, mm per m; (c,) longest side
    of the turned box, m)."""
    out = np.zeros((3, len(downs)))
    for i, d in enumerate(downs):
        r0 = rotation_to_down(d)
        yaw, scale = fit_on_bed(hull @ r0.T, room_mm)
        out[:, i] = yaw, scale, np.ptp(hull @ (rot_z(yaw) @ r0).T, 0).max()
    return out[0], out[1], out[2]


def plan_print(v: np.ndarray, f: np.ndarray, bed: Bed, print_size: float | None, upright_only: bool = False,
               margin_mm: float = MARGIN_MM, max_faces: int = 200_000) -> Placement:
    """The world mesh ((n, 3) m, (m, 3) faces) on ``bed``: the orientation that needs the least
    support (:func:`choose_down`) among those where ``print_size`` (longest side, m; None: the
    largest that fits) fits and that stand on a foot of :data:`MIN_FOOT_MM2` at least (when
    any does), turned about the vertical so it can be largest. ``upright_only``: as it stands
    (e.g. on its base plate). Overhangs are summed over every k-th face, at most ``max_faces``
    (marching cubes gives millions). A one-line error when ``print_size`` fits no way, naming
    the largest that does."""
    hull, downs = hull_candidates(v)
    downs = downs[:1] if upright_only else downs
    yaw, fit_scale, longest = candidate_fits(hull, downs, bed.usable(margin_mm))
    largest = fit_scale * longest / 1000                                       # m, per candidate
    fits = np.ones(len(downs), bool) if print_size is None else print_size <= largest * (1 + 1e-9)
    if not fits.any():
        raise MosculpError(f"--print-size {print_size * 100:g} cm does not fit the {bed.name} bed "
                           f"({bed.mm[0]:g}x{bed.mm[1]:g}x{bed.mm[2]:g} mm, {margin_mm:g} mm margin): "
                           f"the largest that fits is {math.floor(largest.max() * 1000 + 1e-6) / 10:.1f} cm")
    scale = fit_scale if print_size is None else print_size * 1000 / longest   # mm per m
    step = -(-len(f) // max_faces)
    used, fs = np.unique(f[::step], return_inverse=True)
    fs = fs.reshape(-1, 3)
    over = support_areas(v[used], fs, downs, CONTACT_MM / scale, lowest=(hull @ downs.T).max(0))[0] * step
    contact = contact_areas(v, f, downs, CONTACT_MM / scale)
    allowed = fits & (contact * scale ** 2 >= MIN_FOOT_MM2)
    if not allowed.any():                                         # no foot where it fits: the widest there is
        allowed = fits & (contact == contact[fits].max())
    i = choose_down(over, contact, float(face_normals_areas(v[used], fs)[1].sum()) * step, allowed)
    rot = rot_z(yaw[i]) @ rotation_to_down(downs[i])
    return Placement(rot, downs[i], float(yaw[i]), float(scale[i]), float(largest[i]), float(over[i]),
                     float(contact[i]), len(downs))


def place_on_bed(p: np.ndarray, bed: Bed) -> tuple[np.ndarray, np.ndarray]:
    """(n, 3) mm in the print frame -> (the same standing on the plate (lowest z = 0), its box
    centred on the bed; the (3,) mm translation applied)."""
    lo, hi = p.min(0), p.max(0)
    t = np.array([bed.mm[0] / 2 - (lo[0] + hi[0]) / 2, bed.mm[1] / 2 - (lo[1] + hi[1]) / 2, -lo[2]])
    return p + t, t


def plate_summary(v: np.ndarray, f: np.ndarray, bed: Bed, placement: Placement, translation_mm: np.ndarray,
                  margin_mm: float = MARGIN_MM) -> dict:
    """The print on the plate, from the mesh read back from its file ((n, 3) mm, (m, 3) faces):
    the bed, the orientation, the overhang and contact areas (mm^2), the size (mm) and whether it
    lies inside the bed's volume."""
    over, contact = support_areas(v, f, np.array([[0.0, 0.0, -1.0]]), CONTACT_MM)
    lo, hi = v.min(0), v.max(0)
    inside = bool((lo >= -1e-3).all() and (hi <= np.array(bed.mm) + 1e-3).all())
    return {"bed": bed.as_dict(margin_mm), "orientation": placement.as_dict(translation_mm),
            "overhang_area_mm2": float(over[0]), "contact_area_mm2": float(contact[0]),
            "overhang_deg": OVERHANG_DEG, "size_mm": [float(x) for x in hi - lo],
            "largest_fit_mm": placement.largest_m * 1000, "fits_bed": inside}
