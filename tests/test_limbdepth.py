"""Limb depth as an explicit choice (mosculp.body.limbdepth): the mirror geometry, the Viterbi
and its margins against brute force, a constructed ambiguous sequence that only a cue resolves,
and the hypotheses realised as body poses."""
from __future__ import annotations

import itertools

import numpy as np
import pytest
import torch

from mosculp.body import limbdepth as ld
from mosculp.body.model import KP
from mosculp.errors import MosculpError


def proj(X):
    return X[..., :2] / X[..., 2:3]


def test_mirror_keeps_projection_and_bone_length():
    rng = np.random.default_rng(0)
    P = rng.normal([0, 0, 4], [0.5, 0.5, 0.3], (200, 3))
    D = P + rng.normal(0, 0.3, (200, 3))
    M = ld.mirror_point(P, D)
    assert np.abs(proj(M) - proj(D)).max() < 1e-12
    assert np.abs(np.linalg.norm(M - P, axis=-1) - np.linalg.norm(D - P, axis=-1)).max() < 1e-9
    # the other side: along the ray, the offsets from the parent are opposite (the reflection
    # through the plane through the parent perpendicular to the ray)
    r = D / np.linalg.norm(D, axis=-1, keepdims=True)
    assert np.abs(((M - P) * r).sum(-1) + ((D - P) * r).sum(-1)).max() < 1e-9
    assert np.abs(ld.mirror_point(P, M) - D).max() < 1e-9            # an involution


def test_chain_states_keep_projections_and_lengths():
    rng = np.random.default_rng(1)
    X = rng.normal([0, 0, 4], [0.4, 0.4, 0.2], (50, 23, 3))
    H = ld.chain_states(X, "arm.L")
    i, j, k = (KP[n] for n in ld.CHAINS["arm.L"])
    assert np.allclose(H[:, 0], X[:, [i, j, k]])                      # state 0: the fit's own
    assert np.abs(proj(H) - proj(X[:, None, [i, j, k]])).max() < 1e-9
    L1 = np.linalg.norm(X[:, j] - X[:, i], axis=-1)
    assert np.abs(np.linalg.norm(H[:, :, 1] - H[:, :, 0], axis=-1) - L1[:, None]).max() < 1e-9
    # the end keeps its bone length wherever its ray reaches that far from the mirrored middle joint
    L2 = np.linalg.norm(X[:, k] - X[:, j], axis=-1)
    r = X[:, k] / np.linalg.norm(X[:, k], axis=-1, keepdims=True)
    Mm = H[:, 2, 1]
    reach = np.linalg.norm(Mm - (r * Mm).sum(-1, keepdims=True) * r, axis=-1) < L2
    err = np.abs(np.linalg.norm(H[:, 2:, 2] - H[:, 2:, 1], axis=-1) - L2[:, None])
    assert reach.sum() > 20 and err[reach].max() < 1e-9
    with pytest.raises(MosculpError, match="limb chain"):
        ld.chain_states(X, "tail")


def brute(unary, pair):
    T, S = unary.shape
    best = {}
    for path in itertools.product(range(S), repeat=T):
        c = unary[np.arange(T), path].sum() + sum(pair[t, path[t], path[t + 1]] for t in range(T - 1))
        best[path] = c
    return best


def test_viterbi_and_margins_match_brute_force():
    rng = np.random.default_rng(2)
    for _ in range(5):
        unary, pair = rng.uniform(0, 10, (5, 4)), rng.uniform(0, 10, (4, 4, 4))
        costs = brute(unary, pair)
        path = min(costs, key=costs.get)
        states, margins = ld.choose(unary, pair)
        assert tuple(states) == path
        for t in range(5):
            other = min(c for p, c in costs.items() if p[t] != path[t])
            assert margins[t] == pytest.approx(other - costs[path], abs=1e-9)
        mm = ld.min_marginals(unary, pair)
        for t in range(5):
            for s in range(4):
                assert mm[t, s] == pytest.approx(min(c for p, c in costs.items() if p[t] == s), abs=1e-9)


