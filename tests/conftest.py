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
