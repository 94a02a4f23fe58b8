"""The motion sculpture: closed parts, densification, the printable union, exports."""
import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from mosculp.testing.bodies import carried_fit
import torch
import trimesh

from mosculp.body.model import FREE_BONES
from mosculp.config import SculptConfig
from mosculp.errors import MosculpError
from mosculp.sculpture.mesh import closed_volumes, vertex_normals
from mosculp.sculpture.parts import ATOMIC_NAMES, COLOURS, NINE, PartSet
from mosculp.sculpture.voxel import VoxelGrid, VoxelUnion, surface
from mosculp.stages import sculpt as sculpt_stage
from mosculp.stages.sculpt import SculptResult
from mosculp.workdir import WorkDir


ROOT = Path(__file__).resolve().parents[1]
THREE = (ROOT / "web" / "node_modules" / "three") if shutil.which("node") else None
THREE = THREE if THREE is not None and THREE.exists() else None


def _three_meshes(path):
    """The meshes three.js's GLTFLoader makes of a GLB (web/load_glb.mjs, under node)."""
    r = subprocess.run(["node", str(ROOT / "web" / "load_glb.mjs"), str(path)], capture_output=True, text=True,
                       timeout=600)
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout)


@pytest.mark.skipif(THREE is None, reason="node or web/node_modules/three missing (install.sh installs them)")
def test_three_js_opens_the_body_glb(dance_fit):
    wd, _ = dance_fit
    (m,) = _three_meshes(wd / "body.glb")
    assert m["skinned"] and m["triangles"] == 27420
    assert m["normals"] and not m["flat"]                 # smooth-shaded: three.js shades a mesh without normals flat


@pytest.fixture(scope="module")
def parts(body):
    return PartSet.from_body(body)


def _rest(body):
    with torch.no_grad():
        return body.vertices(torch.zeros(1, len(FREE_BONES), 3), torch.full((1, 6), 0.5))[0].numpy()


def test_every_part_is_closed_and_the_nine_add_up_to_the_body(body, parts):
    V = _rest(body)
    total = 0.0
    for name in NINE + ("head", "hand.L", "hand.R", "foot.L", "foot.R", "torso"):
        pm = parts.part(name)
        m = trimesh.Trimesh(pm.posed(V), pm.faces, process=False)
        assert m.is_watertight and m.is_winding_consistent and m.volume > 0, name
        if name in NINE:
            total += m.volume
    whole = parts.part("all")
    vol = trimesh.Trimesh(whole.posed(V), whole.faces, process=False).volume
    assert total == pytest.approx(vol, rel=0.01)           # the caps close the cuts, nothing lost or doubled
    assert set(np.unique(whole.part_id)) == set(range(len(ATOMIC_NAMES)))


def test_voxel_union_of_one_body_has_its_volume(body, parts):
    pm = parts.part("all")
    P = pm.posed(_rest(body))[None]
    g = VoxelGrid.around(P[0].min(0), P[0].max(0), 0.004)
    u = VoxelUnion(g)
    u.add(P, pm.faces)
    occ = u.occupancy()
    ref = closed_volumes(P, pm.faces)[0]
    assert occ.sum() * 0.004 ** 3 == pytest.approx(ref, rel=0.02)
    v, f = surface(occ, g)
    m = trimesh.Trimesh(v, f, process=False)
    assert m.is_watertight and m.volume == pytest.approx(ref, rel=0.03)


def test_compiled_union_equals_the_numpy_one(body, parts):
    pm = parts.part("lower_arm.L")
    torch.manual_seed(3)
    with torch.no_grad():
        V = body.vertices(torch.randn(4, len(FREE_BONES), 3) * 0.3, torch.full((4, 6), 0.5)).numpy()
    P = np.stack([pm.posed(v) for v in V])
    g = VoxelGrid.around(P.reshape(-1, 3).min(0), P.reshape(-1, 3).max(0), 0.004)
    a, b = VoxelUnion(g), VoxelUnion(g)
    a.add_numpy(P, pm.faces)
    b.add(P, pm.faces)
    assert (a.occupancy() == b.occupancy()).all() and a.occupancy().sum() > 1000


