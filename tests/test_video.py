"""Video input and output (mosculp.video) on small synthetic clips in every container."""
import json

import cv2
import numpy as np
import pytest

from mosculp.errors import NoPersonError, VideoError
from mosculp.testing.clips import (LEVEL0, LEVEL_STEP, add_exif_orientation, frame_index, level_frames,
                                   orientation_frame, patch_rotation, stripe_sides, truncate, write_clip,
                                   write_empty_clip, write_images)
from mosculp.video import VideoWriter, iter_frames, probe_video

CONTAINERS = [".mp4", ".mov", ".avi", ".mkv", ".webm", ".gif"]
NTSC = 30000 / 1001


def _levels_ok(frames, first=0, tol=3.0):
    """Frame k of ``frames`` is source frame ``first + k``: index exact, mean level within ``tol``."""
    idx = [frame_index(f) for f in frames]
    assert idx == list(range(first, first + len(frames))), idx
    err = [abs(float(f.mean()) - (LEVEL0 + LEVEL_STEP * (first + k))) for k, f in enumerate(frames)]
    assert max(err) <= tol, err


# --- containers, sizes, fps -------------------------------------------------------------------

@pytest.mark.parametrize("size", [(64, 48), (321, 241)], ids=["64x48", "321x241"])
@pytest.mark.parametrize("suffix", CONTAINERS)
def test_containers_decode_every_frame(tmp_path, suffix, size):
    w, h = size
    fps = 25.0 if suffix == ".gif" else NTSC  # GIF delays are whole centiseconds
    path = write_clip(tmp_path / f"clip{suffix}", level_frames(10, w, h, noise=8), fps=fps)
    info = probe_video(path)
    assert (info.width, info.height, info.rotation) == (w, h, 0)
    assert info.fps == pytest.approx(fps, abs=1e-3)
    assert info.num_frames == 10
    frames = list(iter_frames(path))
    assert len(frames) == 10
    assert all(f.shape == (h, w, 3) and f.dtype == np.uint8 for f in frames)
    _levels_ok(frames)


def test_fractional_and_low_fps_recorded(tmp_path):
    for fps in (12.5, 24000 / 1001, 60.0):
        path = write_clip(tmp_path / f"f{fps:.3f}.mp4", level_frames(4, 32, 32), fps=fps)
        assert probe_video(path).fps == pytest.approx(fps, abs=1e-6)


# --- frame range ------------------------------------------------------------------------------

def test_frame_range(tmp_path):
    path = write_clip(tmp_path / "r.mp4", level_frames(10, 48, 32, noise=8))
    _levels_ok(list(iter_frames(path, 3, 7)), first=3)
    assert len(list(iter_frames(path, 3, 7))) == 4
    _levels_ok(list(iter_frames(path, 8, 100)), first=8)  # end past the clip: to the end
    _levels_ok(list(iter_frames(path, 9)), first=9)
    with pytest.raises(VideoError, match=r"r\.mp4: has 10 frames; start 10 is past the end"):
        list(iter_frames(path, 10))
    with pytest.raises(VideoError, match=r"has 10 frames; start 50 is past the end"):
        list(iter_frames(path, 50, 60))
    with pytest.raises(VideoError, match=r"empty frame range \[5, 5\)"):
        list(iter_frames(path, 5, 5))
    with pytest.raises(VideoError, match=r"starts at -1"):
        list(iter_frames(path, -1))


def test_frame_range_image_folder(tmp_path):
    folder = write_images(tmp_path / "imgs", level_frames(6, 40, 30))
    _levels_ok(list(iter_frames(folder, 2, 4)), first=2, tol=0.5)
    with pytest.raises(VideoError, match=r"imgs: has 6 frames \(images\); start 6 is past the end"):
        list(iter_frames(folder, 6))


# --- rotation ---------------------------------------------------------------------------------

