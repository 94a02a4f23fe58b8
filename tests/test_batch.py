"""`mosculp batch` on a local Ray instance with 2 workers (issue 7): 4 real clips all finish,
the summary lists each; a worker killed mid-run costs only its own stage (Ray retries it), and
a re-run skips every finished stage (the summary says ``cached``)."""
import csv
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytest.importorskip("ray")

from mosculp.testing.data import SHARED_DATA  # noqa: E402

CLIPS = SHARED_DATA / "clips"
NAMES = ["dance_studio.mp4", "taiji.mp4", "dribble_portrait.mp4", "dance_portrait_cam01.mp4"]
STAGES = ("track", "fit", "sculpt", "render")


def _batch(out: Path, clips: list[Path]) -> subprocess.Popen:
    cmd = [sys.executable, "-m", "mosculp.cli", "batch", *map(str, clips), "-o", str(out), "--workers", "2",
           "--end", "12", "--parts", "arms", "--detail", "10", "--collection", "0", "--format", "stl",
           "--outputs", "still", "--size", "480", "-q"]
    return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def _stage_workers() -> list[int]:
    """Pids of Ray workers running a stage task now (Ray titles them ``ray::stage_task``)."""
    pids = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                if (d / "cmdline").read_bytes().startswith(b"ray::stage_task"):
                    pids.append(int(d.name))
            except OSError:
                pass
    return pids


def _summary(out: Path) -> list[dict]:
    with open(out / "summary.csv") as f:
        return list(csv.DictReader(f))


@pytest.mark.slow
def test_batch_of_four_clips_survives_a_killed_worker_and_resumes(tmp_path):
    clips = [CLIPS / n for n in NAMES]
    if not all(c.exists() for c in clips):
        pytest.skip(f"clips absent under {CLIPS}")
    out = tmp_path / "batch"
    p = _batch(out, clips)
    killed = None
    deadline = time.monotonic() + 1500
    while p.poll() is None and time.monotonic() < deadline:
        done = [c for c in out.glob("*/keypoints.npz")] if out.exists() else []
        pids = _stage_workers()
        if killed is None and done and pids:      # a stage finished somewhere, another is running
            killed = pids[0]
            os.kill(killed, signal.SIGKILL)
        time.sleep(0.5)
    text = p.communicate(timeout=60)[0]
    assert killed is not None, text
    assert p.returncode == 0, text
    rows = _summary(out)
    assert [r["name"] for r in rows] == [Path(n).stem for n in NAMES]
    assert all(r["status"] == "done" for r in rows), rows
    assert all(int(r["frames"]) == 12 for r in rows), rows
    first = {r["name"]: r for r in rows}
    # every stage ran: seconds, not "cached", but for the one whose worker was killed, which may
    # have written its outputs before the kill: its retry then finds them (seen once in a clone)
    cached = [(r["name"], s) for r in rows for s in STAGES if r[f"{s}_s"] == "cached"]
    assert len(cached) <= 1, rows
    for r in rows:
        for s in STAGES:
            if (r["name"], s) not in cached:
                float(r[f"{s}_s"])
    for name in first:                               # each clip's outputs are there
        assert (out / name / "render" / "still.png").exists()
        assert (out / name / "sculpture" / "sculpture.stl").exists()

    # the re-run skips every finished stage
    p = _batch(out, clips)
    text = p.communicate(timeout=600)[0]
    assert p.returncode == 0, text
    again = _summary(out)
    assert all(r[f"{s}_s"] == "cached" for r in again for s in STAGES), again
    assert json.loads((out / "summary.json").read_text())["clips"][0]["status"] == "done"


@pytest.fixture(scope="module")
def ray_tasks():
    """A local Ray instance of 2 workers, as ``mosculp run --workers 2`` starts it (the mapper)."""
    from mosculp.cluster import task_mapper
    from mosculp.config import ClusterConfig
    mapper = task_mapper(ClusterConfig(workers=2))
    yield mapper
    mapper.close()


def test_sculpture_chunks_on_ray_equal_the_ones_in_this_process(dance_fit, body, ray_tasks):
    """The sculpture's time chunks as Ray tasks (issue 23, point 4; 3 chunks of 20 frames, the
    arms) give the union the chunks give one after the other in this process: every part's box
    voxel for voxel, the same samples, bounds and sample volumes."""
    import numpy as np

    from mosculp.sculpture.parts import PartSet
    from mosculp.sculpture.union import sweep_parts
    from mosculp.stages.sculpt import part_names
    from mosculp.workdir import WorkDir
    wd, _ = dance_fit
    fit = WorkDir(wd).load_body()
    args = (fit, body, PartSet.from_body(body), part_names("arms"), 0, 59, 0.02, 0.01, "voxel", 20)
    here = sweep_parts(*args)
    on_ray = sweep_parts(*args, map_chunks=ray_tasks)
    assert here.chunks == on_ray.chunks == 3 and here.samples == on_ray.samples > 60
    assert list(here.boxes) == list(on_ray.boxes) and len(here.boxes) == 6
    for n, (i0, occ) in here.boxes.items():
        j0, occ_ray = on_ray.boxes[n]
        assert np.array_equal(i0, j0) and np.array_equal(occ, occ_ray) and occ.sum() > 1000, n
    assert np.array_equal(here.lo, on_ray.lo) and np.array_equal(here.hi, on_ray.hi)
    np.testing.assert_allclose(on_ray.sample_volumes, here.sample_volumes, rtol=1e-6)


def test_windowed_fit_on_ray_equals_the_one_in_this_process(dance_fit, body, ray_tasks):
    """The fit's windows after the first as Ray tasks (issue 23, point 4; 2 local workers, each
    task with this process's torch threads, the default) give the fit the windows give one after
    the other in this process: joints within 1 mm, the same body shape, the same windows."""
    import numpy as np

    from mosculp.body import fit as F
    from mosculp.keypoints.temporal import Track
    wd, _ = dance_fit
    trk = Track.load(wd / "keypoints.npz")
    n = 100
    trk = Track(trk.keypoints[:n], trk.confidence[:n], trk.present[:n], trk.interpolated[:n],
                trk.swapped[:n], trk.sigma_px, trk.image_size, trk.fps, trk.start, trk.config,
                None if trk.depth is None else trk.depth[:n])
    cfg = F.FitConfig(window=40, overlap=10, device="cpu")
    here = F.fit_body(trk, cfg, body=body)
    on_ray = F.fit_body(trk, cfg, body=body, map_windows=ray_tasks)
    assert len(here.stats["windows"]) == len(on_ray.stats["windows"]) == 3
    assert [w["span"] for w in here.stats["windows"]] == [w["span"] for w in on_ray.stats["windows"]]
    np.testing.assert_allclose(on_ray.phenotype, here.phenotype, atol=1e-6)
    err = np.linalg.norm(on_ray.keypoints3d - here.keypoints3d, axis=-1)
    print(f"Ray against in-process windowed fit: joints {err.mean() * 1000:.3f} mm mean, {err.max() * 1000:.3f} max")
    assert err.max() < 0.001
