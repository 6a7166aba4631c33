"""Shared end-to-end plumbing: a service process with its JSON log, a daa-sim flight in a thread."""

from __future__ import annotations

import json
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path

from sim.loopback.relay import MessageLog, Relay
from sim.loopback.runner import LoopbackConfig, LoopbackRun
from sim.loopback.world import select_encounter
from sim.scenarios import load_encounter_file

LONG_HEAD_ON = {
    "area_m": [2000, 1000],
    "encounters": [
        {
            "name": "head-on from 760 m",
            "ownship": {"x": 100, "y": 500, "vx": 12, "vy": 0},
            "intruders": [{"x": 860, "y": 500, "vx": -12, "vy": 0}],
        }
    ],
}
"""A head-on from 760 m: the service engages about 30 s before the closest approach."""


def start_service(spawn, port: int, policy_dir: Path, log: Path, *settings: str) -> subprocess.Popen:
    """``daa-service`` on udp:127.0.0.1:``port``, its JSON log lines into ``log``."""
    args = [sys.executable, "-m", "daa_service", "--mavlink", f"udp:127.0.0.1:{port}",
            "--policy", str(policy_dir), "--log-format", "json", *settings]  # fmt: skip
    with log.open("w") as stderr:
        return spawn(args, stdout=subprocess.DEVNULL, stderr=stderr)


def service_events(log: Path) -> list[dict]:
    """The service's log lines (JSON objects)."""
    return [json.loads(line) for line in log.read_text().splitlines() if line.startswith("{")]


def wait_for(condition: Callable[[], object], timeout_s: float, what: str):
    """Poll ``condition`` until it returns something truthy; fail after ``timeout_s``."""
    limit = time.monotonic() + timeout_s
    while time.monotonic() < limit:
        if value := condition():
            return value
        time.sleep(0.01)
    raise AssertionError(f"timed out waiting for {what}")


class Flight(threading.Thread):
    """One daa-sim encounter flown in a thread towards ``port``; :meth:`result` waits for its end."""

    def __init__(self, port: int, scenario, encounter, **config) -> None:
        super().__init__(daemon=True)
        config = {"speedup": 3.0, "wait_for_service_s": 30.0} | config
        self.loop = LoopbackRun(
            LoopbackConfig(mavlink=f"udpout:127.0.0.1:{port}", **config), scenario, encounter
        )
        self.outcome: dict | None = None

    def run(self) -> None:
        self.outcome = self.loop.run()

    def result(self, timeout_s: float = 60.0) -> dict:
        self.join(timeout_s)
        assert not self.is_alive() and self.outcome is not None, "the flight did not finish"
        return self.outcome


def long_head_on(tmp_path: Path):
    """``LONG_HEAD_ON`` as a scenario and its encounter."""
    path = tmp_path / "long.json"
    path.write_text(json.dumps(LONG_HEAD_ON))
    scenario = load_encounter_file(path)
    return scenario, select_encounter(scenario, 0, 0)


def setpoints(log: MessageLog, after: float = float("-inf"), before: float = float("inf")) -> list:
    return log.find("to_vehicle", "SET_POSITION_TARGET_LOCAL_NED", after, before)


def wait_until_started(*logs: Path) -> None:
    """Until each service (its JSON log) has loaded its policy and opened its link: a test that hands
    a running encounter over to one does not depend on how long a process takes to start."""
    for log in logs:
        wait_for(lambda log=log: '"event": "started"' in log.read_text(), 120.0, f"the service of {log.name}")


def hand_over(relay: Relay, port: int) -> float:
    """Turn the relay (and so the vehicle's link) to the service on ``port``; the wall time of the switch."""
    relay.target = ("127.0.0.1", port)
    return time.monotonic()
