"""Framing of scene.png and turntable.mp4, and crisp outputs for small inputs (issue 21, points 3 and 5).

:func:`check_framing` holds the framing checks of a rendered work folder (scene and turntable
made): the sculpture's box, re-rendered from the recorded scene camera and from each turntable
view, lies inside the frame with a margin and fills 50-75% of its height; floor lies under the
sculpture's lowest point and floor and wall are both in view; render.json's boxes are those
pixels'. It runs on dance_studio (the shared ``dance_fit`` fixture, sculpted over frames 0-45)
and on a synthetic body standing on the floor (:func:`mosculp.testing.bodies.carried_fit`).
"""
import json
import shutil
import subprocess
import sys

import cv2
import numpy as np
import pytest

from mosculp.testing.bodies import carried_fit

MARGIN = 0.03                     # the framing keeps 5% clear at each side; the checks ask 3%
FILL = (0.50, 0.75)               # share of the frame's height the sculpture fills


def _box(mask: np.ndarray) -> list[int]:
    """(H, W) bool -> [x0, y0, x1, y1] px of its True pixels (x1, y1 exclusive)."""
    ys, xs = np.nonzero(mask)
    return [int(xs.min()), int(ys.min()), int(xs.max()) + 1, int(ys.max()) + 1]


def _inside(box, W: int, H: int) -> tuple[float, float]:
    """(fill of the height, smallest clearance to an edge as a share of that side)."""
    x0, y0, x1, y1 = box
    return (y1 - y0) / H, min(x0 / W, (W - x1) / W, y0 / H, (H - y1) / H)


def _floor_under(part: np.ndarray, is_s: np.ndarray, floor_id: int) -> float:
    """Share of the columns where the sculpture comes down to its lowest row (within 2% of the
    height) whose pixels 2-6 rows below it are floor."""
    H = part.shape[0]
    cols = np.nonzero(is_s.any(0))[0]
    low = H - 1 - np.argmax(is_s[::-1, cols], axis=0)
    keep = (low >= low.max() - 0.02 * H) & (low + 7 <= H)
    ok = [(part[y + 2:y + 7, c] == floor_id).all() for c, y in zip(cols[keep], low[keep])]
    return float(np.mean(ok)) if ok else 0.0


def _floor_edge(part: np.ndarray, is_s: np.ndarray, floor_id: int, wall_id: int) -> tuple[int, int]:
    """(lowest, highest) row where wall meets floor, over the columns the sculpture leaves clear."""
    cols = np.nonzero(~is_s.any(0) & (part == floor_id).any(0) & (part == wall_id).any(0))[0]
    rows = np.argmax(part[:, cols] == floor_id, axis=0)
    return int(rows.min()), int(rows.max())


def check_framing(wd, body) -> dict:
    """Asserts the framing of work folder ``wd`` (rendered with scene and turntable) and returns
    its figures. ``body``: the Anny Body to reuse."""
    from mosculp.config import RenderConfig
    from mosculp.render.gl import ID_FLOOR, ID_WALL, LightRig, Renderer
    from mosculp.render.scene import Scene
    from mosculp.render.views import turntable_views
    st = json.loads((wd / "render" / "render.json").read_text())
    cfg = RenderConfig(**{k: tuple(v) if isinstance(v, list) else v for k, v in st["config"].items()})
    sc = Scene(wd, cfg, body)
    fig = {}
    try:
        png = cv2.imread(str(wd / "render" / "scene.png"))
        assert png.shape[:2] == (sc.H, sc.W)
        K, wfc = (np.array(st["scene"]["camera"][k]) for k in ("K", "world_from_camera"))
        assert abs(wfc[2, 0]) < 1e-9                             # no roll: the camera's x axis is level
        rig = LightRig.around(sc.centre, sc.radius, wfc)
        b = sc.renderer.render([sc.display_mesh(), *sc.backdrop_quads(wfc)], K, wfc, rig, sc.slots,
                               shadows=False)
        is_s = (b.part >= 0) & (b.part < ID_FLOOR)
        box = _box(is_s)
        fill, clear = _inside(box, sc.W, sc.H)
        under = _floor_under(b.part, is_s, ID_FLOOR)
        edge = _floor_edge(b.part, is_s, ID_FLOOR, ID_WALL)
        fig["scene"] = {"box": box, "fill": fill, "clearance": clear, "floor_under": under, "floor_edge_rows": edge,
                        "floor": float((b.part == ID_FLOOR).mean()), "wall": float((b.part == ID_WALL).mean())}
        assert np.abs(np.subtract(box, st["scene"]["sculpture_box"])).max() <= 2
        assert FILL[0] <= fill <= FILL[1] and clear >= MARGIN
        assert under >= 0.98 and fig["scene"]["floor"] > 0.05 and fig["scene"]["wall"] > 0.05
        assert edge[1] - edge[0] <= 2                            # the floor's far edge is level, not tilted
        Kt, wfcs, S = turntable_views(sc)
        rnd = Renderer(S, S, ctx=sc.renderer.ctx)
        fills, clears = [], []
        for i, w in enumerate(wfcs):
            bt = rnd.render([sc.display_mesh()], Kt, w, LightRig.around(sc.centre, sc.radius, w), sc.slots,
                            shadows=False)
            bx = _box(bt.part >= 0)
            assert np.abs(np.subtract(bx, st["turntable"]["sculpture_boxes"][i])).max() <= 2, i
            f, c = _inside(bx, S, S)
            fills.append(f), clears.append(c)
        rnd.release()
        fig["turntable"] = {"fill": [min(fills), max(fills)], "clearance": min(clears), "frames": len(wfcs)}
        assert FILL[0] <= min(fills) and max(fills) <= FILL[1] and min(clears) >= MARGIN
    finally:
        sc.renderer.release()
    print(json.dumps(fig))
    return fig


