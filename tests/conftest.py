import os
from pathlib import Path

import pytest

# Under pytest-xdist (two workers on two cores) each worker, and the command-line runs it
# starts, computes with one thread: two workers each asking for both cores slowed torch ~10x.
if os.environ.get("PYTEST_XDIST_WORKER"):
    for var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS", "NUMBA_NUM_THREADS"):
        os.environ.setdefault(var, "1")

from mosculp.testing.data import SHARED_DATA  # noqa: E402  (importing mosculp loads numpy: after the settings)

ROOT = Path(__file__).resolve().parents[1]


def shared(*parts: str) -> Path:
    """A path under ../shared/data; skips the test when that material is not on this machine."""
    p = SHARED_DATA.joinpath(*parts)
    if not p.exists():
        pytest.skip(f"{p} is not here (real test material from ../shared/data)")
    return p


@pytest.fixture(scope="session")
def blazepose():
    from mosculp.keypoints.blazepose import BlazePose

    return BlazePose()


@pytest.fixture(scope="session")
def body():
    """The Anny body model (built once per machine by install.sh)."""
    from mosculp.body.model import Body

    return Body()


@pytest.fixture(scope="session")
def dance_fit(tmp_path_factory):
    """dance_studio.mp4 tracked and fitted with the real command line: (workdir, fit's CompletedProcess).
    Made once per test run: the xdist workers share it (the first one makes it, under a file lock)."""
    import pickle
    import subprocess
    import sys

    from filelock import FileLock

    clip = shared("clips", "dance_studio.mp4")
    base = tmp_path_factory.getbasetemp()
    root = base.parent if os.environ.get("PYTEST_XDIST_WORKER") else base
    wd, done = root / "dance_fit", root / "dance_fit.pickle"

    def cli(*a):
        return subprocess.run([sys.executable, "-m", "mosculp.cli", *a], capture_output=True, text=True,
                              timeout=1800)
    with FileLock(str(root / "dance_fit.lock")):
        if done.exists():
            return wd, pickle.loads(done.read_bytes())
        wd.mkdir(exist_ok=True)
        r = cli("track", str(clip), "-o", str(wd), "--no-overlay", "-q")
        assert r.returncode == 0, r.stderr
        r = cli("fit", str(wd), "-q")
        assert r.returncode == 0, r.stderr
        done.write_bytes(pickle.dumps(r))
    return wd, r
