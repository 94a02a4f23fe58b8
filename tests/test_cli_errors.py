"""Bad input through the real command line: one ``mosculp: error:`` line, exit code 2, no traceback.

Each test runs ``python3 -m mosculp.cli track`` in a subprocess, in the
folder holding the input so the file is named as the user typed it.
"""
import cv2
import numpy as np
import pytest

from mosculp.testing.cli import assert_user_error, error_lines, run_cli
from mosculp.testing.clips import level_frames, truncate, write_clip, write_empty_clip, write_images


def _track(tmp_path, video, *extra):
    return run_cli("track", str(video), "-o", "work", "-q", *extra, cwd=tmp_path)


def test_text_file_named_mp4(tmp_path):
    (tmp_path / "holiday.mp4").write_text("not a video, just some text\n")
    assert_user_error(_track(tmp_path, "holiday.mp4"), "holiday.mp4", "not a readable video")


def test_mp4_cut_in_half(tmp_path):
    write_clip(tmp_path / "clip.mp4", level_frames(20, 64, 48, noise=16))  # index (moov) at the end
    truncate(tmp_path / "clip.mp4", 0.5)
    line = assert_user_error(_track(tmp_path, "clip.cut.mp4"), "clip.cut.mp4", "truncated", "moov")
    assert "no index" in line


@pytest.mark.parametrize("suffix", [".mp4", ".mkv"])
def test_zero_frames(tmp_path, suffix):
    write_empty_clip(tmp_path / f"nothing{suffix}")
    assert_user_error(_track(tmp_path, f"nothing{suffix}"), f"nothing{suffix}", "contains no video frames")


def test_missing_path(tmp_path):
    assert_user_error(_track(tmp_path, "missing.mp4"), "missing.mp4", "no such file or folder")


def test_empty_file(tmp_path):
    (tmp_path / "zero.mov").write_bytes(b"")
    assert_user_error(_track(tmp_path, "zero.mov"), "zero.mov", "empty file")


def test_empty_folder(tmp_path):
    (tmp_path / "frames").mkdir()
    (tmp_path / "frames" / "readme.txt").write_text("no images here")
    assert_user_error(_track(tmp_path, "frames"), "frames", "folder holds no images")


def test_start_past_the_end(tmp_path):
    write_clip(tmp_path / "short.mp4", level_frames(10, 64, 48))
    assert_user_error(_track(tmp_path, "short.mp4", "--start", "10"),
                      "short.mp4", "has 10 frames", "--start 10 is past the end")


def test_start_past_the_end_of_image_folder(tmp_path):
    write_images(tmp_path / "seq", level_frames(3, 40, 30))
    assert_user_error(_track(tmp_path, "seq", "--start", "5"), "seq", "has 3 frames", "start 5 is past the end",
                      allow_native_noise=True)


def test_empty_and_negative_range(tmp_path):
    write_clip(tmp_path / "r.mp4", level_frames(10, 64, 48))
    assert_user_error(_track(tmp_path, "r.mp4", "--start", "5", "--end", "5"), "r.mp4", "empty frame range",
                      allow_native_noise=True)
    assert_user_error(_track(tmp_path, "r.mp4", "--start", "-1"), "r.mp4", "starts at -1",
                      allow_native_noise=True)


def _background(n=20, w=128, h=96, textured=True):
    if not textured:
        return [np.full((h, w, 3), (90, 120, 150), np.uint8)] * n
    rng = np.random.default_rng(0)
    tex = cv2.GaussianBlur(rng.integers(0, 256, (h, w, 3)).astype(np.uint8), (0, 0), 3)
    tex = cv2.normalize(tex, None, 0, 255, cv2.NORM_MINMAX)
    return [np.roll(tex, 2 * i, axis=1) for i in range(n)]  # a slow pan


@pytest.mark.parametrize("textured", [True, False], ids=["textured", "plain"])
def test_no_person(tmp_path, textured):
    """The real BlazePose on an empty scene."""
    write_clip(tmp_path / "empty_room.mp4", _background(textured=textured))
    proc = _track(tmp_path, "empty_room.mp4")
    assert_user_error(proc, "empty_room.mp4", "no person found in any frame", allow_native_noise=True)
    assert not (tmp_path / "work" / "keypoints.npz").exists()


def test_truncated_download_warns_then_uses_the_good_frames(tmp_path):
    """Header intact, data cut off: a warning with the good frame count; the run goes on
    (here to the no-person error, the clip being empty of people)."""
    # Fresh noise each frame: every frame costs about the same bytes, so the cut keeps about half.
    write_clip(tmp_path / "dl.mp4", level_frames(30, 96, 64, noise=16),
               container_options={"movflags": "faststart"})
    truncate(tmp_path / "dl.mp4", 0.5)
    proc = _track(tmp_path, "dl.cut.mp4")
    lines = error_lines(proc, allow_native_noise=True)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr, proc.stderr
    assert len(lines) == 2, lines
    assert lines[0].startswith("mosculp: warning: dl.cut.mp4: truncated or damaged: the video breaks off after ")
    n = int(lines[0].split("breaks off after ")[1].split()[0])
    assert 5 <= n < 30
    assert lines[1] == "mosculp: error: dl.cut.mp4: no person found in any frame"