def _cli(*args, timeout=3600):
    r = subprocess.run([sys.executable, "-m", "mosculp.cli", *args], capture_output=True, text=True, timeout=timeout)
    assert r.returncode == 0, r.stderr[-2000:]
    return r


def synthetic_workdir(wd, body, width: int = 1280, height: int = 720, T: int = 5, metres: float = 0.6):
    """A work folder of a body standing on the floor (soles at z = 0) carried ``metres`` along x
    before a ``width`` x ``height`` camera at floor height: fit, detections (nobody found: empty
    masks), a flat grey video and the sculpture of the whole body."""
    from mosculp.body.fit import Camera
    from mosculp.config import SculptConfig
    from mosculp.keypoints.detections import Detections
    from mosculp.stages import sculpt as sculpt_stage
    from mosculp.testing.clips import level_frames, write_clip
    from mosculp.workdir import WorkDir
    wd.mkdir(parents=True, exist_ok=True)
    fit = carried_fit(T=T, metres=metres, camera_y=-0.869)
    fit.camera = Camera.default(width, height, focal_px=float(np.hypot(1280, 720)) * height / 720)
    fit.save(wd / "body.npz")
    nan = np.full((T, 2, 3), np.nan, np.float32)
    Detections(np.full((T, 33, 5), np.nan, np.float32), np.zeros((T, 64, 64, 33), np.float16), nan,
               np.zeros((T, 256, 256), np.uint8), np.zeros(T, bool), np.zeros(T, np.float32), (width, height),
               30.0).save(wd / "detections.npz")
    video = write_clip(wd / "clip.mp4", level_frames(T, width, height))
    (wd / "track.json").write_text(json.dumps({"video": str(video)}))
    sculpt_stage.run(WorkDir(wd), SculptConfig(parts="all", detail=0.008, collection=0, formats=("stl",)), body=body)
    return wd


@pytest.fixture(scope="module")
def synthetic(tmp_path_factory, body):
    from mosculp.config import RenderConfig
    from mosculp.stages import render as render_stage
    from mosculp.workdir import WorkDir
    wd = synthetic_workdir(tmp_path_factory.mktemp("framing") / "synthetic", body)
    render_stage.run(WorkDir(wd), RenderConfig(outputs=("still", "scene", "turntable"), keyframes=2,
                                               turntable_frames=12, device="cpu"), body=body)
    return wd


@pytest.fixture(scope="module")
def dance(request, tmp_path_factory):
    """dance_studio tracked and fitted (the shared ``dance_fit``), sculpted over frames 0-45 and
    rendered (still, scene, turntable)."""
    fit_wd, _ = request.getfixturevalue("dance_fit")          # skips without ../shared/data
    wd = tmp_path_factory.mktemp("framing") / "dance"
    shutil.copytree(fit_wd, wd, ignore=shutil.ignore_patterns("sculpture", "render"))
    _cli("sculpt", str(wd), "--to", "45", "-q")
    _cli("render", str(wd), "--outputs", "still,scene,turntable", "-q")
    return wd


