"""The rendering window's fast restyling (render/preview.py) on a rendered dance_studio folder.

The work folder: a copy of ``$MOSCULP_PREVIEW_WORKDIR`` when set (a folder where ``mosculp
render --outputs still`` has run), else dance_studio tracked and fitted by the shared
``dance_fit`` fixture, then sculpted (its first 3 s) and rendered (still only) with the command line.
"""
import os
import shutil
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
from scipy.ndimage import distance_transform_edt

from mosculp.errors import MosculpError
from mosculp.sculpture.parts import ATOMIC_NAMES


@pytest.fixture(scope="module")
def workdir(request, tmp_path_factory):
    wd = tmp_path_factory.mktemp("preview") / "wd"
    given = os.environ.get("MOSCULP_PREVIEW_WORKDIR")
    if given:
        if not (Path(given) / "render" / "still.png").exists():
            pytest.skip(f"MOSCULP_PREVIEW_WORKDIR={given} holds no render/still.png")
        shutil.copytree(given, wd)
        (wd / "render" / "preview.npz").unlink(missing_ok=True)     # the fixture's preview builds its state
        return wd
    fit_wd, _ = request.getfixturevalue("dance_fit")          # skips without ../shared/data
    shutil.copytree(fit_wd, wd, ignore=shutil.ignore_patterns("sculpture", "render"))
    from mosculp.config import SculptConfig
    from mosculp.stages import sculpt
    sculpt.solid(wd, SculptConfig(end=90), body=request.getfixturevalue("body"))    # the sculpt stage, no print files
    r = subprocess.run([sys.executable, "-m", "mosculp.cli", "render", str(wd), "--outputs", "still", "-q"],
                       capture_output=True, text=True, timeout=3600, check=False)
    if r.returncode != 0:
        pytest.skip(f"the fixture could not be built: mosculp render failed: {r.stderr[-500:]}")
    return wd


@pytest.fixture(scope="module")
def preview(workdir):
    from mosculp.render.preview import Preview
    pv = Preview(workdir, device="cpu", keyframe_counts=[4])
    yield pv
    pv.release()


def _still(workdir) -> np.ndarray:
    return cv2.cvtColor(cv2.imread(str(workdir / "render" / "still.png")), cv2.COLOR_BGR2RGB)


def test_default_style_matches_the_still(preview, workdir):
    img = preview.image({})
    still = _still(workdir)
    assert img.shape == still.shape == (preview.H, preview.W, 3) and img.dtype == np.uint8
    mad = np.abs(img.astype(int) - still).mean()
    far = (np.abs(img.astype(int) - still).max(-1) > 24).mean()
    print(f"mean abs difference vs still.png {mad:.4f} (0-255); pixels off by > 24: {far:.2e}")
    assert mad < 0.5 and far < 1e-3


def test_toggling_a_part_changes_only_its_pixels(preview):
    base = {"shadows": False}
    lay = preview.layers(base)
    counts = np.bincount(lay["part"][lay["part"] >= 0], minlength=len(ATOMIC_NAMES))
    p = int(np.argsort(counts)[-2])                               # a part with many visible pixels
    others = [a for i, a in enumerate(ATOMIC_NAMES) if i != p]
    a, b = preview.image(base), preview.image(dict(base, parts=others))
    changed = (a != b).any(-1)
    was = lay["part"] == p
    print(f"part {ATOMIC_NAMES[p]}: visible {was.sum()} px, changed {changed.sum()} px")
    assert changed.sum() > 1000
    # outside the part only the front/behind MRF's decision may move, near it (its exact Potts
    # minimum over the overlap; 2026-12-17: 35 px, at most 13 px away; 2026-12-24, the display
    # simplified within the print's tolerance and the time tags from the moved parts' samples:
    # 114 px, at most 14.1 px away), and only where a person is
    outside = changed & ~was
    away = distance_transform_edt(~was)[outside]
    print(f"changed outside the part: {outside.sum()} px, at most {away.max(initial=0):.1f} px away")
    assert away.max(initial=0) <= 16
    assert outside.sum() < 0.01 * changed.sum() and np.isfinite(lay["person_depth"][outside]).all()


def test_transparency_blends_the_sculpture_with_what_is_behind(preview):
    opaque, half = preview.image({}).astype(float), preview.image({"transparency": 0.5}).astype(float)
    lay = preview.layers({})
    # sculpture in front, no person there: the plate is behind (the floor shadow falls elsewhere)
    m = lay["sculpture_front"] & ~np.isfinite(lay["person_depth"])
    plate = preview.plate * 255
    assert m.sum() > 10000
    err = np.abs(half[m] - (0.5 * opaque[m] + 0.5 * plate[m]))
    print(f"blend error {err.mean():.3f} (0-255) over {m.sum()} px")
    assert err.mean() < 1.5
    assert np.abs(half[m] - opaque[m]).mean() > 5


def test_the_last_part_or_light_cannot_be_deselected(preview):
    for style, needle in (({"parts": []}, "last part"), ({"lights": []}, "last light"),
                          ({"parts": ["tail"]}, "unknown body part"), ({"lights": ["moon"]}, "unknown light"),
                          ({"materials": "gold"}, "unknown material"), ({"transparency": 0.9}, "0-0.8"),
                          ({"background": "beach"}, "background"), ({"colour": 1}, "unknown style")):
        with pytest.raises(MosculpError, match=needle):
            preview.image(style)


