"""Commands an aircraft can follow: the heading law, the speed held, and the check of the way back.

Heading: the policy's step is added to the last command, but the command never leads the
OBSERVED course by more than ``max_lead_rad`` (< 180°): a vehicle that turns slower than asked,
or ignores the command, is never asked for a heading it would reach by turning the wrong way.
Speed: the intended speed (the ground speed when avoidance began), not the current one, so a
slowdown in a turn is not kept. Release: only when the resume course, flown at the intended
speed, keeps every vertically close track outside the protected distance for the look-ahead.
"""

from __future__ import annotations

import math

import numpy as np

from daa_service.core.geometry import closest_approach, heading_to_unit, wrap_angle_rad

TWO_PI = 2.0 * math.pi


def heading_command(observed_course_rad: float, previous_command_rad: float, step_rad: float,
                    max_lead_rad: float) -> float:  # fmt: skip
    """The next commanded heading in [0, 2π): the previous command plus the step, within ±max_lead of
    the observed course."""
    lead = float(wrap_angle_rad(previous_command_rad + step_rad - observed_course_rad))
    lead = max(-max_lead_rad, min(max_lead_rad, lead))
    heading = (observed_course_rad + lead) % TWO_PI
    return 0.0 if heading >= TWO_PI else heading  # -1e-22 % 2π rounds to 2π


def course_is_clear(
    course_rad: float,
    speed_mps: float,
    relative_position: np.ndarray,
    intruder_velocity: np.ndarray,
    horizon_s: float,
    distance_m: float,
) -> bool:
    """Does flying ``course_rad`` at ``speed_mps`` keep every intruder (relative positions (K, 2),
    absolute velocities (K, 2)) farther than ``distance_m`` over ``horizon_s``?"""
    if not len(relative_position):
        return True
    own_velocity = speed_mps * heading_to_unit(course_rad)
    _, miss = closest_approach(relative_position, intruder_velocity - own_velocity, horizon_s)
    return bool(np.all(miss > distance_m))
