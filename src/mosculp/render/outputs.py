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

import json
import time
from dataclasses import dataclass, field

import numpy as np

from ..sculpture.mesh import vertex_normals
from .composite import (gap_px, iou, mask_box, own_moment, own_spans, own_tolerance, over, part_motion, teeth_px, tied,
                        time_aware_front, vertex_colours_from_image, yielded)
from .gl import MAX_PARTS, Mesh, NearestTags, Renderer
from .plate import plate_and_keyframes
from .scene import Scene, part_of_vertex

GROW_CHUNK = 60           # frames of sweep and of body vertices the growing video holds at a time
MOMENT_FRAMES = 60        # frames back the growing video looks for the person's own moment
MOMENT_STRIDE = 4         # every how many body vertices the growing video measures the parts' moves with
GROW_RANGE_FRAMES = 150   # frames of the growing video per Ray task at least (a run on Ray; shorter: none)
GROW_RANGE_MIN_CPUS = 4   # Ray CPUs from which the video goes as ranges: 2 on 2 cores lost (1200 frames: 310 -> 340 s)
TRAVEL_TAG_STRIDE = 8     # every how many sample vertices give the display's times under a travelling camera
TRAVEL_VIDEO_PX = 4.0     # ... its sculpture clustered on cubes of this many video pixels (where coarser than the display's)
TRAVEL_SHADOW_FRAMES = 8  # ... and every how many frames its shadows are cast again (3 of a frame's 4 draws)
REPLAY_SHARE = 0.54       # a frame replayed (drawn, not composited) against one made (taiji: 200 in 24.7 s; 240 in 55 s)


