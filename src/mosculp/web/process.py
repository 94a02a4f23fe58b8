"""``mosculp serve`` as a child process on a free loopback port (for the tests and benchmarks)."""
from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
import urllib.error
import urllib.request
from pathlib import Path


def free_port() -> int:
    """A TCP port free on 127.0.0.1 now."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class ServerProcess:
    """Starts ``python -m mosculp.cli serve --data DATA --port P`` and waits until it answers.

    ``url``: ``http://127.0.0.1:P``; ``stop()`` interrupts it (SIGINT), ``kill()`` ends it at
    once (SIGKILL, as a crash would); its output goes to ``DATA/server.log``.
    """

    def __init__(self, data: Path, *args: str, port: int | None = None, timeout: float = 120.0):
        self.data = Path(data)
        self.data.mkdir(parents=True, exist_ok=True)
        self.port = port or free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        self.log = self.data / "server.log"
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        self._log = open(self.log, "ab")
        self.proc = subprocess.Popen([sys.executable, "-m", "mosculp.cli", "serve", "--data", str(self.data),
                                      "--port", str(self.port), *args], stdout=self._log, stderr=subprocess.STDOUT,
                                     env=env, start_new_session=True)     # its own group: job processes too
        t_end = time.monotonic() + timeout
        while True:
            if self.proc.poll() is not None:
                raise RuntimeError(f"mosculp serve exited with {self.proc.returncode}: {self.log.read_text()[-2000:]}")
            try:
                with urllib.request.urlopen(self.url + "/api/jobs", timeout=2) as r:
                    json.load(r)
                return
            except urllib.error.HTTPError:       # it answers, with a refusal (a server that needs its token)
                return
            except OSError:
                if time.monotonic() > t_end:
                    self.kill()
                    raise RuntimeError(f"mosculp serve did not answer in {timeout} s: {self.log.read_text()[-2000:]}")
                time.sleep(0.2)

    def _signal_group(self, sig) -> None:
        try:
            os.killpg(self.proc.pid, sig)
        except (ProcessLookupError, PermissionError):
            pass

    def stop(self) -> None:
        """SIGINT (uvicorn shuts down), then after 5 s SIGKILL to the server and its job processes."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(5)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self._signal_group(signal.SIGKILL)                 # a job process still running
        self._log.close()

    def kill(self) -> None:
        """A crash: SIGKILL to the server and the job processes it started."""
        if self.proc.poll() is None:
            self._signal_group(signal.SIGKILL)
            self.proc.wait()
        self._log.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.stop()
