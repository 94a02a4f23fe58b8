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
from functools import partial

import numpy as np

from ..errors import MosculpError
from .materials import Material

MAX_PARTS = 24
SHADOW_CATCHER = 8           # pattern codes beyond the materials'
FLOOR = 9
WALL = 10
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


def vertex_normals(v: np.ndarray, f: np.ndarray) -> np.ndarray:
    """(n, 3) vertices, (m, 3) faces -> (n, 3) unit area-weighted vertex normals."""
    fn = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    n = np.zeros((len(v), 3))
    idx = f.ravel()
    for c in range(3):
        n[:, c] = np.bincount(idx, weights=np.repeat(fn[:, c], 3), minlength=len(v))
    return (n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)).astype(np.float32)


@dataclass
class Mesh:
    """``vertices`` (n, 3) m world; ``faces`` (m, 3); ``part`` (n,) int material slot;
    ``colours`` (n, 3) linear RGB 0-1 for the "original texture" material (or None)."""
    vertices: np.ndarray
    faces: np.ndarray
    part: np.ndarray
    colours: np.ndarray | None = None
    normals: np.ndarray | None = None

    def interleaved(self) -> np.ndarray:
        n = self.normals if self.normals is not None else vertex_normals(self.vertices, self.faces)
        c = self.colours if self.colours is not None else np.full((len(self.vertices), 3), 0.6, np.float32)
        return np.hstack([self.vertices.astype(np.float32), n.astype(np.float32), c.astype(np.float32),
                          self.part.reshape(-1, 1).astype(np.float32)])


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


_VS = """
#version 330
uniform mat4 u_mvp;
uniform mat4 u_view;
uniform int u_pattern[24];
in vec3 in_pos; in vec3 in_normal; in vec3 in_color; in float in_part;
out vec3 v_pos; out vec3 v_normal; out vec3 v_color; flat out int v_part; out float v_depth;
void main() {
    v_pos = in_pos; v_normal = in_normal; v_color = in_color; v_part = int(in_part + 0.5);
    v_depth = -(u_view * vec4(in_pos, 1.0)).z;
    gl_Position = u_mvp * vec4(in_pos, 1.0);
    // a shadow catcher (the estimated floor) sits at the far plane: it takes shadows where
    // nothing else is drawn but never hides the sculpture (a floor estimate can be wrong)
    if (u_pattern[v_part] == 8) gl_Position.z = gl_Position.w * 0.999999;
}
"""

