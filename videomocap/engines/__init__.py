"""Engines that map one per-item function over many items: a local process pool or Ray.

The unit of work everywhere is a plain, importable function ``func(item, options) -> dict``
named by its dotted path (``"videomocap.engines.tasks:capture_item"``), with ``item`` and
``options`` plain picklable values. The same function runs under every engine; an engine only
decides where. ``call_item`` is what a worker runs around it: it imports the function once per
process, pins numeric libraries to one thread (so results do not depend on how many threads a
worker had), times the call and turns an exception into an error record instead of a crash.

``make_engine("local" | "ray", workers=N, address=ADDR)`` returns an ``Engine``:
``engine.map(func_path, items, options)`` yields ``Outcome`` values in the order the items
finish, never more than ``engine.workers`` in flight. A worker that dies (killed, out of
memory) is replaced and its item retried, up to ``max_retries`` times, then reported as an
error; it never stops the map. ``worker_cache(key, factory)`` keeps a model loaded once per
worker process, never once per item. Ray is imported only by ``videomocap.engines.ray_engine``.
"""

from __future__ import annotations

import importlib
import os
import socket
import time
import traceback
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from typing import Any

# Each worker uses one thread per numeric library: N workers fill N cores, and a BLAS product
# gives the same bits in every worker (thread splits may change floating-point sums).
THREAD_ENV = {
    "OMP_NUM_THREADS": "1",
    "OPENBLAS_NUM_THREADS": "1",
    "MKL_NUM_THREADS": "1",
    "NUMEXPR_NUM_THREADS": "1",
    "LP_NUM_THREADS": "1",  # Mesa llvmpipe (the synth renderer)
    "OPENCV_FOR_THREADS_NUM": "1",
}

ENGINES = ("local", "ray")

_FUNCTIONS: dict[str, Callable] = {}
_CACHE: dict[Any, Any] = {}
_LOADS: list[Any] = []


@dataclass
class Outcome:
    """What came back for ``items[index]``: ``result`` (the function's dict) or ``error`` (one
    line: ``"SourceError: clip.mp4: cannot open"``), the worker that ran it (``host``, ``pid``),
    ``seconds`` spent in the function (wall) and ``cpu_s`` (CPU time of the worker process in it,
    all threads: the cost on a dedicated core), ``attempts`` (> 1 after a worker died under it) and
    ``loads`` (models this worker process had loaded through ``worker_cache`` so far) and
    ``max_rss_mb`` (the worker process's peak resident memory so far, MiB)."""

    index: int
    result: dict | None = None
    error: str | None = None
    host: str = ""
    pid: int = 0
    seconds: float = 0.0
    cpu_s: float = 0.0
    attempts: int = 1
    loads: int = 0
    max_rss_mb: float = 0.0
    extra: dict = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        return self.error is None


def resolve(func_path: str) -> Callable:
    """The function named ``"package.module:function"``, imported once per process."""
    func = _FUNCTIONS.get(func_path)
    if func is None:
        module, _, name = func_path.partition(":")
        if not name:
            raise ValueError(f"a function path is 'module:function', got {func_path!r}")
        func = getattr(importlib.import_module(module), name)
        _FUNCTIONS[func_path] = func
    return func


def worker_cache(key: Any, factory: Callable[[], Any]) -> Any:
    """``factory()`` the first time ``key`` is asked for in this process, the same object after.

    Task functions load models through it (``worker_cache(("detector", path), lambda:
    Detector(path))``), so a worker loads each model once whatever the number of items.
    """
    if key not in _CACHE:
        _CACHE[key] = factory()
        _LOADS.append(key)
    return _CACHE[key]


def limit_threads() -> None:
    """Set ``THREAD_ENV`` in this process (before numpy/OpenCV are imported, to take effect)."""
    for name, value in THREAD_ENV.items():
        os.environ.setdefault(name, value)
    # A corrupt input is reported in the manifest; OpenCV's own warnings would only repeat it.
    os.environ.setdefault("OPENCV_LOG_LEVEL", "ERROR")
    try:
        import cv2

        cv2.setNumThreads(1)
    except ImportError:  # OpenCV is a core dependency; this guards odd installs only
        pass


