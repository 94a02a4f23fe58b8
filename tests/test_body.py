"""The 3D body fit: loss terms by hand, the fast paths against Anny's own forward,
the flip heuristic on a constructed side view, and the fit on a real clip."""
import json
import math
import subprocess
import sys

import numpy as np
import pytest
import torch

from mosculp.body import fit as F
from mosculp.body.model import COCO23, FREE_BONES, KP, SPHERES, COLLIDING
from mosculp.keypoints.skeleton import JOINT
from mosculp.keypoints.temporal import Track

from conftest import shared


def test_geman_mcclure_and_data_term_by_hand():
    r = torch.tensor([[3.0, 4.0]])                       # |r| = 5
    assert F.geman_mcclure(r, 5.0).item() == pytest.approx(25 * 25 / (25 + 25))
    proj = torch.tensor([[[10.0, 0.0], [0.0, 0.0]]])
    tgt = torch.tensor([[[4.0, 8.0], [0.0, 0.0]]])        # residual (6, -8): |r| = 10; scale 2 -> 5
    w = torch.tensor([[0.5, 1.0]])
    assert F.data_term(proj, tgt, w, 5.0, 2.0).item() == pytest.approx(0.5 * 12.5)


def test_shape_global_and_rotation_terms_by_hand():
    ph = torch.tensor([[0.75, 0.6, 0.5, 0.5, 0.4, 0.5]])
    assert F.shape_prior(ph).item() == pytest.approx(1.0 + 1.0 + 1.0)
    tr = torch.tensor([[0.0, 0, 3], [0.1, 0, 3], [0.1, 0.2, 3.2]])
    assert F.global_term(tr).numpy() == pytest.approx([0.01, 0.08])
    pose = torch.zeros(2, 2, 3)
    pose[1, 0, 0] = math.pi / 2                           # cos 1 -> 0, sin 0 -> 1: 1 + 1
    pose[1, 1, 2] = math.pi                               # cos 1 -> -1: 4, sin 0 -> 0
    assert F.rotation_term(pose).item() == pytest.approx(2.0 + 4.0, abs=1e-6)


def test_pose_prior_by_hand_and_anatomical_limits(body):
    p = torch.zeros(1, len(FREE_BONES), 3)
    assert body.pose_prior(p).item() == 0
    knee = FREE_BONES.index("lowerleg01.L")
    p[0, knee, 0] = 0.45                                  # flexion within limits: (0.45 / 0.9)^2
    assert body.pose_prior(p).item() == pytest.approx(0.25, rel=1e-5)
    p[0, knee, 0] = -0.45                                 # hyperextension: 0.4 rad past the limit
    assert body.pose_prior(p).item() == pytest.approx(0.25 + 1e4 * 0.4 ** 2, rel=1e-5)
    # the signs mean what the table says: knee flexion sends the ankle backwards (+Y), elbow flexion
    # brings the wrist up, hip flexion sends the knee forwards (-Y)
    ph = torch.full((1, 6), 0.5)

    def moved(bone, comp, ang, kp):
        q = torch.zeros(1, len(FREE_BONES), 3)
        q[0, FREE_BONES.index(bone), comp] = ang
        return (body.forward(q, ph).keypoints - body.forward(torch.zeros_like(q), ph).keypoints)[0, KP[kp]]
    assert moved("lowerleg01.R", 0, 1.0, "right_ankle")[1] > 0.2
    assert moved("lowerarm01.L", 0, 1.0, "left_wrist")[2] > 0.1
    assert moved("upperleg01.L", 0, -1.0, "left_knee")[1] < -0.2
    assert moved("upperleg01.R", 1, 0.5, "right_ankle")[0] < -0.2        # abduction: away from the midline


