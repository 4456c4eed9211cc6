"""Two-stage pipelines: one stage in a worker thread, running a few items ahead of the consumer.

``run_ahead(items, depth=2)`` iterates the iterable ``items`` in a background thread and yields
its items in order, at most ``depth`` of them made before the consumer takes them. Live capture
uses it to read and detect frame t+1 (OpenCV decoding and ONNX Runtime, which release the GIL)
while the main thread fits frame t, so that on two cores a frame costs the longer of the two
stages instead of their sum.

An exception raised by ``items`` is raised again in the consumer at the point where the item
would have come. When the consumer stops early (``close()``, ``break``, an exception,
Ctrl-C), the worker is told to stop and is joined before ``run_ahead``'s generator returns, so
that the caller may close what ``items`` reads from (a camera, a file) afterwards; the items it
made ahead are dropped.
"""

from __future__ import annotations

import queue
import threading
from collections.abc import Iterable, Iterator
from typing import TypeVar

T = TypeVar("T")

_DONE = object()
_POLL_S = 0.05  # how often a blocked put or get looks at the stop flag (and lets Ctrl-C in)


class _Failed:
    def __init__(self, error: BaseException) -> None:
        self.error = error


def run_ahead(items: Iterable[T], depth: int = 2, name: str = "videomocap-ahead") -> Iterator[T]:
    """``items``, made in a worker thread up to ``depth`` (>= 1) items ahead (see the module
    docstring)."""
    if depth < 1:
        raise ValueError(f"run_ahead: depth must be at least 1, got {depth}")
    made: queue.Queue = queue.Queue(maxsize=int(depth))
    stop = threading.Event()

    def put(item) -> bool:
        while not stop.is_set():
            try:
                made.put(item, timeout=_POLL_S)
                return True
            except queue.Full:
                continue
        return False

    def work() -> None:
        source = iter(items)
        try:
            for item in source:
                if not put(item):
                    return
        except BaseException as error:  # handed to the consumer, which raises it
            put(_Failed(error))
            return
        finally:
            close = getattr(source, "close", None)
            if close is not None:  # a generator's own finally blocks run here, in this thread
                close()
        put(_DONE)

    worker = threading.Thread(target=work, name=name, daemon=True)
    worker.start()
    try:
        while True:
            try:
                item = made.get(timeout=_POLL_S)
            except queue.Empty:
                if not worker.is_alive() and made.empty():
                    raise RuntimeError("run_ahead: the worker thread ended without a result") from None
                continue
            if item is _DONE:
                return
            if isinstance(item, _Failed):
                raise item.error
            yield item
    finally:
        stop.set()
        worker.join()
