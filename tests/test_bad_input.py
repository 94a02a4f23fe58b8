"""The bad-input matrix (issue 7): each awkward input through the command line (``mosculp run``
or ``mosculp track``, the stage where it matters) and through the Python API, each test named
after the behaviour a user would expect. Errors are one ``mosculp: error:`` line, exit code 2,
no traceback; the API raises a :class:`~mosculp.errors.MosculpError` with the same words."""
import json
import resource
import subprocess
import sys

import av
import cv2
import numpy as np
import pytest

from mosculp import pipeline
from mosculp.config import TrackConfig
from mosculp.errors import MosculpError, NoPersonError, VideoError
from mosculp.keypoints.blazepose import DetectorConfig
from mosculp.keypoints.temporal import Track
from mosculp.testing.cli import assert_user_error, error_lines, run_cli
from mosculp.testing.clips import level_frames, patch_rotation, truncate, write_clip, write_empty_clip
from mosculp.testing.data import SHARED_DATA

# real clips: the tests that cut frames from them skip when they are absent (_frames); the rest
# of the matrix needs none (a module-level skip here used to break collection without them)
DANCE = SHARED_DATA / "clips" / "dance_studio.mp4"
TAIJI = SHARED_DATA / "clips" / "taiji.mp4"


def _frames(path, start, n, size=(640, 360)):
    """Frames [start, start + n) of a real clip, resized to ``size`` (None: as they are)."""
    from mosculp.video import iter_frames
    if not path.exists():
        pytest.skip(f"{path} is absent")
    return [f if size is None else cv2.resize(f, size, interpolation=cv2.INTER_AREA)
            for f in iter_frames(path, start, start + n)]


def _run(tmp_path, video, *extra, timeout=900):
    return run_cli("run", str(video), "-o", "work", "-q", "--outputs", "still", "--parts", "arms",
                   "--detail", "10", "--collection", "0", "--format", "stl", "--size", "480", *extra,
                   cwd=tmp_path, timeout=timeout)


def _api_track(video, wd, **kw):
    return pipeline.track(video, wd, TrackConfig(overlay=False, **kw), progress=False)


# ---- not a video / truncated / zero frames: a clear error before any model loads ----------------

@pytest.mark.parametrize("way", ["cli", "api"])
def test_not_a_video_is_refused_by_name(tmp_path, way):
    (tmp_path / "holiday.mp4").write_text("not a video, just some text\n")
    if way == "cli":
        assert_user_error(_run(tmp_path, "holiday.mp4"), "holiday.mp4", "not a readable video")
    else:
        with pytest.raises(VideoError, match="not a readable video"):
            pipeline.run(tmp_path / "holiday.mp4", tmp_path / "work", progress=False, log=lambda m: None)
    assert not (tmp_path / "work" / "keypoints.npz").exists()


@pytest.mark.parametrize("way", ["cli", "api"])
def test_truncated_mp4_without_index_says_truncated(tmp_path, way):
    write_clip(tmp_path / "clip.mp4", level_frames(20, 64, 48, noise=16))  # index (moov) at the end: lost
    cut = truncate(tmp_path / "clip.mp4", 0.5)
    if way == "cli":
        assert_user_error(_run(tmp_path, cut.name), cut.name, "truncated")
    else:
        with pytest.raises(VideoError, match="truncated"):
            pipeline.run(cut, tmp_path / "work", progress=False, log=lambda m: None)