def ambiguous_sequence(T=30, stretch=True):
    """A left arm swinging: the elbow and wrist in front of the shoulder in truth; the fit got the
    forearm behind (state 1) for frames 10-19 (``stretch``) or all. Returns (X fit (T, 23, 3), truth
    state per frame, (T,) the wrong frames)."""
    X = np.zeros((T, 23, 3))
    X[:, :, 2] = 4.0
    t = np.arange(T)
    S = np.stack([0.2 + 0 * t, -0.3 + 0 * t, 4.0 + 0 * t], -1)
    E = S + np.stack([0.05 + 0 * t, 0.25 + 0 * t, -0.10 - 0.002 * t], -1)
    W = E + np.stack([0.05 + 0 * t, 0.05 + 0 * t, -0.22 + 0 * t], -1)
    X[:, KP["left_shoulder"]], X[:, KP["left_elbow"]], X[:, KP["left_wrist"]] = S, E, W
    for n, xy in (("right_shoulder", (-0.2, -0.3)), ("left_hip", (0.12, 0.2)), ("right_hip", (-0.12, 0.2))):
        X[:, KP[n], :2] = xy
    truth = np.zeros(T, int)
    wrong = (t >= 10) & (t < 20) if stretch else np.ones(T, bool)
    X[wrong, KP["left_wrist"]] = ld.chain_states(X, "arm.L")[wrong, 1, 2]   # the forearm mirrored
    return X, truth, wrong


def test_continuity_repairs_a_stretch_mirrored_between_right_ones():
    X, _, wrong = ambiguous_sequence()
    H = ld.chain_states(X, "arm.L")
    xy = proj(X) * 1000 + 500
    u = ld.unary_costs(("continuity",), {"arm.L": H}, X, None, None, xy, np.ones((len(X), 23)), 1000.0)["arm.L"]
    s, m = ld.choose(u, 5.0 * ld.continuity_cost(H, 0.05))
    assert (s[wrong] == 1).all() and (s[~wrong] == 0).all()


def test_a_cue_resolves_what_continuity_alone_keeps_wrong():
    X, truth, wrong = ambiguous_sequence(stretch=False)
    H = ld.chain_states(X, "arm.L")
    xy = proj(X) * 1000 + 500
    conf = np.ones((len(X), 23))
    pair = 5.0 * ld.continuity_cost(H, 0.05)
    # without a cue: the fit's own state everywhere (its wrong stretch included)
    u0 = ld.unary_costs(("continuity",), {"arm.L": H}, X, None, None, xy, conf, 1000.0)["arm.L"]
    s0, _ = ld.choose(u0, pair)
    assert (s0[wrong] == 0).all()                       # state 0 there is the wrong forearm
    # BlazePose says the wrist is nearer than the elbow in every frame (as the truth)
    depth = np.zeros((len(X), 23))
    depth[:, KP["left_elbow"]], depth[:, KP["left_wrist"]] = -60.0, -120.0
    u1 = ld.unary_costs(("blazepose",), {"arm.L": H}, X, None, depth, xy, conf, 1000.0)["arm.L"]
    s1, m1 = ld.choose(u1, pair)
    assert (s1 == 1).all() and m1.min() > 0
    fixed = H[np.arange(len(H)), s1, 2]
    assert (fixed[:, 2] < H[:, 0, 1, 2]).all()          # the wrist back in front of the elbow


def test_occlusion_cue_puts_a_hidden_joint_behind_the_torso():
    X, _, _ = ambiguous_sequence(4)
    xy = proj(X) * 1000 + 500
    # the elbow seen over the torso: move it in 2D onto the torso's middle, in front (z 3.8)
    X[:, KP["left_elbow"]] = [0.0, 0.0, 3.8]
    X[:, KP["left_wrist"]] = [0.35, 0.1, 3.75]                  # outside the torso in 2D
    xy = proj(X) * 1000 + 500
    H = ld.chain_states(X, "arm.L")
    conf = np.ones((4, 23))
    conf[:, KP["left_elbow"]] = 0.05                   # but the tracker barely saw it: hidden
    c = ld.occlusion_cost(H, "arm.L", X, xy, conf)
    assert (c[:, 0] > 0.8).all()                       # in front while hidden: penalised
    assert (c[:, 2] < c[:, 0]).all() or (c[:, 3] < c[:, 0]).all()   # a mirrored elbow behind costs less
    conf[:, KP["left_elbow"]] = 0.95
    assert (ld.occlusion_cost(H, "arm.L", X, xy, conf)[:, 0] == 0).all()


def test_visibility_cues_need_visibility():
    assert not ld.usable(("occlusion", "crossing"), False) and ld.usable(("occlusion", "crossing"), True)
    assert ld.usable(("continuity",), False) and ld.usable(("prior", "occlusion"), False)
    assert not ld.usable((), True)


