"""The sculpt and print stages (``mosculp sculpt`` runs both): the fitted body in, the motion
sculpture's files out.

Sculpt (:func:`solid`): the chosen parts as closed surfaces (:mod:`~mosculp.sculpture.parts`);
swept over the span and unioned part by part, chunk by chunk in time
(:mod:`~mosculp.sculpture.union`); merged, cleaned and surfaced (:mod:`~mosculp.sculpture.voxel`);
optionally on a base plate; the display meshes the renderer draws: that surface made lighter by
vertex clustering, each triangle labelled by part (:mod:`~mosculp.sculpture.display`);
``sculpture.json`` and ``solid.npz``.

Print (:func:`printed`), which a run makes after the still and the videos: turned to need the
least support, scaled to the print size (default: the largest that fits the printer's bed),
simplified once at print scale, placed on the plate (:mod:`~mosculp.sculpture.printer`) and
checked (:mod:`~mosculp.sculpture.printable`); written (:mod:`~mosculp.sculpture.export`); the
viewing files: that print surface back in the world frame, labelled by part; ``print.json``.
``docs/sculpture.md`` has the phases and what each costs.

World frame: the fit's (floor z = 0, Z up, metres). Print files are in millimetres, Z up, on the
plate (print mm = mm_per_m * rotation @ world m + translation, as ``print.json`` records);
the display meshes and viewing files stay in the world frame (viewing files in glTF axes, Y up,
metres).
"""
from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from ..config import PRINT_FORMATS, VIEW_FORMATS, SculptConfig, span_frame
from ..errors import MosculpError
from ..progress import Progress, as_progress
from ..sculpture.display import DISPLAY_CELL, cluster_surface, label_grid, labelled_display
from ..sculpture.export import write_collection, write_display, write_print_files, write_view_file
from ..sculpture.mesh import closed_by_position, enclosed_volume, separate_pinches, simplify_closed, vertex_normals
from ..sculpture.parts import ATOMIC_NAMES, PartSet, resolve
from ..sculpture.printable import PART_MM, add_base, base_thickness, print_summary, print_warnings
from ..sculpture.printer import MARGIN_MM, Bed, Placement, bed_of, fit_on_bed, place_on_bed, plan_print, \
    plate_summary
from ..sculpture.smoothing import SURFACE_ROUNDS, normal_rounds, smooth_normals, taubin
from ..sculpture.union import SweptParts, merge_parts, part_surfaces, sweep_parts
from ..sculpture.voxel import VoxelGrid, clean_occupancy, pieces_of, surface, thin_spots
from ..workdir import WorkDir, as_workdir


@dataclass(frozen=True)
class SculptResult:
    """What the stages made. ``stats``: the content of ``sculpture.json`` (the sculpt stage's) with
    ``print.json``'s merged in once the print stage ran: ``parts``, ``method``,
    ``tol_m``, ``detail_m``, ``frames`` [start, end], ``samples``, ``max_step_m``, ``chunks``,
    ``islands_dropped``, ``triangles_swept``, ``triangles_marching_cubes``, ``triangles_display``,
    ``simplified_mm`` (the print mesh's simplification tolerance, 0: not simplified), ``print`` (checks of
    the written print file, with the ``bed``, the ``orientation``, ``overhang_area_mm2`` and
    ``contact_area_mm2``: :func:`~mosculp.sculpture.printer.plate_summary`), ``volume_m3``,
    ``warnings``, ``sample_volume_max_m3``, ``sample_volume_sum_m3``, ``files``, ``seconds``,
    ``config``. ``files``: each written file by format (stl, 3mf, obj, ply, glb, collection)."""
    stats: dict
    files: dict[str, Path]

    @classmethod
    def from_stats(cls, stats: dict) -> "SculptResult":
        """A result from ``sculpture.json``'s content (made JSON-plain, so it equals what :meth:`load` reads)."""
        stats = json.loads(json.dumps(stats, default=float))
        return cls(stats, {k: Path(v) for k, v in stats.get("files", {}).items()})

    def save(self, path: Path) -> None:
        """Write ``stats`` as ``sculpture.json`` at ``path``."""
        Path(path).write_text(json.dumps(self.stats, indent=2, default=float))

    @classmethod
    def load(cls, path: Path) -> "SculptResult":
        """Read a ``sculpture.json``; a one-line :class:`MosculpError` when it is missing or unreadable."""
        try:
            stats = json.loads(Path(path).read_text())
        except FileNotFoundError:
            raise MosculpError(f"{path} not found: run `mosculp sculpt` first") from None
        except ValueError as e:
            raise MosculpError(f"{path}: not readable JSON ({e})") from None
        if not isinstance(stats, dict) or not isinstance(stats.get("files", {}), dict):
            raise MosculpError(f"{path}: not a sculpture summary from `mosculp sculpt`")
        return cls.from_stats(with_print(stats, Path(path).parent / "print.json"))


