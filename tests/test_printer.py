"""A print that fits (issue 27): printer presets, the orientation with the least overhang, the
largest size that fits the bed, the placement on the plate, and the files checked by admesh and
PrusaSlicer (skipped when they are not installed)."""
import json
import math
import re
import shutil
import subprocess
import sys
import zipfile

import numpy as np
import pytest

from mosculp.testing.bodies import carried_fit
import trimesh

from mosculp.config import SculptConfig
from mosculp.errors import MosculpError
from mosculp.sculpture.mesh import (SIMPLIFY_STEPS, closed_by_position, count_shells, from_manifold,
                                    separate_pinches, shells, simplify, simplify_closed, union_manifold)
from mosculp.sculpture.printable import PART_MM
from mosculp.sculpture.printer import (MIN_FOOT_MM2, PRINTERS, bed_of, choose_down, contact_areas,
                                       hull_candidates, plan_print, support_areas)
from mosculp.stages import sculpt as sculpt_stage
from mosculp.workdir import WorkDir

COS45 = math.cos(math.radians(45))


def _walking_fit(T=3, metres=0.3, fps=30.0):
    return carried_fit(T=T, metres=metres, fps=fps, camera_y=-0.869)


SMALL = dict(parts="all", detail=0.008, collection=0)          # a whole body, cheaply


@pytest.fixture(scope="module")
def default_print(tmp_path_factory, body):
    """The whole body swept 30 cm, sculpted with the default printer and print size: (work folder, stats)."""
    wd = tmp_path_factory.mktemp("print_default")
    _walking_fit().save(wd / "body.npz")
    st = sculpt_stage.run(WorkDir(wd), SculptConfig(formats=("stl", "3mf", "glb"), **SMALL), body=body).stats
    return wd, st


def _independent_overhang(mesh: trimesh.Trimesh, tol: float) -> tuple[float, float]:
    """(overhang, contact) areas of a mesh as it lies (z up, plate at its lowest point), by trimesh."""
    z = mesh.vertices[:, 2] - mesh.vertices[:, 2].min()
    down = mesh.face_normals[:, 2] < -COS45
    touch = z[mesh.faces].max(1) <= tol
    return float(mesh.area_faces[down & ~touch].sum()), float(mesh.area_faces[down & touch].sum())


def _rested(v, f, d) -> trimesh.Trimesh:
    """The mesh turned (trimesh's own alignment) so the direction ``d`` points down."""
    m = trimesh.Trimesh(v, f, process=False)
    m.apply_transform(trimesh.geometry.align_vectors(d, [0, 0, -1]))
    return m


def _boxes(*boxes) -> tuple[np.ndarray, np.ndarray]:
    """The exact union of boxes ((lo, hi) mm each) as one closed mesh."""
    parts = []
    for lo, hi in boxes:
        b = trimesh.creation.box(bounds=[lo, hi])
        parts.append((b.vertices, b.faces))
    return union_manifold(parts)


def _turned(v, seed):
    """Vertices under a random rotation (so no answer is along an axis) and that rotation."""
    q = trimesh.transformations.random_rotation_matrix(np.random.default_rng(seed).random(3))[:3, :3]
    return v @ q.T, q


def test_presets_and_beds():
    assert {k: b.mm for k, b in PRINTERS.items() if k in ("prusa-mk4", "bambu-x1", "bambu-p1", "ender-3", "form-3")} \
        == {"prusa-mk4": (250, 210, 220), "bambu-x1": (256, 256, 256), "bambu-p1": (256, 256, 256),
            "ender-3": (220, 220, 250), "form-3": (145, 145, 185)}
    assert SculptConfig().printer == "ender-3" and SculptConfig().print_size is None
    assert bed_of("ender-3").name == "Creality Ender-3"
    assert bed_of("form-3", "200x180x150").mm == (200, 180, 150)                  # --bed overrides --printer
    assert bed_of("ender-3", (300, 300, 400)).mm == (300, 300, 400)
    for kw, word in ((dict(printer="ender3000"), "unknown printer"), (dict(bed="220x220"), "width x depth x height"),
                     (dict(bed="axbxc"), "width x depth x height"), (dict(bed="8x8x8"), "too small"),
                     (dict(print_size=-0.1), "positive")):
        with pytest.raises(MosculpError, match=word) as e:
            SculptConfig(**kw)
        assert "\n" not in str(e.value), kw


