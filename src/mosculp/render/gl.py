"""Headless OpenGL rendering with moderngl over EGL (Mesa llvmpipe on CPU, NVIDIA EGL on GPU).

One pass gives three buffers from a pinhole camera: shaded RGB (+ opacity), camera-frame depth
(metres along the optical axis, ``inf`` where nothing is drawn) and the part id under each
pixel (``-1`` where nothing is drawn). Shadow maps are rendered from each enabled light.

Frames: meshes are in the world frame of the fit (metres, Z up, floor z = 0); the camera is
given as intrinsics ``K`` (3, 3) px and ``world_from_camera`` (4, 4) with OpenCV axes.
Images come back top row first, ``(H, W, ...)``.

Drawing without clearing accumulates: a growing sculpture adds only its new samples each
frame, so its video costs time linear in the number of frames.
"""
from __future__ import annotations

import os
from dataclasses import dataclass
from functools import cache, partial
from importlib import resources

import numpy as np

from ..errors import MosculpError
from ..sculpture.mesh import Mesh
from .materials import FLOOR, SHADOW_CATCHER, WALL, Material  # noqa: F401  (FLOOR, WALL: callers import them from here)

MAX_PARTS = 24
ID_FLOOR, ID_WALL = MAX_PARTS - 2, MAX_PARTS - 1


def create_context(device: str = "auto"):
    """A standalone OpenGL 3.3 context over EGL. ``device``: ``auto`` (the GPU when the EGL
    vendor library finds one), ``cpu`` (Mesa's software rasteriser) or ``cuda``."""
    import moderngl
    mesa = "/usr/share/glvnd/egl_vendor.d/50_mesa.json"
    if device == "cpu" and os.path.exists(mesa):
        os.environ["__EGL_VENDOR_LIBRARY_FILENAMES"] = mesa
    try:
        return moderngl.create_standalone_context(backend="egl", require=330)
    except Exception as e:                                   # no EGL library / no display device
        raise MosculpError(f"cannot create an OpenGL context over EGL ({e}); install.sh installs Mesa's "
                           "EGL libraries (libegl1 libegl-mesa0 libgl1-mesa-dri)") from None


@cache
def shader(name: str) -> str:
    """The GLSL source ``shaders/<name>.glsl``, each ``#include "x.glsl"`` line replaced by that file."""
    text = resources.files(__package__).joinpath("shaders", f"{name}.glsl").read_text()
    lines = [shader(ln.split('"')[1][:-5]) if ln.startswith("#include ") else ln + "\n" for ln in text.splitlines()]
    return "".join(lines)


@dataclass
class Buffers:
    """A rendered frame: ``rgb`` (H, W, 3) float32 0-1 (display sRGB), ``alpha`` (H, W) opacity,
    ``depth`` (H, W) m (inf: empty), ``part`` (H, W) int16 (-1: empty)."""
    rgb: np.ndarray
    alpha: np.ndarray
    depth: np.ndarray
    part: np.ndarray


def projection(K: np.ndarray, width: int, height: int, near: float, far: float) -> np.ndarray:
    """OpenCV intrinsics -> OpenGL clip matrix (4, 4) for a view in OpenGL camera axes."""
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    return np.array([[2 * fx / width, 0, 1 - 2 * cx / width, 0],
                     [0, 2 * fy / height, 2 * cy / height - 1, 0],
                     [0, 0, -(far + near) / (far - near), -2 * far * near / (far - near)],
                     [0, 0, -1, 0]])


def gl_view(world_from_camera: np.ndarray) -> np.ndarray:
    """World -> OpenGL camera (x right, y up, looking down -z)."""
    return np.diag([1.0, -1, -1, 1]) @ np.linalg.inv(world_from_camera)