def with_print(stats: dict, print_json: Path) -> dict:
    """``sculpture.json``'s content with the print stage's ``print.json`` (when there) merged in:
    its checks, warnings and tolerance, its files and seconds beside the sculpt stage's."""
    try:
        pr = json.loads(Path(print_json).read_text())
    except (FileNotFoundError, ValueError):
        return stats
    if not isinstance(pr, dict):
        return stats
    out = {**stats, **{k: v for k, v in pr.items() if k not in ("files", "seconds")}}
    out["files"] = {**stats.get("files", {}), **pr.get("files", {})}
    out["seconds"] = {**stats.get("seconds", {}), **pr.get("seconds", {})}
    return out


def run(workdir: WorkDir, config: SculptConfig = SculptConfig(), progress: Progress | None = None,
        body=None) -> SculptResult:
    """``mosculp sculpt``: the sculpt stage then the print stage (:func:`solid`, :func:`printed`)
    -> the whole :class:`SculptResult`. ``body``: the Anny :class:`~mosculp.body.model.Body` to
    use (else the process's CPU one, `shared_body`). One-line :class:`MosculpError` for a missing fit, unknown parts
    or a span outside the clip."""
    if body is None:
        from ..body.model import shared_body
        body = shared_body("cpu")
    solid(workdir, config, progress, body)
    return printed(workdir, config, progress, body)


