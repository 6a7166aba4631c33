"""The service with a memory link and an injected clock: engage → setpoints → release, faults, modes."""

import json
import math
import subprocess
import sys

import numpy as np
import pytest
import torch
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from daa_service.actuation import VELOCITY_YAW_TYPE_MASK
from daa_service.core.observation import RelativePositionSpec, RelativeStateSpec
from daa_service.geodesy import east_north_offset, offset_to_lat_lon
from tests.support.harness import ALT, HEAD_ON, ICAO, LAT0, LON0, START_S, Harness, heading_deg
from tests.support.policies import RIGHT_TURN, fixed_action_policy
from tests.support.vehicle import PLANE_GUIDED, ScriptedVehicle

torch.set_num_threads(1)


@pytest.fixture
def right_turner(tmp_path):
    return fixed_action_policy(tmp_path / "right")


def test_engage_setpoints_release(right_turner, tmp_path):
    log = tmp_path / "decisions.jsonl"
    h = Harness(right_turner, HEAD_ON, decision_log=log)
    h.run(60.0)
    texts = [(m.severity, m.text) for m in h.sent("STATUSTEXT")]
    assert texts[0][0] == 4 and texts[0][1].startswith("DAA engaged")
    assert texts[-2][0] == 6 and texts[-2][1].startswith("DAA released (clear): resuming 090")
    # it was in GUIDED before: not left to brake when setpoints stop, but put in LOITER (mode 5)
    assert texts[-1] == (6, "DAA fallback mode loiter")
    assert h.vehicle_mode == (2, 5) and h.service.counters["handback.fallback"] == 1
    setpoints = h.sent("SET_POSITION_TARGET_LOCAL_NED")
    assert all(s.type_mask == VELOCITY_YAW_TYPE_MASK == 2503 for s in setpoints)
    assert all(
        s.target_system == 1 and s.target_component == 1 and s.coordinate_frame == 1 for s in setpoints
    )
    headings = [heading_deg(s) for s in setpoints]
    assert headings[0] == pytest.approx(100.0, abs=0.1)  # first decision at engagement: 90° + 10°
    assert max(headings) > 120.0  # kept turning right while the threat was HIGH
    assert headings[-1] == pytest.approx(90.0, abs=0.1)  # release: the course held before avoidance
    assert all(math.hypot(s.vx, s.vy) == pytest.approx(12.0, abs=0.05) for s in setpoints)
    assert all(
        s.yaw == pytest.approx(math.radians(h), abs=1e-3) for s, h in zip(setpoints, headings, strict=True)
    )
    assert h.min_range > 100.0
    assert not h.service.engagement.engaged
    # setpoints at >= 2 Hz of vehicle time while engaged
    logged = [json.loads(line) for line in log.read_text().splitlines()]
    records = [r for r in logged if r["event"] == "decision"]
    assert {r["event"] for r in logged} == {"decision", "command_ack", "handback"}
    assert {(r["command"], r["result"]) for r in logged if r["event"] == "command_ack"} == {
        (511, "ACCEPTED"),  # the streams asked for
        (176, "ACCEPTED"),  # the hand-back's mode change
    }
    engaged_span = records[-1]["vehicle_time_s"] - records[0]["vehicle_time_s"]
    assert len(setpoints) >= 2 * engaged_span
    decided = [r for r in records if "action" in r]
    assert decided and all(r["action"] == RIGHT_TURN and r["heading_change_deg"] == 10.0 for r in decided)
    assert all(len(r["q_values"]) == 5 and len(r["observation"]) == 2 for r in decided)
    assert [r["vehicle_time_s"] for r in records] == sorted({r["vehicle_time_s"] for r in records})
    assert all(float(r["vehicle_time_s"]).is_integer() for r in records)  # decisions on multiples of dt


@pytest.mark.parametrize("outputs", ["q_values", "logits"])
def test_decision_log_names_the_policy_outputs_as_the_policy_does(tmp_path, outputs):
    """A DQN's outputs are Q-values, an imitation's are logits: the log says which it recorded."""
    policy = fixed_action_policy(tmp_path / "p", outputs=outputs)
    log = tmp_path / "decisions.jsonl"
    Harness(policy, HEAD_ON, decision_log=log).run(30.0)
    records = [json.loads(line) for line in log.read_text().splitlines()]
    decided = [r for r in records if r["event"] == "decision" and "action" in r]
    other = {"q_values": "logits", "logits": "q_values"}[outputs]
    assert decided and all(len(r[outputs]) == 5 and other not in r for r in decided)
    assert all(r[outputs][RIGHT_TURN] == 1.0 for r in decided)  # the bias that decides