def test_mushroom_stands_on_its_cap():
    """A cap (80 x 80 x 15 mm) on a stem (20 x 20 x 60): on its stem the cap's underside overhangs
    (6000 mm^2); upside down, on the cap's top, nothing does. Turned at random, so the answer is a
    convex hull face, not an axis."""
    v, f = _boxes(((-10, -10, 0), (10, 10, 65)), ((-40, -40, 60), (40, 40, 75)))
    v, q = _turned(v, seed=1)
    hull, downs = hull_candidates(v)
    over, contact = support_areas(v, f, downs, 0.01)
    i = choose_down(over, contact, float(trimesh.Trimesh(v, f).area))
    assert downs[i] @ (q @ [0, 0, 1]) > 0.9999                    # the cap's top towards the plate
    assert over[i] == pytest.approx(0, abs=1e-6) and contact[i] == pytest.approx(6400, rel=1e-6)
    stem = int(np.argmax(downs @ (q @ [0, 0, -1])))               # on its stem, as it was built
    assert over[stem] == pytest.approx(6000, rel=1e-6) and contact[stem] == pytest.approx(400, rel=1e-6)
    for j, d in enumerate(downs):                                  # every candidate, by trimesh
        o, c = _independent_overhang(_rested(v, f, d), 0.01)
        assert (o, c) == (pytest.approx(over[j], rel=1e-6, abs=1e-6), pytest.approx(contact[j], rel=1e-6, abs=1e-6))
    assert contact_areas(v, f, downs, 0.01) == pytest.approx(contact, rel=1e-6, abs=1e-6)
    sphere = trimesh.creation.icosphere(4).vertices                # 2562 directions: none beats it
    o, c = support_areas(v, f, sphere, 0.01)
    assert o.min() >= over[i] - 1e-6 and (o - c).min() >= over[i] - contact[i] - 1e-6


def test_l_shape_lies_on_its_widest_face():
    """An L (a 100 mm foot and a 100 mm upright, 20 x 20 mm bars): standing, lying on its back and
    lying flat all have no overhang; lying flat (3600 mm^2) is its widest low face. Upside down
    the foot overhangs by 80 x 20 mm."""
    v, f = _boxes(((0, 0, 0), (100, 20, 20)), ((0, 0, 0), (20, 20, 100)))
    v, q = _turned(v, seed=2)
    plan = plan_print(v / 1000, f, bed_of("ender-3"), None)        # m, as the stage gives it
    assert abs(plan.down @ (q @ [0, 1, 0])) > 0.9999                # flat on one of its two L faces
    hull, downs = hull_candidates(v)
    brute = [_independent_overhang(_rested(v, f, d), 0.01) for d in downs]     # every candidate, by trimesh
    best = min(o - c for o, c in brute)
    o, c = _independent_overhang(_rested(v, f, plan.down), 0.01)
    assert o - c == pytest.approx(best, abs=1e-6) and o == pytest.approx(0, abs=1e-6)
    no_overhang = {round(c) for o, c in brute if o < 1e-6}          # standing, on its back, on a hull edge...
    assert c == pytest.approx(3600, rel=1e-6) and {2000, 3600} <= no_overhang and max(no_overhang) == 3600
    upside = int(np.argmax(downs @ (q @ [0, 0, 1])))
    assert brute[upside][0] == pytest.approx(1600, rel=1e-6)
    up = plan_print(v / 1000, f, bed_of("ender-3"), None, upright_only=True)     # as it stands, turned about z only
    assert up.down == pytest.approx([0, 0, -1]) and up.rotation[2] == pytest.approx([0, 0, 1])


