"""How long a job takes on this machine: seconds per stage from measured per-frame and fixed costs.

The figures are measured, never modelled:

- once the server has finished jobs, from their own stage records (:func:`observed_seconds`:
  the times between the records each stage writes as it ends), fitted over the last
  :data:`RECENT` of them (:func:`calibrate`): what this machine does now, with its load and
  its GPU if any;
- before that, :data:`MEASURED`: the stage records of a real 90-frame run of
  ``dance_studio.mp4`` (1920x1080) on this machine, at render size 1280, while it was lightly
  loaded (the gallery's, ``python benchmarks/gallery.py --clips dance_studio``, at 9295f37;
  ``python benchmarks/web_stage_costs.py --data D --workdirs DIR`` prints its records: track
  14.5 s with the process's start, fit 19.4 s, sculpt 17.7 s, render 43.6 s, the print ended
  before the render). A 12-frame job measured under heavy load (load average 30 on 2 cores)
  took 1242 s to fit, 300x longer per frame: the page says which figures it uses, and a
  server's own jobs soon replace these.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ..workdir import STAGES, WorkDir

#: stage -> (fixed s, s per frame); ``hmm`` is the part of ``track`` that Done re-runs. The
#: 90-frame run the module docstring names, each stage split between fixed and per frame as an
#: earlier run of the same clip split it (``calibrate`` of that one job: the old table's shares,
#: which came from its stages' own sub-timings: render's turntable, scene and composite fixed, its
#: video and plate per frame; sculpt's checks fixed, its densify and union per frame; fit per
#: frame; track with the process's start). The print ended before the render: 0. Before this run
#: the table (of a 90-frame run before the speed work of issue 23) promised 291 s for this job
MEASURED: dict[str, tuple[float, float]] = {
    "track": (9.12, 0.0597), "fit": (0.0, 0.2156), "sculpt": (11.1, 0.0738), "render": (10.68, 0.3658),
    "print": (0.0, 0.0), "hmm": (0.0, 0.0144),
}
#: the ``--render-size`` :data:`MEASURED` was taken at, px
MEASURED_RENDER_SIZE = 1280
#: what the page says about :data:`MEASURED`
BASIS = ("measured on this machine from the stage records of a 90-frame job (1920x1080 clip, render size "
         "1280) while it was lightly loaded")
#: the job process's start before the track stage (imports, models), s: not in any stage record;
#: 16.4 s seen by the API less 5.4 s recorded, for the 12-frame job of benchmarks/web_stage_costs.py
START_S = 11.0
#: the finished jobs the estimate is fitted over, newest first
RECENT = 10


def observed_seconds(workdir) -> dict[str, float] | None:
    """A finished work folder -> seconds each stage took (and ``hmm``, ``frames``), from its
    records: track from ``track.json``'s own timings plus :data:`START_S`; fit, sculpt and render
    as the time from the record before theirs to their own (the stages run back to back in a
    job's process); the print as how long it went on after the render (it runs beside the
    render, :func:`mosculp.pipeline.stage_events`: 0 when it ended first), so the stages add
    up to the job's time. None when a record is missing or out of order."""
    wd = WorkDir(workdir)
    recs = [wd.track_json, wd.fit_json, wd.sculpture_json, wd.render_json, wd.print_json]
    if not all(p.exists() for p in recs):
        return None
    t = [p.stat().st_mtime for p in recs]
    gaps = np.diff(t[:4])
    track = json.loads(wd.track_json.read_text())
    sec = track.get("seconds", {})
    if (gaps <= 0).any() or t[4] <= t[2] or "detect_s" not in sec:
        return None
    out = {"track": START_S + sec["detect_s"] + sec.get("hmm_s", 0.0), "hmm": sec.get("hmm_s", 0.0)}
    out.update({s: float(g) for s, g in zip(STAGES[1:4], gaps)})
    out["print"] = max(float(t[4] - t[3]), 0.0)
    out["frames"] = int(track["frames"])
    return out


def calibrate(samples: list[dict]) -> dict[str, tuple[float, float]]:
    """Observed jobs (:func:`observed_seconds`) -> stage -> (fixed s, s per frame): a least-squares
    line when they span two or more clip lengths, else :data:`MEASURED`'s split scaled to match."""
    n = np.array([s["frames"] for s in samples], float)
    out = {}
    for stage in (*STAGES, "hmm"):
        y = np.array([s[stage] for s in samples], float)
        if len(set(n)) > 1:
            per, fixed = np.polyfit(n, y, 1)
            per = max(per, 0.0)
            fixed = max(float(np.mean(y - per * n)), 0.0)
        else:
            f0, p0 = MEASURED[stage]
            k = float(np.mean(y)) / max(f0 + p0 * n[0], 1e-6)
            fixed, per = f0 * k, p0 * k
        out[stage] = (round(fixed, 2), round(per, 4))
    return out


def server_table(workdirs: list[Path], render_size: int) -> tuple[dict, int, str]:
    """The table for a server whose finished jobs' work folders are ``workdirs`` (newest first)
    -> (table, the render size it holds, what the page says about it)."""
    samples = [s for s in (observed_seconds(w) for w in workdirs[:RECENT]) if s is not None]
    if not samples:
        return MEASURED, MEASURED_RENDER_SIZE, BASIS
    spans = sorted({s["frames"] for s in samples})
    what = f"{spans[0]}" if len(spans) == 1 else f"{spans[0]}-{spans[-1]}"
    return (calibrate(samples), render_size,
            f"measured on this machine from the last {len(samples)} finished job(s) of this server ({what} frames)")


def stage_seconds(table: dict, stage: str, frames: int, render_size: int, table_size: int) -> float:
    """Estimated seconds of ``stage`` (or ``"hmm"``) for ``frames`` frames from ``table``; the
    render stage's per-frame part scales with the rendered pixels when the table was taken at
    another render size (an assumption, not measured)."""
    fixed, per = table[stage]
    if stage == "render":
        per *= (render_size / table_size) ** 2
    return fixed + per * frames


def job_estimate(frames: int, render_size: int = MEASURED_RENDER_SIZE, table: dict | None = None,
                 table_size: int = MEASURED_RENDER_SIZE, basis: str = BASIS) -> dict:
    """A job of ``frames`` frames -> ``stages`` (stage -> s), ``total`` s, ``hmm`` s (the part of
    track that Done re-runs), ``rerun`` s (what Done re-runs: the HMM, then fit, sculpt, render)
    and ``basis`` (where the figures come from). ``table``: :data:`MEASURED` by default."""
    table = MEASURED if table is None else table
    st = {s: round(stage_seconds(table, s, frames, render_size, table_size), 1) for s in STAGES}
    hmm = stage_seconds(table, "hmm", frames, render_size, table_size)
    return {"stages": st, "total": round(sum(st.values()), 1), "hmm": round(hmm, 1),
            "rerun": round(hmm + sum(st[s] for s in STAGES[1:]), 1), "basis": basis}
