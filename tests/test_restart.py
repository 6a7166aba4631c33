"""``kill -9`` of daa-service in the middle of an avoidance, then a restart: it re-engages within 2 s.

``test_e2e`` restarts the service after SIGTERM (it releases first); here it dies without a word,
so the vehicle keeps flying its last setpoint. The relay between daa-sim and the service holds
the vehicle's state and traffic back from the moment of the kill until the new service answers
(its heartbeat, sent once it hears the vehicle's): datagrams sent before its socket existed are
lost anyway, and holding them makes "the first ownship message" the first GLOBAL_POSITION_INT
delivered after that, so the re-engagement delay is measured from it, in vehicle time (the
time_boot_ms of the fixes delivered) and in wall time.
"""

from __future__ import annotations

import os
import signal
import time

import pytest

from sim.loopback.relay import MessageLog, Relay
from tests.support.flights import Flight, long_head_on, service_events, setpoints, start_service, wait_for
from tests.support.policies import shipped_policy

pytestmark = pytest.mark.timeout(120)

RE_ENGAGE_LIMIT_S = 2.0
SPEEDUP = 1.0
"""Real time: a process start on a loaded machine takes seconds of wall time, and the encounter must
still be under way when the new service answers (the re-engagement is measured in vehicle time)."""
HELD_BACK = ("GLOBAL_POSITION_INT", "ATTITUDE", "ADSB_VEHICLE", "COMMAND_ACK")
"""What the vehicle sends but its heartbeat: held back while the service restarts."""


def test_kill_9_mid_avoidance_then_restart_re_engages_within_2_s_and_ends_safe(spawn, udp_port, tmp_path):
    port, policy = udp_port(), shipped_policy("head-on")
    first_log = tmp_path / "first.log"
    first = start_service(spawn, port, policy, first_log)
    log = MessageLog()
    scenario, encounter = long_head_on(tmp_path)
    with Relay(("127.0.0.1", 0), ("127.0.0.1", port), tap=log) as relay:
        flight = Flight(relay.address[1], scenario, encounter, speedup=SPEEDUP)
        flight.start()
        engaged = wait_for(lambda: setpoints(log), 30.0, "the first setpoint")[0][0]
        time.sleep(max(0.0, engaged + 3.0 / SPEEDUP - time.monotonic()))  # 3 vehicle seconds into it
        os.killpg(first.pid, signal.SIGKILL)
        assert first.wait(5) == -signal.SIGKILL
        killed = time.monotonic()
        held = relay.cut("to_service", HELD_BACK)
        second = start_service(spawn, port, policy, tmp_path / "second.log")
        wait_for(lambda: log.find("to_vehicle", "HEARTBEAT", after=killed), 60.0, "the new service")
        relay.restore(held)
        result = flight.result()
    second.terminate()
    assert second.wait(10) == 0

    first_fix_wall = log.find("to_service", "GLOBAL_POSITION_INT", after=held.end)[0][0]
    resumed = setpoints(log, after=held.end)
    assert resumed, "the restarted service never commanded"
    re_engaged_wall = resumed[0][0]
    vehicle_delay_s = log.vehicle_time_s(re_engaged_wall) - log.vehicle_time_s(first_fix_wall)
    assert vehicle_delay_s <= RE_ENGAGE_LIMIT_S, vehicle_delay_s  # wall clock: bench/network_faults.py
    assert not setpoints(log, after=killed + 0.1, before=held.end)  # nobody commanded in between

    texts = [s["text"] for s in result["alerts"]["statustext"]]
    engagements = [i for i, text in enumerate(texts) if text.startswith("DAA engaged")]
    assert len(engagements) == 2, texts
    between = texts[engagements[0] : engagements[1]]
    assert not any(text.startswith("DAA released") for text in between), texts  # killed: no release
    assert "stopped" not in {e["event"] for e in service_events(first_log)}  # died without releasing
    assert result["outcome"] == "safe", result