def still(sc: Scene, times: dict, progress=None) -> dict:
    """The still: plate + keyframe people + the whole sculpture. A keyframe person is shown over
    sculpture of their own moment (the nearest sample's time within their span for its part,
    :func:`keyframe_spans`), and where the sculpture is no further in front of them than its
    part's tolerance (:func:`~mosculp.render.composite.tied`: within what a monocular fit can
    place, as in the growing video); elsewhere depth decides (the MRF). What does not depend on
    the sculpture (:class:`StillInputs`) is read back when a run made it beside the sculpt stage."""
    st = sc.style
    ins = ready_still_inputs(sc, times)
    t0 = time.perf_counter()
    mesh = sc.sculpture_mesh()
    times["original_texture_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    buf = sc.sculpture_buffers([mesh])
    times["sculpture_render_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    person_d, person_k, tags = ins.person_depth, ins.person_keyframe, ins.tags
    s_depth, shadow = sc.split(buf)
    own = ins.own | tied(person_d, s_depth, tags, ins.tolerance)
    person = np.isfinite(person_d)
    front = time_aware_front(s_depth, person_d, own, beta=sc.cfg.mrf_beta)
    teeth = yielded(front, person_d, s_depth, own, teeth_px(sc.W, sc.H), gap_px(sc.W, sc.H))   # recorded as own
    front &= ~teeth
    own = own | teeth
    img = ins.plate.astype(np.float32) / 255
    person_rgb = ins.person_rgb.astype(np.float32) / 255
    img = np.where(shadow[..., None] > 0, img * (1 - shadow[..., None]), img)
    img[person] = person_rgb[person]
    out = over(img, buf.rgb, front * buf.alpha * (1 - st.transparency))
    times["composite_s"] = time.perf_counter() - t0
    write_png(sc.wd.output("still"), out)
    np.savez_compressed(sc.wd.still_layers, sculpture_depth=s_depth.astype(np.float16),
                        person_depth=person_d.astype(np.float16), sculpture_front=front,
                        sculpture_rgb=(buf.rgb * 255).astype(np.uint8), person_rgb=ins.person_rgb,
                        K=sc.K, person_front=person & ~front, person_keyframe=person_k.astype(np.int16),
                        sample_time=tags[..., 0], own_moment=own)
    shown = [float((~front[person_k == k]).mean()) for k in range(len(ins.keyframes)) if (person_k == k).any()]
    return {"keyframes": [int(t) for t in ins.keyframes], "sculpture_pixels": int(np.isfinite(s_depth).sum()),
            "sculpture_front_pixels": int(front.sum()), "own_moment_pixels": int(own.sum()),
            "person_shown_share": float((person & ~front).sum() / max(person.sum(), 1)),
            "person_shown_mean": float(np.mean(shown)) if shown else 1.0}


@dataclass(frozen=True)
class StillInputs:
    """What the still needs that the sculpture does not change, seen by the still's camera (W, H):
    ``keyframes`` (K,) int fit frames of the keyframe people; ``plate`` (H, W, 3) uint8 the clean
    background; ``person_depth`` (H, W) float32 m, the nearest keyframe person's depth refined to
    the mask (inf: none); ``person_rgb`` (H, W, 3) uint8 that person's video colour;
    ``person_keyframe`` (H, W) int16 their index in ``keyframes`` (-1); ``tags`` (H, W, 2)
    float32 the nearest swept sample's time (fit frames) and part slot (nan: none); ``own`` (H, W)
    bool where the person is before sculpture of their own moment; ``tolerance`` (MAX_PARTS,) m
    each part's tolerance (:func:`part_tolerances`); ``key``: what they were made from
    (:func:`still_key`); ``seconds``: what making them took ({step: s}, as ``times``).
    ``render/still_inputs.npz`` holds them (:meth:`save`)."""
    keyframes: np.ndarray
    plate: np.ndarray
    person_depth: np.ndarray
    person_rgb: np.ndarray
    person_keyframe: np.ndarray
    tags: np.ndarray
    own: np.ndarray
    tolerance: np.ndarray
    key: str
    seconds: dict = field(default_factory=dict)

    def save(self, path) -> None:
        """Write them (uncompressed npz: read back in a fraction of a second), atomically."""
        from pathlib import Path
        path = Path(path)
        part = path.with_name(path.stem + ".part.npz")
        np.savez(part, keyframes=self.keyframes, plate=self.plate, person_depth=self.person_depth,
                 person_rgb=self.person_rgb, person_keyframe=self.person_keyframe, tags=self.tags, own=self.own,
                 tolerance=self.tolerance,
                 key=np.array(self.key), seconds=np.array(json.dumps(self.seconds)))
        part.replace(path)

    @classmethod
    def load(cls, path, key: str) -> "StillInputs | None":
        """Those at ``path`` when they were made from ``key``, else None (missing, other, unreadable)."""
        try:
            with np.load(path) as z:
                if str(z["key"]) != key:
                    return None
                return cls(*(z[k] for k in ("keyframes", "plate", "person_depth", "person_rgb", "person_keyframe",
                                            "tags", "own", "tolerance")), key, json.loads(str(z["seconds"])))
        except (OSError, KeyError, ValueError):
            return None


def still_key(sc: Scene) -> str:
    """What Scene ``sc``'s :class:`StillInputs` are made from: the fit, the detections and the
    track record (size and time of their files), the sculpture's parts, span and voxel, the
    still's camera, and the render settings they use (not the style's materials and lights)."""
    files = {name: [p.stat().st_size, p.stat().st_mtime_ns] for name, p in
             (("body", sc.wd.body), ("detections", sc.wd.detections), ("track", sc.wd.track_json)) if p.exists()}
    cfg = {k: getattr(sc.cfg, k) for k in ("keyframes", "keyframe_place", "size", "video_tol", "fill_fraction",
                                            "device")}
    cfg["tags_tol"] = TAGS_TOL
    return json.dumps({"files": files, "parts": list(sc.atomic), "span": list(sc.frames_span),
                       "resolution": sc.own_resolution(), "size": [sc.W, sc.H], "K": np.round(sc.K, 6).tolist(),
                       "wfc": np.round(sc.wfc, 6).tolist(), "config": cfg}, sort_keys=True, default=float)


def still_inputs(sc: Scene, times: dict | None = None) -> StillInputs:
    """The still's :class:`StillInputs` for Scene ``sc`` (which needs no display mesh): the keyframe
    times, the plate and the keyframe people (``times["plate_s"]``, ``["keyframes_s"]``), the
    swept samples' time tags and the people's own moments (``["time_tags_s"]``)."""
    times = {} if times is None else times
    mine: dict = {}
    t0 = time.perf_counter()
    K_ts = sc.keyframe_times(sc.style.keyframes)
    plate, imgs, masks = plate_and_keyframes(sc, K_ts)
    mine["plate_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    person_d, person_rgb, person_k = _keyframe_people(sc, K_ts, imgs, masks)
    mine["keyframes_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    tags = sample_tags(sc, mine) if len(K_ts) else np.full((sc.H, sc.W, 2), np.nan, np.float32)
    tol = part_tolerances(sc, K_ts)
    own = own_moment(person_k, tags, keyframe_spans(sc, K_ts, tol))
    mine["time_tags_s"] = time.perf_counter() - t0
    times.update(mine)
    return StillInputs(np.asarray(K_ts, np.int64), plate, person_d, person_rgb, person_k.astype(np.int16),
                       tags.astype(np.float32), own, tol, still_key(sc), mine)


def ready_still_inputs(sc: Scene, times: dict) -> StillInputs:
    """:class:`StillInputs` read from ``render/still_inputs.npz`` when made from what ``sc`` holds now
    (:func:`still_key`; ``times["still_inputs_read_s"]``, and what making them took as
    ``times["ahead_<step>"]``), else made (:func:`still_inputs`) and saved."""
    t0 = time.perf_counter()
    ins = StillInputs.load(sc.wd.still_inputs, still_key(sc))
    if ins is not None:
        times["still_inputs_read_s"] = time.perf_counter() - t0
        times.update({f"ahead_{k}": v for k, v in ins.seconds.items()})
        return ins
    ins = still_inputs(sc, times)
    sc.wd.render_dir.mkdir(exist_ok=True)
    ins.save(sc.wd.still_inputs)
    return ins


def _keyframe_people(sc: Scene, ts, imgs: dict, masks: dict) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The keyframe people at fit frames ``ts``: (depth refined to the mask (H, W) m, inf where
    none; rgb (H, W, 3) uint8 of the nearest one; (H, W) int index into ``ts`` of the nearest, -1)."""
    person_d = np.full((sc.H, sc.W), np.inf, np.float32)
    person_rgb = np.zeros((sc.H, sc.W, 3), np.uint8)
    person_k = np.full((sc.H, sc.W), -1, np.int64)
    if len(ts):
        Vk = sc.body_vertices(ts)
        for k, t in enumerate(ts):
            _, d = sc.person_depth(Vk[k], masks[t])
            near = d < person_d
            person_d[near] = d[near]
            person_rgb[near] = imgs[t][near]
            person_k[near] = k
    return person_d, person_rgb, person_k


def part_tolerances(sc: Scene, ts) -> np.ndarray:
    """(MAX_PARTS,) m: each part's :func:`~mosculp.render.composite.own_tolerance`, from the body
    at the first of fit frames ``ts`` (zeros without keyframes)."""
    if len(ts) == 0:
        return np.zeros(MAX_PARTS)
    ref = sc.body_vertices(np.asarray(ts, int)[:1])[0]
    return own_tolerance(ref, sc.whole_part_slots(), MAX_PARTS, sc.own_resolution())


def keyframe_spans(sc: Scene, ts, tol: np.ndarray | None = None) -> np.ndarray:
    """(K, MAX_PARTS, 2) fit frames, first and last (inclusive), of each keyframe person's own
    moment per part (:func:`~mosculp.render.composite.own_spans`): the frames around ``ts[k]``
    in which that part stays within its :func:`~mosculp.render.composite.own_tolerance` of its
    pose at ``ts[k]`` (``tol``: :func:`part_tolerances`, computed when not given)."""
    a, b = sc.frames_span
    ts = np.asarray(ts, int)
    if len(ts) == 0:
        return np.zeros((0, MAX_PARTS, 2), np.float32)
    part_v = sc.whole_part_slots()
    ref = sc.body_vertices(ts)
    tol = part_tolerances(sc, ts) if tol is None else tol
    motion = [[] for _ in ts]
    for c0 in range(a, b + 1, GROW_CHUNK):
        V = sc.body_vertices(np.arange(c0, min(c0 + GROW_CHUNK, b + 1)))
        for k in range(len(ts)):
            motion[k].append(part_motion(V, ref[k], part_v, MAX_PARTS))
    return np.stack([own_spans(np.concatenate(m), int(t) - a, tol) + a for m, t in zip(motion, ts)])


#: the still's time tags sample the sweep this many times more coarsely than the growing video
#: (``video_tol``): a tag only says when, and a part's own span is several of its tolerances long
#: (taiji's 240 frames: the tags 6.8 -> 4.3 s, the still 0.14/255 from the one at ``video_tol``;
#: the cartwheel 5.5 -> 2.9 s, 0.019/255; docs/experiments.md)
TAGS_TOL = 2.0


def sample_tags(sc: Scene, times: dict, view: tuple[np.ndarray, np.ndarray, tuple[int, int]] | None = None,
                key: str = "still_densify_s") -> np.ndarray:
    """(H, W, 2) float32 time (fit frames) and part slot of the nearest swept sample of the
    sculpture's parts over the span, seen from the still's camera (nan: none), drawn a chunk
    of samples at a time (the display mesh is what is shown; the samples only say when), the
    samples :data:`TAGS_TOL` times ``video_tol`` apart. ``view``: another camera, (K (3, 3) px,
    world_from_camera (4, 4), (W, H) px); ``key``: the ``times`` entry the densifying adds to."""
    sp = _SweptParts.of(sc)
    K, wfc, (W, H) = view if view is not None else (sc.K, sc.wfc, (sc.W, sc.H))
    tagger = NearestTags(W, H, sc.renderer.ctx)
    tagger.begin(K, wfc)
    times.setdefault(key, 0.0)
    batch: list = []
    for st, P, faces, _ in _moved_samples(sc, sp, times, key, TAGS_TOL * sc.cfg.video_tol):
        batch.append((st, P, faces))
        if len(batch) == 64:
            _draw_tags(tagger, sp, batch)
            batch = []
    _draw_tags(tagger, sp, batch)
    out = tagger.read()
    tagger.release()
    return out


def _draw_tags(tagger: NearestTags, sp: "_SweptParts", batch: list) -> None:
    """Draws samples ``[(time, (n_closed, 3) vertices, (k, 3) faces drawn)]`` into ``tagger`` in
    one call, each vertex tagged with its sample's time and its part slot."""
    if not batch:
        return
    V, faces = sp.stack([P for _, P, _ in batch], [f for _, _, f in batch])
    tags = np.stack([np.repeat([t for t, _, _ in batch], sp.n_closed), np.tile(sp.part_v, len(batch))], 1)
    tagger.draw(V, faces, tags)


@dataclass
class _SweptParts:
    """The swept parts' closed mesh: ``mesh`` (a PartMesh), ``lookup`` (Anny vertex -> row of the
    sweep, -1), ``n_closed`` vertices with caps, ``part_v`` (n_closed,) slot per vertex,
    ``in_whole`` (n,) row of each part vertex in the whole body's closed mesh, ``part_faces``
    {slot: (k, 3) that part's faces}."""
    mesh: object
    lookup: np.ndarray
    n_closed: int
    part_v: np.ndarray
    in_whole: np.ndarray
    part_faces: dict
    ring: dict

    @classmethod
    def of(cls, sc: Scene) -> "_SweptParts":
        sel = sc.parts.part(list(sc.atomic))
        lookup = np.full(sc.body.m.template_vertices.shape[0], -1)
        lookup[sel.vertices] = np.arange(len(sel.vertices))
        n_closed = len(sel.close(np.zeros((1, len(sel.vertices), 3), np.float32))[0])
        pid = np.asarray(sel.part_id)
        part_faces = {int(j): sel.faces[pid == j] for j in np.unique(pid)}
        return cls(sel, lookup, n_closed, part_of_vertex(sel.faces, sel.part_id, n_closed),
                   np.searchsorted(sc.whole.vertices, sel.vertices), part_faces,
                   {j: _touching(sel.faces, f, n_closed) for j, f in part_faces.items()})

    def stack(self, copies: list[np.ndarray], faces: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
        """k copies' (n_closed, 3) vertices and the (m_i, 3) faces drawn of each -> their
        (k n_closed, 3) vertices and (sum m_i, 3) faces, as one mesh."""
        return np.concatenate(copies), np.concatenate([f + self.n_closed * i for i, f in enumerate(faces)])

    def normals(self, V: np.ndarray, moved: list[np.ndarray]) -> np.ndarray:
        """(k n_closed, 3) vertices of k copies and, per copy, the part slots drawn -> (k n_closed, 3)
        vertex normals, exact (as of the whole copies) at the drawn faces' vertices: each copy's
        normals from the faces that touch its drawn parts only (elsewhere they are not read)."""
        n = self.n_closed
        faces = np.concatenate([self.mesh.faces[np.logical_or.reduce([self.ring[int(j)] for j in m])] + n * i
                                for i, m in enumerate(moved)])
        return vertex_normals(V, faces)


def _touching(faces: np.ndarray, some: np.ndarray, n: int) -> np.ndarray:
    """(m,) bool: which of ``faces`` (m, 3) share a vertex with the faces ``some`` (k, 3), of n
    vertices: what a vertex normal of ``some`` sums over."""
    used = np.zeros(n, bool)
    used[some.ravel()] = True
    return used[faces].any(1)


def _sweep_samples(sc: Scene, sp: _SweptParts, times: dict, key: str, tol: float):
    """(time, (n_closed, 3) closed part meshes) of the growing sculpture's samples in time order,
    densified a chunk of frames at a time, ``tol`` m apart (seconds added to ``times[key]``)."""
    from ..sculpture.sweep import densify, time_chunks
    a, b = sc.frames_span
    for k, (c0, c1) in enumerate(time_chunks(a, b, GROW_CHUNK)):
        t1 = time.perf_counter()
        sw = densify(sc.fit, sc.body, sp.mesh.vertices, c0, c1, tol)
        P = sp.mesh.close(sw.vertices[:, sp.lookup[sp.mesh.vertices]])
        times[key] += time.perf_counter() - t1
        for s in range(1 if k else 0, len(sw.times)):      # a chunk's first sample ended the last one
            yield float(sw.times[s]), P[s]


def _moved_samples(sc: Scene, sp: _SweptParts, times: dict, key: str = "video_densify_s", tol: float | None = None):
    """:func:`_sweep_samples` with, per sample, the (k, 3) faces of the parts to draw and those
    parts' slots. The parts drawn are those that moved at least half of ``video_tol`` (largest vertex move) since their last drawn
    copy, all of them at the first. A part that moves s < tol/2 a sample is drawn every
    ceil(tol/2 / s) samples, so its copies stay under ``video_tol`` apart like the fastest
    part's, and a still part is drawn once (taiji: 39% of the faces, a cartwheel 68%). ``tol``:
    that spacing, m (None: ``video_tol``)."""
    tol = sc.cfg.video_tol if tol is None else tol
    step = tol / 2
    slots = np.array(sorted(sp.part_faces))
    order = np.argsort(sp.part_v, kind="stable")                  # the vertices grouped by part slot
    present, starts = np.unique(sp.part_v[order], return_index=True)
    last = None
    for st, P in _sweep_samples(sc, sp, times, key, tol):
        if last is None:
            moved = slots
        else:
            d = np.zeros(MAX_PARTS)
            d[present] = np.maximum.reduceat(np.linalg.norm(P - last, axis=1)[order], starts)
            moved = slots[d[slots] >= step]
        if len(moved) == 0:
            continue
        if last is None:
            last = P.copy()
        else:
            drawn = np.zeros(MAX_PARTS, bool)
            drawn[moved] = True
            rows = drawn[sp.part_v]
            last[rows] = P[rows]
        yield st, P, np.concatenate([sp.part_faces[int(j)] for j in moved]), moved


def sample_meshes(sc: Scene, times: dict, batch: int = 64):
    """The growing video's swept samples (only the parts that moved, :func:`_moved_samples`) as
    meshes of ``batch`` samples each, with their normals, in time order: yields Mesh (each vertex
    in its part's slot). Densifying seconds go to ``times["video_densify_s"]``."""
    sp = _SweptParts.of(sc)
    times.setdefault("video_densify_s", 0.0)
    todo: list = []
    for item in _moved_samples(sc, sp, times):
        todo.append(item)
        if len(todo) == batch:
            yield _batch_mesh(sp, todo)
            todo = []
    if todo:
        yield _batch_mesh(sp, todo)


def _batch_mesh(sp: "_SweptParts", items: list) -> Mesh:
    """[(time, (n_closed, 3) vertices, (k, 3) faces drawn, slots drawn)] -> one Mesh of them all."""
    V, faces = sp.stack([P for _, P, _, _ in items], [f for _, _, f, _ in items])
    return Mesh(V, faces, np.tile(sp.part_v, len(items)), None, normals=sp.normals(V, [m for *_, m in items]))


def _body_frames(sc: Scene, first: int, last: int):
    """(fit frame, (V, 3) whole-body world vertices) for fit frames ``first``..``last``, a chunk of frames at a time."""
    for c0 in range(first, last + 1, GROW_CHUNK):
        ts = np.arange(c0, min(c0 + GROW_CHUNK, last + 1))
        yield from zip(ts.tolist(), sc.body_vertices(ts))


def projected_box(P: np.ndarray, K: np.ndarray, world_from_camera: np.ndarray, size: tuple[int, int],
                  margin: int = 2, near: float = 0.05) -> tuple[int, int, int, int] | None:
    """[x0, y0, x1, y1) px (x1, y1 exclusive, clipped to ``size`` (W, H)) that world points ``P``
    (n, 3) m project into through OpenCV intrinsics ``K`` and (4, 4) ``world_from_camera``, grown
    by ``margin`` px: what triangles with these vertices can rasterise. The whole frame when a
    point is nearer than ``near`` m (a triangle through the near plane reaches past its corners);
    None when the box is empty (all off the frame)."""
    W, H = size
    cfw = np.linalg.inv(world_from_camera)
    X = P @ cfw[:3, :3].T + cfw[:3, 3]
    if (X[:, 2] < near * 1.01).any():
        return (0, 0, W, H)
    uv = X[:, :2] / X[:, 2:3] * np.diag(K)[:2] + K[:2, 2]
    x0, y0 = np.floor(uv.min(0)).astype(int) - margin
    x1, y1 = np.ceil(uv.max(0)).astype(int) + 1 + margin
    x0, y0, x1, y1 = max(x0, 0), max(y0, 0), min(x1, W), min(y1, H)
    return (int(x0), int(y0), int(x1), int(y1)) if x0 < x1 and y0 < y1 else None


def box_corners(P: np.ndarray) -> np.ndarray:
    """(n, 3) points -> (8, 3) corners of their axis-aligned bounding box. Seen from a camera
    with the whole box in front, the box's image is the hull of its corners' images, so
    :func:`projected_box` of the corners holds every point's (8 points to project, not n)."""
    lo, hi = P.min(0), P.max(0)
    return np.array([[(lo, hi)[i >> k & 1][k] for k in range(3)] for i in range(8)], P.dtype)


class ReadBack:
    """The CPU copy of an accumulating buffer (a :class:`~mosculp.render.gl.Renderer`'s or a
    :class:`~mosculp.render.gl.NearestTags`' ``read``), read again only inside the boxes drawn
    into since the last read: what a draw cannot reach stays as it was, so the copy equals a
    whole read (the growing video read 3 full 720p buffers a frame, 44 of its 179 s on taiji).
    ``read(box)`` -> a Buffers or an (h, w, ...) array of that crop."""

    def __init__(self, read):
        self._read, self.copy, self.dirty = read, None, None

    def touch(self, box: tuple[int, int, int, int] | None) -> None:
        """Marks ``box`` [x0, y0, x1, y1) px as drawn into (None: nothing)."""
        if box is not None:
            d = self.dirty
            self.dirty = box if d is None else (min(d[0], box[0]), min(d[1], box[1]), max(d[2], box[2]),
                                                 max(d[3], box[3]))

    def read(self, box: tuple[int, int, int, int] | None = None):
        """The buffer (``box``: its crop, not a copy), as a whole read would give it now."""
        if self.copy is None:
            self.copy = _writable(self._read(None))
        elif self.dirty is not None:
            _paste(self.copy, self._read(self.dirty), self.dirty)
        self.dirty = None
        return self.copy if box is None else _crop(self.copy, box)


def _writable(b):
    from .gl import Buffers
    if isinstance(b, Buffers):
        return Buffers(*(np.array(x) for x in (b.rgb, b.alpha, b.depth, b.part)))
    return np.array(b)


def _paste(dst, src, box) -> None:
    from .gl import Buffers
    x0, y0, x1, y1 = box
    if isinstance(dst, Buffers):
        for name in ("rgb", "alpha", "depth", "part"):
            getattr(dst, name)[y0:y1, x0:x1] = getattr(src, name)
    else:
        dst[y0:y1, x0:x1] = src


def _crop(b, box):
    from .gl import Buffers
    x0, y0, x1, y1 = box
    if isinstance(b, Buffers):
        return Buffers(*(x[y0:y1, x0:x1] for x in (b.rgb, b.alpha, b.depth, b.part)))
    return b[y0:y1, x0:x1]


class _Growth:
    """The accumulated sculpture of the growing video: its own renderer (the person depths use
    the scene's), the samples not drawn yet, and the frames' colour casts the samples take;
    ``frame`` and ``tag_frame``: their buffers read back only where new samples were drawn."""

    def __init__(self, sc: Scene, times: dict):
        self.sc, self.sp = sc, _SweptParts.of(sc)
        self.samples = _moved_samples(sc, self.sp, times)
        self.nxt = next(self.samples, None)
        self.n_samples = 0
        self.original = sc.uses_original()
        self.frame_cols: dict[int, np.ndarray] = {}
        K, (W, H) = (sc.K, (sc.W, sc.H)) if sc.grow_pano is None else (sc.grow_pano.K, sc.grow_pano.size)
        self.K, self.size = K, (W, H)
        self.acc = Renderer(W, H, ctx=sc.renderer.ctx)
        self.acc.begin(K, sc.wfc, sc.rig, sc.slots, base_colours=sc.base, specular=sc.style.specular,
                       shadows=sc.style.shadows)
        self.acc.draw(sc.floor_quad(), cast_shadows=False)       # a shadow catcher: at the far plane, see gl.py
        self.tags = NearestTags(W, H, sc.renderer.ctx)      # the drawn samples' times and parts
        self.tags.begin(K, sc.wfc)
        self.frame, self.tag_frame = ReadBack(self.acc.read), ReadBack(self.tags.read)

    def add(self, t: int, img: np.ndarray, Vb: np.ndarray, raw: np.ndarray, mask: np.ndarray) -> None:
        """Draws the samples up to ``t - lag`` (fit frames) in one draw; ``img``, body vertices
        ``Vb``, its raw depth and ``mask`` at ``t`` give the original colours."""
        sc, sp = self.sc, self.sp
        a, lag = sc.frames_span[0], sc.cfg.lag
        if self.original:
            K, wfc = sc.video_camera(t)
            cfw = np.linalg.inv(wfc)
            self.frame_cols[t] = vertex_colours_from_image(Vb @ cfw[:3, :3].T + cfw[:3, 3], K, img, raw, mask)
        new_v, new_c, new_t, new_f, new_m = [], [], [], [], []
        while self.nxt is not None and self.nxt[0] <= t - lag:    # the samples that are now in the past
            st, Ps, f, moved = self.nxt
            new_v.append(Ps)
            new_t.append(st)
            new_f.append(f)
            new_m.append(moved)
            if self.original:
                src = self.frame_cols.get(int(np.clip(round(st), a, t)), self.frame_cols[t])
                cols = np.concatenate([src[sp.in_whole], np.full((sp.n_closed - len(sp.mesh.vertices), 3), 0.6)])
                new_c.append((cols ** 2.2).astype(np.float32))
            self.n_samples += 1
            self.nxt = next(self.samples, None)
        if new_v:
            n_new = len(new_v)
            V, faces = sp.stack(new_v, new_f)
            self.acc.draw(Mesh(V, faces, np.tile(sp.part_v, n_new), np.concatenate(new_c) if self.original else None,
                               normals=sp.normals(V, new_m)), prepass=True)
            self.tags.draw(V, faces, np.stack([np.repeat(new_t, sp.n_closed), np.tile(sp.part_v, n_new)], 1))
            box = projected_box(box_corners(V), self.K, sc.wfc, self.size)   # (all the copies' box: a superset)
            self.frame.touch(box)
            self.tag_frame.touch(box)
        for old in [k for k in self.frame_cols if k < t - lag - 2]:
            del self.frame_cols[old]

    def total_samples(self) -> int:
        """Samples drawn plus those the last ``lag`` frames never reached."""
        return self.n_samples + (self.nxt is not None) + sum(1 for _ in self.samples)


class _TravelGrowth:
    """The growing video's sculpture under a camera that travels (issue 25): no one view holds the
    sculpture for every frame, so each frame draws it through its own camera. Redrawing every
    sample so far each frame would cost the square of the clip's samples; instead the display
    mesh (the union's surface) is drawn, its triangles whose samples are all in the past: each
    display vertex takes the time of the nearest sample vertex. Where a later sample covers an
    earlier surface the union has no triangle, so the growing front can show a gap the finished
    sculpture closes. The shadow maps (the lights are the world's) are cast again every
    :data:`TRAVEL_SHADOW_FRAMES` frames: the newest growth casts its shadow up to that late. Same
    interface as :class:`_Growth`, but ``add`` draws nothing: :meth:`view` draws a frame whole."""

    def __init__(self, sc: Scene, times: dict):
        from scipy.spatial import cKDTree
        self.sc = sc
        sp = _SweptParts.of(sc)
        pts, tim = [], []
        self.n_samples = 0
        for st, P, f, _ in _moved_samples(sc, sp, times):
            idx = np.unique(f)[::TRAVEL_TAG_STRIDE]
            pts.append(P[idx])
            tim.append(np.full(len(idx), st, np.float32))
            self.n_samples += 1
        mesh = travel_video_mesh(sc)
        if pts and len(mesh.vertices):
            _, near = cKDTree(np.concatenate(pts)).query(mesh.vertices, workers=2)
            vtime = np.concatenate(tim)[near]
        else:
            vtime = np.full(len(mesh.vertices), np.inf, np.float32)
        ftime = vtime[mesh.faces].max(1) if len(mesh.faces) else np.zeros(0)
        order = np.argsort(ftime, kind="stable")
        self.faces, self.face_time = mesh.faces[order], ftime[order]
        self.mesh, self.data = mesh, mesh.interleaved()
        self.vtags = np.stack([vtime, mesh.part.astype(np.float32)], 1).astype(np.float32)
        W, H = sc.video_size
        self.acc = Renderer(W, H, ctx=sc.renderer.ctx)
        self.tags = NearestTags(W, H, sc.renderer.ctx)
        self.shadow_t = None
        self.original = False            # (the display's own colours: nothing to take from each frame)

    def add(self, t: int, *_) -> None:
        """Nothing to accumulate: each frame is drawn whole by :meth:`view`."""

    def view(self, t: int):
        """(Buffers, (H, W, 2) time tags) of the sculpture grown by fit frame ``t`` (its samples up to
        ``t - lag``) as frame ``t``'s camera sees it."""
        import dataclasses
        sc = self.sc
        K, wfc = sc.video_camera(t)
        faces = self.faces[:int(np.searchsorted(self.face_time, t - sc.cfg.lag, side="right"))]
        cast = self.shadow_t is None or abs(t - self.shadow_t) >= TRAVEL_SHADOW_FRAMES
        self.acc.begin(K, wfc, sc.rig, sc.slots, base_colours=sc.base, specular=sc.style.specular,
                       shadows=sc.style.shadows, keep_shadows=not cast)
        self.acc.draw(sc.floor_quad(), cast_shadows=False)
        self.tags.begin(K, wfc)
        if len(faces):
            self.acc.draw(dataclasses.replace(self.mesh, faces=faces), data=self.data, cast_shadows=cast, prepass=True)
            self.tags.draw(self.mesh.vertices, faces, self.vtags)
        if cast:
            self.shadow_t = t
        return self.acc.read(), self.tags.read()

    def total_samples(self) -> int:
        return self.n_samples


def travel_video_mesh(sc: Scene) -> Mesh:
    """The display sculpture for a travelling camera's growing video (:class:`_TravelGrowth`), which
    draws it whole every frame: the union's surface clustered on cubes of :data:`TRAVEL_VIDEO_PX`
    video pixels at the person's nearest distance
    (:func:`~mosculp.sculpture.display.cluster_surface`), labelled by part as the display is
    (:func:`~mosculp.sculpture.display.labelled_display`); the display itself when the sculpt
    stage's solid is not there or its cubes are no smaller than that. Its normals are averaged as the
    display's are (none for a sculpture made with ``--smooth-rounds 0``). Original-texture colours:
    each vertex takes its nearest display vertex's."""
    from scipy.spatial import cKDTree

    from ..sculpture.display import DISPLAY_CELL, cluster_surface, labelled_display
    from ..sculpture.smoothing import SURFACE_ROUNDS, normal_rounds
    from ..stages.sculpt import Solid
    full = sc.sculpture_mesh()
    f_px = float(np.min(sc.video_K[:, 0, 0])) if sc.pano is not None else float(sc.K[0, 0])
    tol = TRAVEL_VIDEO_PX * max(float(np.min(sc.person_depths())) - 1.0, 0.5) / f_px
    if not sc.wd.solid.exists():
        return full
    sol = Solid.load(sc.wd.solid)
    cells = tol / sol.grid.h
    if cells <= DISPLAY_CELL or len(sol.faces) == 0:
        return full
    rounds = normal_rounds(int(sc.sculpt.get("config", {}).get("smooth_rounds", SURFACE_ROUNDS)))
    v, f, n = cluster_surface(sol.vertices, sol.faces, sol.grid, cells, rounds)
    dv, df, pid, dn = labelled_display(v, f, sol.labels, sol.grid, n)
    cols = None
    if full.colours is not None and len(full.vertices):
        _, near = cKDTree(full.vertices).query(dv, workers=2)
        cols = full.colours[near]
    return Mesh(dv, df, part_of_vertex(df, pid, len(dv)), cols, normals=dn)


class _OwnMoment:
    """The growing video's own moment of the current person: the last ``MOMENT_FRAMES`` frames'
    bodies (every ``MOMENT_STRIDE``-th vertex: the parts' largest moves barely change) and,
    per frame, from which time on each part is still within its tolerance of where it is now."""

    def __init__(self, sc: Scene):
        self.whole_part_v = sc.whole_part_slots()
        self.part_v = self.whole_part_v[::MOMENT_STRIDE]
        self.res = sc.own_resolution()
        self.tol = None
        self.past: list[np.ndarray] = []

    def spans(self, t: int, Vb: np.ndarray) -> np.ndarray:
        """(1, MAX_PARTS, 2) fit frames: the current person's own span per part at frame ``t``,
        body vertices ``Vb`` (n, 3); the span ends at ``t`` (the sculpture trails the person)."""
        v = Vb[::MOMENT_STRIDE]
        if self.tol is None:
            self.tol = own_tolerance(Vb, self.whole_part_v, MAX_PARTS, self.res)     # (the first frame's body)
        self.past = (self.past + [v])[-MOMENT_FRAMES:]
        at = len(self.past) - 1
        sp = own_spans(part_motion(np.stack(self.past), v, self.part_v, MAX_PARTS), at, self.tol)
        sp[:, 1] = at
        return (sp + (t - at))[None]


def growing(sc: Scene, times: dict, progress=None) -> dict:
    """The video: each frame adds the samples up to ``t - lag`` to the accumulated sculpture
    buffers (never redrawing earlier ones) and composites them with the frame and the person,
    who is shown over sculpture of their own moment (:class:`_OwnMoment`) and over sculpture no
    more than its part's tolerance in front of them (a tie, :func:`~mosculp.render.composite.tied`).
    On a Ray cluster of
    :data:`GROW_RANGE_MIN_CPUS` CPUs or more (the scene's ``cluster``), a span of at least twice
    :data:`GROW_RANGE_FRAMES` frames is made as ranges of frames, one Ray task each
    (:func:`grow_range_file`), joined into one file: the same frames. Each range replays the
    draws before it (:data:`REPLAY_SHARE` of a frame's cost), so N ranges take at best
    (1 - q) / (1 - q^N) of the time, q = 1 - REPLAY_SHARE: 0.68 for 2, never under 0.54."""
    from ..cluster import task_mapper
    from ..video import VideoWriter
    a, b = sc.frames_span
    c = sc.cluster
    big = c is not None and (c.address is not None or c.workers >= GROW_RANGE_MIN_CPUS)   # (no Ray start to ask)
    mapper = task_mapper(c) if big and b - a + 1 >= 2 * GROW_RANGE_FRAMES else None
    if mapper is not None:
        try:
            cpus = mapper.cpus()
            if cpus >= GROW_RANGE_MIN_CPUS:
                parts = min(cpus, (b - a + 1) // GROW_RANGE_FRAMES)
                return _growing_on_ray(sc, times, mapper, frame_ranges(a, b, parts), progress)
        finally:
            mapper.close()
    times["video_densify_s"] = 0.0
    ious_raw, ious = [], []
    t0 = time.perf_counter()
    with VideoWriter(sc.wd.output("video"), sc.fit.fps) as vw:
        n_samples = grow_range(sc, times, a, b, vw.write, ious_raw, ious, progress)
    times["video_s"] = time.perf_counter() - t0
    return {"frames": b - a + 1, "samples": int(n_samples), "person_iou_raw": float(np.mean(ious_raw)),
            "person_iou_refined": float(np.mean(ious))}


def frame_ranges(first: int, last: int, parts: int, replay: float = REPLAY_SHARE) -> list[tuple[int, int]]:
    """Fit frames ``first``..``last`` cut into ``parts`` consecutive ranges [(first, e1), (e1 + 1,
    e2), ..., (., last)] (inclusive) of even cost, a range costing its frames plus ``replay`` of
    each frame before it (:func:`_replay`): each starts at s_k = C (1 - q^k) / (1 - q), q = 1 -
    replay, so the later ranges are shorter."""
    n, q = last - first + 1, 1.0 - replay
    parts = max(1, min(parts, n))
    k = np.arange(parts + 1)
    s = k / parts if q >= 1 else (1 - q ** k) / (1 - q ** parts)
    cuts = np.unique(np.round(first + n * s).astype(int))
    return [(int(c0), int(c1) - 1) for c0, c1 in zip(cuts[:-1], cuts[1:])]


def grow_range(sc: Scene, times: dict, first: int, last: int, write, ious_raw: list, ious: list,
               progress=None) -> int | None:
    """The growing video's fit frames ``first``..``last`` (inclusive, within the span): each
    composited frame (H, W, 3) uint8 handed to ``write``, the person's mask agreement (raw and
    refined depth) appended to ``ious_raw`` and ``ious``. The frames before ``first`` are
    replayed without compositing (:func:`_replay`), so every frame equals the whole span's
    run's. Returns the sculpture's samples over the whole span when ``last`` ends it, else None
    (counting them would sweep the rest of the span)."""
    times.setdefault("video_densify_s", 0.0)
    a = sc.frames_span[0]
    grow = _TravelGrowth(sc, times) if sc.travelling else _Growth(sc, times)
    moment = _OwnMoment(sc)
    if first > a:
        _replay(sc, grow, moment, first)
    bodies = _body_frames(sc, first, last)
    for t, img in sc.video_frames(range(first, last + 1)):
        tb, Vb = next(bodies)
        while tb < t:               # (frames are consecutive; this only guards the pairing)
            tb, Vb = next(bodies)
        m = sc.video_mask(t)
        raw, pd = sc.person_depth(Vb, m, t=None if sc.pano is None else t)
        ious_raw.append(iou(np.isfinite(raw), m))
        ious.append(iou(np.isfinite(pd), m))
        grow.add(t, img, Vb, raw, m)
        buf, tags = _grown_view(sc, grow, t)
        own = own_moment(np.where(np.isfinite(pd), 0, -1), tags, moment.spans(t, Vb))
        split = sc.split(buf)
        own |= tied(pd, split[0], tags, moment.tol)
        write(_growing_frame(sc, img, buf, pd, own, split))
        if progress:
            progress(t - first + 1)
    n_samples = grow.total_samples() if last == sc.frames_span[1] else None
    grow.tags.release()
    return n_samples


def _replay(sc: Scene, grow: _Growth, moment: _OwnMoment, first: int) -> None:
    """The growing video's state at fit frame ``first`` without its earlier frames: the samples
    drawn frame by frame as the whole run draws them (the same draws: a draw's shading sees the
    shadows drawn before it), and the person's own-moment history (the span's first body, then
    the last :data:`MOMENT_FRAMES` frames). Video frames are decoded only for the "original"
    material, whose samples take their frames' colours."""
    a = sc.frames_span[0]
    frames = sc.video_frames(range(a, first)) if grow.original else ((t, None) for t in range(a, first))
    for (t, img), (_, Vb) in zip(frames, _body_frames(sc, a, first - 1)):
        if grow.original:
            m = sc.video_mask(t)
            raw, _ = sc.person_depth(Vb, m, t=None if sc.pano is None else t)
            grow.add(t, img, Vb, raw, m)
        else:
            grow.add(t, None, None, None, None)
        if t == a or t >= first - MOMENT_FRAMES:
            moment.spans(t, Vb)


def grow_range_file(workdir, config, first: int, last: int, path) -> dict:
    """A Ray task of :func:`growing`: fit frames ``first``..``last`` of ``workdir``'s growing
    video (``config``: the :class:`~mosculp.config.RenderConfig`) written to ``path`` ->
    {"samples" (None but for the span's last range), "ious_raw", "ious", "times"}."""
    from ..video import VideoWriter
    sc = Scene(workdir, config)
    times: dict = {}
    ious_raw: list = []
    ious: list = []
    try:
        with VideoWriter(path, sc.fit.fps) as vw:
            n = grow_range(sc, times, first, last, vw.write, ious_raw, ious)
    finally:
        sc.renderer.release()
    return {"samples": n, "ious_raw": ious_raw, "ious": ious, "times": times}


def _growing_on_ray(sc: Scene, times: dict, mapper, ranges: list, progress=None) -> dict:
    """:func:`growing`'s ranges as Ray tasks, their files joined in order into ``growing.mp4``."""
    from ..video import join_videos
    a, b = sc.frames_span
    t0 = time.perf_counter()
    parts = [sc.wd.video_part(k) for k in range(len(ranges))]
    try:
        res = mapper(grow_range_file, [(str(sc.wd.root), sc.cfg, c0, c1, str(p))
                                       for (c0, c1), p in zip(ranges, parts)])
        join_videos(parts, sc.wd.output("video"))
    finally:
        for p in parts:
            p.unlink(missing_ok=True)
    if progress:
        progress(b - a + 1)
    times["video_densify_s"] = float(sum(r["times"].get("video_densify_s", 0.0) for r in res))
    times["video_s"] = time.perf_counter() - t0
    ious_raw = [x for r in res for x in r["ious_raw"]]
    ious = [x for r in res for x in r["ious"]]
    return {"frames": b - a + 1, "samples": int(res[-1]["samples"]), "person_iou_raw": float(np.mean(ious_raw)),
            "person_iou_refined": float(np.mean(ious)), "ranges": len(ranges)}


def _grown_view(sc: Scene, grow: _Growth, t: int):
    """The grown sculpture as fit frame ``t``'s camera sees it: (Buffers, (H, W, 2) time tags) at
    the video's size; under a turning camera, the panorama's crop under the frame, warped."""
    from .panorama import box_of, depth_factor, warp_buffers
    if isinstance(grow, _TravelGrowth):
        return grow.view(t)
    if sc.grow_pano is None:
        return grow.frame.read(), grow.tag_frame.read()
    H = sc.grow_pano.from_frame[t]
    box = box_of(H, sc.video_size, sc.grow_pano.size)
    K, _ = sc.video_camera(t)
    factor = depth_factor(K, sc.fit.camera_rotation[t], sc.video_size)
    return warp_buffers(grow.frame.read(box), grow.tag_frame.read(box), box, H, sc.video_size, factor)


def _growing_frame(sc: Scene, img: np.ndarray, buf, person_d: np.ndarray, own: np.ndarray,
                   split: tuple | None = None) -> np.ndarray:
    """One frame of the growing video: video frame ``img`` (H, W, 3) uint8, the accumulated
    sculpture's buffers (and ``split``: their :meth:`~mosculp.render.scene.Scene.split`, when
    already made), the person's depth (H, W) m and where the sculpture is of their own
    moment (H, W) bool -> (H, W, 3) uint8. Composited only inside the box of the sculpture and
    its shadow grown by a pixel (the MRF's fixed rim) and the width of the teeth and gaps
    (:func:`~mosculp.render.composite.teeth_px`, :func:`~mosculp.render.composite.gap_px`);
    elsewhere the frame is the video's."""
    s_depth, shadow = sc.split(buf) if split is None else split
    drawn = np.isfinite(s_depth) | (shadow > 0)
    if not drawn.any():
        return img
    teeth, gaps = teeth_px(*img.shape[1::-1]), gap_px(*img.shape[1::-1])
    # the MRF's rim, and the reach of the closing and opening of the teeth and the gaps beyond it
    y0, y1, x0, x1 = mask_box(drawn, 1 + max(teeth, gaps))
    win = np.s_[y0:y1, x0:x1]
    front = time_aware_front(s_depth[win], person_d[win], own[win], beta=sc.cfg.mrf_beta, teeth=teeth, gaps=gaps)
    sh = shadow[win]
    out = img[win].astype(np.float32) / 255
    no_person = ~np.isfinite(person_d[win])
    out = np.where((sh > 0)[..., None] & no_person[..., None], out * (1 - sh[..., None]), out)
    out = over(out, buf.rgb[win], front * buf.alpha[win] * (1 - sc.style.transparency))
    frame = img.copy()
    frame[win] = (np.clip(out, 0, 1) * 255).astype(np.uint8)
    return frame


def write_png(path, img: np.ndarray) -> None:
    """(H, W, 3) RGB float 0-1 -> an 8-bit PNG at ``path`` (its folder made if missing)."""
    import cv2
    path.parent.mkdir(exist_ok=True)
    cv2.imwrite(str(path), cv2.cvtColor((np.clip(img, 0, 1) * 255).astype(np.uint8), cv2.COLOR_RGB2BGR))


OUTPUT_FUNCTIONS = {"still": still, "video": growing}
