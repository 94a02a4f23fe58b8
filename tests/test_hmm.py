"""The HMM against a brute-force forward / forward-backward with a dense transition matrix."""
import numpy as np
import pytest

from mosculp.keypoints.hmm import (ImageGrid, argmax_location, backward_marginals, dense_transition, forward,
                                   gaussian_kernel)


def _random_emissions(rng, t, rows, cols):
    # Blobs that wander, plus a floor: the shape of real heatmaps.
    e = np.full((t, rows, cols), 1e-3)
    rr, cc = np.mgrid[:rows, :cols]
    pos = np.array([rows / 2, cols / 2])
    for k in range(t):
        pos = pos + rng.normal(0, 0.7, 2)
        e[k] += np.exp(-((rr - pos[0]) ** 2 + (cc - pos[1]) ** 2) / 3.0)
        e[k] += 0.5 * rng.random((rows, cols)) ** 8  # spurious speckle
    return e


def _brute_force(e, trans):
    t = e.shape[0]
    alphas = []
    a = e[0].ravel() / e[0].sum()
    alphas.append(a)
    for k in range(1, t):
        a = e[k].ravel() * (trans @ a)
        a = a / a.sum()
        alphas.append(a)
    betas = [np.ones_like(alphas[0])] * t
    b = np.ones_like(alphas[0])
    for k in range(t - 2, -1, -1):
        b = trans.T @ (e[k + 1].ravel() * b)
        b = b / b.max()
        betas[k] = b
    gammas = [a * b / (a * b).sum() for a, b in zip(alphas, betas)]
    return np.array(alphas), np.array(gammas)


@pytest.mark.parametrize("sigma,stride", [(3.0, 2.0), (3.0, 1.0), (5.0, 4.0)])
def test_forward_and_smoothed_marginals_match_dense_reference(sigma, stride):
    rng = np.random.default_rng(0)
    grid = ImageGrid(0.5 * stride, 0.5 * stride, stride, 9, 11)
    e = _random_emissions(rng, 12, grid.rows, grid.cols)
    kernel = gaussian_kernel(sigma, stride)
    trans = dense_transition(grid, kernel)
    ref_alpha, ref_gamma = _brute_force(e, trans)

    emission = lambda t, b: e[t, b[0]:b[1], b[2]:b[3]]  # noqa: E731
    fwd, ems = forward(emission, len(e), grid, kernel, [grid.full] * len(e), prune=0.0)
    assert all(b == grid.full for b in fwd.boxes)
    got_alpha = np.array([v.ravel() for v in fwd.values])
    assert np.abs(got_alpha - ref_alpha).max() < 1e-6
    got_gamma = np.array([v.ravel() for v in backward_marginals(fwd, ems, grid, kernel).values])
    assert np.abs(got_gamma - ref_gamma).max() < 1e-6


def test_pruned_messages_stay_close_to_exact():
    rng = np.random.default_rng(1)
    grid = ImageGrid(2.0, 2.0, 4.0, 40, 50)
    rr, cc = np.mgrid[:grid.rows, :grid.cols]
    path = np.cumsum(rng.normal(0, 0.8, (30, 2)), 0) + [20, 25]
    e = np.exp(-((rr - path[:, :1, None]) ** 2 + (cc - path[:, 1:, None]) ** 2) / 4.0) + 1e-7
    kernel = gaussian_kernel(3.0, 4.0)
    emission = lambda t, b: e[t, b[0]:b[1], b[2]:b[3]]  # noqa: E731
    exact, _ = forward(emission, len(e), grid, kernel, [grid.full] * len(e), prune=0.0)
    pruned, _ = forward(emission, len(e), grid, kernel, [grid.full] * len(e), prune=1e-9)
    sizes = [(b[1] - b[0]) * (b[3] - b[2]) for b in pruned.boxes[5:]]
    assert max(sizes) < 0.25 * grid.rows * grid.cols  # pruning does cut the work
    for v, b, ve in zip(pruned.values, pruned.boxes, exact.values):
        full = np.zeros((grid.rows, grid.cols)); full[b[0]:b[1], b[2]:b[3]] = v
        assert np.abs(full - ve).max() < 1e-6


def test_argmax_subcell_recovers_a_gaussian_peak():
    grid = ImageGrid(0.0, 0.0, 4.0, 20, 20)
    xs, ys = grid.centres(grid.full)
    true = (37.3, 41.8)
    v = np.exp(-((xs[None] - true[0]) ** 2 + (ys[:, None] - true[1]) ** 2) / (2 * 5.0 ** 2))
    x, y, _ = argmax_location(v, grid.full, grid)
    assert abs(x - true[0]) < 0.05 and abs(y - true[1]) < 0.05


def test_clamped_frame_pulls_the_track():
    grid = ImageGrid(0.5, 0.5, 1.0, 30, 30)
    e = np.full((10, 30, 30), 1e-6)
    e[:, 10, 10] = 1.0  # the detector insists on (10.5, 10.5)
    kernel = gaussian_kernel(3.0, 1.0)
    emission = lambda t, b: e[t, b[0]:b[1], b[2]:b[3]]  # noqa: E731
    fwd, _ = forward(emission, 10, grid, kernel, [grid.full] * 10, prune=0.0, clamp={5: (20.5, 12.5)})
    x, y, _ = argmax_location(fwd.values[5], fwd.boxes[5], grid, subcell=False)
    assert (x, y) == (20.5, 12.5)


def test_heavy_tailed_mixture_matches_dense_reference():
    from mosculp.keypoints.hmm import transition

    rng = np.random.default_rng(3)
    grid = ImageGrid(1.0, 1.0, 2.0, 10, 12)
    e = _random_emissions(rng, 10, grid.rows, grid.cols)
    trans = transition(3.0, 2.0, jump_fraction=0.1, jump_sigma_px=9.0)
    assert len(trans.components) == 2
    ref_alpha, ref_gamma = _brute_force(e, dense_transition(grid, trans))
    emission = lambda t, b: e[t, b[0]:b[1], b[2]:b[3]]  # noqa: E731
    fwd, ems = forward(emission, len(e), grid, trans, [grid.full] * len(e), prune=0.0)
    assert np.abs(np.array([v.ravel() for v in fwd.values]) - ref_alpha).max() < 1e-6
    got = np.array([v.ravel() for v in backward_marginals(fwd, ems, grid, trans).values])
    assert np.abs(got - ref_gamma).max() < 1e-6
