"""The views of the sculpture in its world, each drawn from a :class:`~mosculp.render.scene.Scene`:

- :func:`scene` (``scene.png``): sculpture and keyframe bodies on a glossy floor before a
  plaster wall, seen from the video camera's side;
- :func:`turntable` (``turntable.mp4``): the sculpture alone, orbited about the world's up axis.

Both frame the sculpture from its points in the world (:mod:`mosculp.render.framing`) and
record its box in their pixels, ``[x0, y0, x1, y1]`` (x1, y1 exclusive).

Each takes ``(scene, times, progress)``, writes its file, adds its timings (s) to ``times`` and
returns its figures for ``render.json``.
"""
from __future__ import annotations

import time

import numpy as np

from .composite import gap_px, own_moment, over, teeth_px, tied, time_aware_front, vertex_colours_from_image
from .framing import (SCENE_ELEVATION, TURNTABLE_ELEVATION, TURNTABLE_FOV, azimuth_elevation, hull_points, int_box,
                      orbit_cameras, pixel_box, scene_camera)
from .gl import ID_FLOOR, ID_WALL, MAX_PARTS, Buffers, LightRig, Mesh, NearestTags, Renderer
from .materials import MATERIALS
from .outputs import keyframe_spans, part_tolerances, sample_tags, write_png
from .scene import Scene, material_slots


