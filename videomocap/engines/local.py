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
from concurrent.futures import FIRST_COMPLETED, CancelledError, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from typing import Any

from videomocap.engines import Engine, Outcome, Schedule, call_item, default_workers, limit_threads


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
        schedule = Schedule(items, self.workers, lambda index, item: self._launch(func_path, item, options, index))
        schedule.refill()
        while schedule.running:
            done, _ = wait(schedule.running, return_when=FIRST_COMPLETED)
            broken = False
            for future in done:
                index, item = schedule.running.pop(future)
                try:
                    outcome = future.result()
                except (BrokenProcessPool, CancelledError):  # cancelled: dropped with a pool that broke
                    broken = True
                    count = schedule.attempts[index]
                    reason = f"WorkerDied: a worker process died running this item {count} times"
                    failed = schedule.worker_died(index, item, self.max_retries, reason)
                    if failed is not None:
                        yield failed
                    continue
                outcome.attempts = schedule.attempts[index]
                yield outcome
            if broken:
                # Every item of a broken pool fails with it: recycle the pool, resubmit them all.
                schedule.retry.extend(schedule.running.values())
                schedule.running.clear()
                schedule.retry.sort(key=lambda pair: pair[0])
                self._discard_pool()
            schedule.refill()

    def _launch(self, func_path: str, item: Any, options: dict, index: int) -> Future:
        try:
            return self._start().submit(call_item, func_path, item, options, index)
        except BrokenProcessPool:
            # A worker died since the last wait: a new pool; the old pool's items come back broken and run again.
            self._discard_pool()
            return self._start().submit(call_item, func_path, item, options, index)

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
