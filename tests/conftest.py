import os
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SHARED_DATA = Path(os.environ.get("MOSCULP_SHARED_DATA", ROOT.parent / "shared" / "data"))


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
    """dance_studio.mp4 tracked and fitted with the real command line: (workdir, fit's CompletedProcess)."""
    import subprocess
    import sys

    clip = shared("clips", "dance_studio.mp4")
    wd = tmp_path_factory.mktemp("dance_fit")

    def cli(*a):
        return subprocess.run([sys.executable, "-m", "mosculp.cli", *a], capture_output=True, text=True,
                              timeout=1800)
    r = cli("track", str(clip), "-o", str(wd), "--no-overlay", "-q")
    assert r.returncode == 0, r.stderr
    r = cli("fit", str(wd), "-q")
    assert r.returncode == 0, r.stderr
    return wd, r