def test_parse_cues():
    assert ld.parse_cues("off") == () and ld.parse_cues("all") == ld.CUES
    assert ld.parse_cues("continuity") == ("continuity",)
    assert ld.parse_cues("prior, blazepose") == ("prior", "blazepose")
    with pytest.raises(MosculpError, match="unknown cue"):
        ld.parse_cues("prior,heatmap")


def test_pose_states_realise_the_mirrored_arm(body):
    """The hypotheses as body poses: the upper arm turned about its head puts the elbow at the
    mirrored point (to the keypoint's offset from the bone), and the 2D projection holds."""
    pose = torch.zeros(1, 18, 3, dtype=body.dtype)
    pose[0, 0] = torch.tensor([np.pi / 2, 0, 0])                      # facing the camera
    pose[0, 7] = torch.tensor([-0.8, 0.3, 0.0])                       # left upper arm forwards
    pose[0, 8] = torch.tensor([0.9, 0.0, 0.0])                        # elbow bent
    ph = torch.full((1, 6), 0.5, dtype=body.dtype)
    trans = torch.tensor([[0.0, 0.0, 4.0]], dtype=body.dtype)
    with torch.no_grad():
        X = (body.forward(pose, ph).keypoints + trans[:, None]).double().numpy()
    H = ld.chain_states(X, "arm.L")
    for s in range(4):
        new = ld.pose_states(body, pose, trans, ph, "arm.L", H, np.array([s]))
        with torch.no_grad():
            Y = (body.forward(new, ph).keypoints + trans[:, None]).double().numpy()
        got = Y[0, [KP[n] for n in ld.CHAINS["arm.L"]]]
        assert np.linalg.norm(got - H[0, s], axis=-1).max() < 0.03, s
        assert np.abs(Y[0, KP["right_wrist"]] - X[0, KP["right_wrist"]]).max() < 1e-5   # other limbs kept


def test_fit_records_each_limbs_choice_and_margin(body):
    """The hook in the fit: with ``limb_depth`` on, stage 1's stats hold per chain the frames' states
    and margins; off, nothing is recorded and the fit is the one it was."""
    from mosculp.body import fit as F
    from mosculp.config import FitConfig
    T = 6
    track, kp = _arm_track(body, np.linspace(-0.4, -0.9, T), 0.8)                  # swinging forwards
    cfg = FitConfig(device="cpu", stage1_iters=30, stage2_iters=5)
    on = F.fit_body(track, dataclasses_replace(cfg, limb_depth="continuity"), body=body)
    rec = on.stats["stage1"]["limb_depth"]
    assert rec["frames"] == list(range(T))
    for c in ld.CHAINS:
        assert len(rec[c]["states"]) == T and len(rec[c]["margins"]) == T
        assert min(rec[c]["margins"]) >= 0 and set(rec[c]["states"]) <= {0, 1, 2, 3}
    off = F.fit_body(track, dataclasses_replace(cfg, limb_depth="off"), body=body)
    assert "limb_depth" not in off.stats["stage1"]
    reproj = lambda f: np.nanmedian(np.linalg.norm(f.reprojected - kp, axis=-1))  # noqa: E731
    assert reproj(on) < 8.0 and reproj(off) < 8.0                   # px: the choice keeps the image explained


def dataclasses_replace(cfg, **kw):
    import dataclasses
    return dataclasses.replace(cfg, **kw)


def test_track_visibility_follows_the_swap_repair():
    from mosculp.keypoints.skeleton import JOINT
    v = np.zeros((3, 33))
    v[:, JOINT["left_elbow"]] = 0.9
    sw = np.zeros((3, 3), bool)
    sw[1, 1] = True                                                  # frame 1: the arms swapped back
    out = ld.track_visibility(v, sw)
    assert out[0, JOINT["left_elbow"]] == 0.9 and out[1, JOINT["right_elbow"]] == 0.9
    assert out[1, JOINT["left_elbow"]] == 0.0 and out[2, JOINT["left_elbow"]] == 0.9
    with pytest.raises(MosculpError, match="visibility"):
        ld.track_visibility(v[:, :20], sw)


