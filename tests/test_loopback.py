"""daa-sim on its own: the vehicle model, the episode rules, and the real process over UDP with a
scripted pymavlink peer standing in for the service (reports decoded back, setpoints flown under
the turn-rate limit, acknowledgements, bad input, signals). Speedup independence and parity with
the in-process rollout are tested against the real service in test_e2e.py."""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
from concurrent.futures import Future, ThreadPoolExecutor

import numpy as np
import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil

from daa_service import mavlink_units as units
from daa_service.geodesy import east_north_offset
from sim.evaluate import sample_encounters
from sim.loopback.cli import main
from sim.loopback.runner import ARDUPILOT_SITL_HOME, LoopbackConfig, LoopbackRun
from sim.loopback.vehicle import Vehicle, VehicleLimits
from sim.loopback.world import LoopbackWorld, select_encounter
from sim.scenarios import ScenarioError, load_encounter_file, make_scenario

LAT0, LON0, ALT0 = ARDUPILOT_SITL_HOME
BOOT_S = 10.0  # the loopback's vehicle time at the start of the encounter
DAA_SIM = [sys.executable, "-m", "sim.loopback"]


# ---- vehicle and world, no sockets ------------------------------------------------------------


def test_vehicle_turns_no_faster_than_its_limit_and_the_short_way():
    vehicle = Vehicle(np.zeros(2), np.array([10.0, 0.0]), VehicleLimits())  # eastbound
    vehicle.command(math.radians(350.0))  # 100° to the left
    courses = []
    for _ in range(120):
        vehicle.step(0.1)
        courses.append(math.degrees(vehicle.course_rad))
    steps = np.abs(np.diff(np.unwrap(np.radians([90.0, *courses]))))
    assert np.degrees(steps).max() <= 1.0 + 1e-9  # 10°/s × 0.1 s
    assert courses[0] == pytest.approx(89.0)  # left, not 260° to the right
    assert courses[98] == pytest.approx(351.0) and courses[99] == pytest.approx(350.0)
    assert courses[-1] == pytest.approx(350.0)
    assert vehicle.speed_mps == pytest.approx(10.0)


def test_vehicle_nose_pointed_on_its_own_leaves_the_track_alone():
    """ArduCopter's CONDITION_YAW: the nose turns at its rate, the velocity stays; a course command
    brings the nose back onto the track."""
    vehicle = Vehicle(np.zeros(2), np.array([0.0, 10.0]), VehicleLimits())  # northbound
    vehicle.point_nose(math.radians(90.0), math.radians(30.0))
    for _ in range(20):
        vehicle.step(0.1)
    assert math.degrees(vehicle.yaw_rad) == pytest.approx(60.0)  # 30°/s for 2 s
    assert vehicle.course_rad == pytest.approx(0.0) and vehicle.velocity == pytest.approx([0.0, 10.0])
    for _ in range(20):
        vehicle.step(0.1)
    assert math.degrees(vehicle.yaw_rad) == pytest.approx(90.0) and vehicle.course_rad == pytest.approx(0.0)
    vehicle.command(math.radians(10.0))
    for _ in range(20):
        vehicle.step(0.1)
    assert math.degrees(vehicle.course_rad) == pytest.approx(10.0)
    assert vehicle.yaw_rad == pytest.approx(vehicle.course_rad)


def test_vehicle_cancel_returns_to_its_mission_course_and_speed():
    vehicle = Vehicle(np.zeros(2), np.array([0.0, 12.0]), VehicleLimits(turn_rate_rad_s=math.radians(20)))
    vehicle.command(math.radians(60.0), speed_mps=8.0)
    for _ in range(50):
        vehicle.step(0.1)
    assert math.degrees(vehicle.course_rad) == pytest.approx(60.0)
    assert vehicle.speed_mps == pytest.approx(8.0)  # 2 m/s² reaches it in 2 s
    vehicle.cancel_override()
    for _ in range(50):
        vehicle.step(0.1)
    assert math.degrees(vehicle.course_rad) % 360 == pytest.approx(0.0, abs=1e-9)
    assert vehicle.speed_mps == pytest.approx(12.0)


