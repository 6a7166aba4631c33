"""Heading commands an aircraft can follow, and the check of the resume course."""

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from daa_service.guidance import (
    Clearance,
    course_is_clear,
    heading_command,
    return_turn,
    turn_courses,
    turn_is_clear,
)

LEAD = math.radians(30.0)


def lead_of(command, observed):
    return math.remainder(command - observed, 2 * math.pi)


def test_the_command_is_the_previous_command_plus_the_step_while_the_vehicle_follows():
    assert math.degrees(heading_command(math.radians(90), math.radians(90), math.radians(10), LEAD)) == (
        pytest.approx(100.0)
    )
    # the vehicle followed to 100°: the next step goes on from the command
    assert math.degrees(heading_command(math.radians(100), math.radians(100), math.radians(10), LEAD)) == (
        pytest.approx(110.0)
    )


def test_a_vehicle_that_ignores_the_commands_is_never_asked_more_than_the_lead():
    observed = math.radians(90.0)
    command = observed
    for _ in range(40):  # 40 steps of +10°: unbounded, this winds up to 490° = 130° the wrong way
        command = heading_command(observed, command, math.radians(10.0), LEAD)
        assert abs(lead_of(command, observed)) <= LEAD + 1e-9
    assert math.degrees(command) == pytest.approx(120.0)


def test_a_slow_turner_gets_a_bounded_lead():
    observed, command = 0.0, 0.0
    for _ in range(20):
        command = heading_command(observed, command, math.radians(10.0), LEAD)
        assert 0.0 < lead_of(command, observed) <= LEAD + 1e-9
        observed = (observed + math.radians(3.0)) % (2 * math.pi)  # turns 3°/step where 10° were asked


@given(
    st.floats(0, 2 * math.pi, exclude_max=True),
    st.floats(0, 2 * math.pi, exclude_max=True),
    st.floats(-math.pi, math.pi),
    st.floats(0.01, math.radians(179)),
)
def test_never_more_than_the_lead_nor_180_degrees_from_the_observed_course(observed, previous, step, lead):
    command = heading_command(observed, previous, step, lead)
    assert 0.0 <= command < 2 * math.pi
    assert abs(lead_of(command, observed)) <= lead + 1e-9 < math.pi


def test_resume_course_clear_only_when_every_intruder_passes_outside_the_distance():
    # ownship flying east at 12 m/s; intruder 600 m east flying west at 13 m/s: head-on, in conflict
    position, velocity = np.array([[600.0, 0.0]]), np.array([[-13.0, 0.0]])
    assert not course_is_clear(math.pi / 2, 12.0, position, velocity, 60.0, 150.0)
    # resuming north instead: the intruder passes behind, 600·12/√(12²+13²) ≈ 407 m away at its closest
    assert course_is_clear(0.0, 12.0, position, velocity, 60.0, 150.0)
    # the same conflict beyond the look-ahead does not hold the release
    far = np.array([[6000.0, 0.0]])
    assert course_is_clear(math.pi / 2, 12.0, far, velocity, 60.0, 150.0)
    assert course_is_clear(0.0, 12.0, np.zeros((0, 2)), np.zeros((0, 2)), 60.0, 150.0)


# A plane at 23 m/s flying east, handed back to a waypoint to the north-west (330°), with a faster
# intruder (26 m/s on 79°) 200 m west and 650 m north of it: SITL's plane crossing, seeds 10 and 18.
CHASER_COURSE = math.radians(79.0)
CHASER = (np.array([[-200.0, 650.0]]), 26.0 * np.array([[math.sin(CHASER_COURSE), math.cos(CHASER_COURSE)]]))
HIGH_DISTANCE_M = 457.2  # 3 NMAC radii


def test_a_turn_onto_a_clear_course_through_a_conflict_is_not_clear():
    """Handed back on 330°, the autopilot turns left through north, across the intruder's path."""
    against = Clearance(23.0, *CHASER, 60.0, HIGH_DISTANCE_M)
    assert course_is_clear(math.radians(330), *against)
    assert not course_is_clear(0.0, *against)
    assert not turn_is_clear(math.radians(90), math.radians(330), against)
    assert turn_is_clear(math.radians(270), math.radians(330), against)  # from the west: a short clear turn


def test_the_way_back_is_steered_round_the_long_way_when_the_short_one_is_in_conflict():
    against = Clearance(23.0, *CHASER, 60.0, HIGH_DISTANCE_M)
    assert return_turn(math.radians(90), math.radians(330), against) == pytest.approx(math.pi)  # right
    assert return_turn(math.radians(270), math.radians(330), against) == pytest.approx(math.radians(60))
    # the current course in conflict: the smallest turn out of it (right, away from the intruder)
    assert return_turn(math.radians(30), math.radians(330), against) == pytest.approx(math.radians(40))
    # no course clear at all (the intruder already within the distance): nothing to steer to
    near = Clearance(23.0, np.array([[-100.0, 100.0]]), CHASER[1], 60.0, HIGH_DISTANCE_M)
    assert return_turn(0.0, 1.0, near) is None
    no_traffic = Clearance(23.0, np.zeros((0, 2)), np.zeros((0, 2)), 60.0, HIGH_DISTANCE_M)
    assert return_turn(0.0, 1.0, no_traffic) == pytest.approx(math.radians(55))  # the candidate nearest


def test_turn_courses_take_the_shorter_turn_in_steps_of_at_most_5_degrees():
    right = np.degrees(turn_courses(math.radians(350), math.radians(10)))
    assert right == pytest.approx([350, 355, 360, 365, 370])
    assert len(turn_courses(1.0, 1.0)) == 1
    left = np.degrees(turn_courses(math.radians(90), math.radians(10)))
    assert left[0] == pytest.approx(90) and left[-1] == pytest.approx(10)
    assert np.all(np.diff(left) < 0) and np.all(np.diff(left) >= -5 - 1e-9)