_FS = """
#version 330
uniform vec3 u_eye;
uniform int u_nlights;
uniform vec3 u_light_pos[3];
uniform vec3 u_light_col[3];
uniform float u_light_soft[3];
uniform mat4 u_light_vp[3];
uniform sampler2DShadow u_shadow;      // the lights' depth maps side by side (ShadowAtlas)
uniform int u_shadows;
uniform vec3 u_base[24];
uniform int u_pattern[24];
uniform float u_spec[24];
uniform float u_shin[24];
uniform float u_alpha[24];
uniform int u_specular_on;
in vec3 v_pos; in vec3 v_normal; in vec3 v_color; flat in int v_part; in float v_depth;
layout(location = 0) out vec4 f_color;
layout(location = 1) out vec4 f_info;

float hash(vec3 p) { p = fract(p * 0.3183099 + 0.1); p *= 17.0; return fract(p.x * p.y * p.z * (p.x + p.y + p.z)); }
float noise(vec3 x) {
    vec3 i = floor(x); vec3 f = fract(x); f = f * f * (3.0 - 2.0 * f);
    return mix(mix(mix(hash(i), hash(i + vec3(1,0,0)), f.x), mix(hash(i + vec3(0,1,0)), hash(i + vec3(1,1,0)), f.x), f.y),
               mix(mix(hash(i + vec3(0,0,1)), hash(i + vec3(1,0,1)), f.x), mix(hash(i + vec3(0,1,1)), hash(i + vec3(1,1,1)), f.x), f.y), f.z);
}
float fbm(vec3 p) { float a = 0.5, s = 0.0; for (int i = 0; i < 5; i++) { s += a * noise(p); p *= 2.03; a *= 0.5; } return s; }
vec3 sky(vec3 d) { float t = clamp(d.z * 0.5 + 0.5, 0.0, 1.0); return mix(vec3(0.25, 0.22, 0.2), vec3(0.9, 0.95, 1.0), t)
                   + vec3(3.0) * pow(max(dot(d, normalize(vec3(0.3, -0.4, 0.85))), 0.0), 60.0); }

// one comparison in light i's map at uv (0-1 across that map, clamped to its edge texels)
float shadow_tap(int i, vec2 uv, float z) {
    float h = 0.5 / float(textureSize(u_shadow, 0).y);
    uv = clamp(uv, vec2(h), vec2(1.0 - h));
    return texture(u_shadow, vec3((uv.x + float(i)) / 3.0, uv.y, z));
}
float shadow_at(int i, vec3 p, vec3 n) {
    vec4 q = u_light_vp[i] * vec4(p + n * 0.004, 1.0);
    vec3 c = q.xyz / q.w * 0.5 + 0.5;
    if (c.x < 0.0 || c.x > 1.0 || c.y < 0.0 || c.y > 1.0 || c.z > 1.0) return 1.0;
    float s = 0.0;
    vec2 dt = vec2(u_light_soft[i] / float(textureSize(u_shadow, 0).y));
    for (int x = -2; x <= 2; x++) for (int y = -2; y <= 2; y++)
        s += shadow_tap(i, c.xy + vec2(x, y) * dt, c.z - 0.0015);
    return s / 25.0;
}

void main() {
    int k = v_part;
    int pat = u_pattern[k];
    vec3 p = v_pos;
    vec3 N = normalize(v_normal);
    vec3 V = normalize(u_eye - p);
    if (dot(N, V) < 0.0) N = -N;
    vec3 albedo = u_base[k];
    float spec = u_spec[k], shin = u_shin[k], alpha = u_alpha[k], env = 0.0;
    if (pat == 1) {            // wood: growth rings around the vertical axis, grain along it
        float r = length(p.xy) * 55.0 + fbm(p * vec3(4.0, 4.0, 14.0)) * 5.0;
        float ring = pow(0.5 + 0.5 * sin(r * 6.2832), 3.0);
        albedo *= mix(1.35, 0.55, ring) * (0.9 + 0.2 * noise(p * vec3(300.0, 300.0, 25.0)));
    } else if (pat == 2) {     // marble: turbulent veins
        float t = p.x * 7.0 + p.z * 4.0 + fbm(p * 5.0) * 7.0;
        float vein = pow(1.0 - abs(sin(t * 3.1416)), 10.0);
        albedo = mix(albedo, vec3(0.28, 0.30, 0.34), vein * 0.85) * (0.96 + 0.06 * noise(p * 60.0));
    } else if (pat == 3) {     // leather: pebbled grain bumps the normal
        float g = fbm(p * 220.0);
        vec3 e = vec3(0.002, 0.0, 0.0);
        vec3 grad = vec3(fbm((p + e.xyy) * 220.0) - g, fbm((p + e.yxy) * 220.0) - g, fbm((p + e.yyx) * 220.0) - g);
        N = normalize(N - grad * 2.5);
        albedo *= 0.75 + 0.5 * g;
        spec *= 0.6 + 0.8 * g;
    } else if (pat == 4) {     // tarp: woven coated fabric
        float w = 0.5 + 0.25 * (sin(p.x * 1100.0) + sin((p.y + p.z) * 1100.0));
        albedo *= (0.85 + 0.25 * w) * (0.9 + 0.2 * fbm(p * 20.0));
    } else if (pat == 5) {     // polished metal: mirror of a studio sky
        env = 1.0;
    } else if (pat == 6) {     // glass: Fresnel-weighted reflection, mostly see-through
        float fr = 0.04 + 0.96 * pow(1.0 - max(dot(N, V), 0.0), 5.0);
        alpha = clamp(alpha + fr * 0.6, 0.0, 1.0);
        env = 0.35 + fr;
    } else if (pat == 7) {     // original texture: colours taken from the video
        albedo = v_color;
    } else if (pat == 9) {     // floor: polished light wood boards
        float b = floor(p.x * 6.0);
        albedo *= 0.85 + 0.2 * hash(vec3(b, 1.0, 2.0)) + 0.08 * fbm(p * vec3(2.0, 40.0, 1.0));
    } else if (pat == 10) {    // wall: lightly textured plaster
        albedo *= 0.93 + 0.1 * fbm(p * 12.0);
    }
    vec3 col = albedo * (0.22 + 0.12 * N.z);                    // sky/ground ambient
    float lit = 0.0, total = 0.0;
    for (int i = 0; i < u_nlights; i++) {
        vec3 L = u_light_pos[i] - p; float d = length(L); L /= d;
#ifdef NO_SHADOWS
        float vis = 1.0;
#else
        float vis = u_shadows == 1 ? shadow_at(i, p, N) : 1.0;
#endif
        float ndl = max(dot(N, L), 0.0);
        vec3 H = normalize(L + V);
        float s = u_specular_on == 1 ? spec * pow(max(dot(N, H), 0.0), shin) * (shin + 8.0) / 25.0 : 0.0;
        col += vis * u_light_col[i] * (albedo * ndl * 0.85 + s * ndl);
        lit += vis * length(u_light_col[i]); total += length(u_light_col[i]);
    }
    if (env > 0.0) {
        vec3 R = reflect(-V, N);
        col = mix(col, u_base[k] * sky(R) * (0.5 + 0.5 * lit / max(total, 1e-3)), env * 0.75);
    }
    if (pat == 8) {            // shadow catcher: only the darkening, as opacity
        f_color = vec4(0.0, 0.0, 0.0, 0.55 * (1.0 - lit / max(total, 1e-3)));
        f_info = vec4(v_depth, float(k), 1.0, 0.0);
        return;
    }
    col = col / (1.0 + 0.25 * col);                             // soft shoulder
    f_color = vec4(pow(clamp(col, 0.0, 1.0), vec3(1.0 / 2.2)), alpha);
    f_info = vec4(v_depth, float(k), 1.0, 0.0);
}
"""

