"""How a stage tells its caller how far it is.

A stage receives a :class:`Progress` and calls ``progress.phase(name, total)`` when a phase
begins, then ``progress(done)`` as it goes, then ``progress.close()``; ``progress.ready(name,
path)`` when one of its results is written (the still before the growing video). What happens with those
calls is the caller's choice: a tqdm bar per phase on stderr (:class:`BarProgress`, the command
line), a callback ``fn(stage, phase, done, total)`` (:class:`CallbackProgress`, the web app), or
nothing (:class:`NullProgress`). The pipeline sets ``stage`` before it runs each stage, so the
callback knows the stage without parsing phase names.
"""
from __future__ import annotations

import sys
from typing import Callable, Protocol

# phases counted in something else than frames (the tqdm bar's unit)
_UNITS = {"hmm": "joint"}
_UNIT_PREFIXES = (("fit", "iter"), ("sculpt", "part"))


class Progress(Protocol):
    """What every stage may call: ``phase(name, total)``, ``(done)``, ``close()``; ``stage`` names the stage."""

    stage: str

    def phase(self, name: str, total: int) -> "Progress": ...

    def __call__(self, done: int) -> None: ...

    def close(self) -> None: ...

    def ready(self, name: str, path) -> None: ...


class NullProgress:
    """Reports nothing."""

    def __init__(self):
        self.stage = ""

    def phase(self, name: str, total: int) -> "NullProgress":
        return self

    def __call__(self, done: int) -> None:
        pass

    def close(self) -> None:
        pass

    def ready(self, name: str, path) -> None:
        pass


class CallbackProgress(NullProgress):
    """Calls ``fn(stage, phase, done, total)`` at the start of each phase and at each step."""

    def __init__(self, fn: Callable[[str, str, int, int], None]):
        super().__init__()
        self.fn = fn
        self.name, self.total = "", 0

    def phase(self, name: str, total: int) -> "CallbackProgress":
        self.name, self.total = name, total
        self.fn(self.stage, name, 0, total)
        return self

    def __call__(self, done: int) -> None:
        self.fn(self.stage, self.name, min(done, self.total), self.total)

    def ready(self, name: str, path) -> None:
        """Phase ``ready: NAME`` with nothing to count: the web app lists the file once it sees it."""
        self.fn(self.stage, f"ready: {name}", 0, 0)


def unit_of(phase: str) -> str:
    """The tqdm unit of a phase: frames unless the phase counts joints, iterations or parts."""
    for prefix, unit in _UNIT_PREFIXES:
        if phase.startswith(prefix):
            return unit
    return _UNITS.get(phase, "frame")


class BarProgress(NullProgress):
    """A tqdm bar per phase on stderr."""

    def __init__(self):
        super().__init__()
        self._bar = None

    def phase(self, name: str, total: int) -> "BarProgress":
        from tqdm import tqdm

        self.close()
        self._bar = tqdm(total=total, desc=name, unit=unit_of(name), file=sys.stderr, dynamic_ncols=True,
                         leave=True, mininterval=0.5)
        return self

    def __call__(self, done: int) -> None:
        if self._bar is not None:
            self._bar.update(min(done, self._bar.total) - self._bar.n)

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()
            self._bar = None

    def ready(self, name: str, path) -> None:
        """A line on stderr: the file is there to open while the rest runs."""
        self.close()
        print(f"mosculp: ready: {path}", file=sys.stderr, flush=True)


def as_progress(progress) -> Progress:
    """A :class:`Progress` from what callers pass: True (bars), False/None (nothing), a callable
    ``fn(stage, phase, done, total)``, or a Progress already."""
    if progress is True:
        return BarProgress()
    if progress is None or progress is False:
        return NullProgress()
    if hasattr(progress, "phase") and hasattr(progress, "close"):
        if not hasattr(progress, "ready"):                     # an older caller's object: results unannounced
            progress.ready = lambda name, path: None
        return progress
    if callable(progress):
        return CallbackProgress(progress)
    raise TypeError(f"progress: {progress!r} is neither a bool, a callable nor a Progress")
