"""The limb-plane prior (``FitConfig.w_flat``, off by default: docs/experiments.md, "The
limb-plane prior"): where each limb segment shows longest in the image, on the 2D evidence, and
the depth span it costs there."""
import numpy as np
import torch

from mosculp.body import fit as F
from mosculp.body.model import COCO23, KP


def _segment_lengths(lengths_px: np.ndarray, depth_m: float = 4.0, f: float = 1000.0):
    """Targets where every limb segment of frame t is ``lengths_px[t]`` px long (horizontal, from
    the origin's keypoint), all keypoints at ``depth_m`` and weight 1 -> (tgt, w, depth, f)."""
    T = len(lengths_px)
    tgt = np.zeros((T, 23, 2), np.float32)
    for a, b in F.SEGMENTS:                 # each child sits lengths_px to the right of its parent
        tgt[:, b] = tgt[:, a] + np.stack([lengths_px, np.zeros(T)], -1)
    return tgt, np.ones((T, 23), np.float32), np.full((T, 23), depth_m), f


def test_flat_weights_by_hand():
    """A segment at its clip's longest (95th percentile, left and right pooled) weighs 1; one at
    the share (0.85) of it or shorter weighs 0; in between linearly; missing 2D weighs 0."""
    L = np.array([100.0] * 18 + [92.5, 80.0])
    tgt, w, depth, f = _segment_lengths(L)
    w[19] = 0.0
    wts = F.flat_weights(tgt, w, depth, f)
    assert wts.shape == (20, len(F.SEGMENTS))
    assert np.allclose(wts[:18], 1.0)
    assert np.allclose(wts[18], (0.925 - 0.85) / 0.15, atol=1e-3)
    assert np.allclose(wts[19], 0.0)
    # a longer left side sets the pair's longest: the right side at 0.8 of it weighs nothing
    tgt2 = tgt.copy()
    left_elbow, right_elbow = KP["left_elbow"], KP["right_elbow"]
    tgt2[:, right_elbow] = tgt2[:, KP["right_shoulder"]] + 0.8 * (tgt[:, right_elbow] - tgt[:, KP["right_shoulder"]])
    wts2 = F.flat_weights(tgt2, w, depth, f)
    i_left, i_right = F.SEGMENTS.index((KP["left_shoulder"], left_elbow)), \
        F.SEGMENTS.index((KP["right_shoulder"], right_elbow))
    assert np.allclose(wts2[:18, i_left], 1.0) and np.allclose(wts2[:, i_right], 0.0)


def test_flat_term_against_a_loop():
    rng = np.random.default_rng(3)
    X = torch.as_tensor(rng.normal(0, 1, (5, 23, 3)))
    wts = torch.as_tensor(rng.random((5, len(F.SEGMENTS))))
    want = [sum(float(wts[t, i]) * float(X[t, b, 2] - X[t, a, 2]) ** 2 for i, (a, b) in enumerate(F.SEGMENTS))
            for t in range(5)]
    assert np.allclose(F.flat_term(X, wts).numpy(), want)
    assert F.SEGMENTS[F.PAIRS[0][0]] == (KP["left_shoulder"], KP["left_elbow"])
    for left, right in F.PAIRS:                    # each pair is a left segment and its mirror
        assert tuple(COCO23[i].replace("left", "right") for i in F.SEGMENTS[left]) == \
            tuple(COCO23[i] for i in F.SEGMENTS[right])