@pytest.mark.parametrize("suffix", [".mp4", ".mov"])
@pytest.mark.parametrize("clockwise", [90, 180, 270])
def test_rotation_display_matrix(tmp_path, clockwise, suffix):
    src = orientation_frame(64, 48)  # white stripe left, gray stripe top
    path = write_clip(tmp_path / f"rot{clockwise}{suffix}", [src] * 3)
    patch_rotation(path, clockwise)
    import av

    with av.open(str(path)) as c:  # the patch is what PyAV sees: counter-clockwise degrees
        assert next(c.decode(video=0)).rotation == {90: -90, 180: -180, 270: 90}[clockwise]
    info = probe_video(path)
    assert info.rotation == clockwise
    assert (info.width, info.height) == ((48, 64) if clockwise in (90, 270) else (64, 48))
    frames = list(iter_frames(path))
    assert len(frames) == 3 and frames[0].shape == (info.height, info.width, 3)
    sides = stripe_sides(frames[0])
    white, gray = {90: ("top", "right"), 180: ("right", "bottom"), 270: ("bottom", "left")}[clockwise]
    assert sides[white] > 240, sides
    assert 100 < sides[gray] < 160, sides
    for other in {"top", "bottom", "left", "right"} - {white, gray}:
        assert sides[other] < 100, sides  # only the corners overlap a stripe
    # Pixel for pixel the clockwise turn, not a flip, a transpose or the turn the other way.
    err = {name: np.abs(frames[0].astype(int) - t.astype(int)).mean() for name, t in _dihedral(src).items()
           if t.shape == frames[0].shape}
    assert err[f"cw{clockwise}"] < 3, err
    assert all(e > 30 for name, e in err.items() if name != f"cw{clockwise}"), err


def _dihedral(img):
    """The 8 ways to lay a rectangle: clockwise turns, and each mirrored."""
    out = {}
    for k in range(4):
        t = np.rot90(img, -k)
        out[f"cw{90 * k}"] = t
        out[f"cw{90 * k}_mirrored"] = t[:, ::-1]
    return out


def test_rotation_odd_size(tmp_path):
    src = orientation_frame(65, 49)
    path = write_clip(tmp_path / "odd.mp4", [src] * 2)  # yuv444p: x264 4:2:0 needs even sizes
    patch_rotation(path, 90)
    info = probe_video(path)
    assert (info.width, info.height, info.rotation) == (49, 65, 90)
    img = next(iter_frames(path))
    assert img.shape == (65, 49, 3)
    assert np.abs(img.astype(int) - np.rot90(src, -1).astype(int)).mean() < 3


def test_exif_orientation_in_image_folder(tmp_path):
    ok, jpg = cv2.imencode(".jpg", cv2.cvtColor(orientation_frame(64, 48), cv2.COLOR_RGB2BGR),
                           [cv2.IMWRITE_JPEG_QUALITY, 95])
    folder = tmp_path / "phone"
    folder.mkdir()
    for i in range(2):
        (folder / f"IMG_{i}.jpg").write_bytes(add_exif_orientation(jpg.tobytes(), 6))  # 6: turn 90 clockwise
    info = probe_video(folder)
    assert (info.width, info.height, info.num_frames, info.codec) == (48, 64, 2, "images")
    img = next(iter_frames(folder))
    sides = stripe_sides(img)
    assert sides["top"] > 240 and 100 < sides["right"] < 160, sides


# --- grayscale and colour range ---------------------------------------------------------------

