"""What the renderer needs from a work folder, loaded once: :class:`Scene`.

A Scene holds the fitted body and camera (scaled to the output size), the person masks, the
video, the display sculpture and its :class:`~mosculp.config.Style`, the material slots and the
light rig, and one OpenGL :class:`~mosculp.render.gl.Renderer`. The outputs
(:mod:`mosculp.render.outputs`) and the rendering window (:mod:`mosculp.render.preview`) draw
from it.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ..config import RenderConfig, Style
from ..errors import MosculpError
from ..workdir import as_workdir
from .composite import refine_depth, vertex_colours_from_image
from .gl import ID_FLOOR, ID_WALL, MAX_PARTS, LightRig, Mesh, Renderer
from .materials import CATCHER, MATERIALS, SCENE_FLOOR, SCENE_WALL, Material

#: the panorama's longer side at most this many times ``RenderConfig.size`` (a still of a long pan)
PANORAMA_SIDE = 2.5
#: the growing video's panorama (drawn into, then warped into each frame): finer, so frames stay sharp
GROW_PANORAMA_SIDE = 4.0


def material_slots(material_of: dict[str, str], backdrop: bool = False) -> tuple[list[Material], list]:
    """The shader's MAX_PARTS material slots and base colours for ``{atomic part: material}``.

    Slot i is ``ATOMIC_NAMES[i]``'s material (base colour: the part's colour for "plain", else
    None: the material's own); the slots after the parts are plain. ``ID_FLOOR`` is the video's
    shadow catcher, or with ``backdrop`` the synthetic scene's floor and ``ID_WALL`` its wall."""
    from ..sculpture.parts import ATOMIC_NAMES, COLOURS
    slots = [MATERIALS[material_of[a]] for a in ATOMIC_NAMES]
    base: list = [COLOURS[a] if material_of[a] == "plain" else None for a in ATOMIC_NAMES]
    slots += [MATERIALS["plain"]] * (MAX_PARTS - len(slots))
    base += [None] * (MAX_PARTS - len(base))
    if backdrop:
        slots[ID_FLOOR], slots[ID_WALL] = SCENE_FLOOR, SCENE_WALL
    else:
        slots[ID_FLOOR] = CATCHER
    return slots, base


def part_of_vertex(faces: np.ndarray, face_part: np.ndarray, n: int) -> np.ndarray:
    """(m, 3) faces and (m,) part per face -> (n,) part per vertex (a vertex takes its last face's)."""
    part_v = np.zeros(n, np.int64)
    for k in range(3):
        part_v[faces[:, k]] = face_part
    return part_v