def test_seed_is_the_encounter_of_env_reset_and_of_daa_eval():
    import gymnasium as gym

    import sim  # noqa: F401  (registers the environments)

    scenario = make_scenario("head-on-crossing")
    mine = select_encounter(scenario, seed=11)
    env = gym.make("daa/HeadOnCrossing-v0").unwrapped
    env.reset(seed=11)
    np.testing.assert_array_equal(mine.ownship, env.sim.ownship)
    np.testing.assert_array_equal(mine.intruders, env.sim.intruders)
    np.testing.assert_array_equal(mine.intruders, sample_encounters(scenario, 1, 11).intruders)


def test_encounter_file_index_and_its_errors(tmp_path):
    path = tmp_path / "e.json"
    path.write_text(
        json.dumps({"encounters": [_spec(300, 500, 12, 0, 800, 500, -13, 0), _spec(0, 0, 1, 0, 9, 9, 0, 1)]})
    )
    scenario = load_encounter_file(path)
    assert select_encounter(scenario, 0, index=1).ownship.tolist() == [[0.0, 1.0, 0.0, 0.0]]
    with pytest.raises(ScenarioError, match="out of range: the file holds 2"):
        select_encounter(scenario, 0, index=2)
    with pytest.raises(ScenarioError, match="encounter file"):
        select_encounter(make_scenario("head-on"), 0, index=0)


def test_world_straight_head_on_collides_and_a_passed_intruder_is_safe():
    scenario = make_scenario("head-on")
    world = LoopbackWorld(scenario, select_encounter(scenario, 3), VehicleLimits(), 0.1)
    while world.advance() is None:
        pass
    assert world.outcome == "collision" and world.min_separation_m < scenario.collision_distance_m
    assert world.path_stretch == pytest.approx(0.0, abs=1e-12)

    passed = _file_scenario(_spec(300, 500, 12, 0, 250, 500, -13, 0))  # already behind
    world = LoopbackWorld(passed, passed.all_encounters(), VehicleLimits(), 0.1)
    assert world.advance() == "safe" and world.time_s == pytest.approx(0.1)


def test_world_time_limit_and_leaving_the_area():
    far = _spec(500, 500, 10, 0, 500, -30000, 0, 40)  # closing fast from far south, never near
    world = LoopbackWorld(
        _file_scenario(far, max_steps=3), _file_scenario(far).all_encounters(), VehicleLimits(), 0.1
    )
    while world.advance() is None:
        pass
    assert world.outcome == "time-limit" and world.time_s == pytest.approx(3.0)
    edge = _spec(995, 500, 10, 0, 500, -30000, 0, 40)
    world = LoopbackWorld(_file_scenario(edge), _file_scenario(edge).all_encounters(), VehicleLimits(), 0.1)
    while world.advance() is None:
        pass
    assert world.outcome == "left-area" and world.time_s == pytest.approx(0.6)


# ---- the real process against a scripted peer -------------------------------------------------


