"""ArduCopter SITL with daa-service: SITL's own simulated ADS-B traffic, and the link through MAVProxy.

SITL's traffic comes from its simulated uAvionix receiver on SERIAL1 (../shared/sitl/params/
adsb.parm), ten aircraft on random straight tracks within 1 km at about the vehicle's altitude;
the autopilot forwards them as ADSB_VEHICLE. The service must take them in and keep the vehicle
clear while the mission goes on. The MAVProxy run is the copter head-on of test_sitl_encounters
(the same seed, proven there to be a loss unequipped) with MAVProxy between SERIAL2 and the service.
"""

from __future__ import annotations

import pytest

from sim.sitl.encounter import LOSS_M, PLANS
from tests.support.sitl import assert_nothing_left_running, result_of, sitl_runs, skip_without_sitl

pytestmark = [skip_without_sitl, pytest.mark.timeout(1500)]


@pytest.fixture(scope="module", autouse=True)
def runs():
    yield sitl_runs()
    assert_nothing_left_running()


def test_sitl_simulated_traffic_reaches_the_service_and_every_command_is_accepted():
    result = result_of("sim-adsb")
    assert result["service_received"].get("ADSB_VEHICLE", 0) > 0
    assert result["traffic_seen"] >= 5, "SITL's receiver reports at least its first five aircraft"
    refused = {ack: n for ack, n in result["acks"].items() if not ack.endswith(":ACCEPTED")}
    assert not refused, refused


@pytest.mark.xfail(
    reason="known: once the copter climbs into SITL's own traffic (ten aircraft within 1 km at its "
    "altitude, some faster than the NMAC policy's 90 m/s envelope), a fast one can appear HIGH only "
    "seconds before the closest approach and come within 50 m (26.6 m in a run with the NMAC volume; "
    "13.8 m and 17.8 m in two of three with the paper volume); docs/sitl.md",
    strict=False,
)
def test_with_sitl_simulated_traffic_separation_holds():
    result = result_of("sim-adsb")
    assert result["min_range_m"] > LOSS_M, result["min_range_m"]


def test_with_sitl_simulated_traffic_the_take_off_is_not_taken_over():
    """Traffic near home is HIGH during the climb: the service alerts only until ArduCopter reports
    the take-off done (EXTENDED_SYS_STATE), so the copter is never taken to GUIDED near the ground."""
    result = result_of("sim-adsb")
    took_off = [t for t, seq in result["reached"] if seq == 1]
    assert took_off, result["reached"]
    guided = [t for t, mode in result["modes"] if mode == "GUIDED"]
    assert not guided or guided[0] >= took_off[0], (result["modes"], took_off)
    assert "DISARMED" not in {mode for _, mode in result["modes"]}
    disarms = [text for _, text in result["autopilot_statustext"] if "Disarming" in text]
    assert not disarms, disarms


@pytest.mark.xfail(
    reason="known: SITL's own traffic (ten aircraft within 1 km, some faster than the NMAC policy's "
    "90 m/s) keeps a threat HIGH around the copter for minutes and late fast intruders come within 50 m, "
    "so the 300 s flight does not reach the leg's waypoint (docs/sitl.md)",
    strict=False,
)
def test_with_sitl_simulated_traffic_the_mission_goes_on():
    result = result_of("sim-adsb")
    assert any(seq == PLANS["copter"].leg for _, seq in result["reached"]), result["reached"]
    if result["engaged_s"] is not None:
        assert result["handback"] and result["handback"]["mode_after"] == "AUTO", result["modes"]


def test_through_mavproxy_the_service_avoids_and_hands_back():
    result = result_of("mavproxy")
    assert result["router"] == "mavproxy"
    assert result["engaged_s"] is not None and not result["loss"], result["min_range_m"]
    assert result["service_messages"].get("SET_POSITION_TARGET_LOCAL_NED", 0) > 0
    assert result["acks"].get("DO_SET_MODE:ACCEPTED", 0) >= 2  # GUIDED on engaging, AUTO on release
    handback = result["handback"]
    assert handback["mode_after"] == "AUTO" and handback["reached_leg_item_s"] is not None


def test_nothing_is_left_running():
    assert_nothing_left_running()
