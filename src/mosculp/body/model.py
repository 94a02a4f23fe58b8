"""The Anny body model (``anny==0.6.2``) as the 3D fit needs it.

Axes and units are Anny's: metres, Z up, +X = the model's left, the face looks
down -Y. Poses are Anny's ``local-ref`` deltas (rotation of each bone about its
own head in world-aligned axes); only :data:`FREE_BONES` move, fingers, toes,
eyes and the twist bones stay at the reference pose.

What is here:

- :func:`load_anny`: the model, with its cache in a stable folder
  (``$ANNY_CACHE_DIR``, default ``~/.cache/mosculp/anny``), built once per
  machine; the two large intermediate cache files are deleted afterwards (only
  the 51 MB compact file is read again).
- :class:`Body`: pose from per-bone anatomical rotation vectors, the 23 COCO
  keypoints of Anny's regressor **without skinning the 13,718 vertices**
  (keypoints and skinning are linear, so the regressor is contracted with the
  skin weights and blendshapes once; exact to float rounding), bone heads, the
  full mesh when it is wanted, and the second moments that give
  ``sum_v ||V_t,v - V_t+1,v||^2`` over every vertex from bone transforms alone.
"""
from __future__ import annotations

import contextlib
import os
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from ..errors import SetupError
from ..keypoints.skeleton import JOINT

ANNY_VERSION = "0.6.2"

#: The 23 keypoints of ``anny.KeypointsRegressor.coco`` in order, and the
#: BlazePose joint each one is compared with (-1: BlazePose has none).
COCO23 = ("nose", "left_eye", "right_eye", "left_ear", "right_ear", "left_shoulder", "right_shoulder",
          "left_elbow", "right_elbow", "left_wrist", "right_wrist", "left_hip", "right_hip", "left_knee",
          "right_knee", "left_ankle", "right_ankle", "left_big_toe", "right_big_toe", "left_small_toe",
          "right_small_toe", "left_heel", "right_heel")
BLAZEPOSE_OF_COCO23 = np.array(
    [JOINT.get(n, -1) for n in COCO23[:17]]
    + [JOINT["left_foot_index"], JOINT["right_foot_index"], -1, -1, JOINT["left_heel"], JOINT["right_heel"]])
KP = {n: i for i, n in enumerate(COCO23)}

#: Bones that move (Anny labels). The root's rotation is the global orientation.
FREE_BONES = ("root", "spine05", "spine03", "spine01", "neck01", "head",
              "clavicle.L", "upperarm01.L", "lowerarm01.L",
              "clavicle.R", "upperarm01.R", "lowerarm01.R",
              "upperleg01.L", "lowerleg01.L", "foot.L",
              "upperleg01.R", "lowerleg01.R", "foot.R")

# Anatomical limits of each free bone's rotation vector in its anatomical frame
# (radians, components: flexion axis, abduction axis, twist about the bone),
# relative to Anny's reference pose (A-pose, elbows bent 42 deg, legs straight).
# Signs: flexion > 0 bends a knee backwards / an elbow closed / the spine
# forwards; < 0 swings a thigh or an upper arm forwards. Abduction > 0 moves a
# limb away from the midline (mirrored for the right side), for the spine it
# bends towards the model's left. Frames: see Body.anatomical_frames.
LIMITS = {
    "spine05": ((-0.30, 0.50), (-0.30, 0.30), (-0.35, 0.35)),
    "spine03": ((-0.30, 0.50), (-0.30, 0.30), (-0.35, 0.35)),
    "spine01": ((-0.30, 0.50), (-0.30, 0.30), (-0.35, 0.35)),
    "neck01": ((-0.60, 0.70), (-0.45, 0.45), (-0.70, 0.70)),
    "head": ((-0.45, 0.45), (-0.35, 0.35), (-0.50, 0.50)),
    "clavicle": ((-0.35, 0.35), (-0.30, 0.45), (-0.25, 0.25)),
    "upperarm01": ((-3.00, 0.90), (-1.00, 2.40), (-1.40, 1.40)),
    "lowerarm01": ((-0.80, 2.25), (-0.20, 0.20), (-0.60, 0.60)),
    "upperleg01": ((-2.20, 0.50), (-0.50, 1.20), (-0.70, 0.70)),
    "lowerleg01": ((-0.05, 2.50), (-0.12, 0.12), (-0.30, 0.30)),
    "foot": ((-0.70, 0.90), (-0.35, 0.35), (-0.40, 0.40)),
}
# Spread of natural poses around the reference (radians, per component): the
# quadratic part of the pose prior. Hinges and the trunk are stiff, shoulders
# and hips loose.
SPREAD = {
    "spine05": (0.25, 0.15, 0.20), "spine03": (0.25, 0.15, 0.20), "spine01": (0.25, 0.15, 0.20),
    "neck01": (0.35, 0.25, 0.40), "head": (0.30, 0.25, 0.35), "clavicle": (0.15, 0.15, 0.10),
    "upperarm01": (1.00, 0.90, 0.60), "lowerarm01": (1.00, 0.10, 0.30),
    "upperleg01": (0.80, 0.35, 0.30), "lowerleg01": (0.90, 0.06, 0.12), "foot": (0.40, 0.15, 0.20),
}