_SHADOW_VS = """
#version 330
uniform mat4 u_mvp;
in vec3 in_pos;
void main() { gl_Position = u_mvp * vec4(in_pos, 1.0); }
"""
_SHADOW_FS = """
#version 330
void main() { }
"""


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


_DEPTH_VS = """
#version 330
uniform mat4 u_mvp;
uniform mat4 u_view;
in vec3 in_pos;
out float v_depth;
void main() {
    v_depth = -(u_view * vec4(in_pos, 1.0)).z;
    gl_Position = u_mvp * vec4(in_pos, 1.0);
}
"""
_DEPTH_FS = """
#version 330
in float v_depth;
layout(location = 0) out float f_depth;
void main() { f_depth = v_depth; }
"""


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
        self._progs = {True: c.program(vertex_shader=_VS, fragment_shader=_FS),
                       False: c.program(vertex_shader=_VS, fragment_shader=_FS.replace(
                           "#version 330\n", "#version 330\n#define NO_SHADOWS\n", 1))}
        self.prog = self._progs[True]
        self.shadow_prog = c.program(vertex_shader=_SHADOW_VS, fragment_shader=_SHADOW_FS)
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
            self._dprog = c.program(vertex_shader=_DEPTH_VS, fragment_shader=_DEPTH_FS)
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
              near: float = 0.05, far: float = 100.0, mirror: bool = False) -> None:
        """Clears the buffers and shadow maps and sets camera, lights and the material slots
        (``materials[i]`` for vertices with ``part == i``; ``base_colours[i]`` overrides the
        colour, e.g. the part colour for the plain material)."""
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
        self.shadow.clear()

    def _vao(self, prog, data: np.ndarray, faces: np.ndarray, attrs):
        vbo = self.ctx.buffer(np.ascontiguousarray(data, "f4").tobytes())
        ibo = self.ctx.buffer(np.ascontiguousarray(faces, "i4").tobytes())
        fmt = "3f 3f 3f 1f" if len(attrs) == 4 else "3f"     # (padded strides are 100x slower on llvmpipe)
        return self.ctx.vertex_array(prog, [(vbo, fmt, *attrs)], ibo), vbo, ibo

    def draw(self, mesh: Mesh, cast_shadows: bool = True, shade: bool = True, data=None) -> None:
        """Adds a mesh to the shadow maps (if it casts shadows) and to the frame (if ``shade``)."""
        if len(mesh.faces) == 0:
            return
        mgl = self._moderngl
        data = mesh.interleaved() if data is None else data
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

    def read(self) -> Buffers:
        """The accumulated frame, top row first."""
        rgba = np.frombuffer(self.color.read(), np.uint8).reshape(self.height, self.width, 4)[::-1]
        info = np.frombuffer(self.info.read(), np.float32).reshape(self.height, self.width, 4)[::-1]
        part = np.where(np.isfinite(info[..., 0]), np.rint(info[..., 1]), -1).astype(np.int16)
        return Buffers(rgba[..., :3].astype(np.float32) / 255, rgba[..., 3].astype(np.float32) / 255,
                       np.ascontiguousarray(info[..., 0]), part)

    def render(self, meshes: list[Mesh], K, world_from_camera, rig, materials, **kw) -> Buffers:
        """All meshes cast shadows on all (shadow maps first), then a depth-only pass so that
        the shading pass shades each pixel once (the sculpture's layers overdraw heavily)."""
        self.begin(K, world_from_camera, rig, materials, **kw)
        mgl = self._moderngl
        data = [m.interleaved() for m in meshes]
        catcher = [bool(len(m.part)) and bool((self._patterns[np.asarray(m.part, int)] == SHADOW_CATCHER).all())
                   for m in meshes]                     # takes shadows, casts none, hides nothing
        for m, d, c in zip(meshes, data, catcher):
            if not c:
                self.draw(m, shade=False, data=d)
        self.fbo.use()
        self.ctx.viewport = (0, 0, self.width, self.height)
        self.ctx.enable(mgl.DEPTH_TEST)
        self.ctx.disable(mgl.CULL_FACE)
        self.fbo.color_mask = ((False,) * 4, (False,) * 4)
        self.shadow_prog["u_mvp"].write(self.mvp.T.astype("f4").tobytes())
        for m, d, c in zip(meshes, data, catcher):
            if len(m.faces) and not c:
                vao, vbo, ibo = self._vao(self.shadow_prog, d[:, :3], m.faces, ["in_pos"])
                vao.render()
                for o in (vao, vbo, ibo):
                    o.release()
        self.fbo.color_mask = ((True,) * 4, (True,) * 4)
        self.ctx.depth_func = "<="
        try:
            for m, d in zip(meshes, data):
                self.draw(m, cast_shadows=False, data=d)
        finally:
            self.ctx.depth_func = "<"
        return self.read()