def test_fast_keypoints_bone_heads_and_transforms_equal_annys_full_forward(body):
    """Equal in float64 (to rounding); in float32 ours stays within 1e-6 m of that. (Anny's own
    float32 forward is the less exact one: 1.2e-5 m at the right ear on one machine.)"""
    import anny
    from mosculp.body.model import Body
    b64 = Body("cpu", torch.float64)
    torch.manual_seed(0)
    pose = torch.randn(3, len(FREE_BONES), 3).double() * 0.3
    ph = torch.rand(3, 6).double()
    o = b64.forward(pose, ph)
    out = b64.m(pose_parameters=b64.deltas(pose), phenotype_kwargs=ph)
    kp = anny.KeypointsRegressor.coco(b64.m)(out)
    assert (kp - o.keypoints).abs().max().item() < 1e-9
    assert (out["bone_poses"][..., :3, 3] - o.heads).abs().max().item() < 1e-9
    T, _ = b64.m.get_bone_transforms(b64.deltas(pose), b64.rest_bones(b64.coefficients(ph)))   # Anny's chain
    assert (T[..., :3, :] - o.transforms).abs().max().item() < 1e-9
    o32 = body.forward(pose.float(), ph.float())
    assert (o32.keypoints.double() - o.keypoints).abs().max().item() < 1e-6
    assert (o32.heads.double() - o.heads).abs().max().item() < 1e-6
    assert tuple(COCO23) == tuple(anny.KeypointsRegressor.coco(body.m).labels)


def test_local_vertex_term_equals_the_sum_over_every_skinned_vertex(body):
    torch.manual_seed(1)
    pose = torch.randn(4, len(FREE_BONES), 3) * 0.3
    ph = torch.full((1, 6), 0.5)
    M = body.vertex_moments(ph)
    got = body.local_vertex_loss(body.forward(pose, ph), M)
    V = body.vertices(pose, ph.expand(4, 6)).double()
    ref = ((V[1:] - V[:-1]) ** 2).sum((1, 2))
    assert got.double().numpy() == pytest.approx(ref.numpy(), rel=1e-3)


def test_interpenetration_by_hand_when_all_spheres_coincide(body):
    heads = torch.zeros(1, len(body.labels), 3)
    radii = {p: [r for _, _, fr, r in segs for _ in fr] for p, segs in SPHERES.items()}
    ref = sum((ra + rb) ** 2 for p, q in COLLIDING for ra in radii[p] for rb in radii[q]) / 1e-4
    assert body.interpenetration(heads).item() == pytest.approx(ref, rel=1e-4)
    # the reference pose does not collide; an arm swung through the chest does
    ph = torch.full((1, 6), 0.5)
    p = torch.zeros(1, len(FREE_BONES), 3)
    assert body.interpenetration(body.forward(p, ph).heads).item() == 0
    p[0, FREE_BONES.index("upperarm01.L"), 1] = -1.0     # arm adducted into the side of the trunk
    assert body.interpenetration(body.forward(p, ph).heads).item() > 10


def _side_view_track(body, frames=6):
    """An Anny body seen from its left side (profile), knees and hips bent, 1280x720."""
    from scipy.spatial.transform import Rotation
    cam = F.Camera.default(1280, 720)
    T = frames
    pose = torch.zeros(T, len(FREE_BONES), 3)
    facing_right = Rotation.from_rotvec([0, -math.pi / 2, 0]) * Rotation.from_rotvec(F.FACING)
    pose[:, 0] = torch.tensor(facing_right.as_rotvec(), dtype=torch.float32)
    for t in range(T):
        k = 0.1 * t
        for s in (".L", ".R"):
            pose[t, FREE_BONES.index("lowerleg01" + s), 0] = 0.9 + k
            pose[t, FREE_BONES.index("upperleg01" + s), 0] = -0.7 - k
            pose[t, FREE_BONES.index("lowerarm01" + s), 0] = 1.0
    with torch.no_grad():
        X = body.forward(pose, torch.full((1, 6), 0.5)).keypoints + torch.tensor([0.0, 0.1, 4.0])
        uv = cam.project(X).numpy()
    kp = np.full((T, 33, 2), np.nan, np.float32)
    conf = np.zeros((T, 33), np.float32)
    for i, n in enumerate(COCO23):
        j = F.BLAZEPOSE_OF_COCO23[i]
        if j >= 0:
            kp[:, j], conf[:, j] = uv[:, i], 1.0
    trk = Track(kp, conf, np.ones(T, bool), np.zeros((T, 33), bool), np.zeros((T, 3), bool),
                np.full(33, 3.0, np.float32), (1280, 720), 30.0)
    return trk, X.numpy(), pose


