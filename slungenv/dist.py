"""Where independent jobs run: here (``local``, one or more processes) or on Ray (``ray``).

``evaluate --backend`` (every (task, policy, episode) is a job) and ``python -m train sweep``
(every run) hand a list of picklable jobs and a module-level function to :func:`run_jobs`, which
returns the results in job order, whatever order they finished in, so a backend changes where
the work runs and never what it computes.

* ``local`` (the default, no Ray needed): ``workers=1`` runs the jobs in this process, in order;
  ``workers=N`` in N worker processes (``spawn``: no state inherited from this one).
* ``ray``: each job is a Ray task (one CPU). With no ``address`` a local Ray instance is started
  for the call and stopped after it (``num_cpus=workers`` when given); with an address
  (``auto``, ``HOST:PORT``, ``ray://HOST:10001``) it joins that cluster and leaves it running.
  A task whose worker process dies (killed, out of memory, a lost node) is retried by Ray
  (``max_retries``); an exception raised by the job itself is not retried (it would fail again)
  and ends the call with that error. Results are gathered by job index, so a retried job is
  counted once.

Ray is an optional extra (``pip install slungenv[dist]``; ``make test`` installs it from the
lock); asking for ``ray`` without it is a clear error before any job runs.
"""

from __future__ import annotations

import concurrent.futures as cf
import multiprocessing as mp
import os
from collections.abc import Callable, Sequence
from typing import Any

BACKENDS = ("local", "ray")
"""Valid ``backend`` values."""

MAX_RETRIES = 3
"""Ray retries of a task whose worker died."""


def check_backend(backend: str, address: str | None = None, workers: int | None = None) -> None:
    """ValueError naming a bad backend, address or worker count; ImportError (with the extra to
    install) for ``ray`` without Ray. Call it before any long work."""
    if backend not in BACKENDS:
        raise ValueError(f"unknown backend {backend!r}; valid: {', '.join(BACKENDS)}")
    if address is not None:
        if backend != "ray":
            raise ValueError(f"an address ({address!r}) needs backend 'ray', not {backend!r}")
        if not isinstance(address, str) or not address.strip():
            raise ValueError(f"address must be a non-empty string, got {address!r}")
    if workers is not None and (
        isinstance(workers, bool) or not isinstance(workers, int) or workers < 1
    ):
        raise ValueError(f"workers must be an integer >= 1, got {workers!r}")
    if backend == "ray":
        try:
            import ray  # noqa: F401
        except ImportError as exc:
            raise ImportError(
                "backend 'ray' needs Ray: pip install 'slungenv[dist]' (make test installs it)"
            ) from exc


def run_jobs(
    fn: Callable[[Any], Any],
    jobs: Sequence[Any],
    backend: str = "local",
    address: str | None = None,
    workers: int | None = None,
    progress: Callable[[], None] | None = None,
    max_retries: int = MAX_RETRIES,
) -> list[Any]:
    """``[fn(job) for job in jobs]`` on ``backend`` (module docstring), in job order.

    ``fn`` must be importable by name (a module-level function) and ``jobs`` picklable for the
    process and Ray backends. ``progress()`` is called once per finished job."""
    check_backend(backend, address, workers)
    jobs = list(jobs)
    if backend == "local":
        n = 1 if workers is None else workers
        if n == 1 or len(jobs) <= 1:
            out = []
            for job in jobs:
                out.append(fn(job))
                if progress is not None:
                    progress()
            return out
        return _run_processes(fn, jobs, min(n, len(jobs)), progress)
    return _run_ray(fn, jobs, address, workers, progress, max_retries)


THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")
"""One thread per worker for numpy's BLAS and torch, as Ray gives its one-CPU tasks: N workers
with a thread pool each oversubscribe the cores (2 processes on 2 cores ran the published suite
no faster than 1). The numbers do not change (tested: same rows on every backend)."""


def _run_processes(
    fn: Callable[[Any], Any], jobs: list[Any], n: int, progress: Callable[[], None] | None
) -> list[Any]:
    out: list[Any] = [None] * len(jobs)
    saved = {k: os.environ.get(k) for k in THREAD_VARS}
    for k in THREAD_VARS:  # the spawned workers inherit them at their start
        os.environ.setdefault(k, "1")
    try:
        return _pool(fn, jobs, n, progress, out)
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def _pool(
    fn: Callable[[Any], Any],
    jobs: list[Any],
    n: int,
    progress: Callable[[], None] | None,
    out: list[Any],
) -> list[Any]:
    with cf.ProcessPoolExecutor(max_workers=n, mp_context=mp.get_context("spawn")) as pool:
        futures = {pool.submit(fn, job): i for i, job in enumerate(jobs)}
        try:
            for fut in cf.as_completed(futures):
                out[futures[fut]] = fut.result()
                if progress is not None:
                    progress()
        except BaseException:
            for fut in futures:
                fut.cancel()
            raise
    return out


def _run_ray(
    fn: Callable[[Any], Any],
    jobs: list[Any],
    address: str | None,
    workers: int | None,
    progress: Callable[[], None] | None,
    max_retries: int,
) -> list[Any]:
    import ray

    started = False
    if not ray.is_initialized():
        kw: dict[str, Any] = {"log_to_driver": False}
        if address is None:
            kw["include_dashboard"] = False
            kw["num_cpus"] = workers or os.cpu_count() or 1
            # the workers import this project as the driver does (same interpreter, same tree)
            kw["runtime_env"] = {"env_vars": {"PYTHONPATH": _pythonpath()}}
        else:
            kw["address"] = address
        ray.init(**kw)
        started = True
    try:
        task = ray.remote(num_cpus=1, max_retries=max_retries, retry_exceptions=False)(_call)
        task = task.options(name=getattr(fn, "__name__", "job"))  # the worker's process title
        fn_ref = ray.put(fn)
        refs = [task.remote(fn_ref, job) for job in jobs]
        index = {ref: i for i, ref in enumerate(refs)}
        out: list[Any] = [None] * len(jobs)
        pending = list(refs)
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            for ref in done:
                out[index[ref]] = ray.get(ref)
                if progress is not None:
                    progress()
        return out
    finally:
        if started:
            ray.shutdown()


def _call(fn: Callable[[Any], Any], job: Any) -> Any:
    """The Ray task: any picklable callable, builtins included."""
    return fn(job)


def _pythonpath() -> str:
    """This project's root first, then the driver's PYTHONPATH (workers started by a local Ray
    instance run from a temporary folder, where ``import baselines`` would fail)."""
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    rest = os.environ.get("PYTHONPATH", "")
    return root + (os.pathsep + rest if rest else "")


__all__ = ["BACKENDS", "MAX_RETRIES", "check_backend", "run_jobs"]
