"""Running the blocks of a :class:`~sim.encounter_model.run.ModelRun` on Ray.

``address`` None starts a local Ray with ``workers`` CPUs (and stops it afterwards); an address
(``auto``, ``ray://host:10001``, …) joins a running cluster. Each block is one Ray task of one CPU;
a worker process keeps its loaded model, compiled kernels and policy between tasks. Blocks are
deterministic by seed, so the results equal a single-process run's.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any

from sim.encounter_model.run import BlockResult, ModelRun


class RayUnavailable(RuntimeError):
    """Ray is not installed (it is the optional ``[ray]`` extra)."""


START_ATTEMPTS = 3
"""Ray gives its local node 30 s to register; on a loaded machine that can fail, so start again."""


def _init(ray, options: dict, env: dict) -> None:
    for attempt in range(START_ATTEMPTS):
        try:
            ray.init(
                **options,
                include_dashboard=False,
                log_to_driver=False,
                configure_logging=False,
                runtime_env={"env_vars": env},
            )
            return
        except Exception as error:  # Ray raises a bare Exception when its node times out
            ray.shutdown()
            if attempt == START_ATTEMPTS - 1:
                raise RayUnavailable(f"Ray did not start ({error})") from None


def _fly(fly_one: Callable[[ModelRun, int], BlockResult], run: ModelRun, block: int) -> BlockResult:
    return fly_one(run, block)


@contextmanager
def ray_session(address: str | None = None, workers: int | None = None) -> Iterator[Any]:
    """Ray, started for the block (a local one with ``workers`` CPUs, or joining ``address``) unless
    this process already runs it; stopped afterwards only if started here."""
    try:
        import ray
    except ImportError:
        raise RayUnavailable("Ray is not installed: pip install '.[ray]'") from None
    started = not ray.is_initialized()
    if started:
        options = {"address": address} if address else {"num_cpus": workers or os.cpu_count() or 1}
        # Workers inherit this process's environment; one thread each, so N workers use N cores.
        env = {"OMP_NUM_THREADS": "1", "NUMBA_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
        _init(ray, options, env)
    try:
        yield ray
    finally:
        if started:
            ray.shutdown()


def run_blocks_on_ray(
    run: ModelRun,
    fly_one: Callable[[ModelRun, int], BlockResult],
    address: str | None = None,
    workers: int | None = None,
) -> list[BlockResult]:
    """Every block of ``run`` as Ray tasks; results in block order."""
    with ray_session(address, workers) as ray:
        task = ray.remote(num_cpus=1)(_fly)
        run_ref, fly_ref = ray.put(run), ray.put(fly_one)
        return ray.get([task.remote(fly_ref, run_ref, block) for block in range(run.blocks)])
