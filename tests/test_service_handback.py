"""The service takes control and gives it back, per vehicle, with the autopilot answering (memory link)."""

import json
import math

import numpy as np
import pytest

from tests.support.harness import HEAD_ON, Harness, heading_deg
from tests.support.policies import fixed_action_policy

COPTER_AUTO = (2, 3)
PLANE_AUTO = (1, 10)


@pytest.fixture
def policy(tmp_path):
    return fixed_action_policy(tmp_path / "right")


def mission_current(h, seq):
    message = h.vehicle.autopilot.mission_current_encode(seq)
    h.send(message.pack(h.vehicle.autopilot))


def copter_in_auto(policy, seq):
    """A copter flying its mission to item ``seq`` in AUTO, meeting a head-on; the service may take GUIDED."""
    h = Harness(policy, HEAD_ON, set_guided_mode=True)
    h.vehicle_mode = COPTER_AUTO
    h.send(h.vehicle.heartbeat(COPTER_AUTO))
    mission_current(h, seq)
    return h


def test_copter_in_auto_is_switched_to_guided_and_back_to_its_mission(policy):
    h = copter_in_auto(policy, 7)
    h.run(60.0)
    modes = [int(m.param2) for m in h.sent("COMMAND_LONG") if m.command == 176]
    assert modes == [4, 3]  # GUIDED on engaging, AUTO on release
    (resume,) = h.sent("MISSION_SET_CURRENT")
    assert resume.seq == 7 and resume.target_system == 1
    order = [
        m.get_type() for m in h.link.sent_messages if m.get_type() in ("MISSION_SET_CURRENT", "COMMAND_LONG")
    ]
    assert order.index("MISSION_SET_CURRENT") < len(order) - 1  # before the AUTO mode change
    assert h.vehicle_mode == COPTER_AUTO and h.service.counters["handback.mode_restored"] == 1
    assert any(m.text == "DAA mode restored auto" for m in h.sent("STATUSTEXT"))


def mission_waypoint(h, seq, east_north):
    lat, lon = h.lat_lon(np.asarray(east_north, float))
    item = h.vehicle.autopilot.mission_item_int_encode(
        1, 196, seq, 6, 16, 0, 1, 0.0, 0.0, 0.0, 0.0, round(lat * 1e7), round(lon * 1e7), 50.0, 0
    )
    h.send(item.pack(h.vehicle.autopilot))


def test_the_mission_waypoint_is_asked_for_and_the_release_resumes_the_course_to_it(policy):
    """A copter in AUTO flies east to waypoint 7, 1500 m east and 400 m south of it; it avoids a
    head-on to the north. The release resumes the course to the waypoint (as AUTO flies it from
    where the vehicle is), not the course held before."""
    h = copter_in_auto(policy, 7)
    (request,) = h.sent("MISSION_REQUEST_INT")
    assert (request.seq, request.target_system, request.mission_type) == (7, 1, 0)
    mission_waypoint(h, 7, (1500.0, -400.0))
    mission_current(h, 7)
    assert len(h.sent("MISSION_REQUEST_INT")) == 1  # known: not asked again
    h.run(60.0)
    (released,) = [m.text for m in h.sent("STATUSTEXT") if m.text.startswith("DAA released")]
    course = float(released.rsplit(" ", 1)[1])
    east, north = 1500.0 - h.own[0], -400.0 - h.own[1]
    assert course != 90 and abs(course - math.degrees(math.atan2(east, north)) % 360) < 5.0
    assert h.sent("MISSION_SET_CURRENT")[0].seq == 7 and h.vehicle_mode == COPTER_AUTO


def test_an_unanswered_mission_item_request_is_retried_then_given_up(policy):
    """Without the waypoint, the release resumes the course held before (east)."""
    h = copter_in_auto(policy, 7)
    h.run(60.0)
    assert [m.seq for m in h.sent("MISSION_REQUEST_INT")] == [7, 7, 7]  # three attempts, 1.5 s apart
    assert any(m.text == "DAA released (clear): resuming 090" for m in h.sent("STATUSTEXT"))


