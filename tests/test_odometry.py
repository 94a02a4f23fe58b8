"""The camera's travel from the resting feet (mosculp.body.odometry): known walks seen by known
camera paths, the feet's points only."""
from __future__ import annotations

import numpy as np
import pytest

from mosculp.body.floor import CONTACT_OFFSET, FOOT_POINTS
from mosculp.body.odometry import camera_travel, rest_weights, to_camera_axes

FPS = 30.0


def walk(T: int = 120, speed: float = 1.2, period: int = 30, seed: int = 0, lift: float = 0.12,
         skim: float = 0.0):
    """(T, 23, 3) world keypoints (m, floor z = 0) of a walker's feet along x: each foot rests for
    the first 60% of its cycle (its points at their contact offsets over the floor, still), then
    swings to its next rest ``lift`` m up, the last ``skim`` of the swing 1 cm over the floor (a
    runner's landing: low but still moving); the other points at hip height over the feet."""
    rng = np.random.default_rng(seed)
    W = np.zeros((T, 23, 3))
    W[:, :, 2] = 1.0
    W[:, :, 0] = speed * np.arange(T)[:, None] / FPS
    stride = speed * period / FPS                          # a foot's step: the body's travel over a cycle
    for s, ks in enumerate(FOOT_POINTS):
        phase = (np.arange(T) + s * period / 2) % period / period
        cycle = (np.arange(T) + s * period / 2) // period
        rest_x = cycle * stride
        x = np.where(phase < 0.6, rest_x, rest_x + stride * (phase - 0.6) / 0.4)
        z = np.where(phase < 0.6, 0.0, lift * np.sin(np.pi * (phase - 0.6) / 0.4))
        z = np.where(phase > 1 - 0.4 * skim, 0.01, z)
        for j, k in enumerate(ks):
            W[:, k, 0] = x + 0.05 * j
            W[:, k, 1] = 0.15 * (s - 0.5)
            W[:, k, 2] = z + CONTACT_OFFSET[k]
    return W + rng.normal(0, 0.002, W.shape)


def seen_from(W: np.ndarray, centre: np.ndarray) -> np.ndarray:
    """The keypoints as a fit made in a camera whose centre moves by ``centre`` (T, 3) sees them."""
    return W - centre[:, None, :]


def dolly(T: int, metres: float) -> np.ndarray:
    """(T, 3) a smooth start-stop travel of ``metres`` along x (z = 0), 0 at the first frame."""
    s = np.linspace(0, 1, T)
    c = np.zeros((T, 3))
    c[:, 0] = metres * (3 * s ** 2 - 2 * s ** 3)
    return c


def test_rest_weights_see_the_resting_foot():
    W = walk()
    r = rest_weights(W)
    assert r.shape == (120, 2)
    assert 0.45 < (r > 0.5).mean() < 0.75 and (r.max(1) > 0.5).all()          # one foot rests at every frame


@pytest.mark.parametrize("metres", [0.0, 2.0, 4.0])
def test_a_known_dolly_is_recovered_from_the_feet(metres):
    W = walk()
    c = dolly(len(W), metres)
    tr = camera_travel(seen_from(W, c), FPS, reference=0)
    err = np.abs(tr.centre - c).max()
    assert err < 0.08 + 0.05 * metres, f"max error {err:.3f} m over {metres} m"
    assert abs(tr.length_m - metres) < 0.08 + 0.03 * metres
    assert np.allclose(tr.centre[:, 2], 0)


def test_the_reference_frame_is_the_origin():
    W = walk()
    c = dolly(len(W), 3.0)
    tr = camera_travel(seen_from(W, c), FPS, reference=60)
    assert np.abs(tr.centre[60]).max() < 1e-4
    assert np.abs((tr.centre - tr.centre[0]) - c).max() < 0.25


def test_a_low_foot_still_swinging_does_not_drag_the_camera():
    """A landing foot that is already low but still moving forward (the last 30% of its swing 1 cm
    over the floor, a runner's): the robust loss keeps the travel of the foot that rests."""
    c = dolly(120, 3.0)
    plain = camera_travel(seen_from(walk(), c), FPS)
    tr = camera_travel(seen_from(walk(skim=0.3), c), FPS)
    assert abs(tr.length_m - 3.0) < 0.3
    assert np.abs(tr.centre - c).max() < np.abs(plain.centre - c).max() + 0.15


def test_no_foot_down_gives_no_travel():
    W = walk()
    W[:, :, 2] += 0.5                                  # never on the floor: nothing to go by
    tr = camera_travel(seen_from(W, dolly(len(W), 3.0)), FPS)
    assert tr.steps == 0 and tr.length_m < 1e-6


def test_camera_axes_turn_back_the_world_axes():
    wfc = np.eye(4)
    wfc[:3, :3] = np.array([[1.0, 0, 0], [0, 0, 1], [0, -1, 0]])        # camera y down is world -z
    c_world = np.array([[0.0, 0, 0], [1.0, 2.0, 0]])
    c_cam = to_camera_axes(c_world, wfc)
    assert np.allclose(c_cam @ wfc[:3, :3].T, c_world)


def test_frames_without_the_person_are_bridged():
    """Frames whose keypoints are missing (NaN) carry no evidence; the travel goes on through them."""
    W = walk()
    c = dolly(len(W), 3.0)
    X = seen_from(W, c)
    X[50:62] = np.nan
    tr = camera_travel(X, FPS)
    assert np.isfinite(tr.centre).all()
    assert abs(tr.length_m - 3.0) < 0.35