# Collision spheres for the interpenetration penalty: (bone, child bone,
# fractions along the segment, radius in metres for a 1.625 m body).
SPHERES = {
    "torso": [("spine05", "spine03", (0.0, 0.5), 0.11), ("spine03", "spine01", (0.0, 0.6), 0.11),
              ("neck01", "head", (1.0,), 0.09)],
    "arm.L": [("upperarm01.L", "lowerarm01.L", (0.55, 0.9), 0.045), ("lowerarm01.L", "wrist.L", (0.3, 0.7, 1.0), 0.04)],
    "arm.R": [("upperarm01.R", "lowerarm01.R", (0.55, 0.9), 0.045), ("lowerarm01.R", "wrist.R", (0.3, 0.7, 1.0), 0.04)],
    "leg.L": [("upperleg01.L", "lowerleg01.L", (0.35, 0.7), 0.07), ("lowerleg01.L", "foot.L", (0.3, 0.7, 1.0), 0.05)],
    "leg.R": [("upperleg01.R", "lowerleg01.R", (0.35, 0.7), 0.07), ("lowerleg01.R", "foot.R", (0.3, 0.7, 1.0), 0.05)],
}
COLLIDING = (("arm.L", "torso"), ("arm.R", "torso"), ("leg.L", "leg.R"), ("arm.L", "arm.R"))


def cache_dir() -> Path:
    """Where Anny keeps its built model: ``$ANNY_CACHE_DIR`` or ``~/.cache/mosculp/anny``."""
    d = os.environ.get("ANNY_CACHE_DIR") or str(Path.home() / ".cache" / "mosculp" / "anny")
    os.environ["ANNY_CACHE_DIR"] = d
    return Path(d)


@contextlib.contextmanager
def _quiet(*fds: int):
    """Silence C-level output on these file descriptors (warp prints a CUDA banner on stdout and a
    warning on stderr at import, and module-load lines on stdout): keeps the CLI's output clean."""
    sys.stdout.flush(), sys.stderr.flush()
    saved = [os.dup(fd) for fd in fds]
    try:
        with open(os.devnull, "w") as devnull:
            for fd in fds:
                os.dup2(devnull.fileno(), fd)
            yield
    finally:
        sys.stdout.flush(), sys.stderr.flush()
        for fd, sv in zip(fds, saved):
            os.dup2(sv, fd)
            os.close(sv)


def quiet_stdout():
    """A context manager silencing C-level output on stdout (Anny's forward prints module-load lines)."""
    return _quiet(1)


_MODELS: dict = {}


def load_anny(device: str | torch.device = "cpu", dtype: torch.dtype = torch.float32):
    """The Anny model (``anny.Anny()`` defaults) on ``device`` in ``dtype``, one per process.

    The first call on a machine builds the cache (about 1-2 minutes); later
    processes load it in under a second.
    """
    key = (str(device), dtype)
    if key in _MODELS:
        return _MODELS[key]
    d = cache_dir()
    fresh = not any(d.glob("v*/build_compact_model_data_*.safetensors"))
    if fresh:
        print(f"mosculp: building the Anny body model cache in {d} (once per machine, ~1-2 min)", file=sys.stderr)
    try:
        with _quiet(1, 2):
            import anny
            import anny.paths
            from importlib.metadata import version
            # anny reads $ANNY_CACHE_DIR when it is first imported, which may have happened before
            # cache_dir() set it (Body imports anny first): without this a first run built a second
            # 790 MB cache in ~/.cache/anny, 124 s on taiji
            anny.paths.set_anny_cache_path(d)
            if version("anny") != ANNY_VERSION:
                raise SetupError(f"mosculp needs anny=={ANNY_VERSION}, found {version('anny')}; run: bash install.sh")
            m = anny.Anny()
    except ImportError as e:
        raise SetupError(f"the Anny body model is not installed ({e}); run: bash install.sh") from e
    if fresh:   # only the compact file is read once it exists (docs/anny-findings.md)
        for f in list(d.glob("v*/load_data_*.safetensors")) + list(d.glob("v*/build_model_data_*.safetensors")):
            f.unlink(missing_ok=True)
    m = m.to(device=device, dtype=dtype)
    _fast_kinematics()
    _MODELS[key] = m
    return m


