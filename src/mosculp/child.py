"""A second Python process of this mosculp for work that runs beside the main one: a plain
``python -c`` child, not multiprocessing's spawn, which would import the caller's main script
again (a user's script that calls :func:`mosculp.pipeline.run` without a ``__main__`` guard
would run itself a second time). Its argument goes pickled on its stdin, its stderr is kept.
Users: the print stage beside the render (:mod:`mosculp.pipeline`), the display's
simplification beside the still's inputs (:mod:`mosculp.stages.sculpt`).
"""
from __future__ import annotations

import os
import pickle
import subprocess
import sys
import tempfile
import threading
from pathlib import Path


class Child:
    """``module.fn()`` in a child process; ``argv`` its ``sys.argv[1:]``, ``arg`` pickled on its
    stdin (``fn`` reads it with ``pickle.load(sys.stdin.buffer)``)."""

    def __init__(self, module: str, fn: str, argv: list[str], arg):
        here = str(Path(__file__).resolve().parents[1])                # the mosculp this process runs
        env = {**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, [here, os.environ.get("PYTHONPATH")]))}
        self.err = tempfile.TemporaryFile()
        self.proc = subprocess.Popen([sys.executable, "-c", f"from {module} import {fn}; {fn}()", *argv],
                                     stdin=subprocess.PIPE, stdout=subprocess.DEVNULL, stderr=self.err, env=env)
        data = pickle.dumps(arg, protocol=pickle.HIGHEST_PROTOCOL)
        # written on a thread: the child reads it after its imports, and this process goes on meanwhile
        self.feed = threading.Thread(target=self._feed, args=(data,), daemon=True)
        self.feed.start()

    def _feed(self, data: bytes) -> None:
        try:
            self.proc.stdin.write(data)
            self.proc.stdin.close()
        except (BrokenPipeError, OSError):                          # it ended early: wait() says why
            pass

    def wait(self) -> tuple[int, list[str]]:
        """Waits for it -> (exit code, the lines it wrote on stderr)."""
        rc = self.proc.wait()
        self.feed.join()
        self.err.seek(0)
        said = self.err.read().decode(errors="replace").strip().splitlines()
        self.err.close()
        return rc, said

    def stop(self) -> None:
        """Ends it now."""
        self.proc.kill()
        self.wait()
