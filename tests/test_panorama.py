"""A turning camera's geometry (issue 25): keypoints moved into the reference camera, the panorama's
camera, the frame <-> panorama warps and the depth conversion, checked against direct projection."""
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from mosculp.body.moving import apply_homographies, intrinsics, reference_to_frames, to_reference
from mosculp.render.panorama import (box_of, depth_factor, footprint, frame_intrinsics, frame_to_reference,
                                     panorama, warp_into)

W, H = 640, 360


def pan(T: int = 9, degrees: float = 40.0, zoom: float = 0.2):
    """(T, 3, 3) camera_t_from_reference panning about y (and tilting a little), (T,) focal px."""
    a = np.linspace(-degrees / 2, degrees / 2, T)
    R = Rotation.from_euler("yx", np.stack([a, 0.1 * a], 1), degrees=True).as_matrix()
    f = 700.0 * (1 + zoom * np.linspace(0, 1, T))
    return R, f


def project(K, X):
    p = X @ K.T
    return p[..., :2] / p[..., 2:3]


def test_keypoints_move_into_the_reference_camera_exactly():
    R, f = pan()
    rng = np.random.default_rng(0)
    X = rng.uniform([-2, -1, 4], [2, 1, 8], (len(f), 5, 3))                  # reference camera frame, m
    c = (W / 2, H / 2)
    f_ref = 800.0
    seen = np.stack([project(intrinsics(ft, c), X[t] @ R[t].T) for t, ft in enumerate(f)])   # each frame's px
    moved = apply_homographies(to_reference(R, f, c, f_ref), seen)
    assert np.abs(moved - project(intrinsics(f_ref, c), X)).max() < 1e-6
    back = reference_to_frames(moved.astype(np.float32), R, f, (W, H), f_ref)
    assert np.abs(back - seen).max() < 1e-2
    seen[2, 1] = np.nan
    assert np.isnan(apply_homographies(to_reference(R, f, c, f_ref), seen)[2, 1]).all()


def test_panorama_camera_sees_what_each_frame_sees():
    R, f = pan()
    K_ref = intrinsics(750.0, (W / 2, H / 2))
    Kf = frame_intrinsics(K_ref, f, 1.0, 1.0)
    pano = panorama(K_ref, Kf, R, (W, H), max_side=100000)
    assert pano.scale == 1.0 and pano.size[0] > W * 1.5          # a 40 degree pan widens the view
    rng = np.random.default_rng(1)
    for t in (0, 4, 8):
        X = rng.uniform([-1, -0.5, 3], [1, 0.5, 6], (20, 3)) @ R[t]          # in view of frame t (its axis +z)
        in_frame = project(Kf[t], X @ R[t].T)
        in_pano = project(pano.K, X)
        assert np.abs(apply_homographies(pano.from_frame[t][None], in_frame[None])[0] - in_pano).max() < 1e-6
        x0, y0, x1, y1 = box_of(pano.from_frame[t], (W, H), pano.size)
        assert (in_pano[:, 0] >= x0).all() and (in_pano[:, 0] < x1).all()
        assert (in_pano[:, 1] >= y0).all() and (in_pano[:, 1] < y1).all()
    capped = panorama(K_ref, Kf, R, (W, H), max_side=800)
    assert max(capped.size) <= 800 and capped.scale < 1
    # every frame's footprint lies inside the canvas, and together they cover most of it
    cover = np.zeros(pano.size[::-1], bool)
    for t in range(len(f)):
        cover |= footprint(pano.from_frame[t], (W, H), pano.size)
    assert 0.6 < cover.mean() <= 1.0


def test_depth_factor_turns_reference_depth_into_the_frames():
    R, f = pan(T=3, degrees=50)
    K_ref = intrinsics(750.0, (W / 2, H / 2))
    Kf = frame_intrinsics(K_ref, f, 1.0, 1.0)
    fac = depth_factor(Kf[2], R[2], (W, H))
    rng = np.random.default_rng(2)
    X = rng.uniform([-1, -0.5, 3], [1, 0.5, 6], (50, 3)) @ R[2]             # reference frame
    Xt = X @ R[2].T
    u = project(Kf[2], Xt)
    ok = (u[:, 0] > 0) & (u[:, 0] < W - 1) & (u[:, 1] > 0) & (u[:, 1] < H - 1)
    px = np.floor(u[ok]).astype(int)
    z_t = fac[px[:, 1], px[:, 0]] * X[ok, 2]
    assert np.abs(z_t / Xt[ok, 2] - 1).max() < 2e-3                       # (a pixel's ray, not the point's)


def test_warp_into_round_trip():
    R, f = pan(T=3, degrees=30, zoom=0.1)
    K_ref = intrinsics(700.0, (W / 2, H / 2))
    Kf = frame_intrinsics(K_ref, f, 1.0, 1.0)
    Hs = frame_to_reference(K_ref, Kf, R)
    yy, xx = np.mgrid[0:H, 0:W]
    img = ((np.sin(xx / 9.0) + np.cos(yy / 7.0)) * 60 + 128).astype(np.float32)
    M = np.array([[1, 0, W / 2], [0, 1, H / 2], [0, 0, 1.0]]) @ Hs[2]       # the whole frame on the target
    there = warp_into(img, M, (2 * W, 2 * H))
    back = warp_into(there, np.linalg.inv(M), (W, H))
    inner = (slice(40, H - 40), slice(40, W - 40))
    assert np.abs(back[inner] - img[inner]).mean() < 1.5
    assert np.isinf(warp_into(np.zeros((H, W), np.float32), Hs[2], (W, H), nearest=True, fill=np.inf)).any()


