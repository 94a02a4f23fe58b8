"""The whole job: the five stages in order, each skipped when it is up to date: track, fit,
sculpt, render (the still first, then the growing video, the scene and the turntable), print
(the print and viewing files last: nothing a picture needs waits for them).

Each stage reads the previous stage's artifact from the work folder and writes its own
(:class:`~mosculp.workdir.WorkDir` names them all). A stage is up to date when its artifact
exists and the run record holds the same key: a short hash of the previous stage's key and the
stage's own settings (:func:`stage_keys`), so a re-run with another style only re-renders and a
new sculpt span re-sculpts and re-renders. A stage that fails leaves the earlier stages'
artifacts in place.

:func:`stage_events` yields a :class:`StageEvent` as each stage starts, is found up to date, or
ends; the command line, the batch runner and the web app all consume these.
"""
from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Iterator

import numpy as np

from .config import FitConfig, RunConfig, TrackConfig
from .progress import Progress, as_progress
from .workdir import STAGES, WorkDir, as_workdir, content_key, upstream

__all__ = ["STAGES", "StageEvent", "stage_keys", "up_to_date", "run_stage", "stage_events", "run", "track", "fit"]


@dataclass(frozen=True)
class StageEvent:
    """One step of a run: ``stage`` ``started``, ``cached`` (up to date, not run) or ``done``
    (after ``seconds``, with the stage's typed ``result``)."""
    stage: str
    status: str
    seconds: float | None = None
    result: object = None


def stage_keys(video, config: RunConfig) -> dict[str, str]:
    """Per stage, a short hash of everything its artifact depends on (its inputs' keys and its settings)."""
    keys = {"track": content_key([Path(video), config.track])}
    keys["fit"] = content_key([keys["track"], config.fit])
    keys["sculpt"] = content_key([keys["fit"], config.sculpt])
    keys["render"] = content_key([keys["sculpt"], config.render])
    keys["print"] = content_key([keys["sculpt"], "print"])          # (config.sculpt holds its settings)
    return keys


def up_to_date(video, workdir, stage: str, config: RunConfig | None = None) -> bool:
    """Whether ``stage`` and every stage before it have artifacts made from these inputs and settings."""
    wd, keys = as_workdir(workdir), stage_keys(video, config or RunConfig())
    return all(wd.up_to_date(s, keys[s]) for s in upstream(stage))


def _run_one(stage: str, video, wd: WorkDir, config: RunConfig, progress: Progress):
    """Run one stage's module; returns its typed result."""
    from .stages import fit as fit_stage
    from .stages import render as render_stage
    from .stages import sculpt as sculpt_stage
    from .stages import track as track_stage
    progress.stage = stage
    if stage == "track":
        return track_stage.run(wd, config.track, progress, video=video)
    if stage == "fit":
        return fit_stage.run(wd, config.fit, progress, cluster=config.cluster)
    if stage == "sculpt":
        return sculpt_stage.solid(wd, config.sculpt, progress, cluster=config.cluster)
    if stage == "print":
        return sculpt_stage.printed(wd, config.sculpt, progress)
    return render_stage.run(wd, config.render, progress, cluster=config.cluster)


def run_stage(stage: str, video, workdir, config: RunConfig | None = None, progress=True) -> StageEvent:
    """Run one stage of :func:`run` unless it is up to date (a ``cached`` event); the earlier
    stages must be done. Records its key in the run record; later stages become stale."""
    config = config or RunConfig()
    wd = as_workdir(workdir)
    if up_to_date(video, wd, stage, config):
        return StageEvent(stage, "cached")
    key = stage_keys(video, config)[stage]
    t0 = time.perf_counter()
    wd.make().mark_started(stage)
    result = _run_one(stage, video, wd.make(), config, as_progress(progress))
    wd.mark_done(stage, key)
    return StageEvent(stage, "done", time.perf_counter() - t0, result)


def stage_events(video, workdir, config: RunConfig | None = None, progress=True) -> Iterator[StageEvent]:
    """The whole job as events: per stage ``cached``, or ``started`` then ``done``, in
    :data:`STAGES` order. Exceptions of a stage pass through; the stages before it keep their
    artifacts. With ``config.print_beside_render``, when both the render and the print are to
    run, the print runs in a second process from the render's start (:class:`_PrintBeside`);
    its events still come after the render's, and a failed render still waits for it."""
    config, prog = config or RunConfig(), as_progress(progress)
    beside = _PrintBeside(workdir, config, stage_keys(video, config)["print"])
    try:
        for stage in STAGES:
            if up_to_date(video, workdir, stage, config):
                yield StageEvent(stage, "cached")
                continue
            yield StageEvent(stage, "started")
            if stage == "print" and beside.started:
                yield beside.finish(prog)
            elif stage == "render" and config.print_beside_render and not up_to_date(video, workdir, "print", config):
                yield run_stage(stage, video, workdir, config, _OnFirstReady(prog, beside.start))
            else:
                yield run_stage(stage, video, workdir, config, prog)
    finally:
        if beside.started and not beside.finished:     # the render failed or the caller stopped: keep the print
            beside.finish(None, raise_error=False)


