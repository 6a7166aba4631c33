"""ArduCopter and ArduPlane SITL with daa-service protecting the NMAC volume: scripted intruders.

For each vehicle and geometry the same encounter (same seed) is flown twice on the real
autopilot: without the service, where it must be a loss of separation (< 50 m: the encounter
tests something), and with it (``--protection nmac``, the harness's default, and its shipped
policy), where there must be neither a loss of 50 m nor an NMAC, every command must be accepted (but
HEADING_TYPE_DEFAULT, which ArduPlane 4.5.7 denies: the hand-back then changes mode) and the
vehicle must be handed back: AUTO again within 2 s of release (the issue's target) and the
mission item it was flying to reached.
"""

from __future__ import annotations

import pytest

from sim.sitl.encounter import LOSS_M
from tests.support.sitl import SCRIPTED, assert_nothing_left_running, result_of, sitl_runs, skip_without_sitl

pytestmark = [skip_without_sitl, pytest.mark.timeout(1500)]
RESUME_WITHIN_S = 2.0


@pytest.fixture(scope="module", autouse=True)
def runs():
    yield sitl_runs()
    assert_nothing_left_running()


@pytest.mark.parametrize(("vehicle", "geometry"), SCRIPTED)
def test_unequipped_the_encounter_is_a_loss_of_separation(vehicle, geometry):
    result = result_of((vehicle, geometry, False))
    assert result["loss"], f"min range {result['min_range_m']} m: the encounter would test nothing"
    assert result["min_range_m"] < LOSS_M


@pytest.mark.parametrize(("vehicle", "geometry"), SCRIPTED)
def test_the_service_keeps_separation_and_prevents_the_nmac(vehicle, geometry):
    result = result_of((vehicle, geometry, True))
    assert result["engaged_s"] is not None, result["service_events"]
    closest = f"min range {result['min_range_m']} m, {result['min_horizontal_m']} m horizontally"
    assert not result["loss"], closest
    assert not result["nmac"], closest


@pytest.mark.parametrize(("vehicle", "geometry"), SCRIPTED)
def test_every_command_is_accepted_and_the_mission_handed_back(vehicle, geometry):
    result = result_of((vehicle, geometry, True))
    refused = {ack: n for ack, n in result["acks"].items() if not ack.endswith(":ACCEPTED")}
    cancels = sum(
        1
        for _, name, params in result["service_commands"]
        if name == "GUIDED_CHANGE_HEADING" and params[0] == 2
    )
    if refused.get("GUIDED_CHANGE_HEADING:DENIED", 0) <= cancels:  # ArduPlane 4.5.7 denies the cancel
        refused.pop("GUIDED_CHANGE_HEADING:DENIED", None)
    assert not refused, f"the autopilot refused {refused}"
    handback = result["handback"]
    assert handback is not None, "never released"
    assert handback["mode_after"] == "AUTO", result["modes"]
    assert handback["resume_delay_s"] is not None and handback["resume_delay_s"] <= RESUME_WITHIN_S
    assert handback["reached_leg_item_s"] is not None, result["reached"]


def test_nothing_is_left_running():
    assert_nothing_left_running()
