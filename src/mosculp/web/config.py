"""Settings of ``mosculp serve`` (frozen, like the stages' configs in :mod:`mosculp.config`)."""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from ..config import check_device
from ..errors import MosculpError


def _default_three_dir() -> Path:
    """``web/node_modules/three`` of the source checkout (installed by install.sh via npm)."""
    return Path(__file__).resolve().parents[3] / "web" / "node_modules" / "three"


@dataclass(frozen=True)
class ServeConfig:
    """Server settings."""

    host: str = "127.0.0.1"
    """address uvicorn listens on (loopback by default: the app has no accounts)"""
    port: int = 8000
    """TCP port"""
    data: Path = field(default_factory=lambda: Path("mosculp-data"))
    """folder holding jobs.sqlite and one folder per job (upload + work folder)"""
    max_upload_mb: float = 500.0
    """uploads larger than this are refused while they stream in, MB (2**20 bytes)"""
    device: str = "auto"
    """fit and render device: cpu, cuda or auto (CUDA and the NVIDIA GL driver when present)"""
    render_size: int = 1280
    """longest side of each job's renders and previews, px"""
    three_dir: Path = field(default_factory=_default_three_dir)
    """the npm ``three`` package, served at /vendor/three"""
    allow_hosts: tuple[str, ...] = ()
    """host names served besides the loopback names and ``host`` (the Host header is checked)"""
    token: str | None = None
    """a secret every request must carry (for a server other machines can reach)"""
    body_timeout_s: float = 30.0
    """a request body that sends nothing for this long is cut, s"""

    def __post_init__(self):
        if not 0 < self.port < 65536:
            raise MosculpError(f"--port {self.port}: give 1-65535")
        if self.max_upload_mb <= 0:
            raise MosculpError(f"--max-upload-mb {self.max_upload_mb}: give a positive size")
        check_device("--device", self.device)
        if not self.body_timeout_s > 0:
            raise MosculpError(f"--body-timeout {self.body_timeout_s}: give a positive number of seconds")
        if self.token is not None and len(self.token) < 8:
            raise MosculpError("--token: give at least 8 characters")

    @property
    def loopback(self) -> bool:
        """Whether only this machine can reach the server."""
        return self.host in ("127.0.0.1", "localhost", "::1") or self.host.startswith("127.")

    @property
    def max_upload_bytes(self) -> int:
        return int(self.max_upload_mb * 2 ** 20)