def solid(workdir: WorkDir, config: SculptConfig = SculptConfig(), progress: Progress | None = None,
          body=None, cluster=None) -> SculptResult:
    """The sculpt stage: the sweep, its union and surface, and the renderer's display meshes
    (``display.npz``, the union's surface clustered and labelled by part) -> ``sculpture.json`` and
    ``solid.npz`` (:class:`Solid`, what :func:`printed` reads). No print file: a run draws the
    still from this before the print files are made. ``cluster``: a
    :class:`~mosculp.config.ClusterConfig`; when it asks for Ray, a span of more than one
    ``config.chunk_frames`` chunk is swept as Ray tasks, one per chunk (the same solid)."""
    wd, prog = as_workdir(workdir), as_progress(progress)
    fit = wd.load_body()
    names = part_names(config.parts)
    start, end = span(config, fit.fps, fit.num_frames)
    if body is None:
        from ..body.model import shared_body
        body = shared_body("cpu")
    parts = PartSet.from_body(body)
    wd.sculpture_dir.mkdir(exist_ok=True)
    wd.print_json.unlink(missing_ok=True)                   # a print of the last sculpture is stale
    stats = {"parts": list(names), "method": config.method, "tol_m": config.tol, "detail_m": config.detail,
             "frames": [float(start), float(end)]}
    from ..cluster import task_mapper
    from ..sculpture.sweep import time_chunks
    mapper = task_mapper(cluster) if len(time_chunks(start, end, config.chunk_frames)) > 1 else None
    try:
        swept = sweep_parts(fit, body, parts, names, start, end, config.tol, config.detail, config.method,
                            config.chunk_frames, prog, map_chunks=mapper)
    finally:
        if mapper is not None:
            mapper.close()
    stats.update(samples=swept.samples, max_step_m=swept.max_step, chunks=swept.chunks)
    grid, placed, occ, v, f, solid_stats, seconds, pieces = _solid(swept, config)
    stats.update(solid_stats, triangles_marching_cubes=int(len(f)),
                 volume_m3=enclosed_volume(v, f))
    vols = swept.sample_volumes
    stats["sample_volume_max_m3"], stats["sample_volume_sum_m3"] = float(vols.max()), float(vols.sum())
    t0 = time.perf_counter()
    lab = label_grid(placed, grid)
    dv, df, dpid, dn = _display((v, f), lab, placed, grid, config, prog)
    write_display(wd.display, dv, df, dpid, dn)
    stats["triangles_display"] = int(len(df))
    seconds["display_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    Solid(occ, lab, grid, v, f, -1 if pieces is None else int(pieces)).save(wd.solid)
    seconds["solid_save_s"] = time.perf_counter() - t0
    stats["files"] = {}
    stats["seconds"] = seconds
    result = SculptResult.from_stats({**stats, "config": asdict(config)})
    result.save(wd.sculpture_json)
    return result


def printed(workdir: WorkDir, config: SculptConfig = SculptConfig(), progress: Progress | None = None,
            body=None) -> SculptResult:
    """The print stage, from the sculpt stage's :class:`Solid`: turned to need the least support,
    scaled to the print size, simplified once at print scale, placed on the plate, written and
    checked (read back); then the viewing files (that print surface back in the world frame,
    labelled by part) and the collection of humans -> ``print.json``; returns the whole
    :class:`SculptResult` (``sculpture.json`` with ``print.json``)."""
    wd, prog = as_workdir(workdir), as_progress(progress)
    wd.require("sculpt")
    sculpt_stats = wd.load_json(wd.sculpture_json)
    sol = Solid.load(wd.solid)
    names = tuple(sculpt_stats["parts"])
    prog.phase("print: simplify and check", 1)
    stats, files, seconds, world_mesh = _print(wd, sol.vertices, sol.faces, sol.occupancy, sol.grid, config,
                                               None if sol.pieces < 0 else sol.pieces)
    prog(1)
    prog.close()
    t0 = time.perf_counter()
    if config.display == "labelled" and not config.base:
        wv, wf = world_mesh                 # the viewing files shaded as the display is (its normal rounds)
        rounds = normal_rounds(int(sculpt_stats.get("config", {}).get("smooth_rounds", SURFACE_ROUNDS)))
        wn = smooth_normals(vertex_normals(wv, wf), wf, rounds)
        dv, df, dpid, dn = labelled_display(wv, wf, sol.labels, sol.grid, wn)
    else:                                                   # the parts' own surfaces, as the renderer's
        with np.load(wd.display) as d:
            dv, df, dpid, dn = (d["vertices"], d["faces"].astype(np.int64), d["part_id"].astype(np.int64),
                                d["normals"])
    files.update(_view_files(wd, config, dv, df, dpid, dn, names))
    seconds["view_files_s"] = time.perf_counter() - t0
    if config.collection > 0 and "glb" in config.formats:
        if body is None:
            from ..body.model import shared_body
            body = shared_body("cpu")
        fit = wd.load_body()
        start, end = sculpt_stats["frames"]
        write_collection(wd.collection_glb, fit, body, PartSet.from_body(body).part("all"),
                         np.linspace(start, end, min(config.collection, fit.num_frames)))
        files["collection"] = wd.collection_glb
    stats["files"] = {k: str(p) for k, p in files.items()}
    stats["seconds"] = seconds
    wd.print_json.write_text(json.dumps(json.loads(json.dumps(stats, default=float)), indent=2))
    for name, fmt in (("print", "stl"), ("print", "3mf"), ("view", "glb")):
        if fmt in files:
            wd.mark_ready(name, files[fmt])
            prog.ready(name, files[fmt])
    return SculptResult.load(wd.sculpture_json)


@dataclass(frozen=True)
class Solid:
    """What the print stage needs of the sculpt stage (``solid.npz``): ``occupancy`` (nx, ny, nz)
    bool, cleaned, with a base plate when asked; ``labels`` (nx, ny, nz) int8 part index per voxel
    (-1: none; :func:`~mosculp.sculpture.display.label_grid`); ``grid``; its surface ``vertices``
    (n, 3) m world, ``faces`` (m, 3); ``pieces``: face-connected pieces of the occupancy (-1: not
    counted, with a base plate)."""
    occupancy: np.ndarray
    labels: np.ndarray
    grid: VoxelGrid
    vertices: np.ndarray
    faces: np.ndarray
    pieces: int

    def save(self, path: Path) -> None:
        """Write ``solid.npz`` (the occupancy as packed bits)."""
        np.savez(path, occupancy=np.packbits(self.occupancy, axis=None), labels=self.labels,
                 shape=np.array(self.grid.shape), origin=self.grid.origin, h=self.grid.h,
                 vertices=self.vertices, faces=self.faces.astype(np.int32), pieces=self.pieces)

    @classmethod
    def load(cls, path: Path) -> "Solid":
        """Read ``solid.npz``; a one-line :class:`MosculpError` when it is missing or unreadable."""
        try:
            with np.load(path) as z:
                shape = tuple(int(x) for x in z["shape"])
                occ = np.unpackbits(z["occupancy"], count=int(np.prod(shape))).reshape(shape).astype(bool)
                grid = VoxelGrid(np.asarray(z["origin"], np.float64), float(z["h"]), shape)
                return cls(occ, z["labels"], grid, z["vertices"], z["faces"].astype(np.int64), int(z["pieces"]))
        except FileNotFoundError:
            raise MosculpError(f"{path} not found: run `mosculp sculpt` first") from None
        except (ValueError, KeyError, OSError) as e:
            raise MosculpError(f"{path}: not a sculpture solid from `mosculp sculpt` ({e})") from None


def part_names(spec: str) -> tuple[str, ...]:
    """``SculptConfig.parts`` -> the atomic part names, in ``ATOMIC_NAMES`` order; a one-line
    error for an unknown name."""
    try:
        return resolve(spec)
    except KeyError as e:
        raise MosculpError(f"unknown body part {e}; parts: {', '.join(ATOMIC_NAMES)}; groups: all, body, "
                           "arms, legs, upper_arm.L/R, lower_arm.L/R, upper_leg.L/R, lower_leg.L/R") from None


def span(config: SculptConfig, fps: float, num_frames: int) -> tuple[float, float]:
    """The span [start, end] in fit frames (inclusive), from ``config.start``/``end`` (frames, or
    seconds as '2.5s' at ``fps``); a one-line error when it is outside frames 0..num_frames - 1."""
    start = span_frame(config.start, fps)
    end = span_frame(config.end, fps)
    start = 0 if start is None else start
    end = num_frames - 1 if end is None else end
    if not (0 <= start <= end <= num_frames - 1):
        raise MosculpError(f"span [{start}, {end}] is outside the clip's frames 0..{num_frames - 1}")
    return start, end


def _solid(swept: SweptParts, config: SculptConfig):
    """The parts merged on one grid, cleaned, optionally on a base plate, and its surface ->
    (grid, placed parts, occupancy, (n, 3) m vertices, (m, 3) faces, stats, seconds, pieces);
    ``pieces``: the occupancy's face-connected pieces, counted when cleaning (None with a base
    plate, which may join them)."""
    seconds = dict(swept.seconds)
    t0 = time.perf_counter()
    lo, base_m = swept.lo, 0.0
    if config.base:
        base_m = base_thickness(config.base_mm, _base_scale(swept.lo, swept.hi, config))
        lo = lo.copy()
        lo[2] = min(lo[2], 0.0) - base_m
    grid, placed, occ = merge_parts(swept.boxes, lo, swept.hi, swept.h)
    occ, islands, pieces = clean_occupancy(occ)
    seconds["union_clean_s"] = time.perf_counter() - t0
    if config.base:
        occ, pieces = add_base(occ, grid, base_m), None
    v, f = surface(occ, grid, max(config.smooth, 0.8))
    t1 = time.perf_counter()
    v = taubin(v, f, grid.h, config.smooth_rounds)
    seconds["surface_smooth_s"] = time.perf_counter() - t1
    seconds["union_s"] = time.perf_counter() - t0 + seconds["union_parts_s"]
    return (grid, placed, occ, v, f, {"islands_dropped": islands, "triangles_swept": swept.triangles}, seconds,
            pieces)


def _base_scale(lo: np.ndarray, hi: np.ndarray, config: SculptConfig) -> float:
    """Print mm per world m of the sculpture standing on its base plate, estimated from the box
    [lo, hi] (3,) m of the swept vertices before the surface exists (the plate juts 1 cm out)."""
    if config.print_size is not None:
        return config.print_size * 1000 / float((hi - lo).max())
    blo, bhi = lo - [0.01, 0.01, 0.0], hi + [0.01, 0.01, 0.0]
    blo[2] = min(blo[2], 0.0)
    corners = np.array(np.meshgrid(*zip(blo, bhi), indexing="ij")).reshape(3, -1).T     # the box's 8 corners
    return fit_on_bed(corners, bed_of(config.printer, config.bed).usable(MARGIN_MM))[1]


def _on_plate(v: np.ndarray, f: np.ndarray, plan: Placement, bed: Bed, simplify_mm: float):
    """The world surface ((n, 3) m, (m, 3) faces) turned, scaled, simplified (``simplify_mm``) and
    placed on the plate -> ((k, 3) mm at float32 positions, as an STL stores them (normals come
    from what the file holds); (l, 3) faces; (3,) mm translation after the turn and scale; the
    tolerance simplified within, mm, 0: not simplified). Where two sheets of the surface touch at
    a point they are parted by :data:`PART_MM`, so the STL stays closed once read back. The one
    simplification of the surface in a run: the display clusters its own
    (:func:`~mosculp.sculpture.display.cluster_surface`)."""
    p, t = place_on_bed((v @ plan.rotation.T) * plan.mm_per_m, bed)
    used = 0.0
    p = separate_pinches(p, f, PART_MM)
    if simplify_mm > 0:
        p, f, used = simplify_closed(p, f, simplify_mm, PART_MM)
        drop = np.array([0.0, 0.0, p[:, 2].min()])        # simplifying may take out the lowest vertex
        if drop[2] != 0 and closed_by_position(p - drop, f):
            p, t = p - drop, t - drop
    return p.astype(np.float32).astype(np.float64), f, t, used


def _print(wd: WorkDir, v: np.ndarray, f: np.ndarray, occ: np.ndarray, grid: VoxelGrid, config: SculptConfig,
           pieces: int | None = None):
    """Turn the surface to need the least support, scale it to the print size, simplify it, place it
    on the plate, write the print files, and check what was written (read back) -> (stats,
    {format: path}, seconds, the simplified print mesh back in the world frame ((n, 3) m, (m, 3)
    faces)). ``pieces``: the occupancy's face-connected pieces when already counted. A one-line
    error when the print size does not fit the bed."""
    import trimesh

    bed = bed_of(config.printer, config.bed)
    t0 = time.perf_counter()
    # a base plate stays below
    plan = plan_print(v, f, bed, config.print_size, upright_only=config.upright or config.base)
    seconds = {"orient_s": time.perf_counter() - t0}
    stats = {}
    t0 = time.perf_counter()
    pv, pf, shift, stats["simplified_mm"] = _on_plate(v, f, plan, bed, config.simplify_mm)
    printed = trimesh.Trimesh(pv, pf, process=False)
    seconds["simplify_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    files = {fmt: wd.sculpture_file(fmt) for fmt in PRINT_FORMATS if fmt in config.formats}
    seconds.update(write_print_files(printed, files, np.array([bed.mm[0] / 2, bed.mm[1] / 2, 0.0])))
    t1 = time.perf_counter()
    back = trimesh.load(files.get("stl") or files.get("3mf"), force="mesh") if files else printed
    seconds["read_back_s"] = time.perf_counter() - t1
    if pieces is None:
        pieces = pieces_of(occ)[1]                                         # face-connected voxels
    t1 = time.perf_counter()
    thin = thin_spots(occ, grid, config.min_wall_mm / plan.mm_per_m)
    seconds["thin_spots_s"] = time.perf_counter() - t1
    checks = print_summary(back, pieces, plan.mm_per_m / 1000, thin)
    checks.update(plate_summary(np.asarray(back.vertices), np.asarray(back.faces), bed, plan, shift))
    if thin[1] is not None:
        checks["thinnest_at_mm"] = [float(x) for x in plan.mm_per_m * plan.rotation @ thin[1] + shift]
    stats["print"] = checks
    stats["warnings"] = print_warnings(checks, config.min_wall_mm)
    seconds["print_files_and_checks_s"] = time.perf_counter() - t0
    world = (((pv - shift) / plan.mm_per_m) @ plan.rotation, pf)          # print mm = s R v + shift
    return stats, files, seconds, world


def _display(world_mesh: tuple[np.ndarray, np.ndarray], lab: np.ndarray, placed: dict, grid: VoxelGrid,
             config: SculptConfig, prog: Progress) -> tuple[np.ndarray, ...]:
    """The renderer's meshes -> ((n, 3) m vertices, (m, 3) faces, (m,) part index, (n, 3) normals or
    None). ``config.display`` "labelled": the union's surface ``world_mesh`` clustered on cubes of
    :data:`~mosculp.sculpture.display.DISPLAY_CELL` voxels
    (:func:`~mosculp.sculpture.display.cluster_surface`), each triangle labelled by part from
    ``lab`` (:mod:`~mosculp.sculpture.display`); "parts" (and with a base plate, which belongs to
    no part): each part's own surface, blurred, marching cubes and simplified within half a voxel
    (2.5 mm), part by part."""
    if config.display == "labelled" and not config.base:
        prog.phase("sculpt: display", 1)
        v, f, n = cluster_surface(*world_mesh, grid, DISPLAY_CELL, normal_rounds(config.smooth_rounds))
        out = labelled_display(v, f, lab, grid, n)
        prog(1)
        prog.close()
        return out
    dv, df, dpid = part_surfaces(placed, grid, max(config.smooth, 0.6),
                                 config.detail / 2 if config.simplify_mm > 0 else 0.0, prog, config.smooth_rounds)
    return dv, df, dpid, None


def _view_files(wd: WorkDir, config: SculptConfig, v: np.ndarray, f: np.ndarray, part_id: np.ndarray,
                normals: np.ndarray, names: tuple[str, ...]) -> dict[str, Path]:
    """Write the viewing files ``config.formats`` asks for (``normals`` (n, 3): the vertices'
    unit normals) -> {format: path}."""
    files = {}
    for fmt in VIEW_FORMATS:
        if fmt in config.formats:
            write_view_file(wd.sculpture_file(fmt), fmt, v, f, part_id, names, normals)
            files[fmt] = wd.sculpture_file(fmt)
    return files
