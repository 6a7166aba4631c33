"""Running the blocks of a :class:`~sim.encounter_model.run.ModelRun` on Ray.

``address`` None starts a local Ray with ``workers`` CPUs (and stops it afterwards); an address
(``auto``, ``ray://host:10001``, …) joins a running cluster. Each block is one Ray task of one CPU;
a worker process keeps its loaded model, compiled kernels and policy between tasks. While Ray
starts, the driver flies the first blocks itself. Blocks are deterministic by seed, so the results
equal a single-process run's whoever flies them.
"""

from __future__ import annotations

import os
import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any

from daa_service.policy import Policy
from sim.encounter_model.run import BlockResult, ModelRun, load_run_policy, provide_policy


class RayUnavailable(RuntimeError):
    """Ray is not installed (it is the optional ``[ray]`` extra)."""


START_ATTEMPTS = 3
"""Ray gives its local node 30 s to register; on a loaded machine that can fail, so start again."""


THREAD_LIMITS = ("OMP_NUM_THREADS", "NUMBA_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS")
WORKER_ENV = dict.fromkeys(THREAD_LIMITS, "1")
"""One thread per worker, so N workers use N cores."""


def _init(ray, options: dict) -> None:
    for attempt in range(START_ATTEMPTS):
        try:
            ray.init(
                **options,
                include_dashboard=False,
                log_to_driver=False,
                configure_logging=False,
                runtime_env={"env_vars": WORKER_ENV},
            )
            return
        except Exception as error:  # Ray raises a bare Exception when its node times out
            ray.shutdown()
            if attempt == START_ATTEMPTS - 1:
                raise RayUnavailable(f"Ray did not start ({error})") from None


def _fly(
    fly_one: Callable[[ModelRun, int], BlockResult], run: ModelRun, block: int, policy: Policy | None
) -> BlockResult:
    if policy is not None and run.policy is not None:
        provide_policy(run.policy, policy)
    return fly_one(run, block)


@contextmanager
def ray_session(address: str | None = None, workers: int | None = None) -> Iterator[Any]:
    """Ray, started for the block (a local one with ``workers`` CPUs, or joining ``address``) unless
    this process already runs it; stopped afterwards only if started here."""
    ray = _import_ray()
    started = not ray.is_initialized()
    if started:
        options = {"address": address} if address else {"num_cpus": workers or os.cpu_count() or 1}
        _init(ray, options)
    try:
        yield ray
    finally:
        if started:
            ray.shutdown()


def _import_ray():
    try:
        import ray
    except ImportError:
        raise RayUnavailable("Ray is not installed: pip install '.[ray]'") from None
    return ray


class _Blocks:
    """The blocks not yet handed out, taken one at a time by the driver's thread and by Ray."""

    def __init__(self, count: int) -> None:
        self._next = 0
        self._count = count
        self._lock = threading.Lock()

    def take(self) -> int | None:
        with self._lock:
            if self._next == self._count:
                return None
            self._next += 1
            return self._next - 1


def run_blocks_on_ray(
    run: ModelRun,
    fly_one: Callable[[ModelRun, int], BlockResult],
    address: str | None = None,
    workers: int | None = None,
    driver_flies: bool = True,
) -> list[BlockResult]:
    """Every block of ``run`` as Ray tasks; results in block order.

    With ``driver_flies``, this process flies blocks itself (in a thread) while Ray starts, and stops
    taking new ones once Ray has returned its first block: Ray's start-up, tens of seconds on a busy
    machine, is then not lost. Which process flies a block does not change it. The run's policy is
    loaded here once and shipped to the workers through the object store.
    """
    ray = _import_ray()
    blocks = _Blocks(run.blocks)
    results: dict[int, BlockResult] = {}
    stop = threading.Event()
    failure: list[BaseException] = []

    def fly_here() -> None:
        try:
            while not stop.is_set() and (block := blocks.take()) is not None:
                results[block] = fly_one(run, block)
        except BaseException as error:  # re-raised by the caller's thread
            failure.append(error)

    here = threading.Thread(target=fly_here, name="daa-eval-driver-blocks", daemon=True)
    if driver_flies:
        here.start()
    try:
        with ray_session(address, workers) as ray:
            task = ray.remote(num_cpus=1)(_fly)
            policy = ray.put(load_run_policy(run.policy)) if run.policy is not None else None
            run_ref, fly_ref = ray.put(run), ray.put(fly_one)
            slots = 2 * max(1, int(ray.cluster_resources().get("CPU", 1)))  # one running, one queued each
            pending: dict[Any, int] = {}
            while not failure:
                while len(pending) < slots and (block := blocks.take()) is not None:
                    pending[task.remote(fly_ref, run_ref, block, policy)] = block
                if not pending:
                    break
                done, _ = ray.wait(list(pending), num_returns=1)
                stop.set()
                for ref in done:
                    results[pending.pop(ref)] = ray.get(ref)
    finally:
        stop.set()
        if here.is_alive():
            here.join()
    if failure:
        raise failure[0]
    return [results[block] for block in range(run.blocks)]