class ScriptedPeer:
    """A stand-in for the service: listens on udp:127.0.0.1:PORT, heartbeats as an onboard controller."""

    def __init__(self, port: int) -> None:
        self.conn = mavutil.mavlink_connection(
            f"udp:127.0.0.1:{port}", source_system=42, source_component=196
        )
        self._last_heartbeat = -math.inf

    def messages(self, run: subprocess.Popen | Future, timeout_s: float = 60.0):
        """Every message until the daa-sim process (or in-process run) ends, heartbeating meanwhile."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if time.monotonic() - self._last_heartbeat > 0.3:
                self.conn.mav.heartbeat_send(18, 8, 0, 0, 4)
                self._last_heartbeat = time.monotonic()
            msg = self.conn.recv_match(blocking=True, timeout=0.05)
            if msg is not None and msg.get_type() == "TIMESYNC" and msg.tc1 == 0:
                self.conn.mav.timesync_send(1, msg.ts1)  # as the service: all before it is handled
            elif msg is not None and msg.get_type() != "BAD_DATA":
                yield msg
            elif run.done() if isinstance(run, Future) else run.poll() is not None:
                return
        raise AssertionError("daa-sim did not finish in time")

    def velocity(self, course_deg: float, speed_mps: float) -> None:
        course = math.radians(course_deg)
        north, east = speed_mps * math.cos(course), speed_mps * math.sin(course)
        self.conn.mav.set_position_target_local_ned_send(
            0, 1, 1, 1, 2503, 0, 0, 0, north, east, 0, 0, 0, 0, course, 0
        )

    def command(self, kind: str, command: int, *params: float) -> None:
        p = [*params, 0, 0, 0, 0, 0, 0, 0][:7]
        if kind == "int":
            self.conn.mav.command_int_send(1, 1, 0, command, 0, 0, *p[:4], 0, 0, 0)
        else:
            self.conn.mav.command_long_send(1, 1, command, 0, *p)

    def close(self) -> None:
        self.conn.close()


def _spec(ox, oy, ovx, ovy, ix, iy, ivx, ivy) -> dict:
    return {
        "ownship": {"x": ox, "y": oy, "vx": ovx, "vy": ovy},
        "intruders": [{"x": ix, "y": iy, "vx": ivx, "vy": ivy}],
    }


def _file_scenario(*encounters: dict, **fields):
    from sim.scenarios import FileScenario

    return FileScenario.model_validate({"name": "file", "encounters": list(encounters), **fields})


def _daa_sim(spawn, port: int, *args: str) -> subprocess.Popen:
    return spawn([*DAA_SIM, "--mavlink", f"udpout:127.0.0.1:{port}", *args])


def _fly_in_thread(port: int, encounters_file, vehicle: str = "copter") -> Future:
    """daa-sim's loop (not the command) in a thread of this process: saves an interpreter start."""
    scenario = load_encounter_file(encounters_file)
    config = LoopbackConfig(mavlink=f"udpout:127.0.0.1:{port}", speedup=30.0, vehicle=vehicle)
    run = LoopbackRun(config, scenario, select_encounter(scenario, 0, 0))
    return ThreadPoolExecutor(1).submit(run.run)


def _finish(process: subprocess.Popen) -> tuple[int, dict, str]:
    out, err = process.communicate(timeout=30)
    return process.returncode, json.loads(out), err


def _world_time(msg) -> float:
    return units.ms_to_s(msg.time_boot_ms) - BOOT_S


def _east_north(msg) -> np.ndarray:
    east, north = east_north_offset(LAT0, LON0, units.deg_e7_to_deg(msg.lat), units.deg_e7_to_deg(msg.lon))
    return np.array([east, north])


@pytest.fixture
def peer(udp_port):
    port = udp_port()
    scripted = ScriptedPeer(port)
    scripted.port = port
    yield scripted
    scripted.close()


def test_reports_decode_back_to_the_encounter_and_an_unprotected_head_on_collides(spawn, peer):
    truth = select_encounter(make_scenario("head-on"), 3)
    own, intruder = truth.ownship[0], truth.intruders[0, 0]
    process = _daa_sim(spawn, peer.port, "--scenario", "head-on", "--seed", "3", "--speedup", "30")
    heartbeats, fixes, adsb, last_fix_t = [], [], [], None
    for msg in peer.messages(process):
        kind = msg.get_type()
        if kind == "HEARTBEAT":
            heartbeats.append(msg)
        elif kind == "GLOBAL_POSITION_INT":
            fixes.append(msg)
            last_fix_t = _world_time(msg)
        elif kind == "ADSB_VEHICLE":
            adsb.append((last_fix_t, msg))
    code, result, _ = _finish(process)

    assert code == 1 and result["collision"] and result["min_separation_m"] < 50.0
    assert result["service_heard"] and result["setpoints"]["velocity"] == 0
    hb = heartbeats[0]
    assert (hb.get_srcSystem(), hb.get_srcComponent(), hb.type, hb.autopilot) == (1, 1, 2, 3)
    assert hb.custom_mode == 4 and hb.base_mode & 128  # GUIDED, armed

    # Ownship fixes at 10 Hz of vehicle time, straight and level, 1 cm resolution.
    times = np.array([_world_time(m) for m in fixes])
    np.testing.assert_allclose(np.diff(times), 0.1, atol=1e-9)
    assert times[0] == pytest.approx(-0.1)  # the pre-roll fix
    for msg, t in zip(fixes, times, strict=True):
        np.testing.assert_allclose(_east_north(msg), [own[0] + own[1] * t, own[2]], atol=0.02)
        assert (msg.vx, msg.vy, msg.vz, msg.hdg) == (0, units.m_to_cm(own[1]), 0, 9000)
        assert msg.alt == units.m_to_mm(ALT0)

    # ADS-B: once a second from component 156, as ArduPilot's simulated receiver; the position was
    # received half a second before it is sent, which ArduPilot's integer tslc reports as 0 s.
    assert len(adsb) == pytest.approx(result["duration_s"], abs=1.0)
    for fix_t, msg in adsb:
        assert (msg.get_srcSystem(), msg.get_srcComponent()) == (1, 156)
        assert (msg.altitude_type, msg.tslc, msg.squawk, msg.flags) == (0, 0, 1200, 511)
        assert (
            msg.callsign == "INTR1" and msg.ICAO_address == 0xA00001 and msg.altitude == units.m_to_mm(ALT0)
        )
        assert msg.heading == 27000 and msg.hor_velocity == units.m_to_cm(-intruder[1])
        at = fix_t + 0.1 - 0.5  # sent just before this tick's fix, received 0.5 s earlier
        np.testing.assert_allclose(_east_north(msg), [intruder[0] + intruder[1] * at, intruder[2]], atol=0.02)