# ---- G-buffers and deferred shading (render/preview.py restyles the still from these) ------------
#
# A G-buffer pass draws geometry once and keeps, per pixel, what shading needs: world position,
# camera depth, the interpolated normal, the triangle index and the visibility of each light
# (the same 5x5 PCF lookup as the forward shader). The deferred pass then runs the forward
# fragment shader's material and lighting code on those images, so restyling needs no geometry.

_GBUF_VS = """
#version 330
uniform mat4 u_mvp;
uniform mat4 u_view;
uniform int u_at_far;
in vec3 in_pos; in vec3 in_normal;
out vec3 v_pos; out vec3 v_normal; out float v_depth;
void main() {
    v_pos = in_pos; v_normal = in_normal;
    v_depth = -(u_view * vec4(in_pos, 1.0)).z;
    gl_Position = u_mvp * vec4(in_pos, 1.0);
    if (u_at_far == 1) gl_Position.z = gl_Position.w * 0.999999;     // as the shadow catcher
}
"""

# the shadow lookup is the forward shader's own functions, so visibilities match it
_SHADOW_AT = _FS[_FS.index("float shadow_tap"):_FS.index("void main()")]

_GBUF_FS = """
#version 330
uniform vec3 u_eye;
uniform int u_nlights;
uniform float u_light_soft[3];
uniform mat4 u_light_vp[3];
uniform sampler2DShadow u_shadow;      // the lights' depth maps side by side (ShadowAtlas)
uniform int u_shadows;
uniform int u_peeling;
uniform int u_fast;
uniform sampler2D u_peel;
in vec3 v_pos; in vec3 v_normal; in float v_depth;
layout(location = 0) out vec4 g_pos;
layout(location = 1) out vec4 g_normal;
layout(location = 2) out vec4 g_vis;
""" + _SHADOW_AT + """
// u_fast: the 5x5 lookup only where the kernel's centre and corners disagree (else their value)
float shadow_fast(int i, vec3 p, vec3 n) {
    vec4 q = u_light_vp[i] * vec4(p + n * 0.004, 1.0);
    vec3 c = q.xyz / q.w * 0.5 + 0.5;
    if (c.x < 0.0 || c.x > 1.0 || c.y < 0.0 || c.y > 1.0 || c.z > 1.0) return 1.0;
    vec2 texel = vec2(u_light_soft[i] / float(textureSize(u_shadow, 0).y));
    float s = 0.0;
    for (int k = 0; k < 5; k++) {
        vec2 o = k == 0 ? vec2(0.0) : vec2(k < 3 ? -2.0 : 2.0, (k % 2 == 1) ? -2.0 : 2.0);
        s += shadow_tap(i, c.xy + o * texel, c.z - 0.0015);
    }
    if (s == 5.0) return 1.0;
    if (s == 0.0) return 0.0;
    return shadow_at(i, p, n);
}
void main() {
    if (u_peeling == 1 && v_depth <= texelFetch(u_peel, ivec2(gl_FragCoord.xy), 0).r + 1e-5) discard;
    vec3 N = normalize(v_normal);
    if (dot(N, normalize(u_eye - v_pos)) < 0.0) N = -N;
    vec3 vis = vec3(1.0);
    for (int i = 0; i < u_nlights; i++)
        if (u_shadows == 1) vis[i] = u_fast == 1 ? shadow_fast(i, v_pos, N) : shadow_at(i, v_pos, N);
    g_pos = vec4(v_pos, v_depth);                           // (cleared to 0: empty)
    g_normal = vec4(v_normal, float(gl_PrimitiveID + 1));
    g_vis = vec4(vis, 1.0);
}
"""