def test_flip_heuristic_keeps_the_lower_prior_direction_on_a_side_view(body):
    trk, X, pose = _side_view_track(body)
    sh = np.linalg.norm(trk.keypoints[:, JOINT["left_shoulder"]] - trk.keypoints[:, JOINT["right_shoulder"]], axis=-1)
    assert (sh < 100).all()                               # a side view: every frame is ambiguous
    fit = F.fit_body(trk, F.FitConfig(stage2=False), body=body)
    fl = fit.flips
    assert len(fl["frames"]) == trk.num_frames
    data_ok = (fl["data"] <= 2 * fl["data"][:, ::-1] + 25 * 19).all(1)
    lower = fl["prior"][:, 1] < fl["prior"][:, 0]
    assert (fl["turned"][data_ok] == lower[data_ok]).all()
    # and the kept direction is the true one: the body faces image-right (+x), as constructed
    nose_ahead = fit.keypoints3d[:, KP["nose"], 0] - (fit.keypoints3d[:, KP["left_hip"], 0]
                                                       + fit.keypoints3d[:, KP["right_hip"], 0]) / 2
    toes_ahead = fit.keypoints3d[:, KP["left_big_toe"], 0] - fit.keypoints3d[:, KP["left_heel"], 0]
    assert (toes_ahead > 0).sum() >= trk.num_frames - 1
    assert (nose_ahead > 0).sum() >= trk.num_frames - 1
    rep = np.linalg.norm(fit.reprojected - trk.keypoints, axis=-1)
    assert np.nanmedian(rep) < 8.0                         # px, of a 440 px tall body


def test_choose_turned_rule():
    turned = F.choose_turned(np.array([5.0, 5, 5]), np.array([3.0, 8, 3]), np.array([100.0, 100, 100]),
                             np.array([110.0, 100, 5000]), np.array([10, 10, 10]))
    assert turned.tolist() == [True, False, False]       # lower prior wins unless its data term blew up


def test_consistent_turns_drop_an_isolated_flip_and_keep_a_turn():
    from scipy.spatial.transform import Rotation
    N = 12
    face = Rotation.from_rotvec([np.pi / 2, 0, 0])                          # facing the camera
    a = face.as_rotvec()[None].repeat(N, 0)
    b = (face * Rotation.from_rotvec([0, 0, np.pi])).as_rotvec()[None].repeat(N, 0)   # turned around
    prior_a, prior_b = np.full(N, 100.0), np.full(N, 200.0)                 # facing the camera wins ...
    prior_b[3] = 20.0                                                       # ... but one frame prefers b by 80
    prior_b[7:] = 0.0                                                       # and the last 5 by 100 each
    data, nkp = np.full(N, 50.0), np.full(N, 12)
    per_frame = F.consistent_turns(prior_a, prior_b, data, data, nkp, a, b, 0.0)
    assert per_frame.tolist() == F.choose_turned(prior_a, prior_b, data, data, nkp).tolist()
    assert per_frame.nonzero()[0].tolist() == [3, 7, 8, 9, 10, 11]
    kept = F.consistent_turns(prior_a, prior_b, data, data, nkp, a, b, 200.0)
    assert kept.nonzero()[0].tolist() == [7, 8, 9, 10, 11]                 # 80 < 2 x 200: frame 3 stays; 500 > 200
    assert F.consistent_turns(prior_a, prior_b, data, data, nkp, a, b, 600.0).sum() == 0   # 500 < 600