def test_velocity_setpoint_flown_at_ten_degrees_per_second(peer, tmp_path):
    path = tmp_path / "far.json"
    path.write_text(json.dumps({"area_m": [5000, 5000], "max_steps": 14,
                                "encounters": [_spec(2500, 2500, 10, 0, 2500, -30000, 0, 40)]}))  # fmt: skip
    run = _fly_in_thread(peer.port, path)
    headings = []
    for msg in peer.messages(run):
        if msg.get_type() == "GLOBAL_POSITION_INT":
            t = _world_time(msg)
            headings.append((t, msg.hdg / 100.0, math.hypot(msg.vx, msg.vy) / 100.0))
            if abs(t - 1.0) < 1e-6:
                peer.velocity(180.0, 10.0)  # a right turn of 90°
    result = run.result(timeout=30)
    assert result["outcome"] == "time-limit" and result["setpoints"]["velocity"] == 1

    t, heading, speed = (np.array(column) for column in zip(*headings, strict=True))
    assert np.all(np.diff(heading) <= 1.0 + 0.011) and np.all(np.diff(heading) >= -0.011)
    started = t[np.argmax(heading > 90.0)]
    assert 1.0 < started <= 1.3  # from the tick after the command
    arrived = t[np.argmax(heading >= 180.0 - 0.01)]
    assert arrived == pytest.approx(started + 8.9, abs=0.05)  # 90° at 10°/s
    assert np.all(heading[t > arrived] == pytest.approx(180.0)) and np.allclose(speed, 10.0, atol=0.02)


def test_plane_takes_change_heading_and_cancel_and_refuses_condition_yaw(peer, tmp_path):
    path = tmp_path / "far.json"
    path.write_text(json.dumps({"area_m": [5000, 5000], "max_steps": 22,
                                "encounters": [_spec(2500, 2500, 20, 0, 2500, -30000, 0, 40)]}))  # fmt: skip
    run = _fly_in_thread(peer.port, path, vehicle="plane")
    script = {
        1.0: ("int", 43002, 0, 45.0),  # course 45°: a left turn of 45°
        3.0: ("long", 43002, 5, 45.0),  # an unknown heading type: denied
        4.0: ("long", 400, 1),  # arming: not something this vehicle takes
        8.0: ("int", 43002, 2, 0.0),  # HEADING_TYPE_DEFAULT: back to the mission course
        14.0: ("long", 115, 30.0, 0.0, 1.0, 1.0),  # CONDITION_YAW: ArduPlane 4.5.7 answers UNSUPPORTED
    }
    acks, headings, heartbeat = [], {}, None
    for msg in peer.messages(run):
        kind = msg.get_type()
        if kind == "COMMAND_ACK":
            acks.append((msg.command, msg.result, msg.target_system, msg.target_component))
        elif kind == "HEARTBEAT" and heartbeat is None:
            heartbeat = msg
        elif kind == "GLOBAL_POSITION_INT":
            t = round(_world_time(msg), 1)
            headings[t] = msg.hdg / 100.0
            if t in script:
                peer.command(*script[t])
    result = run.result(timeout=30)
    assert result["outcome"] == "time-limit" and (heartbeat.type, heartbeat.custom_mode) == (1, 15)
    assert acks == [
        (43002, 0, 42, 196),
        (43002, 2, 42, 196),
        (400, 3, 42, 196),
        (43002, 0, 42, 196),
        (115, 3, 42, 196),
    ]
    assert headings[6.0] == pytest.approx(45.0)  # reached after 4.5 s at 10°/s
    assert headings[13.0] == pytest.approx(90.0)  # cancelled at 8 s: back to 90° by 12.5 s
    assert headings[18.0] == pytest.approx(90.0)
    assert result["setpoints"] | {"first_s": None, "last_s": None} == {
        "velocity": 0, "change_heading": 1, "condition_yaw": 0, "change_altitude": 0, "cancel": 1,
        "first_s": None, "last_s": None,
    }  # fmt: skip


