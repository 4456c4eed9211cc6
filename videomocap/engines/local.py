"""The local engine: a pool of worker processes on this machine (one per core by default).

Workers are spawned (not forked: a forked copy of a process holding OpenGL, OpenNI2 or Ray
threads is unsafe), ignore SIGINT (the driver handles Ctrl-C and stops them) and live for the
whole map, so a model loaded through ``worker_cache`` is loaded once per worker. A worker that
dies breaks a ``ProcessPoolExecutor``; the engine then starts a new pool and resubmits the items
that were in flight, each up to ``max_retries`` times.
"""

from __future__ import annotations

import multiprocessing
import signal
from collections.abc import Iterable, Iterator
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from typing import Any

from videomocap.engines import Engine, Outcome, call_item, default_workers, limit_threads


def _init_worker() -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    limit_threads()


class LocalEngine(Engine):
    """``workers`` processes (default: one per core) running ``call_item``."""

    name = "local"

    def __init__(self, workers: int | None = None, max_retries: int = 2):
        self.workers = int(workers or default_workers())
        self.max_retries = max_retries
        self._pool: ProcessPoolExecutor | None = None

    def _start(self) -> ProcessPoolExecutor:
        if self._pool is None:
            self._pool = ProcessPoolExecutor(
                self.workers, mp_context=multiprocessing.get_context("spawn"), initializer=_init_worker
            )
        return self._pool

    def worker_pids(self) -> list[int]:
        """The pids of the pool's live worker processes (for tests and diagnostics)."""
        processes = getattr(self._pool, "_processes", None) or {}
        return [p.pid for p in processes.values() if p.is_alive()]

    def map(self, func_path: str, items: Iterable[Any], options: dict | None = None) -> Iterator[Outcome]:
        options = dict(options or {})
        pending = iter(enumerate(items))
        attempts: dict[int, int] = {}
        running: dict[Future, tuple[int, Any]] = {}
        retry: list[tuple[int, Any]] = []

        def submit(index: int, item: Any) -> None:
            attempts[index] = attempts.get(index, 0) + 1
            running[self._start().submit(call_item, func_path, item, options, index)] = (index, item)

        def refill() -> None:
            while len(running) < self.workers:
                if retry:
                    submit(*retry.pop(0))
                    continue
                try:
                    submit(*next(pending))
                except StopIteration:
                    return

        refill()
        while running:
            done, _ = wait(running, return_when=FIRST_COMPLETED)
            broken = False
            for future in done:
                index, item = running.pop(future)
                try:
                    outcome = future.result()
                except BrokenProcessPool:
                    broken = True
                    if attempts[index] > self.max_retries:
                        yield Outcome(index=index, error=f"WorkerDied: a worker process died running this item "
                                      f"{attempts[index]} times", attempts=attempts[index])
                    else:
                        retry.append((index, item))
                    continue
                outcome.attempts = attempts[index]
                yield outcome
            if broken:
                # Every item of a broken pool fails with it: recycle the pool, resubmit them all.
                retry.extend(running.values())
                running.clear()
                retry.sort(key=lambda pair: pair[0])
                self._discard_pool()
            refill()

    def _discard_pool(self) -> None:
        pool, self._pool = self._pool, None
        if pool is not None:
            for process in list((getattr(pool, "_processes", None) or {}).values()):
                if process.is_alive():
                    process.kill()
            pool.shutdown(wait=True, cancel_futures=True)

    def close(self, cancel: bool = False) -> None:
        if cancel:
            self._discard_pool()
        elif self._pool is not None:
            self._pool.shutdown(wait=True)
            self._pool = None