def keypoint_tables(W: torch.Tensor, Wd: torch.Tensor, template: torch.Tensor, blendshapes: torch.Tensor,
                    cache: bool = True) -> tuple[torch.Tensor, torch.Tensor]:
    """The keypoints' linear tables: keypoint regression weights W (K, V), skinning weights Wd
    (V, J), template vertices (V, 3), blendshapes (C, V, 3) -> (A0 (K, J, 4): per keypoint and
    bone, the rest position's weighted sum and the weights' sum; Ab (C, K, J, 3): the
    blendshapes' weighted sums), float64 on W's device. Six einsums over the 13,718 vertices,
    1.5-2 s: kept in :func:`cache_dir` under a hash of every input (and the torch version and
    device), so a later process reads the same numbers back (0.05 s) instead."""
    import hashlib
    h = hashlib.sha1(f"{torch.__version__} {W.device.type}".encode())
    for t in (W, Wd, template, blendshapes):
        h.update(str(tuple(t.shape)).encode() + str(t.dtype).encode())
        h.update(t.detach().cpu().contiguous().numpy().tobytes())
    path = cache_dir() / f"keypoint_tables_{h.hexdigest()[:16]}.npz"
    if cache and path.exists():
        try:
            with np.load(path) as z:
                return torch.from_numpy(z["A0"]).to(W.device), torch.from_numpy(z["Ab"]).to(W.device)
        except (OSError, ValueError, KeyError):        # a broken file: made again below
            pass
    KJ = torch.einsum("kv,vj->kjv", W, Wd)
    tv = template.to(torch.float64)
    A0 = torch.cat([torch.einsum("kjv,vd->kjd", KJ, tv), KJ.sum(-1, keepdim=True)], -1)
    Ab = torch.einsum("kjv,cvd->ckjd", KJ, blendshapes.to(torch.float64))
    if cache:
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            tmp = path.with_name(f"{path.stem}.{os.getpid()}.tmp.npz")
            np.savez(tmp, A0=A0.cpu().numpy(), Ab=Ab.cpu().numpy())
            os.replace(tmp, path)
        except OSError:                                 # a read-only cache: computed each time
            pass
    return A0, Ab


_BODIES: dict = {}


def shared_body(device: str | torch.device = "cpu", dtype: torch.dtype = torch.float32) -> "Body":
    """One :class:`Body` per device and dtype per process: building one costs 0.3-1 s (8 s before
    its keypoint tables were cached, :func:`keypoint_tables`), so a Ray worker fitting several
    windows builds it once."""
    key = (str(device), dtype)
    if key not in _BODIES:
        _BODIES[key] = Body(device, dtype)
    return _BODIES[key]


def _fast_kinematics() -> None:
    """Anny 0.6.2 multiplies the 4x4s of its kinematic chain by broadcasting and summing;
    ``torch.matmul`` gives bit-identical results (tests/test_body.py) in 60% of the time
    (fit_speed.py). Patched once, on anny's private helpers (anny is pinned)."""
    import anny.utils.kinematics as kin
    if getattr(kin, "_mosculp_fast", False):
        return
    kin._mosculp_orig = (kin._mm, kin._apply)
    kin._mm = lambda a, b: torch.matmul(a, b)
    kin._apply = lambda r, v: torch.matmul(r, v[..., None])[..., 0]
    kin._mosculp_fast = True


