"""The work folder's run record: keys per stage, later stages made stale, records of an older
mosculp never trusted, and one-line messages for what is missing."""
from __future__ import annotations

import json
from pathlib import Path

import pytest

from mosculp import pipeline
from mosculp.config import RenderConfig, RunConfig, SculptConfig
from mosculp.errors import MosculpError
from mosculp.workdir import RECORD_VERSION, STAGES, WorkDir, content_key


def finished(wd: WorkDir, stages=STAGES) -> None:
    """Put a placeholder artifact for each stage (the record is what is tested)."""
    for s in stages:
        wd.artifact(s).parent.mkdir(parents=True, exist_ok=True)
        wd.artifact(s).write_text("{}")


def test_keys_are_short_and_follow_every_setting(tmp_path):
    video = tmp_path / "v.mp4"
    video.write_bytes(b"x")
    a = pipeline.stage_keys(video, RunConfig())
    b = pipeline.stage_keys(video, RunConfig().replace(render=RenderConfig(keyframes=5)))
    c = pipeline.stage_keys(video, RunConfig().replace(sculpt=SculptConfig(parts="arms")))
    assert all(len(k) == 12 for k in a.values())
    assert [a[s] == b[s] for s in STAGES] == [True, True, True, False, True]    # a style: only render
    assert [a[s] == c[s] for s in STAGES] == [True, True, False, False, False]  # a span or parts: sculpt on
    assert content_key([1, "x"]) == content_key([1, "x"]) != content_key([1, "y"])


def test_mark_done_makes_later_stages_stale_and_invalidate_forgets(tmp_path):
    wd = WorkDir(tmp_path / "w")
    finished(wd)
    for s in STAGES:
        wd.mark_done(s, f"k{s}")
    assert wd.record() == {s: f"k{s}" for s in STAGES}
    wd.mark_done("render", "restyled")                   # a restyle keeps the print (made from the sculpture)
    assert wd.record() == {**{s: f"k{s}" for s in STAGES}, "render": "restyled"}
    wd.mark_ready("still", wd.output("still"))
    wd.mark_ready("print", wd.sculpture_file("stl"))
    assert wd.ready() == {"still": "render/still.png", "print": "sculpture/sculpture.stl"}
    wd.mark_started("render")                            # the still is being redrawn: not ready, the print stays
    assert wd.ready() == {"print": "sculpture/sculpture.stl"} and "render" not in wd.record()
    wd.mark_done("sculpt", "resculpted")                 # a new sculpture: render and print are stale
    assert wd.record() == {"track": "ktrack", "fit": "kfit", "sculpt": "resculpted"} and wd.ready() == {}
    wd.mark_done("fit", "new")
    assert wd.record() == {"track": "ktrack", "fit": "new"}
    assert wd.up_to_date("fit", "new") and not wd.up_to_date("fit", "kfit") and not wd.up_to_date("sculpt", "ksculpt")
    wd.invalidate(after="track")
    assert wd.record() == {"track": "ktrack"}
    rec = json.loads(wd.record_path.read_text())
    assert rec["version"] == RECORD_VERSION and len(wd.record_path.read_text()) < 250


def test_a_record_from_an_older_mosculp_is_not_trusted(tmp_path):
    wd = WorkDir(tmp_path / "old")
    finished(wd)
    # today's main wrote each stage's key as the JSON text of its inputs, nested stage by stage
    old_key = json.dumps([["/clip.mp4", 10, 1], {"start": 0}])
    wd.record_path.write_text(json.dumps({"track": old_key, "fit": json.dumps([old_key, {"device": "auto"}])}))
    assert wd.is_legacy() and wd.record() == {}
    video = tmp_path / "clip.mp4"
    video.write_bytes(b"x")
    assert not pipeline.up_to_date(video, wd, "track")
    said = []
    with pytest.raises(Exception):          # the clip is not a video: the stage runs and fails
        pipeline.run(video, wd, progress=False, log=said.append)
    assert said == [f"mosculp: {wd.record_path} is from an older mosculp: its stages run again"]


def test_require_names_what_to_run(tmp_path):
    wd = WorkDir(tmp_path / "w")
    with pytest.raises(MosculpError, match=r"keypoints.npz not found: run `mosculp track VIDEO -o .*` first"):
        wd.load_track()
    with pytest.raises(MosculpError, match=r"body.npz not found: run `mosculp fit .*` first"):
        wd.require("fit")
    wd.make()
    wd.keypoints.write_bytes(b"not an npz")
    with pytest.raises(MosculpError, match="not a keypoints file from `mosculp track`"):
        wd.load_track()
    assert Path(wd) == tmp_path / "w"


def test_the_web_offers_a_result_once_the_run_lists_it_ready(tmp_path):
    """While the render stage runs, the still it has written is offered for download (issue 23,
    point 1); the growing video it is still writing is not."""
    from mosculp.web.artifacts import available
    wd = WorkDir(tmp_path / "w")
    wd.render_dir.mkdir(parents=True)
    for name in ("still", "video"):
        wd.output(name).write_bytes(b"x" * 10)
    finished = {"track", "fit", "sculpt"}
    assert [a["name"] for a in available(wd.root, finished)] == []
    wd.mark_ready("still", wd.output("still"))
    assert [a["name"] for a in available(wd.root, finished)] == ["still.png"]


def _mark_many(root: str, prefix: str, n: int) -> None:
    wd = WorkDir(root)
    for i in range(n):
        wd.mark_ready(f"{prefix}{i}", wd.root / f"{prefix}{i}.png")


def test_two_processes_marking_results_ready_lose_none(tmp_path):
    """The print stage runs in a process beside the render (pipeline.stage_events); both write the
    run record. Two processes marking 60 results each at once: all 120 are in the record, and the
    stages recorded before are kept."""
    from concurrent.futures import ProcessPoolExecutor
    from multiprocessing import get_context
    wd = WorkDir(tmp_path / "w")
    finished(wd)
    wd.mark_done("track", "ktrack")
    with ProcessPoolExecutor(2, mp_context=get_context("spawn")) as pool:
        for f in [pool.submit(_mark_many, str(wd.root), p, 60) for p in ("a", "b")]:
            f.result()
    assert len(wd.ready()) == 120 and wd.record() == {"track": "ktrack"}


def test_a_print_beside_the_render_that_fails_says_why_in_one_line(tmp_path):
    """The print beside the render runs in a second process (pipeline._PrintBeside): its error
    comes back as the stage's one-line MosculpError, and the print is not marked done."""
    from mosculp.pipeline import _PrintBeside
    wd = WorkDir(tmp_path / "w").make()
    wd.sculpture_dir.mkdir()
    wd.solid.write_bytes(b"not a solid")                    # the sculpt stage's file, but no sculpture.json
    beside = _PrintBeside(wd, RunConfig(), "kprint")
    beside.start()
    with pytest.raises(MosculpError) as e:
        beside.finish(None)
    assert "sculpture.json not found" in str(e.value) and "\n" not in str(e.value) and "Traceback" not in str(e.value)
    assert "print" not in wd.record()
