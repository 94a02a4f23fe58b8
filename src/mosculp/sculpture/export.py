"""The sculpture's files: print meshes (STL, 3MF), per-part viewing files (GLB, OBJ, PLY), the
renderer's display meshes (npz) and the "collection of humans" (GLB).

Print files are in millimetres, Z up, oriented and placed on a printer's plate; viewing files
in glTF axes (Y up, metres); the display meshes in the fit's world frame (Z up, metres): only
the print files are turned.
"""
from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from .mesh import vertex_normals
from .parts import ATOMIC_NAMES, COLOURS, PartMesh
from .sweep import interpolate, world_vertices


def to_gltf(v: np.ndarray) -> np.ndarray:
    """(n, 3) world (Z up) -> (n, 3) glTF (Y up)."""
    return np.stack([v[:, 0], v[:, 2], -v[:, 1]], 1)


def write_print_files(mesh, paths: dict[str, Path], centre_mm: np.ndarray) -> dict[str, float]:
    """Write the trimesh ``mesh`` (mm, placed on the plate, the bed's corner at the origin) to
    each of ``paths`` ({format: path}, stl or 3mf); returns the seconds of each, as
    ``write_{format}_s``. The 3MF holds the mesh about ``centre_mm`` (3,), the bed's centre at
    plate level, and its build item moves it there: the placement on the plate, as 3MF keeps it."""
    import trimesh
    seconds = {}
    for fmt, p in paths.items():
        t0 = time.perf_counter()
        if fmt == "3mf":
            local = trimesh.Trimesh(mesh.vertices - centre_mm, mesh.faces, process=False)
            scene = trimesh.Scene()
            scene.add_geometry(local, node_name="sculpture", geom_name="sculpture",
                               transform=trimesh.transformations.translation_matrix(centre_mm))
            scene.export(p)
        else:
            mesh.export(p)
        seconds[f"write_{fmt}_s"] = time.perf_counter() - t0
    return seconds


def write_display(path: Path, v: np.ndarray, f: np.ndarray, part_id: np.ndarray,
                  normals: np.ndarray | None = None) -> None:
    """The renderer's meshes as npz: ``vertices`` (n, 3) float32 m, ``faces`` (m, 3) int32,
    ``normals`` (n, 3) float32 (given, or the area-weighted ones of these faces), ``part_id`` (m,)
    int16 index into ``part_names``."""
    v32 = v.astype(np.float32)
    n = vertex_normals(v32, f) if normals is None else np.asarray(normals, np.float32)
    np.savez(path, vertices=v32, faces=f.astype(np.int32), normals=n,
             part_id=part_id.astype(np.int16), part_names=np.array(ATOMIC_NAMES))


def part_scene(v: np.ndarray, f: np.ndarray, part_id: np.ndarray, names: tuple[str, ...], pbr: bool,
               normals: np.ndarray | None = None):
    """Display meshes ((n, 3) world m, (m, 3) faces, (m,) part index) -> a trimesh Scene in glTF
    axes with one geometry per part of ``names`` (in that order), coloured per face; ``pbr``:
    a PBR material of the part's colour as well (GLB). Each geometry carries vertex normals:
    ``normals`` (n, 3) world unit vectors when given (the shared surface's, so a part's edge
    is shaded as its neighbour's), else the area-weighted ones of ``f``. Without them a viewer
    (three.js's GLTFLoader, Blender) shades every triangle flat."""
    import trimesh
    scene = trimesh.Scene()
    normals = vertex_normals(v, f) if normals is None else np.asarray(normals, np.float64)
    for a in names:
        sel = part_id == ATOMIC_NAMES.index(a)
        if not sel.any():
            continue
        fk = f[sel]
        used, inv = np.unique(fk, return_inverse=True)
        col = np.round(np.array(COLOURS[a] + (1.0,)) * 255).astype(np.uint8)
        mk = trimesh.Trimesh(to_gltf(v[used]), inv.reshape(-1, 3), process=False,
                             face_colors=np.tile(col, (len(fk), 1)))
        if pbr:
            mk.visual = trimesh.visual.TextureVisuals(material=trimesh.visual.material.PBRMaterial(
                name=a, baseColorFactor=col, metallicFactor=0.0, roughnessFactor=0.6))
        mk.vertex_normals = to_gltf(normals[used])          # cached on the mesh: the exporters write them
        scene.add_geometry(mk, node_name=a, geom_name=a)
    return scene


def write_view_file(path: Path, fmt: str, v: np.ndarray, f: np.ndarray, part_id: np.ndarray,
                    names: tuple[str, ...], normals: np.ndarray | None = None) -> None:
    """The display meshes as a viewing file: glb (a node and material per part), obj or ply (one
    mesh, a colour per face), each with vertex normals. Arguments as :func:`part_scene`."""
    import trimesh
    scene = part_scene(v, f, part_id, names, pbr=fmt == "glb", normals=normals)
    if fmt == "glb":
        scene.export(path)
    else:
        trimesh.util.concatenate(list(scene.geometry.values())).export(path)


def write_collection(path: Path, fit, body, part: PartMesh, times: np.ndarray) -> None:
    """The "collection of humans": ``part`` (closed) of the body at each of ``times`` (K,) fit
    frames, a node each, as a GLB. ``fit``: a BodyFit; ``body``: the Anny Body."""
    import trimesh
    V = world_vertices(fit, body, *interpolate(fit, body, times), part.vertices)
    scene = trimesh.Scene()
    for i, t in enumerate(times):
        vk = to_gltf(part.close(V[i]))
        mk = trimesh.Trimesh(vk, part.faces, process=False)
        mk.vertex_normals = vertex_normals(vk, part.faces)             # smooth shading in a viewer
        scene.add_geometry(mk, node_name=f"frame {t:.1f}")
    scene.export(path)
