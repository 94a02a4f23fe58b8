"""Where the still's keyframe people go (issue 21, render/keyframes.py): near their even places
in time, at the frames where the person shows most in front of the sculpture."""
import numpy as np
import pytest

from mosculp.render.keyframes import CENTRE_PULL, REACH, choose, visible_share
from mosculp.render.plate import keyframe_times


def test_visible_share_counts_body_pixels_not_behind_the_sculpture():
    body = np.full((4, 5), np.inf, np.float32)
    body[1:3, 1:4] = 3.0                                     # 6 body pixels at 3 m
    sculpture = np.full((4, 5), np.inf, np.float32)
    sculpture[1, 1:4] = 2.5                                  # 3 of them under sculpture 50 cm nearer
    sculpture[2, 1] = 2.97                                   # 1 under sculpture 3 cm nearer: within tol
    assert visible_share(body, sculpture, 0.05) == pytest.approx(3 / 6)
    assert visible_share(body, sculpture, 0.01) == pytest.approx(2 / 6)
    assert visible_share(np.full((4, 5), np.inf), sculpture, 0.05) == 1.0     # no body: nothing hidden


def test_flat_scores_keep_the_even_places():
    ts = np.arange(0, 91)
    for k in (1, 2, 4, 7):
        assert list(choose((0, 90), k, ts, np.full(len(ts), 0.4))) == list(keyframe_times((0, 90), k))
    assert len(choose((0, 90), 0, ts, np.ones(len(ts)))) == 0


def test_each_keyframe_moves_to_the_best_frame_within_its_reach():
    ts = np.arange(0, 91)
    score = np.full(len(ts), 0.1)
    score[40] = 0.9                                          # 10 frames from the even place 30: within 0.35 x 30
    score[75] = 0.9                                          # 15 from 60 and from 90: out of reach of both
    out = choose((0, 90), 4, ts, score)
    assert list(out) == [0, 40, 60, 90]


def test_keyframes_stay_in_order_distinct_and_within_reach():
    rng = np.random.default_rng(3)
    for span, k in (((0, 89), 4), ((10, 300), 6), ((0, 39), 4), ((5, 12), 4)):
        ts = np.arange(span[0], span[1] + 1, 2)
        even = keyframe_times(span, k)
        for _ in range(20):
            out = choose(span, k, ts, rng.random(len(ts)))
            assert len(out) == len(even) and np.all(np.diff(out) > 0)
            spacing = (span[1] - span[0]) / (k - 1)
            assert np.all(np.abs(out - even) <= REACH * spacing + 1e-9)


def test_a_small_gain_does_not_move_a_keyframe_far():
    """A frame a whole reach away must beat the even place by more than CENTRE_PULL."""
    ts = np.arange(0, 91)
    score = np.full(len(ts), 0.5)
    score[30 + 10] = 0.5 + CENTRE_PULL * 0.9                 # 10 of the 10.5-frame reach, gain under the pull
    assert choose((0, 90), 4, ts, score)[1] == 30


def test_shown_shares_compare_with_the_other_moments_only():
    """Three frames of one part: frame 1 is nearer than frame 0 everywhere they overlap and
    frame 2 is far behind; with each frame its own moment, frame 0 is hidden where frame 1
    covers it, frame 1 shows whole, frame 2 is hidden where either covers it."""
    from mosculp.render.keyframes import shown_shares
    d = np.full((3, 1, 4), np.inf, np.float32)
    d[0, 0, :] = 3.0
    d[1, 0, :2] = 2.5
    d[2, 0, 1:] = 5.0
    parts = np.where(np.isfinite(d), 0, -1)
    tol = np.array([0.01])
    runs = np.array([[[0, 0]], [[1, 1]], [[2, 2]]], np.float32)
    assert shown_shares(d, parts, runs, tol).tolist() == pytest.approx([0.5, 1.0, 0.0])
    together = np.array([[[0, 1]], [[0, 1]], [[2, 2]]], np.float32)    # frames 0 and 1 one moment: 0 shows whole
    assert shown_shares(d, parts, together, tol)[0] == pytest.approx(1.0)
    assert shown_shares(d, parts, runs, np.array([0.6]))[0] == pytest.approx(1.0)   # within the tolerance: tied


def test_shown_shares_take_the_span_of_the_part_in_front():
    """Frame 1's pixels are part 1 (an arm); frame 0's are part 0 (the torso). Frame 0's own
    span holds frame 1 for part 1 only: frame 1's arm in front of frame 0 is its own moment,
    while the same pixels as part 0 would hide it."""
    from mosculp.render.keyframes import shown_shares
    d = np.full((2, 1, 2), np.inf, np.float32)
    d[0, 0, :] = 3.0
    d[1, 0, :] = 2.0
    tol = np.array([0.01, 0.01])
    runs = np.array([[[0, 0], [0, 1]], [[1, 1], [0, 1]]], np.float32)   # (frame, part, [first, last])
    arm = np.array([[[0, 0]], [[1, 1]]])
    assert shown_shares(d, arm, runs, tol)[0] == pytest.approx(1.0)
    torso = np.array([[[0, 0]], [[0, 0]]])
    assert shown_shares(d, torso, runs, tol)[0] == pytest.approx(0.0)