def test_stage2_smooths_mocap_without_losing_accuracy(body):
    from mosculp.testing import fit_metrics as FA
    from mosculp.testing import mocap
    shared("mocap", "joints", "amp_humanoid_walk_joints.npz")
    J, names, fps = mocap.load("walk")
    J = J[:40]
    trk, X, _ = mocap.synthetic_track(J, names, fps, sigma=3.0, drop=0.05, seed=1)
    ci = mocap.coco_index(names)
    fit = F.fit_body(trk, F.FitConfig(), body=body)
    m1 = FA.metrics(fit.stage1_keypoints3d[:, ci].astype(float), X, J, fps)
    m2 = FA.metrics(fit.keypoints3d[:, ci].astype(float), X, J, fps)
    assert m1["accel"] / m2["accel"] > 2.5
    assert m2["pa_mpjpe"] < 1.05 * m1["pa_mpjpe"]
    assert m2["pa_mpjpe"] < 90


def test_dance_fit_reprojects_onto_the_tracked_keypoints(dance_fit):
    wd, r = dance_fit
    fit = F.BodyFit.load(wd / "body.npz")
    trk = Track.load(wd / "keypoints.npz")
    assert fit.num_frames == trk.num_frames == 300
    err = np.linalg.norm(fit.reprojected - trk.keypoints, axis=-1)
    assert np.nanmedian(err) < 15.0
    assert "median reprojection" in r.stdout
    st = json.loads((wd / "fit.json").read_text())
    assert st["stage2"]["final_loss"] < st["stage2"]["initial_loss"]
    assert 1.3 < st["height_m"] < 2.1


def test_dance_feet_stay_near_the_recovered_floor_when_standing(dance_fit):
    wd, _ = dance_fit
    fit = F.BodyFit.load(wd / "body.npz")
    X = fit.keypoints3d.astype(np.float64)
    n, d = fit.floor[:3], fit.floor[3]
    feet = [KP[k] for k in ("left_heel", "right_heel", "left_big_toe", "right_big_toe", "left_ankle", "right_ankle")]
    lowest = (X[:, feet] @ n + d).min(1)                  # height of the lowest foot point above the floor (m)
    hips = (X[:, KP["left_hip"]] + X[:, KP["right_hip"]]) / 2
    speed = np.r_[0, np.linalg.norm(np.diff(hips, axis=0), axis=-1) * fit.fps]
    standing = speed < np.percentile(speed, 50)
    assert standing.sum() > 50
    assert np.median(np.abs(lowest[standing])) < 0.05
    assert np.percentile(np.abs(lowest[standing]), 90) < 0.15
    # up points from the feet to the head
    head = X[:, KP["nose"]] @ n + d
    assert np.median(head) > 1.0


def test_dance_body_glb_loads_with_one_animation_of_every_frame(dance_fit, body):
    import pygltflib
    from mosculp.body.gltf import Z_UP_TO_Y_UP, skin_from_glb
    wd, _ = dance_fit
    g = pygltflib.GLTF2().load(str(wd / "body.glb"))
    assert len(g.animations) == 1 and len(g.skins) == 1 and len(g.meshes) == 1
    counts = {g.accessors[s.input].count for s in g.animations[0].samplers}
    assert counts == {300}
    assert len(g.skins[0].joints) == 104
    # skinning the file's mesh gives Anny's own mesh at that frame (4 of 9 influences kept)
    fit = F.BodyFit.load(wd / "body.npz")
    t = 150
    v = skin_from_glb(wd / "body.glb", t)
    with torch.no_grad():
        ref = body.vertices(torch.as_tensor(fit.pose[t:t + 1]), torch.as_tensor(fit.phenotype[None]))[0].numpy()
    ref = ref + fit.translation[t]
    ref = (Z_UP_TO_Y_UP @ fit.world_from_camera @ np.c_[ref, np.ones(len(ref))].T).T[:, :3]
    err = np.linalg.norm(v - ref, axis=-1)
    assert np.median(err) < 0.002 and err.max() < 0.03