def test_decisions_do_not_depend_on_the_wall_clock(tmp_path):
    """Vehicle time drives decisions: at 10x and 0.5x real time the service sends the same commands."""
    policy = fixed_action_policy(tmp_path / "p", action=1)  # -5°
    outputs = []
    for wall_per_tick in (0.01, 0.2):
        h = Harness(policy, HEAD_ON, wall_per_tick=wall_per_tick, ownship_stale_s=5.0)
        h.run(40.0)
        outputs.append(
            [
                (m.get_type(), round(m.vx, 4), round(m.vy, 4))
                if m.get_type() != "COLLISION"
                else (m.get_type(), m.threat_level, round(m.time_to_minimum_delta, 3))
                for m in h.link.sent_messages
                if m.get_type() in ("SET_POSITION_TARGET_LOCAL_NED", "COLLISION")
            ]
        )
    assert len(outputs[0]) > 40
    assert outputs[0] == outputs[1]


def test_collision_reports_every_second_and_after_clearing(right_turner):
    h = Harness(right_turner, HEAD_ON)
    h.run(60.0)
    reports = h.sent("COLLISION")
    assert reports and all(r.id == ICAO and r.src == 0 and r.action == 3 for r in reports)
    first = reports[0]
    assert first.threat_level == 2
    assert first.time_to_minimum_delta == pytest.approx(
        500.0 / 25.0 - 1.0, abs=1.5
    )  # after the 1 s back-dating
    assert first.horizontal_minimum_delta < 20.0 and first.altitude_minimum_delta == pytest.approx(
        0.0, abs=0.1
    )
    assert reports[-1].threat_level == 0  # reports continue a few seconds after the threat clears
    cleared = sum(r.threat_level == 0 for r in reports)
    assert 4 <= cleared <= 6
    assert len(reports) == h.service.counters["collision_reports"]


def test_cooperative_traffic_from_another_system(right_turner):
    """GLOBAL_POSITION_INT of another system id is a track: it engages and is reported as MAVLINK."""
    h = Harness(right_turner, [])
    other = ScriptedVehicle(system_id=7)
    for _ in range(30):
        position = np.array([500.0, 0.0]) - np.array([13.0, 0.0]) * (h.time_s - START_S)
        h.send(other.position(5.0, *h.lat_lon(position), ALT, -13.0, 0.0))  # its own boot time
        h.step()
    assert h.service.engagement.engaged
    reports = h.sent("COLLISION")
    assert reports and {(r.src, r.id) for r in reports} == {
        (1, 7)
    }  # MAV_COLLISION_SRC_MAVLINK_GPS_GLOBAL_INT
    assert reports[0].threat_level == 2


def test_heartbeat_identity_at_1hz(right_turner):
    h = Harness(right_turner, [], system_id=42, component_id=196)
    h.run(5.0)
    beats = h.sent("HEARTBEAT")
    assert len(beats) == 5
    assert {(b.type, b.autopilot) for b in beats} == {(18, 8)}  # ONBOARD_CONTROLLER, AUTOPILOT_INVALID
    frame = h.link.sent_bytes[h.link.sent_messages.index(beats[0])]
    assert frame[0] == 0xFD  # MAVLink 2
    parser = mavlink2.MAVLink(None)
    (parsed,) = parser.parse_buffer(frame)
    assert (parsed.get_srcSystem(), parsed.get_srcComponent()) == (42, 196)


def test_no_threat_no_setpoints(right_turner):
    h = Harness(right_turner, [((0.0, 3000.0), (0.0, -5.0))])  # far and slow: never HIGH
    h.run(10.0)
    assert not h.sent("SET_POSITION_TARGET_LOCAL_NED") and not h.sent("STATUSTEXT")
    assert len(h.service.tracks) == 1


