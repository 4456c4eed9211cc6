"""videomocap.ahead.run_ahead: a stage in a worker thread, a few items ahead of the consumer."""

from __future__ import annotations

import threading
import time

import pytest

from videomocap.ahead import run_ahead


def test_items_come_in_order_from_another_thread():
    threads = []

    def items():
        for n in range(50):
            threads.append(threading.get_ident())
            yield n

    assert list(run_ahead(items(), depth=3)) == list(range(50))
    assert set(threads) == {threads[0]} and threads[0] != threading.get_ident()


def test_the_worker_runs_at_most_depth_items_ahead():
    made = []

    def items():
        for n in range(100):
            made.append(n)
            yield n

    stages = run_ahead(items(), depth=2)
    assert next(stages) == 0
    time.sleep(0.3)  # time enough for the worker to run away, were it not bounded
    # taken: 1; queued: 2; one more made and waiting to be put
    assert len(made) <= 1 + 2 + 1
    stages.close()


def test_an_error_arrives_after_the_items_before_it():
    def items():
        yield 1
        yield 2
        raise OSError("camera unplugged")

    got = []
    with pytest.raises(OSError, match="camera unplugged"):
        for item in run_ahead(items()):
            got.append(item)
    assert got == [1, 2]


def test_keyboard_interrupt_in_the_worker_reaches_the_consumer():
    def items():
        yield 1
        raise KeyboardInterrupt

    stages = run_ahead(items())
    assert next(stages) == 1
    with pytest.raises(KeyboardInterrupt):
        next(stages)


def test_stopping_early_stops_and_closes_the_worker_before_returning():
    closed = threading.Event()

    def items():
        try:
            n = 0
            while True:
                yield n
                n += 1
        finally:
            closed.set()

    stages = run_ahead(items(), depth=2)
    for item in stages:
        if item == 5:
            break
    stages.close()
    # the source's own clean-up ran (in the worker) before close() returned
    assert closed.is_set()
    assert not any(t.name == "videomocap-ahead" for t in threading.enumerate())


def test_a_consumer_that_fails_stops_the_worker():
    def items():
        yield from range(1000)

    def consume():
        for item in run_ahead(items(), depth=1):
            if item == 3:
                raise ValueError("fit failed")

    with pytest.raises(ValueError, match="fit failed"):
        consume()
    time.sleep(0.2)
    assert not any(t.name == "videomocap-ahead" for t in threading.enumerate())


def test_depth_must_be_positive():
    with pytest.raises(ValueError, match="depth"):
        list(run_ahead([1, 2], depth=0))