def test_compiled_void_fill_running_sum_and_label_counts_equal_numpys():
    """The sculpt stage's compiled grid passes (issue 23) against their numpy and scipy
    references: the void fill (axis rays, then a flood) on 40 random grids and on a hollow box
    whose void reaches the outside only after turns; each column's running sum of a union's
    differences; the pieces' voxel counts; and pieces_of past 65,535 pieces (four-byte labels)."""
    from scipy.ndimage import label

    from mosculp.sculpture.voxel import fill_voids, fill_voids_labelled, label_sizes, pieces_of
    rng = np.random.default_rng(7)
    for t in range(40):
        o = rng.random(tuple(rng.integers(1, 16, 3))) < rng.uniform(0.2, 0.8)
        assert np.array_equal(fill_voids(o), fill_voids_labelled(o)), t
    box = np.zeros((20, 20, 20), bool)
    box[2:18, 2:18, 2:18] = True
    box[4:16, 4:16, 4:16] = False                                       # a sealed void: filled
    assert fill_voids(box)[4:16, 4:16, 4:16].all()
    box[4:6, 4:6, 16:19] = False                                        # a chimney, then a turn along x
    box[6:10, 4:6, 16:17] = False
    box[4:6, 4:6, 17:19] = True
    box[8:10, 4:6, 17:19] = False                                       # up to the outside
    filled = fill_voids(box)
    assert np.array_equal(filled, fill_voids_labelled(box)) and not filled[4:16, 4:16, 4:16].any()
    u = VoxelUnion(VoxelGrid(np.zeros(3), 0.01, (7, 9, 11)))
    u.diff[:] = rng.integers(-2, 3, u.diff.size)
    ref = np.cumsum(u.diff.reshape(7, 9, 12), axis=2)[..., :11] > 0
    assert np.array_equal(u.occupancy(), ref)
    lab = rng.integers(0, 300, (30, 40, 50)).astype(np.uint16)
    assert np.array_equal(label_sizes(lab, 299), np.bincount(lab.ravel(), minlength=300))
    dots = np.zeros((84, 84, 84), bool)
    dots[::2, ::2, ::2] = True                                          # 74,088 pieces
    lab, n = pieces_of(dots)
    assert n == label(dots)[1] == 42 ** 3 and lab.dtype.itemsize == 4 and lab.max() == n


def _moving_fit(T=5, metres=1.0, fps=30.0):
    return carried_fit(T=T, metres=metres, fps=fps)


def _sculpt(wd, body, **config) -> SculptResult:
    return sculpt_stage.run(WorkDir(wd), SculptConfig(**config), body=body)


def test_span_in_seconds_uses_the_fit_frame_rate_and_bad_spans_are_clear_errors(tmp_path, body):
    _moving_fit(fps=10.0).save(tmp_path / "body.npz")                  # 5 frames at 10 fps
    st = _sculpt(tmp_path, body, parts="hand.R", start="0.15s", end="0.3s", formats=("stl",), collection=0).stats
    assert st["frames"] == pytest.approx([1.5, 3.0]) and st["config"]["start"] == "0.15s"
    for span, word in (((3, 99), "outside"), (("0.1s", "1s"), "outside"), ((None, -1), "outside")):
        with pytest.raises(MosculpError, match=word):
            _sculpt(tmp_path, body, parts="hand.R", start=span[0], end=span[1], formats=("stl",))
    with pytest.raises(MosculpError, match="unknown body part"):
        _sculpt(tmp_path, body, parts="tail")


