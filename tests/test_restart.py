"""``kill -9`` of daa-service in the middle of an avoidance, then a new one: it re-engages within 2 s.

``test_e2e`` restarts the service after SIGTERM (it releases first); here it dies without a word,
so the vehicle keeps flying its last setpoint. The new service is started beforehand on a port of
its own and hears nothing until the relay between daa-sim and the services turns to it at the
kill, so that what is measured is the service's re-engagement, not how long a process takes to
start on a loaded machine: from the first GLOBAL_POSITION_INT it receives to its first setpoint,
in vehicle time (the time_boot_ms of the fixes delivered).
"""

from __future__ import annotations

import os
import signal
import time

import pytest

from sim.loopback.relay import MessageLog, Relay
from tests.support.flights import (
    Flight,
    hand_over,
    long_head_on,
    service_events,
    setpoints,
    start_service,
    wait_for,
    wait_until_started,
)
from tests.support.policies import shipped_policy

pytestmark = pytest.mark.timeout(240)

RE_ENGAGE_LIMIT_S = 2.0
SPEEDUP = 4.0


def test_kill_9_mid_avoidance_then_restart_re_engages_within_2_s_and_ends_safe(spawn, udp_port, tmp_path):
    policy, first_port, second_port = shipped_policy("head-on"), udp_port(), udp_port()
    first_log, second_log = tmp_path / "first.log", tmp_path / "second.log"
    first = start_service(spawn, first_port, policy, first_log)
    second = start_service(spawn, second_port, policy, second_log)
    wait_until_started(first_log, second_log)
    log = MessageLog()
    scenario, encounter = long_head_on(tmp_path)
    with Relay(("127.0.0.1", 0), ("127.0.0.1", first_port), tap=log) as relay:
        flight = Flight(relay.address[1], scenario, encounter, speedup=SPEEDUP)
        flight.start()
        engaged = wait_for(lambda: setpoints(log), 30.0, "the first setpoint")[0][0]
        into_avoidance_s = lambda: log.vehicle_time_s(time.monotonic()) - log.vehicle_time_s(engaged)  # noqa: E731
        wait_for(lambda: into_avoidance_s() >= 3.0, 60.0, "3 vehicle seconds of avoidance")
        os.killpg(first.pid, signal.SIGKILL)
        assert first.wait(5) == -signal.SIGKILL
        killed = time.monotonic()
        switched = hand_over(relay, second_port)
        result = flight.result()
    second.terminate()
    assert second.wait(10) == 0

    first_fix_wall = log.find("to_service", "GLOBAL_POSITION_INT", after=switched)[0][0]
    resumed = setpoints(log, after=switched)
    assert resumed, "the new service never commanded"
    re_engaged_wall = resumed[0][0]
    vehicle_delay_s = log.vehicle_time_s(re_engaged_wall) - log.vehicle_time_s(first_fix_wall)
    assert vehicle_delay_s <= RE_ENGAGE_LIMIT_S, vehicle_delay_s  # wall clock: bench/network_faults.py
    assert not setpoints(log, after=killed + 0.1, before=first_fix_wall)  # nobody commanded in between

    texts = [s["text"] for s in result["alerts"]["statustext"]]
    engagements = [i for i, text in enumerate(texts) if text.startswith("DAA engaged")]
    assert len(engagements) == 2, texts
    between = texts[engagements[0] : engagements[1]]
    assert not any(text.startswith("DAA released") for text in between), texts  # killed: no release
    assert "stopped" not in {e["event"] for e in service_events(first_log)}  # died without releasing
    assert result["outcome"] == "safe", result