class _OnFirstReady:
    """A progress that calls ``fn()`` once, after the first result its stage announces ready
    (the print starts beside the render once the still is there, so it never delays it)."""

    def __init__(self, inner: Progress, fn: Callable[[], None]):
        object.__setattr__(self, "_inner", inner)
        object.__setattr__(self, "_fn", fn)

    def __getattr__(self, name):
        return getattr(self._inner, name)

    def __setattr__(self, name, value):
        setattr(self._inner, name, value)

    def __call__(self, done: int) -> None:
        self._inner(done)

    def ready(self, name: str, path) -> None:
        self._inner.ready(name, path)
        fn = self._fn
        object.__setattr__(self, "_fn", None)
        if fn is not None:
            fn()


class _PrintBeside:
    """The print stage (:func:`mosculp.stages.sculpt.printed`) in a second Python process at the
    lowest CPU priority (:func:`print_process`, a :class:`~mosculp.child.Child`), started by
    :meth:`start`; :meth:`finish` waits for it and records it as :func:`run_stage` does."""

    def __init__(self, workdir, config: RunConfig, key: str):
        self.wd, self.config, self.key = as_workdir(workdir), config, key
        self.started = self.finished = False

    def start(self) -> None:
        """Marks the print started and starts its process (its settings pickled on its stdin)."""
        from .child import Child
        self.t0, self.started = time.perf_counter(), True
        self.wd.make().mark_started("print")
        self.child = Child("mosculp.pipeline", "print_process", [str(self.wd.root)], self.config.sculpt)

    def finish(self, progress: Progress | None, raise_error: bool = True) -> StageEvent | None:
        """Waits for the print; marks it done and announces its files -> its ``done`` event. Its
        error passes through as a one-line :class:`MosculpError` (none when ``raise_error`` is
        False: another error is on its way)."""
        from .errors import MosculpError
        from .stages.sculpt import SculptResult
        self.finished = True
        prog = as_progress(progress)
        prog.stage = "print"
        prog.phase("print: simplify and check", 1)
        rc, said = self.child.wait()
        if rc != 0:
            if raise_error:
                raise MosculpError(said[-1] if said else print_exit_message(rc))
            return None
        result = SculptResult.load(self.wd.sculpture_json)
        prog(1)
        prog.close()
        self.wd.mark_done("print", self.key)
        for name, fmt in (("print", "stl"), ("print", "3mf"), ("view", "glb")):
            if fmt in result.files:
                prog.ready(name, result.files[fmt])
        return StageEvent("print", "done", time.perf_counter() - self.t0, result)


def print_exit_message(rc: int) -> str:
    """The one line for a print process that ended with ``rc`` and said nothing: killed by signal 9
    is what the kernel does when memory runs out (seen: a 15.7 M triangle surface took over 22 GB)."""
    if rc == -9:
        return ("the print process was killed (signal 9: most likely out of memory; the sculpture's surface is "
                "large): the still, the videos and the scene are made; try `mosculp sculpt` with a coarser "
                "--detail for the print files")
    return f"the print process ended with code {rc}"


def print_process() -> None:
    """The print process's work (``python -c``): the work folder in ``argv[1]``, the
    :class:`~mosculp.config.SculptConfig` pickled on stdin. At the lowest priority (nice 19): the
    render, which the user waits for, keeps the cores, and the print takes what it leaves. Its
    error's last line on stderr is what :meth:`_PrintBeside.finish` raises; exit code 2 for a
    :class:`MosculpError`, 1 for any other error (with its traceback before it)."""
    import os
    import pickle
    import sys
    import traceback

    from .errors import MosculpError
    try:
        os.nice(19)
    except (AttributeError, OSError):
        pass
    try:
        from .stages import sculpt as sculpt_stage
        sculpt_stage.printed(as_workdir(sys.argv[1]), pickle.load(sys.stdin.buffer), None)
    except MosculpError as e:
        print(str(e), file=sys.stderr)
        sys.exit(2)
    except Exception as e:                                      # noqa: BLE001 (the parent shows its last line)
        traceback.print_exc()
        print(f"the print stage failed: {type(e).__name__}: {e}", file=sys.stderr)
        sys.exit(1)


def run(video, workdir, config: RunConfig | None = None, progress=True,
        log: Callable[[str], None] = print) -> dict[str, float]:
    """The whole job (``mosculp run``); returns {stage: seconds} of the stages run."""
    wd = as_workdir(workdir)
    if wd.is_legacy():
        log(f"mosculp: {wd.record_path} is from an older mosculp: its stages run again")
    times = {}
    for ev in stage_events(video, wd, config, progress):
        if ev.status == "cached":
            log(f"mosculp: {ev.stage}: up to date ({wd.artifact(ev.stage).name})")
        elif ev.status == "done":
            times[ev.stage] = ev.seconds
    return times


def track(video, workdir, config: TrackConfig | None = None, clamp: dict[int, np.ndarray] | None = None,
          progress=True):
    """``mosculp track``: the track stage alone (see :mod:`mosculp.stages.track`); returns the Track."""
    from .stages import track as track_stage
    return track_stage.run(as_workdir(workdir), config or TrackConfig(), as_progress(progress), video=video,
                           clamp=clamp)


def fit(workdir, config: FitConfig | None = None, progress=True):
    """``mosculp fit``: the fit stage alone (see :mod:`mosculp.stages.fit`); returns the BodyFit."""
    from .stages import fit as fit_stage
    return fit_stage.run(as_workdir(workdir), config or FitConfig(), as_progress(progress))
