"""The render stage's outputs, each drawn from a :class:`~mosculp.render.scene.Scene`.

- :func:`still` (``still.png``): the whole sculpture with K keyframe copies of the real person
  over the clean background plate, each pixel showing what is nearest the camera;
- :func:`growing` (``growing.mp4``): the video with the sculpture growing behind the moving
  person (each frame draws only the samples it adds: cost linear in the number of frames);

The views of the sculpture in its world (``scene.png``, ``turntable.mp4``) are in
:mod:`mosculp.render.views`.

Each takes ``(scene, times, progress)``, writes its file, adds its timings (s) to ``times`` and
returns its figures for ``render.json``.
"""
from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from .composite import front_mrf, iou, over, vertex_colours_from_image
from .gl import Mesh, Renderer
from .plate import keyframe_times, plate_and_keyframes
from .scene import Scene, part_of_vertex

GROW_CHUNK = 60           # frames of sweep and of body vertices the growing video holds at a time


def still(sc: Scene, times: dict, progress=None) -> dict:
    """The still: plate + keyframe people + the whole sculpture, depth-ordered."""
    st = sc.style
    t0 = time.perf_counter()
    K_ts = keyframe_times(sc.frames_span, st.keyframes)
    plate, imgs, masks = plate_and_keyframes(sc, K_ts)
    times["plate_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    person_d, person_rgb = _keyframe_people(sc, K_ts, imgs, masks)
    times["keyframes_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    mesh = sc.sculpture_mesh()
    times["original_texture_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    buf = sc.sculpture_buffers([mesh])
    times["sculpture_render_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    s_depth, shadow = sc.split(buf)
    front = front_mrf(s_depth, person_d, beta=sc.cfg.mrf_beta)
    img = plate.astype(np.float32) / 255
    person = np.isfinite(person_d)
    img = np.where(shadow[..., None] > 0, img * (1 - shadow[..., None]), img)
    img[person] = person_rgb[person]
    out = over(img, buf.rgb, front * buf.alpha * (1 - st.transparency))
    times["composite_s"] = time.perf_counter() - t0
    write_png(sc.wd.output("still"), out)
    np.savez_compressed(sc.wd.still_layers, sculpture_depth=s_depth.astype(np.float16),
                        person_depth=person_d.astype(np.float16), sculpture_front=front,
                        sculpture_rgb=(buf.rgb * 255).astype(np.uint8), person_rgb=(person_rgb * 255).astype(np.uint8),
                        K=sc.K)
    return {"keyframes": [int(t) for t in K_ts], "sculpture_pixels": int(np.isfinite(s_depth).sum()),
            "sculpture_front_pixels": int(front.sum())}


def _keyframe_people(sc: Scene, ts, imgs: dict, masks: dict) -> tuple[np.ndarray, np.ndarray]:
    """The keyframe people at fit frames ``ts``: (depth refined to the mask (H, W) m, inf where
    none; rgb (H, W, 3) 0-1 of the nearest one)."""
    person_d = np.full((sc.H, sc.W), np.inf, np.float32)
    person_rgb = np.zeros((sc.H, sc.W, 3), np.float32)
    if len(ts):
        Vk = sc.body_vertices(ts)
        for k, t in enumerate(ts):
            _, d = sc.person_depth(Vk[k], masks[t])
            near = d < person_d
            person_d[near] = d[near]
            person_rgb[near] = imgs[t][near].astype(np.float32) / 255
    return person_d, person_rgb


@dataclass
class _SweptParts:
    """The swept parts' closed mesh: ``mesh`` (a PartMesh), ``lookup`` (Anny vertex -> row of the
    sweep, -1), ``n_closed`` vertices with caps, ``part_v`` (n_closed,) slot per vertex,
    ``in_whole`` (n,) row of each part vertex in the whole body's closed mesh."""
    mesh: object
    lookup: np.ndarray
    n_closed: int
    part_v: np.ndarray
    in_whole: np.ndarray

    @classmethod
    def of(cls, sc: Scene) -> "_SweptParts":
        sel = sc.parts.part(list(sc.atomic))
        lookup = np.full(sc.body.m.template_vertices.shape[0], -1)
        lookup[sel.vertices] = np.arange(len(sel.vertices))
        n_closed = len(sel.close(np.zeros((1, len(sel.vertices), 3), np.float32))[0])
        return cls(sel, lookup, n_closed, part_of_vertex(sel.faces, sel.part_id, n_closed),
                   np.searchsorted(sc.whole.vertices, sel.vertices))


def _sweep_samples(sc: Scene, sp: _SweptParts, times: dict):
    """(time, (n_closed, 3) closed part meshes) of the growing sculpture's samples in time order,
    densified a chunk of frames at a time."""
    from ..sculpture.sweep import densify, time_chunks
    a, b = sc.frames_span
    for k, (c0, c1) in enumerate(time_chunks(a, b, GROW_CHUNK)):
        t1 = time.perf_counter()
        sw = densify(sc.fit, sc.body, sp.mesh.vertices, c0, c1, sc.cfg.video_tol)
        P = sp.mesh.close(sw.vertices[:, sp.lookup[sp.mesh.vertices]])
        times["video_densify_s"] += time.perf_counter() - t1
        for s in range(1 if k else 0, len(sw.times)):      # a chunk's first sample ended the last one
            yield float(sw.times[s]), P[s]


def _body_frames(sc: Scene):
    """(fit frame, (V, 3) whole-body world vertices) over the span, a chunk of frames at a time."""
    a, b = sc.frames_span
    for c0 in range(a, b + 1, GROW_CHUNK):
        ts = np.arange(c0, min(c0 + GROW_CHUNK, b + 1))
        yield from zip(ts.tolist(), sc.body_vertices(ts))


class _Growth:
    """The accumulated sculpture of the growing video: its own renderer (the person depths use
    the scene's), the samples not drawn yet, and the frames' colour casts the samples take."""

    def __init__(self, sc: Scene, times: dict):
        self.sc, self.sp = sc, _SweptParts.of(sc)
        self.samples = _sweep_samples(sc, self.sp, times)
        self.nxt = next(self.samples, None)
        self.n_samples = 0
        self.original = sc.uses_original()
        self.frame_cols: dict[int, np.ndarray] = {}
        self.acc = Renderer(sc.W, sc.H, ctx=sc.renderer.ctx)
        self.acc.begin(sc.K, sc.wfc, sc.rig, sc.slots, base_colours=sc.base, specular=sc.style.specular,
                       shadows=sc.style.shadows)
        self.acc.draw(sc.floor_quad(), cast_shadows=False)       # a shadow catcher: at the far plane, see gl.py

    def add(self, t: int, img: np.ndarray, Vb: np.ndarray, raw: np.ndarray, mask: np.ndarray) -> None:
        """Draws the samples up to ``t - lag`` (fit frames) in one draw; ``img``, body vertices
        ``Vb``, its raw depth and ``mask`` at ``t`` give the original colours."""
        sc, sp = self.sc, self.sp
        a, lag = sc.frames_span[0], sc.cfg.lag
        if self.original:
            self.frame_cols[t] = vertex_colours_from_image(sc.to_camera(Vb), sc.K, img, raw, mask)
        new_v, new_c = [], []
        while self.nxt is not None and self.nxt[0] <= t - lag:    # the samples that are now in the past
            st, Ps = self.nxt
            new_v.append(Ps)
            if self.original:
                src = self.frame_cols.get(int(np.clip(round(st), a, t)), self.frame_cols[t])
                cols = np.concatenate([src[sp.in_whole], np.full((sp.n_closed - len(sp.mesh.vertices), 3), 0.6)])
                new_c.append((cols ** 2.2).astype(np.float32))
            self.n_samples += 1
            self.nxt = next(self.samples, None)
        if new_v:
            n_new = len(new_v)
            faces = (sp.mesh.faces[None] + sp.n_closed * np.arange(n_new)[:, None, None]).reshape(-1, 3)
            self.acc.draw(Mesh(np.concatenate(new_v), faces, np.tile(sp.part_v, n_new),
                               np.concatenate(new_c) if self.original else None))
        for old in [k for k in self.frame_cols if k < t - lag - 2]:
            del self.frame_cols[old]

    def total_samples(self) -> int:
        """Samples drawn plus those the last ``lag`` frames never reached."""
        return self.n_samples + (self.nxt is not None) + sum(1 for _ in self.samples)


def growing(sc: Scene, times: dict, progress=None) -> dict:
    """The video: each frame adds the samples up to ``t - lag`` to the accumulated sculpture
    buffers (never redrawing earlier ones) and composites them with the frame and the person."""
    from ..video import VideoWriter
    a, b = sc.frames_span
    times["video_densify_s"] = 0.0
    grow = _Growth(sc, times)
    bodies = _body_frames(sc)
    ious_raw, ious = [], []
    t0 = time.perf_counter()
    with VideoWriter(sc.wd.output("video"), sc.fit.fps) as vw:
        for t, img in sc.frames(range(a, b + 1)):
            tb, Vb = next(bodies)
            while tb < t:               # (frames are consecutive; this only guards the pairing)
                tb, Vb = next(bodies)
            m = sc.mask(t)
            raw, pd = sc.person_depth(Vb, m)
            ious_raw.append(iou(np.isfinite(raw), m))
            ious.append(iou(np.isfinite(pd), m))
            grow.add(t, img, Vb, raw, m)
            vw.write(_growing_frame(sc, img, grow.acc.read(), pd))
            if progress:
                progress(t - a + 1)
    n_samples = grow.total_samples()
    times["video_s"] = time.perf_counter() - t0
    return {"frames": b - a + 1, "samples": int(n_samples), "person_iou_raw": float(np.mean(ious_raw)),
            "person_iou_refined": float(np.mean(ious))}


def _growing_frame(sc: Scene, img: np.ndarray, buf, person_d: np.ndarray) -> np.ndarray:
    """One frame of the growing video: video frame ``img`` (H, W, 3) uint8, the accumulated
    sculpture's buffers and the person's depth (H, W) m -> (H, W, 3) uint8."""
    s_depth, shadow = sc.split(buf)
    front = front_mrf(s_depth, person_d, beta=sc.cfg.mrf_beta)
    out = img.astype(np.float32) / 255
    no_person = ~np.isfinite(person_d)
    out = np.where((shadow > 0)[..., None] & no_person[..., None], out * (1 - shadow[..., None]), out)
    out = over(out, buf.rgb, front * buf.alpha * (1 - sc.style.transparency))
    return (np.clip(out, 0, 1) * 255).astype(np.uint8)


def write_png(path, img: np.ndarray) -> None:
    """(H, W, 3) RGB float 0-1 -> an 8-bit PNG at ``path`` (its folder made if missing)."""
    import cv2
    path.parent.mkdir(exist_ok=True)
    cv2.imwrite(str(path), cv2.cvtColor((np.clip(img, 0, 1) * 255).astype(np.uint8), cv2.COLOR_RGB2BGR))


OUTPUT_FUNCTIONS = {"still": still, "video": growing}
