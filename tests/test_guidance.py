"""Heading commands an aircraft can follow, and the check of the resume course."""

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from daa_service.guidance import course_is_clear, heading_command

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