def test_ownship_stale_stops_setpoints_then_resumes(right_turner):
    h = Harness(right_turner, HEAD_ON)
    h.run(3.0)
    assert h.service.engagement.engaged
    h.new_messages()
    h.run(3.0, feed=False)  # the ownship feed cut
    during = h.new_messages()
    assert not [m for m in during if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED"]
    critical = [m.text for m in during if m.get_type() == "STATUSTEXT" and m.severity == 2]
    assert critical[0] == "DAA: ownship state stale, not commanding"
    # never silent: engaged and unable to command, it says so every second
    # (stale after 1 s of the 3 s cut: reminders at 1 s intervals of the remaining ~2 s)
    assert critical[1:] and set(critical[1:]) == {"DAA engaged, ownship stale: NOT commanding"}, critical
    assert h.service.stale
    h.run(1.0)
    after = h.new_messages()
    assert any(m.get_type() == "SET_POSITION_TARGET_LOCAL_NED" for m in after)
    assert any(m.get_type() == "STATUSTEXT" and "fresh" in m.text for m in after)
    assert not h.service.stale


def test_plane_mode_change_heading_ack_refusal_and_cancel(tmp_path):
    policy = fixed_action_policy(tmp_path / "p")
    h = Harness(policy, HEAD_ON, setpoint_mode="plane", release="cancel", answer=False)
    h.run(2.0)
    commands = h.sent("COMMAND_INT")
    assert commands and all(
        c.command == 43002 and c.target_system == 1 and c.target_component == 1 for c in commands
    )
    assert commands[0].param1 == 0 and commands[0].param2 == pytest.approx(100.0)  # course over ground
    assert commands[1].param2 == pytest.approx(110.0)
    h.send(h.vehicle.ack(43002, 4))  # MAV_RESULT_FAILED
    refusals = [m for m in h.sent("STATUSTEXT") if "refused" in m.text]
    assert len(refusals) == 1 and refusals[0].severity == 4
    assert h.service.counters["command_refused"] == 1
    h.send(h.vehicle.ack(43002, 0))
    assert h.service.counters["command_accepted"] == 1
    h.service.shutdown()
    cancel = h.sent("COMMAND_INT")[-1]
    assert cancel.command == 43002 and cancel.param1 == 2  # HEADING_TYPE_DEFAULT


def test_yaw_mode_and_guided_mode_change(tmp_path):
    policy = fixed_action_policy(tmp_path / "p")
    h = Harness(policy, HEAD_ON, setpoint_mode="yaw", set_guided_mode=True)
    h.send(h.vehicle.heartbeat((2, 5)))  # copter in LOITER
    h.run(1.0)
    longs = h.sent("COMMAND_LONG")
    modes = [c for c in longs if c.command == 176]
    assert modes[0].param2 == 4  # DO_SET_MODE GUIDED, only because enabled
    yaws = [c for c in longs if c.command == 115]
    assert yaws and yaws[0].param1 == pytest.approx(100.0) and yaws[0].param4 == 0  # absolute


def test_default_mode_from_vehicle_type(tmp_path):
    policy = fixed_action_policy(tmp_path / "p")
    h = Harness(policy, HEAD_ON)
    h.send(h.vehicle.heartbeat(PLANE_GUIDED))
    h.run(1.0)
    assert h.sent("COMMAND_INT") and not h.sent("SET_POSITION_TARGET_LOCAL_NED")


def test_garbage_and_extreme_input_never_kills_the_service(right_turner):
    h = Harness(right_turner, HEAD_ON)
    rng = np.random.default_rng(1)
    for _ in range(300):
        h.send(bytes(rng.integers(0, 256, size=int(rng.integers(1, 300)), dtype=np.uint8)))
    extreme = h.vehicle.receiver
    for value in (0, 2**31 - 1, -(2**31)):
        frame = extreme.adsb_vehicle_encode(
            1, value, value, 0, value, 65535, 65535, -32768, b"", 0, 255, 65535, 0
        )
        h.send(frame.pack(extreme))
    h.run(3.0)
    assert h.service.engagement.engaged  # still avoiding the real encounter
    dropped = h.service.stats()["dropped"]
    assert sum(dropped.values()) > 0 and h.service.counters["handler_error"] == 0


def test_vehicle_time_going_back_resets_the_picture(right_turner):
    h = Harness(right_turner, HEAD_ON)
    h.run(3.0)
    assert h.service.engagement.engaged and len(h.service.tracks) == 1
    h.time_s = 0.0  # the vehicle rebooted
    h.intruders = []
    h.run(1.0)
    assert not h.service.engagement.engaged and len(h.service.tracks) == 0


def test_observation_equals_the_simulators(tmp_path):
    """The service's observation, built from MAVLink tracks, equals the simulator's for the same geometry."""
    from sim.scenarios import make_scenario
    from sim.simulator import EncounterSimulator

    scenario = make_scenario("head-on-crossing")
    encounters = scenario.sample(np.random.default_rng(7), 1)
    sim = EncounterSimulator(scenario, 1)
    sim.load(encounters)
    for spec in (RelativePositionSpec(max_intruders=2), RelativeStateSpec(max_intruders=3)):
        policy = fixed_action_policy(tmp_path / spec.kind, spec=spec)
        expected = spec.build(sim.picture())[0]
        own = encounters.ownship[0]  # [x, vx, y, vy]
        intruders = [((i[0], i[2]), (i[1], i[3])) for i in encounters.intruders[0]]
        h = Harness(policy, [], own_velocity=(own[1], own[3]), decision_log=tmp_path / f"{spec.kind}.jsonl")
        h.own = np.array([own[0], own[2]])
        h.intruders = [(np.asarray(p), np.asarray(v)) for p, v in intruders]
        h.step()
        lines = (tmp_path / f"{spec.kind}.jsonl").read_text().splitlines()
        (record,) = [r for r in map(json.loads, lines) if r["event"] == "decision"]
        # MAVLink quantisation: positions to 1e-7 deg (~1 cm), velocities to 1 cm/s
        np.testing.assert_allclose(record["observation"], expected, atol=2e-4)


def test_geodesy_of_the_harness_is_consistent():
    east, north = east_north_offset(LAT0, LON0, *offset_to_lat_lon(LAT0, LON0, 500.0, -300.0))
    assert (float(east), float(north)) == (pytest.approx(500.0, abs=1e-3), pytest.approx(-300.0, abs=1e-3))


def test_runtime_imports_no_gymnasium_and_no_sim():
    code = (
        "import sys, importlib, pkgutil, daa_service\n"
        "for m in pkgutil.walk_packages(daa_service.__path__, 'daa_service.'):\n"
        "    if not m.name.endswith('__main__'):\n"
        "        importlib.import_module(m.name)\n"
        "bad = [n for n in sys.modules if n.split('.')[0] in ('gymnasium', 'sim')]\n"
        "print(len(sys.modules)); assert not bad, bad\n"
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    assert int(result.stdout) > 100  # the whole runtime was imported


def test_a_timesync_request_is_answered_after_everything_sent_before_it(right_turner):
    """daa-sim's lockstep rests on this: the answer to a TIMESYNC request sent after a report comes
    after every setpoint answering that report. Requests from other systems and answers are ignored."""
    h = Harness(right_turner, HEAD_ON)
    h.run(2.0)  # engaged, setpoints flowing
    vehicle = h.vehicle
    h.new_messages()
    h.send(vehicle.position(h.time_s, *h.lat_lon(h.own), ALT, *h.own_velocity))  # a decision instant
    h.send(vehicle.autopilot.timesync_encode(0, 123_456_789).pack(vehicle.autopilot))
    kinds = [m.get_type() for m in h.new_messages()]
    assert "SET_POSITION_TARGET_LOCAL_NED" in kinds and kinds[-1] == "TIMESYNC", kinds
    answer = h.sent("TIMESYNC")[-1]
    assert answer.ts1 == 123_456_789 and answer.tc1 > 0
    stranger = mavlink2.MAVLink(None, srcSystem=77, srcComponent=1)
    h.send(stranger.timesync_encode(0, 1).pack(stranger))  # not our autopilot
    h.send(vehicle.autopilot.timesync_encode(5, 2).pack(vehicle.autopilot))  # an answer, not a request
    assert len(h.sent("TIMESYNC")) == 1


def test_the_log_lines_of_a_fix_are_written_after_its_setpoint(right_turner):
    # A rendered log line costs tens of microseconds: "engaged" is written once the fix's setpoint is
    # sent; a line raised outside a fix (the ownship going stale) is written at once.
    h = Harness(right_turner, HEAD_ON)
    written = []

    class Recorder:
        def __getattr__(self, level):
            setpoints = h.sent("SET_POSITION_TARGET_LOCAL_NED")
            return lambda event, **fields: written.append((event, len(setpoints)))

    h.service.log = Recorder()
    while not h.service.engagement.engaged:
        h.step()
    assert ("engaged", 0) not in written and ("engaged", 1) in written
    assert isinstance(h.service.log, Recorder)
    h.run(3.0, feed=False)
    assert h.service.stale and written[-1][0] == "ownship_stale"


def test_the_setpoint_goes_before_the_notices_its_fix_raised(right_turner):
    # At engagement the setpoint is the urgent message: "DAA engaged" follows it (and precedes the next
    # setpoint); a notice raised outside a fix (the ownship going stale) goes at once.
    h = Harness(right_turner, HEAD_ON)
    while not h.service.engagement.engaged:
        h.step()
    h.run(1.0)
    kinds = [(m.get_type(), getattr(m, "text", "")) for m in h.link.sent_messages]
    setpoints = [i for i, (kind, _) in enumerate(kinds) if kind == "SET_POSITION_TARGET_LOCAL_NED"]
    engaged = next(i for i, (_, text) in enumerate(kinds) if text.startswith("DAA engaged"))
    assert setpoints[0] < engaged < setpoints[1]
    h.run(3.0, feed=False)
    assert h.service.stale and "DAA: ownship state stale, not commanding" in [
        m.text for m in h.sent("STATUSTEXT")
    ]
