"""Settings of ``mosculp serve``."""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path


def _default_three_dir() -> Path:
    """``web/node_modules/three`` of the source checkout (installed by install.sh via npm)."""
    return Path(__file__).resolve().parents[3] / "web" / "node_modules" / "three"


@dataclass
class ServeConfig:
    """Server settings.

    - ``host``/``port``: where uvicorn listens (loopback by default: the app has no accounts);
    - ``data``: folder holding ``jobs.sqlite`` and one folder per job (upload + work folder);
    - ``max_upload_mb``: uploads larger than this are refused while they stream in (MB = 2**20 B);
    - ``device``: fit and render device (auto: CUDA / the NVIDIA GL driver when present);
    - ``render_size``: longest side of the job's renders and previews, px;
    - ``three_dir``: the npm ``three`` package served at ``/vendor/three``.
    """
    host: str = "127.0.0.1"
    port: int = 8000
    data: Path = field(default_factory=lambda: Path("mosculp-data"))
    max_upload_mb: float = 500.0
    device: str = "auto"
    render_size: int = 1280
    three_dir: Path = field(default_factory=_default_three_dir)

    @property
    def max_upload_bytes(self) -> int:
        return int(self.max_upload_mb * 2 ** 20)