def test_copter_condition_yaw_turns_the_nose_not_the_track(peer, tmp_path):
    path = tmp_path / "far.json"
    path.write_text(json.dumps({"area_m": [5000, 5000], "max_steps": 8,
                                "encounters": [_spec(2500, 2500, 10, 0, 2500, -30000, 0, 40)]}))  # fmt: skip
    run = _fly_in_thread(peer.port, path, vehicle="copter")
    acks, fixes = [], {}
    for msg in peer.messages(run):
        if msg.get_type() == "COMMAND_ACK":
            acks.append((msg.command, msg.result))
        elif msg.get_type() == "GLOBAL_POSITION_INT":
            t = round(_world_time(msg), 1)
            fixes[t] = (msg.hdg / 100.0, msg.vx, msg.vy)
            if t == 1.0:
                peer.command("long", 115, 180.0, 20.0, 0.0, 0.0)  # CONDITION_YAW 180° at 20°/s, absolute
    result = run.result(timeout=30)
    assert acks == [(115, 0)] and result["setpoints"]["condition_yaw"] == 1
    assert fixes[4.0][0] == pytest.approx(90.0 + 20.0 * 3.0, abs=0.02)  # 20°/s over the 30 ticks since 1.0 s
    assert fixes[7.0][0] == pytest.approx(180.0)
    assert {(vx, vy) for _, vx, vy in fixes.values()} == {(0, 1000)}  # still eastbound at 10 m/s
    assert result["max_course_change_deg"] == 0.0


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--scenario", "nowhere"], "invalid choice"),
        (["--origin", "95,0,10"], "latitude within"),
        (["--speedup", "0"], "not a positive number"),
        (["--encounters-file", "/nonexistent.json"], "no such file"),
        (["--mavlink", "udpout:no-port-here"], "cannot open --mavlink"),
        (["--system-id", "300"], "within 1-255"),
        (["--reference-policy", "/nonexistent"], "not a directory"),
    ],
)
def test_bad_input_is_one_message_and_exit_2(capsys, args, message):
    try:
        code = main(["--wait-for-service", "0", *args])
    except SystemExit as exit_:  # argparse reports bad flags itself
        code = exit_.code
    captured = capsys.readouterr()
    assert code == 2 and message in captured.err and captured.out == ""


def test_bad_input_as_a_process_has_no_traceback(spawn, tmp_path):
    path = tmp_path / "bad.json"
    path.write_text('{"encounters": [{"ownship": {"x": 1, "y": 2, "vx": 3}, "intruders": []}]}')
    process = spawn([*DAA_SIM, "--encounters-file", str(path), "--wait-for-service", "0"])
    out, err = process.communicate(timeout=30)
    assert process.returncode == 2 and out == "" and "Traceback" not in err
    assert err.startswith("daa-sim: encounter file") and len(err.strip().splitlines()) == 1


def test_sigterm_ends_the_run_with_a_result(spawn, udp_port):
    process = _daa_sim(spawn, udp_port(), "--wait-for-service", "0")
    for line in process.stderr:  # the pytest timeout bounds the wait
        if "encounter started" in line:
            break
    time.sleep(0.5)
    process.send_signal(signal.SIGTERM)
    code, result, _ = _finish(process)
    assert code == 130 and result["outcome"] == "interrupted" and 0.0 < result["duration_s"] < 15.0