def test_fit_without_keypoints_is_a_clear_error(tmp_path):
    r = subprocess.run([sys.executable, "-m", "mosculp.cli", "fit", str(tmp_path)], capture_output=True, text=True)
    assert r.returncode == 2 and "mosculp track" in r.stderr and "Traceback" not in r.stderr
    (tmp_path / "keypoints.npz").write_bytes(b"not a numpy file")
    r = subprocess.run([sys.executable, "-m", "mosculp.cli", "fit", str(tmp_path)], capture_output=True, text=True)
    assert r.returncode == 2 and "keypoints.npz" in r.stderr and "Traceback" not in r.stderr


def test_matmul_kinematics_patch_is_exact(body):
    import anny.utils.kinematics as kin
    torch.manual_seed(2)
    pose = torch.randn(5, len(FREE_BONES), 3) * 0.4
    ph = torch.rand(5, 6)
    fast = body.forward(pose, ph).keypoints
    patched = kin._mm, kin._apply
    kin._mm, kin._apply = kin._mosculp_orig
    try:
        slow = body.forward(pose, ph).keypoints
    finally:
        kin._mm, kin._apply = patched
    assert (fast - slow).abs().max().item() < 1e-6


def test_frames_without_a_person_are_filled_smoothly_and_flagged(body):
    from mosculp.testing import mocap
    shared("mocap", "joints", "amp_humanoid_walk_joints.npz")
    J, names, fps = mocap.load("walk")
    trk, X, _ = mocap.synthetic_track(J[:30], names, fps, seed=2)
    gap = slice(12, 17)
    trk.present[gap] = False
    trk.keypoints[gap] = np.nan
    fit = F.fit_body(trk, F.FitConfig(stage1_iters=60, stage2_iters=80), body=body)
    assert fit.valid.tolist() == [not (12 <= t < 17) for t in range(30)]
    assert np.isfinite(fit.keypoints3d).all() and np.isfinite(fit.pose).all()
    hips = fit.keypoints3d[:, KP["left_hip"]]
    steps = np.linalg.norm(np.diff(hips, axis=0), axis=-1)
    assert steps[11:17].max() < 3 * np.median(steps) + 0.02      # no jump into or out of the gap


def test_a_single_frame_fits(body, tmp_path):
    trk, _, _ = _side_view_track(body, frames=1)
    fit = F.fit_body(trk, F.FitConfig(stage1_iters=30), body=body)
    assert fit.num_frames == 1 and np.isfinite(fit.floor).all()
    from mosculp.body.gltf import write_glb
    assert write_glb(tmp_path / "b.glb", body, fit)["frames"] == 1


def test_fit_on_cuda_without_a_gpu_is_a_clear_error(tmp_path):
    if torch.cuda.is_available():
        pytest.skip("this machine has a GPU")
    np.savez(tmp_path / "keypoints.npz", x=1)
    r = subprocess.run([sys.executable, "-m", "mosculp.cli", "fit", str(tmp_path), "--device", "cuda"],
                       capture_output=True, text=True)
    assert r.returncode == 2 and "CUDA" in r.stderr and "Traceback" not in r.stderr


def test_window_spans_cover_the_clip_with_the_overlap():
    for T, win, ov in ((300, 120, 30), (301, 300, 30), (412, 300, 30), (1000, 150, 20), (90, 300, 30)):
        sp = F.window_spans(T, win, ov)
        assert sp[0][0] == 0 and sp[-1][1] == T
        assert all(b - a <= win for a, b in sp)
        assert all(p[1] - q[0] == ov for p, q in zip(sp, sp[1:]))          # each join overlaps by ov frames
        assert all(b - a > ov for a, b in sp) or len(sp) == 1


