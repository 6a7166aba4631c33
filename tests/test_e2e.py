"""End to end: daa-service and daa-sim over real UDP on 127.0.0.1, ephemeral ports, hard timeouts.

The service runs as a real process (``python -m daa_service``) with a shipped policy. The sweeps
fly daa-sim's loop in this process (saving an interpreter start per encounter); the restart and
MAVProxy tests run the ``daa-sim`` command as a process too.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

from daa_service.policy import load_policy
from sim.loopback.parity import PARITY_TOLERANCE_M, in_process_outcome
from sim.loopback.relay import Relay
from sim.loopback.runner import LoopbackConfig, LoopbackRun
from sim.loopback.world import select_encounter
from sim.scenarios import make_scenario
from tests.support.flights import LONG_HEAD_ON, hand_over, start_service, wait_until_started
from tests.support.policies import shipped_policy

ROOT = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.timeout(150)
torch.set_num_threads(1)  # the in-process reference rollouts

SEEDS = {"copter": (0, 1), "plane": (2, 3)}
MODE = {"copter": "velocity", "plane": "change_heading"}
SPEEDUP = 20.0
PATIENT_LOCKSTEP_S = 30.0
"""The speedup test's bound on the wait for the service's answer to a tick: far beyond any load, so
that the run is paced by the service's answers alone (the pytest timeout still bounds the test)."""


def _service(spawn, port: int, policy_dir, *settings: str) -> subprocess.Popen:
    mavlink = f"udp:127.0.0.1:{port}"
    args = [sys.executable, "-m", "daa_service", "--mavlink", mavlink, "--policy", str(policy_dir), *settings]
    return spawn(args, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)


def _fly(port: int, scenario: str, seed: int, vehicle: str, **config) -> dict:
    # Exact ADS-B reports (no age): these tests compare the MAVLink loop with the in-process
    # rollout, which sees the traffic exactly; the receiver's 0.5 s age is tested in test_loopback.
    config = {"speedup": SPEEDUP, "wait_for_service_s": 30.0, "adsb_age_s": 0.0} | config
    loopback = LoopbackConfig(mavlink=f"udpout:127.0.0.1:{port}", vehicle=vehicle, **config)
    encounter_scenario = make_scenario(scenario)
    run = LoopbackRun(loopback, encounter_scenario, select_encounter(encounter_scenario, seed))
    return run.run()


@pytest.fixture(scope="module")
def service_port(module_spawn, udp_port):
    """A function: the port of a service for a scenario's shipped policy and settings (started once)."""
    ports: dict[tuple[str, ...], int] = {}

    def port_for(scenario: str, *settings: str) -> int:
        key = (scenario, *settings)
        if key not in ports:
            policy_dir = shipped_policy(scenario)
            ports[key] = udp_port()
            _service(module_spawn, ports[key], policy_dir, *settings)
        return ports[key]

    return port_for


@pytest.mark.parametrize("vehicle", ["copter", "plane"])
@pytest.mark.parametrize("scenario", ["head-on", "head-on-crossing"])
def test_paper_scenarios_avoid_match_in_process_and_collide_without_service(
    service_port, udp_port, scenario, vehicle
):
    port = service_port(scenario)
    policy = load_policy(shipped_policy(scenario))
    for seed in SEEDS[vehicle]:
        result = _fly(port, scenario, seed, vehicle)
        assert result["service_heard"] and result["setpoints"][MODE[vehicle]] > 0, result
        # No collision. Some crossing encounters end by leaving the area rather than "safe": once no
        # threat is HIGH the service holds its heading and the crossing intruder, behind, never opens.
        assert not result["collision"] and result["outcome"] in ("safe", "left-area"), result
        assert result["alerts"]["collision_reports"] > 0 and result["alerts"]["max_threat_level"] == 2

        reference = in_process_outcome(policy, make_scenario(scenario), seed)
        assert reference["collision"] is False
        # Never worse than the policy in process by more than the parity bound. The service adds what
        # the rollout has not (it holds the avoidance heading until the way back is clear; the
        # envelope monitor), which may keep it farther away: on a head-on-crossing copter run, 77.9 m
        # over MAVLink against 61.8 m in process.
        assert result["min_separation_m"] >= reference["min_separation_m"] - PARITY_TOLERANCE_M, result

        unprotected = _fly(udp_port(), scenario, seed, vehicle, speedup=50.0, wait_for_service_s=0.0)
        assert not unprotected["service_heard"] and unprotected["collision"], unprotected


