"""Independent pieces of a design study on every core: local worker processes that die with calibopt.

The Monte Carlo's chunks, the IPOPT multistart's stop counts and the Pareto points are independent and
deterministic, so they run one per process (a process per core; the BLAS of each held to one thread by the
work itself, :mod:`calibopt.blas`) and give the same results in any order. A Ctrl-C, a SIGTERM or a failed
piece stops every worker at once; a killed calibopt leaves none behind.

Within :func:`shared_workers` (a whole design study) every stage uses one pool: its workers are forked once and keep
what they have loaded and compiled from stage to stage, and stages that run at the same time (from threads of the
study, :func:`calibopt.design.run.run_design`) share the cores with no pool of their own.
"""

from __future__ import annotations

import contextlib
import gc
import os
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import Future, ProcessPoolExecutor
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
    # what the worker inherits from the parent lives as long as the worker: out of the cyclic collector's passes
    # (a Monte Carlo chunk makes many short-lived objects; its collections scanned the whole inherited heap)
    gc.freeze()


def stop_workers(pool: ProcessPoolExecutor) -> None:
    """End a pool's workers now (not after their current task) and drop its queue."""
    for proc in list(getattr(pool, "_processes", {}).values()):
        proc.terminate()
    pool.shutdown(wait=False, cancel_futures=True)


def workers_for(n_tasks: int) -> int:
    """Worker processes for ``n_tasks`` independent tasks: one per core, at most one per task."""
    return min(os.cpu_count() or 1, n_tasks)


#: The pool of :func:`shared_workers`: (the process that made it, the pool), or None.
_SHARED: tuple[int, ProcessPoolExecutor] | None = None


def shared_pool() -> ProcessPoolExecutor | None:
    """The pool of the :func:`shared_workers` block this process is in, or None (a forked worker inherits the
    variable, not the pool: it is the parent's)."""
    return _SHARED[1] if _SHARED is not None and _SHARED[0] == os.getpid() else None


@contextlib.contextmanager
def shared_workers() -> Iterator[ProcessPoolExecutor | None]:
    """One pool of worker processes (one per core) for every :func:`map_on_cores` and Monte Carlo campaign within
    the block, in any thread of this process: forked once, so the workers keep their loaded libraries and caches
    from stage to stage, and stages running at once share the cores. A failure or an interrupt anywhere in the
    block ends the workers at once. Nested blocks use the outer pool; with one core there is none."""
    global _SHARED
    if shared_pool() is not None or (os.cpu_count() or 1) <= 1:
        yield shared_pool()
        return
    pool = ProcessPoolExecutor(max_workers=os.cpu_count() or 1, initializer=die_with_parent)
    # every worker forked now, from this thread, before the stages' threads exist (a fork-context pool forks all its
    # workers at its first task and none after): forked at a stage thread's first task, a worker inherited whatever
    # lock another stage's thread held at that instant, an import's module lock among them, and waited for it forever
    pool.submit(os.getpid).result()
    _SHARED = (os.getpid(), pool)
    try:
        yield pool
    except BaseException:
        stop_workers(pool)
        raise
    finally:
        _SHARED = None
        pool.shutdown(wait=True)


def submit(pool: ProcessPoolExecutor, fn: Callable[..., Any], *args: Any) -> Future:
    """``fn(*args)`` on one core of a worker of ``pool`` (:func:`single_core`)."""
    return pool.submit(_on_one_core, fn, *args)


def in_order(futures: Sequence[Future]) -> Iterator[Any]:
    """The futures' results in their order; if one fails or the caller stops, the rest are cancelled (a shared
    pool's other work goes on)."""
    try:
        for f in futures:
            yield f.result()
    except BaseException:
        for f in futures:
            f.cancel()
        raise


def map_on_cores(fn: Callable[..., Any], tasks: Sequence[tuple], serial: bool = False,
                 first: Sequence[int] | None = None) -> Iterator[Any]:
    """``fn(*task)`` for every task, yielded in the order of ``tasks``: on every core, or in this process when
    ``serial`` or there is one core. ``first``: the task indices to start first (the longest), default in order.
    In a worker a task runs on one core (:func:`single_core`): the other cores run the other tasks. Within
    :func:`shared_workers` the tasks go to its pool."""
    order = list(first) if first is not None else list(range(len(tasks)))
    shared = shared_pool()
    if shared is not None and not serial:
        futures = {i: submit(shared, fn, *tasks[i]) for i in order}
        yield from in_order([futures[i] for i in range(len(tasks))])
        return
    workers = workers_for(len(tasks))
    if serial or workers <= 1:
        for task in tasks:
            yield fn(*task)
        return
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


@contextlib.contextmanager
def beside(fn: Callable[..., Any], *args: Any) -> Iterator[None]:
    """``fn(*args)`` in a forked copy of this process while the block runs here (for work that only writes files,
    such as one of two reports drawn from the same figures); the block's end waits for it, and its failure is an
    error here (:class:`calibopt.errors.CalibOptError`, its message the child's). Serially (``fn`` first) where
    there is no ``fork`` or one core."""
    import multiprocessing as mp

    if (os.cpu_count() or 1) < 2 or "fork" not in mp.get_all_start_methods():
        fn(*args)
        yield
        return
    ctx = mp.get_context("fork")
    recv, send = ctx.Pipe(duplex=False)
    proc = ctx.Process(target=_beside_child, args=(send, fn, args), daemon=True)
    proc.start()
    send.close()
    try:
        yield
    except BaseException:
        proc.terminate()
        proc.join()
        raise
    proc.join()
    error = recv.recv() if recv.poll() else f"exited with status {proc.exitcode}"
    recv.close()
    if error:
        from calibopt.errors import CalibOptError

        raise CalibOptError(f"{getattr(fn, '__name__', 'a task')} (in a child process) failed: {error}")


def _beside_child(send, fn: Callable[..., Any], args: tuple) -> None:
    """The child of :func:`beside`: ``fn(*args)``, then an empty message (or the error's) to the parent."""
    try:
        fn(*args)
        send.send("")
    except BaseException as exc:  # noqa: BLE001 - reported to the parent, which raises it
        send.send(f"{type(exc).__name__}: {exc}")
    finally:
        send.close()