@pytest.mark.parametrize("suffix,codec,pix_fmt", [
    (".mkv", "ffv1", "gray"), (".mkv", "ffv1", "gray16le"), (".avi", "rawvideo", "gray"),
    (".avi", "mjpeg", "yuvj420p"),  # full-range YUV, as cameras write it
])
def test_grayscale_sources(tmp_path, suffix, codec, pix_fmt):
    path = write_clip(tmp_path / f"g_{pix_fmt}{suffix}", level_frames(6, 65, 47, noise=8, gray=True),
                      codec=codec, pix_fmt=pix_fmt)
    info = probe_video(path)
    assert (info.width, info.height) == (65, 47)
    frames = list(iter_frames(path))
    assert all(f.shape == (47, 65, 3) for f in frames)
    assert all((f[..., 0] == f[..., 1]).all() and (f[..., 1] == f[..., 2]).all() for f in frames)
    _levels_ok(frames, tol=1.0)


def test_full_range_h264_levels(tmp_path):
    """A stream flagged full range (JPEG levels) decodes without a 16..235 stretch."""
    import av

    path = tmp_path / "full.mp4"
    with av.open(str(path), "w") as c:
        s = c.add_stream("libx264", rate=25)
        s.width, s.height, s.pix_fmt = 64, 48, "yuv420p"
        s.codec_context.color_range = av.video.reformatter.ColorRange.JPEG
        for img in level_frames(5, 64, 48, gray=True):
            f = av.VideoFrame.from_ndarray(img, format="gray")
            f.color_range = av.video.reformatter.ColorRange.JPEG
            for p in s.encode(f):
                c.mux(p)
        for p in s.encode():
            c.mux(p)
    _levels_ok(list(iter_frames(path)), tol=1.0)


# --- image folders ----------------------------------------------------------------------------

def test_image_folder_natural_order_gray_16bit_rgba(tmp_path):
    folder = tmp_path / "seq"
    folder.mkdir()
    frames = level_frames(12, 33, 21)
    # Unpadded numbers: f10, f11 must come after f9. Mixed kinds of image.
    for i, img in enumerate(frames):
        if i % 3 == 0:
            out = img[..., 0]  # gray 8-bit
        elif i % 3 == 1:
            out = (img[..., 0].astype(np.uint16) * 257)  # gray 16-bit
        else:
            out = np.dstack([img, np.full(img.shape[:2], 255, np.uint8)])  # BGRA
        assert cv2.imwrite(str(folder / f"f{i}.png"), out)
    (folder / "notes.txt").write_text("not an image")
    (folder / "._f3.png").write_bytes(b"macOS resource fork, not an image")
    info = probe_video(folder, image_fps=12.0)
    assert (info.width, info.height, info.num_frames, info.fps, info.rotation) == (33, 21, 12, 12.0, 0)
    got = list(iter_frames(folder))
    assert all(f.shape == (21, 33, 3) and f.dtype == np.uint8 for f in got)
    _levels_ok(got, tol=0.5)


def test_image_folder_size_change_and_bad_image(tmp_path):
    folder = write_images(tmp_path / "mixed", level_frames(3, 40, 30))
    cv2.imwrite(str(folder / "frame_0003.png"), np.zeros((31, 40), np.uint8))
    with pytest.raises(VideoError, match=r"frame_0003\.png: is 40x31, but the folder's frames before it "
                                         r"are 40x30"):
        list(iter_frames(folder))
    bad = write_images(tmp_path / "bad", level_frames(2, 40, 30))
    (bad / "frame_0001.png").write_bytes(b"\x89PNG\r\n\x1a\n truncated")
    with pytest.raises(VideoError, match=r"frame_0001\.png: not a readable image"):
        list(iter_frames(bad))


# --- broken input -----------------------------------------------------------------------------

