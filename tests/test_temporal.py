"""The temporal stage on constructed motion with known truth: swaps, accuracy, gaps, clamps."""
import numpy as np
import pytest

from mosculp.keypoints.skeleton import JOINT
from mosculp.keypoints.temporal import TemporalConfig, refine
from mosculp.testing.synthetic import swapped_pairs, synth_detections


def jumping_jacks(t_n=150, fps=30.0):
    """``(T, 33, 2)`` px: a frontal figure (about 430 px tall) doing jumping jacks while drifting right."""
    t = np.arange(t_n) / fps
    phase = 0.5 - 0.5 * np.cos(2 * np.pi * 1.0 * t)  # 0 (arms down) .. 1 (arms up), 1 Hz
    cx = 500 + 60 * t
    hip_y = 430 - 15 * np.sin(2 * np.pi * 2.0 * t)
    out = np.zeros((t_n, 33, 2))

    def put(name, dx, dy):
        out[:, JOINT[name], 0] = cx + dx
        out[:, JOINT[name], 1] = hip_y + dy

    for side, s in (("left", 1), ("right", -1)):  # the person's left is on the image right (frontal)
        put(f"{side}_hip", s * 35, 0)
        put(f"{side}_shoulder", s * 55, -190)
        ang = np.deg2rad(-80 + 160 * phase)  # arm angle from hanging down to up
        put(f"{side}_elbow", s * (55 + 90 * np.cos(ang + np.pi / 2) * -1), -190 + 90 * np.cos(ang))
        ex, ey = out[:, JOINT[f"{side}_elbow"]].T
        wx, wy = cx + s * (55 + 175 * np.sin(ang + np.pi / 2)), hip_y - 190 + 175 * np.cos(ang)
        for n, k in (("wrist", 1.0), ("pinky", 1.12), ("index", 1.15), ("thumb", 1.08)):
            out[:, JOINT[f"{side}_{n}"], 0] = ex + k * (wx - ex)
            out[:, JOINT[f"{side}_{n}"], 1] = ey + k * (wy - ey)
        spread = 30 + 50 * phase
        put(f"{side}_knee", s * (35 + spread / 2), 110)
        put(f"{side}_ankle", s * (35 + spread), 215)
        put(f"{side}_heel", s * (35 + spread) - s * 5, 228)
        put(f"{side}_foot_index", s * (35 + spread) + s * 18, 232)
        put(f"{side}_ear", s * 28, -250)
        put(f"{side}_eye", s * 14, -262)
        put(f"{side}_eye_inner", s * 7, -262)
        put(f"{side}_eye_outer", s * 21, -262)
    put("nose", 0, -250)
    put("mouth_left", 10, -235)
    put("mouth_right", -10, -235)
    return out


@pytest.fixture(scope="module")
def synthetic():
    truth = jumping_jacks()
    det, info = synth_detections(truth, rng=np.random.default_rng(7), swap_frac=0.08)
    return det, info


def _err(k, truth):
    return float(np.nanmean(np.linalg.norm(k - truth, axis=-1)))


def test_swap_repair_and_accuracy(synthetic):
    det, info = synthetic
    truth = info["truth"]
    injected = info["swapped"][:, 1:].any(1)  # arms or legs (the scored pairs)
    assert injected.sum() >= 8  # the test has swaps to repair
    per_frame = refine(det, TemporalConfig(smoothing="none", fix_swaps=False)).keypoints
    seed = refine(det, TemporalConfig.seed()).keypoints
    ours = refine(det, TemporalConfig()).keypoints
    sw = {n: int(swapped_pairs(k, truth)[injected].any(1).sum()) for n, k in
          (("per-frame", per_frame), ("seed", seed), ("ours", ours))}
    err = {n: _err(k, truth) for n, k in (("per-frame", per_frame), ("seed", seed), ("ours", ours))}
    print(f"injected swap frames {int(injected.sum())}; left swapped: {sw}; mean error px: {err}")
    assert sw["per-frame"] >= 0.9 * injected.sum()  # the detector's swaps reach the per-frame estimate
    assert sw["ours"] <= 0.05 * injected.sum()
    assert err["ours"] < err["per-frame"] and err["ours"] < err["seed"]