def rotvec_to_rotmat(r: torch.Tensor) -> torch.Tensor:
    """(..., 3) rotation vectors (rad) -> (..., 3, 3) matrices (Rodrigues, smooth at 0)."""
    theta2 = (r * r).sum(-1, keepdim=True)[..., None]
    theta = torch.sqrt(theta2 + 1e-12)
    small = theta2 < 1e-8
    a = torch.where(small, 1 - theta2 / 6, torch.sin(theta) / theta)
    b = torch.where(small, 0.5 - theta2 / 24, (1 - torch.cos(theta)) / (theta2 + 1e-12))
    x, y, z = r.unbind(-1)
    zero = torch.zeros_like(x)
    K = torch.stack([zero, -z, y, z, zero, -x, -y, x, zero], -1).reshape(*r.shape[:-1], 3, 3)
    eye = torch.eye(3, dtype=r.dtype, device=r.device)
    return eye + a * K + b * (K @ K)


def rotmat_to_rotvec(R: np.ndarray) -> np.ndarray:
    """(..., 3, 3) -> (..., 3) rotation vectors (numpy, via scipy)."""
    from scipy.spatial.transform import Rotation
    return Rotation.from_matrix(R.reshape(-1, 3, 3)).as_rotvec().reshape(*R.shape[:-2], 3)


def _kind(label: str) -> str:
    return label.split(".")[0]


@dataclass
class PoseOut:
    """What :meth:`Body.forward` returns for a batch of B bodies (model axes, metres).

    - ``keypoints``: (B, 23, 3) COCO-23 keypoints; ``heads``: (B, 104, 3) bone heads;
    - ``free``: (B, F, 3, 4) N_f of each free bone (:meth:`Body.posed_transforms`): every
      bone's skinning transform is that of its nearest free ancestor times its rest transform;
    - ``transforms`` (computed when asked): (B, 104, 3, 4) skinning transforms T_j (x_posed =
      T_j [x_rest; 1]), without the global translation.
    """
    keypoints: torch.Tensor
    heads: torch.Tensor
    free: torch.Tensor | None = None
    rest: torch.Tensor | None = None        # (Bp, 104, 4, 4) rest-pose skinning transforms
    ancestor: torch.Tensor | None = None    # (104,) index into the free bones

    @property
    def transforms(self) -> torch.Tensor:
        return self.free[:, self.ancestor] @ self.rest