_PREPASS_FS = """
#version 330
uniform int u_peeling;
uniform sampler2D u_peel;
in vec3 v_pos; in vec3 v_normal; in float v_depth;
void main() {
    if (u_peeling == 1 && v_depth <= texelFetch(u_peel, ivec2(gl_FragCoord.xy), 0).r + 1e-5) discard;
}
"""


def _deferred_fs() -> str:
    """The forward fragment shader with its inputs read from G-buffer textures and the shadow
    lookup replaced by the cached visibility (fails loudly if the forward shader changes shape)."""
    ins = "in vec3 v_pos; in vec3 v_normal; in vec3 v_color; flat in int v_part; in float v_depth;"
    main = "void main() {"
    call = "shadow_at(i, p, N)"
    for s in (ins, main, call):
        if _FS.count(s) != 1:
            raise RuntimeError(f"gl.py: the forward shader no longer has exactly one {s!r}; update _deferred_fs")
    fs = _FS.replace(ins, "uniform sampler2D t_pos; uniform sampler2D t_nrm; uniform sampler2D t_vis; "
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


_QUAD_VS = """
#version 330
in vec2 in_xy;
void main() { gl_Position = vec4(in_xy, 0.0, 1.0); }
"""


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
        self.gprog = c.program(vertex_shader=_GBUF_VS, fragment_shader=_GBUF_FS)
        self.pprog = c.program(vertex_shader=_GBUF_VS, fragment_shader=_PREPASS_FS)
        self.sprog = c.program(vertex_shader=_SHADOW_VS, fragment_shader=_SHADOW_FS)
        self.dprog = c.program(vertex_shader=_QUAD_VS, fragment_shader=_deferred_fs())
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