def test_absent_frames_are_flagged_not_invented(synthetic):
    det, info = synthetic
    det.present = det.present.copy()
    det.present[60:66] = False
    trk = refine(det, TemporalConfig())
    assert np.isnan(trk.keypoints[60:66]).all() and (trk.confidence[60:66] == 0).all()
    assert np.isfinite(trk.keypoints[:60]).all() and np.isfinite(trk.keypoints[66:]).all()
    assert _err(trk.keypoints[66:], info["truth"][66:]) < 10.0  # the chain restarts cleanly after the gap
    det.present[60:66] = True


def test_marked_frames_fix_a_long_swap(synthetic):
    """A swap the detector holds for 130 frames is accepted as real motion, until the user marks a frame."""
    det0, info = synthetic
    truth = info["truth"]
    det = type(det0)(**{k: getattr(det0, k) for k in det0.__dataclass_fields__})
    det.heatmaps = det0.heatmaps.copy()
    arms = [(l, r) for l, r in ((11, 12), (13, 14), (15, 16), (17, 18), (19, 20), (21, 22))]
    for l, r in arms:  # the arms' labels swapped from frame 20 to the end
        det.heatmaps[20:, :, :, [l, r]] = det.heatmaps[20:, :, :, [r, l]]
    plain = refine(det, TemporalConfig()).keypoints
    left_plain = int(swapped_pairs(plain[20:], truth[20:]).any(1).sum())
    clamp = {120: truth[120].copy()}  # the user marks frame 120 correct (as corrected)
    fixed = refine(det, TemporalConfig(), clamp=clamp).keypoints
    left_fixed = int(swapped_pairs(fixed[20:], truth[20:]).any(1).sum())
    print(f"frames 20-149 with a swapped pair: {left_plain} unmarked, {left_fixed} with frame 120 marked")
    assert left_plain >= 0.9 * 130  # unmarked, a swap held this long reads as real motion
    assert left_fixed <= 0.1 * left_plain


def test_long_stretches_in_overlapping_windows_match_one_pass(synthetic):
    """Long clips go through the HMM in overlapping windows (bounded memory): with 60-frame windows
    overlapping by 20 on this 150-frame clip, the keypoints are those of one pass over it."""
    from mosculp.keypoints.temporal import _windows
    det, info = synthetic
    wins = _windows([(0, 150)], 60, 20)
    assert len(wins) == 8 and [w[2] for w in wins] == list(range(0, 150, 20))  # kept parts tile the clip
    one = refine(det, TemporalConfig())
    win = refine(det, TemporalConfig(window=60, window_overlap=20))
    d = np.linalg.norm(win.keypoints - one.keypoints, axis=-1)
    print(f"windowed vs one pass: median {np.median(d):.3f} px, 99th pct {np.percentile(d, 99):.3f} px, "
          f"max {d.max():.2f} px; confidence max diff {np.abs(win.confidence - one.confidence).max():.4f}")
    assert np.isfinite(d).all() and np.percentile(d, 99) < 0.5
    assert (d > 2.0).mean() < 0.002
    assert _err(win.keypoints, info["truth"]) < 1.02 * _err(one.keypoints, info["truth"])


def test_parallel_map_children_die_on_sigterm_whatever_the_parent_does():
    """A forked pool child inherits its parent's SIGTERM handler. Inside a Ray worker that handler
    kept a child alive that was waiting on a lock a terminated sibling held, and
    ``Pool.terminate`` waited on it forever (the batch test hung). The children reset it."""
    import subprocess
    import sys
    code = ("import os, signal; signal.signal(signal.SIGTERM, lambda *a: None)\n"
            "from mosculp.keypoints.temporal import _parallel_map\n"
            "f = lambda i: (os.getpid(), signal.getsignal(signal.SIGTERM) == signal.SIG_DFL)\n"
            "r = list(_parallel_map(f, range(8), 2))\n"
            "print(all(ok for _, ok in r), len({p for p, _ in r} - {os.getpid()}) > 0)\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert r.stdout.split() == ["True", "True"], r.stdout
