"""Many clips on Ray (``mosculp batch``): each clip's stages as Ray tasks.

Each clip gets a work folder ``OUT/<clip name>/``; its five stages (track, fit, sculpt,
render, print: :data:`mosculp.workdir.STAGES`) run as a chain of Ray tasks, one CPU each (the fit
and the render ask for a GPU when the cluster has one). A stage whose artifact exists and was
made from the same inputs and settings (``run.json``) is skipped, so a re-run after a crash
or a killed worker redoes only what was not finished; Ray itself retries a task whose worker
died. The summary (``OUT/summary.json`` and ``summary.csv``): clip, frames, per-stage seconds
(``cached`` for a skipped stage), status and error.

A local Ray instance by default (``workers`` CPUs), or an existing cluster (``address``).
"""
from __future__ import annotations

import csv
import json
import os
import re
import time
from pathlib import Path

from .config import BatchConfig, RunConfig
from .cluster import start_ray
from .errors import MosculpError
from .workdir import STAGES, WorkDir


def clip_names(clips: list[str]) -> list[str]:
    """Unique work-folder names for the clips: the file stem, ``_2``, ``_3`` ... on clashes."""
    seen: dict[str, int] = {}
    out = []
    for c in clips:
        stem = re.sub(r"[^A-Za-z0-9_.-]+", "_", Path(c).stem) or "clip"
        n = seen.get(stem, 0) + 1
        seen[stem] = n
        out.append(stem if n == 1 else f"{stem}_{n}")
    return out


def stage_task(stage: str, video: str, workdir: str, config: RunConfig, threads: int, previous=None) -> dict:
    """One stage of one clip, in a Ray worker: {stage, seconds (None = cached), error, frames}.
    ``previous`` is the earlier stage's result (Ray passes it once that task finished)."""
    if previous is not None and previous.get("error"):
        return {"stage": stage, "seconds": None, "error": "skipped: an earlier stage failed", "skipped": True}
    os.environ.setdefault("OMP_NUM_THREADS", str(threads))
    import torch
    torch.set_num_threads(threads)
    from . import pipeline
    try:
        seconds, err = pipeline.run_stage(stage, video, workdir, config, progress=False).seconds, None
    except MosculpError as e:
        seconds, err = None, str(e)
    except Exception as e:  # a bug: reported in the summary, the other clips go on
        seconds, err = None, f"internal error: {type(e).__name__}: {e}"
    frames = None
    tj = WorkDir(workdir).track_json
    if tj.exists():
        try:
            frames = json.loads(tj.read_text()).get("frames")
        except ValueError:
            pass
    return {"stage": stage, "seconds": seconds, "error": err, "frames": frames, "pid": os.getpid()}


def check_clips(clips: list[str]) -> None:
    """One-line errors for no clips or clips that are not there."""
    if not clips:
        raise MosculpError("no clips given")
    missing = [c for c in clips if not Path(c).exists()]
    if missing:
        raise MosculpError(f"not found: {', '.join(missing)}")


def submit(ray, clips: list[str], names: list[str], out: Path, cfg: BatchConfig) -> dict:
    """Each clip's stages as a chain of Ray tasks; returns {task ref: (clip name, stage)}."""
    gpus = ray.cluster_resources().get("GPU", 0) > 0
    task = ray.remote(stage_task)
    where = {}
    for clip, name in zip(clips, names):
        prev = None
        for stage in STAGES:
            opts = dict(num_cpus=1, max_retries=cfg.retries, retry_exceptions=False)
            if gpus and stage in ("fit", "render"):
                opts["num_gpus"] = 1
            prev = task.options(**opts).remote(stage, str(Path(clip).resolve()), str(out / name), cfg.run,
                                               cfg.threads, prev)
            where[prev] = (name, stage)
    return where


def collect(ray, where: dict, progress: bool) -> dict[tuple[str, str], dict]:
    """Wait for every task; {(clip name, stage): the task's result, or the error that lost it}."""
    results: dict[tuple[str, str], dict] = {}
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=len(where), desc="batch: stages", unit="stage")
    pending = list(where)
    while pending:
        ready, pending = ray.wait(pending, num_returns=1)
        for r in ready:
            name, stage = where[r]
            try:
                results[(name, stage)] = ray.get(r)
            except Exception as e:  # the worker died more often than retries allow
                results[(name, stage)] = {"stage": stage, "seconds": None,
                                          "error": f"task lost: {type(e).__name__}: {str(e)[:200]}"}
            if bar is not None:
                bar.update(1)
                bar.set_postfix_str(f"{name}: {stage}")
    if bar is not None:
        bar.close()
    return results


def summary_rows(clips: list[str], names: list[str], results: dict) -> list[dict]:
    """One row per clip: frames, per-stage seconds (``cached`` for a skipped stage), status, error."""
    rows = []
    for clip, name in zip(clips, names):
        res = [results.get((name, s), {}) for s in STAGES]
        err = next((r["error"] for r in res if r.get("error") and not r.get("skipped")), None)
        frames = next((r.get("frames") for r in reversed(res) if r.get("frames")), None)
        row = {"clip": str(clip), "name": name, "frames": frames, "status": "failed" if err else "done",
               "error": err or ""}
        for s, r in zip(STAGES, res):
            row[f"{s}_s"] = "cached" if r.get("seconds") is None and not r.get("error") else (
                round(r["seconds"], 2) if r.get("seconds") is not None else "")
        rows.append(row)
    return rows


def write_summary(out: Path, rows: list[dict], wall: float, gpu: bool) -> None:
    """``summary.json`` and ``summary.csv`` in ``out``."""
    (out / "summary.json").write_text(json.dumps({"clips": rows, "wall_s": wall, "gpu": gpu}, indent=1))
    with open(out / "summary.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)


def run_batch(clips: list[str], out_dir, config: BatchConfig | None = None, progress=True) -> list[dict]:
    """Run every clip's stages on Ray; returns the summary rows (also written to ``out_dir``)."""
    cfg = config or BatchConfig()
    check_clips(clips)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    names = clip_names([str(c) for c in clips])
    ray, started = start_ray(cfg)
    try:
        t_start = time.perf_counter()
        results = collect(ray, submit(ray, clips, names, out, cfg), progress)
        wall = time.perf_counter() - t_start
        gpu = ray.cluster_resources().get("GPU", 0) > 0
    finally:
        if started:
            ray.shutdown()
    rows = summary_rows(clips, names, results)
    write_summary(out, rows, wall, gpu)
    return rows


def format_summary(rows: list[dict]) -> str:
    """The summary as a text table."""
    head = ["clip", "frames"] + [f"{s} s" for s in STAGES] + ["status", "error"]
    lines = [head]
    for r in rows:
        lines.append([r["name"], str(r["frames"] or "")] + [str(r[f"{s}_s"]) for s in STAGES]
                     + [r["status"], r["error"][:80]])
    width = [max(len(x[i]) for x in lines) for i in range(len(head))]
    return "\n".join("  ".join(c.ljust(w) for c, w in zip(line, width)).rstrip() for line in lines)