@pytest.mark.parametrize("suffix", [".mp4", ".mov", ".mkv", ".webm", ".avi", ".gif"])
def test_truncated_with_header_warns_and_keeps_good_frames(tmp_path, suffix):
    # mp4/mov with the index (moov) up front, as streaming files are: the header survives the cut.
    opts = {"movflags": "faststart"} if suffix in (".mp4", ".mov") else None
    full = write_clip(tmp_path / f"t{suffix}", level_frames(30, 64, 48, noise=16), container_options=opts)
    cut = truncate(full, 0.6)
    warnings = []
    frames = list(iter_frames(cut, warn=warnings.append))
    assert 5 <= len(frames) < 30
    _levels_ok(frames)  # every frame kept is whole and in order
    assert len(warnings) == 1, warnings
    assert warnings[0].startswith(f"{cut}: truncated or damaged: the video breaks off after {len(frames)} frames")
    assert probe_video(cut).width == 64
    # A range that ends before the break needs no warning; one that starts past it is an error.
    warnings.clear()
    assert len(list(iter_frames(cut, 0, 3, warn=warnings.append))) == 3 and warnings == []
    with pytest.raises(VideoError, match=rf"has {len(frames)} frames \(truncated\); start 29 is past the end"):
        list(iter_frames(cut, 29))
    # The whole file: no warning.
    assert len(list(iter_frames(full, warn=warnings.append))) == 30 and warnings == []


def test_truncated_mp4_without_index(tmp_path):
    full = write_clip(tmp_path / "t.mp4", level_frames(20, 64, 48, noise=16))  # moov at the end
    cut = truncate(full, 0.5)
    with pytest.raises(VideoError, match=r"t\.cut\.mp4: truncated MP4/MOV: the file ends inside its 'mdat' box "
                                         r"\(\d+ of \d+ bytes\) and has no index \(moov box\)"):
        probe_video(cut)
    with pytest.raises(VideoError, match="truncated MP4/MOV"):
        list(iter_frames(cut))


def test_truncated_before_first_frame(tmp_path):
    full = write_clip(tmp_path / "k.mp4", level_frames(3, 64, 48, noise=60),
                      container_options={"movflags": "faststart"})
    import av

    with av.open(str(full)) as c:
        first = next(p for p in c.demux(video=0))
        cut_at = first.pos + first.size // 2  # inside the first frame's data
    cut = tmp_path / "k_cut.mp4"
    cut.write_bytes(full.read_bytes()[:cut_at])
    with pytest.raises(VideoError, match=r"k_cut\.mp4: truncated or corrupt before the first frame"):
        probe_video(cut)


def test_not_a_video_missing_empty(tmp_path):
    txt = tmp_path / "notes.mp4"
    txt.write_text("this is a text file, not a video\n")
    with pytest.raises(VideoError, match=r"notes\.mp4: not a readable video \(Invalid data"):
        probe_video(txt)
    with pytest.raises(VideoError, match=r"nope\.mp4: no such file or folder"):
        probe_video(tmp_path / "nope.mp4")
    (tmp_path / "zero.mp4").write_bytes(b"")
    with pytest.raises(VideoError, match=r"zero\.mp4: empty file"):
        probe_video(tmp_path / "zero.mp4")
    (tmp_path / "empty").mkdir()
    with pytest.raises(VideoError, match=r"empty: folder holds no images"):
        probe_video(tmp_path / "empty")
    with pytest.raises(VideoError, match=r"empty: folder holds no images"):
        list(iter_frames(tmp_path / "empty"))


@pytest.mark.parametrize("suffix", [".mp4", ".mkv", ".webm"])
def test_zero_frames(tmp_path, suffix):
    codec = {".mp4": "libx264", ".mkv": "libx264", ".webm": "libvpx-vp9"}[suffix]
    path = write_empty_clip(tmp_path / f"none{suffix}", codec)
    if suffix == ".mp4":
        import av

        with av.open(str(path)) as c:
            assert len(c.streams.video) == 1  # a video stream, declared, without frames
    with pytest.raises(VideoError, match=rf"none\{suffix}: contains no video frames"):
        probe_video(path)
    with pytest.raises(VideoError, match="contains no video frames"):
        list(iter_frames(path))


# --- writing ----------------------------------------------------------------------------------