@pytest.mark.parametrize("tol,one_piece", [(0.01, True), (0.2, False)])
def test_densification_closes_the_gap_of_a_fast_move(tmp_path, body, tol, one_piece):
    fit = _moving_fit()
    fit.save(tmp_path / "body.npz")
    st = _sculpt(tmp_path, body, parts="lower_arm.R", tol=tol, formats=("stl",), collection=0).stats
    assert st["max_step_m"] <= tol + 1e-6
    pr = st["print"]
    assert pr["watertight"] and pr["volume_mm3"] > 0
    if one_piece:     # 0.25 m a frame, a 1 cm tolerance: ~100 samples, one swept bar
        assert st["samples"] >= 100 and pr["pieces"] == 1 and not st["warnings"]
    else:             # 20 cm steps past an 8 cm thick forearm: separate forearms, the gaps stay open
        assert st["samples"] < 20 and pr["pieces"] >= 5


def test_sculpture_built_in_time_chunks_is_the_same_solid(tmp_path, body):
    """The sweep is built chunk by chunk (bounded memory on long clips): cutting the span into
    2-frame pieces gives the same solid as one piece."""
    _moving_fit().save(tmp_path / "body.npz")
    st = {}
    for n in (2, 1000):
        st[n] = _sculpt(tmp_path, body, parts="lower_arm.R", formats=("stl",), collection=0, chunk_frames=n).stats
    assert st[2]["chunks"] > 1 and st[1000]["chunks"] == 1
    assert st[2]["max_step_m"] <= 0.01 + 1e-6 and st[2]["print"]["pieces"] == st[1000]["print"]["pieces"] == 1
    assert st[2]["volume_m3"] == pytest.approx(st[1000]["volume_m3"], rel=0.003)
    assert abs(st[2]["samples"] - st[1000]["samples"]) <= 0.02 * st[1000]["samples"]


def test_print_size_base_and_formats(tmp_path, body):
    fit = _moving_fit(T=3, metres=0.3)
    fit.save(tmp_path / "body.npz")
    res = _sculpt(tmp_path, body, parts="all", print_size=0.12, base=True, detail=0.008,
                  formats=("stl", "3mf", "glb", "obj", "ply"), collection=3)
    st = res.stats
    assert SculptResult.load(WorkDir(tmp_path).sculpture_json) == res               # sculpture.json holds it all
    assert set(res.files) == {"stl", "3mf", "glb", "obj", "ply", "collection"}
    assert all(p.exists() for p in res.files.values())
    stl = trimesh.load(st["files"]["stl"], force="mesh")
    assert max(stl.extents) == pytest.approx(120.0, rel=0.01)          # mm
    assert stl.is_watertight and stl.volume > 0
    assert st["print"]["pieces"] == 1                                  # the plate is joined
    m3 = trimesh.load(st["files"]["3mf"], force="mesh")
    assert m3.is_watertight and m3.volume == pytest.approx(stl.volume, rel=0.01)
    glb = trimesh.load(st["files"]["glb"])
    assert isinstance(glb, trimesh.Scene) and len(glb.geometry) == len(ATOMIC_NAMES)
    colours = {tuple(np.round(g.visual.material.baseColorFactor[:3])) for g in glb.geometry.values()}
    assert len(colours) == len(ATOMIC_NAMES)                            # a colour per part
    col = trimesh.load(tmp_path / "sculpture" / "collection.glb")
    assert len(col.geometry) == 3
    n_view = sum(len(g.faces) for g in glb.geometry.values())
    for fmt in ("obj", "ply"):                                          # one mesh, colour per face
        m = trimesh.load(st["files"][fmt], force="mesh", process=False)
        assert len(m.faces) == n_view, fmt
        fc = m.visual.face_colors
        assert len(np.unique(fc[:, :3], axis=0)) == len(ATOMIC_NAMES), fmt
    # vertex normals in every viewing file (a viewer shades a mesh without them flat), outwards
    assert _glb_normals(st["files"]["glb"]) == len(ATOMIC_NAMES) and _glb_normals(tmp_path / "sculpture" / "collection.glb") == 3
    assert "\nvn " in Path(st["files"]["obj"]).read_text() and b"property float nx" in Path(st["files"]["ply"]).read_bytes()
    for name, g in [*glb.geometry.items(), *col.geometry.items()]:
        n = np.asarray(g.vertex_normals)
        assert np.allclose(np.linalg.norm(n, axis=1), 1, atol=1e-3), name
        assert (n * vertex_normals(np.asarray(g.vertices), np.asarray(g.faces))).sum(1).mean() > 0.9, name
    if THREE is not None:
        assert all(m["normals"] and not m["flat"] for m in _three_meshes(st["files"]["glb"]))


