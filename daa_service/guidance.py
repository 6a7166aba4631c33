"""Commands an aircraft can follow: the heading law, the speed held, and the way back.

Heading: the policy's step is added to the last command, but the command never leads the
OBSERVED course by more than ``max_lead_rad`` (< 180°): a vehicle that turns slower than asked,
or ignores the command, is never asked for a heading it would reach by turning the wrong way.
Speed: the intended speed (the ground speed when avoidance began), not the current one, so a
slowdown in a turn is not kept.

The way back (the resume course: the bearing to the mission's waypoint, when the mission resumes
on release; else the course held before). A course is *clear* when flying it at the intended
speed keeps every vertically close track beyond a distance over the look-ahead. Release needs
the resume course clear and every course of the turn onto it (the shorter turn, as the autopilot
flies it, every :data:`TURN_STEP_RAD`) clear too: a vehicle handed back on a clear course is not
turned through a conflict. While the way back is not clear, :func:`return_turn` steers towards
it through clear courses only.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from daa_service.core.geometry import closest_approach_xy, heading_to_unit, wrap_angle, wrap_angle_rad

TWO_PI = 2.0 * math.pi
TURN_STEP_RAD = math.radians(5.0)
_RETURN_TURNS = TURN_STEP_RAD * np.arange(-36, 37)
"""Turns from the current course that :func:`return_turn` considers: every 5° within ±180°."""


def heading_command(observed_course_rad: float, previous_command_rad: float, step_rad: float,
                    max_lead_rad: float) -> float:  # fmt: skip
    """The next commanded heading in [0, 2π): the previous command plus the step, within ±max_lead of
    the observed course."""
    lead = wrap_angle(previous_command_rad + step_rad - observed_course_rad)
    lead = max(-max_lead_rad, min(max_lead_rad, lead))
    heading = (observed_course_rad + lead) % TWO_PI
    return 0.0 if heading >= TWO_PI else heading  # -1e-22 % 2π rounds to 2π


class Clearance(NamedTuple):
    """What a course is checked against: flown at ``speed_mps``, it must keep every intruder (relative
    positions (K, 2), absolute velocities (K, 2)) farther than ``distance_m`` over ``horizon_s``."""

    speed_mps: float
    relative_position: np.ndarray
    intruder_velocity: np.ndarray
    horizon_s: float
    distance_m: float

    def clear(self, courses_rad: np.ndarray | float) -> np.ndarray:
        """For each course (C,): is it clear?"""
        courses = np.atleast_1d(np.asarray(courses_rad, dtype=np.float64))
        position, velocity = self.relative_position, self.intruder_velocity
        if not len(position):
            return np.ones(len(courses), dtype=bool)
        own = self.speed_mps * heading_to_unit(courses)  # (C, 2)
        _, miss = closest_approach_xy(
            position[:, 0],
            position[:, 1],
            velocity[:, 0] - own[:, 0:1],
            velocity[:, 1] - own[:, 1:2],
            self.horizon_s,
        )  # (C, K)
        return np.all(miss > self.distance_m, axis=1)


def course_is_clear(
    course_rad: float,
    speed_mps: float,
    relative_position: np.ndarray,
    intruder_velocity: np.ndarray,
    horizon_s: float,
    distance_m: float,
) -> bool:
    """Does flying ``course_rad`` at ``speed_mps`` keep every intruder farther than ``distance_m``
    over ``horizon_s`` (:class:`Clearance`)?"""
    clearance = Clearance(speed_mps, relative_position, intruder_velocity, horizon_s, distance_m)
    return bool(clearance.clear(course_rad)[0])


def turn_courses(course_rad: float, target_rad: float) -> np.ndarray:
    """The courses of the shorter turn from ``course_rad`` to ``target_rad``, both included, at most
    :data:`TURN_STEP_RAD` apart."""
    turn = wrap_angle(target_rad - course_rad)
    count = math.ceil(abs(turn) / TURN_STEP_RAD - 1e-9) + 1
    return course_rad + np.linspace(0.0, turn, count)


def turn_is_clear(course_rad: float, target_rad: float, clearance: Clearance) -> bool:
    """Are the target course and every course of the shorter turn onto it clear?"""
    return bool(clearance.clear(turn_courses(course_rad, target_rad)).all())


def return_turn(course_rad: float, target_rad: float, clearance: Clearance) -> float | None:
    """The signed turn (rad, > 0 right) towards ``target_rad`` through clear courses only.

    Candidates: turns every 5° within ±180°. The current course clear: of the turns reached from it
    without crossing a course in conflict (either way round), the one ending nearest the target
    (ties: the smaller turn). The current course in conflict: the smallest turn to a clear course
    (ties: the one nearer the target). None when no candidate is clear."""
    clear = clearance.clear(course_rad + _RETURN_TURNS)
    if not clear.any():
        return None
    centre = len(_RETURN_TURNS) // 2
    off_target = np.abs(wrap_angle_rad(course_rad + _RETURN_TURNS - target_rad))
    if clear[centre]:
        reachable = np.zeros_like(clear)
        for step in (1, -1):
            index = centre
            while 0 <= index < len(clear) and clear[index]:
                reachable[index] = True
                index += step
        candidates = np.flatnonzero(reachable)
        order = np.lexsort((np.abs(_RETURN_TURNS[candidates]), np.round(off_target[candidates], 9)))
    else:
        candidates = np.flatnonzero(clear)
        order = np.lexsort((np.round(off_target[candidates], 9), np.abs(_RETURN_TURNS[candidates])))
    return float(_RETURN_TURNS[candidates[order[0]]])
