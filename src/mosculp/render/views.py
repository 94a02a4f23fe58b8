"""The views of the sculpture in its world, each drawn from a :class:`~mosculp.render.scene.Scene`:

- :func:`scene` (``scene.png``): sculpture and keyframe bodies on a glossy floor before a
  plaster wall;
- :func:`turntable` (``turntable.mp4``): the sculpture alone, orbited.

Each takes ``(scene, times, progress)``, writes its file, adds its timings (s) to ``times`` and
returns its figures for ``render.json``.
"""
from __future__ import annotations

import time

import numpy as np

from .composite import over, vertex_colours_from_image
from .gl import ID_FLOOR, MAX_PARTS, LightRig, Mesh, Renderer
from .materials import MATERIALS
from .outputs import write_png
from .plate import keyframe_times
from .scene import Scene, material_slots


def scene(sc: Scene, times: dict, progress=None) -> dict:
    """Synthetic scene: sculpture and keyframe bodies on a glossy floor before a plaster wall,
    lit by the chosen lights with shadows; the floor reflects what stands on it."""
    st = sc.style
    t0 = time.perf_counter()
    K_ts = keyframe_times(sc.frames_span, st.keyframes)
    meshes = [sc.sculpture_mesh()]
    slots, base = material_slots(st.material_of, backdrop=True)
    skin = MAX_PARTS - 3
    slots[skin], base[skin] = MATERIALS["original"], None
    if len(K_ts):
        Vk = sc.body_vertices(K_ts)
        imgs = dict(sc.frames(K_ts))
        for k, t in enumerate(K_ts):
            cols = vertex_colours_from_image(sc.to_camera(Vk[k]), sc.K, imgs[t], sc.body_depth(Vk[k]), sc.mask(t))
            meshes.append(Mesh(Vk[k], sc.whole.faces, np.full(len(Vk[k]), skin), (cols ** 2.2).astype(np.float32)))
    floor, wall = sc.backdrop_quads()
    rnd = sc.renderer
    kw = dict(base_colours=base, specular=st.specular, shadows=st.shadows)
    main = rnd.render(meshes + [floor, wall], sc.K, sc.wfc, sc.rig, slots, **kw)
    mirror = rnd.render(meshes, sc.K, sc.wfc, sc.rig, slots, mirror=True, **kw)
    img = np.where(np.isfinite(main.depth)[..., None], main.rgb, 0.0)
    on_floor = main.part == ID_FLOOR
    refl = on_floor & np.isfinite(mirror.depth)
    img[refl] = img[refl] * 0.62 + mirror.rgb[refl] * 0.38
    times["scene_s"] = time.perf_counter() - t0
    write_png(sc.wd.output("scene"), img)
    return {"keyframe_bodies": len(K_ts)}


def turntable(sc: Scene, times: dict, progress=None) -> dict:
    """The sculpture alone, the camera orbiting it once at 15 degrees elevation (no shadows:
    each view would need its own shadow maps)."""
    from ..video import VideoWriter
    cfg = sc.cfg
    t0 = time.perf_counter()
    S = cfg.turntable_size // 2 * 2
    rnd = Renderer(S, S, ctx=sc.renderer.ctx)
    mesh = sc.sculpture_mesh()
    c, r = sc.centre, sc.radius
    f = S / (2 * np.tan(np.radians(20)))
    K = np.array([[f, 0, S / 2], [0, f, S / 2], [0, 0, 1.0]])
    dist = r / np.sin(np.radians(20)) * 1.05
    yy = np.linspace(0, 1, S)[:, None, None]
    bg = (0.16 + 0.10 * (1 - yy)) * np.ones((S, S, 3))
    with VideoWriter(sc.wd.output("turntable"), 24) as vw:
        for i in range(cfg.turntable_frames):
            ang = 2 * np.pi * i / cfg.turntable_frames
            el = np.radians(15)
            eye = c + dist * np.array([np.cos(ang) * np.cos(el), np.sin(ang) * np.cos(el), np.sin(el)])
            wfc = camera_at(eye, c)
            rig = LightRig.around(c, r, wfc, sc.style.lights)
            b = rnd.render([mesh], K, wfc, rig, sc.slots, base_colours=sc.base, specular=sc.style.specular,
                           shadows=False)                      # self-shadows: 3 more passes a frame
            img = over(bg, b.rgb, b.alpha * np.isfinite(b.depth))
            vw.write((np.clip(img, 0, 1) * 255).astype(np.uint8))
    times["turntable_s"] = time.perf_counter() - t0
    return {"frames": cfg.turntable_frames}


def camera_at(eye: np.ndarray, target: np.ndarray) -> np.ndarray:
    """(4, 4) world_from_camera (OpenCV axes) for a camera at ``eye`` looking at ``target``, Z up."""
    z = target - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, [0, 0, 1.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    M = np.eye(4)
    M[:3, 0], M[:3, 1], M[:3, 2], M[:3, 3] = x, y, z, eye
    return M


VIEW_FUNCTIONS = {"scene": scene, "turntable": turntable}