def _glb_normals(path) -> int:
    """How many of a GLB's mesh primitives store vertex normals (glTF's NORMAL attribute)."""
    import pygltflib
    g = pygltflib.GLTF2().load(str(path))
    return sum(p.attributes.NORMAL is not None for m in g.meshes for p in m.primitives)


def test_simplify_and_smooth_keep_a_closed_volume(tmp_path, body):
    fit = _moving_fit(T=3, metres=0.3)
    fit.save(tmp_path / "body.npz")
    st = {}
    for name, kw in (("raw", dict(simplify_mm=0)), ("simplified", dict(simplify_mm=0.1)),
                     ("smoothed", dict(simplify_mm=0.1, smooth=1.5))):
        st[name] = _sculpt(tmp_path, body, parts="all", formats=("stl",), collection=0, **kw).stats
        m = trimesh.load(st[name]["files"]["stl"], force="mesh")
        assert m.is_watertight and m.is_winding_consistent and m.body_count == 1, name
        assert len(m.faces) == st[name]["print"]["triangles"]
    raw, simp, smooth = (st[k]["print"] for k in ("raw", "simplified", "smoothed"))
    assert st["raw"]["simplified_mm"] == 0 and 0 < st["simplified"]["simplified_mm"] <= 0.1   # the tolerance used
    assert simp["triangles"] < 0.7 * raw["triangles"]                   # fewer triangles ...
    assert simp["volume_mm3"] == pytest.approx(raw["volume_mm3"], rel=0.005)   # ... the same solid
    assert smooth["volume_mm3"] == pytest.approx(raw["volume_mm3"], rel=0.10)


def test_dance_right_lower_arm_and_whole_body_print_files(dance_fit, tmp_path):
    wd = tmp_path / "wd"                   # a copy: the fit folder is shared with other tests (and workers)
    shutil.copytree(dance_fit[0], wd, ignore=shutil.ignore_patterns("sculpture", "render"))
    for parts, span in (("lower_arm.R", []), ("all", ["--from", "0", "--to", "1s"])):
        r = subprocess.run([sys.executable, "-m", "mosculp.cli", "sculpt", str(wd), "--parts", parts,
                            "--format", "stl,3mf,glb", "-q", *span], capture_output=True, text=True, timeout=1800)
        assert r.returncode == 0, r.stderr
        assert "largest vertex step" in r.stdout
        st = SculptResult.load(wd / "sculpture" / "sculpture.json").stats        # with print.json
        assert st["max_step_m"] <= st["tol_m"] + 1e-6
        scale3 = (st["print"]["scale"] * 1000) ** 3
        for fmt in ("stl", "3mf"):
            m = trimesh.load(wd / "sculpture" / f"sculpture.{fmt}", force="mesh")
            assert m.is_watertight and m.volume > 0, (parts, fmt)
            vol = m.volume / scale3                                     # back to body-scale m^3
            assert st["sample_volume_max_m3"] < vol < st["sample_volume_sum_m3"], (parts, fmt, vol)
        assert st["print"]["shells"] == 1 and st["print"]["pieces"] == 1, parts
        glb = trimesh.load(wd / "sculpture" / "sculpture.glb")
        assert len(glb.geometry) == len(st["parts"])
        if THREE is None:
            continue
        meshes = _three_meshes(wd / "sculpture" / "sculpture.glb")
        assert sorted(m["name"] for m in meshes) == sorted(p.replace(".", "") for p in st["parts"])
        for m in meshes:                   # three.js sees the part's colour, and every triangle trimesh sees
            name = next(p for p in st["parts"] if p.replace(".", "") == m["name"])
            assert np.allclose(m["color"], np.round(np.array(COLOURS[name]) * 255) / 255, atol=1e-3), name
            assert m["triangles"] == len(glb.geometry[name].faces)