def test_crossing_cost_puts_a_hidden_joint_behind_the_limb_it_crosses():
    X, _, _ = ambiguous_sequence(3)
    # the right forearm crosses the left elbow in 2D, behind it as fitted, yet the elbow is hidden
    X[:, KP["left_elbow"]] = [0.25, -0.05, 3.9]
    X[:, KP["left_wrist"]] = [0.3, 0.2, 3.95]                    # away from the crossing
    X[:, KP["right_shoulder"]] = [-0.2, -0.3, 4.0]
    X[:, KP["right_elbow"]] = [0.05, -0.05, 4.05]
    X[:, KP["right_wrist"]] = [0.45, -0.05, 4.02]
    xy = proj(X) * 1000 + 500
    vis = np.ones((3, 23))
    vis[:, KP["left_elbow"]] = 0.0
    H = ld.chain_states(X, "arm.L")
    c = ld.crossing_cost(H, "arm.L", X, xy, vis)
    assert (c[:, 0] >= 1).all()                       # hidden, yet in front of the forearm there
    assert (c[:, 2:].min(1) < c[:, 0]).all()          # the mirrored elbow (behind) costs less
    vis[:, KP["left_elbow"]] = 1.0
    assert (ld.crossing_cost(H, "arm.L", X, xy, vis)[:, 0] == 0).all()


def test_the_fit_stage_reads_visibility_only_when_the_choice_is_on(tmp_path):
    from types import SimpleNamespace

    from mosculp.config import FitConfig
    from mosculp.stages.fit import limb_visibility
    from mosculp.workdir import WorkDir
    wd = WorkDir(tmp_path)
    lm = np.zeros((4, 33, 5), np.float32)
    lm[:, :, 3] = 0.25
    np.savez(wd.detections, landmarks=lm)
    track = SimpleNamespace(num_frames=4, swapped=np.zeros((4, 3), bool))
    assert limb_visibility(wd, track, FitConfig(limb_depth="off")) is None
    vis = limb_visibility(wd, track, FitConfig(limb_depth="occlusion"))
    assert vis.shape == (4, 33) and np.all(vis == 0.25)
    assert limb_visibility(wd, SimpleNamespace(num_frames=5, swapped=np.zeros((5, 3), bool)),
                           FitConfig(limb_depth="occlusion")) is None       # not the track's frames


def test_read_corrections_and_their_errors():
    assert ld.read_corrections([{"limb": "arm.L", "frames": [3, 9]}, {"limb": "leg.R", "frames": [0, 0],
                                                                          "segment": "lower"}]) == \
        (("arm.L", 3, 9, "upper"), ("leg.R", 0, 0, "lower"))
    for bad in ({"limb": "arm.L"}, [{"limb": "arm", "frames": [1, 2]}], [{"limb": "arm.L", "frames": [5, 2]}],
                [{"limb": "arm.L", "frames": [1, 2], "segment": "middle"}], [{"limb": "arm.L", "frames": [1.5, 2]}]):
        with pytest.raises(MosculpError, match="depth correction"):
            ld.read_corrections(bad)


def test_read_corrections_takes_moves():
    assert ld.read_corrections([{"limb": "arm.R", "frames": [2, 4], "segment": "lower", "move_m": -0.1},
                                {"limb": "leg.L", "frames": [0, 1], "move_m": 1}]) == \
        (("arm.R", 2, 4, "lower", -0.1), ("leg.L", 0, 1, "upper", 1.0))
    for bad in (0, 0.0, 1.5, -2, "0.1", True):
        with pytest.raises(MosculpError, match="move_m"):
            ld.read_corrections([{"limb": "arm.L", "frames": [1, 2], "move_m": bad}])
    with pytest.raises(MosculpError, match="no other keys"):                # a misspelt move is no flip
        ld.read_corrections([{"limb": "arm.L", "frames": [1, 2], "move": 0.1}])


def test_a_move_holds_the_joints_depth_relative_to_the_root_and_frees_its_pixel():
    """A move of the lower segment over frames 11-12 asks for the end 0.1 m deeper relative to
    the root (two moves add up), one of the upper segment for the middle and the end; the middle
    and the end are free but for those depths; other frames, and flips, are not moves."""
    J = np.zeros((4, 3, 3))
    J[:, 0] = [0.0, 0.0, 3.0]
    J[:, 1] = [0.2, 0.0, 2.9]
    J[:, 2] = [0.4, 0.0, 3.1]
    frames = np.arange(10, 14)
    corr = (("arm.L", 11, 12, "lower", 0.05), ("arm.L", 12, 13, "lower", 0.05), ("arm.L", 10, 13, "upper"),
            ("arm.R", 10, 13, "upper", 0.3))
    held, rel = ld.moved(J, frames, "arm.L", corr)
    assert np.allclose(rel[:, 1], [np.nan, 0.15, 0.2, 0.15], equal_nan=True) and np.isnan(rel[:, 0]).all()
    _, rel_up = ld.moved(J, frames, "arm.R", corr)                  # upper: the middle and what hangs from it
    assert np.allclose(rel_up, [[0.2, 0.4]] * 4)
    assert np.allclose(held[0], J[0]) and np.allclose(held[1:, 0], J[1:, 0])        # not moved; the root
    assert np.isnan(held[1:, 1]).all() and np.isnan(held[1:, 2, :2]).all()
    assert np.allclose(held[1:, 2, 2], [3.15, 3.2, 3.15])
    out, covered = ld.corrected(np.zeros(4, int), frames, "arm.L", corr)            # a move is no flip
    assert out.tolist() == [2, 2, 2, 2] and covered.all()


