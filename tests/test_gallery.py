"""The gallery's checks (benchmarks/gallery.py) on made-up arrays and a made-up work folder."""
import importlib.util
import json
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from mosculp.body.model import KP

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def gallery():
    spec = importlib.util.spec_from_file_location("gallery", ROOT / "benchmarks" / "gallery.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules["gallery"] = mod                    # its dataclasses look their module up
    spec.loader.exec_module(mod)
    return mod


def test_floor_angles(gallery):
    level = np.array([0, -1.0, 0, 1.0])
    assert gallery._floor_angles(level) == pytest.approx((0.0, 0.0), abs=1e-9)
    rolled = np.array([np.sin(np.radians(12)), -np.cos(np.radians(12)), 0, 1.0])
    assert gallery._floor_angles(rolled) == pytest.approx((12.0, 0.0), abs=1e-9)
    pitched = np.array([0, -np.cos(np.radians(20)), -np.sin(np.radians(20)), 1.0])   # camera looking down
    assert gallery._floor_angles(pitched) == pytest.approx((0.0, 20.0), abs=1e-9)
    # the gallery's own functions and mosculp.body.floor's (when it is there) agree
    angles, below = gallery.floor_functions()
    assert angles(pitched) == pytest.approx(gallery._floor_angles(pitched), abs=1e-9)
    # the roll is measured on the image plane: a pitch does not change it
    n = np.array([np.sin(np.radians(5)), -np.cos(np.radians(5)), 0.5])
    assert gallery._floor_angles(np.r_[n, 1.0])[0] == pytest.approx(5.0, abs=1e-9)


def test_below_floor_share(gallery):
    floor = np.array([0, -2.0, 0, 2.0])             # y = 1 m, up = -y; not unit length on purpose
    X = np.zeros((10, 23, 3))
    X[..., 1] = 0.5                                  # 0.5 m above the floor
    X[:3, 4, 1] = 1.10                               # frames 0-2: a keypoint 10 cm under
    X[3, 4, 1] = 1.04                                # frame 3: 4 cm under, within the tolerance
    X[4] = np.nan                                    # a frame without keypoints is left out
    assert gallery._below_floor_share(X, floor, tol=0.05) == pytest.approx(3 / 9)
    assert gallery._below_floor_share(X, floor, tol=0.02) == pytest.approx(4 / 9)


def test_floating_share(gallery):
    floor = np.array([0, -2.0, 0, 2.0])             # y = 1 m, up = -y; not unit length on purpose
    X = np.zeros((10, 23, 3))
    X[..., 1] = 0.5                                  # the lowest point 0.5 m above the floor
    X[:6, :, 1] = 0.9                                # frames 0-5: 10 cm above
    X[6, :, 1] = 0.74                                # frame 6: 26 cm above
    X[7, 3, 1] = 1.2                                 # frame 7: one keypoint under: on the floor
    X[8] = np.nan                                    # a frame without keypoints is left out
    assert gallery.floating_share(X, floor) == pytest.approx(2 / 9)      # frames 6 and 9
    assert gallery.floating_share(X, floor, tol=0.05) == pytest.approx(8 / 9)


def _layers(H=40, W=60):
    pd = np.full((H, W), np.inf, np.float16)
    sd = np.full((H, W), np.inf, np.float16)
    pd[10:30, 10:30] = 3.0                           # a person, 400 px
    sd[10:30, 20:40] = 2.0                           # the sculpture in front of its right half
    front = np.isfinite(sd)
    K = np.array([[50.0, 0, W / 2], [0, 50.0, H / 2], [0, 0, 1]])
    return {"person_depth": pd, "sculpture_depth": sd, "sculpture_front": front, "K": K}


def test_keyframe_visibility(gallery):
    L = _layers()
    assert gallery.keyframe_visibility(L) == pytest.approx(0.5)
    # sculpture_front outside the sculpture does not hide the person
    L["sculpture_front"] = np.ones_like(L["sculpture_front"])
    assert gallery.keyframe_visibility(L) == pytest.approx(0.5)
    pf = np.zeros(L["person_depth"].shape, bool)
    pf[10:30, 10:15] = True                          # the renderer's own layer wins when present
    L["person_front"] = pf
    assert gallery.keyframe_visibility(L) == pytest.approx(0.25)


def test_head_visibility(gallery):
    L = _layers()
    X = np.zeros((2, 23, 3))
    X[..., 2] = 3.0
    K = L["K"]

    def at(u, v):                                    # the camera-frame point 3 m away seen at (u, v) px
        return [(u - K[0, 2]) * 3 / K[0, 0], (v - K[1, 2]) * 3 / K[1, 1], 3.0]
    heads = [KP[n] for n in gallery.HEAD_KP]
    X[0, heads] = at(12.5, 15.5)                     # frame 0: every head point on the shown half
    X[1, heads] = at(35.5, 15.5)                     # frame 1: behind the sculpture
    X[1, heads[0]] = at(14.5, 20.5)                  # but its nose shows
    assert gallery.head_visibility(L, X, [0, 1], radius=1) == pytest.approx([1.0, 0.2])


def test_upright_and_in_frame(gallery):
    floor = np.array([0, -1.0, 0, 1.0])
    X = np.zeros((4, 23, 3))
    for n in gallery.HEAD_KP:
        X[:, KP[n], 1] = -0.7                        # head 1.7 m over the floor
    for n in gallery.ANKLE_KP:
        X[:, KP[n], 1] = 0.95
    X[3] *= -1                                       # one frame upside down
    assert gallery.upright_share(X, floor) == pytest.approx(0.75)
    K = np.array([[100.0, 0, 50], [0, 100.0, 50], [0, 0, 1]])
    V = np.array([[0, 0, 2.0], [0.4, 0, 2.0], [2.0, 0, 2.0], [0, 0, -1.0]])   # in, in, right of, behind
    assert gallery.in_frame_share(V, np.eye(4), K, (100, 100)) == pytest.approx(0.5)


def test_workdir_checks(gallery, tmp_path):
    """Verdicts from a made-up fit and still: what passes and fails, and which are only reported."""
    from mosculp.workdir import WorkDir
    wd = WorkDir(tmp_path)
    wd.render_dir.mkdir()
    wd.track_json.write_text(json.dumps({"frames": 5, "absent_frames": [2, 3]}))
    X = np.zeros((5, 23, 3))
    X[..., 2] = 3.0
    X[:, [KP["left_ankle"], KP["right_ankle"]], 1] = 0.9
    X[:, [KP[n] for n in gallery.HEAD_KP], 1] = -0.7
    fit = SimpleNamespace(floor=np.array([np.sin(np.radians(15)), -np.cos(np.radians(15)), 0, 1.0]),
                          keypoints3d=X, world_from_camera=np.eye(4))
    body = gallery.body_checks(fit)
    got = {c.name: c for c in body}
    assert got["floor roll"].value == pytest.approx(15.0) and got["floor roll"].ok is False
    assert got["floor pitch"].ok is None
    assert got["below floor"].value == 0.0 and got["below floor"].ok is True
    assert got["upright"].value == 1.0 and got["upright"].ok is True
    assert got["on the floor"].value == 0.0 and got["on the floor"].ok is True    # ankles about 10 cm over
    fit.keypoints3d = X - [0, 0.5, 0]                                              # all 60 cm over
    assert {c.name: c for c in gallery.body_checks(fit)}["on the floor"].ok is False
    fit.keypoints3d = X
    ab = gallery.absent_check(wd)
    assert ab.value == 2 and ab.ok is None and "2 of 5" in ab.text
    st = {c.name: c for c in gallery.still_checks(_layers(), fit, [0, 4], enforce_heads=True)}
    assert st["keyframe visibility"].value == pytest.approx(0.5) and st["keyframe visibility"].ok is True
    assert st["heads visible"].ok is False                      # the heads project off the person
    assert st["still not empty"].value == pytest.approx(400 / 2400) and st["still not empty"].ok is True
    assert gallery.still_checks(_layers(), fit, [0], enforce_heads=False)[1].ok is None


def test_straight_seam_share(gallery):
    present = np.zeros((60, 60), bool)
    present[10:50, 10:50] = True                     # a person, 40 x 40 px
    box = present.copy()
    box[:, 30:] = False                              # covered right of a vertical edge: one 40 px seam
    assert gallery.straight_seam_share(present, box, 30) == pytest.approx(1.0)
    assert gallery.straight_seam_share(present, box, 41) == 0.0
    yy, xx = np.mgrid[:60, :60]
    diag = present & (xx < yy)                       # a diagonal boundary: steps of 1 px, no long run
    assert gallery.straight_seam_share(present, diag, 5) == 0.0
    mixed = box.copy()
    by, bx = np.mgrid[30:50, 10:20]
    mixed[30:50, 10:20] = bx - 10 < by - 30          # a diagonal cut in the shown side, away from the seam
    share = gallery.straight_seam_share(present, mixed, 30)
    v = present[:, :-1] & present[:, 1:] & (mixed[:, :-1] != mixed[:, 1:])
    h = present[:-1] & present[1:] & (mixed[:-1] != mixed[1:])
    assert share == pytest.approx(40 / (v.sum() + h.sum()))   # the vertical seam alone is long
    assert gallery.straight_seam_share(present, present, 5) == 0.0


def test_scene_check(gallery):
    """The scene's bodies check reads render.json's share against its bar, and is absent without a scene."""
    assert gallery.scene_check({"scene": {"bodies_shown_share": 0.92}}).ok is True
    assert gallery.scene_check({"scene": {"bodies_shown_share": 0.2}}).ok is False
    assert gallery.scene_check({"still": {}}) is None
    assert gallery.scene_check({"scene": {"keyframe_bodies": 0, "bodies_shown_share": None}}) is None