def test_sculpt_bad_requests_are_clear_errors(tmp_path):
    def cli(*a):
        return subprocess.run([sys.executable, "-m", "mosculp.cli", "sculpt", str(tmp_path), *a],
                              capture_output=True, text=True)
    r = cli()
    assert r.returncode == 2 and "mosculp fit" in r.stderr
    _moving_fit().save(tmp_path / "body.npz")
    for args, word in ((["--parts", "tail"], "unknown body part"), (["--from", "3", "--to", "99"], "outside"),
                       (["--format", "dwg"], "unknown format"), (["--from", "abc"], "seconds")):
        r = cli(*args)
        assert r.returncode == 2 and word in r.stderr and "Traceback" not in r.stderr, (args, r.stderr)


def test_thin_spots_are_found_where_the_wall_is_thin():
    from mosculp.sculpture.voxel import thin_spots
    g = VoxelGrid(np.zeros(3), 0.001, (60, 60, 60))
    occ = np.zeros(g.shape, bool)
    occ[5:25, 5:55, 5:55] = True          # a 20 mm block
    occ[40:42, 5:55, 5:55] = True         # a 2 mm wall, 35 mm further along x
    n, where = thin_spots(occ, g, 0.004)  # walls under 4 mm
    assert n > 0 and 0.039 <= where[0] <= 0.042
    n, _ = thin_spots(occ[:30], VoxelGrid(np.zeros(3), 0.001, (30, 60, 60)), 0.004)
    assert n == 0                          # the block alone is thick everywhere


@pytest.mark.parametrize("min_wall", [0.004, 0.007, 0.013])
def test_band_thin_spots_equal_the_whole_grid_check(min_wall):
    """The surface-band check finds the same spots, count and thinnest, as the whole-grid
    distance transform, on a random blobby solid cut by the grid's edge, in a grid most of whose
    tiles are empty (so the band path runs)."""
    from scipy.ndimage import gaussian_filter

    from mosculp.sculpture.voxel import band_distance, solid_tiles, thin_spots, thin_spots_whole
    rng = np.random.default_rng(3)
    occ = np.zeros((250, 61, 53), bool)
    occ[:45] = gaussian_filter(rng.random((45, 61, 53)), 2.5) > 0.5
    occ[:45, :, :3] = True                                   # solid against the grid's side
    assert solid_tiles(occ) < 0.25
    g = VoxelGrid(np.array([0.1, -0.2, 0.3]), 0.001, occ.shape)
    n, where = thin_spots(occ, g, min_wall)
    n0, where0 = thin_spots_whole(occ, g, min_wall)
    assert n0 > 0 and n == n0 and np.array_equal(where, where0)
    from scipy.ndimage import distance_transform_edt
    full = distance_transform_edt(np.pad(occ, 1))[1:-1, 1:-1, 1:-1]
    d = band_distance(occ, 4, tile=16)
    assert np.array_equal(d, np.minimum(full, 4))            # exact below the depth, tile by tile


def test_compiled_distance_to_the_outside_equals_scipys():
    """:func:`~mosculp.sculpture.voxel.outside_distance` (the compiled lower envelopes) gives
    scipy's exact distance transform of the padded grid, value for value: random grids of every
    density and shape, lines of one voxel, all solid, all empty, and a blobby solid."""
    from scipy.ndimage import distance_transform_edt, gaussian_filter

    from mosculp.sculpture.voxel import outside_distance
    rng = np.random.default_rng(11)
    cases = [rng.random(tuple(rng.integers(1, 24, 3))) < rng.uniform(0.2, 1.0) for _ in range(40)]
    cases += [np.ones((7, 1, 9), bool), np.zeros((5, 6, 7), bool), np.ones((1, 1, 1), bool),
              gaussian_filter(rng.random((90, 70, 60)), 4) > 0.5]
    for occ in cases:
        want = distance_transform_edt(np.pad(occ, 1))[1:-1, 1:-1, 1:-1]
        assert np.array_equal(outside_distance(occ), want), occ.shape