def test_where_the_sculpture_is_nearer_it_shows_its_material(preview):
    """Where the sculpture is nearer than the person the pixel follows the sculpture's material;
    where the person is nearer it does not change with the material."""
    lay = preview.layers({})
    sd, pd = lay["sculpture_depth"], lay["person_depth"]
    both = np.isfinite(sd) & np.isfinite(pd)
    s_near = both & (sd < pd - 0.1) & lay["sculpture_front"]
    p_near = both & (pd < sd - 0.1) & ~lay["sculpture_front"]
    print(f"sculpture clearly nearer {s_near.sum()} px, person clearly nearer {p_near.sum()} px")
    assert s_near.sum() > 2000 and p_near.sum() > 500
    marble = preview.image({"materials": "marble"}).astype(int)
    tarp = preview.image({"materials": "tarp"}).astype(int)
    assert (marble[p_near] == tarp[p_near]).all()
    # tarp is blue, marble near white: the sculpture's pixels turn blue
    blue = tarp[..., 2] - tarp[..., 0]
    assert (blue[s_near] > 20).mean() > 0.95
    assert np.abs(marble[..., 2] - marble[..., 0])[s_near].mean() < 15


def test_saved_state_restyles_to_the_same_bytes(preview, workdir):
    """Issue 23 point 3: a Preview that reads the state another saved (``render/preview.npz``)
    gives the built one's images to the byte, keyframe counts prepared on use included; a
    changed input file changes the state's key."""
    from mosculp.render.preview import Preview
    assert not preview.loaded
    path = preview.save()
    assert path == workdir / "render" / "preview.npz"
    a, b = preview.sc.frames_span
    styles = [{}, {"keyframes": 6}, {"background": "scene"}, {"span": [a, (a + b) // 2]},
              {"materials": "marble,arms=metal", "transparency": 0.3}, {"lights": ["left"], "specular": False},
              {"parts": list(preview.sc.atomic[:2]), "shadows": False}]
    pv = Preview(workdir, device="cpu", keyframe_counts=[4], body=preview.sc.body)
    try:
        assert pv.loaded and pv.state_key() == preview.state_key()
        for style in styles:
            assert np.array_equal(pv.image(style), preview.image(style)), style
        with np.load(path) as z:
            saved = str(z["key"])
        assert saved == pv.state_key()
        display = workdir / "sculpture" / "display.npz"
        st = display.stat()
        os.utime(display, ns=(st.st_atime_ns, st.st_mtime_ns + 1_000_000))
        assert pv.state_key() != saved
        os.utime(display, ns=(st.st_atime_ns, st.st_mtime_ns))
    finally:
        pv.release()


def test_server_keeps_previews_of_the_last_jobs_only(workdir, tmp_path):
    """Issue 26 row 5: the server's previews are kept for the ``keep`` jobs viewed last; older
    ones are released (each holds a few hundred MB at 1280 px)."""
    from mosculp.web.styles import Previews
    pv = Previews(size=640, device="cpu", keep=2)
    jobs = {}
    for k in "abc":
        jobs[k] = tmp_path / k
        shutil.copytree(workdir, jobs[k])
    for k in ("a", "b", "a", "c"):
        img = pv.submit(k, jobs[k], {}).result()
        assert img.ndim == 3
    assert pv._pool.submit(pv.held).result() == ["a", "c"]     # b, viewed least recently, went
    pv.forget("a")
    assert pv._pool.submit(pv.held).result() == ["c"]


def test_keyframes_go_where_the_person_shows(workdir, tmp_path):
    """Issue 21: the still's keyframes (placed where the person shows, the default) each lie
    within the reach of their even places, score at least as well as the even places on the
    frame scores, and the still shows at least as much of each person, on average over the
    people, as with even places. (Over the people's pixels together the share also counts how
    much the people cover each other, which the placement does not aim at: on this clip with
    the height prior 0.767 placed against 0.793 even, while the moved people show 0.66 and 0.49
    where the even ones showed 0.53 and 0.51.)"""
    import json

    from mosculp.render.keyframes import REACH
    from mosculp.render.plate import keyframe_times
    shown = json.loads((workdir / "render" / "render.json").read_text())["still"]
    with np.load(workdir / "render" / "keyframe_scores.npz") as f:
        score = dict(zip(f["ts"].tolist(), f["score"].tolist()))
    even_wd = tmp_path / "even"
    shutil.copytree(workdir, even_wd)
    r = subprocess.run([sys.executable, "-m", "mosculp.cli", "render", str(even_wd), "--outputs", "still",
                        "--keyframe-place", "even", "-q"], capture_output=True, text=True, timeout=3600)
    assert r.returncode == 0, r.stderr
    even = json.loads((even_wd / "render" / "render.json").read_text())["still"]
    a, b = (int(round(float(x))) for x in json.loads((workdir / "sculpture" / "sculpture.json").read_text())["frames"])
    assert even["keyframes"] == list(keyframe_times((a, b), 4))
    spacing = (b - a) / 3
    moved = np.abs(np.array(shown["keyframes"]) - even["keyframes"])
    assert np.all(moved <= REACH * spacing + 1e-6), moved
    assert sum(score[t] for t in shown["keyframes"]) >= sum(score[t] for t in even["keyframes"])
    print(f"person shown: even {even['person_shown_mean']:.3f} {even['keyframes']}, "
          f"placed {shown['person_shown_mean']:.3f} {shown['keyframes']}")
    assert shown["person_shown_mean"] >= even["person_shown_mean"] - 0.01