def test_a_correction_flips_its_segment_over_its_frames_only():
    states = np.array([0, 1, 2, 3, 0, 0])
    frames = np.arange(10, 16)
    out, covered = ld.corrected(states, frames, "arm.L", (("arm.L", 11, 13, "upper"), ("arm.R", 10, 15, "lower")))
    assert out.tolist() == [0, 3, 0, 1, 0, 0] and covered.tolist() == [False, True, True, True, False, False]
    out, covered = ld.corrected(states, frames, "arm.R", (("arm.L", 11, 13, "upper"), ("arm.R", 10, 15, "lower")))
    assert out.tolist() == [1, 0, 3, 2, 1, 1] and covered.all()


def _arm_track(body, upper: np.ndarray, lower: float):
    """A track without rendering: the mean body facing the camera 3.2 m away, its left upper arm
    turned by ``upper`` (T,) rad (negative: forwards), the forearm by ``lower`` rad, its keypoints
    projected by the default camera at 640x360 -> (Track, (T, 33, 2) px)."""
    from mosculp.body import fit as F
    from mosculp.body.model import COCO23, FREE_BONES
    from mosculp.keypoints.temporal import Track
    T = len(upper)
    cam = F.Camera.default(640, 360)
    pose = torch.zeros(T, len(FREE_BONES), 3)
    pose[:, 0] = torch.tensor(F.FACING)
    pose[:, FREE_BONES.index("upperarm01.L"), 0] = torch.as_tensor(upper, dtype=torch.float32)
    pose[:, FREE_BONES.index("lowerarm01.L"), 0] = lower
    with torch.no_grad():
        uv = cam.project(body.forward(pose, torch.full((1, 6), 0.5)).keypoints + torch.tensor([0.0, 0.2, 3.2])).numpy()
    kp, conf = np.full((T, 33, 2), np.nan, np.float32), np.zeros((T, 33), np.float32)
    for i in range(len(COCO23)):
        j = F.BLAZEPOSE_OF_COCO23[i]
        if j >= 0:
            kp[:, j], conf[:, j] = uv[:, i], 1.0
    return Track(kp, conf, np.ones(T, bool), np.zeros((T, 33), bool), np.zeros((T, 3), bool),
                 np.full(33, 3.0, np.float32), (640, 360), 30.0), kp


def test_a_depth_correction_changes_its_frames_and_blends_at_the_edges(body):
    """Issue 22 point 4: the fit with a correction of the left arm's upper segment over frames
    8-15 has the elbow on the other side of the shoulder in depth there, nearly the same body more
    than 4 frames away from the stretch, a blend (not one jump) at the stretch's edges, and the
    image still explained; the fit's record says which frames were corrected."""
    from mosculp.body import fit as F
    from mosculp.config import FitConfig
    T = 24
    track, kp = _arm_track(body, -0.9 * np.sin(np.linspace(0, np.pi, T)), 0.5)     # forwards and back
    cfg = FitConfig(device="cpu", stage1_iters=40, stage2_iters=30, limb_depth="continuity")
    plain = F.fit_body(track, cfg, body=body)
    fixed = F.fit_body(track, dataclasses_replace(cfg, depth_corrections=(("arm.L", 8, 15, "upper"),)), body=body)
    rel = lambda f: f.keypoints3d[:, KP["left_elbow"], 2] - f.keypoints3d[:, KP["left_shoulder"], 2]  # noqa: E731
    a, b = rel(plain), rel(fixed)
    inside = np.arange(8, 16)
    deep = inside[np.abs(a[inside]) > 0.05]
    print("elbow depth rel. shoulder, plain", np.round(a, 3), "corrected", np.round(b, 3))
    assert len(deep) >= 4 and np.all(np.sign(a[deep]) != np.sign(b[deep]))
    far = np.r_[0:4, 20:24]
    # the shape is the clip's, so a correction changes the body a little everywhere (here 1.626 ->
    # 1.640 m tall, and so 3 cm farther away); its pose far from the stretch stays
    pelvis = lambda f: (f.keypoints3d[:, KP["left_hip"]] + f.keypoints3d[:, KP["right_hip"]])[:, None] / 2  # noqa: E731
    d = np.linalg.norm((fixed.keypoints3d - pelvis(fixed)) - (plain.keypoints3d - pelvis(plain)), axis=-1)
    print("per frame largest move about the pelvis, m", np.round(d.max(1), 3))
    assert np.median(d[far]) < 0.01 and d[far].max() < 0.03 and d[8:16].max() > 0.25, (d[far], d[8:16])
    edge = np.abs(np.diff(b[5:19]))                       # the elbow's depth across the stretch and its edges
    assert edge.max() < 0.25, np.round(b, 3)              # m a frame: a blend, not a jump of the whole flip
    assert fixed.stats["stage1"]["limb_depth"]["arm.L"]["corrected"] == list(range(8, 16))
    reproj = lambda f: np.nanmedian(np.linalg.norm(f.reprojected - kp, axis=-1))  # noqa: E731
    assert reproj(fixed) < 8.0


