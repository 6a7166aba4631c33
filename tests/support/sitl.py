"""Shared by the SITL tests: the skip rule, the service to fly, the runs, the clean-up check.

Every SITL run of the suite is flown once, all of them side by side (``PARALLEL`` at a time),
the first time a SITL test asks for them (:func:`sitl_runs`); both SITL test modules read the
same results, so the pool stays full and the suite's added time stays a few minutes.
"""

from __future__ import annotations

import functools
import os
import shlex
from concurrent.futures import ThreadPoolExecutor

import pytest

from sim.sitl import processes
from sim.sitl.encounter import SIM_ADSB, EncounterConfig, run_encounter

SITL_DIR = processes.sitl_dir()
MISSING = processes.missing_binaries(SITL_DIR)
skip_without_sitl = pytest.mark.skipif(
    bool(MISSING), reason=f"ArduPilot SITL binaries absent from {SITL_DIR} ({', '.join(MISSING)})"
)
SPEEDUP = float(os.environ.get("DAA_SITL_SPEEDUP", "8"))
"""SITL's --speedup in the tests (the physics run on SITL's own clock; the service on vehicle time)."""
PARALLEL = int(os.environ.get("DAA_SITL_PARALLEL", "3"))
SERVICE_COMMAND = (
    tuple(shlex.split(os.environ.get("DAA_SITL_SERVICE_COMMAND", ""))) or processes.SERVICE_COMMAND
)
"""The service under test: this checkout's, or another build (``DAA_SITL_SERVICE_COMMAND='daa-service'``)."""
WALL_TIMEOUT_S = 420.0
SEED = 1
SCRIPTED = [
    (vehicle, geometry) for vehicle in ("copter", "plane") for geometry in ("head-on", "crossing", "climbing")
]
"""Vehicle and geometry of the scripted encounters, each flown with and without the service."""


def _config(**fields) -> EncounterConfig:
    return EncounterConfig(
        speedup=SPEEDUP, wall_timeout_s=WALL_TIMEOUT_S, service_command=SERVICE_COMMAND, **fields
    )


CONFIGS = {
    **{
        (vehicle, geometry, service): _config(vehicle=vehicle, kind=geometry, seed=SEED, service=service)
        for vehicle, geometry in SCRIPTED
        for service in (False, True)
    },
    "sim-adsb": _config(vehicle="copter", kind=SIM_ADSB),
    "mavproxy": _config(vehicle="copter", kind="head-on", seed=SEED, router="mavproxy"),
}


@functools.cache
def sitl_runs() -> dict:
    """Every run of :data:`CONFIGS`, once: ``name: result`` or the exception it raised."""
    with ThreadPoolExecutor(PARALLEL) as pool:
        futures = {name: pool.submit(run_encounter, c) for name, c in CONFIGS.items()}
    results = {}
    for name, future in futures.items():
        error = future.exception()
        results[name] = error if error is not None else future.result()[0]
    assert_nothing_left_running()
    return results


def result_of(name):
    value = sitl_runs()[name]
    if isinstance(value, Exception):
        pytest.fail(f"the SITL run {name} failed: {value}")
    return value


def assert_nothing_left_running() -> None:
    left = processes.live_processes()
    assert left == [], f"processes left running: {[p.args for p in left]}"