def test_long_clip_fit_in_windows_matches_the_whole_clip_fit(dance_fit, body):
    """dance_studio (300 frames) in windows of 120 overlapping by 30: the same motion as the
    one-piece fit (pelvis-aligned joints within 3 cm on average), no jump at the joins (the
    acceleration there within the one-piece fit's largest), the same reprojection."""
    from mosculp.keypoints.temporal import Track
    wd, _ = dance_fit
    trk = Track.load(wd / "keypoints.npz")
    whole = F.BodyFit.load(wd / "body.npz")
    fit = F.fit_body(trk, F.FitConfig(window=120, overlap=30), body=body)
    assert fit.num_frames == whole.num_frames == 300
    assert len(fit.stats["windows"]) == 3
    rel = lambda f: f.keypoints3d[:, :17] - f.keypoints3d[:, 11:13].mean(1, keepdims=True)  # noqa: E731
    assert np.linalg.norm(rel(fit) - rel(whole), axis=-1).mean() < 0.03
    acc = lambda f: np.linalg.norm(np.diff(f.keypoints3d[:, :17], 2, axis=0), axis=-1).mean(1)  # noqa: E731
    joins = np.r_[88:124, 178:214]                                    # the overlaps and their edges
    assert acc(fit)[joins].max() <= 1.25 * acc(whole).max()
    rep = lambda f: np.nanmedian(np.linalg.norm(f.reprojected - trk.keypoints, axis=-1))  # noqa: E731
    assert rep(fit) < rep(whole) + 1.0
    assert abs(fit.stats["height_m"] - whole.stats["height_m"]) < 0.05


def test_depth_term_sees_the_shape_of_the_depth_profile_not_its_scale():
    """BlazePose's landmark depth has no metric scale: a profile proportional to ours costs
    nothing, one with a joint on the wrong side of the hips costs."""
    rng = np.random.default_rng(0)
    X = torch.as_tensor(rng.normal(size=(6, 23, 3)) * 0.2 + [0, 0, 4.0], dtype=torch.float32)
    hips = (X[:, KP["left_hip"], 2] + X[:, KP["right_hip"], 2]) / 2
    d = X[..., 2] - hips[:, None]
    f = 1000.0
    px = d / hips[:, None] * f * 7.0                       # our profile, in px, at 7x the scale
    w = torch.ones(6, 23)
    assert float(F.depth_term(X, px, w, f, 0.1)) == pytest.approx(0.0, abs=1e-6)
    wrong = px.clone()
    wrong[:, KP["left_wrist"]] = -wrong[:, KP["left_wrist"]] - 300.0
    assert float(F.depth_term(X, wrong, w, f, 0.1)) > 0.01
    trk = Track(np.zeros((6, 33, 2), np.float32), np.ones((6, 33), np.float32), np.ones(6, bool),
                np.zeros((6, 33), bool), np.zeros((6, 3), bool), np.ones(33, np.float32), (640, 480), 30.0)
    assert F.depth_targets(trk, np.ones((6, 23), np.float32)) is None          # tracks made before depth
    trk.depth = np.full((6, 33), 5.0, np.float32)
    z, wd = F.depth_targets(trk, np.ones((6, 23), np.float32), names=("left_wrist",))
    assert wd[:, KP["left_wrist"]].all() and wd.sum() == 6 and np.allclose(z[:, KP["left_wrist"]], 5.0)