def call_item(func_path: str, item: Any, options: dict, index: int = 0) -> Outcome:
    """Run ``func(item, options)`` in this process and wrap what happens in an ``Outcome``.

    An exception becomes ``error`` (its type and message, one line); ``KeyboardInterrupt`` and
    ``SystemExit`` propagate. This is the body of every engine's task.
    """
    limit_threads()
    start, cpu = time.perf_counter(), time.process_time()
    outcome = Outcome(index=index, host=socket.gethostname(), pid=os.getpid())
    try:
        result = resolve(func_path)(item, options)
        if not isinstance(result, dict):
            raise TypeError(f"{func_path} returned {type(result).__name__}, not a dict")
        outcome.result = result
    except Exception as error:  # noqa: BLE001 - one bad item must never stop a batch
        message = " ".join(str(error).split()) or repr(error)
        outcome.error = f"{type(error).__name__}: {message}"
        outcome.extra["traceback"] = traceback.format_exc(limit=-3)
    outcome.seconds = time.perf_counter() - start
    outcome.cpu_s = time.process_time() - cpu
    outcome.loads = len(_LOADS)
    outcome.max_rss_mb = _peak_rss_mb()
    return outcome


def _peak_rss_mb() -> float:
    try:
        import resource
    except ImportError:  # not POSIX
        return 0.0
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # Linux: KiB


class Engine:
    """Base of the engines: ``map`` runs ``func_path`` over ``items``; ``close`` releases the
    workers (``cancel=True``: now, dropping what is running)."""

    name = "engine"
    workers = 1
    max_retries = 2

    def map(self, func_path: str, items: Iterable[Any], options: dict | None = None) -> Iterator[Outcome]:
        raise NotImplementedError

    def close(self, cancel: bool = False) -> None:
        pass

    def describe(self) -> dict:
        return {"engine": self.name, "workers": self.workers}

    def __enter__(self):
        return self

    def __exit__(self, kind, value, trace) -> None:
        self.close(cancel=kind is not None)


class Schedule:
    """The bookkeeping both engines share: ``items`` taken in order, at most ``limit`` in flight,
    each launch counted in ``attempts``, items whose worker died run again first. ``launch(index,
    item)`` starts one item and returns its handle (a future, a Ray object ref); ``running`` maps
    handles to ``(index, item)``."""

    def __init__(self, items: Iterable[Any], limit: int, launch: Callable[[int, Any], Any]):
        self._pending = iter(enumerate(items))
        self._limit = limit
        self._launch = launch
        self.attempts: dict[int, int] = {}
        self.running: dict[Any, tuple[int, Any]] = {}
        self.retry: list[tuple[int, Any]] = []

    def _submit(self, index: int, item: Any) -> None:
        self.attempts[index] = self.attempts.get(index, 0) + 1
        self.running[self._launch(index, item)] = (index, item)

    def refill(self) -> None:
        while len(self.running) < self._limit:
            if self.retry:
                self._submit(*self.retry.pop(0))
                continue
            try:
                self._submit(*next(self._pending))
            except StopIteration:
                return

    def worker_died(self, index: int, item: Any, max_retries: int, error: str) -> Outcome | None:
        """The failed Outcome once ``item`` has died ``max_retries`` + 1 times, else None (it is
        queued to run again)."""
        if self.attempts[index] > max_retries:
            return Outcome(index=index, error=error, attempts=self.attempts[index])
        self.retry.append((index, item))
        return None


def default_workers() -> int:
    """The cores this process may use (``os.sched_getaffinity``), at least 1."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not Linux
        return max(1, os.cpu_count() or 1)


def make_engine(name: str = "local", workers: int | None = None, address: str | None = None) -> Engine:
    """An engine by name: ``"local"`` (a process pool of ``workers``, default one per core) or
    ``"ray"`` (Ray tasks; ``address`` ``"auto"`` or ``"HOST:PORT"`` joins a running cluster,
    ``None`` starts a local one; ``workers`` caps the tasks in flight, default the cluster's
    CPUs). Raises ``ValueError`` for another name, ``ImportError`` naming the ``[ray]`` extra
    when Ray is not installed."""
    if workers is not None and workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    if name == "local":
        if address is not None:
            raise ValueError("--address applies to the ray engine only")
        from videomocap.engines.local import LocalEngine

        return LocalEngine(workers)
    if name == "ray":
        from videomocap.engines.ray_engine import RayEngine

        return RayEngine(workers, address)
    raise ValueError(f"engine must be one of {', '.join(ENGINES)}, got {name!r}")


def map_ordered(engine: Engine, func_path: str, items: list, options: dict | None = None) -> Iterator[Outcome]:
    """``engine.map`` re-ordered to the items' order, holding back only the outcomes that
    finished ahead of a slower earlier item: a reduction over it (a sum of statistics) gives
    the same bits whichever engine and worker count ran it."""
    waiting: dict[int, Outcome] = {}
    following = 0
    for outcome in engine.map(func_path, items, options):
        waiting[outcome.index] = outcome
        while following in waiting:
            yield waiting.pop(following)
            following += 1