class Body:
    """Anny restricted to what the fit moves, with fast keypoints.

    Parameters of a batch of B bodies:

    - ``pose``: (B, F, 3) rotation vectors of :data:`FREE_BONES` (rad). Entry 0
      (root) is in world axes; the others in each bone's anatomical frame
      (flexion, abduction, twist), see :data:`LIMITS`.
    - ``phenotype``: (B, 6) or (1, 6) Anny phenotypes in [0, 1] (gender, age,
      muscle, weight, height, proportions).
    - ``translation``: added by the caller; nothing here translates.
    """

    def __init__(self, device: str | torch.device = "cpu", dtype: torch.dtype = torch.float32):
        import anny
        from anny.skinning.skinning import apply_linear_blendshape
        import roma

        self._roma, self._blend = roma, apply_linear_blendshape
        self.device, self.dtype = torch.device(device), dtype
        m = self.m = load_anny(device, dtype)
        kr = anny.KeypointsRegressor.coco(m)
        assert tuple(kr.labels) == COCO23, kr.labels
        self.labels = list(m.bone_labels)
        self.parents = list(m.bone_parents)
        self.free = torch.tensor([self.labels.index(b) for b in FREE_BONES], device=self.device)
        free = self.free.tolist()

        def free_ancestor(j):                  # the bone itself when it is free; -1 above the root
            while j >= 0 and j not in free:
                j = self.parents[j]
            return free.index(j) if j >= 0 else -1
        self._anc = torch.tensor([free_ancestor(j) for j in range(m.bone_count)], device=self.device)
        self._free_parent = [free_ancestor(self.parents[f]) if self.parents[f] >= 0 else -1 for f in free]
        assert (self._anc >= 0).all() and all(p < k for k, p in enumerate(self._free_parent))
        n = m.bone_count
        with torch.no_grad():
            W = kr.regression_weights.to(device=self.device, dtype=torch.float64)        # (K, V)
            Wd = torch.zeros(m.template_vertices.shape[0], n, dtype=torch.float64, device=self.device)
            Wd.scatter_add_(1, m.vertex_bone_indices, m.vertex_bone_weights.to(torch.float64))
            A0, Ab = keypoint_tables(W, Wd, m.template_vertices, m.blendshapes)
            self.kp_bones = (A0[..., 3].abs() > 0).any(0).nonzero().squeeze(1)
            self._kp_group = torch.nn.functional.one_hot(self._anc[self.kp_bones], len(FREE_BONES)).to(dtype)
            self.A0 = A0[:, self.kp_bones].to(dtype)                                     # (K, Jk, 4)
            self.Ab = Ab[:, :, self.kp_bones].to(dtype)                                  # (C, K, Jk, 3)
            self.skin_dense = Wd                                                         # (V, 104) float64
            self.skin_bones = (Wd > 0).any(0).nonzero().squeeze(1)
            self._skin_group = torch.nn.functional.one_hot(self._anc[self.skin_bones], len(FREE_BONES)).to(dtype)
            self._frames = self._anatomical_frames().to(dtype)                           # (F, 3, 3)
        self.lo, self.hi, self.spread = self._limit_tables()
        self._spheres = self._sphere_table()

    # --- parameters -> Anny pose -------------------------------------------------
    @property
    def anatomical_frames(self) -> torch.Tensor:
        """(F, 3, 3) each free bone's anatomical frame, columns = its flexion, abduction and twist
        axes in world axes at the reference pose (the root's: identity), in the body's dtype.
        ``world rotvec = frame @ anatomical rotvec`` (:meth:`world_rotvecs`)."""
        return self._frames

    def _anatomical_frames(self) -> torch.Tensor:
        """(F, 3, 3): columns = the flexion, abduction and twist axes (world, reference pose).

        Right-side frames are the mirror images (-M F_L, M = diag(-1, 1, 1)) of
        the left ones, so equal parameters give mirror-symmetric poses.
        """
        m = self.m
        P = torch.eye(4, dtype=m.dtype, device=self.device).repeat(1, m.bone_count, 1, 1)
        ph = torch.full((1, 6), 0.5, dtype=m.dtype, device=self.device)
        with quiet_stdout():
            out = m(pose_parameters=P, phenotype_kwargs=ph)
        heads = out["bone_poses"][0, :, :3, 3].to(torch.float64)
        L = self.labels

        def h(b):
            return heads[L.index(b)]

        def frame(flex, twist):
            t = twist / twist.norm()
            f = flex - (flex @ t) * t
            f = f / f.norm()
            return torch.stack([f, torch.linalg.cross(t, f), t], 1)

        X = torch.tensor([1.0, 0, 0], dtype=torch.float64, device=self.device)
        Z = torch.tensor([0, 0, 1.0], dtype=torch.float64, device=self.device)
        left = {
            "spine05": frame(X, Z), "spine03": frame(X, Z), "spine01": frame(X, Z),
            "neck01": frame(X, Z), "head": frame(X, Z),
            "clavicle.L": frame(Z, h("upperarm01.L") - h("clavicle.L")),
            "upperarm01.L": frame(X, h("lowerarm01.L") - h("upperarm01.L")),
            "lowerarm01.L": frame(torch.linalg.cross(h("lowerarm01.L") - h("upperarm01.L"),
                                                     h("wrist.L") - h("lowerarm01.L")),
                                  h("wrist.L") - h("lowerarm01.L")),
            "upperleg01.L": frame(X, h("lowerleg01.L") - h("upperleg01.L")),
            "lowerleg01.L": frame(X, h("foot.L") - h("lowerleg01.L")),
            "foot.L": frame(X, torch.stack([h(f"toe{i}-1.L") for i in range(1, 6)]).mean(0) - h("foot.L")),
        }
        # Abduction must move a left limb towards +X (away from the midline).
        for b in ("upperarm01.L", "upperleg01.L", "clavicle.L"):
            F = left[b]
            probe = rotvec_to_rotmat((F[:, 1] * 0.3)[None].float()).double()[0] @ F[:, 2]
            if probe[0] < F[0, 2]:
                left[b] = torch.stack([F[:, 0], -F[:, 1], F[:, 2]], 1)
        Mr = torch.diag(torch.tensor([-1.0, 1, 1], dtype=torch.float64, device=self.device))
        frames = []
        for b in FREE_BONES:
            if b == "root":
                frames.append(torch.eye(3, dtype=torch.float64, device=self.device))
            elif b.endswith(".R"):
                frames.append(-Mr @ left[b[:-2] + ".L"])
            else:
                frames.append(left[b])
        return torch.stack(frames)

    def _limit_tables(self):
        lo, hi, sp = [], [], []
        for b in FREE_BONES:
            if b == "root":
                lo.append((-1e9,) * 3), hi.append((1e9,) * 3), sp.append((1e9,) * 3)
                continue
            lim = LIMITS[_kind(b)]
            lo.append(tuple(a for a, _ in lim)), hi.append(tuple(z for _, z in lim)), sp.append(SPREAD[_kind(b)])
        t = lambda x: torch.tensor(x, dtype=self.dtype, device=self.device)  # noqa: E731
        return t(lo), t(hi), t(sp)

    def _sphere_table(self):
        parts = {}
        for part, segs in SPHERES.items():
            a, b, f, r = [], [], [], []
            for bone, child, fracs, rad in segs:
                for x in fracs:
                    a.append(self.labels.index(bone)), b.append(self.labels.index(child)), f.append(x), r.append(rad)
            parts[part] = (torch.tensor(a, device=self.device), torch.tensor(b, device=self.device),
                           torch.tensor(f, dtype=self.dtype, device=self.device),
                           torch.tensor(r, dtype=self.dtype, device=self.device))
        return parts

    def world_rotvecs(self, pose: torch.Tensor) -> torch.Tensor:
        """(B, F, 3) anatomical rotation vectors -> (B, F, 3) world-aligned ones (local-ref)."""
        return torch.einsum("fij,bfj->bfi", self._frames, pose)

    def deltas(self, pose: torch.Tensor) -> torch.Tensor:
        """(B, F, 3) parameters -> (B, 104, 4, 4) Anny local-ref deltas (no translation)."""
        B = pose.shape[0]
        R = rotvec_to_rotmat(self.world_rotvecs(pose))                                  # (B, F, 3, 3)
        eye = torch.eye(4, dtype=self.dtype, device=self.device)
        D = eye.repeat(B, self.m.bone_count, 1, 1)
        Rf = torch.cat([torch.cat([R, torch.zeros_like(R[..., :1])], -1),
                        eye[3:].expand(B, len(FREE_BONES), 1, 4)], -2)
        return D.index_copy(1, self.free, Rf)

    def coefficients(self, phenotype: torch.Tensor) -> torch.Tensor:
        """(B, 6) phenotypes -> (B, 136) blendshape coefficients (Anny private API; anny pinned)."""
        z = phenotype.new_zeros(len(phenotype), 0)
        return self.m._get_phenotype_blendshape_coefficients(phenotype, z, z)

    def rest_bones(self, coeffs: torch.Tensor) -> torch.Tensor:
        """(B, 136) coefficients -> (B, 104, 4, 4) rest bone poses (no vertices needed)."""
        m = self.m
        heads = self._blend(m.template_bone_heads, m.bone_heads_blendshapes, coeffs)
        M = m.bone_template_orientation_matrices[None] + torch.einsum("ba,akij->bkij", coeffs,
                                                                      m.bone_orientation_blendshapes)
        return self._roma.Rigid(linear=self._roma.special_procrustes(M), translation=heads).to_homogeneous()

    def stature(self, phenotype: torch.Tensor) -> torch.Tensor:
        """(B, 6) phenotypes -> (B,) head-to-heel bone span (m) of the rest skeleton (a height proxy)."""
        heads = self._blend(self.m.template_bone_heads, self.m.bone_heads_blendshapes, self.coefficients(phenotype))
        L = self.labels
        feet = (heads[:, L.index("foot.L"), 2] + heads[:, L.index("foot.R"), 2]) / 2
        return heads[:, L.index("head"), 2] - feet

    def rest_transforms(self, phenotype_coeffs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(Bp, 136) coefficients -> Anny's rest-pose skinning transforms and bone poses
        (Bp, 104, 4, 4) each (one pass of its chain with no deltas)."""
        eye = torch.eye(4, dtype=phenotype_coeffs.dtype, device=phenotype_coeffs.device)
        P = self.rest_bones(phenotype_coeffs)
        return self.m.get_bone_transforms(eye.expand(P.shape[0], P.shape[1], 4, 4), P)

    def posed_transforms(self, pose: torch.Tensor, W0: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(B, F, 3) parameters, (Bp, 104, 4, 4) rest bone poses of the chain (Bp = 1 or B) ->
        (B, F, 3, 4) N_f of the free bones and (B, 104, 3) posed bone heads, equal to Anny's
        local-ref forward kinematics (``get_bone_transforms``; tests/test_body.py) over the free
        bones only.

        Anny's chain is W_c = W_p K_c(D_c), with K_c(D) = K_c(I) [U_c^T D U_c | 0] (U: reference
        orientations). A bone that does not move (D = I) therefore keeps its rest pose relative
        to its nearest free ancestor f: W_c = N_f W_c^rest with N_f = W_f (W_f^rest)^-1, and
        N_f = N_pf [Q_f | w_f - Q_f w_f], Q_f = O_f U_f^T D_f U_f O_f^T, where [O_f | w_f] =
        W_f^rest. So the chain is 18 rigid products instead of 104 levels of 4x4s, and every
        skinning transform is T_c = W_c P_c^-1 = N_anc(c) T_c^rest.
        """
        Uf = self.m.reference_bone_orientations[self.free]                              # (F, 3, 3)
        G = Uf.transpose(-1, -2) @ rotvec_to_rotmat(self.world_rotvecs(pose)) @ Uf     # (B, F, 3, 3)
        O, w = W0[:, self.free, :3, :3], W0[:, self.free, :3, 3]
        Q = O @ G @ O.transpose(-1, -2)
        q = w - (Q @ w[..., None])[..., 0]
        Rs, ts = [], []
        for k, pk in enumerate(self._free_parent):
            if pk < 0:
                Rs.append(Q[:, k]), ts.append(q[:, k])
            else:
                Rs.append(Rs[pk] @ Q[:, k]), ts.append(ts[pk] + (Rs[pk] @ q[:, k, :, None])[..., 0])
        R, t = torch.stack(Rs, 1), torch.stack(ts, 1)                                  # (B, F, 3, 3), (B, F, 3)
        heads = (R[:, self._anc] @ W0[:, :, :3, 3, None])[..., 0] + t[:, self._anc]
        return torch.cat([R, t[..., None]], -1), heads

    def forward(self, pose: torch.Tensor, phenotype: torch.Tensor) -> PoseOut:
        """Keypoints, bone heads and skinning transforms of B bodies (see :class:`PoseOut`)."""
        c = self.coefficients(phenotype)
        T0, W0 = self.rest_transforms(c)
        N, heads = self.posed_transforms(pose, W0)
        Axyz = self.A0[None, ..., :3] + torch.einsum("bc,ckjd->bkjd", c, self.Ab)
        A = torch.cat([Axyz, self.A0[None, ..., 3:].expand(len(c), -1, -1, -1)], -1)   # (Bp, K, Jk, 4)
        # keypoint k = sum_j T_j A_kj = sum_f N_f (sum_{j of f} T_j^rest A_kj)
        C = torch.einsum("bjde,bkje->bkjd", T0[:, self.kp_bones], A)
        kp = torch.einsum("bfde,bkfe->bkd", N, torch.einsum("bkjd,jf->bkfd", C, self._kp_group))
        return PoseOut(kp, heads, N, T0, self._anc)

    def vertices(self, pose: torch.Tensor, phenotype: torch.Tensor) -> torch.Tensor:
        """(B, 13718, 3) skinned mesh vertices (full Anny forward; no translation)."""
        with quiet_stdout():
            out = self.m(pose_parameters=self.deltas(pose), phenotype_kwargs=phenotype)
        return out["vertices"]

    def rest_vertices(self, phenotype: torch.Tensor) -> torch.Tensor:
        """(1, 13718, 3) rest-pose vertices of one phenotype (1, 6)."""
        return self.m.get_rest_vertices(self.coefficients(phenotype))

    # --- priors -------------------------------------------------------------------
    def pose_prior(self, pose: torch.Tensor) -> torch.Tensor:
        """(B, F, 3) -> (B,) pose prior: natural-pose quadratic + anatomical limits.

        ``sum((r / spread)^2) + 100 * sum(relu(r - hi)^2 + relu(lo - r)^2) / 0.1^2``
        over the non-root bones: leaving a limit by 0.1 rad costs 100, as much
        as a pose 10 spreads from the reference.
        """
        r = pose[:, 1:]
        natural = ((r / self.spread[1:]) ** 2).sum((1, 2))
        out = torch.relu(r - self.hi[1:]) + torch.relu(self.lo[1:] - r)
        return natural + 1e4 * (out ** 2).sum((1, 2))

    def sphere_centres(self, heads: torch.Tensor, height: torch.Tensor | float = 1.625):
        """Collision spheres per part: {part: ((B, S, 3) centres, (S,) or (B, S) radii)}."""
        out = {}
        for part, (a, b, f, r) in self._spheres.items():
            c = heads[:, a] + f[:, None] * (heads[:, b] - heads[:, a])
            out[part] = (c, r * (height / 1.625 if not torch.is_tensor(height) else (height / 1.625)[..., None]))
        return out

    def interpenetration(self, heads: torch.Tensor, height: torch.Tensor | float = 1.625) -> torch.Tensor:
        """(B, 104, 3) bone heads -> (B,) sum of squared sphere overlaps (m^2) between
        the part pairs of :data:`COLLIDING`, divided by (1 cm)^2."""
        s = self.sphere_centres(heads, height)
        total = heads.new_zeros(heads.shape[0])
        for p, q in COLLIDING:
            (ca, ra), (cb, rb) = s[p], s[q]
            d = torch.sqrt(((ca[:, :, None] - cb[:, None]) ** 2).sum(-1) + 1e-12)
            rr = ra[..., :, None] + rb[..., None, :]
            total = total + (torch.relu(rr - d) ** 2).sum((1, 2))
        return total / 1e-4

    # --- L_local over every vertex from bone transforms ---------------------------
    def vertex_moments(self, phenotype: torch.Tensor) -> torch.Tensor:
        """(4J, 4J) matrix M with ``sum_v ||sum_j w_vj (T_j - S_j) xbar_v||^2 =
        sum_jk tr(dT_j M_jk dT_k^T)`` for the skinned bones J (:attr:`skin_bones`),
        xbar_v = rest vertex of ``phenotype`` (1, 6) in homogeneous coordinates."""
        with torch.no_grad():
            x = self.rest_vertices(phenotype)[0].to(torch.float64)
            xb = torch.cat([x, torch.ones_like(x[:, :1])], 1)                            # (V, 4)
            w = self.skin_dense[:, self.skin_bones]                                      # (V, J)
            Y = (w[:, :, None] * xb[:, None, :]).reshape(len(x), -1)                     # (V, 4J)
            return (Y.T @ Y).to(self.dtype)

    def local_vertex_loss(self, out: PoseOut, moments: torch.Tensor) -> torch.Tensor:
        """:class:`PoseOut` of B bodies of one shape, (4J, 4J) :meth:`vertex_moments` -> (B-1,)
        ``||V(theta_t) - V(theta_t+1)||_F^2`` (m^2), every vertex.

        With T_j = N_f(j) T_j^rest (:meth:`posed_transforms`) the sum over the skinned bones'
        dT_j M_jk dT_k^T is one over the free bones' dN_f G_fg dN_g^T, G_fg = sum over the bones
        j of f and k of g of T_j^rest M_jk T_k^rest^T: (4F)^2 per frame instead of (4J)^2."""
        assert out.rest.shape[0] == 1, "one body shape for the clip"
        T0 = out.rest[0, self.skin_bones]                                                # (J, 4, 4)
        J, F = len(T0), out.free.shape[1]
        Z = torch.einsum("jab,jbkc,kdc->jakd", T0, moments.reshape(J, 4, J, 4), T0)
        G = torch.einsum("jf,jakd,kg->fagd", self._skin_group, Z, self._skin_group).reshape(4 * F, 4 * F)
        dN = out.free[1:] - out.free[:-1]                                                # (B-1, F, 3, 4)
        X = dN.permute(0, 2, 1, 3).reshape(dN.shape[0], 3, -1)                           # (B-1, 3, 4F)
        return ((X @ G) * X).sum((1, 2))


def height_of(body: Body, phenotype: torch.Tensor) -> torch.Tensor:
    """Standing height (m) of the rest mesh of (1, 6) phenotypes."""
    v = body.rest_vertices(phenotype)
    return v[..., 2].amax(-1) - v[..., 2].amin(-1)




if __name__ == "__main__":   # python -m mosculp.body.model: build (or check) the caches
    import time as _time
    _t = _time.perf_counter()
    Body("cpu")                 # Anny's built model, then the keypoint tables (keypoint_tables)
    print(f"Anny body model ready ({cache_dir()}, {_time.perf_counter() - _t:.1f} s)", file=sys.stderr)
