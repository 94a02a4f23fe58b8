"""The BlazePose models: read out of the mediapipe wheel by install.sh, checked at install and at load.

A missing or wrong model is a one-line error naming the fix; mediapipe itself is never imported.
The tests that break models point ``blazepose.MODELS_DIR`` at a temporary folder.
"""
import os
import shutil
import subprocess
import sys
import zipfile

import numpy as np
import pytest

from mosculp import cli
from mosculp.errors import SetupError
from mosculp.keypoints import blazepose

REAL_DIR = blazepose.MODELS_DIR


def _one_line_fix(e: SetupError) -> str:
    msg = str(e)
    assert "\n" not in msg and "bash install.sh" in msg, msg
    return msg


def _fake_wheel(path, damage: str | None = None):
    """A zip holding the real models at their wheel paths (``damage``: that model's bytes changed)."""
    with zipfile.ZipFile(path, "w") as z:
        for name, (file, member, _, _) in blazepose.MODELS.items():
            data = bytearray(open(os.path.join(REAL_DIR, file), "rb").read())
            if name == damage:
                data[len(data) // 2] ^= 0xFF
            z.writestr(member, bytes(data))
    return str(path)


def test_installed_models_check_out():
    for name, (file, _, size, _) in blazepose.MODELS.items():
        path = blazepose.model_path(name)
        assert path == os.path.join(REAL_DIR, file) and os.path.getsize(path) == size


def test_missing_model_is_a_one_line_error_naming_the_fix(tmp_path, monkeypatch):
    monkeypatch.setattr(blazepose, "MODELS_DIR", str(tmp_path))
    for name in blazepose.MODELS:
        with pytest.raises(SetupError, match="is missing") as e:
            blazepose.model_path(name)
        _one_line_fix(e.value)


def test_wrong_model_is_a_one_line_error_naming_the_fix(tmp_path, monkeypatch):
    monkeypatch.setattr(blazepose, "MODELS_DIR", str(tmp_path))
    (file, _, size, _), (other, _, _, _) = blazepose.MODELS["detector"], blazepose.MODELS["landmarks"]
    (tmp_path / file).write_bytes(b"\0" * size)  # the right size, the wrong bytes: the hash tells
    with pytest.raises(SetupError, match="SHA-256") as e:
        blazepose.model_path("detector")
    _one_line_fix(e.value)
    shutil.copy(os.path.join(REAL_DIR, file), tmp_path / other)  # the other model under this one's name
    with pytest.raises(SetupError, match="bytes, expected") as e:
        blazepose.model_path("landmarks")
    _one_line_fix(e.value)


def test_install_reads_the_models_out_of_the_wheel_and_checks_them(tmp_path, monkeypatch):
    target = tmp_path / "models"
    monkeypatch.setattr(blazepose, "MODELS_DIR", str(target))
    assert blazepose.install_models(_fake_wheel(tmp_path / "good.whl")) == str(target)
    for name in blazepose.MODELS:
        assert blazepose.model_path(name).startswith(str(target))
    before = (target / blazepose.MODELS["landmarks"][0]).read_bytes()
    with pytest.raises(SetupError, match="not the expected BlazePose landmarks model"):
        blazepose.install_models(_fake_wheel(tmp_path / "bad.whl", damage="landmarks"))
    assert (target / blazepose.MODELS["landmarks"][0]).read_bytes() == before  # a bad wheel replaces nothing
    assert sorted(os.listdir(target)) == sorted(f for f, *_ in blazepose.MODELS.values())  # no leftovers
    with zipfile.ZipFile(tmp_path / "empty.whl", "w") as z:
        z.writestr("mediapipe/__init__.py", "")
    with pytest.raises(SetupError, match="has no mediapipe/modules/"):
        blazepose.install_models(str(tmp_path / "empty.whl"))


def test_command_line_says_the_fix_in_one_line(tmp_path, monkeypatch, capsys):
    import cv2

    frames = tmp_path / "frames"
    frames.mkdir()
    cv2.imwrite(str(frames / "0001.png"), np.full((64, 64, 3), 128, np.uint8))
    monkeypatch.setattr(blazepose, "MODELS_DIR", str(tmp_path / "nowhere"))
    assert cli.main(["track", str(frames), "-o", str(tmp_path / "work"), "-q"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("mosculp: error: the BlazePose") and err.endswith("run `bash install.sh`"), err
    assert "\n" not in err, err


def test_models_load_without_mediapipe():
    """BlazePose runs with mediapipe unimportable (this machine may still have it installed)."""
    code = ("import sys; sys.modules['mediapipe'] = None\n"
            "from mosculp.keypoints.blazepose import BlazePose, DetectorConfig\n"
            "BlazePose(DetectorConfig(num_threads=1))\n"
            "print('ok')")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0 and out.stdout.strip() == "ok", out.stderr


HEAVY_SRC = os.path.join(os.path.dirname(__file__), "..", "web", "node_modules", "@mediapipe", "pose",
                         "pose_landmark_heavy.tflite")


@pytest.mark.skipif(not os.path.exists(HEAVY_SRC), reason="npm's @mediapipe/pose is not installed (install.sh needs npm)")
def test_heavy_model_installs_checked_and_gives_the_same_pose(tmp_path, monkeypatch):
    """--detector heavy: the npm file is copied with its size and hash checked (a changed byte is
    refused in one line), and on a rendered frame it finds the same joints as full within a few px."""
    bad = tmp_path / "bad.tflite"
    data = bytearray(open(HEAVY_SRC, "rb").read())
    data[len(data) // 2] ^= 0xFF
    bad.write_bytes(bytes(data))
    monkeypatch.setattr(blazepose, "MODELS_DIR", str(tmp_path / "models"))
    with pytest.raises(SetupError) as e:
        blazepose.install_heavy(str(bad))
    assert "\n" not in str(e.value) and "heavy" in str(e.value)
    monkeypatch.setattr(blazepose, "MODELS_DIR", REAL_DIR)
    blazepose.install_heavy(HEAVY_SRC)
    from mosculp.config import DetectorConfig
    from mosculp.demo import make_demo_clip
    from mosculp.video import iter_frames
    clip = make_demo_clip(tmp_path / "demo.mp4", frames=2, width=640, height=360, device="cpu")
    img = list(iter_frames(clip))[1]
    out = {}
    for model in ("full", "heavy"):
        bp = blazepose.BlazePose(DetectorConfig(model=model))
        person = bp.detect_people(img)[0]
        out[model] = bp.landmarks(img, bp.roi_from_detection(person))["landmarks"][:33, :2]
    d = np.linalg.norm(out["full"] - out["heavy"], axis=-1)
    print(f"full vs heavy on a rendered frame: median {np.median(d):.2f} px, max {d.max():.2f}")
    assert np.median(d) < 6
    with pytest.raises(SystemExit):
        cli.build_parser().parse_args(["track", "x.mp4", "-o", str(tmp_path), "--detector", "huge"])
