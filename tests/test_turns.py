"""Whether a travelling camera's apparent turn is a turn (mosculp.camera.turns): background corners
of known depth seen by known cameras."""
from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from mosculp.camera.turns import background_fit, group_median, turn_or_travel

T, F, PP = 30, 800.0, (320.0, 180.0)


def corners(R: np.ndarray, c: np.ndarray, seed: int = 0, n: int = 80):
    """Points 3-20 m away in the reference frame, seen by cameras (R, c) -> (frame, corner, xy)."""
    rng = np.random.default_rng(seed)
    X = np.c_[rng.uniform(-6, 6, n), rng.uniform(-2, 2, n), rng.uniform(3, 20, n)]
    fr, tr, xy = [], [], []
    for t in range(T):
        q = (X - c[t]) @ R[t].T
        u = q[:, :2] / q[:, 2:] * F + PP
        ok = (q[:, 2] > 0) & (np.abs(u - PP) < [320, 180]).all(1)
        fr += [t] * int(ok.sum())
        tr += list(np.flatnonzero(ok))
        xy.append(u[ok])
    return np.array(fr), np.array(tr), np.concatenate(xy)


def dolly(metres: float = 2.0) -> np.ndarray:
    return np.c_[np.linspace(-metres / 2, metres / 2, T), np.zeros(T), np.zeros(T)]


def test_group_median():
    e = np.array([5.0, 1, 3, 10, 2])
    g = np.array([0, 0, 0, 1, 1])
    assert np.allclose(group_median(e, g, 2), [3, 10])


def test_the_travel_explains_a_dolly_at_any_scale():
    I = np.repeat(np.eye(3)[None], T, 0)
    bg = corners(I, dolly())
    f = np.full(T, F)
    for scale in (1.0, 0.6):                                      # the feet's scale does not matter
        assert np.median(background_fit(bg, I, f, PP, dolly() * scale)) < 0.5
    assert np.median(background_fit(bg, I, f, PP, dolly() * 0)) > 5     # a turn of nothing cannot


def test_a_dolly_is_not_taken_for_a_turn():
    """The rotation-only turns of a dolly (a yaw that follows the far background) lose to no turn."""
    I = np.repeat(np.eye(3)[None], T, 0)
    c = dolly()
    bg = corners(I, c)
    fake = Rotation.from_euler("y", np.linspace(5, -5, T)[:, None], degrees=True).as_matrix()
    keep, st = turn_or_travel(bg, fake, c * 0.5, c, np.full(T, F), PP)
    assert not keep and st["travel_only_p75_px"] < 1.0 < st["turned_p75_px"]


def test_a_real_turn_is_kept():
    """A camera that pans while it travels: its turns with its travel beat the travel alone."""
    c = dolly()
    R = Rotation.from_euler("y", np.linspace(-8, 8, T)[:, None], degrees=True).as_matrix()
    bg = corners(R, c, seed=1)
    keep, st = turn_or_travel(bg, R, c, c, np.full(T, F), PP)
    assert keep and st["turned_p75_px"] < 0.5 < st["travel_only_p75_px"]
