"""Independent pieces of a design study on every core: local worker processes that die with calibopt.

The Monte Carlo's chunks, the IPOPT multistart's stop counts and the Pareto points are independent and
deterministic, so they run one per process (a process per core; the BLAS of each held to one thread by the
work itself, :mod:`calibopt.blas`) and give the same results in any order. A Ctrl-C, a SIGTERM or a failed
piece stops every worker at once; a killed calibopt leaves none behind.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import ProcessPoolExecutor
from typing import Any

from calibopt.blas import one_blas_thread
from calibopt.estimation import kalman


def die_with_parent() -> None:
    """Pool worker initialiser: the kernel sends SIGTERM to the worker when calibopt dies (Linux
    ``PR_SET_PDEATHSIG``), so a killed ``calibopt design`` leaves no orphaned workers; elsewhere a no-op."""
    import ctypes
    import signal

    # the CLI's SIGTERM handler (raise SystemExit) is inherited by forked workers, where the pool would catch it
    # as a task's exception and carry on; a worker just ends on SIGTERM
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, int(signal.SIGTERM), 0, 0, 0)  # PR_SET_PDEATHSIG = 1
    except (OSError, AttributeError):  # pragma: no cover - not Linux
        return
    if os.getppid() == 1:  # the parent died before prctl took effect
        os._exit(1)


def stop_workers(pool: ProcessPoolExecutor) -> None:
    """End a pool's workers now (not after their current task) and drop its queue."""
    for proc in list(getattr(pool, "_processes", {}).values()):
        proc.terminate()
    pool.shutdown(wait=False, cancel_futures=True)


def workers_for(n_tasks: int) -> int:
    """Worker processes for ``n_tasks`` independent tasks: one per core, at most one per task."""
    return min(os.cpu_count() or 1, n_tasks)


def map_on_cores(fn: Callable[..., Any], tasks: Sequence[tuple], serial: bool = False,
                 first: Sequence[int] | None = None) -> Iterator[Any]:
    """``fn(*task)`` for every task, yielded in the order of ``tasks``: on every core, or in this process when
    ``serial`` or there is one core. ``first``: the task indices to start first (the longest), default in order.
    In a worker a task runs on one core (:func:`single_core`): the other cores run the other tasks."""
    workers = workers_for(len(tasks))
    if serial or workers <= 1:
        for task in tasks:
            yield fn(*task)
        return
    order = list(first) if first is not None else list(range(len(tasks)))
    with ProcessPoolExecutor(max_workers=workers, initializer=die_with_parent) as pool:
        try:
            futures = {i: pool.submit(_on_one_core, fn, *tasks[i]) for i in order}
            for i in range(len(tasks)):
                yield futures[i].result()
        except BaseException:  # Ctrl-C, SIGTERM (SystemExit), a failed task, the caller stopping: end the workers
            stop_workers(pool)
            raise


@contextlib.contextmanager
def single_core() -> Iterator[None]:
    """Within the block calibopt's numerics use one core: the BLAS one thread (:func:`calibopt.blas.one_blas_thread`)
    and the estimator no second thread for the trajectory (:func:`calibopt.estimation.kalman.pipeline_threads`).
    For the work of a worker process while the other cores run the other workers."""

    before = kalman.set_pipeline_threads(0)
    try:
        with one_blas_thread():
            yield
    finally:
        kalman.set_pipeline_threads(before)


def _on_one_core(fn: Callable[..., Any], *args: Any) -> Any:
    """``fn(*args)`` within :func:`single_core` (a task of :func:`map_on_cores` in a worker process)."""
    with single_core():
        return fn(*args)