def test_choice_weighs_overhang_against_contact_and_needs_a_foot():
    over, contact = np.array([60.0, 10.0, 30.0, 12.0]), np.array([40.0, 0.0, 5.0, 0.0])   # less: 20, 10, 25, 12
    assert choose_down(over, contact, 1000.0, tie=0.0) == 1             # the least support, on a point
    assert choose_down(over, contact, 1000.0, contact >= 2, tie=0.0) == 0      # a foot is required
    assert choose_down(over, contact, 1000.0, np.array([False] * 4), tie=0.0) == 1   # none has one: all may
    assert choose_down(over, contact, 1000.0, tie=0.011) == 0           # within the tie, the first (as it stands)


def test_sheets_touching_along_an_edge_are_parted_for_the_stl(tmp_path):
    """Two cubes sharing only an edge, as separate closed meshes: an STL reader merges the shared
    positions into an edge of four triangles (not closed); parted by 1 um they read back closed."""
    a, b = trimesh.creation.box(bounds=[(0, 0, 0), (10, 10, 10)]), trimesh.creation.box(bounds=[(10, 10, 0),
                                                                                                (20, 20, 10)])
    v, f = np.vstack([a.vertices, b.vertices]), np.vstack([a.faces, b.faces + len(a.vertices)])
    trimesh.Trimesh(v, f, process=False).export(tmp_path / "touching.stl")
    assert not trimesh.load(tmp_path / "touching.stl", force="mesh").is_watertight
    parted = separate_pinches(v, f, PART_MM)
    assert 0 < np.abs(parted - v).max() <= PART_MM + 1e-12 and (np.abs(parted - v).sum(1) > 0).sum() == 4
    trimesh.Trimesh(parted, f, process=False).export(tmp_path / "parted.stl")
    back = trimesh.load(tmp_path / "parted.stl", force="mesh")
    assert back.is_watertight and back.body_count == 2 and back.volume == pytest.approx(2000, rel=1e-3)
    assert separate_pinches(a.vertices, a.faces, PART_MM) is a.vertices          # nothing touching: unchanged


def _pocket(cavity_mm: float):
    """A 10 mm cube with a cubic cavity, open to the top through a 0.03 mm slot as wide as it."""
    import manifold3d as m3d
    c = cavity_mm
    slot = m3d.Manifold.cube((c, 0.03, 6), False).translate((-c / 2, -0.015, 0))
    return m3d.Manifold.cube((10, 10, 10), True) - (m3d.Manifold.cube((c, c, c), True) + slot)


def test_simplifying_that_seals_a_big_pocket_is_rejected_for_a_finer_tolerance(tmp_path):
    """manifold3d's simplify within 0.1 mm closes the slot of a 3 mm cavity (2.8 % of the volume),
    leaving a sealed void: a second shell, still closed by position, so only the shells see it
    (seen on whole-body sculptures at print scale). Too big to fill: the print's simplification
    takes the largest tolerance that keeps the pocket open."""
    solid = _pocket(3.0)
    v, f = from_manifold(solid)
    sealed_v, sealed_f = from_manifold(solid.simplify(0.1))
    assert count_shells(f, len(v)) == 1 and count_shells(sealed_f, len(sealed_v)) == 2
    assert closed_by_position(sealed_v, sealed_f) and shells(sealed_v, sealed_f)[1].min() == pytest.approx(-27)
    sv, sf, used = simplify_closed(v, f, 0.1, PART_MM)
    steps = 0.1 * 2.0 ** (-np.arange(SIMPLIFY_STEPS) / 2)                 # tol, tol / sqrt(2), ..., tol / 8
    k = int(np.argmin(np.abs(steps - used)))
    assert k > 0 and used == pytest.approx(steps[k])
    cv, cf = from_manifold(solid.simplify(steps[k - 1]))
    assert count_shells(cf, len(cv)) == 2                               # one step coarser seals it
    trimesh.Trimesh(sv, sf, process=False).export(tmp_path / "pocket.stl")
    back = trimesh.load(tmp_path / "pocket.stl", force="mesh")
    assert back.is_watertight and back.body_count == 1
    assert back.volume == pytest.approx(solid.volume(), abs=0.03 * 3 * 5)  # within the slot's volume
    assert simplify(v, f, 0.1, gap=PART_MM)[1].shape == sf.shape


