"""The real command line in a subprocess, and its one-line user errors.

Errors a user can fix are exactly one ``mosculp: error: ...`` line on stderr, exit code 2,
no traceback (:func:`assert_user_error` checks all three).
"""
from __future__ import annotations

import os
import subprocess
import sys


def run_cli(*args: str, cwd: str | os.PathLike | None = None, timeout: float = 120) -> subprocess.CompletedProcess:
    """Run ``python3 -m mosculp.cli ARGS`` in a subprocess; text stdout/stderr."""
    return subprocess.run([sys.executable, "-m", "mosculp.cli", *args], cwd=cwd, capture_output=True,
                          text=True, timeout=timeout)


#: Lines native libraries print to stderr on their own (TFLite announcing its CPU delegate).
NATIVE_NOISE = ("INFO: Created TensorFlow Lite XNNPACK delegate for CPU.",)


def error_lines(proc: subprocess.CompletedProcess, allow_native_noise: bool = False) -> list[str]:
    """stderr's lines, less blank ones (and the native libraries' lines if allowed)."""
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    if allow_native_noise:
        lines = [ln for ln in lines if ln.strip() not in NATIVE_NOISE]
    return lines


def assert_user_error(proc: subprocess.CompletedProcess, *needles: str,
                      allow_native_noise: bool = False) -> str:
    """Exit code 2, no traceback, stderr exactly one ``mosculp: error:`` line containing every needle.

    Returns that line.
    """
    assert "Traceback" not in proc.stderr, proc.stderr
    assert proc.returncode == 2, (proc.returncode, proc.stderr)
    lines = error_lines(proc, allow_native_noise)
    assert len(lines) == 1, lines
    line = lines[0]
    assert line.startswith("mosculp: error: "), line
    for n in needles:
        assert n.lower() in line.lower(), (n, line)
    return line
