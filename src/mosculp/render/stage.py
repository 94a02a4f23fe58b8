"""The render stage (``mosculp render``): the sculpture back in the video, in a synthetic
scene and on a turntable.

Reads the work folder (``body.npz``, ``detections.npz``, ``track.json`` for the video,
``sculpture/display.npz`` and ``sculpture.json``); writes ``WORKDIR/render/``:

- ``still.png``: the whole sculpture with K keyframe copies of the real person over the clean
  background plate, each pixel showing what is nearest the camera;
- ``growing.mp4``: the video with the sculpture growing behind the moving person (each frame
  draws only the samples it adds: cost linear in the number of frames);
- ``scene.png``: sculpture and keyframe bodies on a glossy floor before a plaster wall;
- ``turntable.mp4``: the sculpture alone, orbited;
- ``render.json``: settings, timings, silhouette IoU of the person depth against the mask.
"""
from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from ..errors import MosculpError
from .composite import background_plate, front_mrf, iou, over, refine_depth, vertex_colours_from_image
from .gl import FLOOR, ID_FLOOR, ID_WALL, MAX_PARTS, SHADOW_CATCHER, WALL, LightRig, Mesh, Renderer
from .materials import MATERIALS, Material, lights, part_materials

OUTPUTS = ("still", "video", "scene", "turntable")


@dataclass
class RenderConfig:
    """Style and outputs.

    - ``materials``: ``"marble"`` or ``"marble,arms=metal,torso=wood"`` (see materials.py);
    - ``lights``: any of ``left,right,top``; ``specular``, ``shadows`` on/off;
    - ``transparency`` of the sculpture, 0-0.8; ``keyframes``: copies of the person in the still;
    - ``size``: longest side of the outputs, px (the turntable: ``turntable_size``);
    - ``video_tol``: sample spacing of the growing sculpture (m); ``lag``: frames the sculpture
      trails the person; ``outputs``: which of still, video, scene, turntable.
    """
    materials: str = "marble"
    lights: str = "left,right,top"
    specular: bool = True
    shadows: bool = True
    transparency: float = 0.0
    keyframes: int = 4
    size: int = 1280
    outputs: tuple[str, ...] = OUTPUTS
    video_tol: float = 0.02
    lag: int = 3
    turntable_frames: int = 48
    turntable_size: int = 640
    device: str = "auto"
    mrf_beta: float = 1.5
    fill_fraction: float = 0.08


