"""Vertical resolutions end to end over real UDP: ``daa-service`` (a real process) against ``daa-sim``'s
loopback vehicle, on the NMAC cylinder, with an intruder climbing through the ownship's height.

The encounter: head-on, closing at 25 m/s from 1000 m, the intruder 70 m below and climbing 2 m/s,
so it reaches the ownship's height at the closest approach (t = 40 s): an NMAC when nobody
manoeuvres. The service flies a policy whose only choice is "straight, climb 2.5 m/s" (every weight
zero, the bias decides), so any avoidance is the vertical setpoint: the copter gets it as the
velocity setpoint's down component, the plane as GUIDED_CHANGE_ALTITUDE.
"""

import json
import subprocess
import sys

import pytest

from daa_service.core.actions import ActionSet, VerticalActions
from daa_service.core.protection import NMAC
from sim.loopback.runner import LoopbackConfig, LoopbackRun
from sim.loopback.world import select_encounter
from sim.scenarios import load_encounter_file
from tests.support.flights import start_service, wait_until_started
from tests.support.policies import fixed_action_policy

pytestmark = pytest.mark.timeout(180)
VERTICAL = ActionSet(vertical=VerticalActions(speeds_mps=(-2.5, 0.0, 2.5)))
CLIMB = 2 * 3 + 2  # heading change 0 (index 2 of 5), vertical speed +2.5 (index 2 of 3)
CLIMBING_HEAD_ON = {
    "encounters": [
        {
            "ownship": {"x": 0.0, "y": 0.0, "vx": 12.0, "vy": 0.0, "z": 30.0},
            "intruders": [{"x": 1000.0, "y": 0.0, "vx": -13.0, "vy": 0.0, "z": -50.0, "vz": 2.0}],
        }
    ]
}


@pytest.fixture
def encounter_file(tmp_path):
    path = tmp_path / "climbing.json"
    path.write_text(json.dumps(CLIMBING_HEAD_ON))
    return path


def _fly(encounter_file, port: int, vehicle: str, wait_s: float) -> dict:
    scenario = load_encounter_file(encounter_file)
    config = LoopbackConfig(
        mavlink=f"udpout:127.0.0.1:{port}",
        vehicle=vehicle,
        speedup=10.0,
        wait_for_service_s=wait_s,
        protection=NMAC,
    )
    return LoopbackRun(config, scenario, select_encounter(scenario, 0, 0)).run()


def test_unmitigated_the_climbing_intruder_is_an_nmac(encounter_file, udp_port):
    result = _fly(encounter_file, udp_port(), "copter", 0.0)  # nobody listens
    assert result["outcome"] == "collision" and result["nmac"] and result["protection"] == "nmac"


@pytest.mark.parametrize("vehicle", ["copter", "plane"])
def test_the_service_climbs_clear_of_a_climbing_intruder(encounter_file, tmp_path, spawn, udp_port, vehicle):
    policy = fixed_action_policy(tmp_path / "climb", CLIMB, actions=VERTICAL, protection=NMAC)
    assert policy.actions.climb_mps(CLIMB) == 2.5 and policy.actions.heading_change_rad(CLIMB) == 0.0
    port, log = udp_port(), tmp_path / "service.log"
    start_service(spawn, port, tmp_path / "climb", log, "--protection", "nmac")
    wait_until_started(log)
    result = _fly(encounter_file, port, vehicle, 30.0)
    assert result["service_heard"]
    assert not result["nmac"] and result["outcome"] == "safe", result
    # It climbed, as commanded; the episode ends safe as soon as the intruder, 60 m below, is no
    # longer closing vertically (the ownship climbs faster than it).
    assert result["height_change_m"] > 0.5
    assert result["max_course_change_deg"] < 1.0  # and did not turn
    kind = "velocity" if vehicle == "copter" else "change_altitude"
    assert result["setpoints"][kind] > 0


def test_a_policy_for_a_smaller_volume_is_refused_with_one_line(tmp_path, udp_port):
    fixed_action_policy(tmp_path / "paper")  # trained for the paper's 50 m
    command = [sys.executable, "-m", "daa_service", "--mavlink", f"udp:127.0.0.1:{udp_port()}",
               "--policy", str(tmp_path / "paper"), "--protection", "f3442"]  # fmt: skip
    done = subprocess.run(command, capture_output=True, text=True, timeout=120, check=False)
    assert done.returncode == 2
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and "smaller than the volume asked" in lines[0] and "f3442" in lines[0]


def test_the_shipped_nmac_policy_avoids_the_climbing_intruder(tmp_path, spawn, udp_port):
    """``daa-service --protection nmac`` picks policies/general-nmac and flies its 3-D observation
    from live tracks (heights above home from GLOBAL_POSITION_INT, ADS-B altitudes and rates); the
    climbing head-on in the middle of a 20 km area, so that it may turn as well as climb."""
    middle = {"x": 10_000.0, "y": 10_000.0}
    encounter = CLIMBING_HEAD_ON["encounters"][0]
    shifted = {
        "area_m": [20_000.0, 20_000.0],
        "encounters": [
            {
                "ownship": {**encounter["ownship"], **middle},
                "intruders": [{**encounter["intruders"][0], "x": middle["x"] + 1000.0, "y": middle["y"]}],
            }
        ],
    }
    encounter_file = tmp_path / "climbing-middle.json"
    encounter_file.write_text(json.dumps(shifted))
    port, log = udp_port(), tmp_path / "service.log"
    command = [sys.executable, "-m", "daa_service", "--mavlink", f"udp:127.0.0.1:{port}",
               "--log-format", "json", "--protection", "nmac"]  # fmt: skip
    with log.open("w") as stderr:
        spawn(command, stdout=subprocess.DEVNULL, stderr=stderr)
    wait_until_started(log)
    assert "general-nmac" in log.read_text()
    result = _fly(encounter_file, port, "copter", 30.0)
    assert result["service_heard"]
    assert not result["nmac"] and result["outcome"] == "safe", result
