"""Network faults between daa-sim and daa-service: loss with jitter, an ownship outage, an ADS-B outage.

``daa-service`` runs as a real process; daa-sim's loop runs in this process (as in ``test_e2e``),
and :class:`sim.loopback.relay.Relay` sits between them on 127.0.0.1 in a thread, its
:class:`MessageLog` recording every message delivered with its wall time.

Jitter in vehicle time. The requirement is 300 ms of jitter as the vehicle sees it. daa-sim's
lockstep (waiting at each decision instant for the answer) would hide any delay the relay adds,
so the loss runs fly without it (``lockstep_timeout_s = 0``) at speedup S
with 300/S ms of wall jitter: every wall delay is S times as long in vehicle time, and so is
any scheduling noise of this machine (which only makes the test harder). The outage tests
keep lockstep and measure vehicle time from the GLOBAL_POSITION_INT the relay delivered.
"""

from __future__ import annotations

import time

import pytest

from sim.loopback.relay import Faults, MessageLog, Relay
from sim.loopback.world import select_encounter
from sim.scenarios import make_scenario
from tests.support.flights import Flight, long_head_on, service_events, setpoints, start_service, wait_for
from tests.support.policies import shipped_policy

pytestmark = pytest.mark.timeout(120)

LOSS_SPEEDUP = 20.0
LOSS_SEEDS = (0, 1, 2)
JITTER_VEHICLE_S = 0.3
MAV_SEVERITY_CRITICAL = 2
MAV_SEVERITY_INFO = 6
OWNSHIP_STALE_S = 1.0
TRACK_STALE_S = 5.0


def statustexts(log: MessageLog, severity: int, after: float = float("-inf")) -> list:
    return [(wall, m) for wall, m in log.find("to_vehicle", "STATUSTEXT", after) if m.severity == severity]


@pytest.fixture(scope="module")
def services(module_spawn, udp_port, tmp_path_factory):
    """Services started together (their start-ups overlap): name → (port, process, log file)."""
    logs = tmp_path_factory.mktemp("services")
    started = {}
    for name, policy in (
        ("head-on", "head-on"),
        ("head-on-crossing", "head-on-crossing"),
        ("adsb", "head-on"),
    ):
        port = udp_port()
        process = start_service(module_spawn, port, shipped_policy(policy), logs / f"{name}.log")
        started[name] = (port, process, logs / f"{name}.log")
    return started


@pytest.mark.parametrize("scenario", ["head-on", "head-on-crossing"])
def test_twenty_percent_loss_and_300_ms_jitter_both_ways_still_no_collision(services, scenario):
    port = services[scenario][0]
    faults = Faults(loss=0.2, jitter_s=JITTER_VEHICLE_S / LOSS_SPEEDUP)
    encounters = make_scenario(scenario)
    for seed in LOSS_SEEDS:
        with Relay(("127.0.0.1", 0), ("127.0.0.1", port), faults, seed=seed) as relay:
            flight = Flight(relay.address[1], encounters, select_encounter(encounters, seed),
                            speedup=LOSS_SPEEDUP, lockstep_timeout_s=0.0)  # fmt: skip
            flight.start()
            result = flight.result()
            counts = relay.stats()
        assert result["service_heard"] and result["setpoints"]["velocity"] > 0, result
        assert not result["collision"], (seed, result)
        assert result["min_separation_m"] > encounters.collision_distance_m
        assert counts["to_service"]["dropped_loss"] and counts["to_vehicle"]["dropped_loss"], counts


def test_duplicated_and_reordered_datagrams_on_top_of_the_loss_still_no_collision(services):
    hold = JITTER_VEHICLE_S / LOSS_SPEEDUP
    faults = Faults(loss=0.2, jitter_s=hold, duplicate=0.2, reorder=0.2, reorder_hold_s=hold)
    encounters = make_scenario("head-on")
    with Relay(("127.0.0.1", 0), ("127.0.0.1", services["head-on"][0]), faults, seed=11) as relay:
        flight = Flight(relay.address[1], encounters, select_encounter(encounters, 3),
                        speedup=LOSS_SPEEDUP, lockstep_timeout_s=0.0)  # fmt: skip
        flight.start()
        result = flight.result()
        counts = relay.stats()
    assert result["setpoints"]["velocity"] > 0 and not result["collision"], result
    for direction in ("to_service", "to_vehicle"):
        assert counts[direction]["duplicated"] and counts[direction]["reordered"], counts


