"""Rendering and 3D-aware compositing: buffers, depth refinement, the MRF, and the demo's still."""
import json
import subprocess
import sys

import cv2
import numpy as np
import pytest
import trimesh

from mosculp.render.composite import front_mrf, iou, masked_median, refine_depth
from mosculp.render.gl import LightRig, Renderer
from mosculp.render.materials import MATERIALS
from mosculp.sculpture.mesh import Mesh

W, H = 320, 240
K = np.array([[300.0, 0, W / 2], [0, 300.0, H / 2], [0, 0, 1]])
WFC = np.eye(4)                                   # the camera frame is the world frame


@pytest.fixture(scope="module")
def renderer():
    r = Renderer(W, H, device="cpu", shadow_size=512)
    yield r
    r.release()


def _sphere(centre, radius, part=0):
    s = trimesh.creation.icosphere(4, radius)
    return Mesh(np.asarray(s.vertices + centre, np.float32), np.asarray(s.faces), np.full(len(s.vertices), part))


def _rig():
    return LightRig.around(np.array([0, 0, 3.0]), 1.0, WFC)


def test_depth_and_part_buffers_of_spheres(renderer):
    b = renderer.render([_sphere([0, 0, 3.0], 0.5, 0), _sphere([0.9, 0, 2.0], 0.2, 1)], K, WFC, _rig(),
                        [MATERIALS["marble"], MATERIALS["metal"]])
    assert b.depth[H // 2, W // 2] == pytest.approx(2.5, abs=0.005)           # the near pole
    u = int(round(0.9 / 2.0 * 300 + W / 2))
    c = np.array([0.9, 0, 2.0])                                               # the ray through the centre
    assert b.part[H // 2, u] == 1
    assert b.depth[H // 2, u] == pytest.approx((np.linalg.norm(c) - 0.2) * 2.0 / np.linalg.norm(c), abs=0.005)
    area = (b.part == 0).sum()
    r_px = 300 * 0.5 / np.sqrt(3.0 ** 2 - 0.5 ** 2)                           # silhouette radius of a sphere
    assert area == pytest.approx(np.pi * r_px ** 2, rel=0.03)
    assert (b.part == -1).sum() > 0 and np.isinf(b.depth[b.part == -1]).all()
    assert b.rgb[b.part == 0].mean() > 0.2                                     # lit


def test_accumulated_draws_equal_one_render(renderer):
    a, c = _sphere([0, 0, 3.0], 0.5), _sphere([0.3, 0.1, 2.8], 0.4, 1)
    one = renderer.render([a, c], K, WFC, _rig(), [MATERIALS["wood"]] * 2, shadows=False)
    renderer.begin(K, WFC, _rig(), [MATERIALS["wood"]] * 2, shadows=False)
    renderer.draw(a)
    renderer.draw(c)
    acc = renderer.read()
    assert (one.part == acc.part).mean() > 0.999
    both = np.isfinite(one.depth)
    assert np.abs(one.depth[both] - acc.depth[both]).max() < 1e-4


def test_read_back_of_drawn_boxes_equals_a_whole_read(renderer):
    """The growing video's buffers read back only inside the boxes drawn into
    (:class:`~mosculp.render.outputs.ReadBack`, :func:`~mosculp.render.outputs.projected_box`)
    equal a whole read after every draw: colour, opacity, depth, part; with shadows, spheres
    partly off the frame, one behind another, one wholly off it, one through the near plane. The
    box of the vertices' bounding-box corners (what the video projects) holds each box."""
    from mosculp.render.outputs import ReadBack, box_corners, projected_box
    rng = np.random.default_rng(3)
    renderer.begin(K, WFC, _rig(), [MATERIALS["marble"], MATERIALS["metal"]], shadows=True)
    back = ReadBack(renderer.read)
    back.read()
    centres = [[x, y, z] for x, y, z in zip(rng.uniform(-1.2, 1.2, 7), rng.uniform(-0.9, 0.9, 7), rng.uniform(1.5, 4, 7))]
    centres += [[6.0, 0, 2.0], [0.1, 0, 0.1]]
    boxes = []
    for i, c in enumerate(centres):
        m = _sphere(c, 0.3, i % 2)
        renderer.draw(m)
        box = projected_box(m.vertices, K, WFC, (W, H))
        boxes.append(box)
        corners = projected_box(box_corners(m.vertices), K, WFC, (W, H))   # (what the video touches)
        if box is not None:
            assert corners is not None and all(c <= b for c, b in zip(corners[:2], box[:2])), (box, corners)
            assert all(c >= b for c, b in zip(corners[2:], box[2:])), (box, corners)
        back.touch(box)
        got, want = back.read(), renderer.read()
        for name in ("rgb", "alpha", "depth", "part"):
            assert np.array_equal(getattr(got, name), getattr(want, name)), (i, name)
    assert boxes[-2] is None and boxes[-1] == (0, 0, W, H)
    assert sum(0 < (b[2] - b[0]) * (b[3] - b[1]) < W * H for b in boxes if b) >= 6      # real crops were read


def test_growing_frame_composited_in_its_box_equals_the_whole_frames():
    """The growing video composites each frame only inside the box of the sculpture and its
    shadow (grown by the MRF's fixed rim and the gaps' width): the same bytes as compositing the
    whole frame (the reference below, with the same teeth and gaps), on random sculptures, shadows,
    people and own-moment pixels; and an empty sculpture gives the video frame itself."""
    from types import SimpleNamespace

    from mosculp.render.composite import gap_px, over, teeth_px, time_aware_front
    from mosculp.render.gl import ID_FLOOR, Buffers
    from mosculp.render.outputs import _growing_frame
    from mosculp.render.scene import Scene
    rng = np.random.default_rng(11)
    yy, xx = np.mgrid[0:90, 0:120]
    for trial in range(12):
        sc = SimpleNamespace(split=lambda b: Scene.split(None, b), cfg=SimpleNamespace(mrf_beta=1.5),
                             style=SimpleNamespace(transparency=[0.0, 0.3][trial % 2]))
        img = rng.integers(0, 256, (90, 120, 3), dtype=np.uint8)
        cy, cx, r = rng.uniform(20, 70), rng.uniform(20, 100), rng.uniform(4, 25)
        blob = (yy - cy) ** 2 + (xx - cx) ** 2 < r ** 2
        part = np.where(blob, rng.integers(0, 3, blob.shape), -1).astype(np.int16)
        shadow = ~blob & (np.abs(yy - cy - r) < 4) & (np.abs(xx - cx) < 2 * r) & (trial % 3 > 0)
        part[shadow] = ID_FLOOR
        alpha = np.where(blob, 1.0, np.where(shadow, rng.uniform(0.1, 0.6, blob.shape), 0.0)).astype(np.float32)
        depth = np.where(blob, 3 + rng.normal(0, 0.05, blob.shape), np.inf).astype(np.float32)
        buf = Buffers(rng.random((90, 120, 3), dtype=np.float32), alpha, depth, part)
        if trial == 11:
            buf = Buffers(buf.rgb, np.zeros_like(alpha), np.full_like(depth, np.inf), np.full_like(part, -1))
        person = (yy - cy - rng.normal(0, 8)) ** 2 + (xx - cx - rng.normal(0, 8)) ** 2 < rng.uniform(5, 20) ** 2
        person_d = np.where(person, 3 + rng.normal(0, 0.05, blob.shape), np.inf).astype(np.float32)
        own = person & (rng.random(blob.shape) < 0.3)
        s_depth, sh = Scene.split(None, buf)                   # the whole frame, as before the box
        front = time_aware_front(s_depth, person_d, own, beta=1.5, teeth=teeth_px(120, 90), gaps=gap_px(120, 90))
        out = img.astype(np.float32) / 255
        no_person = ~np.isfinite(person_d)
        out = np.where((sh > 0)[..., None] & no_person[..., None], out * (1 - sh[..., None]), out)
        out = over(out, buf.rgb, front * buf.alpha * (1 - sc.style.transparency))
        want = (np.clip(out, 0, 1) * 255).astype(np.uint8)
        assert np.array_equal(_growing_frame(sc, img, buf, person_d, own), want), trial


def test_refined_depth_in_its_box_equals_the_whole_frames():
    """:func:`refine_depth` works in the box of body and mask: the answer of the transform over
    the whole frame (the reference below), on random bodies and masks."""
    from scipy.ndimage import distance_transform_edt
    rng = np.random.default_rng(5)
    yy, xx = np.mgrid[0:120, 0:160]
    for _ in range(20):
        cy, cx, r = rng.uniform(10, 110), rng.uniform(10, 150), rng.uniform(5, 30)
        body = np.where((yy - cy) ** 2 + (xx - cx) ** 2 < r ** 2, rng.uniform(2, 4, yy.shape), np.inf).astype(np.float32)
        mask = (yy - cy - rng.normal(0, 4)) ** 2 + (xx - cx - rng.normal(0, 4)) ** 2 < (r * rng.uniform(0.8, 1.4)) ** 2
        mask |= rng.random(yy.shape) < 0.002
        fill = rng.uniform(3, 15)
        dist, (iy, ix) = distance_transform_edt(~np.isfinite(body), return_indices=True)
        want = np.full(body.shape, np.inf, np.float32)
        take = mask & (dist <= fill)
        want[take] = body[iy[take], ix[take]]
        assert np.array_equal(refine_depth(body, mask, fill), want)


def test_masked_median_equals_numpys_nanmedian():
    """The plate's compiled median against nanmedian over the masked frames: odd and even counts,
    pixels no frame frees (nan), uint8 and float frames."""
    import warnings
    rng = np.random.default_rng(3)
    for frames in (rng.integers(0, 256, (9, 17, 23, 3), dtype=np.uint8), rng.random((8, 17, 23, 3), np.float32)):
        free = rng.random(frames.shape[:3]) < 0.5
        free[:, 0, 0] = False
        free[:, 1, 1] = True
        got = masked_median(frames, free)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            want = np.nanmedian(np.where(free[..., None], frames.astype(np.float32), np.nan), axis=0)
        assert np.array_equal(np.isnan(got), np.isnan(want)) and np.isnan(got[0, 0]).all()
        assert np.nanmax(np.abs(got - want)) <= 1e-6


def test_refined_depth_follows_the_mask_within_reach():
    yy, xx = np.mgrid[0:200, 0:200]
    body = np.where((yy - 100) ** 2 + (xx - 100) ** 2 < 40 ** 2, 3.0 + xx / 1000, np.inf).astype(np.float32)
    mask = (yy - 100) ** 2 + (xx - 100) ** 2 < 50 ** 2                        # hair and clothes: 10 px wider
    mask |= (yy < 10) & (xx < 10)                                              # a far blob the segmenter added
    out = refine_depth(body, mask, max_fill_px=20)
    sup = np.isfinite(out)
    assert iou(np.isfinite(body), mask) < 0.7
    assert iou(sup, mask) > 0.98 and not sup[:10, :10].any()
    assert out[100, 145] == pytest.approx(body[100, 139], abs=1e-3)           # nearest body depth


def test_front_mrf_follows_depth_and_removes_speckle():
    rng = np.random.default_rng(0)
    a = np.full((80, 80), 3.0, np.float32)
    b = np.full((80, 80), 3.0, np.float32)
    b[:, :40] -= 0.2                                                           # B clearly nearer on the left
    b[:, 40:] += 0.2
    noisy = a + rng.normal(0, 0.02, a.shape).astype(np.float32)
    noisy[60, 60] = 3.25                                                       # one pixel wrongly far
    win = front_mrf(noisy, b, sigma=0.03, beta=1.5)
    assert not win[:, :38].any() and win[:, 42:].all()
    b2 = np.full((80, 80), 3.0, np.float32)                                   # equal depths: noise decides
    raw = (b2 - noisy) > 0
    smooth = front_mrf(noisy, b2, sigma=0.03, beta=1.5)
    flips = lambda m: (m[1:] != m[:-1]).sum() + (m[:, 1:] != m[:, :-1]).sum()  # noqa: E731
    assert flips(smooth) < 0.3 * flips(raw)


def test_front_mrf_is_the_exact_minimum_of_its_energy():
    """On small grids, brute force over every labelling: front_mrf's labelling has the least
    Potts energy (logistic unary, beta per disagreeing 4-neighbour pair, single-layer pixels
    fixed, pixels with neither layer left out). A block of weakly "A nearer" pixels inside
    strongly "B nearer" ones is one an exact minimum turns over and pixel-wise ICM does not.
    The last trials spread the depths so that many pixels are settled by their depth gap alone
    (over 4 beta sigma) and the cut runs over the rest."""
    import itertools
    rng = np.random.default_rng(3)
    sigma, beta = 0.03, 1.5
    settled = 0
    for trial in range(7):
        H, W = 4, 4
        spread = 0.04 if trial < 4 else 0.15
        a = 3.0 + rng.normal(0, spread, (H, W))
        b = 3.0 + rng.normal(0, spread, (H, W))
        if trial in (2, 3):                                                  # the block
            a[:], b[:] = 3.0 + 0.15, 3.0
            a[1:3, 1:3] = 3.0 - 0.05 * (trial - 1)
        a[0, 0] = np.inf                                                     # B only: fixed to B
        b[3, 3] = np.inf                                                     # A only: fixed to A
        if trial % 2:
            a[0, 3] = b[0, 3] = np.inf                                       # neither
        valid = np.isfinite(a) | np.isfinite(b)
        both = np.isfinite(a) & np.isfinite(b)
        with np.errstate(invalid="ignore"):
            d = np.where(both, (b - a) / sigma, 0)

        def energy(lab):
            e = np.where(both, np.where(lab, np.logaddexp(0, -d), np.logaddexp(0, d)), 0).sum()
            e += beta * ((lab[1:] != lab[:-1]) & valid[1:] & valid[:-1]).sum()
            return e + beta * ((lab[:, 1:] != lab[:, :-1]) & valid[:, 1:] & valid[:, :-1]).sum()
        idx = np.flatnonzero(both)
        best = np.inf
        for bits in itertools.product((False, True), repeat=len(idx)):
            lab = np.isfinite(a) & ~np.isfinite(b)
            lab.flat[idx] = bits
            best = min(best, energy(lab))
        win = front_mrf(a.astype(np.float32), b.astype(np.float32), sigma=sigma, beta=beta)
        assert not win[0, 0] and win[3, 3]
        assert energy(win) == pytest.approx(best, abs=1e-6), trial
        settled += (both & (np.abs(d) > 4 * beta)).sum()
    assert settled >= 10                                                     # the reduction was tried


def test_bad_render_requests_are_clear_errors(tmp_path):
    r = subprocess.run([sys.executable, "-m", "mosculp.cli", "render", str(tmp_path)], capture_output=True, text=True)
    assert r.returncode == 2 and "mosculp fit" in r.stderr and "Traceback" not in r.stderr


def test_one_style_check_for_the_stage_the_preview_and_the_web(tmp_path):
    """Style.parse is the one check: the render stage's config, the preview's dict and the web's
    JSON give the same Style, and bad values fail with the messages the page shows."""
    from mosculp.config import RenderConfig, Style
    from mosculp.errors import MosculpError
    from mosculp.sculpture.parts import ATOMIC_NAMES
    from mosculp.web.styles import check_style, default_style
    arms = ATOMIC_NAMES[2:8]
    cfg = RenderConfig(materials="marble,arms=metal", lights="top,left", keyframes=2)
    st = Style.of(cfg, arms, (3, 40))
    assert st.parts == arms and st.lights == ("left", "top") and st.span == (3, 40) and st.keyframes == 2
    assert st.material_of["forearm.L"] == "metal" and st.material_of["torso"] == "marble"
    assert Style.parse(st.to_dict(), arms, (3, 40)) == st                     # the web's JSON reads back
    assert Style.parse({"materials": {"arms": "metal"}, "lights": ["left", "top"], "keyframes": 2},
                       arms, (3, 40)) == st
    for bad, words in (({"parts": []}, "last part"), ({"lights": []}, "last light"),
                       ({"parts": ["tail"]}, "unknown body part"), ({"parts": ["torso"]}, "none is in this sculpture"),
                       ({"lights": ["moon"]}, "unknown light"), ({"materials": "gold"}, "unknown material"),
                       ({"materials": {"torso": "gold"}}, "materials"), ({"transparency": 0.9}, "0-0.8"),
                       ({"keyframes": -1}, "keyframes"), ({"background": "beach"}, "background"),
                       ({"span": [0, 50]}, "span"), ({"colour": 1}, "unknown style keys")):
        with pytest.raises(MosculpError, match=words):
            Style.parse(bad, arms, (3, 40))
    (tmp_path / "sculpture").mkdir()
    (tmp_path / "sculpture" / "sculpture.json").write_text(json.dumps({"parts": list(arms), "frames": [3.0, 40.0]}))
    assert default_style(tmp_path) == Style.of(RenderConfig(), arms, (3, 40)).to_dict()
    assert check_style({"keyframes": 2}, tmp_path)["keyframes"] == 2
    with pytest.raises(MosculpError, match="outside 0-30"):
        check_style({"keyframes": 31}, tmp_path)


def test_render_result_reads_back_as_written(tmp_path):
    from mosculp.stages.render import RenderResult
    from mosculp.workdir import WorkDir
    wd = WorkDir(tmp_path)
    wd.render_dir.mkdir()
    r = RenderResult((640, 360), {"torso": "wood"}, ("left",), {"still": {"keyframes": [0, 5]}},
                     {"plate_s": 0.5}, {"size": 640}, {"still": wd.output("still")})
    r.save(wd.render_json)
    assert list(json.loads(wd.render_json.read_text())) == ["size", "materials", "lights", "still", "seconds", "config"]
    assert RenderResult.load(wd) == r


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    """`mosculp demo` as a user runs it: renders its clip, then track, fit, sculpt, render."""
    wd = tmp_path_factory.mktemp("demo")
    r = subprocess.run([sys.executable, "-m", "mosculp.cli", "demo", "-o", str(wd), "-q"], capture_output=True,
                       text=True, timeout=3000)
    assert r.returncode == 0, r.stderr
    return wd, r


def test_demo_makes_a_still_a_video_and_a_printable_mesh(demo):
    wd, r = demo
    assert "watertight" in r.stdout
    for f in ("render/still.png", "render/growing.mp4", "render/scene.png", "render/turntable.mp4",
              "sculpture/sculpture.stl", "sculpture/sculpture.3mf", "sculpture/sculpture.glb"):
        assert (wd / f).stat().st_size > 1000, f
    m = trimesh.load(wd / "sculpture" / "sculpture.stl", force="mesh")
    assert m.is_watertight and m.volume > 0
    import av
    with av.open(str(wd / "render" / "growing.mp4")) as c:
        n = sum(1 for _ in c.decode(video=0))
    assert n == 90                                                        # one frame per input frame
    still = cv2.imread(str(wd / "render" / "still.png"))
    assert still.shape[:2] == (720, 1280)
    from mosculp.workdir import WorkDir
    ready = list(WorkDir(wd).ready())             # in the order they were made: the still first
    assert ready[0] == "still" and sorted(ready) == sorted(["still", "video", "scene", "turntable", "print", "view"])
    assert [n for n in ready if n in ("still", "video", "scene", "turntable")] == ["still", "video", "scene", "turntable"]
    assert set(WorkDir(wd).record()) == {"track", "fit", "sculpt", "render", "print"}      # (made beside the render)
    assert (wd / "render" / "still.png").stat().st_mtime < (wd / "sculpture" / "sculpture.3mf").stat().st_mtime


def test_demo_still_shows_what_is_nearer(demo, body):
    """Pixels where the sculpture is nearer than the person (outside the person's own moment, where
    the time-aware rule shows the person) show the sculpture, and the reverse;
    and the front/behind decision against the known (rendered) body's depth order."""
    from mosculp.body.fit import BodyFit
    from mosculp.render.evaluate import still_depth_order
    wd, _ = demo
    ev = still_depth_order(wd, BodyFit.load(wd / "demo_truth.npz"), body)
    print(json.dumps(ev))
    assert ev["sculpture_nearer_pixels"] > 2000 and ev["person_nearer_pixels"] > 2000
    assert ev["sculpture_nearer_shows_sculpture"] >= 0.99
    assert ev["person_nearer_shows_person"] >= 0.99
    # against the truth: limited by the fit's depth error (about 0.2 m on this clip), see docs/render.md;
    # 0.594 since sculpture in a person's narrow gaps goes to the person (docs/experiments.md, "Gaps
    # between a person's slivers"), 0.613 before
    assert ev["agreement"] >= 0.58 and ev["person_depth_error_m"] < 0.35


def test_rendering_one_output_again_keeps_the_others_records(demo, tmp_path):
    """`mosculp render WD --outputs scene` after a whole render keeps the still's, the video's and
    the turntable's records in render.json (their files are still right); a restyle drops them."""
    import dataclasses
    import shutil

    from mosculp.config import RenderConfig
    from mosculp.stages import render as render_stage
    from mosculp.workdir import WorkDir
    wd = tmp_path / "demo"
    shutil.copytree(demo[0], wd, ignore=shutil.ignore_patterns("sculpture.stl", "sculpture.3mf", "*.mp4"))
    shutil.copy2(demo[0] / "render" / "growing.mp4", wd / "render" / "growing.mp4")
    before = json.loads((wd / "render" / "render.json").read_text())
    assert {"still", "video", "turntable"} <= set(before)          # (the demo's whole render)
    cfg = RenderConfig(**{k: tuple(v) if isinstance(v, list) else v for k, v in before["config"].items()})
    render_stage.run(WorkDir(wd), dataclasses.replace(cfg, outputs=("scene",)))
    after = json.loads((wd / "render" / "render.json").read_text())
    assert after["still"] == before["still"] and after["video"] == before["video"]     # kept as they were
    assert "turntable" not in after                                                     # its file was not copied
    assert set(after["config"]["outputs"]) == {"still", "video", "scene"}
    render_stage.run(WorkDir(wd), dataclasses.replace(cfg, outputs=("scene",), materials="wood"))
    restyled = json.loads((wd / "render" / "render.json").read_text())
    assert "still" not in restyled and "video" not in restyled and restyled["config"]["outputs"] == ["scene"]


def test_rerun_with_another_style_only_renders(demo):
    wd, _ = demo
    r = subprocess.run([sys.executable, "-m", "mosculp.cli", "demo", "-o", str(wd), "--material", "wood",
                        "--outputs", "still"], capture_output=True, text=True, timeout=1200)
    assert r.returncode == 0, r.stderr
    for stage in ("track", "fit", "sculpt", "print"):                # a restyle keeps the print files
        assert f"{stage}: up to date" in r.stdout
    assert "stages run: render" in r.stdout
    st = json.loads((wd / "render" / "render.json").read_text())
    assert set(st["materials"].values()) == {"wood"}


def test_the_still_before_the_print_matches_the_print_surfaces(demo, tmp_path):
    """A run draws the still from the union's surface before the print stage simplifies it (issue
    23); the still from the surface simplified as the print is (within simplify_mm at print scale),
    its normals averaged as the display's are, differs by under 1/255 on average (0.55 on the demo;
    1.46 with the print surface's own normals, whose residual ripples the display's averaging
    takes out of the shading), and the run listed the still ready before the print files."""
    import shutil

    from mosculp.config import RenderConfig
    from mosculp.sculpture.display import labelled_display
    from mosculp.sculpture.export import write_display
    from mosculp.sculpture.mesh import simplify, vertex_normals
    from mosculp.sculpture.smoothing import NORMAL_ROUNDS, smooth_normals
    from mosculp.stages import render
    from mosculp.stages.sculpt import SculptResult, Solid
    from mosculp.workdir import WorkDir
    wd, _ = demo
    src = WorkDir(wd)
    st = SculptResult.load(src.sculpture_json).stats
    sol = Solid.load(src.solid)
    tol_m = st["simplified_mm"] / st["print"]["orientation"]["mm_per_m"]
    sv, sf = simplify(sol.vertices.astype(np.float64), sol.faces, tol_m, for_files=False)
    assert len(sf) < 0.8 * len(sol.faces)
    stills = []
    for name, mesh in (("surface", None), ("print", (sv, sf))):
        dst = WorkDir(tmp_path / name)
        (dst.root / "sculpture").mkdir(parents=True)
        (dst.root / "render").mkdir()
        for p in (src.body, src.detections, src.track_json, src.sculpture_json, src.display, *src.plate_cache,
                  *src.keyframes_cache):
            shutil.copy(p, dst.root / p.relative_to(src.root))
        if mesh is not None:                                        # shaded as the display is
            normals = smooth_normals(vertex_normals(*mesh), mesh[1], NORMAL_ROUNDS)
            write_display(dst.display, *labelled_display(*mesh, sol.labels, sol.grid, normals))
        render.run(dst, RenderConfig(outputs=("still",)))
        stills.append(cv2.imread(str(dst.output("still"))).astype(np.float64))
    diff = np.abs(stills[0] - stills[1]).mean()
    print(f"still from the surface against the print surface: mean {diff:.3f} / 255, "
          f"{len(sol.faces):,} against {len(sf):,} triangles")
    assert diff < 1.0


def test_the_still_from_inputs_read_back_equals_one_made_in_the_render(demo, tmp_path):
    """The render keeps what the still needs besides the sculpture (plate, keyframe people, time
    tags) in render/still_inputs.npz (issue 23); a restyle reads them back (render.json says how
    long making them took), and its still equals, pixel for pixel, the still of the render that
    made them. The still shows the people over sculpture of their own moment and over ties (issue
    21). A newer fit makes the inputs stale."""
    import dataclasses
    import os
    import shutil

    from mosculp.config import RenderConfig
    from mosculp.render.outputs import StillInputs, still_key
    from mosculp.render.scene import Scene
    from mosculp.stages import render
    from mosculp.workdir import WorkDir
    wd = WorkDir(tmp_path / "demo")
    shutil.copytree(demo[0], wd.root, ignore=shutil.ignore_patterns("*.stl", "*.3mf", "*.mp4"))
    before = json.loads(wd.render_json.read_text())
    cfg = RenderConfig(**{k: tuple(v) if isinstance(v, list) else v for k, v in before["config"].items()})
    wd.still_inputs.unlink(missing_ok=True)           # (other tests restyle the demo: make them here)
    wd.output("scene").unlink(missing_ok=True)        # (no earlier record kept: render.json's seconds are this render's)
    render.run(wd, dataclasses.replace(cfg, outputs=("still",)))
    first = json.loads(wd.render_json.read_text())
    assert first["seconds"]["time_tags_s"] > 0 and "still_inputs_read_s" not in first["seconds"]
    made = cv2.imread(str(wd.output("still")))
    render.run(wd, dataclasses.replace(cfg, outputs=("still",), materials="metal"))
    after = json.loads(wd.render_json.read_text())
    assert after["seconds"]["still_inputs_read_s"] < 2.0 and after["seconds"]["ahead_time_tags_s"] > 0
    assert "time_tags_s" not in after["seconds"]                    # (the render did not make them)
    render.run(wd, dataclasses.replace(cfg, outputs=("still",)))
    again = cv2.imread(str(wd.output("still")))
    assert again.shape == made.shape and int(np.abs(again.astype(int) - made).max()) == 0
    sc = Scene(wd, cfg)
    key = still_key(sc)
    sc.renderer.release()
    ins = StillInputs.load(wd.still_inputs, key)
    assert ins is not None
    with np.load(wd.still_layers) as L:               # the still shows the people over ties too
        own, s_depth = L["own_moment"], L["sculpture_depth"].astype(np.float32)
    assert (own >= ins.own).all() and (own & ~ins.own).sum() > 1000
    ties = own & ~ins.own
    assert (ties & (s_depth < ins.person_depth)).sum() > 100       # where the sculpture is a little in front
    st = wd.body.stat()
    os.utime(wd.body, ns=(st.st_atime_ns, st.st_mtime_ns + 10 ** 9))    # a new fit
    sc = Scene(wd, cfg)
    assert StillInputs.load(wd.still_inputs, still_key(sc)) is None
    sc.renderer.release()


def _linked_workdir(src, dst):
    """A work folder whose fit, detections and sculpture are links to ``src``'s: outputs rendered
    into it leave ``src``'s own alone."""
    import os
    (dst / "sculpture").mkdir(parents=True)
    (dst / "render").mkdir()
    for f in ("body.npz", "detections.npz", "detections.json", "track.json", "camera.npz", "keypoints.npz",
              "sculpture/display.npz", "sculpture/sculpture.json"):
        if (src / f).exists():
            os.symlink(src / f, dst / f)
    return dst


@pytest.mark.parametrize("material", ["marble", "original"])
def test_a_range_of_the_growing_video_equals_those_frames_of_the_whole_run(demo, material):
    """Issue 23, point 4: the growing video's frames 50-69 made on their own, as a Ray task makes
    a range (the frames before it replayed without compositing: the same draws, the same
    own-moment history; "original" decodes them for the samples' colours), equal those frames
    of the whole span's run, pixel for pixel."""
    import dataclasses

    from mosculp.config import RenderConfig
    from mosculp.render.outputs import grow_range
    from mosculp.render.scene import Scene
    wd, _ = demo
    cfg = dataclasses.replace(RenderConfig(), size=256, materials=material)
    whole, part = [], []
    sc = Scene(wd, cfg)
    a, b = sc.frames_span
    n_whole = grow_range(sc, {}, a, b, whole.append, [], [])
    sc.renderer.release()
    sc = Scene(wd, cfg)
    n_part = grow_range(sc, {}, a + 50, a + 69, part.append, [], [])
    sc.renderer.release()
    assert len(whole) == b - a + 1 == 90 and len(part) == 20 and n_whole > 100 and n_part is None
    diff = [int(np.abs(whole[50 + i].astype(int) - p.astype(int)).max()) for i, p in enumerate(part)]
    assert diff == [0] * 20


def test_growing_video_on_ray_equals_the_one_in_this_process(demo, tmp_path, monkeypatch):
    """Issue 23, point 4: the growing video as ranges of frames on Ray (2 local workers, ranges
    of at least 30 frames: 2 tasks, the second shorter as it replays the first's) is one file of every frame with the same figures; its frames (equal
    before encoding: the test above) decode as close to the composited frames as the video made
    in this process does; the ranges' files are gone once joined."""
    pytest.importorskip("ray")
    import dataclasses

    import av

    from mosculp.config import ClusterConfig, RenderConfig
    from mosculp.render import outputs as O
    from mosculp.render.scene import Scene
    src, _ = demo
    wd = _linked_workdir(src, tmp_path / "wd")
    cfg = dataclasses.replace(RenderConfig(), size=256)

    def frames():
        with av.open(str(wd / "render" / "growing.mp4")) as c:
            return [f.to_ndarray(format="rgb24").astype(np.int16) for f in c.decode(video=0)]

    sc = Scene(wd, cfg)
    raw = []
    O.grow_range(sc, {}, *sc.frames_span, raw.append, [], [])
    here = O.growing(sc, {})
    frames_here = frames()
    monkeypatch.setattr(O, "GROW_RANGE_FRAMES", 30)
    monkeypatch.setattr(O, "GROW_RANGE_MIN_CPUS", 2)
    times = {}
    on_ray = O.growing(Scene(wd, cfg, cluster=ClusterConfig(workers=2)), times)
    frames_ray = frames()
    assert on_ray["ranges"] == 2 and len(frames_ray) == len(frames_here) == len(raw) == 90
    assert on_ray["samples"] == here["samples"] and on_ray["frames"] == here["frames"]
    for k in ("person_iou_raw", "person_iou_refined"):
        assert on_ray[k] == pytest.approx(here[k], abs=1e-9)
    noise_here = np.array([np.abs(x - r).mean() for x, r in zip(frames_here, raw)])
    noise_ray = np.array([np.abs(x - r).mean() for x, r in zip(frames_ray, raw)])
    print(f"encoding noise (/255, mean over frames; worst frame): in this process {noise_here.mean():.3f} "
          f"({noise_here.max():.3f}), on Ray {noise_ray.mean():.3f} ({noise_ray.max():.3f})")
    assert noise_ray.mean() < 1.25 * noise_here.mean() and noise_ray.max() < 1.5 * noise_here.max()
    assert not list((wd / "render").glob("growing.part*")) and times["video_s"] > 0


def _travelling_copy(src, dst, centre):
    """``src``'s work folder with its fit made a travelling camera's: every frame's camera the
    reference's orientation and focal, at ``centre`` (3,) m (the same for every frame)."""
    import shutil

    from mosculp.body.fit import BodyFit
    _linked_workdir(src, dst)
    (dst / "body.npz").unlink()
    shutil.copy(src / "sculpture" / "solid.npz", dst / "sculpture" / "solid.npz")
    fit = BodyFit.load(src / "body.npz")
    T = fit.num_frames
    fit.camera_rotation = np.repeat(np.eye(3, dtype=np.float32)[None], T, 0)
    fit.camera_focal = np.full(T, fit.camera.f, np.float32)
    fit.camera_centre = np.repeat(np.asarray(centre, np.float32)[None], T, 0)
    fit.save(dst / "body.npz")
    return dst


def test_a_travelling_cameras_growing_sculpture_is_drawn_through_each_frames_camera(demo, tmp_path):
    """Issue 25: under a camera that travels, each frame draws the display sculpture grown so far
    through its own camera (outputs._TravelGrowth). With no travel it covers what the static
    camera's accumulated samples cover (IoU over 0.85, depths within 2 cm where both); with the
    camera 0.25 m to the right the sculpture moves left by the focal x 0.25 m / its depth."""
    import dataclasses

    from mosculp.config import RenderConfig
    from mosculp.render import outputs
    from mosculp.render.scene import Scene
    wd, _ = demo
    cfg = dataclasses.replace(RenderConfig(), size=256)
    sc = Scene(wd, cfg)
    a, b = sc.frames_span
    t = a + 60
    grow = outputs._Growth(sc, {"video_densify_s": 0.0})
    for k in range(a, t + 1):
        grow.add(k, None, None, None, None)
    ref, _ = outputs._grown_view(sc, grow, t)
    views = {}
    for name, c in (("still", (0.0, 0, 0)), ("moved", (0.25, 0, 0))):
        sct = Scene(_travelling_copy(wd, tmp_path / name, c), cfg)
        assert sct.travelling and sct.video_size == sc.video_size
        g = outputs._TravelGrowth(sct, {"video_densify_s": 0.0})
        g.add(t)
        views[name], _ = outputs._grown_view(sct, g, t)
    from mosculp.render.gl import ID_FLOOR
    is_s = lambda B: (B.part >= 0) & (B.part < ID_FLOOR) & np.isfinite(B.depth)      # noqa: E731  (not the floor)
    A, S, M = is_s(ref), is_s(views["still"]), is_s(views["moved"])
    assert A.sum() > 500
    assert (A & S).sum() / (A | S).sum() > 0.85                             # (0.90 on the demo at frame 60)
    both = A & S
    assert np.median(np.abs(ref.depth[both] - views["still"].depth[both])) < 0.02
    shift = np.nonzero(S)[1].mean() - np.nonzero(M)[1].mean()
    expected = sc.K[0, 0] * 0.25 / np.median(views["still"].depth[S])
    assert abs(shift - expected) < 0.15 * expected, f"moved {shift:.1f} px, expected {expected:.1f}"