def test_floor_of_a_ten_minute_clip_is_recovered_in_bounded_memory():
    """fit_floor on 14,400 frames (10 min at 24 fps) of a person standing and shuffling on a
    floor tilted 12 degrees to the camera: the plane is found, and the call allocates little
    (a full SVD of the ~29,000 resting foot points once took an N x N matrix, 6 GiB)."""
    import tracemalloc
    rng = np.random.default_rng(0)
    T, fps = 14400, 24.0
    height = {"nose": 1.6, "left_eye": 1.65, "right_eye": 1.65, "left_ear": 1.62, "right_ear": 1.62,
              "left_shoulder": 1.4, "right_shoulder": 1.4, "left_elbow": 1.1, "right_elbow": 1.1,
              "left_wrist": 0.85, "right_wrist": 0.85, "left_hip": 0.9, "right_hip": 0.9,
              "left_knee": 0.5, "right_knee": 0.5, "left_ankle": 0.08, "right_ankle": 0.08,
              "left_big_toe": 0.0, "right_big_toe": 0.0, "left_small_toe": 0.0, "right_small_toe": 0.0,
              "left_heel": 0.03, "right_heel": 0.03}
    body = np.zeros((23, 3))                                   # body frame: x right, y forward, z up (m)
    for name, i in KP.items():
        side = -0.12 if name.startswith("left") else 0.12 if name.startswith("right") else 0.0
        body[i] = [side, 0.1 if "toe" in name else -0.05 if "heel" in name else 0.0, height[name]]
    t = np.arange(T) / fps
    centre = np.stack([np.sin(t / 20), np.cos(t / 31), np.zeros(T)], -1)      # slow, under 0.2 m/s
    Xw = body[None] + centre[:, None] + rng.normal(0, 0.002, (T, 23, 3))
    tilt = np.radians(12)                                      # world -> camera: y down, floor 1.5 m below
    R = np.array([[1, 0, 0], [0, 0, -1], [0, 1, 0]], float)
    Rx = np.array([[1, 0, 0], [0, np.cos(tilt), -np.sin(tilt)], [0, np.sin(tilt), np.cos(tilt)]])
    Rc = Rx @ R
    Xc = Xw @ Rc.T + np.array([0, 1.5, 4.0])
    n_true = Rc @ np.array([0, 0, 1.0])
    d_true = -n_true @ np.array([0, 1.5, 4.0])
    tracemalloc.start()
    floor, wfc, contact = F.fit_floor(Xc, fps)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    angle = np.degrees(np.arccos(np.clip(floor[:3] @ n_true, -1, 1)))
    assert angle < 0.5
    assert abs(floor[3] - d_true) < 0.02            # the floor is under the soles: toe keypoints sit 1.5-1.8 cm up
    assert contact.all(-1).mean() > 0.9
    assert peak < 200 * 2 ** 20, f"fit_floor allocated {peak / 2 ** 20:.0f} MiB"
    # world frame: the feet at z = 0, up to the head
    Xwf = Xc @ wfc[:3, :3].T + wfc[:3, 3]
    assert abs(np.median(Xwf[:, KP["left_big_toe"], 2])) < 0.025 and np.median(Xwf[:, KP["nose"], 2]) > 1.5


def test_keypoint_tables_read_from_the_cache_equal_the_ones_computed(body, tmp_path, monkeypatch):
    """The keypoint tables a Body builds from (six einsums over every vertex) are kept on disk
    under a hash of their inputs: read back they are the same numbers, bit for bit, so a body
    built from the cache fits the same; another input gets another file."""
    import torch

    from mosculp.body import model as M
    monkeypatch.setenv("ANNY_CACHE_DIR", str(tmp_path))
    m = body.m
    W = torch.rand(23, m.template_vertices.shape[0], dtype=torch.float64)
    Wd = body.skin_dense
    computed = M.keypoint_tables(W, Wd, m.template_vertices, m.blendshapes, cache=False)
    assert not list(tmp_path.glob("keypoint_tables_*"))
    first = M.keypoint_tables(W, Wd, m.template_vertices, m.blendshapes)
    files = list(tmp_path.glob("keypoint_tables_*.npz"))
    again = M.keypoint_tables(W, Wd, m.template_vertices, m.blendshapes)
    assert len(files) == 1 and all(torch.equal(a, b) and torch.equal(a, c)
                                   for a, b, c in zip(computed, first, again))
    assert computed[0].shape == (23, m.bone_count, 4) and computed[1].shape == (m.blendshapes.shape[0], 23, m.bone_count, 3)
    M.keypoint_tables(W * 2, Wd, m.template_vertices, m.blendshapes)
    assert len(list(tmp_path.glob("keypoint_tables_*.npz"))) == 2
