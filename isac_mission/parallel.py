"""Process-pool map with an optional rich progress bar.

Independent locations and slots are spread over processes (not solver threads: Clarabel runs
single-threaded fastest here). Each worker process keeps its own cache of built cvxpy problems,
so a problem is compiled once per process and re-solved many times; for that the pool is kept
alive between calls (one pool per worker count, shut down at exit), since P2 maps over the slots
once per trust-region trial and a fresh pool would recompile every problem each time.
"""

from __future__ import annotations

import atexit
import multiprocessing as mp
import os
import signal
import sys
import threading
from concurrent.futures import ProcessPoolExecutor, as_completed, wait
from concurrent.futures.process import BrokenProcessPool
from typing import Callable, Iterable, Sequence, TypeVar

T = TypeVar("T")
R = TypeVar("R")


def default_workers() -> int:
    """All cores this process may use."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - not Linux
        return max(1, os.cpu_count() or 1)


def show_progress() -> bool:
    """Progress bars only on a terminal (never in CI logs or tests)."""
    return sys.stderr.isatty() and os.environ.get("ISAC_NO_PROGRESS") is None


class Progress:
    """A rich progress bar that is silent when stderr is not a terminal."""

    def __init__(self, description: str, total: int) -> None:
        self._bar = None
        if show_progress() and total > 0:
            from rich.progress import (BarColumn, MofNCompleteColumn, Progress as RichProgress,
                                       TextColumn, TimeElapsedColumn, TimeRemainingColumn)
            self._bar = RichProgress(TextColumn("{task.description}"), BarColumn(),
                                     MofNCompleteColumn(), TimeElapsedColumn(),
                                     TimeRemainingColumn(), transient=True)
            self._task = self._bar.add_task(description, total=total)

    def __enter__(self) -> "Progress":
        if self._bar is not None:
            self._bar.__enter__()
        return self

    def advance(self, n: int = 1) -> None:
        if self._bar is not None:
            self._bar.advance(self._task, n)

    def __exit__(self, *exc) -> None:
        if self._bar is not None:
            self._bar.__exit__(*exc)


_POOLS: dict[int, tuple[int, ProcessPoolExecutor]] = {}


def _pool(workers: int) -> ProcessPoolExecutor:
    entry = _POOLS.get(workers)
    if entry is None or entry[0] != os.getpid():      # a forked child must not reuse it
        ctx = mp.get_context("fork") if "fork" in mp.get_all_start_methods() else None
        # SIGINT is held while the workers are forked: a Ctrl-C that lands inside os.fork's
        # after-fork hooks is otherwise swallowed ("Exception ignored in _releaseLock") and the
        # plan runs on. Held, it is delivered as KeyboardInterrupt right after the pool is up
        # and registered (so it is shut down). The workers (and the executor's manager thread)
        # inherit the held mask: a terminal Ctrl-C reaches the parent only, which stops them.
        old = _hold_sigint()
        try:
            pool = ProcessPoolExecutor(max_workers=workers, mp_context=ctx)
            entry = _POOLS[workers] = (os.getpid(), pool)
            pool.submit(int).result()    # start the workers now, before any progress thread
        finally:
            _release_sigint(old)
    return entry[1]


def _hold_sigint():
    try:
        return signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    except (AttributeError, ValueError):     # pragma: no cover - not POSIX / not main thread
        return None


def _release_sigint(old) -> None:
    if old is not None:
        signal.pthread_sigmask(signal.SIG_SETMASK, old)


def worker_pids() -> list[int]:
    """Process ids of the kept workers this process owns (for CPU accounting in benchmarks)."""
    return [pid for owner, pool in list(_POOLS.values()) if owner == os.getpid()
            for pid in list(getattr(pool, "_processes", None) or {})]


@atexit.register
def shutdown_pools() -> None:
    """Stop the kept worker processes (also called at interpreter exit)."""
    while _POOLS:
        _, (pid, pool) = _POOLS.popitem()
        if pid == os.getpid():
            pool.shutdown(wait=True, cancel_futures=True)


def pmap(fn: Callable[[T], R], items: Sequence[T] | Iterable[T], *, workers: int | None = None,
         description: str = "working") -> list[R]:
    """``[fn(x) for x in items]`` across ``workers`` processes, order kept.

    ``fn`` must be picklable (a module-level function or a functools.partial of one). With one
    worker (or one item) everything runs in this process, which keeps tracebacks simple.
    Exceptions raised by ``fn`` propagate to the caller.
    """
    items = list(items)
    workers = default_workers() if workers is None else max(1, int(workers))
    workers = min(workers, len(items)) if items else 1
    out: list[R] = [None] * len(items)  # type: ignore[list-item]
    if workers > 1:
        _pool(workers)
    with Progress(description, len(items)) as bar:
        if workers == 1:
            for i, x in enumerate(items):
                out[i] = fn(x)
                bar.advance()
            return out
        return _pool_map(fn, items, workers, out, bar)


def _pool_map(fn, items: list, workers: int, out: list, bar: Progress) -> list:
    """The pool part of :func:`pmap` (``out`` filled in order)."""
    for attempt in (1, 2):
        pool = _pool(workers)
        futures: dict = {}
        try:
            with _foreground(len(items)) as fg:
                futures = {pool.submit(fn, x): i for i, x in enumerate(items)}
                for fut in as_completed(futures):
                    out[futures[fut]] = fut.result()
                    bar.advance()
                    fg.finished_one()
            break
        except BrokenProcessPool:
            # A worker died (killed, out of memory): start a fresh pool once.
            _POOLS.pop(workers, None)
            if attempt == 2:
                raise
        except BaseException:
            for f in futures:
                f.cancel()
            raise
    return out


# --------------------------------------------------------------------------- background maps
#: Maps of the pool in progress (:func:`pmap`) and the background maps waiting for them.
_STATE = {"foreground": 0}
_LOCK = threading.RLock()
_WAITING: list["Background"] = []


class _foreground:
    """A :func:`pmap`'s ``items`` pending in the pool (submitted, not finished; default: as many
    as fill any pool): :class:`Background` maps start items only in the workers they leave
    free, e.g. beside P1's single solves (one item), or at a map's tail."""

    def __init__(self, items: int = 1 << 30) -> None:
        self.left = int(items)

    def __enter__(self) -> "_foreground":
        with _LOCK:
            _STATE["foreground"] += self.left
        return self

    def finished_one(self) -> None:
        with _LOCK:
            if self.left > 0:
                self.left -= 1
                _STATE["foreground"] -= 1
        _feed_waiting()

    def __exit__(self, *exc) -> None:
        with _LOCK:
            _STATE["foreground"] -= self.left
            self.left = 0
        _feed_waiting()


def _feed_waiting() -> None:
    with _LOCK:
        waiting = list(_WAITING)
    for b in waiting:
        b._feed()


class Background:
    """``[fn(x) for x in items]`` in the kept worker processes *while they would be idle*: at
    most ``workers`` items in flight, less the items a :func:`pmap` has pending in the pool (a
    map's items are queued behind at most one background item per worker). For work
    known early that the plan needs later, run while this process does serial work (e.g. the
    straight-flight candidate's round-0 beams during P1's single solves). :meth:`result`
    returns the results in order (the items not started are then run as a map; the values are
    those of ``pmap``, which do not depend on where an item ran). One worker: nothing runs
    before :meth:`result`, which then maps here. :meth:`cancel` starts no more items."""

    def __init__(self, fn: Callable[[T], R], items: Sequence[T] | Iterable[T], *,
                 workers: int | None = None) -> None:
        self.fn, self.items = fn, list(items)
        workers = default_workers() if workers is None else max(1, int(workers))
        self.workers = min(workers, len(self.items)) if self.items else 1
        self._futures: dict[int, object] = {}
        self._next = 0
        self._cancelled = False
        self._pool = None
        if self.workers > 1:
            self._pool = _pool(self.workers)
            with _LOCK:
                _WAITING.append(self)
            self._feed()

    def _feed(self) -> None:
        # also called from the executor's thread (a finished item): never starts a pool there
        with _LOCK:
            pool = self._pool
            if self._cancelled or pool is None or _POOLS.get(self.workers, (0, None))[1] is not pool:
                return
            running = sum(1 for f in self._futures.values() if not f.done())
            while (running < self.workers - _STATE["foreground"]
                   and self._next < len(self.items)):
                i = self._next
                self._next += 1
                fut = pool.submit(self.fn, self.items[i])
                self._futures[i] = fut
                running += 1
                fut.add_done_callback(lambda _f: self._feed())
            if self._next >= len(self.items) and self in _WAITING:
                _WAITING.remove(self)

    def done_results(self) -> dict[int, R]:
        """The results finished so far (index -> value; items that raised left out)."""
        with _LOCK:
            futs = dict(self._futures)
        return {i: f.result() for i, f in futs.items()
                if f.done() and not f.cancelled() and f.exception() is None}

    def _stop(self) -> dict:
        """Start no more items; the futures of those started (index -> future)."""
        with _LOCK:
            self._cancelled = True
            if self in _WAITING:
                _WAITING.remove(self)
            return dict(self._futures)

    def _collect(self, futs: dict) -> dict[int, R]:
        """Each started item's result (a worker that died: the item again, here)."""
        out = {}
        for i, f in futs.items():
            try:
                out[i] = f.result()
            except BrokenProcessPool:
                _POOLS.pop(self.workers, None)
                out[i] = self.fn(self.items[i])
        return out

    def settled(self) -> dict[int, R]:
        """Start no more items, wait for those running; the results of every item started
        (index -> value; an item's exception propagates). The items not started are left to
        the caller (e.g. in its own map, so that one map's tail, not two, waits on the last)."""
        return self._collect(self._stop())

    def cancel(self) -> None:
        """Start no more items (those running finish; their results are dropped)."""
        self._stop()

    def result(self) -> list[R]:
        """Every item's result, in order; an item's exception propagates (the first)."""
        futs = self._stop()                  # what is not started yet is mapped below
        rest = [i for i in range(len(self.items)) if i not in futs]
        out: list = [None] * len(self.items)
        for i, x in zip(rest, pmap(self.fn, [self.items[i] for i in rest], workers=self.workers,
                                   description="working")):
            out[i] = x
        for i, x in self._collect(futs).items():
            out[i] = x
        return out


def pmap_beside(fn: Callable[[T], R], items: Sequence[T] | Iterable[T], local: Callable[[], R],
                *, workers: int | None = None) -> tuple[R, list[R]]:
    """``(local(), [fn(x) for x in items])`` with the items in the worker processes while
    ``local`` runs in this process (for independent writers: the figures beside the
    recording). One worker: everything here, in order. An exception (or an interrupt) in
    ``local`` or an item cancels the items not started and waits for the running ones before
    it propagates, so that no worker writes after the caller has cleaned up; a worker that
    dies has its items run here."""
    items = list(items)
    workers = default_workers() if workers is None else max(1, int(workers))
    workers = min(workers, len(items) + 1)          # this process runs ``local``
    if workers == 1 or not items:
        first = local()
        return first, [fn(x) for x in items]
    pool = _pool(workers)
    futures = [pool.submit(fn, x) for x in items]
    out: list[R] = []
    try:
        first = local()
        for x, f in zip(items, futures):
            try:
                out.append(f.result())
            except BrokenProcessPool:
                _POOLS.pop(workers, None)
                out.append(fn(x))
    except BaseException:
        for f in futures:
            f.cancel()
        wait(futures)
        raise
    return first, out
