"""Choosing and following one person among several."""
import numpy as np
import pytest

from mosculp.errors import NoPersonError
from mosculp.keypoints.blazepose import PersonDetection, PersonROI, roi_from_alignment
from mosculp.keypoints.tracker import _nearest, _pick


def _person(x, size):
    box = np.array([x - size / 2, 100, x + size / 2, 100 + size], float)
    kps = np.array([[x, 100 + size], [x, 100 + size - size / 1.25], [x, 150], [x, 120]], float)
    return PersonDetection(box, kps, 0.9)


def test_largest_by_default_and_kth_from_the_left():
    people = sorted([_person(300, 80), _person(100, 200), _person(600, 120)], key=lambda p: p.box[0])
    assert _pick(people, None).box[0] == pytest.approx(0.0)  # the 200-px one (largest body circle), leftmost
    assert _pick(people, 2).box[0] == pytest.approx(260.0)
    assert _pick(people, 3).box[0] == pytest.approx(540.0)
    with pytest.raises(NoPersonError, match="asked for person 4.*shows 3"):
        _pick(people, 4)


def test_redetection_continues_the_same_person():
    last = PersonROI(610, 180, 150, 0.0)
    people = [_person(100, 200), _person(620, 120)]
    assert _nearest(people, last) is people[1]
    assert _nearest([_person(100, 200)], last) is None  # someone else, far away: not our person


def test_roi_is_upright_for_a_standing_person():
    roi = roi_from_alignment(np.array([500.0, 600.0]), np.array([500.0, 300.0]), 1.25)
    assert roi.rotation == pytest.approx(0.0) and roi.size == pytest.approx(750.0)
    a = roi.crop_to_image()
    assert np.allclose(a[:, :2] @ [128, 128] + a[:, 2], [500, 600])  # crop centre -> hips