def test_writer_odd_size_and_fps_round_trip(tmp_path):
    src = level_frames(5, 321, 241, noise=4)
    path = tmp_path / "out.mp4"
    with VideoWriter(path, NTSC) as w:
        for img in src:
            w.write(img)
    info = probe_video(path)
    assert (info.width, info.height, info.num_frames) == (322, 242, 5)  # padded by one pixel
    assert info.fps == pytest.approx(NTSC, abs=1e-6)
    got = list(iter_frames(path))
    assert len(got) == 5
    _levels_ok([g[:241, :321] for g in got], tol=1.5)
    # The padding repeats the edge.
    assert np.abs(got[2][:241, 321].astype(int) - got[2][:241, 320].astype(int)).mean() < 6
    with pytest.raises(ValueError, match="differs from the first frame"):
        with VideoWriter(tmp_path / "bad.mp4", 25) as w:
            w.write(src[0])
            w.write(src[0][:100, :100])


# --- the pipeline's use of the video (BlazePose stubbed out) ----------------------------------

def _absent_detections(frames, image_size, fps, start):
    from mosculp.keypoints.detections import CROP_SIZE, HEATMAP_SIZE, Detections
    from mosculp.keypoints.skeleton import NUM_JOINTS

    t = len(frames)
    return Detections(np.full((t, NUM_JOINTS, 5), np.nan, np.float32),
                      np.full((t, HEATMAP_SIZE, HEATMAP_SIZE, NUM_JOINTS), -60000, np.float16),
                      np.full((t, 2, 3), np.nan, np.float32), np.zeros((t, CROP_SIZE, CROP_SIZE), np.uint8),
                      np.zeros(t, bool), np.zeros(t, np.float32), image_size, fps, start)


def test_track_records_size_fps_rotation_and_range(tmp_path, monkeypatch):
    import mosculp.pipeline as pipeline
    from mosculp.config import TrackConfig
    from mosculp.stages import track as track_stage

    seen = {}

    def fake_detect(frames, image_size, fps, config=None, start=0, progress=None, model=None, spool=None):
        frames = list(frames)
        seen.update(n=len(frames), shape=frames[0].shape, image_size=image_size, fps=fps, start=start,
                    idx=[frame_index(f) for f in frames])
        return _absent_detections(frames, image_size, fps, start)

    monkeypatch.setattr(track_stage, "detect_clip", fake_detect)
    src = [np.rot90(f, 1).copy() for f in level_frames(10, 49, 65, noise=8)]  # stored landscape 65x49
    path = write_clip(tmp_path / "phone.mp4", src, fps=NTSC)
    patch_rotation(path, 90)  # shown as portrait 49x65
    pipeline.track(path, tmp_path / "work", TrackConfig(start=2, end=7), progress=False)
    assert seen["n"] == 5 and seen["idx"] == [2, 3, 4, 5, 6] and seen["start"] == 2
    assert seen["shape"] == (65, 49, 3) and seen["image_size"] == (49, 65)
    summary = json.loads((tmp_path / "work" / "track.json").read_text())
    assert (summary["width"], summary["height"], summary["rotation"]) == (49, 65, 90)
    assert summary["fps"] == pytest.approx(NTSC, abs=1e-6)
    assert (summary["start"], summary["frames"]) == (2, 5)
    overlay = probe_video(tmp_path / "work" / "overlay.mp4")
    assert (overlay.width, overlay.height, overlay.num_frames, overlay.rotation) == (50, 66, 5, 0)
    assert overlay.fps == pytest.approx(NTSC, abs=1e-6)
    _levels_ok([f[:65, :49] for f in iter_frames(tmp_path / "work" / "overlay.mp4")], first=2)