class Scene:
    """Everything the outputs share, loaded once: fit, body, masks, camera at output size."""

    def __init__(self, workdir, cfg: RenderConfig, body=None):
        from ..body.fit import BodyFit
        from ..body.model import Body
        from ..keypoints.detections import Detections
        from ..sculpture.parts import ATOMIC_NAMES, COLOURS, PartSet

        wd = Path(workdir)
        for f, cmd in (("body.npz", "fit"), ("sculpture/display.npz", "sculpt"), ("detections.npz", "track")):
            if not (wd / f).exists():
                raise MosculpError(f"{wd / f} not found: run `mosculp {cmd}` first")
        self.wd, self.cfg = wd, cfg
        self.fit = BodyFit.load(wd / "body.npz")
        self.det = Detections.load(wd / "detections.npz")
        self.track = json.loads((wd / "track.json").read_text()) if (wd / "track.json").exists() else {}
        self.sculpt = json.loads((wd / "sculpture" / "sculpture.json").read_text())
        d = np.load(wd / "sculpture" / "display.npz")
        self.dv, self.df, self.dpid = d["vertices"], d["faces"].astype(np.int64), d["part_id"].astype(np.int64)
        self.dn = d["normals"] if "normals" in d.files else None
        self.body = body or Body("cpu")
        self.parts = PartSet.from_body(self.body)
        self.whole = self.parts.part("all")
        self.atomic = tuple(self.sculpt["parts"])
        mats = part_materials(cfg.materials, ATOMIC_NAMES)
        self.material_of = mats
        self.slots: list[Material] = [MATERIALS[mats[a]] for a in ATOMIC_NAMES]
        self.base: list = [COLOURS[a] if mats[a] == "plain" else None for a in ATOMIC_NAMES]
        self.slots += [MATERIALS["plain"]] * (MAX_PARTS - len(self.slots))
        self.base += [None] * (MAX_PARTS - len(self.base))
        self.slots[ID_FLOOR] = Material((0, 0, 0), SHADOW_CATCHER, 0, 1)
        self.lights = lights(cfg.lights)
        if not 0 <= cfg.transparency <= 0.8:
            raise MosculpError(f"transparency {cfg.transparency} is outside 0-0.8")
        for o in cfg.outputs:
            if o not in OUTPUTS:
                raise MosculpError(f"unknown output {o!r}: choose from {', '.join(OUTPUTS)}")
        cam = self.fit.camera
        s = min(1.0, cfg.size / max(cam.width, cam.height))
        self.W, self.H = int(round(cam.width * s)) // 2 * 2, int(round(cam.height * s)) // 2 * 2
        self.K = cam.K.copy()
        self.K[0] *= self.W / cam.width
        self.K[1] *= self.H / cam.height
        self.wfc = self.fit.world_from_camera
        self.cfw = np.linalg.inv(self.wfc)
        lo, hi = self.dv.min(0), self.dv.max(0)
        self.centre, self.radius = (lo + hi) / 2, float(np.linalg.norm(hi - lo) / 2)
        self.rig = LightRig.around(self.centre, self.radius, self.wfc, self.lights)
        self.frames_span = (int(round(self.sculpt["frames"][0])), int(round(self.sculpt["frames"][1])))
        self.renderer = Renderer(self.W, self.H, cfg.device)
        self._colours = None

    # ---- inputs per frame
    def video_path(self) -> str:
        p = self.track.get("video")
        for cand in (p, self.wd / str(p)) if p else ():
            if cand and Path(cand).exists():
                return str(cand)
        raise MosculpError(f"the input video {p!r} recorded in {self.wd / 'track.json'} is not found")

    def frames(self, ts):
        """RGB uint8 frames (H, W, 3) at output size for fit frames ``ts`` (sorted)."""
        import cv2

        from ..video import iter_frames
        ts = list(ts)
        want = set(ts)
        base = self.fit.start
        for i, img in enumerate(iter_frames(self.video_path(), base + ts[0], base + ts[-1] + 1)):
            t = ts[0] + i
            if t in want:
                if img.shape[1] != self.W or img.shape[0] != self.H:
                    img = cv2.resize(img, (self.W, self.H), interpolation=cv2.INTER_AREA)
                yield t, img

    def mask(self, t: int) -> np.ndarray:
        import cv2
        i = t + self.fit.start - self.det.start
        m = self.det.person_mask(i) if 0 <= i < self.det.num_frames else np.zeros(self.det.image_size[::-1], bool)
        if m.shape != (self.H, self.W):
            m = cv2.resize(m.astype(np.uint8), (self.W, self.H), interpolation=cv2.INTER_NEAREST).astype(bool)
        return m

    def body_vertices(self, ts) -> np.ndarray:
        """(len(ts), n, 3) world vertices of the whole (closed) body at fit frames ``ts``."""
        from ..sculpture.sweep import interpolate, world_vertices
        ts = np.asarray(ts, float)
        V = world_vertices(self.fit, self.body, *interpolate(self.fit, self.body, ts), self.whole.vertices)
        return self.whole.close(V)

    def to_camera(self, P: np.ndarray) -> np.ndarray:
        return P @ self.cfw[:3, :3].T + self.cfw[:3, 3]

    def body_depth(self, V: np.ndarray) -> np.ndarray:
        """(n, 3) world body vertices -> (H, W) rendered depth (inf off the body)."""
        return self.renderer.depth_map(self.K, self.wfc, V, self.whole.faces)

    def person_depth(self, V: np.ndarray, mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(raw body depth, depth refined to the mask)."""
        raw = self.body_depth(V)
        ys = np.nonzero(np.isfinite(raw).any(1))[0]
        height = (ys.max() - ys.min()) if len(ys) else self.H
        return raw, refine_depth(raw, mask, self.cfg.fill_fraction * height)

    def floor_quad(self) -> Mesh:
        c, r = self.centre, max(self.radius, 0.5) * 4
        v = np.array([[c[0] - r, c[1] - r, 0], [c[0] + r, c[1] - r, 0], [c[0] + r, c[1] + r, 0],
                      [c[0] - r, c[1] + r, 0]], np.float32)
        return Mesh(v, np.array([[0, 1, 2], [0, 2, 3]]), np.full(4, ID_FLOOR), normals=np.tile([0, 0, 1.0], (4, 1)))

    def backdrop_quads(self) -> tuple[Mesh, Mesh]:
        """The synthetic scene's floor (z = 0) and wall: the wall stands behind the sculpture,
        facing the camera; part ids ID_FLOOR and ID_WALL."""
        c, r = self.centre, max(self.radius, 0.5)
        toward = self.wfc[:3, 3] - c
        toward[2] = 0
        toward /= max(np.linalg.norm(toward), 1e-9)
        side = np.cross([0, 0, 1.0], toward)
        back = c - toward * (r * 1.3)
        back[2] = 0.0
        big = r * 6
        up = np.array([0, 0, 1.0])
        quad = np.array([[0, 1, 2], [0, 2, 3]])
        floor = Mesh(np.array([back - side * big, back + side * big, back + side * big + toward * 2 * big,
                               back - side * big + toward * 2 * big], np.float32),
                     quad, np.full(4, ID_FLOOR), normals=np.tile(up, (4, 1)))
        wall = Mesh(np.array([back - side * big, back + side * big, back + side * big + up * big,
                              back - side * big + up * big], np.float32),
                    quad, np.full(4, ID_WALL), normals=np.tile(toward, (4, 1)))
        return floor, wall

    def display_mesh(self, colours: np.ndarray | None = None) -> Mesh:
        part_v = np.zeros(len(self.dv), np.int64)
        for k in range(3):
            part_v[self.df[:, k]] = self.dpid
        return Mesh(self.dv, self.df, part_v, colours, normals=self.dn)

    def uses_original(self) -> bool:
        return any(self.material_of[a] == "original" for a in self.atomic)

    def sculpture_mesh(self) -> Mesh:
        """The display sculpture, with original-texture colours when a part uses them (cast once
        per Scene and shared by the still, the scene and the turntable)."""
        if self.uses_original() and self._colours is None:
            self._colours = _display_colours(self)
        return self.display_mesh(self._colours if self.uses_original() else None)

    def sculpture_buffers(self, meshes: list[Mesh]):
        r = self.renderer
        kw = dict(base_colours=self.base, specular=self.cfg.specular, shadows=self.cfg.shadows)
        b = r.render(meshes + [self.floor_quad()], self.K, self.wfc, self.rig, self.slots, **kw)
        return b

    def split(self, b):
        """Buffers -> (sculpture depth (inf elsewhere), floor-shadow opacity)."""
        is_s = (b.part >= 0) & (b.part < ID_FLOOR)
        return np.where(is_s, b.depth, np.inf), np.where(b.part == ID_FLOOR, b.alpha, 0.0)


def _display_colours(sc: Scene) -> np.ndarray:
    """Original-texture colours of the display mesh: each vertex takes the colour of the nearest
    body vertex over (up to 100 of) the span's frames, cast from those frames."""
    from scipy.spatial import cKDTree
    a, b = sc.frames_span
    ts = np.unique(np.linspace(a, b, min(100, b - a + 1)).round().astype(int))
    V = sc.body_vertices(ts)
    pts, cols = [], []
    for t, img in sc.frames(ts):
        k = int(np.searchsorted(ts, t))
        depth = sc.body_depth(V[k])
        cols.append(vertex_colours_from_image(sc.to_camera(V[k]), sc.K, img, depth, sc.mask(t)))
        pts.append(V[k])
    tree = cKDTree(np.concatenate(pts))
    _, idx = tree.query(sc.dv, workers=2)
    c = np.concatenate(cols)[idx]
    return (c ** 2.2).astype(np.float32)                        # sRGB -> linear for the shader


def still(sc: Scene, times: dict, progress=None) -> dict:
    """The still: plate + keyframe people + the whole sculpture, depth-ordered."""
    cfg = sc.cfg
    t0 = time.perf_counter()
    a, b = sc.frames_span
    n_plate = min(40, b - a + 1)
    plate_ts = np.unique(np.linspace(a, b, n_plate).round().astype(int))
    K_ts = np.unique(np.linspace(a, b, cfg.keyframes).round().astype(int)) if cfg.keyframes > 0 else np.zeros(0, int)
    key = {"video": str(sc.track.get("video")), "frames": [int(x) for x in plate_ts], "size": [sc.W, sc.H]}
    (sc.wd / "render").mkdir(exist_ok=True)
    cached = _cached_plate(sc, key)
    kkey = dict(key, frames=[int(x) for x in K_ts])
    imgs = _cached_keyframes(sc, kkey) if cached is not None else None
    if imgs is None:
        want = K_ts if cached is not None else np.union1d(plate_ts, K_ts)
        imgs = dict(sc.frames(want))
        np.savez(sc.wd / "render" / "keyframes.npz", **{str(t): imgs[t] for t in K_ts})
        (sc.wd / "render" / "keyframes.json").write_text(json.dumps(kkey))
    masks = {t: sc.mask(t) for t in imgs}
    plate = cached if cached is not None else _plate(sc, key, plate_ts, imgs, masks)
    times["plate_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    person_d = np.full((sc.H, sc.W), np.inf, np.float32)
    person_rgb = np.zeros((sc.H, sc.W, 3), np.float32)
    if len(K_ts):
        Vk = sc.body_vertices(K_ts)
        for k, t in enumerate(K_ts):
            _, d = sc.person_depth(Vk[k], masks[t])
            near = d < person_d
            person_d[near] = d[near]
            person_rgb[near] = imgs[t][near].astype(np.float32) / 255
    times["keyframes_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    mesh = sc.sculpture_mesh()
    times["original_texture_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    buf = sc.sculpture_buffers([mesh])
    times["sculpture_render_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    s_depth, shadow = sc.split(buf)
    front = front_mrf(s_depth, person_d, beta=cfg.mrf_beta)
    img = plate.astype(np.float32) / 255
    person = np.isfinite(person_d)
    img = np.where(shadow[..., None] > 0, img * (1 - shadow[..., None]), img)
    img[person] = person_rgb[person]
    out = over(img, buf.rgb, front * buf.alpha * (1 - cfg.transparency))
    times["composite_s"] = time.perf_counter() - t0
    _write_png(sc.wd / "render" / "still.png", out)
    np.savez_compressed(sc.wd / "render" / "still_layers.npz", sculpture_depth=s_depth.astype(np.float16),
                        person_depth=person_d.astype(np.float16), sculpture_front=front,
                        sculpture_rgb=(buf.rgb * 255).astype(np.uint8), person_rgb=(person_rgb * 255).astype(np.uint8),
                        K=sc.K)
    return {"keyframes": [int(t) for t in K_ts], "sculpture_pixels": int(np.isfinite(s_depth).sum()),
            "sculpture_front_pixels": int(front.sum())}


def _cached_plate(sc: Scene, key: dict):
    """The background plate from an earlier render of the same frames and size, or None."""
    import cv2
    p, meta = sc.wd / "render" / "plate.png", sc.wd / "render" / "plate.json"
    if p.exists() and meta.exists() and json.loads(meta.read_text()) == key:
        img = cv2.imread(str(p))
        if img is not None:
            return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
    return None


def _cached_keyframes(sc: Scene, key: dict):
    """The keyframes' video frames from an earlier render ({t: (H, W, 3) uint8}), or None."""
    p, meta = sc.wd / "render" / "keyframes.npz", sc.wd / "render" / "keyframes.json"
    if p.exists() and meta.exists() and json.loads(meta.read_text()) == key:
        with np.load(p) as z:
            return {int(k): z[k] for k in z.files}
    return None


def _plate(sc: Scene, key: dict, ts, imgs, masks) -> np.ndarray:
    """Temporal-median background plate (H, W, 3) uint8, written to render/plate.png."""
    import cv2
    plate = background_plate(np.stack([imgs[t] for t in ts]), np.stack([masks[t] for t in ts]))
    (sc.wd / "render").mkdir(exist_ok=True)
    cv2.imwrite(str(sc.wd / "render" / "plate.png"), cv2.cvtColor(plate, cv2.COLOR_RGB2BGR))
    (sc.wd / "render" / "plate.json").write_text(json.dumps(key))
    return plate


def growing(sc: Scene, times: dict, progress=None) -> dict:
    """The video: each frame adds the samples up to ``t - lag`` to the accumulated sculpture
    buffers (never redrawing earlier ones) and composites them with the frame and the person."""
    from ..sculpture.build import time_chunks
    from ..sculpture.sweep import densify
    from ..video import VideoWriter
    cfg = sc.cfg
    a, b = sc.frames_span
    chunk = 60                      # frames of sweep and of body vertices held at a time
    sel = sc.parts.part(list(sc.atomic))
    lookup = np.full(sc.body.m.template_vertices.shape[0], -1)
    lookup[sel.vertices] = np.arange(len(sel.vertices))
    n_closed = len(sel.close(np.zeros((1, len(sel.vertices), 3), np.float32))[0])
    part_v = np.zeros(n_closed, np.int64)
    for k in range(3):
        part_v[sel.faces[:, k]] = sel.part_id
    times["video_densify_s"] = 0.0

    def sweep():                    # (time, (n, 3) closed part meshes) in time order, a chunk at a time
        for k, (c0, c1) in enumerate(time_chunks(a, b, chunk)):
            t1 = time.perf_counter()
            sw = densify(sc.fit, sc.body, sel.vertices, c0, c1, cfg.video_tol)
            P = sel.close(sw.vertices[:, lookup[sel.vertices]])
            times["video_densify_s"] += time.perf_counter() - t1
            for s in range(1 if k else 0, len(sw.times)):      # a chunk's first sample ended the last one
                yield float(sw.times[s]), P[s]

    def body_chunks():              # (frame, (V, 3) whole-body vertices), a chunk at a time
        for c0 in range(a, b + 1, chunk):
            ts = np.arange(c0, min(c0 + chunk, b + 1))
            yield from zip(ts.tolist(), sc.body_vertices(ts))

    ious_raw, ious = [], []
    n_samples = 0
    path = sc.wd / "render" / "growing.mp4"
    t0 = time.perf_counter()
    orig = sc.uses_original()
    frame_cols: dict[int, np.ndarray] = {}
    samples, bodies = sweep(), body_chunks()
    nxt = next(samples, None)
    in_whole = np.searchsorted(sc.whole.vertices, sel.vertices)         # part vertex -> whole-body row
    # the accumulated sculpture lives in its own renderer; person depths use the scene's
    acc = Renderer(sc.W, sc.H, ctx=sc.renderer.ctx)
    acc.begin(sc.K, sc.wfc, sc.rig, sc.slots, base_colours=sc.base, specular=cfg.specular, shadows=cfg.shadows)
    acc.draw(sc.floor_quad(), cast_shadows=False)       # a shadow catcher: at the far plane, see gl.py
    with VideoWriter(path, sc.fit.fps) as vw:
        for t, img in sc.frames(range(a, b + 1)):
            tb, Vb = next(bodies)
            while tb < t:               # (frames are consecutive; this only guards the pairing)
                tb, Vb = next(bodies)
            m = sc.mask(t)
            raw, pd = sc.person_depth(Vb, m)
            ious_raw.append(iou(np.isfinite(raw), m))
            ious.append(iou(np.isfinite(pd), m))
            if orig:
                frame_cols[t] = vertex_colours_from_image(sc.to_camera(Vb), sc.K, img, raw, m)
            new_v, new_c = [], []
            while nxt is not None and nxt[0] <= t - cfg.lag:    # the samples that are now in the past
                st, Ps = nxt
                new_v.append(Ps)
                if orig:
                    ft = int(np.clip(round(st), a, t))
                    src = frame_cols.get(ft, frame_cols[t])
                    cols = np.concatenate([src[in_whole], np.full((n_closed - len(sel.vertices), 3), 0.6)])
                    new_c.append((cols ** 2.2).astype(np.float32))
                n_samples += 1
                nxt = next(samples, None)
            if new_v:                   # the frame's new samples in one draw (fewer draw calls)
                n_new = len(new_v)
                faces = (sel.faces[None] + n_closed * np.arange(n_new)[:, None, None]).reshape(-1, 3)
                acc.draw(Mesh(np.concatenate(new_v), faces, np.tile(part_v, n_new),
                              np.concatenate(new_c) if orig else None))
            for old in [k for k in frame_cols if k < t - cfg.lag - 2]:
                del frame_cols[old]
            buf = acc.read()
            s_depth, shadow = sc.split(buf)
            front = front_mrf(s_depth, pd, beta=cfg.mrf_beta)
            out = img.astype(np.float32) / 255
            no_person = ~np.isfinite(pd)
            out = np.where((shadow > 0)[..., None] & no_person[..., None], out * (1 - shadow[..., None]), out)
            out = over(out, buf.rgb, front * buf.alpha * (1 - cfg.transparency))
            vw.write((np.clip(out, 0, 1) * 255).astype(np.uint8))
            if progress:
                progress(t - a + 1)
    n_samples += (nxt is not None) + sum(1 for _ in samples)             # the last lag frames' samples
    times["video_s"] = time.perf_counter() - t0
    return {"frames": b - a + 1, "samples": int(n_samples), "person_iou_raw": float(np.mean(ious_raw)),
            "person_iou_refined": float(np.mean(ious))}


def scene(sc: Scene, times: dict, progress=None) -> dict:
    """Synthetic scene: sculpture and keyframe bodies on a glossy floor before a plaster wall,
    lit by the chosen lights with shadows; the floor reflects what stands on it."""
    cfg = sc.cfg
    t0 = time.perf_counter()
    a, b = sc.frames_span
    K_ts = np.unique(np.linspace(a, b, max(cfg.keyframes, 0)).round().astype(int)) if cfg.keyframes else []
    meshes = [sc.sculpture_mesh()]
    slots = list(sc.slots)
    base = list(sc.base)
    skin = MAX_PARTS - 3
    slots[skin], base[skin] = MATERIALS["original"], None
    if len(K_ts):
        Vk = sc.body_vertices(K_ts)
        imgs = dict(sc.frames(K_ts))
        for k, t in enumerate(K_ts):
            cols = vertex_colours_from_image(sc.to_camera(Vk[k]), sc.K, imgs[t], sc.body_depth(Vk[k]), sc.mask(t))
            meshes.append(Mesh(Vk[k], sc.whole.faces, np.full(len(Vk[k]), skin), (cols ** 2.2).astype(np.float32)))
    floor, wall = sc.backdrop_quads()
    slots[ID_FLOOR] = Material((0.55, 0.42, 0.30), FLOOR, 0.5, 80.0)
    slots[ID_WALL] = Material((0.80, 0.78, 0.74), WALL, 0.02, 4.0)
    rnd = sc.renderer
    kw = dict(base_colours=base, specular=cfg.specular, shadows=cfg.shadows)
    main = rnd.render(meshes + [floor, wall], sc.K, sc.wfc, sc.rig, slots, **kw)
    mirror = rnd.render(meshes, sc.K, sc.wfc, sc.rig, slots, mirror=True, **kw)
    img = np.where(np.isfinite(main.depth)[..., None], main.rgb, 0.0)
    on_floor = main.part == ID_FLOOR
    refl = on_floor & np.isfinite(mirror.depth)
    img[refl] = img[refl] * 0.62 + mirror.rgb[refl] * 0.38
    times["scene_s"] = time.perf_counter() - t0
    _write_png(sc.wd / "render" / "scene.png", img)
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
    with VideoWriter(sc.wd / "render" / "turntable.mp4", 24) as vw:
        for i in range(cfg.turntable_frames):
            ang = 2 * np.pi * i / cfg.turntable_frames
            el = np.radians(15)
            eye = c + dist * np.array([np.cos(ang) * np.cos(el), np.sin(ang) * np.cos(el), np.sin(el)])
            wfc = _camera_at(eye, c)
            rig = LightRig.around(c, r, wfc, sc.lights)
            b = rnd.render([mesh], K, wfc, rig, sc.slots, base_colours=sc.base, specular=cfg.specular,
                           shadows=False)                      # self-shadows: 3 more passes a frame
            img = over(bg, b.rgb, b.alpha * np.isfinite(b.depth))
            vw.write((np.clip(img, 0, 1) * 255).astype(np.uint8))
    times["turntable_s"] = time.perf_counter() - t0
    return {"frames": cfg.turntable_frames}


def _camera_at(eye: np.ndarray, target: np.ndarray) -> np.ndarray:
    """(4, 4) world_from_camera (OpenCV axes) for a camera at ``eye`` looking at ``target``, Z up."""
    z = target - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, [0, 0, 1.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    M = np.eye(4)
    M[:3, 0], M[:3, 1], M[:3, 2], M[:3, 3] = x, y, z, eye
    return M


def _write_png(path: Path, img: np.ndarray) -> None:
    import cv2
    path.parent.mkdir(exist_ok=True)
    cv2.imwrite(str(path), cv2.cvtColor((np.clip(img, 0, 1) * 255).astype(np.uint8), cv2.COLOR_RGB2BGR))


def render(workdir, config: RenderConfig | None = None, progress=None, body=None) -> dict:
    """Runs the requested outputs; returns and writes ``render/render.json``."""
    from ..pipeline import Progress
    cfg = config or RenderConfig()
    prog = Progress(progress)
    sc = Scene(workdir, cfg, body)
    (sc.wd / "render").mkdir(exist_ok=True)
    times: dict = {}
    st: dict = {"size": [sc.W, sc.H], "materials": sc.material_of, "lights": list(sc.lights)}
    try:
        for name, fn, n in (("still", still, 0), ("video", growing, sc.frames_span[1] - sc.frames_span[0] + 1),
                            ("scene", scene, 0), ("turntable", turntable, 0)):
            if name in cfg.outputs:
                prog.phase(f"render: {name}", n or None)
                st[name] = fn(sc, times, prog if n else None)
                prog.close()
    finally:
        sc.renderer.release()
    st["seconds"] = times
    st["config"] = asdict(cfg)
    (sc.wd / "render" / "render.json").write_text(json.dumps(st, indent=2, default=float))
    return st