def test_copter_setpoints_stream_until_the_mode_change_is_accepted(policy):
    """No ACK yet: velocity setpoints go on at the resume course (ArduCopter brakes ~3 s after the last)."""
    h = Harness(policy, HEAD_ON, answer=False)
    h.run(60.0)
    released_at = next(i for i, m in enumerate(h.link.sent_messages) if m.get_type() == "STATUSTEXT"
                       and m.text.startswith("DAA released"))  # fmt: skip
    after = h.link.sent_messages[released_at:]
    resumes = [m for m in after if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED"]
    assert len(resumes) >= 5 and {round(heading_deg(m)) for m in resumes} == {90}
    h.send(h.vehicle.ack(176, 0))  # LOITER accepted: setpoints stop
    before = len(h.sent("SET_POSITION_TARGET_LOCAL_NED"))
    h.run(3.0)
    assert len(h.sent("SET_POSITION_TARGET_LOCAL_NED")) == before


def test_plane_cancel_denied_then_back_to_auto(policy):
    """ArduPlane 4.5.7 denies HEADING_TYPE_DEFAULT: the mode held before (AUTO) is restored."""
    h = Harness(policy, HEAD_ON, setpoint_mode="plane", set_guided_mode=True, answer=False)
    h.vehicle_mode = PLANE_AUTO
    h.send(h.vehicle.heartbeat(PLANE_AUTO))
    h.run(1.0)
    assert [int(m.param2) for m in h.sent("COMMAND_LONG") if m.command == 176] == [15]  # GUIDED
    h.vehicle_mode = (1, 15)
    for _ in range(900):
        h.step()
        cancels = [m for m in h.sent("COMMAND_INT") if m.param1 == 2]
        if cancels:
            break
    assert cancels, "no HEADING_TYPE_DEFAULT"
    h.send(h.vehicle.ack(43002, 2))  # DENIED
    modes = [int(m.param2) for m in h.sent("COMMAND_LONG") if m.command == 176]
    assert modes == [15, 10]
    h.send(h.vehicle.ack(176, 0))
    assert h.service.counters["handback.mode_restored"] == 1
    assert h.service.counters["ack.43002.DENIED"] == 1


def test_plane_cancel_accepted_in_guided_needs_no_mode_change(policy):
    h = Harness(policy, HEAD_ON, setpoint_mode="plane", answer=False)
    for _ in range(900):
        h.step()
        if [m for m in h.sent("COMMAND_INT") if m.param1 == 2]:
            break
    h.send(h.vehicle.ack(43002, 0))
    assert h.service.counters["handback.cancelled"] == 1
    assert not [m for m in h.sent("COMMAND_LONG") if m.command == 176]


def test_speed_command_is_the_intended_speed_not_the_current_one(policy):
    """A vehicle that slows down in the turn is not told to keep the slower speed."""
    h = Harness(policy, HEAD_ON)
    h.run(2.0)
    h.own_velocity = h.own_velocity * 0.7  # it slowed in the turn
    h.run(3.0)
    speeds = {round(math.hypot(m.vx, m.vy), 2) for m in h.sent("SET_POSITION_TARGET_LOCAL_NED")}
    assert speeds == {12.0}


def test_the_plane_lateral_acceleration_comes_from_the_autopilot_roll_limit(policy):
    h = Harness(policy, HEAD_ON, setpoint_mode="plane", answer=False)
    requested = {m.param_id for m in h.sent("PARAM_REQUEST_READ")}
    assert requested == {"ROLL_LIMIT_DEG", "LIM_ROLL_CD"}
    value = h.vehicle.autopilot.param_value_encode(b"ROLL_LIMIT_DEG", 30.0, 9, 1, 0)
    h.send(value.pack(h.vehicle.autopilot))
    h.run(2.0)
    accel = {round(m.param3, 3) for m in h.sent("COMMAND_INT") if m.param1 == 0}
    assert accel == {round(9.80665 * math.tan(math.radians(30.0)), 3)}


def test_the_lateral_acceleration_setting_wins(policy):
    h = Harness(policy, HEAD_ON, setpoint_mode="plane", plane_turn_accel_mps2=4.0, answer=False)
    h.run(2.0)
    assert {m.param3 for m in h.sent("COMMAND_INT")} == {4.0}


def test_the_autopilot_statustext_is_kept_in_the_decision_log(policy, tmp_path):
    import json

    log = tmp_path / "d.jsonl"
    h = Harness(policy, HEAD_ON, decision_log=log)
    text = h.vehicle.autopilot.statustext_encode(4, b"EKF variance")
    h.send(text.pack(h.vehicle.autopilot))
    h.run(1.0)
    h.service.shutdown()
    records = [json.loads(line) for line in log.read_text().splitlines()]
    assert {"event": "autopilot_statustext", "severity": 4, "text": "EKF variance"}.items() <= next(
        r for r in records if r["event"] == "autopilot_statustext"
    ).items()


def test_streams_are_requested_from_the_autopilot(policy):
    h = Harness(policy, [], answer=False)
    requests = [m for m in h.sent("COMMAND_LONG") if m.command == 511]
    ids = {int(m.param1): m.param2 for m in requests}
    assert ids[33] == 100_000 and 246 in ids and 42 in ids  # GLOBAL_POSITION_INT 10 Hz, ADS-B, mission
    h.run(10.0)
    again = [m for m in h.sent("COMMAND_LONG") if m.command == 511]
    assert len(again) == 3 * len(requests)  # unanswered: asked three times, then no more
    assert np.all([m.target_system == 1 for m in again])


def test_an_engaged_service_whose_vehicle_is_not_in_guided_says_so_every_second(policy):
    """Without --set-guided-mode, a copter left in LOITER ignores the setpoints: never silently."""
    h = Harness(policy, HEAD_ON, answer=False)
    h.vehicle_mode = (2, 5)  # LOITER
    h.send(h.vehicle.heartbeat((2, 5)))
    h.run(6.0)
    warnings = [m.text for m in h.sent("STATUSTEXT") if "not in GUIDED" in m.text]
    assert 3 <= len(warnings) <= 5, warnings  # from 2 s after engaging, once a second
    assert h.service.counters["not_guided"] == len(warnings)


def test_in_guided_no_such_warning(policy):
    h = Harness(policy, HEAD_ON)
    h.run(6.0)
    assert not [m for m in h.sent("STATUSTEXT") if "not in GUIDED" in m.text]


def test_a_pilot_switching_modes_mid_avoidance_is_not_fought(policy, tmp_path):
    """The vehicle is taken from AUTO to GUIDED; the pilot then selects LOITER. The service sees it in
    the HEARTBEAT, stops commanding, says so, never switches back to GUIDED, and on release neither
    restores AUTO nor resumes the mission: the mode is the pilot's."""
    log = tmp_path / "decisions.jsonl"
    h = Harness(policy, HEAD_ON, set_guided_mode=True, decision_log=log)
    h.vehicle_mode = COPTER_AUTO
    h.send(h.vehicle.heartbeat(COPTER_AUTO))
    mission_current(h, 7)
    for _ in range(300):
        h.step()
        if h.vehicle_mode == (2, 4) and len(h.sent("SET_POSITION_TARGET_LOCAL_NED")) >= 6:
            break
    assert h.vehicle_mode == (2, 4) and h.service.engagement.engaged  # GUIDED, avoiding
    h.vehicle_mode = (2, 5)  # the pilot: LOITER
    h.run(1.0)  # the next HEARTBEAT tells
    texts = [m.text for m in h.sent("STATUSTEXT")]
    assert "DAA: pilot took control (loiter), not commanding" in texts
    setpoints, collisions = len(h.sent("SET_POSITION_TARGET_LOCAL_NED")), len(h.sent("COLLISION"))
    h.run(60.0)
    assert len(h.sent("SET_POSITION_TARGET_LOCAL_NED")) == setpoints  # nothing commanded any more
    assert len(h.sent("COLLISION")) > collisions  # still alerting
    assert [int(m.param2) for m in h.sent("COMMAND_LONG") if m.command == 176] == [4]  # never again
    assert not h.sent("MISSION_SET_CURRENT") and h.vehicle_mode == (2, 5)
    assert not h.service.engagement.engaged
    texts = [m.text for m in h.sent("STATUSTEXT")]
    assert any(t.startswith("DAA released (clear): pilot has control (loiter)") for t in texts), texts
    assert "DAA engaged, vehicle not in GUIDED: commands ignored" not in texts
    events = [json.loads(line) for line in log.read_text().splitlines()]
    assert {"event": "pilot_override", "mode": "loiter"} in [
        {k: e[k] for k in ("event", "mode")} for e in events if e["event"] == "pilot_override"
    ]
    assert [e["outcome"] for e in events if e["event"] == "handback"] == ["left to the pilot"]
    assert h.service.counters["pilot_override"] == 1


def test_no_engagement_during_take_off_alerts_only_then_engages_in_the_air(policy, tmp_path):
    """EXTENDED_SYS_STATE says TAKEOFF: a HIGH threat is alerted (COLLISION, one STATUSTEXT, the
    decision log) but the vehicle is not taken over; once IN_AIR, the service engages as ever."""
    log = tmp_path / "decisions.jsonl"
    h = Harness(policy, [((700.0, 0.0), (-13.0, 0.0))], set_guided_mode=True, decision_log=log)
    h.vehicle_mode = COPTER_AUTO
    h.send(h.vehicle.heartbeat(COPTER_AUTO))

    def landed_state(state):
        h.send(h.vehicle.autopilot.extended_sys_state_encode(0, state).pack(h.vehicle.autopilot))

    landed_state(3)  # MAV_LANDED_STATE_TAKEOFF
    h.run(8.0)
    assert h.sent("COLLISION") and not h.sent("SET_POSITION_TARGET_LOCAL_NED")
    assert not [m for m in h.sent("COMMAND_LONG") if m.command == 176]  # still in AUTO
    assert [m.text for m in h.sent("STATUSTEXT")].count("DAA: threat during take-off, alerting only") == 1
    landed_state(2)  # MAV_LANDED_STATE_IN_AIR
    h.run(2.0)
    assert h.service.engagement.engaged and h.sent("SET_POSITION_TARGET_LOCAL_NED")
    events = [json.loads(line)["event"] for line in log.read_text().splitlines()]
    assert events.count("engagement_inhibited") == 1
    # with the setting, a take-off is no exception
    h = Harness(policy, HEAD_ON, engage_during_takeoff=True)
    h.send(h.vehicle.autopilot.extended_sys_state_encode(0, 3).pack(h.vehicle.autopilot))
    h.run(5.0)
    assert h.service.engagement.engaged


def test_a_plane_in_takeoff_mode_is_not_taken_over(policy):
    h = Harness(policy, HEAD_ON, setpoint_mode="plane", set_guided_mode=True)
    h.vehicle_mode = (1, 13)  # ArduPlane TAKEOFF
    h.send(h.vehicle.heartbeat(h.vehicle_mode))
    h.run(5.0)
    assert h.sent("COLLISION") and not h.service.engagement.engaged and not h.sent("COMMAND_INT")