def test_label_grid_holds_the_per_part_unions_voxel_for_voxel():
    """The labelled grid is solid exactly where the parts' union is, and each voxel's label is a
    part whose own occupancy fills it (the last in ATOMIC_NAMES order where several do)."""
    from mosculp.sculpture.display import label_grid
    rng = np.random.default_rng(0)
    grid = VoxelGrid(np.zeros(3), 0.01, (30, 25, 20))
    names = ("torso", "hand.L", "forearm.R", "foot.L")
    placed = {}
    for a in names:
        i0 = rng.integers(0, 10, 3)
        placed[a] = (i0, rng.random((12, 10, 9)) > 0.6)
    full = {}
    for a, (i0, o) in placed.items():
        g = np.zeros(grid.shape, bool)
        g[i0[0]:i0[0] + o.shape[0], i0[1]:i0[1] + o.shape[1], i0[2]:i0[2] + o.shape[2]] = o
        full[a] = g
    lab = label_grid(placed, grid)
    assert np.array_equal(lab >= 0, np.logical_or.reduce(list(full.values())))
    for a, g in full.items():
        k = ATOMIC_NAMES.index(a)
        later = [full[b] for b in names if ATOMIC_NAMES.index(b) > k]
        top = g & ~np.logical_or.reduce(later) if later else g
        assert np.array_equal(lab == k, top), a


def test_labelled_display_lies_on_each_parts_own_surface(tmp_path, body):
    """The display from one labelled grid (the union's surface clustered, each triangle labelled by
    part) lies on the per-part surfaces of the old path: per part, the median distance of its
    vertices to that part's own old surface under a quarter voxel, 90 % within 3/4 voxel, under
    5 % beyond a voxel; the print, simplified from the union's surface either way, is the same."""
    from scipy.spatial import cKDTree
    fit = _moving_fit(T=3, metres=0.3)
    fit.save(tmp_path / "body.npz")
    h, d = 0.008, {}
    for mode in ("parts", "labelled"):
        st = _sculpt(tmp_path, body, parts="all", formats=("stl",), collection=0, detail=h, display=mode).stats
        with np.load(tmp_path / "sculpture" / "display.npz") as z:
            d[mode] = {k: z[k] for k in z.files} | {"print": st["print"], "triangles": st["triangles_display"],
                                                    "marching_cubes": st["triangles_marching_cubes"]}
    old, new = d["parts"], d["labelled"]
    assert new["print"] == old["print"]
    assert new["triangles"] == len(new["faces"]) < 0.4 * new["marching_cubes"], new["marching_cubes"]
    assert set(np.unique(new["part_id"])) == set(range(len(ATOMIC_NAMES)))
    for p in range(len(ATOMIC_NAMES)):
        m = trimesh.Trimesh(old["vertices"], old["faces"][old["part_id"] == p], process=False)
        samples, _ = trimesh.sample.sample_surface(m, 150000, seed=0)
        dist, _ = cKDTree(samples).query(new["vertices"][np.unique(new["faces"][new["part_id"] == p])])
        assert np.median(dist) < 0.25 * h and np.percentile(dist, 90) < 0.75 * h and (dist > h).mean() < 0.05, \
            (ATOMIC_NAMES[p], np.percentile(dist, [50, 90]), (dist > h).mean())