def test_a_small_void_sealed_by_simplifying_is_filled():
    """A 0.5 mm cavity (1.3e-4 of the volume) sealed at 0.1 mm is filled, as the cleaning fills
    sealed cavities: one shell, the tolerance asked for, the volume up by the cavity's."""
    solid = _pocket(0.5)
    v, f = from_manifold(solid)
    assert count_shells(*(lambda s: (s[1], len(s[0])))(from_manifold(solid.simplify(0.1)))) == 2
    sv, sf, used = simplify_closed(v, f, 0.1, PART_MM)
    lab, vol = shells(sv, sf)
    assert used == 0.1 and len(vol) == 1 and closed_by_position(sv, sf)
    assert solid.volume() + 0.5 ** 3 - 1e-3 <= vol[0] <= 1000 + 1e-6        # the cavity filled, the slot closed or not
    assert len(np.unique(sf)) == len(sv)                                # no vertex left unused


def test_default_print_fits_the_default_bed(default_print):
    wd, st = default_print
    pr = st["print"]
    stl = trimesh.load(wd / "sculpture" / "sculpture.stl", force="mesh")
    lo, hi = stl.bounds
    assert lo[2] == pytest.approx(0, abs=1e-4)                        # on the plate
    tol = SculptConfig().simplify_mm                                     # simplifying may move a point this far
    assert (lo[:2] >= 5 - tol).all() and (hi <= np.array([215, 215, 245]) + tol).all()   # 5 mm margin
    assert (lo[:2] + hi[:2]) / 2 == pytest.approx([110, 110], abs=0.2)  # centred on the bed
    room = np.array([210, 210, 245])
    assert (stl.extents / room).max() == pytest.approx(1, abs=2e-3)    # as large as fits
    assert stl.is_watertight and pr["watertight"] and pr["pieces"] == 1 and pr["fits_bed"]
    assert pr["longest_side_mm"] == pytest.approx(stl.extents.max(), abs=1e-3)
    assert pr["largest_fit_mm"] == pytest.approx(pr["longest_side_mm"], abs=0.2)
    assert pr["contact_area_mm2"] >= MIN_FOOT_MM2                        # a first layer to print
    print(f"default print: {np.round(stl.extents, 1)} mm, overhang {pr['overhang_area_mm2']:.0f} mm^2, "
          f"contact {pr['contact_area_mm2']:.1f} mm^2, down (world) {np.round(pr['orientation']['down_world'], 3)}")


def test_sculpture_json_records_bed_orientation_and_overhang(default_print):
    wd, st = default_print
    saved = json.loads((wd / "sculpture" / "print.json").read_text())["print"]
    assert saved["bed"] == {"printer": "ender-3", "name": "Creality Ender-3", "mm": [220.0, 220.0, 250.0],
                            "margin_mm": 5.0}
    o = saved["orientation"]
    r = np.array(o["rotation"])
    assert r @ r.T == pytest.approx(np.eye(3), abs=1e-9) and np.linalg.det(r) == pytest.approx(1)
    assert r @ o["down_world"] == pytest.approx([0, 0, -1], abs=1e-9)
    axis_angle = trimesh.transformations.rotation_matrix(math.radians(o["angle_deg"]), o["axis"])[:3, :3]
    assert axis_angle == pytest.approx(r, abs=1e-9)
    stl = trimesh.load(wd / "sculpture" / "sculpture.stl", force="mesh")
    over, contact = _independent_overhang(stl, 0.2)
    assert saved["overhang_area_mm2"] == pytest.approx(over, rel=1e-6)
    assert saved["contact_area_mm2"] == pytest.approx(contact, rel=1e-6, abs=1e-6)
    assert 0 < saved["overhang_area_mm2"] < 0.5 * stl.area
    # the recorded transform takes the world (the display meshes) onto the printed mesh
    with np.load(wd / "sculpture" / "display.npz") as d:
        world = d["vertices"].astype(float)
    printed = o["mm_per_m"] * world @ r.T + o["translation_mm"]
    assert printed.min(0) == pytest.approx(stl.bounds[0], abs=3.0)
    assert printed.max(0) == pytest.approx(stl.bounds[1], abs=3.0)
    for key in ("watertight", "volume_mm3", "pieces", "thin_spots", "scale"):       # the checks stay
        assert key in saved