def test_track_truncated_clip_uses_good_frames(tmp_path, monkeypatch, capsys):
    import mosculp.pipeline as pipeline
    from mosculp.stages import track as track_stage

    seen = {}

    def fake_detect(frames, image_size, fps, config=None, start=0, progress=None, model=None, spool=None):
        seen["idx"] = [frame_index(f) for f in frames]
        raise NoPersonError("no person found in any frame")

    monkeypatch.setattr(track_stage, "detect_clip", fake_detect)
    full = write_clip(tmp_path / "dl.mp4", level_frames(30, 64, 48, noise=16),
                      container_options={"movflags": "faststart"})
    cut = truncate(full, 0.5)
    with pytest.raises(NoPersonError, match=r"dl\.cut\.mp4: no person found"):
        pipeline.track(cut, tmp_path / "w", progress=False)
    n = len(seen["idx"])
    assert 5 <= n < 30 and seen["idx"] == list(range(n))
    err = capsys.readouterr().err.splitlines()
    assert err == [f"mosculp: warning: {cut}: truncated or damaged: the video breaks off after {n} frames "
                   f"(a packet is cut short by the end of the file); using the frames before that"]


def test_thumbnail_stream_is_not_the_clip(tmp_path):
    """A container whose first video stream is a one-frame picture (a cover or thumbnail track)."""
    import av

    path = tmp_path / "cover.mkv"
    with av.open(str(path), "w") as c:
        pic = c.add_stream("mjpeg", rate=1)
        pic.width, pic.height, pic.pix_fmt = 32, 32, "yuvj420p"
        vid = c.add_stream("libx264", rate=25)
        vid.width, vid.height, vid.pix_fmt = 64, 48, "yuv420p"
        for p in pic.encode(av.VideoFrame.from_ndarray(np.full((32, 32, 3), 250, np.uint8), format="rgb24")):
            c.mux(p)
        for p in pic.encode():
            c.mux(p)
        for img in level_frames(6, 64, 48):
            for p in vid.encode(av.VideoFrame.from_ndarray(img, format="rgb24")):
                c.mux(p)
        for p in vid.encode():
            c.mux(p)
    info = probe_video(path)
    assert (info.width, info.height, info.fps, info.codec) == (64, 48, 25.0, "h264")
    _levels_ok(list(iter_frames(path)))


def test_joined_videos_hold_every_frame_in_order_with_their_timestamps(tmp_path):
    """`join_videos` (the growing video's ranges made on Ray, one file): the parts' packets
    copied one after the other: every frame, in order, decoding as each part did, timestamps
    continuing at the frame rate; a missing part or one of another size is a one-line error."""
    import av

    from mosculp.video import join_videos
    frames = [np.full((48, 64, 3), 10 * i, np.uint8) for i in range(23)]
    parts = []
    for k, (a, b) in enumerate([(0, 9), (9, 20), (20, 23)]):
        parts.append(tmp_path / f"part{k}.mp4")
        with VideoWriter(parts[-1], 25) as w:
            for f in frames[a:b]:
                w.write(f)
    assert join_videos(parts, tmp_path / "joined.mp4") == 23
    got = list(iter_frames(tmp_path / "joined.mp4"))
    alone = [g for p in parts for g in iter_frames(p)]
    assert len(got) == 23 and all(np.array_equal(g, x) for g, x in zip(got, alone))
    assert [int(round(g.mean() / 10)) for g in got] == list(range(23))
    with av.open(str(tmp_path / "joined.mp4")) as c:
        st = c.streams.video[0]
        pts = [f.pts * st.time_base for f in c.decode(video=0)]
        rate = st.average_rate
    assert np.allclose(np.diff([float(p) for p in pts]), 1 / 25) and rate == 25
    with pytest.raises(VideoError, match="not found"):
        join_videos([parts[0], tmp_path / "gone.mp4"], tmp_path / "j2.mp4")
    assert not (tmp_path / "j2.mp4").exists()
    with VideoWriter(tmp_path / "other.mp4", 25) as w:
        w.write(np.zeros((32, 32, 3), np.uint8))
    with pytest.raises(VideoError, match="unlike the first"):
        join_videos([parts[0], tmp_path / "other.mp4"], tmp_path / "j3.mp4")