@pytest.mark.parametrize("segment,joint,move", [("lower", "left_wrist", -0.10), ("upper", "left_elbow", 0.10)])
def test_a_depth_move_moves_that_joint_over_its_frames_only(body, segment, joint, move):
    """Issue 22 point 4, "drag a joint towards or away from the camera": a move of the left arm's
    wrist (lower) or elbow (upper) over frames 8-15 puts that joint's depth relative to the
    shoulder within 30% of the ask there (measured: the wrist -0.079 m of -0.10, the elbow
    +0.077-0.080 of +0.10, the wrist with it; the image holds the rest), leaves the body more than 4 frames away where it
    was (the shape is the clip's: 1.626 -> 1.604 m tall for the wrist's move, 1.3 cm about the
    pelvis), keeps the image explained, and the fit's record says which frames were moved."""
    from mosculp.body import fit as F
    from mosculp.config import FitConfig
    T = 24
    track, kp = _arm_track(body, -0.9 * np.sin(np.linspace(0, np.pi, T)), 0.5)
    cfg = FitConfig(device="cpu", stage1_iters=40, stage2_iters=30, limb_depth="continuity")
    plain = F.fit_body(track, cfg, body=body)
    fixed = F.fit_body(track, dataclasses_replace(cfg, depth_corrections=(("arm.L", 8, 15, segment, move),)),
                       body=body)
    rel = lambda f: f.keypoints3d[:, KP[joint], 2] - f.keypoints3d[:, KP["left_shoulder"], 2]  # noqa: E731
    got = (rel(fixed) - rel(plain))[8:16]
    print(f"{joint} asked {move:+.2f} m, moved", np.round(got, 3))
    assert np.all(np.abs(got - move) < 0.3 * abs(move)), got
    pelvis = lambda f: (f.keypoints3d[:, KP["left_hip"]] + f.keypoints3d[:, KP["right_hip"]])[:, None] / 2  # noqa: E731
    d = np.linalg.norm((fixed.keypoints3d - pelvis(fixed)) - (plain.keypoints3d - pelvis(plain)), axis=-1)
    far = np.r_[0:4, 20:24]
    assert np.median(d[far]) < 0.02 and d[far].max() < 0.03, d[far]
    rec = fixed.stats["stage1"]["limb_depth"]["arm.L"]
    assert rec["moved"] == list(range(8, 16)) and rec["corrected"] == []
    reproj = lambda f: np.nanmedian(np.linalg.norm(f.reprojected - kp, axis=-1))  # noqa: E731
    assert reproj(fixed) < 3.0


def test_corrections_are_part_of_the_fit_key_only(tmp_path):
    """Corrections re-run the fit (and what follows) and nothing before it: the track's key, and so
    its detections, stay; the same corrections again leave the fit up to date."""
    import dataclasses

    from mosculp.config import RunConfig
    from mosculp.pipeline import stage_keys
    clip = tmp_path / "clip.mp4"
    clip.write_bytes(b"x")
    base = RunConfig()
    corr = dataclasses.replace(base, fit=dataclasses.replace(base.fit, depth_corrections=(("arm.L", 2, 5, "upper"),)))
    k0, k1, k2 = stage_keys(clip, base), stage_keys(clip, corr), stage_keys(clip, corr)
    assert k0["track"] == k1["track"] and k0["fit"] != k1["fit"] and k1 == k2
