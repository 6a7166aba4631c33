"""The hand-back against both answers of the autopilot (accepted / denied), and silence, per vehicle."""

import pytest

from daa_service.actuation import Actuator, SetpointMode
from daa_service.autopilots import PX4, ArduPilot
from daa_service.decode import CommandAck
from daa_service.handback import ACK_TIMEOUT_S, MODE_ATTEMPTS, HandBack, Outcome

ACCEPTED, DENIED = 0, 2
CHANGE_HEADING, SET_MODE = 43002, 176


def ack(command, result):
    return CommandAck(system_id=1, command=command, result=result, target_system=1)


def kinds(messages):
    """(type, command or None, param1, param2) of each message."""
    out = []
    for m in messages:
        if m.get_type() in ("COMMAND_INT", "COMMAND_LONG"):
            out.append((m.get_type(), m.command, m.param1, m.param2))
        else:
            out.append((m.get_type(), m.seq))
    return out


def plane(mode_before, mission_item=None, fallback="loiter"):
    autopilot = ArduPilot(plane=True)
    before = None if mode_before is None else autopilot.named(mode_before)
    return HandBack(Actuator(SetpointMode.PLANE, 1), autopilot, before, mission_item, fallback)


def copter(mode_before, mission_item=None, fallback="loiter", autopilot=None):
    autopilot = autopilot or ArduPilot(plane=False)
    before = None if mode_before is None else autopilot.named(mode_before)
    return HandBack(Actuator(SetpointMode.VELOCITY, 1), autopilot, before, mission_item, fallback)


def test_plane_in_guided_cancel_accepted_is_done():
    h = plane("guided")
    assert kinds(h.start(0.0)) == [("COMMAND_INT", CHANGE_HEADING, 2.0, 0.0)]  # HEADING_TYPE_DEFAULT
    assert h.on_ack(ack(CHANGE_HEADING, ACCEPTED), 0.2) == [] and h.outcome is Outcome.CANCELLED


def test_plane_from_auto_cancels_and_restores_the_mode_at_once():
    """Leaving GUIDED frees the override whatever the cancel's answer: no round trip waited for it."""
    h = plane("auto", mission_item=3)
    assert kinds(h.start(0.0)) == [
        ("COMMAND_INT", CHANGE_HEADING, 2.0, 0.0),
        ("MISSION_SET_CURRENT", 3),
        ("COMMAND_LONG", SET_MODE, 1.0, 10.0),  # AUTO = 10
    ]
    assert h.on_ack(ack(CHANGE_HEADING, DENIED), 0.1) == [] and not h.done  # ArduPlane 4.5.7's answer
    assert h.on_ack(ack(SET_MODE, ACCEPTED), 0.2) == [] and h.outcome is Outcome.MODE_RESTORED
    assert "auto" in h.detail


def test_plane_from_auto_with_the_cancels_answer_lost_still_resumes_at_once():
    h = plane("auto", mission_item=5)
    h.start(0.0)
    assert h.on_ack(ack(SET_MODE, ACCEPTED), 0.1) == [] and h.outcome is Outcome.MODE_RESTORED


def test_plane_in_guided_cancel_denied_goes_to_the_fallback_mode():
    h = plane("guided")
    h.start(0.0)
    sent = h.on_ack(ack(CHANGE_HEADING, DENIED), 0.1)
    assert kinds(sent) == [("COMMAND_LONG", SET_MODE, 1.0, 12.0)]  # LOITER
    h.on_ack(ack(SET_MODE, ACCEPTED), 0.2)
    assert h.outcome is Outcome.FALLBACK


def test_plane_in_guided_without_answer_counts_the_cancel_as_refused():
    h = plane("guided")
    h.start(0.0)
    assert h.poll(ACK_TIMEOUT_S / 2) == []
    assert kinds(h.poll(ACK_TIMEOUT_S + 0.01)) == [("COMMAND_LONG", SET_MODE, 1.0, 12.0)]


def test_plane_from_auto_unanswered_mode_change_is_retried():
    h = plane("auto")
    h.start(0.0)
    assert kinds(h.poll(ACK_TIMEOUT_S + 0.01)) == [("COMMAND_LONG", SET_MODE, 1.0, 10.0)]


def test_copter_from_auto_resumes_the_mission_at_the_item_it_was_flying_to():
    h = copter("auto", mission_item=4)
    assert kinds(h.start(0.0)) == [("MISSION_SET_CURRENT", 4), ("COMMAND_LONG", SET_MODE, 1.0, 3.0)]
    h.on_ack(ack(SET_MODE, ACCEPTED), 0.1)
    assert h.outcome is Outcome.MODE_RESTORED


def test_copter_mode_change_denied_is_retried_then_fails_loudly():
    h = copter("loiter")
    h.start(0.0)
    for attempt in range(1, MODE_ATTEMPTS):
        sent = h.on_ack(ack(SET_MODE, DENIED), float(attempt))
        assert kinds(sent) == [("COMMAND_LONG", SET_MODE, 1.0, 5.0)]
    assert h.on_ack(ack(SET_MODE, DENIED), 9.0) == [] and h.outcome is Outcome.FAILED


def test_copter_in_guided_is_put_in_loiter_not_left_braking():
    h = copter("guided")
    assert kinds(h.start(0.0)) == [("COMMAND_LONG", SET_MODE, 1.0, 5.0)]
    h.on_ack(ack(SET_MODE, ACCEPTED), 0.1)
    assert h.outcome is Outcome.FALLBACK


def test_copter_in_guided_with_no_fallback_is_left_in_guided_and_says_so():
    h = copter("guided", fallback=None)
    assert h.start(0.0) == [] and h.outcome is Outcome.LEFT_GUIDED


def test_an_answer_to_another_command_is_ignored():
    h = copter("auto")
    h.start(0.0)
    assert h.on_ack(ack(511, ACCEPTED), 0.1) == [] and not h.done
    assert h.on_ack(ack(SET_MODE, 5), 0.2) == [] and not h.done  # IN_PROGRESS: wait for the final answer


def test_at_once_sends_every_step_without_waiting():
    h = plane("auto", mission_item=2)
    sent = kinds(h.at_once())
    assert sent == [
        ("COMMAND_INT", CHANGE_HEADING, 2.0, 0.0),
        ("MISSION_SET_CURRENT", 2),
        ("COMMAND_LONG", SET_MODE, 1.0, 10.0),
    ]
    assert h.done


def test_px4_restores_auto_mission_with_main_and_sub_mode():
    h = copter("auto", mission_item=1, autopilot=PX4(plane=False))
    messages = h.start(0.0)
    set_mode = messages[-1]
    assert (set_mode.command, set_mode.param1, set_mode.param2, set_mode.param3) == (SET_MODE, 1.0, 4.0, 4.0)
    assert messages[0].get_type() == "MISSION_SET_CURRENT"


@pytest.mark.parametrize("answer", [ACCEPTED, DENIED])
def test_every_answer_to_the_cancel_ends_or_advances_the_hand_back(answer):
    h = plane("guided")
    h.start(0.0)
    sent = h.on_ack(ack(CHANGE_HEADING, answer), 0.1)
    assert h.outcome is Outcome.CANCELLED if answer == ACCEPTED else kinds(sent)[-1][1] == SET_MODE