def scene_view(sc: Scene, bodies: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The scene's camera: from the video camera's side of the sculpture (its azimuth about the
    world's up axis), looking down at an elevation within ``framing.SCENE_ELEVATION``, with the
    video's focal length, as near as framing the sculpture, the keyframe ``bodies`` (k, n, 3)
    world m and the floor under them allows (``framing.scene_camera``).
    -> (K (3, 3) at output size, world_from_camera (4, 4))."""
    P = sc.sculpture_hull()
    if bodies is not None and len(bodies):
        P = np.concatenate([P, hull_points(np.asarray(bodies).reshape(-1, 3))])
    lo, hi = P.min(0), P.max(0)
    lo[2] = min(lo[2], 0.0)                                   # the floor under them is in view
    target = (lo + hi) / 2
    P = np.concatenate([P, [[target[0], target[1], lo[2]]]])
    az, el = azimuth_elevation(sc.wfc[:3, 3], target)
    el = float(np.clip(el, *SCENE_ELEVATION))
    K = sc.reference_K                                        # the video's camera, not a panorama's
    return scene_camera(P, target, az, el, float(K[0, 0] + K[1, 1]) / 2, *sc.video_size)


def proud(V: np.ndarray, faces: np.ndarray, by_m: float) -> np.ndarray:
    """(n, 3) vertices moved ``by_m`` m out along their area-weighted normals (same shape); "out"
    from the sign of the mesh's enclosed volume, so it holds for either face winding."""
    from ..sculpture.mesh import vertex_normals
    v = V[faces]
    vol = np.einsum("ij,ij->i", v[:, 0], np.cross(v[:, 1], v[:, 2])).sum() / 6
    return (V + np.sign(vol or 1.0) * by_m * vertex_normals(V, faces)).astype(V.dtype)


def scene(sc: Scene, times: dict, progress=None) -> dict:
    """Synthetic scene: sculpture and keyframe bodies on a glossy floor before a plaster wall,
    lit by the chosen lights with shadows; the floor reflects what stands on it. Seen from
    :func:`scene_view` (recorded as ``camera``, with the sculpture's box in px)."""
    st = sc.style
    t0 = time.perf_counter()
    K_ts = sc.keyframe_times(st.keyframes)
    meshes = [sc.sculpture_mesh()]
    slots, base = material_slots(st.material_of, backdrop=True)
    skin = MAX_PARTS - 3
    slots[skin], base[skin] = MATERIALS["original"], None
    Vk = sc.body_vertices(K_ts) if len(K_ts) else np.zeros((0, 0, 3))
    # a keyframe body lies on its own sculpture's surface: raised by a voxel it is drawn over it
    # instead of fighting it for depth (striped bodies), and it is its own moment of the sculpture
    proud_m = float(sc.sculpt.get("detail_m", 0.005))
    if len(K_ts):
        imgs = dict(sc.frames(K_ts))
        for k, t in enumerate(K_ts):
            cols = vertex_colours_from_image(sc.to_camera(Vk[k]), sc.K, imgs[t], sc.body_depth(Vk[k]), sc.mask(t))
            meshes.append(Mesh(proud(Vk[k], sc.whole.faces, proud_m), sc.whole.faces, np.full(len(Vk[k]), skin),
                               (cols ** 2.2).astype(np.float32)))
    K, wfc = scene_view(sc, Vk)
    floor, wall = sc.backdrop_quads(wfc)
    rig = LightRig.around(sc.centre, sc.radius, wfc, st.lights)
    rnd = sc.video_renderer()
    kw = dict(base_colours=base, specular=st.specular, shadows=st.shadows)
    main = rnd.render(meshes + [floor, wall], K, wfc, rig, slots, **kw)
    own_px, shown_share = None, None
    if len(K_ts):
        t1 = time.perf_counter()
        behind = rnd.render(meshes[1:] + [floor, wall], K, wfc, rig, slots, casters=meshes[:1], **kw)
        show = bodies_in_their_moment(sc, main, behind, meshes[1:], K_ts, (K, wfc, sc.video_size), skin, times)
        for a, b in ((main.rgb, behind.rgb), (main.depth, behind.depth), (main.part, behind.part)):
            a[show] = b[show]
        body = behind.part == skin
        own_px, shown_share = int(show.sum()), float((body & (main.part == skin)).sum() / max(body.sum(), 1))
        times["scene_own_moment_s"] = time.perf_counter() - t1
    mirror = rnd.render(meshes, K, wfc, rig, slots, mirror=True, **kw)
    img = np.where(np.isfinite(main.depth)[..., None], main.rgb, 0.0)
    on_floor = main.part == ID_FLOOR
    refl = on_floor & np.isfinite(mirror.depth)
    img[refl] = img[refl] * 0.62 + mirror.rgb[refl] * 0.38
    times["scene_s"] = time.perf_counter() - t0
    write_png(sc.wd.output("scene"), img)
    return {"keyframe_bodies": len(K_ts), "own_moment_pixels": own_px, "bodies_shown_share": shown_share,
            "sculpture_box": int_box(pixel_box(sc.sculpture_hull(), K, wfc), *sc.video_size),
            "camera": {"K": K.tolist(), "world_from_camera": wfc.tolist()}}


def bodies_in_their_moment(sc: Scene, main: Buffers, behind: Buffers, bodies: list[Mesh], ts,
                           view: tuple[np.ndarray, np.ndarray, tuple[int, int]], skin: int, times: dict) -> np.ndarray:
    """Where the scene shows a keyframe body over the sculpture, as the still shows its people:
    ``main`` the scene drawn whole, ``behind`` the same without the sculpture (its shadows kept),
    ``bodies`` the keyframe bodies (world m) at fit frames ``ts``, ``view`` the scene's camera (K,
    world_from_camera, (W, H)), ``skin`` the bodies' slot -> (H, W) bool. The union of the bodies
    over time holds each keyframe body, so a body is under sculpture of its own moment wherever
    it is seen; there (the nearest swept sample's time within the body's span for its part,
    :func:`~mosculp.render.outputs.keyframe_spans`, or no further in front than the part's
    tolerance) the body is shown; elsewhere depth decides (the MRF), as in the still, and the
    sweep's teeth at the edge of a body's own moment give way to it
    (:func:`~mosculp.render.composite.give_way`), as does sculpture in a narrow gap between its
    shown pixels (:func:`~mosculp.render.composite.person_gaps`)."""
    K, wfc, (W, H) = view
    which = NearestTags(W, H, sc.renderer.ctx)
    which.begin(K, wfc)
    for k, m in enumerate(bodies):
        which.draw(m.vertices, m.faces, np.tile([float(k), 0.0], (len(m.vertices), 1)))
    body_k = which.read()[..., 0]
    which.release()
    tags = sample_tags(sc, times, view, key="scene_densify_s")
    tol = part_tolerances(sc, ts)
    is_body = behind.part == skin
    body_d = np.where(is_body, behind.depth, np.inf)
    person_k = np.where(is_body & np.isfinite(body_k), np.nan_to_num(body_k, nan=-1), -1).astype(np.int64)
    sculpt = (main.part >= 0) & (main.part != skin) & (main.part != ID_FLOOR) & (main.part != ID_WALL)
    s_depth = np.where(sculpt, main.depth, np.inf)
    own = own_moment(person_k, tags, keyframe_spans(sc, ts, tol)) | tied(body_d, s_depth, tags, tol)
    own &= np.isfinite(s_depth)
    front = time_aware_front(s_depth, body_d, own, beta=sc.cfg.mrf_beta, teeth=teeth_px(W, H), gaps=gap_px(W, H))
    return sculpt & is_body & ~front


def turntable_views(sc: Scene) -> tuple[np.ndarray, np.ndarray, int]:
    """The turntable's cameras: ``cfg.turntable_frames`` views orbiting the world's up axis
    through the sculpture's centre once, from the video camera's azimuth on, at
    ``framing.TURNTABLE_ELEVATION``, at the one distance that frames every view
    (``framing.orbit_cameras``). -> (K (3, 3), world_from_camera (k, 4, 4), side S px)."""
    S = sc.cfg.turntable_size // 2 * 2
    f = S / (2 * np.tan(TURNTABLE_FOV / 2))
    az0, _ = azimuth_elevation(sc.wfc[:3, 3], sc.centre)
    n = sc.cfg.turntable_frames
    az = az0 + 2 * np.pi * np.arange(n) / n
    K, wfcs = orbit_cameras(sc.sculpture_hull(), sc.centre, az, TURNTABLE_ELEVATION, f, S, S)
    return K, wfcs, S


def turntable(sc: Scene, times: dict, progress=None) -> dict:
    """The sculpture alone, the camera orbiting it once (:func:`turntable_views`; no shadows:
    each view would need its own shadow maps). Records the sculpture's box in px per frame
    (``sculpture_boxes``) and their union (``sculpture_box``)."""
    from ..video import VideoWriter
    t0 = time.perf_counter()
    K, wfcs, S = turntable_views(sc)
    rnd = Renderer(S, S, ctx=sc.renderer.ctx)
    mesh = sc.sculpture_mesh()
    yy = np.linspace(0, 1, S)[:, None, None]
    bg = (0.16 + 0.10 * (1 - yy)) * np.ones((S, S, 3))
    boxes = []
    with VideoWriter(sc.wd.output("turntable"), 24) as vw:
        for wfc in wfcs:
            rig = LightRig.around(sc.centre, sc.radius, wfc, sc.style.lights)
            b = rnd.render([mesh], K, wfc, rig, sc.slots, base_colours=sc.base, specular=sc.style.specular,
                           shadows=False)                      # self-shadows: 3 more passes a frame
            img = over(bg, b.rgb, b.alpha * np.isfinite(b.depth))
            vw.write((np.clip(img, 0, 1) * 255).astype(np.uint8))
            boxes.append(int_box(pixel_box(sc.sculpture_hull(), K, wfc), S, S))
    times["turntable_s"] = time.perf_counter() - t0
    B = np.array(boxes)
    return {"frames": len(wfcs), "size": [S, S], "sculpture_box": [*map(int, B[:, :2].min(0)), *map(int, B[:, 2:].max(0))],
            "sculpture_boxes": boxes}


VIEW_FUNCTIONS = {"scene": scene, "turntable": turntable}