def test_synthetic_body_is_framed_with_the_floor_under_it(synthetic, body):
    fig = check_framing(synthetic, body)
    assert fig["turntable"]["frames"] == 12


def test_dance_is_framed_with_the_floor_under_it(dance, body):
    check_framing(dance, body)


def test_the_scene_shows_its_keyframe_bodies_inside_a_whole_body_sculpture(synthetic):
    """The union of the bodies holds each keyframe body; the scene shows a body over sculpture of
    its own moment (issue 21's rule, as the still): the two bodies at the sweep's ends, which
    nothing else is in front of, show at least 80% of their pixels (by depth alone: stripes)."""
    sc = json.loads((synthetic / "render" / "render.json").read_text())["scene"]
    print(sc["keyframe_bodies"], sc["own_moment_pixels"], sc["bodies_shown_share"])
    assert sc["keyframe_bodies"] == 2 and sc["own_moment_pixels"] > 1000
    assert sc["bodies_shown_share"] >= 0.8


def test_still_box_is_the_sculptures_pixels(synthetic):
    """render.json's still box is the box of the still's sculpture pixels (still_layers.npz)."""
    st = json.loads((synthetic / "render" / "render.json").read_text())
    with np.load(synthetic / "render" / "still_layers.npz") as z:
        box = _box(np.isfinite(z["sculpture_depth"]))
    print(box, st["still"]["sculpture_box"])
    assert np.abs(np.subtract(box, st["still"]["sculpture_box"])).max() <= 2


def test_small_input_renders_at_1280_and_size_still_overrides(tmp_path, body):
    """A 356x200 video gives a 1280-px still by default; ``--size 400`` gives 400."""
    from mosculp.config import RenderConfig
    from mosculp.stages import render as render_stage
    from mosculp.workdir import WorkDir
    wd = synthetic_workdir(tmp_path / "small", body, 356, 200, T=3, metres=0.2)
    res = render_stage.run(WorkDir(wd), RenderConfig(outputs=("still",), keyframes=1, device="cpu"), body=body)
    still = cv2.imread(str(wd / "render" / "still.png"))
    print(still.shape, res.size)
    assert max(still.shape[:2]) == 1280 and tuple(res.size) == (still.shape[1], still.shape[0])
    assert abs(still.shape[1] / still.shape[0] - 356 / 200) < 0.01
    _cli("render", str(wd), "--outputs", "still", "--size", "400", "--keyframes", "1", "--render-device", "cpu", "-q")
    assert max(cv2.imread(str(wd / "render" / "still.png")).shape[:2]) == 400


def test_upscaled_person_mask_has_smooth_edges():
    """The person mask drawn at 3.6x the image's size follows a disc within 1 px of the output
    (the soft mask warped, then thresholded); the image-sized mask upscaled by nearest pixel is
    off by up to the scale."""
    from mosculp.keypoints.detections import Detections
    w, h, W, H = 356, 200, 1280, 718
    yy, xx = np.mgrid[0:256, 0:256] + 0.5
    soft = np.clip(100 - np.hypot(xx - 128, yy - 128) + 0.5, 0, 1) * 255        # a disc of 100 crop px
    a = np.array([[[h / 256, 0, 78], [0, h / 256, 0]]], np.float32)             # crop -> image px
    det = Detections(np.zeros((1, 33, 5), np.float32), np.zeros((1, 64, 64, 33), np.float16), a,
                     soft[None].astype(np.uint8), np.ones(1, bool), np.ones(1, np.float32), (w, h), 30.0)
    sx, sy = W / w, H / h
    Y, X = np.mgrid[0:H, 0:W] + 0.5
    # the disc in output px (an ellipse: the even output size scales x and y a little differently)
    r = np.hypot((X / sx - (78 + 128 * h / 256)) / (100 * h / 256), (Y / sy - 128 * h / 256) / (100 * h / 256))
    err = {}
    for name, m in (("soft", det.person_mask(0, size=(W, H))),
                    ("nearest", cv2.resize(det.person_mask(0).astype(np.uint8), (W, H),
                                           interpolation=cv2.INTER_NEAREST).astype(bool))):
        wrong = m != (r < 1)
        err[name] = float(np.abs(r[wrong] - 1).max() * 100 * h / 256 * sy) if wrong.any() else 0.0
    print(err)
    assert err["soft"] <= 1.0 and err["nearest"] >= 2.0
