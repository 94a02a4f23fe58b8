"""Fast restyling of the still composite, for the rendering window of the web app.

``Preview(workdir)`` loads a rendered work folder once and caches everything a style change
does not alter; ``Preview.image(style)`` then answers a style in a fraction of a second at
1280x720 on two CPU cores (Mesa llvmpipe), against ~3 s for a full ``outputs.still``.

What is cached (at construction, from the fitted camera at output size):

- per atomic part of the display sculpture, its first ``layers`` surfaces along each camera ray
  (depth peeling), each kept sparse over the part's pixels: world position, camera depth, normal,
  triangle index, and the visibility of each of the three lights (the forward shader's 5x5 PCF
  lookup in the shadow maps of the whole sculpture);
- per display vertex, a bit per time bin (``time_bins`` equal bins of the sculpture's frames):
  the part's body surface passes within ``time_tol`` m of the vertex at a frame of that bin;
- per part and light, where that part shadows the floor (the video's shadow catcher) and the
  synthetic floor and wall (sparse visibilities);
- the clean plate, and for every keyframe count in ``keyframe_counts`` the keyframe people
  (video pixels and depth refined to the mask, cropped to the person);
- the synthetic backdrop's G-buffer (floor and wall of ``views.scene``).

Building that takes seconds to a minute (G-buffer readbacks, the time bits); :meth:`Preview.save`
writes it, with :meth:`Preview.state_key` (the files and settings it was made from), to
``render/preview.npz``, and a ``Preview`` whose key matches reads it instead (the same images to
the byte). The web app's job process saves it after the render (:func:`prepare`), so that a
job's first style change costs what the others do (issue 23).

What each style recomputes (numpy, plus one full-screen GL pass):

- the visible sculpture: per pixel the nearest cached surface of a shown part whose time bits
  meet the span; the front/behind decision against the keyframe people (``time_aware_front``, as the
  still; cached per parts, span and keyframes); deferred shading of materials, lights and
  specularity with the forward shader's own code (gl.py ``GBufferRenderer.shade``); the floor
  shadow as the product of the shown parts' visibilities; the composite, as ``outputs.still``.

Approximations (exact for the default style up to the shadow products, see below):

- self-shadows on the sculpture always come from the whole sculpture (hidden parts and samples
  outside the span still cast them); floor/backdrop shadows follow the shown parts exactly up to
  the product of per-part PCF visibilities (equal to the joint one except where two parts'
  shadow edges overlap) but ignore the span;
- span: a surface is kept when one of its triangle's vertices carries a time bin meeting the
  span; where the kept layers run out (surfaces of the span's sweep that are inside the whole
  sculpture) the pixel shows what is behind, so cut ends look hollow; resolution one time bin;
- keyframe people are the still's frames (``linspace`` over the whole sculpture), those
  outside the span dropped;
- ``background="scene"``: floor and wall lit and shadowed like ``views.scene`` but without the
  floor's reflection, with the keyframe people as the video's cut-outs (not lit 3D bodies);
- the "original" material costs, on first use, the colour cast of :meth:`Scene.display_colours` (seconds).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..config import RenderConfig, Style
from ..errors import MosculpError
from ..sculpture.mesh import vertex_normals
from .composite import gap_px, mask_box, over, refine_depth, teeth_px, time_aware_front
from .gl import ID_FLOOR, ID_WALL, MAX_PARTS, GBufferRenderer, LightRig
from .materials import LIGHTS
from .plate import cached_frames, cached_plate, plate_from_frames, plate_key, plate_times
from .scene import Scene, material_slots


@dataclass
class _Layer:
    """One peeled surface of one part, sparse over the pixels it covers (n of them): ``idx`` (n,)
    flat pixel index, ``depth`` (n,) m, ``pos`` (n, 3) world m, ``normal`` (n, 3), ``vis`` (n, 3)
    uint8 light visibility x 25 (left, right, top), ``face`` (n,) display triangle index."""
    part: int
    idx: np.ndarray
    depth: np.ndarray
    pos: np.ndarray
    normal: np.ndarray
    vis: np.ndarray
    face: np.ndarray
    colour: np.ndarray | None = None
    bits: np.ndarray | None = None


@dataclass
class _Receiver:
    """A surface that takes the sculpture's shadows (the floor catcher, the synthetic backdrop):
    ``depth`` (H, W) m (inf: absent), and per atomic part ``shade[p] = (idx (n,) flat pixels,
    vis (n, 3) uint8 x 25)`` where that part darkens it for some light; plus, for the backdrop,
    ``pos`` (H, W, 3), ``normal`` (H, W, 3), ``slot`` (H, W) material slot."""
    depth: np.ndarray
    shade: dict
    pos: np.ndarray | None = None
    normal: np.ndarray | None = None
    slot: np.ndarray | None = None


def _sparse(gb, mask: np.ndarray) -> tuple:
    idx = np.flatnonzero(mask)
    return (idx.astype(np.int32), gb.depth.ravel()[idx], gb.pos.reshape(-1, 3)[idx],
            gb.normal.reshape(-1, 3)[idx].astype(np.float16), np.rint(gb.vis.reshape(-1, 3)[idx] * 25).astype(np.uint8),
            gb.face.ravel()[idx])


_NEIGHBOURS = np.stack(np.meshgrid([-1, 0, 1], [-1, 0, 1], [-1, 0, 1]), -1).reshape(-1, 1, 3)


def _cell_key(P: np.ndarray, cell: float | None = None) -> np.ndarray:
    """(n, 3) points m (or integer cells when ``cell`` is None) -> (n,) int64 key of their cube."""
    c = np.floor(P / cell).astype(np.int64) if cell is not None else P
    return (c[:, 0] * 2_000_003 + c[:, 1]) * 2_000_003 + c[:, 2]


# the layout of Preview.save's file (a new one is rebuilt, not read, when this changes)
STATE_VERSION = 1
_LAYER_FIELDS = ("idx", "depth", "pos", "normal", "vis", "face", "bits")


def _pack_layers(layers: list[_Layer]) -> dict:
    """Peeled layers -> flat arrays: ``layer_part``, ``layer_len`` (n_layers,) and each field concatenated."""
    out = {"layer_part": np.array([L.part for L in layers], np.int64),
           "layer_len": np.array([len(L.idx) for L in layers], np.int64)}
    for k in _LAYER_FIELDS:
        out[f"layer_{k}"] = np.concatenate([getattr(L, k) for L in layers]) if layers else np.zeros(0)
    return out


def _unpack_layers(a: dict) -> list[_Layer]:
    cut = np.cumsum(a["layer_len"])[:-1]
    cols = {k: np.split(a[f"layer_{k}"], cut) for k in _LAYER_FIELDS}
    return [_Layer(int(p), **{k: cols[k][i] for k in _LAYER_FIELDS}) for i, p in enumerate(a["layer_part"])]


def _pack_receiver(name: str, rc: _Receiver, dense=("depth", "pos", "normal", "slot")) -> dict:
    """A receiver -> flat arrays prefixed ``name``: its ``dense`` images and its per-part shades concatenated."""
    parts = sorted(rc.shade)
    out = {f"{name}_{k}": getattr(rc, k) for k in dense if getattr(rc, k) is not None}
    out[f"{name}_parts"] = np.array(parts, np.int64)
    out[f"{name}_len"] = np.array([len(rc.shade[p][0]) for p in parts], np.int64)
    out[f"{name}_idx"] = np.concatenate([rc.shade[p][0] for p in parts]) if parts else np.zeros(0, np.int32)
    out[f"{name}_vis"] = np.concatenate([rc.shade[p][1] for p in parts]) if parts else np.zeros((0, 3), np.uint8)
    return out


def _unpack_receiver(name: str, a: dict) -> _Receiver:
    cut = np.cumsum(a[f"{name}_len"])[:-1]
    idx, vis = np.split(a[f"{name}_idx"], cut), np.split(a[f"{name}_vis"], cut)
    shade = {int(p): (idx[i], vis[i]) for i, p in enumerate(a[f"{name}_parts"])}
    return _Receiver(a[f"{name}_depth"], shade, *(a.get(f"{name}_{k}") for k in ("pos", "normal", "slot")))


def _pack_people(people: dict) -> dict:
    """{t: (y0, x0, depth (h, w), rgb (h, w, 3))} -> ``people_t``, ``people_box`` (n, 4: y0, x0, h, w) and the crops flat."""
    ts = sorted(people)
    box = np.array([[people[t][0], people[t][1], *people[t][2].shape] for t in ts], np.int64).reshape(-1, 4)
    d = [people[t][2].ravel() for t in ts]
    rgb = [people[t][3].ravel() for t in ts]
    return {"people_t": np.array(ts, np.int64), "people_box": box,
            "people_d": np.concatenate(d) if ts else np.zeros(0, np.float32),
            "people_rgb": np.concatenate(rgb) if ts else np.zeros(0, np.float32)}


def _unpack_people(a: dict) -> dict:
    out, o = {}, 0
    for t, (y0, x0, h, w) in zip(a["people_t"], a["people_box"]):
        out[int(t)] = (int(y0), int(x0), a["people_d"][o:o + h * w].reshape(h, w),
                       a["people_rgb"][3 * o:3 * (o + h * w)].reshape(h, w, 3))
        o += h * w
    return out


class Preview:
    """The still composite of a rendered work folder, restyled fast; see the module docstring.

    ``workdir``: a folder where ``mosculp render`` has run (or at least fit and sculpt);
    ``device``: as :class:`RenderConfig`; ``size``: longest side of the image, px;
    ``layers``: surfaces kept per part and pixel (for the span); ``keyframe_counts``: keyframe
    numbers prepared at construction (others are prepared on first use, seconds);
    ``time_bins`` (<= 32) and ``time_tol`` (m): resolution of the span; ``body``: a
    :class:`~mosculp.body.model.Body` to reuse (else one is made). ``loaded``: whether the cached
    state was read from ``render/preview.npz`` (:meth:`save`) rather than built."""

    def __init__(self, workdir, device: str = "auto", size: int = 1280, layers: int = 3,
                 keyframe_counts=range(9), time_bins: int = 32, time_tol: float = 0.02, body=None):
        self.cfg = RenderConfig(size=size, device=device, outputs=("still",))
        self.sc = sc = Scene(workdir, self.cfg, body)
        self.W, self.H = sc.W, sc.H
        self.n_layers, self.time_bins, self.time_tol = int(layers), int(time_bins), float(time_tol)
        if not 1 <= self.time_bins <= 32:
            raise MosculpError(f"time_bins {time_bins} is outside 1-32")
        self.g = GBufferRenderer(sc.W, sc.H, ctx=sc.renderer.ctx)
        self.g.set_camera(sc.K, sc.wfc)
        self.full_rig = LightRig.around(sc.centre, sc.radius, sc.wfc, LIGHTS)
        self._people: dict[int, tuple] = {}
        self._cache: dict = {}
        self.loaded = False                       # True: the state came from render/preview.npz
        self._own = self._still_own_moment()
        people = sorted({int(t) for k in keyframe_counts for t in self._keyframe_times(k)})
        if self._load_state():
            missing = [t for t in people if t not in self._people]
            if missing:
                self._load_plate_and_people(missing)
            return
        self._part_meshes = self._split_parts()
        self._load_plate_and_people(people)
        self._sculpture_layers()
        self._vertex_bits = self._time_bits()
        for L in self._layers:
            L.bits = np.bitwise_or.reduce(self._vertex_bits[sc.df[L.face]], axis=1)
        self.catcher = self._receiver([self._floor_quad()], [ID_FLOOR], at_far=True)
        self.backdrop = self._receiver(*self._backdrop())

    # ---- the prepared state (render/preview.npz) ----------------------------------------------
    def state_key(self) -> str:
        """A hash of what the cached state is made from: the display mesh, the fit, the masks,
        the sculpture's summary and the still's plate (each file's size and modification time),
        and the image size, device, layers, time bins and tolerance, MRF and fill settings."""
        from ..workdir import content_key
        wd = self.sc.wd
        stamp = []
        for p in (wd.display, wd.body, wd.detections, wd.sculpture_json, *wd.plate_cache):
            st = p.stat() if p.exists() else None
            stamp.append([p.name, st.st_size if st else None, st.st_mtime_ns if st else None])
        c = self.cfg
        return content_key([STATE_VERSION, stamp, self.W, self.H, c.device, self.n_layers, self.time_bins,
                            self.time_tol, c.mrf_beta, c.fill_fraction])

    def save(self, path=None):
        """Write the state a style does not change (layers, time bits, receivers (the floor
        catcher's depth and shades only: a style reads no more of it), plate, keyframe people) and :meth:`state_key` to ``path`` (default ``render/preview.npz``), so that a later
        ``Preview`` of the same folder and settings reads it instead of rendering it; -> the path."""
        import os
        from pathlib import Path
        path = Path(path) if path is not None else self.sc.wd.preview_cache
        arrays = {"key": np.array(self.state_key()), "vertex_bits": self._vertex_bits, "plate": self.plate,
                  **_pack_layers(self._layers), **_pack_receiver("catcher", self.catcher, ("depth",)),
                  **_pack_receiver("backdrop", self.backdrop), **_pack_people(self._people)}
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f".{path.stem}.{os.getpid()}.npz")
        np.savez(tmp, **arrays)
        os.replace(tmp, path)
        return path

    def _load_state(self) -> bool:
        """Read :meth:`save`'s file when its key is this preview's: True when read."""
        import zipfile
        try:
            with np.load(self.sc.wd.preview_cache) as z:
                if str(z["key"]) != self.state_key():
                    return False
                a = {k: z[k] for k in z.files}
        except (OSError, KeyError, ValueError, EOFError, zipfile.BadZipFile):
            return False
        self._layers = _unpack_layers(a)
        self._vertex_bits = a["vertex_bits"]
        self.catcher, self.backdrop = _unpack_receiver("catcher", a), _unpack_receiver("backdrop", a)
        self._people.update(_unpack_people(a))
        self.plate = a["plate"]
        self.loaded = True
        return True

    # ---- construction -----------------------------------------------------------------------
    def _keyframe_times(self, k: int) -> np.ndarray:
        return self.sc.keyframe_times(k)

    def _load_plate_and_people(self, ts: list[int]) -> None:
        """The still's plate (cached in render/ when it was rendered), and the people at fit
        frames ``ts``: video pixels and refined depth, cropped (``self._people[t]``)."""
        sc = self.sc
        plate_ts = plate_times(sc.frames_span)
        key = plate_key(sc, plate_ts)
        plate = cached_plate(sc.wd, key)
        imgs = cached_frames(sc.wd, key, ts) if plate is not None else {}
        want = [t for t in ts if t not in imgs and t not in self._people]
        if plate is None:
            want = sorted(set(want) | {int(t) for t in plate_ts})
        if want:
            imgs.update(sc.frames(want))
        if plate is None:
            plate = plate_from_frames(sc, key, [int(t) for t in plate_ts], imgs)
        self.plate = plate.astype(np.float32) / 255
        new = [t for t in ts if t not in self._people]
        if new:
            V = sc.body_vertices(new)
            for k, t in enumerate(new):
                self._people[t] = self._person(V[k], sc.mask(t), imgs[t])

    def _person(self, V: np.ndarray, mask: np.ndarray, img: np.ndarray) -> tuple:
        """One keyframe person as ``Scene.person_depth`` computes it (refined on a crop holding
        the body and the mask, which gives the same depths): (y0, x0, depth crop, rgb crop)."""
        sc = self.sc
        raw = self.g.gbuffer(V, np.zeros_like(V), sc.whole.faces, shadows=False, box=self._box(V)).depth
        body = np.isfinite(raw)
        if not body.any() or not mask.any():
            return 0, 0, np.full((0, 0), np.inf, np.float32), np.zeros((0, 0, 3), np.float32)
        ys = np.nonzero(body.any(1))[0]
        reach = sc.cfg.fill_fraction * (ys.max() - ys.min())
        y0, y1, x0, x1 = mask_box(body | mask, 2)
        d = refine_depth(raw[y0:y1, x0:x1], mask[y0:y1, x0:x1], reach)
        return y0, x0, d, img[y0:y1, x0:x1].astype(np.float32) / 255

    def _box(self, V: np.ndarray, pad: int = 3):
        """(y0, y1, x0, x1) px window holding the projection of world points ``V`` (n, 3); the
        whole image when some point is not in front of the camera."""
        sc = self.sc
        P = sc.to_camera(V)
        if (P[:, 2] <= 0.05).any():
            return None
        u = P[:, 0] / P[:, 2] * sc.K[0, 0] + sc.K[0, 2]
        v = P[:, 1] / P[:, 2] * sc.K[1, 1] + sc.K[1, 2]
        x0, x1 = int(np.clip(np.floor(u.min()) - pad, 0, self.W)), int(np.clip(np.ceil(u.max()) + pad, 0, self.W))
        y0, y1 = int(np.clip(np.floor(v.min()) - pad, 0, self.H)), int(np.clip(np.ceil(v.max()) + pad, 0, self.H))
        return (y0, max(y1, y0 + 1), x0, max(x1, x0 + 1))

    def _split_parts(self) -> dict[int, tuple]:
        """{atomic index: (vertices, normals, local faces, global face indices)} of the display."""
        sc = self.sc
        out = {}
        for p in np.unique(sc.dpid):
            fidx = np.flatnonzero(sc.dpid == p)
            verts, local = np.unique(sc.df[fidx], return_inverse=True)
            out[int(p)] = (sc.dv[verts], sc.dn[verts] if sc.dn is not None else None, local.reshape(-1, 3), fidx)
        return out

    def _sculpture_layers(self) -> None:
        g = self.g
        sc = self.sc
        g.shadow_maps([(sc.dv, sc.df)], self.full_rig)
        self._layers: list[_Layer] = []
        for p, (v, n, f, fidx) in self._part_meshes.items():
            n = n if n is not None else vertex_normals(v, f)
            behind, box = None, self._box(v)
            for _ in range(self.n_layers):
                gb = g.gbuffer(v, n, f, shadows=True, behind=behind, box=box)
                m = np.isfinite(gb.depth)
                if not m.any():
                    break
                idx, d, pos, nrm, vis, face = _sparse(gb, m)
                self._layers.append(_Layer(p, idx, d, pos, nrm, vis, fidx[face]))
                behind = gb.depth

    def _time_bits(self) -> np.ndarray:
        """(n_display_vertices,) uint32: bit j set when the vertex's part, at some frame of time
        bin j, has a body vertex near the vertex (in the same or a neighbouring cube of side
        ``time_tol`` m: within 1 to 3.5 ``time_tol``); a vertex near no frame takes the bin of the
        nearest one."""
        from scipy.spatial import cKDTree
        sc = self.sc
        a, b = sc.frames_span
        ts = np.arange(a, b + 1, max(1, (b + 1 - a) // 150))           # (gaps: the nearest-bin rule)
        Vb = sc.body_vertices(ts)                                       # (T, n, 3)
        tbin = np.minimum(((ts - a) * self.time_bins) // (b + 1 - a), self.time_bins - 1)
        bits = np.zeros(len(sc.dv), np.uint32)
        for p, (_, _, f, fidx) in self._part_meshes.items():
            dverts = np.unique(sc.df[fidx])
            pf = sc.parts.faces[sc.parts.fpart == p]
            rows = np.searchsorted(sc.whole.vertices, np.unique(pf))
            if len(rows) == 0:
                bits[dverts] = (1 << self.time_bins) - 1
                continue
            dkey = _cell_key(sc.dv[dverts], self.time_tol)
            for j in range(self.time_bins):
                if not (tbin == j).any():
                    continue
                c = np.unique(np.floor(Vb[tbin == j][:, rows].reshape(-1, 3) / self.time_tol).astype(np.int64), axis=0)
                near = np.unique(np.concatenate([_cell_key(c + o) for o in _NEIGHBOURS]))   # cells next to them
                bits[dverts[np.isin(dkey, near)]] |= np.uint32(1 << j)
            lone = dverts[bits[dverts] == 0]                     # farther than that from every frame
            if len(lone):
                d = np.stack([cKDTree(Vb[tbin == j][:, rows].reshape(-1, 3)).query(sc.dv[lone], workers=2)[0]
                              if (tbin == j).any() else np.full(len(lone), np.inf) for j in range(self.time_bins)])
                bits[lone] |= np.uint32(1) << d.argmin(0).astype(np.uint32)
        return bits

    def _floor_quad(self):
        m = self.sc.floor_quad()
        return m.vertices, m.normals, m.faces

    def _backdrop(self):
        """Floor and wall of ``views.scene`` (the same quads)."""
        quads = self.sc.backdrop_quads()
        return [(m.vertices, m.normals, m.faces) for m in quads], [ID_FLOOR, ID_WALL]

    def _receiver(self, meshes, slots, at_far: bool = False) -> _Receiver:
        """G-buffer of shadow-receiving quads, and each part's shadow on them."""
        g = self.g
        v = np.concatenate([m[0] for m in meshes]).astype(np.float32)
        n = np.concatenate([m[1] for m in meshes]).astype(np.float32)
        offs = np.cumsum([0] + [len(m[0]) for m in meshes])
        f = np.concatenate([m[2] + o for m, o in zip(meshes, offs)])
        face_slot = np.concatenate([np.full(len(m[2]), s) for m, s in zip(meshes, slots)])
        sc = self.sc
        g.shadow_maps([(sc.dv, sc.df)], self.full_rig)
        base = g.gbuffer(v, n, f, shadows=True, at_far=at_far)
        present = np.isfinite(base.depth)
        dark_any = present & (base.vis < 1).any(-1)          # where the whole sculpture shadows it
        shade = {}
        if not dark_any.any():
            return _Receiver(base.depth, {}, base.pos, base.normal, np.where(present, face_slot[np.maximum(base.face, 0)], -1))
        box = mask_box(dark_any, 4)
        for p, (pv, _, pf, _) in self._part_meshes.items():
            g.shadow_maps([(pv, pf)], self.full_rig)
            gb = g.gbuffer(v, n, f, shadows=True, at_far=at_far, box=box, fast=True)
            dark = present & (gb.vis < 1).any(-1)
            idx = np.flatnonzero(dark)
            shade[p] = (idx.astype(np.int32), np.rint(gb.vis.reshape(-1, 3)[idx] * 25).astype(np.uint8))
        slot = np.where(present, face_slot[np.maximum(base.face, 0)], -1)
        return _Receiver(base.depth, shade, base.pos, base.normal, slot)

    # ---- per style ---------------------------------------------------------------------------
    def parse(self, style: dict | Style | None) -> Style:
        """A style dict (see :func:`Preview.image`) -> the checked :class:`~mosculp.config.Style` of this sculpture."""
        if isinstance(style, Style):
            return style
        return Style.parse(style, self.sc.atomic, self.sc.frames_span, self.cfg)

    def image(self, style: dict | Style | None = None) -> np.ndarray:
        """The still composite for ``style`` -> (H, W, 3) uint8 RGB.

        Style keys, all optional (defaults as :class:`RenderConfig`): ``parts`` (atomic or group
        part names shown), ``materials`` ({part: material} or ``"marble,arms=metal"``), ``lights``
        (subset of left, right, top), ``specular``, ``shadows`` (bool), ``transparency`` (0-0.8),
        ``keyframes`` (int), ``background`` ("video" or "scene"), ``span`` ([start, end] fit
        frames inside the sculpture's); see :meth:`mosculp.config.Style.parse`. Raises
        :class:`MosculpError` for an empty part or light list, unknown names or values out of range."""
        s = self.parse(style)
        sc = self.sc
        H, W = self.H, self.W
        sculpt, (person_d, person_rgb), front = self._geometry(s)
        slots, base = material_slots(s.material_of, backdrop=True)
        rig = LightRig.around(sc.centre, sc.radius, sc.wfc, s.lights)
        cols = [LIGHTS.index(x) for x in s.lights]
        original = any(m == "original" and sculpt["present"][p] for p, (_, m) in enumerate(s.materials))
        colour = self._original_colours(sculpt) if original else sculpt["zeros"]
        rgb, alpha = self.g.shade(sculpt["pos"], sculpt["slot"], sculpt["normal"], sculpt["vis"][..., cols], colour,
                                  sculpt["depth"], rig, slots, base, specular=s.specular, shadows=s.shadows)
        person = np.isfinite(person_d)
        if s.background == "video":
            img = self.plate.copy()
            if s.shadows:
                vis = self._receiver_vis(self.catcher, s.parts, cols)                 # (H, W, k)
                w = np.linalg.norm(rig.colours, axis=1)
                lit = (vis * w).sum(-1) / max(w.sum(), 1e-3)
                shadow = np.where(np.isfinite(self.catcher.depth) & ~np.isfinite(sculpt["depth"]),
                                  np.rint(0.55 * (1 - lit) * 255) / 255, 0.0).astype(np.float32)
                img *= 1 - shadow[..., None]
            show = front
        else:
            bd = self.backdrop
            vis = self._receiver_vis(bd, s.parts, cols)
            brgb, _ = self.g.shade(bd.pos, bd.slot, bd.normal, vis, sculpt["zeros"], bd.depth, rig, slots, base,
                                   specular=s.specular, shadows=s.shadows)
            img = np.where(np.isfinite(bd.depth)[..., None], brgb, 0.0).astype(np.float32)
            show = front & (sculpt["depth"] <= bd.depth)
        img[person] = person_rgb[person]
        out = over(img, rgb, show * alpha * (1 - s.transparency))
        assert out.shape == (H, W, 3)
        return (np.clip(out, 0, 1) * 255).astype(np.uint8)

    def layers(self, style: dict | Style | None = None) -> dict:
        """The style's depth layers, as ``render/still_layers.npz`` holds them: ``sculpture_depth``
        and ``person_depth`` (H, W) m (inf: absent), ``sculpture_front`` (H, W) bool (the
        sculpture wins), ``part`` (H, W) int16 atomic index of the visible sculpture part (-1)."""
        sculpt, (person_d, _), front = self._geometry(self.parse(style))
        return {"sculpture_depth": sculpt["depth"], "person_depth": person_d, "sculpture_front": front,
                "part": sculpt["slot"].astype(np.int16)}

    # ---- per style, the pieces -----------------------------------------------------------------
    def _geometry(self, s: Style):
        """(visible sculpture, (person depth, person rgb), front) of a parsed style, cached."""
        geo_key = (s.parts, self._span_bits(s.span))
        sculpt = self._cached(("sculpt",) + geo_key, lambda: self._assemble(*geo_key))
        ppl_key = (s.keyframes, s.span)
        people = self._cached(("people",) + ppl_key, lambda: self._people_layer(*ppl_key))
        own = self._own_for(s)
        front = self._cached(("front",) + geo_key + ppl_key,
                             lambda: time_aware_front(sculpt["depth"], people[0], own & np.isfinite(sculpt["depth"]),
                                                      beta=self.cfg.mrf_beta, teeth=teeth_px(*people[0].shape[::-1]),
                                                      gaps=gap_px(*people[0].shape[::-1])))
        return sculpt, people, front

    def _still_own_moment(self) -> tuple[tuple[int, ...], np.ndarray] | None:
        """The still's keyframes and its time-aware ``own_moment`` pixels (``still_layers.npz``;
        None when the still predates them or has another size)."""
        wd = self.sc.wd
        try:
            with np.load(wd.still_layers) as L:
                own = L["own_moment"] if "own_moment" in L.files else None
            kts = tuple(int(t) for t in wd.load_json(wd.render_json)["still"]["keyframes"])
        except (OSError, KeyError, ValueError, MosculpError):
            return None
        if own is None or own.shape != (self.H, self.W):
            return None
        return kts, own.astype(bool)

    def _own_for(self, s: Style) -> np.ndarray:
        """(H, W) bool: the pixels where a keyframe person is shown over their own moment of the
        sculpture (the still's time-aware rule), for a style with the still's keyframes; none
        for other keyframes (depth alone decides there, as before the rule)."""
        none = np.zeros((self.H, self.W), bool)
        if self._own is None:
            return none
        kts = tuple(int(t) for t in self._keyframe_times(s.keyframes) if s.span[0] <= t <= s.span[1])
        return self._own[1] if kts == self._own[0] else none

    def _cached(self, key, make, keep: int = 12):
        if key not in self._cache:
            if len(self._cache) >= keep:
                self._cache.pop(next(iter(self._cache)))
            self._cache[key] = make()
        return self._cache[key]

    def _span_bits(self, span: tuple[int, int]) -> int:
        """The time bins meeting ``span`` (fit frames) as a bit mask (all bins: the whole span)."""
        a, b = self.sc.frames_span
        n = self.time_bins
        j0 = min(((span[0] - a) * n) // (b + 1 - a), n - 1)
        j1 = min(((span[1] - a) * n) // (b + 1 - a), n - 1)
        return sum(1 << j for j in range(j0, j1 + 1))

    def _assemble(self, parts: tuple[str, ...], bits: int) -> dict:
        """The nearest kept surface per pixel over the shown parts' layers: dense (H, W) images of
        depth (inf: none), pos, normal, vis (3 lights), slot (atomic index or -1), and which layer
        and row each pixel took (for the original colours)."""
        from ..sculpture.parts import ATOMIC_NAMES
        H, W = self.H, self.W
        shown = {ATOMIC_NAMES.index(p) for p in parts}
        everything = bits == (1 << self.time_bins) - 1
        best = np.full(H * W, np.inf, np.float32)
        who = np.full(H * W, -1, np.int32)
        row = np.zeros(H * W, np.int32)
        for li, L in enumerate(self._layers):
            if L.part not in shown:
                continue
            rows = np.arange(len(L.idx), dtype=np.int32) if everything else \
                np.flatnonzero(L.bits & np.uint32(bits)).astype(np.int32)
            ix = L.idx[rows]
            nearer = L.depth[rows] < best[ix]
            ix, rows = ix[nearer], rows[nearer]
            best[ix], who[ix], row[ix] = L.depth[rows], li, rows
        pos = np.zeros((H * W, 3), np.float32)
        normal = np.zeros((H * W, 3), np.float32)
        vis = np.ones((H * W, 3), np.float32)
        slot = np.full(H * W, -1, np.int32)
        for li in np.unique(who[who >= 0]):
            L = self._layers[li]
            px = np.flatnonzero(who == li)
            r = row[px]
            pos[px], normal[px], vis[px], slot[px] = L.pos[r], L.normal[r], L.vis[r] / 25.0, L.part
        present = np.zeros(MAX_PARTS, bool)
        present[np.unique(slot[slot >= 0])] = True
        return {"depth": best.reshape(H, W), "pos": pos.reshape(H, W, 3), "normal": normal.reshape(H, W, 3),
                "vis": vis.reshape(H, W, 3), "slot": slot.reshape(H, W), "who": who, "row": row,
                "present": present, "zeros": np.zeros((H, W, 3), np.float32)}

    def _people_layer(self, k: int, span: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
        """(person depth (H, W), rgb (H, W, 3) 0-1) of the still's ``k`` keyframes inside ``span``,
        nearest wins (as ``outputs.still``)."""
        ts = [int(t) for t in self._keyframe_times(k) if span[0] <= t <= span[1]]
        missing = [t for t in ts if t not in self._people]
        if missing:
            self._load_plate_and_people(missing)
        d_all = np.full((self.H, self.W), np.inf, np.float32)
        rgb_all = np.zeros((self.H, self.W, 3), np.float32)
        for t in ts:
            y0, x0, d, rgb = self._people[t]
            h, w = d.shape
            dv, rv = d_all[y0:y0 + h, x0:x0 + w], rgb_all[y0:y0 + h, x0:x0 + w]
            near = d < dv
            dv[near], rv[near] = d[near], rgb[near]
        return d_all, rgb_all

    def _receiver_vis(self, rc: _Receiver, parts: tuple[str, ...], cols: list[int]) -> np.ndarray:
        """(H, W, len(cols)) visibility of the chosen lights on a receiver: the product over the
        shown parts of each part's visibility."""
        from ..sculpture.parts import ATOMIC_NAMES
        vis = np.ones((self.H * self.W, 3), np.float32)
        for p in parts:
            idx, v = rc.shade.get(ATOMIC_NAMES.index(p), (np.zeros(0, np.int32), None))
            if len(idx):
                vis[idx] *= v / 25.0
        return vis[:, cols].reshape(self.H, self.W, len(cols))

    def _original_colours(self, sculpt: dict) -> np.ndarray:
        """(H, W, 3) linear colours of the "original" material at the visible surface: the
        display's vertex colours (:meth:`Scene.display_colours`, cast once) interpolated barycentrically."""
        sc = self.sc
        colours = sc.display_colours()
        out = sculpt.get("colour")
        if out is not None:
            return out
        who, row = sculpt["who"], sculpt["row"]
        col = np.zeros((self.H * self.W, 3), np.float32)
        for li in np.unique(who[who >= 0]):
            L = self._layers[li]
            if L.colour is None:
                tri = sc.dv[sc.df[L.face]]                                  # (n, 3, 3)
                e1, e2, q = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0], L.pos - tri[:, 0]
                d11, d12, d22 = (e1 * e1).sum(1), (e1 * e2).sum(1), (e2 * e2).sum(1)
                q1, q2 = (q * e1).sum(1), (q * e2).sum(1)
                den = np.maximum(d11 * d22 - d12 ** 2, 1e-20)
                u, v = (d22 * q1 - d12 * q2) / den, (d11 * q2 - d12 * q1) / den
                w = np.clip(np.stack([1 - u - v, u, v], 1), 0, 1)
                w /= np.maximum(w.sum(1, keepdims=True), 1e-9)
                L.colour = (colours[sc.df[L.face]] * w[..., None]).sum(1).astype(np.float16)
            px = np.flatnonzero(who == li)
            col[px] = L.colour[row[px]]
        sculpt["colour"] = out = col.reshape(self.H, self.W, 3)
        return out

    def release(self) -> None:
        self.g.release()
        self.sc.renderer.release()


def prepare(workdir, device: str = "auto", size: int = 1280, keyframe_counts=(4,), body=None) -> bool:
    """Make sure ``render/preview.npz`` holds the state of ``Preview(workdir, device, size)``
    (built and saved unless a file of the same key is there), so that the web app's first style
    change of a job reads it; -> True when it was built. ``body``: a :class:`~mosculp.body.model.Body` to reuse."""
    pv = Preview(workdir, device=device, size=size, keyframe_counts=keyframe_counts, body=body)
    try:
        if not pv.loaded:
            pv.save()
        return not pv.loaded
    finally:
        pv.release()