def test_outcome_is_the_same_at_speedup_2_and_20(service_port):
    """Lockstep waits for the service's answer to every tick (an event, not a wall-clock grace), so
    the flight in vehicle time is the same whatever the pace and the machine's load: identical."""
    port = service_port("head-on")
    slow = _fly(port, "head-on", 5, "copter", speedup=2.0, lockstep_timeout_s=PATIENT_LOCKSTEP_S)
    fast = _fly(port, "head-on", 5, "copter", speedup=20.0, lockstep_timeout_s=PATIENT_LOCKSTEP_S)
    assert slow["outcome"] == fast["outcome"] == "safe"
    assert slow["lockstep_timeouts"] == fast["lockstep_timeouts"] == 0
    # --speedup is an upper bound on the pace (a tick never starts before its wall time): a lower
    # bound on wall time that no load can break. How fast it really runs is bench material.
    for run, speedup in ((slow, 2.0), (fast, 20.0)):
        assert run["wall_s"] >= (run["duration_s"] - 0.2) / speedup, run
    for figure in ("min_separation_m", "path_stretch", "duration_s", "setpoints", "max_course_change_deg"):
        assert fast[figure] == slow[figure], figure


def test_through_mavproxy_the_encounter_still_ends_safe(service_port, udp_port, spawn, tmp_path):
    """MAVProxy routes both ways; the service commands a plane (COMMAND_INT GUIDED_CHANGE_HEADING and
    its ACK). Not CONDITION_YAW: on a copter that turns the nose only, as ArduCopter does."""
    service = service_port("head-on")
    front = udp_port()
    spawn(
        [str(Path(sys.executable).parent / "mavproxy.py"), "--master", f"udpin:127.0.0.1:{front}",
         "--out", f"udpout:127.0.0.1:{service}", "--daemon", "--non-interactive"],
        cwd=tmp_path, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )  # fmt: skip
    sim = spawn(
        [sys.executable, "-m", "sim.loopback", "--mavlink", f"udpout:127.0.0.1:{front}", "--seed", "6",
         "--vehicle", "plane", "--speedup", "10", "--wait-for-service", "30", "--json",
         "--reference-policy", str(shipped_policy("head-on"))]
    )  # fmt: skip
    out, err = sim.communicate(timeout=90)
    result = json.loads(out)
    assert sim.returncode == 0 and result["outcome"] == "safe" and result["service_heard"], err
    assert result["setpoints"]["change_heading"] > 0 and result["setpoints"]["velocity"] == 0
    assert result["ignored_messages"] > 0  # MAVProxy's own requests to the vehicle
    # No parity bound here: a router adds its own scheduling to the lockstep; parity is tested without it.
    assert result["in_process"]["collision"] is False


def test_service_restarted_mid_encounter_re_engages_and_the_encounter_ends_safe(spawn, udp_port, tmp_path):
    """The service engages 30 s before the closest approach (1.7 s in), is stopped, and a new one takes
    over; the vehicle flies back towards the intruder meanwhile (the stopped service released it).

    The new service is started beforehand on a port of its own and hears nothing until the relay
    between daa-sim and the services turns to it, once the first has exited: the test proves the
    hand-over, not how fast a process starts on a loaded machine."""
    policy_dir = shipped_policy("head-on")
    encounters = tmp_path / "long.json"
    encounters.write_text(json.dumps(LONG_HEAD_ON))
    first_port, second_port = udp_port(), udp_port()
    logs = tmp_path / "first.log", tmp_path / "second.log"
    first = start_service(spawn, first_port, policy_dir, logs[0])
    start_service(spawn, second_port, policy_dir, logs[1])
    wait_until_started(*logs)
    with Relay(("127.0.0.1", 0), ("127.0.0.1", first_port)) as relay:
        sim = spawn(
            [sys.executable, "-m", "sim.loopback", "--mavlink", f"udpout:127.0.0.1:{relay.address[1]}",
             "--encounters-file", str(encounters), "--speedup", "2", "--wait-for-service", "30"]
        )  # fmt: skip
        for line in sim.stderr:  # progress lines; the pytest timeout bounds the wait
            if "DAA engaged" in line:
                break
        time.sleep(0.5)  # 1 s of the encounter at speedup 2
        first.send_signal(signal.SIGTERM)
        assert first.wait(10) == 0
        hand_over(relay, second_port)
        out, err = sim.communicate(timeout=90)
    result = json.loads(out)
    texts = [(s["t_s"], s["text"].split(":")[0].split(" (")[0]) for s in result["alerts"]["statustext"]]
    engaged = [t for t, text in texts if text == "DAA engaged"]
    released = [t for t, text in texts if text == "DAA released"]
    assert sim.returncode == 0 and result["outcome"] == "safe", (result, err)
    # the first service releases as it stops; the second may release too, once clear, never before
    # it has engaged
    assert len(engaged) == 2 and engaged[0] < released[0] < engaged[1], texts
    assert all(t > engaged[1] for t in released[1:]), texts
