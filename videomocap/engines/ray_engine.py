"""The Ray engine: ``call_item`` as a Ray task, at most ``workers`` in flight.

``RayEngine(workers, address)``: ``address=None`` starts a local Ray (``num_cpus`` = workers,
default the cores) and shuts it down at ``close``; ``"auto"`` or ``"HOST:PORT"`` joins a running
cluster (``ray start --head`` on one machine, ``ray start --address HEAD:6379`` on the others)
and leaves it running; an already initialised Ray (``ray.init`` in the caller) is used as is.
Every node needs the same videomocap installed and the inputs and OUTDIR on a shared path.

Ray reuses a worker process for many tasks of a job, so ``worker_cache`` loads a model once
per worker process, as the local engine does. Ray's own task retries are off: a task whose
worker died (``ray.exceptions.RayError`` on ``ray.get``) is resubmitted here, up to
``max_retries`` times, so both engines count attempts the same way. The worker's process
title is ``ray::videomocap_item`` while it runs an item.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from typing import Any

try:
    import ray
except ImportError as error:  # pragma: no cover - depends on the install
    raise ImportError("the ray engine needs Ray: pip install 'videomocap[ray]'") from error

from videomocap.engines import THREAD_ENV, Engine, Outcome, Schedule, call_item, default_workers


@ray.remote(num_cpus=1, max_retries=0)
def videomocap_item(func_path: str, item: Any, options: dict, index: int) -> Outcome:
    return call_item(func_path, item, options, index)


class RayEngine(Engine):
    """Ray tasks running ``call_item``; ``workers`` caps the tasks in flight."""

    name = "ray"

    def __init__(self, workers: int | None = None, address: str | None = None, max_retries: int = 2):
        self.address = address
        self.max_retries = max_retries
        self._owns_ray = False
        if not ray.is_initialized():
            if address is None:
                ray.init(num_cpus=int(workers or default_workers()), include_dashboard=False,
                         log_to_driver=False, runtime_env={"env_vars": dict(THREAD_ENV)})
            else:
                ray.init(address=address, log_to_driver=False, runtime_env={"env_vars": dict(THREAD_ENV)})
            self._owns_ray = True
        self.workers = int(workers or max(1, int(ray.cluster_resources().get("CPU", 1))))

    def describe(self) -> dict:
        return {"engine": self.name, "workers": self.workers, "address": self.address,
                "ray": ray.__version__, "nodes": len([n for n in ray.nodes() if n.get("Alive")])}

    def map(self, func_path: str, items: Iterable[Any], options: dict | None = None) -> Iterator[Outcome]:
        options_ref = ray.put(dict(options or {}))
        schedule = Schedule(
            items, self.workers, lambda index, item: videomocap_item.remote(func_path, item, options_ref, index)
        )
        schedule.refill()
        while schedule.running:
            done, _ = ray.wait(list(schedule.running), num_returns=1)
            for ref in done:
                index, item = schedule.running.pop(ref)
                try:
                    outcome = ray.get(ref)
                except ray.exceptions.RayError as error:
                    reason = " ".join(str(error).split())[:300]
                    count = schedule.attempts[index]
                    failed = schedule.worker_died(
                        index, item, self.max_retries, f"WorkerDied: {type(error).__name__} {count} times: {reason}"
                    )
                    if failed is not None:
                        yield failed
                    continue
                outcome.attempts = schedule.attempts[index]
                yield outcome
            schedule.refill()

    def close(self, cancel: bool = False) -> None:
        """Disconnect (and stop the local Ray this engine started). ``cancel`` (an interrupted
        batch): the tasks still running end with the driver's job, which Ray cleans up when the
        driver disconnects (in a Ray session the caller started, they finish unseen). They are
        not ``ray.cancel(force=True)``-ed first: with Ray 2.60 the killed tasks' replies,
        arriving as the driver shuts down, could crash it with a failed check in
        ``TaskManager::CompletePendingTask`` (1 run in 6 of the SIGINT test) instead of exiting
        130 with the manifest whole."""
        del cancel
        if self._owns_ray and ray.is_initialized():
            ray.shutdown()
        self._owns_ray = False