@pytest.mark.parametrize("zoom", [0.0, 0.25])
def test_static_camera_is_the_identity(zoom):
    K_ref = intrinsics(700.0, (W / 2, H / 2))
    R = np.repeat(np.eye(3)[None], 4, 0)
    f = np.full(4, 700.0)
    pano = panorama(K_ref, frame_intrinsics(K_ref, f, 1.0, 1.0), R, (W, H), max_side=10000)
    assert pano.size == (W, H)
    assert np.allclose(pano.from_frame, np.eye(3)) and np.allclose(pano.K, K_ref)


def test_travelling_homography_is_exact_on_the_persons_plane():
    """A camera that travels: frame t's pixels of points on the plane z = d (reference frame) land
    where the reference camera sees those points; points off the plane do not."""
    from scipy.spatial.transform import Rotation

    from mosculp.render.panorama import travelling_to_reference
    rng = np.random.default_rng(3)
    K_ref = np.array([[900.0, 0, 640], [0, 900, 360], [0, 0, 1]])
    K_t = np.array([[1000.0, 0, 640], [0, 1000, 360], [0, 0, 1]])
    R = Rotation.from_euler("xyz", [2, -5, 1], degrees=True).as_matrix()
    c, d = np.array([1.5, 0.1, 0.3]), 5.0
    H = travelling_to_reference(K_ref, K_t[None], R[None], c[None], np.array([d]))[0]
    X = np.c_[rng.uniform(-1, 1, (20, 2)), np.full(20, d)]
    for Z, exact in ((X, True), (X + [0, 0, 1.0], False)):
        x_t = (Z - c) @ R.T @ K_t.T
        x_t = x_t[:, :2] / x_t[:, 2:]
        q = np.c_[x_t, np.ones(len(x_t))] @ H.T
        q = q[:, :2] / q[:, 2:]
        ref = Z @ K_ref.T
        err = np.linalg.norm(q - ref[:, :2] / ref[:, 2:], axis=1).max()
        assert (err < 1e-6) if exact else (err > 10)


def test_travelling_panorama_holds_the_plate_and_the_person():
    """The canvas of a travelling camera holds every frame's plate footprint and the person's
    points; the plate keeps the rotation's map, the person the plane's."""
    from mosculp.render.panorama import frame_to_reference, panorama
    K = np.array([[800.0, 0, 320], [0, 800, 180], [0, 0, 1]])
    T = 5
    Ks, R = np.repeat(K[None], T, 0), np.repeat(np.eye(3)[None], T, 0)
    c = np.stack([np.linspace(0, 2.0, T), np.zeros(T), np.zeros(T)], 1)
    hold = np.stack([c[:, 0], np.zeros(T), np.full(T, 4.0)], 1)                # the person beside the camera
    p = panorama(K, Ks, R, (640, 360), 4000, centre=c, depth=np.full(T, 4.0), hold=hold)
    assert p.plate_from_frame is not None and not np.allclose(p.plate_from_frame, p.from_frame)
    A = p.plate_homographies() @ np.linalg.inv(frame_to_reference(K, Ks, R))
    assert np.allclose(A / A[:, 2:3, 2:3], A[0] / A[0, 2, 2])                  # one canvas map of the rotation's
    u = hold @ p.K.T
    u = u[:, :2] / u[:, 2:]
    assert ((u >= 0) & (u < np.array(p.size))).all()
    assert p.size[0] >= 320 + 2.0 * 800 / 4.0 + 0.1 * 360 - 2                 # wide enough for 2 m at 4 m, and a margin


def test_a_travelling_plate_takes_each_pixel_from_the_nearest_views():
    """``background_plate`` with each frame's distance from the reference view: where the nearest
    frames show the background, the far ones (whose warps disagree by their parallax) do not count;
    where only a far frame shows it free, that frame's pixels are the plate."""
    from mosculp.render.composite import background_plate
    H, W = 40, 60
    frames = np.stack([np.full((H, W, 3), v, np.uint8) for v in (100, 110, 200, 210)])
    masks = np.zeros((4, H, W), bool)
    masks[:2, :, :20] = True                      # the near frames have the person on the left third
    apart = np.array([0.0, 0.1, 2.0, 2.1])        # m from the reference camera
    plate = background_plate(frames, masks, dilate_px=1, apart=apart, reach=0.3)
    assert plate[20, 50].tolist() == [105] * 3     # the near frames' median; the far ones left out
    assert plate[20, 5].tolist() == [205] * 3      # only the far frames show it: theirs
    everyone = background_plate(frames, masks, dilate_px=1)
    assert everyone[20, 50].tolist() == [155] * 3  # the whole median mixes the two views