def test_view_files_stay_in_the_world_frame(default_print):
    wd, st = default_print
    with np.load(wd / "sculpture" / "display.npz") as d:
        v = d["vertices"]
    ext = np.ptp(v, 0)
    assert abs(v[:, 2].min()) < 0.01 and 1.5 < ext[2] < 2.0 and ext.argmax() == 2   # metres, standing on the floor
    glb = trimesh.load(wd / "sculpture" / "sculpture.glb")
    assert glb.bounds[:, 1] == pytest.approx([v[:, 2].min(), v[:, 2].max()], abs=1e-3)   # glTF Y up = world Z


def test_3mf_carries_the_placement_on_the_plate(default_print):
    wd, st = default_print
    model = zipfile.ZipFile(wd / "sculpture" / "sculpture.3mf").read("3D/3dmodel.model").decode()
    (item,) = re.findall(r"<item [^>]*>", model)
    t = [float(x) for x in re.search(r'transform="([^"]+)"', item).group(1).split()]
    assert t == pytest.approx([1, 0, 0, 0, 1, 0, 0, 0, 1, 110, 110, 0])      # moved to the bed's centre
    m3 = trimesh.load(wd / "sculpture" / "sculpture.3mf", force="mesh")
    stl = trimesh.load(wd / "sculpture" / "sculpture.stl", force="mesh")
    assert m3.bounds == pytest.approx(stl.bounds, abs=1e-3)


def test_a_print_that_cannot_fit_is_refused_naming_the_largest(tmp_path, body):
    _walking_fit().save(tmp_path / "body.npz")
    fitted = sculpt_stage.run(WorkDir(tmp_path), SculptConfig(printer="form-3", formats=("stl",), **SMALL),
                              body=body).stats["print"]
    with pytest.raises(MosculpError) as e:
        sculpt_stage.run(WorkDir(tmp_path), SculptConfig(printer="form-3", print_size=0.30, formats=("stl",),
                                                         **SMALL), body=body)
    msg = str(e.value)
    largest = float(re.search(r"the largest that fits is (\d+\.\d) cm", msg).group(1))
    assert "\n" not in msg and "Formlabs Form 3" in msg and "--print-size 30 cm" in msg
    assert largest >= math.floor(fitted["largest_fit_mm"]) / 10                  # at least the default's size
    assert fitted["longest_side_mm"] < 180 + 0.1
    st = sculpt_stage.run(WorkDir(tmp_path), SculptConfig(printer="form-3", print_size=largest / 100,
                                                          formats=("stl",), **SMALL), body=body).stats["print"]
    stl = trimesh.load(tmp_path / "sculpture" / "sculpture.stl", force="mesh")
    assert stl.extents.max() == pytest.approx(largest * 10, abs=0.05) and st["fits_bed"]
    assert (stl.bounds[1] <= [145, 145, 185]).all() and (stl.bounds[0] >= 0).all()


def test_cli_printer_bed_and_refusal(tmp_path):
    _walking_fit().save(tmp_path / "body.npz")

    def cli(*a):
        return subprocess.run([sys.executable, "-m", "mosculp.cli", "sculpt", str(tmp_path), "-q", "--parts", "all",
                               "--detail", "8", "--format", "stl", "--collection", "0", *a],
                              capture_output=True, text=True, timeout=900)
    for args, word in ((["--printer", "nope"], "unknown printer"), (["--bed", "220x220"], "width x depth")):
        r = cli(*args)
        assert r.returncode == 2 and word in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr
    r = cli("--bed", "150x120x100", "--print-size", "30")
    assert r.returncode == 2 and "the largest that fits is" in r.stderr, r.stderr
    assert r.stderr.strip().splitlines() == [next(x for x in r.stderr.splitlines() if "largest" in x)]


