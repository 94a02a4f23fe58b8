"""The built-in input: a clip of Anny dancing, rendered by the project itself (``mosculp demo``).

The motion is authored here (no data is downloaded): a dancer stepping side to side across a
studio, arms sweeping wide arcs over the head and down, the trunk twisting with the steps.
The body is textured by part (skin, shirt, trousers, shoes) and rendered with the project's
renderer over a room of floor and wall, from a fixed camera with the default intrinsics that
``mosculp fit`` assumes. The known body over time is saved beside the clip
(``demo_truth.npz``, a :class:`~mosculp.body.fit.BodyFit`), so the whole pipeline can be
checked against it.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from .body.fit import BodyFit, Camera
from .body.model import FREE_BONES

SKIN = (0.80, 0.56, 0.42)
CLOTHES = {"torso": (0.70, 0.12, 0.12), "upper_arm": (0.70, 0.12, 0.12), "thigh": (0.12, 0.16, 0.32),
           "shin": (0.12, 0.16, 0.32), "foot": (0.08, 0.08, 0.08)}


def demo_motion(frames: int = 120, fps: float = 30.0) -> tuple[np.ndarray, np.ndarray]:
    """(T, F, 3) anatomical rotation vectors of :data:`FREE_BONES` and (T, 3) root translation in
    the camera frame (m) of the dance. Root rotation: upright, facing the camera, turning
    +-25 degrees with the steps."""
    from scipy.spatial.transform import Rotation as R
    t = np.arange(frames) / fps
    ph = 2 * np.pi * t / 2.0                           # one side-to-side cycle every 2 s
    pose = np.zeros((frames, len(FREE_BONES), 3))
    b = {n: i for i, n in enumerate(FREE_BONES)}
    upright = R.from_rotvec([np.pi / 2, 0, 0])         # model Z up -> camera -y
    yaw = R.from_rotvec(np.stack([np.zeros_like(t), 0.45 * np.sin(ph), np.zeros_like(t)], 1))
    pose[:, b["root"]] = (yaw * upright).as_rotvec()  # facing the camera
    arm = 0.5 + 0.5 * np.sin(ph * 2)                   # arms up and down twice a cycle
    for side, sgn in (("L", 1), ("R", -1)):
        lift = 0.3 + 1.9 * (arm if side == "L" else 1 - arm)
        pose[:, b[f"upperarm01.{side}"], 1] = lift                        # abduction: sweep up sideways
        pose[:, b[f"upperarm01.{side}"], 0] = -0.5 * np.sin(ph + (0 if side == "L" else np.pi))  # forward swing
        pose[:, b[f"lowerarm01.{side}"], 0] = 0.3 + 0.5 * (1 - arm if side == "L" else arm)
        step = np.maximum(0, np.sin(ph + (0 if side == "L" else np.pi)))
        pose[:, b[f"upperleg01.{side}"], 0] = -0.55 * step
        pose[:, b[f"upperleg01.{side}"], 1] = 0.25 * step
        pose[:, b[f"lowerleg01.{side}"], 0] = 1.0 * step
        pose[:, b[f"foot.{side}"], 0] = -0.2 * step
    pose[:, b["spine03"], 2] = 0.2 * np.sin(ph)
    pose[:, b["spine01"], 1] = 0.1 * np.sin(ph)
    pose[:, b["head"], 2] = -0.2 * np.sin(ph)
    trans = np.stack([0.7 * np.sin(ph), 0.12 + 0.03 * np.cos(2 * ph), 4.6 + 0.4 * np.cos(ph)], 1)
    return pose.astype(np.float32), trans.astype(np.float32)


def _vertex_colours(body, parts) -> np.ndarray:
    """(n, 3) linear RGB per vertex of the whole closed body: clothes by part, skin elsewhere."""
    from .sculpture.parts import ATOMIC_NAMES
    whole = parts.part("all")
    face_col = np.zeros((len(whole.faces), 3))
    for k, name in enumerate(ATOMIC_NAMES):
        key = name.split(".")[0]
        face_col[whole.part_id == k] = CLOTHES.get(key, SKIN)
    col = np.zeros((int(whole.faces.max()) + 1, 3))
    for k in range(3):
        col[whole.faces[:, k]] = face_col
    return (col ** 2.2).astype(np.float32)


def make_demo_clip(path, frames: int = 90, width: int = 1280, height: int = 720, fps: float = 30.0,
                   device: str = "auto", body=None) -> Path:
    """Renders the demo dance to ``path`` (mp4) and the known body to ``demo_truth.npz`` beside it."""
    from .body.model import Body

    body = body or Body("cpu")
    cam = Camera.default(width, height)
    wfc = np.eye(4)
    wfc[:3, :3] = [[1, 0, 0], [0, 0, 1], [0, -1, 0]]          # camera y down = world -Z
    pose, trans = demo_motion(frames, fps)
    truth = BodyFit(np.array([0.5, 0.5, 0.5, 0.5, 0.55, 0.5], np.float32), pose, trans,
                    np.zeros((frames, 23, 3), np.float32), np.zeros((frames, 33, 2), np.float32),
                    np.ones(frames, bool), cam, np.array([0, -1.0, 0, 0]), wfc, fps)
    return render_body_clip(truth, path, body, device, align_floor=True)


def render_body_clip(truth: BodyFit, path, body, device: str = "auto", align_floor: bool = False,
                     cameras: tuple[np.ndarray, np.ndarray] | None = None,
                     backdrop: list | None = None) -> Path:
    """Renders a known body over time (a BodyFit: pose, camera-frame translation, camera,
    world_from_camera with the floor at z = 0) textured by part, in a room of floor and wall,
    to ``path`` (mp4); writes the truth to ``demo_truth.npz`` beside it. ``align_floor``
    first lifts the world so the lowest foot over the clip touches the floor.

    A moving camera: ``cameras`` = ((T, 3, 3) K px, (T, 4, 4) world_from_camera) per frame at
    the truth camera's image size (the truth's own camera then places the body and the lights
    only). ``backdrop``: world-frame meshes (slot 0 draws their vertex colours) in place of the
    plain floor and wall."""
    from .render.gl import FLOOR, ID_FLOOR, ID_WALL, MAX_PARTS, WALL, LightRig, Mesh, Renderer
    from .render.materials import MATERIALS, Material
    from .sculpture.parts import PartSet
    from .sculpture.sweep import world_vertices
    from .video import VideoWriter

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    parts = PartSet.from_body(body)
    whole = parts.part("all")
    cam, wfc = truth.camera, truth.world_from_camera.copy()
    V = world_vertices(truth, body, truth.pose, truth.translation, whole.vertices)     # (T, n, 3)
    if align_floor:
        lowest = float(V[..., 2].min())
        wfc[2, 3] -= lowest                                    # the lowest foot touches the floor z = 0
        V[..., 2] -= lowest
        truth.world_from_camera = wfc
        n_up = np.linalg.inv(wfc)[:3, :3] @ np.array([0, 0, 1.0])       # world up in camera axes
        truth.floor = np.r_[n_up, -(n_up @ np.linalg.inv(wfc)[:3, 3])]
    V = whole.close(V)
    colours = _vertex_colours(body, parts)[: V.shape[1]]
    slots = [MATERIALS["original"]] * MAX_PARTS
    slots[ID_FLOOR] = Material((0.50, 0.40, 0.30), FLOOR, 0.3, 60.0)
    slots[ID_WALL] = Material((0.72, 0.74, 0.70), WALL, 0.02, 4.0)
    lo, hi = V.reshape(-1, 3).min(0), V.reshape(-1, 3).max(0)
    centre, radius = (lo + hi) / 2, float(np.linalg.norm(hi - lo) / 2)
    rig = LightRig.around(centre, max(radius, 1.0), wfc, ("left", "top"))
    room = list(backdrop) if backdrop is not None else plain_room(wfc[:3, 3], centre, radius)
    Ks, wfcs = cameras if cameras is not None else (np.repeat(cam.K[None], len(V), 0), np.repeat(wfc[None], len(V), 0))
    r = Renderer(cam.width, cam.height, device)
    try:
        with VideoWriter(path, truth.fps, crf=18) as vw:
            for i in range(len(V)):
                b = r.render([Mesh(V[i], whole.faces, np.zeros(len(V[i])), colours)] + room, Ks[i], wfcs[i], rig,
                             slots, specular=True, shadows=True)
                vw.write((np.clip(b.rgb, 0, 1) * 255).astype(np.uint8))
    finally:
        r.release()
    truth.save(path.with_name("demo_truth.npz"))
    return path


def plain_room(eye: np.ndarray, centre: np.ndarray, radius: float) -> list:
    """The default backdrop: a floor (z = 0) from under the camera ``eye`` to a wall ``radius`` +
    2 m beyond the scene's ``centre`` (world, m), both 60 m wide, as two Meshes of one quad in
    the renderer's floor and wall slots."""
    from .render.gl import ID_FLOOR, ID_WALL
    from .sculpture.mesh import Mesh
    fwd = centre - eye
    fwd[2] = 0
    fwd /= max(np.linalg.norm(fwd), 1e-9)
    side = np.cross(fwd, [0, 0, 1.0])
    back = centre + fwd * (radius + 2.0)
    back[2] = 0
    big = 30.0
    up = np.array([0, 0, 1.0])
    floor = Mesh(np.array([eye - side * big, eye + side * big, back + side * big, back - side * big], np.float32)
                 * [1, 1, 0], np.array([[0, 1, 2], [0, 2, 3]]), np.full(4, ID_FLOOR), normals=np.tile(up, (4, 1)))
    wall = Mesh(np.array([back - side * big, back + side * big, back + side * big + up * 8, back - side * big + up * 8],
                         np.float32), np.array([[0, 1, 2], [0, 2, 3]]), np.full(4, ID_WALL),
                normals=np.tile(-fwd, (4, 1)))
    return [floor, wall]