def look_at(eye: np.ndarray, target: np.ndarray, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """(4, 4) world -> OpenGL camera for a camera at ``eye`` looking at ``target``."""
    f = target - eye
    f = f / np.linalg.norm(f)
    up = np.asarray(up, float)
    if abs(f @ up) > 0.99:
        up = np.array([0.0, 1.0, 0.0])
    s = np.cross(f, up)
    s /= np.linalg.norm(s)
    u = np.cross(s, f)
    M = np.eye(4)
    M[0, :3], M[1, :3], M[2, :3] = s, u, -f
    M[:3, 3] = -M[:3, :3] @ eye
    return M


@dataclass
class LightRig:
    """Positions (world, m), colours (linear RGB) and softness (shadow blur, texels) of the
    enabled lights, and their shadow cameras (4, 4 view-projection)."""
    positions: np.ndarray
    colours: np.ndarray
    softness: np.ndarray
    view_proj: np.ndarray

    @classmethod
    def around(cls, centre: np.ndarray, radius: float, world_from_camera: np.ndarray,
               which: tuple[str, ...] = ("left", "right", "top")) -> "LightRig":
        """Left and right area lights in front of the scene at the camera's sides, a point light
        above it, sized to a scene of ``radius`` m around ``centre``."""
        right = world_from_camera[:3, 0].astype(float)
        up = np.array([0.0, 0, 1])
        right = right - (right @ up) * up
        right /= max(np.linalg.norm(right), 1e-9)
        toward = world_from_camera[:3, 3] - centre
        toward = toward - (toward @ up) * up
        toward /= max(np.linalg.norm(toward), 1e-9)
        spec = {"left": (-1.8 * right + 1.6 * up + 1.4 * toward, (1.0, 0.93, 0.85), 1.00, 3.0),
                "right": (1.8 * right + 1.6 * up + 1.4 * toward, (0.80, 0.88, 1.0), 0.80, 3.0),
                "top": (3.2 * up + 0.5 * toward, (1.0, 1.0, 1.0), 0.90, 1.0)}
        pos, col, soft, vps = [], [], [], []
        for w in which:
            d, c, k, s = spec[w]
            p = centre + d * radius * 1.5
            dist = np.linalg.norm(p - centre)
            fov = 2 * np.arctan(radius * 1.25 / dist)
            near, far = max(dist - 2 * radius, 0.05), dist + 2.5 * radius
            P = np.zeros((4, 4))
            t = 1 / np.tan(fov / 2)
            P[0, 0] = P[1, 1] = t
            P[2, 2], P[2, 3], P[3, 2] = -(far + near) / (far - near), -2 * far * near / (far - near), -1
            pos.append(p), col.append(np.array(c) * k), soft.append(s), vps.append(P @ look_at(p, centre))
        return cls(np.array(pos), np.array(col), np.array(soft), np.array(vps))


def set_uniform(prog, name: str, data) -> None:
    """Sets a uniform if the program has it (the GLSL compiler drops unused ones): an array is
    written as float32, bytes as they are, anything else as the value."""
    if name in prog:
        if isinstance(data, np.ndarray):
            prog[name].write(np.ascontiguousarray(data, "f4").tobytes())
        elif isinstance(data, bytes):
            prog[name].write(data)
        else:
            prog[name].value = data


class ShadowAtlas:
    """The three lights' shadow maps side by side in one depth texture (3 size x size px,
    compared with <=): light i's map is the viewport ``viewport(i)`` (``shadow_tap`` in the
    shaders reads it so). One texture instead of one per light because a software rasteriser
    runs every branch of a shader: with a sampler per light each PCF tap cost three lookups."""

    def __init__(self, c, size: int):
        self.size = int(size)
        self.tex = c.depth_texture((3 * self.size, self.size))
        self.tex.compare_func = "<="
        self.tex.repeat_x = self.tex.repeat_y = False
        self.fbo = c.framebuffer(depth_attachment=self.tex)

    def viewport(self, i: int) -> tuple[int, int, int, int]:
        return (i * self.size, 0, self.size, self.size)

    def clear(self) -> None:
        self.fbo.clear(depth=1.0)

    def release(self) -> None:
        self.fbo.release()
        self.tex.release()


class Renderer:
    """Renders :class:`Mesh` lists to :class:`Buffers` at ``width`` x ``height`` px.

    Usage: ``begin(K, world_from_camera, rig, materials)``, ``draw(mesh)`` any number of
    times (accumulating), ``read()``; or ``render(...)`` for all three at once."""

    def __init__(self, width: int, height: int, device: str = "auto", shadow_size: int = 2048, ctx=None):
        import moderngl
        self.ctx = ctx or create_context(device)
        self.width, self.height = int(width), int(height)
        c = self.ctx
        # two builds of the shader: llvmpipe runs both sides of ``u_shadows ? lookup : 1``, so
        # renders without shadows get a build without the lookup (the turntable: 3.6x faster)
        vs, fs = shader("forward_vs"), shader("forward_fs")
        self._progs = {True: c.program(vertex_shader=vs, fragment_shader=fs),
                       False: c.program(vertex_shader=vs, fragment_shader=fs.replace(
                           "#version 330\n", "#version 330\n#define NO_SHADOWS\n", 1))}
        self.prog = self._progs[True]
        self.shadow_prog = c.program(vertex_shader=shader("position_vs"), fragment_shader=shader("empty_fs"))
        self.color = c.texture((self.width, self.height), 4, dtype="f1")
        self.info = c.texture((self.width, self.height), 4, dtype="f4")
        self.depth = c.depth_renderbuffer((self.width, self.height))
        self.fbo = c.framebuffer([self.color, self.info], self.depth)
        self._info_fbo = c.framebuffer([self.info])     # cleared alone to (inf, -1, 0, 0): empty
        self.shadow = ShadowAtlas(c, shadow_size)
        self._moderngl = moderngl
        self.rig = None

    def release(self) -> None:
        self.ctx.release()

    def depth_map(self, K: np.ndarray, world_from_camera: np.ndarray, vertices: np.ndarray, faces: np.ndarray,
                  near: float = 0.05, far: float = 100.0) -> np.ndarray:
        """Depth alone of one mesh: ``(n, 3)`` world vertices, ``(f, 3)`` faces -> ``(H, W) float32``
        m along the optical axis (inf: empty). No shading, no shadows, one float channel read
        back: several times cheaper than :meth:`render` (a person's depth every video frame).
        Leaves :meth:`begin`'s buffers alone."""
        mgl = self._moderngl
        c = self.ctx
        if getattr(self, "_dfbo", None) is None:
            self._dprog = c.program(vertex_shader=shader("depth_vs"), fragment_shader=shader("depth_fs"))
            self._dtex = c.texture((self.width, self.height), 1, dtype="f4")
            self._dfbo = c.framebuffer([self._dtex], c.depth_renderbuffer((self.width, self.height)))
        view = gl_view(world_from_camera)
        self._dprog["u_mvp"].write((projection(K, self.width, self.height, near, far) @ view).T.astype("f4").tobytes())
        self._dprog["u_view"].write(view.T.astype("f4").tobytes())
        self._dfbo.use()
        self._dfbo.clear(0, 0, 0, 0, depth=1.0)             # 0: empty (a surface is beyond ``near``)
        c.viewport = (0, 0, self.width, self.height)
        c.enable(mgl.DEPTH_TEST)
        c.disable(mgl.CULL_FACE)
        c.disable(mgl.BLEND)
        if len(faces):
            vao, vbo, ibo = self._vao(self._dprog, np.asarray(vertices, "f4"), faces, ["in_pos"])
            vao.render()
            for o in (vao, vbo, ibo):
                o.release()
        d = np.frombuffer(self._dtex.read(), np.float32).reshape(self.height, self.width)[::-1]
        return np.where(d > 0, d, np.inf).astype(np.float32)

    def begin(self, K: np.ndarray, world_from_camera: np.ndarray, rig: LightRig, materials: list[Material],
              base_colours: list[tuple] | None = None, specular: bool = True, shadows: bool = True,
              near: float = 0.05, far: float = 100.0, mirror: bool = False, keep_shadows: bool = False) -> None:
        """Clears the buffers and shadow maps and sets camera, lights and the material slots
        (``materials[i]`` for vertices with ``part == i``; ``base_colours[i]`` overrides the
        colour, e.g. the part colour for the plain material). ``keep_shadows``: the shadow maps
        stay as the last draws left them (they depend on the lights and what casts, not on the
        camera), for a frame drawn again from another camera under the same lights."""
        self.view = gl_view(world_from_camera)
        if mirror:                                      # reflection in the floor z = 0
            self.view = self.view @ np.diag([1.0, 1, -1, 1])
        self.mvp = projection(K, self.width, self.height, near, far) @ self.view
        self.eye = world_from_camera[:3, 3]
        self.rig, self.shadows, self.mirror = rig, shadows, mirror
        p = self.prog = self._progs[bool(shadows)]
        put = partial(set_uniform, p)
        put("u_mvp", self.mvp.T.astype("f4").tobytes())
        put("u_view", self.view.T.astype("f4").tobytes())
        eye = self.eye * np.array([1, 1, -1]) if mirror else self.eye
        put("u_eye", tuple(float(x) for x in eye))
        put("u_nlights", len(rig.positions))
        pad = lambda a, k: np.concatenate([a, np.zeros((3 - len(a),) + a.shape[1:])]) if len(a) < 3 else a  # noqa: E731
        put("u_light_pos", pad(rig.positions, 3).astype("f4").tobytes())
        put("u_light_col", pad(rig.colours, 3).astype("f4").tobytes())
        put("u_light_soft", pad(rig.softness, 3).astype("f4").tobytes())
        put("u_light_vp", np.stack([m.T for m in pad(rig.view_proj, 3)]).astype("f4").tobytes())
        put("u_shadow", 0)
        put("u_shadows", int(shadows))
        put("u_specular_on", int(specular))
        mats = list(materials) + [materials[-1]] * (MAX_PARTS - len(materials))
        base = [(base_colours[i] if base_colours and i < len(base_colours) and base_colours[i] is not None
                 else m.colour) for i, m in enumerate(mats)]
        put("u_base", np.array(base, "f4").tobytes())
        self._patterns = np.array([m.pattern for m in mats], "i4")
        put("u_pattern", self._patterns.tobytes())
        put("u_spec", np.array([m.specular for m in mats], "f4").tobytes())
        put("u_shin", np.array([m.shininess for m in mats], "f4").tobytes())
        put("u_alpha", np.array([m.alpha for m in mats], "f4").tobytes())
        self.fbo.use()
        self.fbo.clear(0, 0, 0, 0, depth=1.0)
        self._info_fbo.clear(float("inf"), -1.0, 0.0, 0.0)   # (a clear, not a 15 MB upload a frame)
        if not keep_shadows:
            self.shadow.clear()

    def _vao(self, prog, data: np.ndarray, faces: np.ndarray, attrs):
        vbo = self.ctx.buffer(np.ascontiguousarray(data, "f4").tobytes())
        ibo = self.ctx.buffer(np.ascontiguousarray(faces, "i4").tobytes())
        fmt = "3f 3f 3f 1f" if len(attrs) == 4 else "3f"     # (padded strides are 100x slower on llvmpipe)
        return self.ctx.vertex_array(prog, [(vbo, fmt, *attrs)], ibo), vbo, ibo

    def draw(self, mesh: Mesh, cast_shadows: bool = True, shade: bool = True, data=None,
             prepass: bool = False) -> None:
        """Adds a mesh to the shadow maps (if it casts shadows) and to the frame (if ``shade``);
        ``prepass``: its depth first, so that each pixel is shaded once, by the mesh's nearest
        fragment (a mesh of many overlapping copies, e.g. the growing video's new samples)."""
        if len(mesh.faces) == 0:
            return
        mgl = self._moderngl
        data = mesh.interleaved() if data is None else data
        if prepass and shade:
            self.draw(mesh, cast_shadows, shade=False, data=data)
            self._depth_only([(mesh, data)])
            self.ctx.depth_func = "<="
            try:
                self.draw(mesh, cast_shadows=False, data=data)
            finally:
                self.ctx.depth_func = "<"
            return
        if self.shadows and cast_shadows:
            vao, vbo, ibo = self._vao(self.shadow_prog, data[:, :3], mesh.faces, ["in_pos"])
            self.ctx.enable(mgl.DEPTH_TEST)
            self.ctx.disable(mgl.CULL_FACE)
            self.shadow.fbo.use()
            for i, vp in enumerate(self.rig.view_proj):
                self.ctx.viewport = self.shadow.viewport(i)
                self.shadow_prog["u_mvp"].write(vp.T.astype("f4").tobytes())
                vao.render()
            for o in (vao, vbo, ibo):
                o.release()
        if not shade:
            return
        vao, vbo, ibo = self._vao(self.prog, data, mesh.faces, ["in_pos", "in_normal", "in_color", "in_part"])
        self.fbo.use()
        self.ctx.viewport = (0, 0, self.width, self.height)
        self.ctx.enable(mgl.DEPTH_TEST)
        self.ctx.disable(mgl.CULL_FACE)
        self.ctx.disable(mgl.BLEND)
        self.shadow.tex.use(location=0)
        vao.render()
        for o in (vao, vbo, ibo):
            o.release()

    def read(self, box: tuple[int, int, int, int] | None = None) -> Buffers:
        """The accumulated frame, top row first; ``box`` [x0, y0, x1, y1) px (top-down): that crop only."""
        x0, y0, x1, y1 = box or (0, 0, self.width, self.height)
        vp = (x0, self.height - y1, x1 - x0, y1 - y0)
        h, w = y1 - y0, x1 - x0
        rgba = np.frombuffer(self.fbo.read(vp, 4, attachment=0), np.uint8).reshape(h, w, 4)[::-1]
        info = np.frombuffer(self.fbo.read(vp, 4, attachment=1, dtype="f4"), np.float32).reshape(h, w, 4)[::-1]
        part = np.where(np.isfinite(info[..., 0]), np.rint(info[..., 1]), -1).astype(np.int16)
        return Buffers(rgba[..., :3].astype(np.float32) / 255, rgba[..., 3].astype(np.float32) / 255,
                       np.ascontiguousarray(info[..., 0]), part)

    def _depth_only(self, meshes: list) -> None:
        """[(mesh, its interleaved data)] into the frame's depth only (colour untouched)."""
        mgl = self._moderngl
        self.fbo.use()
        self.ctx.viewport = (0, 0, self.width, self.height)
        self.ctx.enable(mgl.DEPTH_TEST)
        self.ctx.disable(mgl.CULL_FACE)
        self.fbo.color_mask = ((False,) * 4, (False,) * 4)
        self.shadow_prog["u_mvp"].write(self.mvp.T.astype("f4").tobytes())
        try:
            for m, d in meshes:
                if len(m.faces):
                    vao, vbo, ibo = self._vao(self.shadow_prog, d[:, :3], m.faces, ["in_pos"])
                    vao.render()
                    for o in (vao, vbo, ibo):
                        o.release()
        finally:
            self.fbo.color_mask = ((True,) * 4, (True,) * 4)

    def render(self, meshes: list[Mesh], K, world_from_camera, rig, materials, casters: list[Mesh] = (),
               **kw) -> Buffers:
        """All meshes cast shadows on all (shadow maps first), then a depth-only pass so that
        the shading pass shades each pixel once (the sculpture's layers overdraw heavily).
        ``casters``: meshes that only cast their shadows (not drawn, hiding nothing)."""
        self.begin(K, world_from_camera, rig, materials, **kw)
        for m in casters:
            self.draw(m, shade=False)
        data = [m.interleaved() for m in meshes]
        catcher = [bool(len(m.part)) and bool((self._patterns[np.asarray(m.part, int)] == SHADOW_CATCHER).all())
                   for m in meshes]                     # takes shadows, casts none, hides nothing
        for m, d, c in zip(meshes, data, catcher):
            if not c:
                self.draw(m, shade=False, data=d)
        self._depth_only([(m, d) for m, d, c in zip(meshes, data, catcher) if not c])
        self.ctx.depth_func = "<="
        try:
            for m, d in zip(meshes, data):
                self.draw(m, cast_shadows=False, data=d)
        finally:
            self.ctx.depth_func = "<"
        return self.read()


class NearestTags:
    """Per pixel, two tags of the nearest surface drawn (e.g. a swept sample's time and part),
    accumulated over draws until the next :meth:`begin`: nearest wins, as in :class:`Renderer`.

    ``NearestTags(width, height, ctx)``; ``begin(K, world_from_camera)``; ``draw(vertices (n, 3)
    world m, faces (m, 3), tags (n, 2))`` any number of times; ``read()`` -> (H, W, 2) float32,
    top row first, ``nan`` where nothing is drawn. A face takes the tags of its last vertex.
    One depth test and two float channels: a fraction of a shaded pass, so the growing video can
    tag its new samples every frame."""

    def __init__(self, width: int, height: int, ctx):
        import moderngl
        self.ctx, self.width, self.height = ctx, int(width), int(height)
        self.prog = ctx.program(vertex_shader=shader("tags_vs"), fragment_shader=shader("tags_fs"))
        self.tex = ctx.texture((self.width, self.height), 2, dtype="f4")
        self.fbo = ctx.framebuffer([self.tex], ctx.depth_renderbuffer((self.width, self.height)))
        self._mgl = moderngl

    def begin(self, K: np.ndarray, world_from_camera: np.ndarray, near: float = 0.05, far: float = 100.0) -> None:
        """Clears the tags and sets the camera (OpenCV intrinsics ``K``, ``world_from_camera``)."""
        mvp = projection(K, self.width, self.height, near, far) @ gl_view(world_from_camera)
        self.prog["u_mvp"].write(mvp.T.astype("f4").tobytes())
        self.fbo.clear(float("nan"), float("nan"), 0.0, 0.0, depth=1.0)

    def draw(self, vertices: np.ndarray, faces: np.ndarray, tags: np.ndarray) -> None:
        """Adds a mesh: ``vertices`` (n, 3), ``faces`` (m, 3), ``tags`` (n, 2) per vertex."""
        if len(faces) == 0:
            return
        mgl = self._mgl
        data = np.hstack([np.asarray(vertices, np.float32), np.asarray(tags, np.float32).reshape(-1, 2)])
        vbo = self.ctx.buffer(np.ascontiguousarray(data).tobytes())
        ibo = self.ctx.buffer(np.ascontiguousarray(faces, "i4").tobytes())
        vao = self.ctx.vertex_array(self.prog, [(vbo, "3f 2f", "in_pos", "in_tags")], ibo)
        self.fbo.use()
        self.ctx.viewport = (0, 0, self.width, self.height)
        self.ctx.enable(mgl.DEPTH_TEST)
        self.ctx.disable(mgl.CULL_FACE)
        self.ctx.disable(mgl.BLEND)
        vao.render()
        for o in (vao, vbo, ibo):
            o.release()

    def read(self, box: tuple[int, int, int, int] | None = None) -> np.ndarray:
        """(H, W, 2) float32 tags of the nearest surface, top row first; nan where none; ``box``
        [x0, y0, x1, y1) px (top-down): that crop only."""
        x0, y0, x1, y1 = box or (0, 0, self.width, self.height)
        raw = self.fbo.read((x0, self.height - y1, x1 - x0, y1 - y0), 2, dtype="f4")
        return np.frombuffer(raw, np.float32).reshape(y1 - y0, x1 - x0, 2)[::-1].copy()

    def release(self) -> None:
        for o in (self.fbo, self.tex, self.prog):
            o.release()


# ---- G-buffers and deferred shading (render/preview.py restyles the still from these) ------------
#
# A G-buffer pass draws geometry once and keeps, per pixel, what shading needs: world position,
# camera depth, the interpolated normal, the triangle index and the visibility of each light
# (the same 5x5 PCF lookup as the forward shader). The deferred pass then runs the forward
# fragment shader's material and lighting code on those images, so restyling needs no geometry.



def _deferred_fs() -> str:
    """The forward fragment shader with its inputs read from G-buffer textures and the shadow
    lookup replaced by the cached visibility (fails loudly if the forward shader changes shape)."""
    ins = "in vec3 v_pos; in vec3 v_normal; in vec3 v_color; flat in int v_part; in float v_depth;"
    main = "void main() {"
    call = "shadow_at(i, p, N)"
    forward = shader("forward_fs")
    for s in (ins, main, call):
        if forward.count(s) != 1:
            raise RuntimeError(f"gl.py: the forward shader no longer has exactly one {s!r}; update _deferred_fs")
    fs = forward.replace(ins, "uniform sampler2D t_pos; uniform sampler2D t_nrm; uniform sampler2D t_vis; "
                          "uniform sampler2D t_col;\nvec3 v_pos; vec3 v_normal; vec3 v_color; int v_part; "
                          "float v_depth; vec4 g_vis;")
    fs = fs.replace(main, main + """
    ivec2 ij = ivec2(gl_FragCoord.xy);
    vec4 a = texelFetch(t_pos, ij, 0);
    if (a.w < 0.0) discard;
    v_pos = a.xyz; v_part = int(a.w + 0.5);
    vec4 b = texelFetch(t_nrm, ij, 0);
    v_normal = b.xyz; v_depth = b.w;
    v_color = texelFetch(t_col, ij, 0).rgb;
    g_vis = texelFetch(t_vis, ij, 0);""")
    return fs.replace(call, "g_vis[i]")



@dataclass
class GBuffer:
    """One G-buffer pass, top row first: ``pos`` (H, W, 3) world m, ``depth`` (H, W) camera m
    (inf: empty), ``normal`` (H, W, 3) interpolated (not unit, not flipped), ``face`` (H, W) int32
    index into the drawn face list (-1: empty), ``vis`` (H, W, 3) visibility 0-1 of each light of
    the rig (1 without shadows or past the rig's lights)."""
    pos: np.ndarray
    depth: np.ndarray
    normal: np.ndarray
    face: np.ndarray
    vis: np.ndarray


class GBufferRenderer:
    """G-buffer passes and deferred shading at ``width`` x ``height`` px for one camera.

    ``set_camera(K, world_from_camera)``; ``shadow_maps(geoms, rig)`` fills the light depth maps
    from ``(vertices (n, 3), faces (m, 3))`` pairs; ``gbuffer(vertices, normals, faces, ...)``;
    ``shade(images, rig, materials, ...)`` -> (rgb, alpha) as :class:`Renderer` would give them."""

    def __init__(self, width: int, height: int, ctx=None, device: str = "auto", shadow_size: int = 2048):
        import moderngl
        self.ctx = ctx or create_context(device)
        self.width, self.height = int(width), int(height)
        c = self.ctx
        self.gprog = c.program(vertex_shader=shader("gbuffer_vs"), fragment_shader=shader("gbuffer_fs"))
        self.pprog = c.program(vertex_shader=shader("gbuffer_vs"), fragment_shader=shader("prepass_fs"))
        self.sprog = c.program(vertex_shader=shader("position_vs"), fragment_shader=shader("empty_fs"))
        self.dprog = c.program(vertex_shader=shader("quad_vs"), fragment_shader=_deferred_fs())
        size = (self.width, self.height)
        self.g_tex = [c.texture(size, 4, dtype="f4") for _ in range(3)]
        self.g_depth = c.depth_renderbuffer(size)
        self.g_fbo = c.framebuffer(self.g_tex, self.g_depth)
        self.peel = c.texture(size, 1, dtype="f4")
        self.in_tex = [c.texture(size, 4, dtype="f4") for _ in range(4)]
        for t in self.in_tex + [self.peel]:
            t.filter = (moderngl.NEAREST, moderngl.NEAREST)
        self.out = c.texture(size, 4, dtype="f1")
        self.d_fbo = c.framebuffer([self.out])
        self.shadow = ShadowAtlas(c, shadow_size)
        quad = np.array([[-1, -1], [1, -1], [-1, 1], [1, 1]], "f4")
        self._quad_vbo = c.buffer(quad.tobytes())
        self.quad = c.vertex_array(self.dprog, [(self._quad_vbo, "2f", "in_xy")])
        self._mgl = moderngl
        self.rig = None

    def set_camera(self, K: np.ndarray, world_from_camera: np.ndarray, near: float = 0.05, far: float = 100.0) -> None:
        self.view = gl_view(world_from_camera)
        self.mvp = projection(K, self.width, self.height, near, far) @ self.view
        self.eye = np.asarray(world_from_camera[:3, 3], float)

    _set = staticmethod(set_uniform)

    def _set_rig(self, prog, rig: LightRig) -> None:
        pad = lambda a: np.concatenate([a, np.zeros((3 - len(a),) + a.shape[1:])]) if len(a) < 3 else a  # noqa: E731
        self._set(prog, "u_nlights", len(rig.positions))
        self._set(prog, "u_light_pos", pad(rig.positions))
        self._set(prog, "u_light_col", pad(rig.colours))
        self._set(prog, "u_light_soft", pad(rig.softness))
        self._set(prog, "u_light_vp", np.stack([m.T for m in pad(rig.view_proj)]))

    def _vao(self, prog, arrays: list[np.ndarray], faces: np.ndarray, fmt: str, attrs: list[str]):
        data = np.hstack([np.asarray(a, np.float32).reshape(len(arrays[0]), -1) for a in arrays])
        vbo = self.ctx.buffer(np.ascontiguousarray(data, "f4").tobytes())
        ibo = self.ctx.buffer(np.ascontiguousarray(faces, "i4").tobytes())
        return self.ctx.vertex_array(prog, [(vbo, fmt, *attrs)], ibo), (vbo, ibo)

    def shadow_maps(self, geoms: list[tuple[np.ndarray, np.ndarray]], rig: LightRig) -> None:
        """Clears the light depth maps and draws ``(vertices (n, 3) m world, faces (m, 3))`` into
        them, one map per light of ``rig``."""
        mgl = self._mgl
        self.rig = rig
        self.shadow.clear()
        self.ctx.enable(mgl.DEPTH_TEST)
        self.ctx.disable(mgl.CULL_FACE)
        for v, f in geoms:
            if len(f) == 0:
                continue
            vao, bufs = self._vao(self.sprog, [v], f, "3f", ["in_pos"])
            self.shadow.fbo.use()
            for i, vp in enumerate(rig.view_proj):
                self.ctx.viewport = self.shadow.viewport(i)
                self.sprog["u_mvp"].write(vp.T.astype("f4").tobytes())
                vao.render()
            for o in (vao, *bufs):
                o.release()

    def gbuffer(self, vertices: np.ndarray, normals: np.ndarray, faces: np.ndarray, shadows: bool = True,
                behind: np.ndarray | None = None, at_far: bool = False, box=None, fast: bool = False) -> GBuffer:
        """One G-buffer pass of a mesh (``vertices``, ``normals`` (n, 3), ``faces`` (m, 3)), the
        nearest surface per pixel; with ``behind`` ((H, W) depth, m) only surfaces farther than it
        (depth peeling: the next layer). Light visibility from the current shadow maps (and the
        rig given to :meth:`shadow_maps`) when ``shadows``. ``box``: (y0, y1, x0, x1) px, top row
        first: only that window is drawn and read (the rest comes back empty). ``fast``: the 5x5
        shadow lookup only where its centre and corner taps disagree (soft shadows of large
        occluders come out the same; an occluder thinner than the kernel can be missed)."""
        mgl = self._mgl
        p = self.gprog
        self._set(p, "u_mvp", self.mvp.T)
        self._set(p, "u_view", self.view.T)
        self._set(p, "u_eye", tuple(float(x) for x in self.eye))
        self._set(p, "u_at_far", int(at_far))
        self._set(p, "u_fast", int(fast))
        use_shadows = bool(shadows and self.rig is not None)
        self._set(p, "u_shadows", int(use_shadows))
        if self.rig is not None:
            self._set_rig(p, self.rig)
        else:
            self._set(p, "u_nlights", 0)
        self._set(p, "u_shadow", 0)
        self.shadow.tex.use(location=0)
        self._set(p, "u_peeling", int(behind is not None))
        self._set(p, "u_peel", 3)
        if behind is not None:
            self.peel.write(np.ascontiguousarray(np.nan_to_num(behind[::-1], posinf=1e30), "f4").tobytes())
        self.peel.use(location=3)
        H, W = self.height, self.width
        y0, y1, x0, x1 = box if box is not None else (0, H, 0, W)
        gl_box = (int(x0), int(H - y1), int(x1 - x0), int(y1 - y0))          # x, y (bottom up), w, h
        self.g_fbo.use()
        self.ctx.viewport = (0, 0, W, H)
        self.g_fbo.clear(0, 0, 0, 0, depth=1.0, viewport=gl_box)
        self.ctx.scissor = gl_box
        self.ctx.enable(mgl.DEPTH_TEST)
        self.ctx.disable(mgl.CULL_FACE)
        self.ctx.disable(mgl.BLEND)
        if len(faces):
            # a depth-only pass first, so that the costly pass (shadow lookups) runs once a pixel
            for name, val in (("u_mvp", self.mvp.T), ("u_view", self.view.T), ("u_at_far", int(at_far)),
                              ("u_peeling", int(behind is not None)), ("u_peel", 3)):
                self._set(self.pprog, name, val)
            data = np.hstack([np.asarray(vertices, np.float32), np.asarray(normals, np.float32)])
            vbo = self.ctx.buffer(np.ascontiguousarray(data, "f4").tobytes())
            ibo = self.ctx.buffer(np.ascontiguousarray(faces, "i4").tobytes())
            vbo_p = self.ctx.buffer(np.ascontiguousarray(vertices, "f4").tobytes())   # (padded strides:
            pre = self.ctx.vertex_array(self.pprog, [(vbo_p, "3f", "in_pos")], ibo)   # slow on llvmpipe)
            vao = self.ctx.vertex_array(p, [(vbo, "3f 3f", "in_pos", "in_normal")], ibo)
            self.g_fbo.color_mask = ((False,) * 4,) * 3
            pre.render()
            self.g_fbo.color_mask = ((True,) * 4,) * 3
            self.ctx.depth_func = "<="
            try:
                vao.render()
            finally:
                self.ctx.depth_func = "<"
            for o in (pre, vao, vbo, vbo_p, ibo):
                o.release()
        self.ctx.scissor = None
        h, w = gl_box[3], gl_box[2]
        rd = [np.frombuffer(self.g_fbo.read(viewport=gl_box, components=4, attachment=i, dtype="f4"),
                            np.float32).reshape(h, w, 4)[::-1] for i in range(3)]
        out = GBuffer(np.zeros((H, W, 3), np.float32), np.full((H, W), np.inf, np.float32),
                      np.zeros((H, W, 3), np.float32), np.full((H, W), -1, np.int32), np.ones((H, W, 3), np.float32))
        drawn = rd[0][..., 3] > 0
        win = (slice(y0, y1), slice(x0, x1))
        out.depth[win] = np.where(drawn, rd[0][..., 3], np.inf)
        out.pos[win], out.normal[win], out.vis[win] = rd[0][..., :3], rd[1][..., :3], rd[2][..., :3]
        out.face[win] = np.where(drawn, np.rint(rd[1][..., 3]) - 1, -1)
        return out

    def shade(self, pos: np.ndarray, slot: np.ndarray, normal: np.ndarray, vis: np.ndarray, colour: np.ndarray,
              depth: np.ndarray, rig: LightRig, materials: list[Material], base_colours: list | None = None,
              specular: bool = True, shadows: bool = True) -> tuple[np.ndarray, np.ndarray]:
        """Deferred shading: per-pixel (top row first) world ``pos`` (H, W, 3), material ``slot``
        (H, W) int (-1: nothing), ``normal`` (H, W, 3), ``vis`` (H, W, k) of the lights of ``rig``
        in its order, ``colour`` (H, W, 3) linear (the original-texture material), ``depth``
        (H, W) m -> (rgb (H, W, 3) float32 display sRGB 0-1, alpha (H, W)), exactly as the forward
        shader computes them (0 where ``slot`` < 0)."""
        H, W = self.height, self.width
        p = self.dprog
        a = np.empty((H, W, 4), np.float32)
        a[..., :3], a[..., 3] = pos, slot
        b = np.empty((H, W, 4), np.float32)
        b[..., :3], b[..., 3] = normal, np.where(np.isfinite(depth), depth, 0)
        v = np.ones((H, W, 4), np.float32)
        v[..., :vis.shape[-1]] = vis
        c = np.zeros((H, W, 4), np.float32)
        c[..., :3] = colour
        for i, (t, img) in enumerate(zip(self.in_tex, (a, b, v, c))):
            t.write(np.ascontiguousarray(img[::-1]).tobytes())
            t.use(location=i)
        for i, name in enumerate(("t_pos", "t_nrm", "t_vis", "t_col")):
            self._set(p, name, i)
        self._set(p, "u_eye", tuple(float(x) for x in self.eye))
        self._set_rig(p, rig)
        self._set(p, "u_shadows", int(shadows))
        self._set(p, "u_specular_on", int(specular))
        mats = list(materials) + [materials[-1]] * (MAX_PARTS - len(materials))
        base = [(base_colours[i] if base_colours and i < len(base_colours) and base_colours[i] is not None
                 else m.colour) for i, m in enumerate(mats)]
        self._set(p, "u_base", np.array(base, "f4"))
        if "u_pattern" in p:
            p["u_pattern"].write(np.array([m.pattern for m in mats], "i4").tobytes())
        self._set(p, "u_spec", np.array([m.specular for m in mats], "f4"))
        self._set(p, "u_shin", np.array([m.shininess for m in mats], "f4"))
        self._set(p, "u_alpha", np.array([m.alpha for m in mats], "f4"))
        self.d_fbo.use()
        self.ctx.viewport = (0, 0, W, H)
        self.ctx.disable(self._mgl.DEPTH_TEST)
        self.ctx.disable(self._mgl.BLEND)
        self.d_fbo.clear(0, 0, 0, 0)
        self.quad.render(self._mgl.TRIANGLE_STRIP)
        rgba = np.frombuffer(self.out.read(), np.uint8).reshape(H, W, 4)[::-1]
        return rgba[..., :3].astype(np.float32) / 255, rgba[..., 3].astype(np.float32) / 255

    def release(self) -> None:
        for o in [self.gprog, self.pprog, self.sprog, self.dprog, *self.g_tex, self.g_depth, self.g_fbo, self.peel,
                  *self.in_tex, self.out, self.d_fbo, self.shadow, self._quad_vbo, self.quad]:
            o.release()