def test_the_display_clusters_a_surface_within_a_fraction_of_a_voxel():
    """:func:`~mosculp.sculpture.display.cluster_surface` on the marching cubes of a voxelised
    ball (r 0.2 m, 5 mm voxels): under 40 % of the triangles; its vertices as far from the
    true sphere as the marching cubes' own (within 0.05 voxel, the largest and the mean), the
    enclosed volume within 0.5 % with its sign (the orientation); every vertex used; its normals
    (the full surface's, averaged) no further from the radial than the marching cubes' own."""
    from mosculp.sculpture.display import cluster_surface
    from mosculp.sculpture.mesh import enclosed_volume
    from mosculp.sculpture.voxel import VoxelGrid, surface
    h, r = 0.005, 0.2
    grid = VoxelGrid.around(np.full(3, -r), np.full(3, r), h)
    x = [grid.origin[k] + h * np.arange(grid.shape[k]) for k in range(3)]
    X, Y, Z = np.meshgrid(*x, indexing="ij")
    v, f = surface(X ** 2 + Y ** 2 + Z ** 2 <= r * r, grid, 0.8)
    cv, cf, cn = cluster_surface(v, f, grid)
    off = lambda p: np.abs(np.linalg.norm(p, axis=1) - r) / h          # noqa: E731
    assert len(cf) < 0.4 * len(f)
    assert off(cv).max() < off(v).max() + 0.05, (off(v).max(), off(cv).max())
    assert abs(off(cv).mean() - off(v).mean()) < 0.05, (off(v).mean(), off(cv).mean())
    assert enclosed_volume(cv, cf) == pytest.approx(enclosed_volume(v, f), rel=5e-3)
    assert enclosed_volume(cv, cf) > 0
    assert cf.max() == len(cv) - 1 and np.unique(cf).size == len(cv)
    from mosculp.sculpture.mesh import vertex_normals                   # the normals: the full surface's,
    turn = lambda p, n: np.degrees(np.arccos(np.clip((n * p).sum(1) / np.linalg.norm(p, axis=1), -1, 1)))  # noqa: E731
    full = turn(v, vertex_normals(v, f))                                # smoothed (the ball's own staircase)
    assert turn(cv, cn).max() <= full.max() and turn(cv, cn).mean() < full.mean(), (full.mean(), turn(cv, cn).mean())


def _marching_cubes_of(inside, n: int):
    """The union's surface (blur 0.8 voxel, as the sculpt stage makes it) of the voxels whose
    centres ``inside((3, n, n, n) voxel coordinates)`` holds, on an n^3 grid of 1 m voxels."""
    occ = inside(np.indices((n, n, n)).astype(float))
    return surface(occ, VoxelGrid(np.zeros(3), 1.0, occ.shape), 0.8)


def _turn_deg(n: np.ndarray, want: np.ndarray) -> np.ndarray:
    """Degrees between unit normals (k, 3) and the unit directions ``want`` (k, 3) or (3,)."""
    return np.degrees(np.arccos(np.clip((n * want).sum(-1), -1, 1)))