def test_ownship_feed_cut_for_3_s_mid_avoidance_stops_commanding_says_so_and_resumes(services, tmp_path):
    log = MessageLog()
    scenario, encounter = long_head_on(tmp_path)
    with Relay(("127.0.0.1", 0), ("127.0.0.1", services["head-on"][0]), tap=log) as relay:
        flight = Flight(relay.address[1], scenario, encounter, speedup=5.0)
        flight.start()
        first = wait_for(lambda: setpoints(log), 30.0, "the first setpoint")[0][0]
        wait_for(lambda: log.vehicle_time_s(time.monotonic()) - log.vehicle_time_s(first) >= 3.0, 60.0,
                 "3 vehicle seconds of avoidance")  # fmt: skip
        outage = relay.cut("to_service")  # everything the vehicle sends
        time.sleep(3.0)
        relay.restore(outage)
        result = flight.result()
    cut, back = outage.start, outage.end

    in_flight = 0.1  # answers to the last fix delivered before the cut
    assert setpoints(log, first, cut), "setpoints before the cut"
    assert not setpoints(log, cut + in_flight, back), "no setpoint while the ownship state is missing"
    critical = statustexts(log, MAV_SEVERITY_CRITICAL, cut)
    # Said once when the state goes stale; then, engaged and unable to command, every second.
    texts = [message.text for _, message in critical]
    assert texts and "ownship state stale" in texts[0], texts
    assert all("NOT commanding" in text for text in texts[1:]), texts
    # Staleness is a wall-clock duty: never declared before the limit; when after it depends on the
    # machine's load (the in-process test with a fake clock pins it), so only "during the outage".
    assert OWNSHIP_STALE_S - in_flight <= critical[0][0] - cut < back - cut, critical[0][0] - cut

    assert setpoints(log, back), "setpoints resume when the feed returns"
    fresh = statustexts(log, MAV_SEVERITY_INFO, back)
    assert any("fresh, resuming" in m.text for _, m in fresh), fresh
    assert result["outcome"] == "safe", result


def test_adsb_lost_beyond_the_stale_limit_drops_the_track_and_reacquires_it(services, tmp_path):
    port, service, service_log = services["adsb"]
    log = MessageLog()
    scenario, encounter = long_head_on(tmp_path)
    with Relay(("127.0.0.1", 0), ("127.0.0.1", port), tap=log) as relay:
        flight = Flight(relay.address[1], scenario, encounter, speedup=8.0)
        flight.start()
        first = wait_for(lambda: setpoints(log), 30.0, "the first setpoint")[0][0]
        wait_for(lambda: log.vehicle_time_s(time.monotonic()) - log.vehicle_time_s(first) >= 3.0, 60.0,
                 "3 vehicle seconds of avoidance")  # fmt: skip
        outage = relay.cut("to_service", ["ADSB_VEHICLE"])
        cut_s = log.vehicle_time_s(outage.start)
        lost_for = TRACK_STALE_S + 3.0  # vehicle seconds
        wait_for(lambda: log.vehicle_time_s(time.monotonic()) - cut_s >= lost_for, 30.0, "vehicle time")
        relay.restore(outage)
        result = flight.result()
    service.terminate()
    assert service.wait(10) == 0

    def vehicle_times(kind: str, after: float = float("-inf"), before: float = float("inf")) -> list[float]:
        return [log.vehicle_time_s(wall) for wall, _ in log.find("to_vehicle", kind, after, before)]

    last_report = max(w for w, _ in log.find("to_service", "ADSB_VEHICLE", before=outage.start))
    last_report_s = log.vehicle_time_s(last_report)
    during = vehicle_times("COLLISION", outage.start, outage.end)
    # COLLISION is reported every vehicle second while the track lives: the track goes stale 5 s after
    # the report's time of validity (1 s before it arrived) and is dropped; no reports after that.
    assert during and max(during) <= last_report_s + TRACK_STALE_S + 0.2, (last_report_s, during)
    assert log.vehicle_time_s(outage.end) - last_report_s >= TRACK_STALE_S + 2.0
    again = vehicle_times("COLLISION", outage.end)
    first_report_back = log.find("to_service", "ADSB_VEHICLE", outage.end)[0][0]
    assert again and again[0] - log.vehicle_time_s(first_report_back) <= 0.2, (
        "re-acquired at its first report"
    )
    ids = {m.id for _, m in log.find("to_vehicle", "COLLISION")}
    assert len(ids) == 1, ids  # the same ICAO before and after

    stopped = [e for e in service_events(service_log) if e["event"] == "stopped"][-1]
    assert stopped["dropped"].get("stale", 0) >= 1, stopped
    assert not result["collision"], result