def test_truncated_download_keeps_the_good_frames(tmp_path):
    """Header intact, data cut: a warning with the good frame count, then tracking on those."""
    frames = _frames(DANCE, 60, 30)
    write_clip(tmp_path / "dl.mp4", frames, fps=30, container_options={"movflags": "faststart"})
    cut = truncate(tmp_path / "dl.mp4", 0.5)
    proc = run_cli("track", cut.name, "-o", "work", "-q", "--no-overlay", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    warn = [ln for ln in error_lines(proc, allow_native_noise=True) if "truncated or damaged" in ln]
    assert len(warn) == 1, proc.stderr
    n = json.loads((tmp_path / "work" / "track.json").read_text())["frames"]
    assert 5 <= n < 30


@pytest.mark.parametrize("way", ["cli", "api"])
def test_zero_frames_says_no_video_frames(tmp_path, way):
    clip = write_empty_clip(tmp_path / "nothing.mp4")
    if way == "cli":
        assert_user_error(_run(tmp_path, clip.name), clip.name, "no video frames")
    else:
        with pytest.raises(VideoError, match="no video frames"):
            pipeline.run(clip, tmp_path / "work", progress=False, log=lambda m: None)


# ---- one frame: a statue -------------------------------------------------------------------------

@pytest.mark.slow
def test_one_frame_makes_a_statue(tmp_path):
    """A single frame is a valid clip: the sculpture is the body in that pose, printable."""
    import trimesh
    write_clip(tmp_path / "one.mp4", _frames(DANCE, 100, 1), fps=30)
    proc = _run(tmp_path, "one.mp4")
    assert proc.returncode == 0, proc.stderr
    wd = tmp_path / "work"
    assert json.loads((wd / "track.json").read_text())["frames"] == 1
    sj = json.loads((wd / "sculpture" / "sculpture.json").read_text())
    assert sj["samples"] == 1
    mesh = trimesh.load(wd / "sculpture" / "sculpture.stl")
    assert mesh.is_watertight and mesh.volume > 0
    assert cv2.imread(str(wd / "render" / "still.png")).shape[:2] == (270, 480)


# ---- no person / several people ------------------------------------------------------------------

def _empty_room(n=12, w=160, h=120):
    rng = np.random.default_rng(1)
    tex = cv2.GaussianBlur(rng.integers(0, 256, (h, w, 3)).astype(np.uint8), (0, 0), 3)
    return [np.roll(tex, 2 * i, axis=1) for i in range(n)]


@pytest.mark.parametrize("way", ["cli", "api"])
def test_no_person_says_so_and_writes_nothing(tmp_path, way):
    write_clip(tmp_path / "empty_room.mp4", _empty_room())
    if way == "cli":
        assert_user_error(_run(tmp_path, "empty_room.mp4"), "empty_room.mp4", "no person found in any frame",
                          allow_native_noise=True)
    else:
        with pytest.raises(NoPersonError, match="no person found in any frame"):
            pipeline.run(tmp_path / "empty_room.mp4", tmp_path / "work", progress=False, log=lambda m: None)
    assert not (tmp_path / "work" / "keypoints.npz").exists()


def _two_people(tmp_path, n=10):
    """The dancer on the left, the tai chi man (smaller in the frame) on the right: the centre
    square of each clip, side by side (960x540)."""
    def half(path):
        out = []
        for f in _frames(path, 100, n, None):
            h, w = f.shape[:2]
            out.append(cv2.resize(f[:, w // 2 - h // 2:w // 2 + h // 2], (480, 540), interpolation=cv2.INTER_AREA))
        return out
    frames = [np.concatenate([x, y], 1) for x, y in zip(half(DANCE), half(TAIJI))]
    return write_clip(tmp_path / "two.mp4", frames, fps=30)


@pytest.mark.parametrize("way", ["cli", "api"])
def test_several_people_person_flag_picks_left_to_right(tmp_path, way):
    """Default: the largest person; ``--person K``: the K-th from the left; K too large: an error."""
    clip = _two_people(tmp_path)
    xs = {}
    for k in (None, 1, 2):
        wd = tmp_path / f"work{k}"
        if way == "cli":
            proc = run_cli("track", clip.name, "-o", wd.name, "-q", "--no-overlay",
                           *(["--person", str(k)] if k else []), cwd=tmp_path)
            assert proc.returncode == 0, proc.stderr
            trk = Track.load(wd / "keypoints.npz")
        else:
            trk = _api_track(clip, wd, detector=DetectorConfig(person=k))
        xs[k] = float(np.nanmedian(trk.keypoints[trk.present][:, :, 0]))
    assert xs[1] < 480 < xs[2], xs
    assert xs[None] == pytest.approx(xs[1], abs=20)             # the dancer is the larger person
    if way == "cli":
        proc = run_cli("track", clip.name, "-o", "w5", "-q", "--person", "5", cwd=tmp_path)
        assert_user_error(proc, "asked for person 5", "shows 2", allow_native_noise=True)
    else:
        with pytest.raises(NoPersonError, match="asked for person 5"):
            _api_track(clip, tmp_path / "w5", detector=DetectorConfig(person=5))


# ---- the person leaves the frame and comes back ----------------------------------------------------

@pytest.mark.slow
def test_person_leaving_and_reentering_is_bridged(tmp_path):
    """The camera pans off the dancer for a while: those frames are reported absent, the fit
    bridges them, and the whole run still makes a printable sculpture."""
    frames = _frames(DANCE, 80, 30)
    shift = np.r_[np.zeros(8), np.linspace(0, 560, 4), np.full(6, 560), np.linspace(560, 0, 4), np.zeros(8)]
    out = []
    for f, s in zip(frames, shift.astype(int)):
        g = np.full_like(f, 240)
        if s < f.shape[1]:
            g[:, s:] = f[:, :f.shape[1] - s]
        out.append(g)
    write_clip(tmp_path / "leave.mp4", out, fps=30)
    proc = _run(tmp_path, "leave.mp4")
    assert proc.returncode == 0, proc.stderr
    wd = tmp_path / "work"
    absent = json.loads((wd / "track.json").read_text())["absent_frames"]
    assert set(range(13, 17)) <= set(absent) and len(absent) <= 12, absent
    z = np.load(wd / "body.npz")
    assert not z["valid"][13:17].any() and z["valid"][:8].all() and z["valid"][-6:].all()
    assert np.isfinite(z["translation"]).all()
    assert json.loads((wd / "sculpture" / "print.json").read_text())["print"]["watertight"]


# ---- frame formats --------------------------------------------------------------------------------

def test_8k_frames_are_downscaled_with_a_notice(tmp_path):
    big = [cv2.resize(f, (7680, 4320), interpolation=cv2.INTER_LINEAR) for f in _frames(DANCE, 100, 2)]
    write_clip(tmp_path / "eight_k.mp4", big, fps=30)
    proc = run_cli("track", "eight_k.mp4", "-o", "work", "-q", "--no-overlay", cwd=tmp_path, timeout=600)
    assert proc.returncode == 0, proc.stderr
    note = [ln for ln in error_lines(proc, allow_native_noise=True) if "processing them at" in ln]
    assert note == ["mosculp: warning: eight_k.mp4: frames are 7680x4320; processing them at 3840x2160 "
                    "(longest side 3840 px)"], proc.stderr
    trk = Track.load(tmp_path / "work" / "keypoints.npz")
    assert tuple(trk.image_size) == (3840, 2160) and trk.present.all()
    # the dancer is found where she is in the frame (centre half), in the processed pixels
    assert 960 < np.nanmedian(trk.keypoints[:, :, 0]) < 2880


def _write_vfr(path, frames, gaps_ms):
    """H.264 mp4 whose frame intervals are ``gaps_ms`` (variable frame rate)."""
    with av.open(str(path), "w") as c:
        s = c.add_stream("libx264", rate=30)
        s.width, s.height, s.pix_fmt = frames[0].shape[1], frames[0].shape[0], "yuv420p"
        s.codec_context.time_base = __import__("fractions").Fraction(1, 1000)
        t = 0
        for f, g in zip(frames, gaps_ms):
            fr = av.VideoFrame.from_ndarray(f, format="rgb24")
            fr.pts, fr.time_base = t, s.codec_context.time_base
            for p in s.encode(fr):
                c.mux(p)
            t += g
        for p in s.encode():
            c.mux(p)


def test_variable_frame_rate_keeps_every_frame_at_the_mean_rate(tmp_path):
    frames = _frames(DANCE, 100, 20)
    gaps = [20, 50] * 10                                   # 35 ms on average: 28.6 fps
    _write_vfr(tmp_path / "vfr.mp4", frames, gaps)
    trk = _api_track(tmp_path / "vfr.mp4", tmp_path / "work")
    assert trk.num_frames == 20 and trk.present.all()
    assert 20 < trk.fps < 40                               # an average rate, not a container default of 1000


@pytest.mark.parametrize("way", ["cli", "api"])
def test_rotated_phone_video_is_tracked_upright(tmp_path, way):
    """Stored sideways with a 90-degree display matrix, as phones record portrait video."""
    up = _frames(DANCE, 100, 6, (360, 640))                    # upright portrait frames (squashed dancer)
    stored = [np.ascontiguousarray(np.rot90(f, 1)) for f in up]  # rotated back 90 degrees: landscape
    clip = write_clip(tmp_path / "phone.mp4", stored, fps=30)
    patch_rotation(clip, 90)
    if way == "cli":
        proc = run_cli("track", "phone.mp4", "-o", "work", "-q", "--no-overlay", cwd=tmp_path)
        assert proc.returncode == 0, proc.stderr
        trk = Track.load(tmp_path / "work" / "keypoints.npz")
    else:
        trk = _api_track(clip, tmp_path / "work")
    assert tuple(trk.image_size) == (360, 640)
    assert json.loads((tmp_path / "work" / "track.json").read_text())["rotation"] == 90
    k = trk.keypoints[trk.present]
    assert len(k) >= 5
    assert np.median(k[:, 0, 1]) < np.median(k[:, 27:29, 1])     # nose above the ankles: upright


def test_grayscale_video_is_tracked(tmp_path):
    gray = [cv2.cvtColor(f, cv2.COLOR_RGB2GRAY) for f in _frames(DANCE, 100, 10)]      # (H, W) one channel
    write_clip(tmp_path / "gray.mkv", gray, fps=30, codec="ffv1", pix_fmt="gray")
    proc = run_cli("track", "gray.mkv", "-o", "work", "-q", "--no-overlay", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    trk = Track.load(tmp_path / "work" / "keypoints.npz")
    assert trk.present.sum() >= 9


def test_ten_thousand_frame_clip_streams(tmp_path):
    """10,000 frames: the count comes from the header, a late span is reached by decoding
    through without holding frames (the child's peak memory stays small), and a span past
    the end is refused with the clip's length."""
    from mosculp.video import probe_video
    rng = np.random.default_rng(0)
    tiles = [rng.integers(0, 256, (24, 32, 3), dtype=np.uint8) for _ in range(50)]
    write_clip(tmp_path / "long.mp4", [tiles[i % 50] for i in range(10000)], fps=30)
    assert probe_video(tmp_path / "long.mp4").num_frames == 10000
    before = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    proc = run_cli("track", "long.mp4", "-o", "work", "-q", "--start", "9985", cwd=tmp_path, timeout=600)
    peak_mb = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024
    assert_user_error(proc, "long.mp4", "no person found in any frame", allow_native_noise=True)
    assert peak_mb < 1500 or peak_mb <= before / 1024, peak_mb
    proc = run_cli("track", "long.mp4", "-o", "work", "-q", "--start", "10000", cwd=tmp_path)
    assert_user_error(proc, "long.mp4", "10000", "past the end")


def test_api_errors_are_mosculp_errors_with_the_cli_words(tmp_path):
    """The Python API raises the same kind of error the CLI prints (no bare exceptions)."""
    (tmp_path / "x.mp4").write_bytes(b"\x00" * 100)
    with pytest.raises(MosculpError):
        pipeline.track(tmp_path / "x.mp4", tmp_path / "w", progress=False)
    with pytest.raises(MosculpError, match="keypoints.npz not found"):
        pipeline.fit(tmp_path / "nowhere")


if __name__ == "__main__":
    sys.exit(subprocess.call([sys.executable, "-m", "pytest", "-q", __file__]))


def test_a_print_process_killed_for_memory_says_so_in_one_line():
    """Seen in the gallery: the crowd's long walk (15.7 M surface triangles) took the print process over
    22 GB and the kernel killed it; the message was "ended with code -9"."""
    from mosculp.pipeline import print_exit_message
    msg = print_exit_message(-9)
    assert "\n" not in msg and "out of memory" in msg and "--detail" in msg
    assert print_exit_message(3) == "the print process ended with code 3"