def test_base_plate_keeps_the_sculpture_upright_on_its_plate(tmp_path, body):
    _walking_fit().save(tmp_path / "body.npz")
    pr = sculpt_stage.run(WorkDir(tmp_path), SculptConfig(base=True, formats=("stl",), **SMALL),
                          body=body).stats["print"]
    assert pr["orientation"]["upright"] and pr["orientation"]["rotation"][2] == pytest.approx([0, 0, 1])
    w, d, _ = pr["size_mm"]
    assert pr["contact_area_mm2"] > 0.8 * w * d and pr["fits_bed"]          # the plate lies on the bed
    assert (np.array(pr["size_mm"]) <= np.array([210, 210, 245]) + SculptConfig().simplify_mm).all()


def _admesh_repairs(stl) -> dict:
    """admesh's repair counters on a file (all checks and fixes, its default)."""
    out = subprocess.run(["admesh", str(stl)], capture_output=True, text=True, timeout=300).stdout
    keys = ("Degenerate facets", "Edges fixed", "Facets removed", "Facets added", "Facets reversed",
            "Backwards edges", "Normals fixed", "Number of parts")
    return {k: int(re.search(rf"{k}\s*:\s*(\d+)", out).group(1)) for k in keys}


@pytest.mark.skipif(shutil.which("admesh") is None, reason="admesh is not installed (Debian: apt-get install admesh)")
def test_admesh_needs_no_repairs(default_print):
    wd, _ = default_print
    rep = _admesh_repairs(wd / "sculpture" / "sculpture.stl")
    assert rep.pop("Number of parts") == 1 and set(rep.values()) == {0}, rep


def _slice(model, bed, out):
    w, d, h = bed
    return subprocess.run(["prusa-slicer", "--export-gcode", "--bed-shape", f"0x0,{w}x0,{w}x{d},0x{d}",
                           "--max-print-height", str(h), "--loglevel", "1", "--output", str(out), str(model)],
                          capture_output=True, text=True, timeout=900)


@pytest.mark.skipif(shutil.which("prusa-slicer") is None,
                    reason="PrusaSlicer is not installed (Debian: apt-get install prusa-slicer)")
def test_prusaslicer_slices_the_default_print_on_the_default_bed(default_print, tmp_path):
    """Headless: PrusaSlicer's command line needs no display for --export-gcode or --info."""
    wd, _ = default_print
    stl, m3 = wd / "sculpture" / "sculpture.stl", wd / "sculpture" / "sculpture.3mf"
    r = _slice(stl, (220, 220, 250), tmp_path / "ender3.gcode")
    assert r.returncode == 0, r.stderr[-2000:]
    gcode = (tmp_path / "ender3.gcode").read_text()
    assert "; estimated printing time" in gcode
    print(re.search(r"; estimated printing time \(normal mode\) = .*", gcode).group(0))
    small = _slice(stl, (145, 145, 185), tmp_path / "form3.gcode")             # the check bites
    assert small.returncode != 0 and "could not fit" in small.stderr + small.stdout
    info = subprocess.run(["prusa-slicer", "--info", str(m3)], capture_output=True, text=True, timeout=300).stdout
    seen = {k: float(v) for k, v in re.findall(r"^(min_x|min_y|min_z|max_x|max_y|max_z) = ([-\d.]+)", info, re.M)}
    b = trimesh.load(stl, force="mesh").bounds                                 # PrusaSlicer reads the 3MF's placement
    assert [seen["min_x"], seen["min_y"], seen["min_z"]] == pytest.approx(b[0], abs=0.01)
    assert [seen["max_x"], seen["max_y"], seen["max_z"]] == pytest.approx(b[1], abs=0.01)