class Scene:
    """Everything the outputs share, loaded once: fit, body, masks, camera at output size.

    ``workdir``: a work folder (path or :class:`~mosculp.workdir.WorkDir`) where fit and sculpt
    have run; ``config``: the render stage's settings; ``body``: a loaded
    :class:`~mosculp.body.model.Body` to reuse (else the process's CPU one, `shared_body`: a run
    builds it once for the fit, the sculpt and the render); ``cluster``: a
    :class:`~mosculp.config.ClusterConfig` when the outputs may hand pieces to Ray (the growing
    video's ranges of frames), else None."""

    def __init__(self, workdir, config: RenderConfig, body=None, cluster=None):
        from ..body.model import shared_body
        from ..keypoints.detections import Detections
        from ..sculpture.parts import PartSet

        self.wd = wd = as_workdir(workdir)
        self.cfg = config
        self.cluster = cluster
        for stage, p in (("fit", wd.body), ("track", wd.detections), ("sculpt", wd.display)):
            if not p.exists():
                raise MosculpError(f"{p} not found: run `mosculp {stage}` first")
        self.fit = wd.load_body()
        self.det = Detections.load(wd.detections)
        self.track = wd.load_json(wd.track_json) if wd.track_json.exists() else {}
        self.sculpt = wd.load_json(wd.sculpture_json)
        with np.load(wd.display) as d:
            self.dv, self.df, self.dpid = d["vertices"], d["faces"].astype(np.int64), d["part_id"].astype(np.int64)
            self.dn = d["normals"] if "normals" in d.files else None
        self.body = body or shared_body("cpu")
        self.parts = PartSet.from_body(self.body)
        self.whole = self.parts.part("all")
        self.atomic = tuple(self.sculpt["parts"])
        self.frames_span = (int(round(self.sculpt["frames"][0])), int(round(self.sculpt["frames"][1])))
        self.style = Style.of(config, self.atomic, self.frames_span)
        self.slots, self.base = material_slots(self.style.material_of)
        self._camera()
        self.renderer = Renderer(self.W, self.H, config.device)
        self._colours = None
        self._hull = None
        self._scores = None

    def _camera(self) -> None:
        """The fit's camera at output size (W, H even px, the longer ``cfg.size``; K scaled), and
        the light rig around the sculpture. Under a turning camera (issue 25) the still's camera
        (``W``, ``H``, ``K``) is the panorama's (:mod:`~mosculp.render.panorama`), and each video
        frame has its own (:meth:`video_camera`, at ``video_size``)."""
        from .panorama import frame_intrinsics, panorama
        cam = self.fit.camera
        s = self.cfg.size / max(cam.width, cam.height)        # small inputs are upscaled (issue 21)
        self.W, self.H = int(round(cam.width * s)) // 2 * 2, int(round(cam.height * s)) // 2 * 2
        self.K = cam.K.copy()
        self.K[0] *= self.W / cam.width
        self.K[1] *= self.H / cam.height
        self.video_size = (self.W, self.H)
        self.reference_K = self.K
        self.wfc = self.fit.world_from_camera
        self.cfw = np.linalg.inv(self.wfc)
        self.pano = self.grow_pano = None
        if self.fit.moving_camera:
            self.video_K = frame_intrinsics(self.K, self.fit.camera_focal, self.W / cam.width, self.H / cam.height)
            travel = {} if not self.travelling else {"centre": self.fit.camera_centre, "depth": self.person_depths(),
                                                     "hold": self.fit.keypoints3d,
                                                     "plate_rotation": self.background_rotation()}
            self.pano = panorama(self.K, self.video_K, self.fit.camera_rotation, self.video_size,
                                 int(PANORAMA_SIDE * self.cfg.size), **travel)
            if not self.travelling:            # (a travelling camera's video draws through each frame's camera)
                self.grow_pano = panorama(self.K, self.video_K, self.fit.camera_rotation, self.video_size,
                                          int(GROW_PANORAMA_SIDE * self.cfg.size))
            self.K = self.pano.K.copy()
            self.W, self.H = self.pano.size
        lo, hi = self.dv.min(0), self.dv.max(0)
        self.centre, self.radius = (lo + hi) / 2, float(np.linalg.norm(hi - lo) / 2)
        self.rig = LightRig.around(self.centre, self.radius, self.wfc, self.style.lights)

    @property
    def travelling(self) -> bool:
        """True when the camera travels (the fit has each frame's camera centre, issue 25)."""
        return self.fit.camera_centre is not None

    def background_rotation(self) -> np.ndarray:
        """(T, 3, 3) per fit frame the track stage's rotation-only camera estimate (``camera.npz``): the
        background's own registration, which the plate takes even when the fit kept no turn of a
        travelling camera (:mod:`~mosculp.camera.turns`); the fit's rotations when it is not there."""
        R = self.fit.camera_rotation
        if self.wd.camera.exists():
            est = self.wd.load_camera().rotation
            a = self.fit.start - int(self.track.get("start", self.fit.start))
            if 0 <= a and a + self.fit.num_frames <= len(est):
                R = est[a:a + self.fit.num_frames]
        return np.asarray(R, np.float64)

    def person_depths(self) -> np.ndarray:
        """(T,) m: the pelvis's depth along the reference camera's axis per fit frame (held over gaps)."""
        from ..body.floor import KP
        z = (self.fit.keypoints3d[:, KP["left_hip"], 2] + self.fit.keypoints3d[:, KP["right_hip"], 2]) / 2
        z = np.asarray(z, np.float64)
        ok = np.isfinite(z)
        return np.interp(np.arange(len(z)), np.flatnonzero(ok), z[ok]) if ok.any() else np.full(len(z), 5.0)

    def video_camera(self, t: int) -> tuple[np.ndarray, np.ndarray]:
        """Fit frame ``t``'s camera at ``video_size``: (K (3, 3), world_from_camera (4, 4))."""
        if self.pano is None:
            return self.K, self.wfc
        return self.video_K[t], self.wfc @ self.fit.reference_from_frame(t)

    def video_renderer(self) -> Renderer:
        """A renderer at ``video_size`` (the Scene's own when the still has the video's size)."""
        if self.pano is None:
            return self.renderer
        if getattr(self, "_video_renderer", None) is None:
            self._video_renderer = Renderer(*self.video_size, ctx=self.renderer.ctx)
        return self._video_renderer

    # ---- inputs per frame
    def video_path(self) -> str:
        """The input video recorded by the track stage (absolute, or relative to the work folder)."""
        p = self.track.get("video")
        for cand in (p, self.wd.root / str(p)) if p else ():
            if cand and Path(cand).exists():
                return str(cand)
        raise MosculpError(f"the input video {p!r} recorded in {self.wd.track_json} is not found")

    def video_frames(self, ts):
        """RGB uint8 frames (H, W, 3) at ``video_size`` for fit frames ``ts`` (sorted): yields (t, frame).
        Upscaled with Lanczos, downscaled by area."""
        import cv2

        from ..video import iter_frames
        ts = list(ts)
        want = set(ts)
        base = self.fit.start
        W, H = self.video_size
        for i, img in enumerate(iter_frames(self.video_path(), base + ts[0], base + ts[-1] + 1)):
            t = ts[0] + i
            if t in want:
                if img.shape[1] != W or img.shape[0] != H:
                    up = W > img.shape[1]
                    img = cv2.resize(img, (W, H), interpolation=cv2.INTER_LANCZOS4 if up else cv2.INTER_AREA)
                yield t, img

    def _to_still(self, t: int, plate: bool) -> np.ndarray:
        """(3, 3) fit frame ``t``'s video px -> the still's px under a moving camera (``plate``: the
        background's map, :meth:`~mosculp.render.panorama.Panorama.plate_homographies`)."""
        return (self.pano.plate_homographies() if plate else self.pano.from_frame)[t]

    def frames(self, ts, plate: bool = False):
        """The frames as the still's camera sees them (:meth:`video_frames`, warped into the
        panorama under a turning camera; black outside the frame's footprint): yields (t, frame).
        ``plate``: as the background plate takes them (they differ when the camera travels)."""
        from .panorama import warp_into
        for t, img in self.video_frames(ts):
            yield t, img if self.pano is None else warp_into(img, self._to_still(t, plate), (self.W, self.H))

    def video_mask(self, t: int) -> np.ndarray:
        """(H, W) bool person mask at fit frame ``t`` at ``video_size`` (empty outside the
        detections): the soft segmentation warped to that size, then thresholded (smooth edges
        when upscaled)."""
        i = t + self.fit.start - self.det.start
        if 0 <= i < self.det.num_frames:
            return self.det.person_mask(i, size=self.video_size)
        return np.zeros(self.video_size[::-1], bool)

    def mask(self, t: int, plate: bool = False) -> np.ndarray:
        """(H, W) bool person mask at fit frame ``t`` in the still's camera (:meth:`video_mask`,
        warped into the panorama under a turning camera; ``plate`` as :meth:`frames`)."""
        from .panorama import warp_into
        m = self.video_mask(t)
        if self.pano is None:
            return m
        return warp_into(m.astype(np.float32), self._to_still(t, plate), (self.W, self.H)) > 0.5

    def footprint(self, t: int, plate: bool = False) -> np.ndarray | None:
        """(H, W) bool: the still's pixels fit frame ``t`` sees (None: all, a static camera)."""
        from .panorama import footprint
        if self.pano is None:
            return None
        return footprint(self._to_still(t, plate), self.video_size, (self.W, self.H))

    def own_resolution(self) -> float:
        """m: the finest motion the time-aware rule can tell apart: a voxel of the display mesh, or
        the growing sweep's step between samples (``video_tol``), whichever is coarser."""
        return max(float(self.sculpt.get("detail_m", 0.005)), float(self.cfg.video_tol))

    def whole_part_slots(self) -> np.ndarray:
        """(n,) part slot of each vertex of the whole closed body (:meth:`body_vertices`)."""
        n = len(self.whole.vertices) + len(self.whole.loops)
        return part_of_vertex(self.whole.faces, self.whole.part_id, n)

    def keyframe_times(self, k: int) -> np.ndarray:
        """(<= k,) int fit frames of ``k`` keyframe people over the span: spread evenly, each
        moved to where the person shows most (:mod:`~mosculp.render.keyframes`) unless the
        config's ``keyframe_place`` is even. The still, the scene and the preview all use it."""
        from .keyframes import choose, frame_scores
        from .plate import keyframe_times
        if self.cfg.keyframe_place == "even" or k == 0:
            return keyframe_times(self.frames_span, k)
        if self._scores is None:
            self._scores = frame_scores(self)
        return choose(self.frames_span, k, *self._scores)

    def body_vertices(self, ts) -> np.ndarray:
        """(len(ts), n, 3) world vertices of the whole (closed) body at fit frames ``ts``."""
        from ..sculpture.sweep import interpolate, world_vertices
        ts = np.asarray(ts, float)
        V = world_vertices(self.fit, self.body, *interpolate(self.fit, self.body, ts), self.whole.vertices)
        return self.whole.close(V)

    def to_camera(self, P: np.ndarray) -> np.ndarray:
        """(n, 3) world points -> (n, 3) camera frame (OpenCV axes), m."""
        return P @ self.cfw[:3, :3].T + self.cfw[:3, 3]

    def body_depth(self, V: np.ndarray) -> np.ndarray:
        """(n, 3) world body vertices -> (H, W) rendered depth (inf off the body)."""
        return self.renderer.depth_map(self.K, self.wfc, V, self.whole.faces)

    def person_depth(self, V: np.ndarray, mask: np.ndarray, t: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(n, 3) world body vertices, (H, W) mask -> (raw body depth, depth refined to the mask), (H, W) m;
        seen by the still's camera, or by fit frame ``t``'s (:meth:`video_camera`) when given."""
        if t is None:
            raw = self.body_depth(V)
        else:
            raw = self.video_renderer().depth_map(*self.video_camera(t), V, self.whole.faces)
        ys = np.nonzero(np.isfinite(raw).any(1))[0]
        height = (ys.max() - ys.min()) if len(ys) else raw.shape[0]
        return raw, refine_depth(raw, mask, self.cfg.fill_fraction * height)

    # ---- geometry
    def floor_quad(self) -> Mesh:
        """The video's floor (z = 0) under the sculpture, 8 radii wide: the shadow catcher (ID_FLOOR)."""
        c, r = self.centre, max(self.radius, 0.5) * 4
        v = np.array([[c[0] - r, c[1] - r, 0], [c[0] + r, c[1] - r, 0], [c[0] + r, c[1] + r, 0],
                      [c[0] - r, c[1] + r, 0]], np.float32)
        return Mesh(v, np.array([[0, 1, 2], [0, 2, 3]]), np.full(4, ID_FLOOR), normals=np.tile([0, 0, 1.0], (4, 1)))

    def backdrop_quads(self, world_from_camera: np.ndarray | None = None) -> tuple[Mesh, Mesh]:
        """The synthetic scene's floor (z = 0) and wall for a camera (4, 4) world_from_camera
        (None: the video's): the wall stands behind the sculpture, square to the camera's view
        (so a camera without roll sees the floor's far edge level), and both reach past what
        that camera sees; part ids ID_FLOOR and ID_WALL."""
        c, r = self.centre, max(self.radius, 0.5)
        wfc = self.wfc if world_from_camera is None else np.asarray(world_from_camera, float)
        eye = wfc[:3, 3]
        toward = -wfc[:3, 2].copy()
        toward[2] = 0
        toward /= max(np.linalg.norm(toward), 1e-9)
        side = np.cross([0, 0, 1.0], toward)
        back = c - toward * (r * 1.3)
        back[2] = 0.0
        big = max(r * 6, 2.0 * float(np.linalg.norm(eye - back)))
        up = np.array([0, 0, 1.0])
        quad = np.array([[0, 1, 2], [0, 2, 3]])
        floor = Mesh(np.array([back - side * big, back + side * big, back + side * big + toward * 2 * big,
                               back - side * big + toward * 2 * big], np.float32),
                     quad, np.full(4, ID_FLOOR), normals=np.tile(up, (4, 1)))
        wall = Mesh(np.array([back - side * big, back + side * big, back + side * big + up * big,
                              back - side * big + up * big], np.float32),
                    quad, np.full(4, ID_WALL), normals=np.tile(toward, (4, 1)))
        return floor, wall

    def sculpture_hull(self) -> np.ndarray:
        """(m, 3) world m: the display sculpture's convex-hull vertices (what framing projects)."""
        if self._hull is None:
            from .framing import hull_points
            self._hull = hull_points(self.dv)
        return self._hull

    def display_mesh(self, colours: np.ndarray | None = None) -> Mesh:
        """The display sculpture, each vertex in its part's slot; ``colours`` (n, 3) linear or None."""
        return Mesh(self.dv, self.df, part_of_vertex(self.df, self.dpid, len(self.dv)), colours,
                    normals=self.dn)

    def uses_original(self) -> bool:
        """Whether one of the sculpture's parts takes the "original" (video-coloured) material."""
        mats = self.style.material_of
        return any(mats[a] == "original" for a in self.atomic)

    def display_colours(self) -> np.ndarray:
        """(n, 3) float32 linear original-texture colours of the display vertices: each takes the
        colour of the nearest body vertex over (up to 100 of) the span's frames, cast from those
        frames. Cast on first use, then kept."""
        if self._colours is None:
            self._colours = _cast_display_colours(self)
        return self._colours

    def sculpture_mesh(self) -> Mesh:
        """The display sculpture, with original-texture colours when a part uses them (cast once
        per Scene and shared by the still, the scene and the turntable)."""
        return self.display_mesh(self.display_colours() if self.uses_original() else None)

    def sculpture_buffers(self, meshes: list[Mesh]):
        """``meshes`` and the floor catcher rendered from the video's camera -> :class:`~mosculp.render.gl.Buffers`."""
        kw = dict(base_colours=self.base, specular=self.style.specular, shadows=self.style.shadows)
        return self.renderer.render(meshes + [self.floor_quad()], self.K, self.wfc, self.rig, self.slots, **kw)

    def split(self, b):
        """Buffers -> (sculpture depth (H, W) m (inf elsewhere), floor-shadow opacity (H, W) 0-1)."""
        is_s = (b.part >= 0) & (b.part < ID_FLOOR)
        return np.where(is_s, b.depth, np.inf), np.where(b.part == ID_FLOOR, b.alpha, 0.0)


def _cast_display_colours(sc: Scene) -> np.ndarray:
    """:meth:`Scene.display_colours`' cast: (n, 3) float32 linear colours of the display vertices."""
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
