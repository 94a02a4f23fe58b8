"""Where the shared test material lives, and work folders made from its clips.

The material (real clips, mocap, labelled photos; ``shared/data/README.md``) sits beside the
checkout in ``../shared/data``, or where ``MOSCULP_SHARED_DATA`` says.
"""
from __future__ import annotations

import os
import subprocess
import sys
import tempfile
from pathlib import Path

#: The checkout this package is in (``src/mosculp/testing`` -> the repository root).
REPO = Path(__file__).resolve().parents[3]
#: The shared material's folder (it may be absent: callers skip then).
SHARED_DATA = Path(os.environ.get("MOSCULP_SHARED_DATA", REPO.parent / "shared" / "data"))
#: The clip most benchmarks start from (300 frames, 1920x1080).
DANCE_CLIP = SHARED_DATA / "clips" / "dance_studio.mp4"

# The command line that makes each stage's artifacts from the clip, into a work folder.
_STAGE_ARGS = {"track": lambda clip, wd: ["track", str(clip), "-o", str(wd), "--no-overlay", "-q"],
               "fit": lambda clip, wd: ["fit", str(wd), "-q"]}


def clip_workdir(workdir: str | os.PathLike | None, artifact: str, stages: tuple[str, ...],
                 clip: Path = DANCE_CLIP, prefix: str = "mosculp_") -> Path | None:
    """A work folder holding ``artifact`` (a file name such as ``"body.npz"``).

    ``workdir`` itself when it has the file; else ``clip`` goes through ``stages`` (``"track"``,
    then ``"fit"``) of ``python -m mosculp.cli`` into ``workdir``, or into a new temporary folder
    named ``prefix...`` when ``workdir`` is None. Returns None, after printing that it skips,
    when the clip is not on this machine; a failing stage raises ``CalledProcessError``.
    """
    wd = Path(workdir) if workdir else None
    if wd is not None and (wd / artifact).exists():
        return wd
    if not clip.exists():
        print(f"skipped: {clip} is absent")
        return None
    wd = wd or Path(tempfile.mkdtemp(prefix=prefix))
    for stage in stages:
        subprocess.run([sys.executable, "-m", "mosculp.cli", *_STAGE_ARGS[stage](clip, wd)], check=True)
    return wd