def test_smoothing_takes_the_voxel_terraces_out_of_a_sloped_sheet_and_keeps_a_thin_arm():
    """The terraces of a 3-voxel sheet at a slope of 1 in 8 (one-voxel steps 8 voxels apart,
    barely touched by the blur): the top's normals turn 11 degrees rms from the plane's in the
    marching cubes; after the surface's Taubin rounds and the display's normal rounds under a
    third of that, every vertex within half a voxel of where it was. A thin arm (a cylinder of 3
    voxels' radius) does not shrink: its radius within 0.1 voxel of the marching cubes' and 0.15
    of the true, less spread; the closed surface stays closed, its volume within 5 % and nearer
    the true cylinder's (the blur's erosion partly undone)."""
    from mosculp.sculpture.mesh import enclosed_volume, vertex_normals
    from mosculp.sculpture.smoothing import smooth_normals, taubin
    slope = np.array([-0.12, -0.05, 1.0]) / np.linalg.norm([-0.12, -0.05, 1.0])

    def sheet(g):
        z0 = 40 + 0.12 * g[0] + 0.05 * g[1]
        return (np.abs(g[2] - z0) < 1.5) & (g[0] > 5) & (g[0] < 74) & (g[1] > 5) & (g[1] < 74)
    v, f = _marching_cubes_of(sheet, 80)
    sv = taubin(v, f, 1.0)
    top = lambda p, n: (n[:, 2] > 0.5) & (np.abs(p[:, :2] - 40).max(1) < 25)     # noqa: E731  away from the rims
    raw_n, new_n = vertex_normals(v, f), smooth_normals(vertex_normals(sv, f), f)
    raw = np.sqrt((_turn_deg(raw_n, slope)[top(v, raw_n)] ** 2).mean())
    new = np.sqrt((_turn_deg(new_n, slope)[top(sv, new_n)] ** 2).mean())
    assert raw > 9 and new < raw / 3, (raw, new)
    assert np.linalg.norm(sv - v, axis=1).max() <= 0.5 + 1e-9

    axis = np.array([1.0, 0.3, 0.15]) / np.linalg.norm([1.0, 0.3, 0.15])
    centre = np.array([30.2, 29.9, 30.1])

    def arm(g):
        p = np.moveaxis(g, 0, -1) - centre
        along = p @ axis
        return (np.linalg.norm(p - along[..., None] * axis, axis=-1) <= 3.0) & (np.abs(along) < 20)
    v, f = _marching_cubes_of(arm, 60)
    sv = taubin(v, f, 1.0)

    def radius(p):
        q = p - centre
        along = q @ axis
        return np.linalg.norm(q - along[:, None] * axis, axis=1)[np.abs(along) < 15]
    assert abs(radius(sv).mean() - radius(v).mean()) < 0.1 and abs(radius(sv).mean() - 3.0) < 0.15
    assert radius(sv).std() < radius(v).std()
    m = trimesh.Trimesh(sv, f, process=False)
    true, raw, new = np.pi * 3.0 ** 2 * 40, enclosed_volume(v, f), enclosed_volume(sv, f)
    assert m.is_watertight and new == pytest.approx(raw, rel=0.05) and abs(new - true) < abs(raw - true)


def test_compiled_neighbour_sums_equal_a_loop_over_the_triangles():
    """:func:`~mosculp.sculpture.smoothing.neighbour_sums` (numba) against a plain loop over the
    triangles and against scipy's sparse product, on a random mesh with a vertex in no triangle."""
    from mosculp.sculpture.smoothing import adjacency, neighbour_counts, neighbour_sums
    rng = np.random.default_rng(3)
    x = rng.normal(size=(40, 3))
    f = rng.integers(0, 39, size=(70, 3))
    want = np.zeros_like(x)
    for a, b, c in f:
        want[a] += x[b] + x[c]
        want[b] += x[a] + x[c]
        want[c] += x[a] + x[b]
    assert np.allclose(neighbour_sums(x, f), want) and np.allclose(adjacency(f, len(x)) @ x, want)
    assert neighbour_counts(f, len(x))[39] == 1 and neighbour_counts(f, len(x))[:39].sum() == 6 * len(f)


def test_compiled_taubin_and_normal_rounds_equal_the_sparse_ones():
    """The compiled rounds of :func:`~mosculp.sculpture.smoothing.taubin` and
    :func:`~mosculp.sculpture.smoothing.smooth_normals` against scipy's sparse product, on a
    voxelised ball's surface (each vertex's clamp reached by some)."""
    from mosculp.sculpture.mesh import vertex_normals
    from mosculp.sculpture.smoothing import adjacency, neighbour_counts, smooth_normals, taubin, taubin_sparse
    v, f = _marching_cubes_of(lambda g: np.linalg.norm(np.moveaxis(g, 0, -1) - [20.2, 19.9, 20.1], axis=-1) < 8, 40)
    inv = 1.0 / neighbour_counts(f, len(v))
    want = taubin_sparse(v, f, inv, 20, 0.6, -0.63, 0.05)
    assert np.abs(taubin(v, f, 1.0, 20, 0.6, -0.63, 0.05) - want).max() < 1e-9
    assert np.isclose(np.linalg.norm(want - v, axis=1).max(), 0.05)
    n, A = vertex_normals(v, f).astype(np.float64), adjacency(f, len(v))
    for _ in range(10):
        n = n + A @ n
        n /= np.linalg.norm(n, axis=1)[:, None]
    assert np.abs(smooth_normals(vertex_normals(v, f), f, 10) - n).max() < 1e-6
