"""The ownship as its autopilot flies it: a course and a speed tracked under rate limits.

The autopilot holds a commanded course (clockwise from north) and speed. Each integration step
it turns towards the commanded course, the short way round, by at most ``turn_rate`` × dt, and
changes speed by at most ``acceleration`` × dt; then it moves along its new velocity (turn, then
move, as the encounter simulator does over its longer step). Commands come from the avoidance
service; cancelling the override returns to the course and speed the vehicle started with
(ArduPlane's ``HEADING_TYPE_DEFAULT``: back to the mission leg).

The nose (yaw) follows the course unless it is pointed on its own (:meth:`Vehicle.point_nose`,
ArduCopter's CONDITION_YAW): then it turns at the yaw rate while the track stays where it was.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from daa_service.core.geometry import heading_to_unit, velocity_heading_rad, wrap_angle_rad


@dataclass(frozen=True)
class VehicleLimits:
    """How fast the autopilot may change the ownship's velocity."""

    turn_rate_rad_s: float = math.radians(10.0)
    """Largest rate of turn; the paper's 10°/s by default."""
    acceleration_mps2: float = 2.0
    """Largest change of ground speed per second."""
    max_speed_mps: float = 40.0
    """Commanded speeds are clipped to this."""
    vertical_acceleration_mps2: float = 2.0
    """Largest change of vertical speed per second."""
    max_vertical_speed_mps: float = 5.0
    """Commanded vertical speeds are clipped to this."""


class Vehicle:
    """Position (m, x east, y north), course and speed of the ownship, and what it is told to fly."""

    def __init__(
        self, position: np.ndarray, velocity: np.ndarray, limits: VehicleLimits, height_m: float = 0.0
    ) -> None:
        self.position = np.array(position, dtype=np.float64)
        self.height_m = self.mission_height_m = float(height_m)
        """Height above the origin (m, up positive), and the one the mission flies at."""
        self.vertical_speed_mps = 0.0
        self.commanded_vertical_speed_mps = 0.0
        self.target_height_m: float | None = None
        """A plane's commanded height (GUIDED_CHANGE_ALTITUDE); None: fly the vertical speed."""
        self.course_rad = float(velocity_heading_rad(velocity))
        self.speed_mps = float(np.hypot(*velocity))
        self.limits = limits
        self.mission_course_rad = self.course_rad
        self.mission_speed_mps = self.speed_mps
        self.commanded_course_rad = self.course_rad
        self.commanded_speed_mps = self.speed_mps
        self.turn_rate_cap_rad_s = limits.turn_rate_rad_s
        self.turn_rate_rad_s = 0.0
        """Rate of change of the course (rad/s) over the last step."""
        self.yaw_rad = self.course_rad
        self.yaw_rate_rad_s = 0.0
        """Rate of change of the yaw (rad/s) over the last step."""
        self.commanded_yaw_rad: float | None = None
        """Where the nose is pointed on its own; None: it follows the course."""
        self.yaw_rate_cap_rad_s = limits.turn_rate_rad_s

    @property
    def velocity(self) -> np.ndarray:
        """(east, north) m/s."""
        return self.speed_mps * heading_to_unit(self.course_rad)

    def command(
        self, course_rad: float, speed_mps: float | None = None, rate_rad_s: float | None = None
    ) -> None:
        """Fly ``course_rad``; optionally at ``speed_mps`` and turning no faster than ``rate_rad_s``."""
        self.commanded_course_rad = float(course_rad) % (2.0 * math.pi)
        if speed_mps is not None:
            self.commanded_speed_mps = float(np.clip(speed_mps, 0.0, self.limits.max_speed_mps))
        cap = self.limits.turn_rate_rad_s
        self.turn_rate_cap_rad_s = min(cap, rate_rad_s) if rate_rad_s and rate_rad_s > 0 else cap
        self.commanded_yaw_rad = None

    def point_nose(self, yaw_rad: float, rate_rad_s: float | None = None) -> None:
        """Turn the nose to ``yaw_rad`` (at ``rate_rad_s`` at most); the course is not changed."""
        self.commanded_yaw_rad = float(yaw_rad) % (2.0 * math.pi)
        cap = self.limits.turn_rate_rad_s
        self.yaw_rate_cap_rad_s = rate_rad_s if rate_rad_s and rate_rad_s > 0 else cap

    def climb(self, vertical_speed_mps: float) -> None:
        """Fly the vertical speed ``vertical_speed_mps`` (up positive)."""
        cap = self.limits.max_vertical_speed_mps
        self.commanded_vertical_speed_mps = float(np.clip(vertical_speed_mps, -cap, cap))
        self.target_height_m = None

    def climb_to(self, height_m: float, rate_mps: float) -> None:
        """Climb or descend to ``height_m`` at ``rate_mps`` at most (a plane's altitude command)."""
        self.target_height_m = float(height_m)
        self.commanded_vertical_speed_mps = min(abs(rate_mps), self.limits.max_vertical_speed_mps)

    def _vertical_step(self, dt_s: float) -> None:
        wanted = self.commanded_vertical_speed_mps
        if self.target_height_m is not None:
            error = self.target_height_m - self.height_m
            wanted = float(np.clip(error / dt_s, -wanted, wanted))
        max_dv = self.limits.vertical_acceleration_mps2 * dt_s
        self.vertical_speed_mps += float(np.clip(wanted - self.vertical_speed_mps, -max_dv, max_dv))
        self.height_m += self.vertical_speed_mps * dt_s

    def cancel_override(self) -> None:
        """Return to the mission course, speed and height."""
        self.command(self.mission_course_rad, self.mission_speed_mps)
        if self.height_m != self.mission_height_m:
            self.climb_to(self.mission_height_m, self.limits.max_vertical_speed_mps)

    def step(self, dt_s: float) -> None:
        """Turn, climb and accelerate towards the command within the limits, then move for ``dt_s``."""
        self._vertical_step(dt_s)
        error = float(wrap_angle_rad(self.commanded_course_rad - self.course_rad))
        max_turn = self.turn_rate_cap_rad_s * dt_s
        turn = float(np.clip(error, -max_turn, max_turn))
        self.course_rad = (self.course_rad + turn) % (2.0 * math.pi)
        self.turn_rate_rad_s = turn / dt_s
        if self.commanded_yaw_rad is None:
            yaw_turn = float(wrap_angle_rad(self.course_rad - self.yaw_rad))
        else:
            max_yaw = self.yaw_rate_cap_rad_s * dt_s
            yaw_turn = float(
                np.clip(wrap_angle_rad(self.commanded_yaw_rad - self.yaw_rad), -max_yaw, max_yaw)
            )
        self.yaw_rad = (self.yaw_rad + yaw_turn) % (2.0 * math.pi)
        self.yaw_rate_rad_s = yaw_turn / dt_s
        max_dv = self.limits.acceleration_mps2 * dt_s
        self.speed_mps += float(np.clip(self.commanded_speed_mps - self.speed_mps, -max_dv, max_dv))
        self.position += self.velocity * dt_s
