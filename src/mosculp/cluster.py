"""Ray for the pieces of one run that do not depend on each other (issue 23), and the Ray start
that ``mosculp batch`` shares.

Today that is the fit's windows of a clip longer than ``FitConfig.window`` frames (the first
window is fitted in the run's process: it gives the body shape; the others go to Ray,
:func:`mosculp.body.fit.fit_windows`) and the sculpture's time chunks of a span longer than
``SculptConfig.chunk_frames`` (:func:`mosculp.sculpture.union.sweep_parts`): tasks of one CPU
each, with this process's torch threads, that come back in order and are joined as in one
process. ``mosculp run --workers N`` starts a local Ray
instance of N CPUs; ``--address`` joins an existing cluster. Without either nothing here is
imported and the run stays in its process.
"""
from __future__ import annotations

import os

from .config import ClusterConfig
from .errors import MosculpError


def start_ray(cfg):
    """Ray, started (local with ``cfg.workers`` CPUs, or connected to ``cfg.address``) unless it
    runs; ``cfg``: a :class:`~mosculp.config.ClusterConfig` or
    :class:`~mosculp.config.BatchConfig`. Returns (ray, whether we started it)."""
    os.environ.setdefault("RAY_ACCEL_ENV_VAR_OVERRIDE_ON_ZERO", "0")     # quiet: no GPU env rewriting notice
    os.environ.setdefault("RAY_enable_metrics_collection", "0")         # no metrics agent (and its error)
    try:
        import ray
    except ImportError:
        raise MosculpError("Ray is not installed (pip install 'ray>=2.9'); run without --workers/--address") from None
    if ray.is_initialized():
        return ray, False
    from .body.model import cache_dir
    cache_dir()                                                         # the workers read the same Anny cache
    threads = cfg.task_threads() if isinstance(cfg, ClusterConfig) else cfg.threads
    # idle OpenMP threads sleep instead of spinning: two tasks of this process's two threads on
    # two cores fitted 4 windows in 48 s, 134 s spinning (the same sums either way)
    env = {"OMP_NUM_THREADS": str(threads), "NUMBA_NUM_THREADS": str(threads), "OMP_WAIT_POLICY": "PASSIVE"}
    for k in ("ANNY_CACHE_DIR", "PYTHONPATH"):
        if k in os.environ:
            env[k] = os.environ[k]
    kw = dict(runtime_env={"env_vars": env}, logging_level="ERROR", log_to_driver=False)
    if cfg.address:
        ray.init(address=cfg.address, **kw)
    else:
        ray.init(num_cpus=cfg.workers, num_gpus=0, include_dashboard=False, object_store_memory=200 * 1024 ** 2, **kw)
    return ray, True


def _in_worker(fn, threads: int, *args):
    """``fn(*args)`` in a Ray worker with ``threads`` torch threads."""
    import torch
    torch.set_num_threads(threads)
    return fn(*args)


class RayMapper:
    """``mapper(fn, [args, ...]) -> [fn(*args), ...]`` in order, each call a Ray task of one CPU;
    :meth:`close` shuts down a Ray instance this mapper started."""

    def __init__(self, cfg: ClusterConfig):
        self.cfg = cfg
        self.ray, self.started = start_ray(cfg)

    def __call__(self, fn, arg_lists) -> list:
        task = self.ray.remote(num_cpus=1, max_retries=2)(_in_worker)
        refs = [task.remote(fn, self.cfg.task_threads(), *a) for a in arg_lists]
        return self.ray.get(refs)

    def cpus(self) -> int:
        """The CPUs the Ray cluster offers (at least 1): as many one-CPU tasks run at once."""
        return max(1, int(self.ray.cluster_resources().get("CPU", 1)))

    def close(self) -> None:
        if self.started:
            self.ray.shutdown()
            self.started = False


def task_mapper(cfg: ClusterConfig | None) -> RayMapper | None:
    """The mapper for a stage's independent pieces (the fit's windows, the sculpture's time
    chunks): a :class:`RayMapper` when ``cfg`` asks for Ray, else None (the pieces one after
    the other in this process)."""
    return RayMapper(cfg) if cfg is not None and cfg.enabled else None
