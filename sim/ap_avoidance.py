"""ArduPilot AP_Avoidance's documented behaviour, rebuilt as a controller for the simulator.

From its parameters and actions (ArduPilot ``libraries/AP_Avoidance``, copter defaults):

* **threat level** of each intruder from straight-line relative motion: the closest horizontal
  approach and, separately, the closest vertical approach within a time horizon. HIGH when both are
  inside the *fail* distances (``AVD_F_DIST_XY`` 100 m, ``AVD_F_DIST_Z`` 100 m) within
  ``AVD_F_TIME`` (30 s, plus ArduPilot's 2 s escape margin); otherwise LOW when inside the *warn*
  distances (``AVD_W_DIST_XY`` 300 m, ``AVD_W_DIST_Z`` 300 m) within ``AVD_W_TIME`` (30 s); else
  NONE. The vehicle's level rises at once and falls no sooner than 2 s after its last change;
* only the most serious threat is acted on (highest level, then the closest horizontal approach),
  and only at HIGH (LOW is reported, not acted on);
* the **fail action** (``AVD_F_ACTION``): ``perpendicular`` (4, move perpendicular: away from the
  intruder's line of flight in 3-D, horizontal part at the vehicle's speed, vertical part at the
  copter's climb 2.5 m/s or descent 1.5 m/s), ``horizontal`` (3: the same without the vertical
  part) or ``climb-descend`` (2: climb when the intruder is below or level, descend when above);
  an ownship exactly on the intruder's line of flight (head-on) moves to its right;
* **recovery** (``AVD_F_RCVRY`` 1, resume the previous mode): once the level is back to NONE the
  vehicle turns back to its intended course and returns to its mission altitude.

On this simulator the vehicle keeps its speed and turns by the action set's heading changes, so
"fly this direction" becomes the action whose heading change comes nearest to it; a vertical rate
is flown where the simulator has altitude (:mod:`sim.encounter_model.flight`), otherwise ignored.
"""

from __future__ import annotations

from typing import Literal

import numpy as np

from daa_service.core.geometry import velocity_heading_rad, wrap_angle_rad

NONE, LOW, HIGH = 0, 1, 2
ESCAPE_TIME_S = 2.0
"""ArduPilot adds this to the fail horizon (AP_AVOIDANCE_ESCAPE_TIME_SEC)."""
RECOVERY_TIME_S = 2.0
"""A threat level falls no sooner than this after its last change (AP_AVOIDANCE_STATE_RECOVERY_TIME_MS)."""


def closest_approach_1d_or_2d(relative_position: np.ndarray, relative_velocity: np.ndarray, horizon_s: float):
    """Distance at the closest approach within [0, horizon] of straight relative motion (..., d)."""
    speed_sq = np.sum(relative_velocity * relative_velocity, axis=-1)
    closing = -np.sum(relative_position * relative_velocity, axis=-1)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(speed_sq > 1e-12, closing / speed_sq, 0.0)
    t = np.clip(t, 0.0, horizon_s)
    miss = relative_position + relative_velocity * t[..., None]
    return np.linalg.norm(miss, axis=-1)


class ApAvoidanceController:
    """AP_Avoidance (copter defaults) on the simulator's action set."""

    name = "ap-avoidance"

    def __init__(
        self,
        action: Literal["perpendicular", "horizontal", "climb-descend"] = "perpendicular",
        warn_distance_xy_m: float = 300.0,
        fail_distance_xy_m: float = 100.0,
        warn_distance_z_m: float = 300.0,
        fail_distance_z_m: float = 100.0,
        warn_time_s: float = 30.0,
        fail_time_s: float = 30.0,
        climb_rate_mps: float = 2.5,
        descent_rate_mps: float = 1.5,
    ) -> None:
        self.action = action
        self.warn_xy, self.fail_xy = warn_distance_xy_m, fail_distance_xy_m
        self.warn_z, self.fail_z = warn_distance_z_m, fail_distance_z_m
        self.warn_time_s, self.fail_time_s = warn_time_s, fail_time_s
        self.climb_rate_mps, self.descent_rate_mps = climb_rate_mps, descent_rate_mps
        self.level = np.zeros(0, dtype=np.int64)
        self._changed_s = np.zeros(0)
        self._time_s = np.zeros(0)
        self._mission_z = np.zeros(0)
        self._vertical = np.zeros(0)

    def reset(self, sim) -> None:
        n = sim.num_encounters
        self.level = np.zeros(n, dtype=np.int64)
        self._changed_s = np.full(n, -np.inf)
        self._time_s = np.zeros(n)
        self._mission_z = np.array(_own_altitude(sim), dtype=np.float64, copy=True)
        self._vertical = np.zeros(n)

    @property
    def engaged(self) -> np.ndarray:
        """Acting (HIGH): the fail action has taken the vehicle off its mission."""
        return self.level == HIGH

    def threat_levels(self, sim) -> tuple[np.ndarray, np.ndarray]:
        """Per intruder (n, k): its level, and its closest horizontal approach within the fail horizon."""
        picture = sim.picture()
        position, velocity = _traffic_3d(sim)
        own = np.column_stack([picture.own_position, _own_altitude(sim)])
        own_velocity = np.column_stack([picture.own_velocity, self._vertical])
        rel_p = position - own[:, None, :]
        rel_v = velocity - own_velocity[:, None, :]
        fail_horizon = self.fail_time_s + ESCAPE_TIME_S
        fail_xy = closest_approach_1d_or_2d(rel_p[..., :2], rel_v[..., :2], fail_horizon)
        fail_z = closest_approach_1d_or_2d(rel_p[..., 2:], rel_v[..., 2:], fail_horizon)
        warn_xy = closest_approach_1d_or_2d(rel_p[..., :2], rel_v[..., :2], self.warn_time_s)
        warn_z = closest_approach_1d_or_2d(rel_p[..., 2:], rel_v[..., 2:], self.warn_time_s)
        level = np.where(
            (fail_xy < self.fail_xy) & (fail_z < self.fail_z),
            HIGH,
            np.where((warn_xy < self.warn_xy) & (warn_z < self.warn_z), LOW, NONE),
        )
        return np.where(picture.present, level, NONE), np.where(picture.present, fail_xy, np.inf)

    def _update_level(self, level: np.ndarray) -> None:
        rises = level > self.level
        falls = (level < self.level) & (self._time_s - self._changed_s >= RECOVERY_TIME_S - 1e-9)
        change = rises | falls
        self.level = np.where(change, level, self.level)
        self._changed_s = np.where(change, self._time_s, self._changed_s)

    def act(self, sim) -> np.ndarray:
        picture = sim.picture()
        levels, closest = self.threat_levels(sim)
        self._update_level(levels.max(axis=1, initial=NONE))
        # The most serious threat: highest level, then closest horizontal approach.
        threat = np.argmin(np.where(levels == levels.max(axis=1, keepdims=True), closest, np.inf), axis=1)
        position, velocity = _traffic_3d(sim)
        rows = np.arange(len(threat))
        own = np.column_stack([picture.own_position, _own_altitude(sim)])
        away = _perpendicular_away(position[rows, threat], velocity[rows, threat], own)

        heading = velocity_heading_rad(picture.own_velocity)
        desired = picture.intended_course_rad.copy()
        climb = np.clip(self._mission_z - own[:, 2], -self.descent_rate_mps, self.climb_rate_mps)
        avoiding = self.level == HIGH
        if self.action in ("perpendicular", "horizontal"):
            # Exactly on the intruder's line of flight there is no "away": turn right (rules of the air).
            on_line = np.linalg.norm(away, axis=1) < 1e-9
            right = np.column_stack([np.cos(heading), -np.sin(heading), np.zeros(len(heading))])
            away[on_line] = right[on_line]
            horizontal = np.hypot(away[:, 0], away[:, 1]) > 1e-9
            turn_away = avoiding & horizontal
            desired[turn_away] = np.arctan2(away[turn_away, 0], away[turn_away, 1])
        if self.action == "perpendicular":
            up = np.where(
                away[:, 2] > 0, away[:, 2] * self.climb_rate_mps, away[:, 2] * self.descent_rate_mps
            )
            climb = np.where(avoiding, up, climb)
        elif self.action == "climb-descend":
            intruder_above = position[rows, threat, 2] > own[:, 2]
            escape = np.where(intruder_above, -self.descent_rate_mps, self.climb_rate_mps)
            climb = np.where(avoiding, escape, climb)
        elif self.action == "horizontal":
            climb = np.where(avoiding, 0.0, climb)
        self._vertical = climb
        self._time_s += sim.scenario.dt_s
        change = wrap_angle_rad(desired - heading)
        options = np.deg2rad(np.asarray(sim.actions.heading_changes_deg, dtype=np.float64))
        return np.argmin(np.abs(options[None, :] - change[:, None]), axis=1).astype(np.int64)

    def vertical_rate_mps(self, sim) -> np.ndarray:
        """The vertical rate of the last decision (up positive)."""
        return self._vertical


def _own_altitude(sim) -> np.ndarray:
    return getattr(sim, "own_altitude_m", np.zeros(sim.num_encounters))


def _traffic_3d(sim) -> tuple[np.ndarray, np.ndarray]:
    """Intruder positions and velocities (n, k, 3); level at the ownship's altitude on a 2-D simulator."""
    traffic = getattr(sim, "traffic", None)
    if traffic is not None:
        position, velocity, _ = traffic()
        return position, velocity
    picture = sim.picture()
    z = np.broadcast_to(_own_altitude(sim)[:, None, None], (*picture.intruder_position.shape[:2], 1))
    return (
        np.concatenate([picture.intruder_position, z], axis=-1),
        np.concatenate([picture.intruder_velocity, np.zeros_like(z)], axis=-1),
    )


def _perpendicular_away(obstacle: np.ndarray, obstacle_velocity: np.ndarray, own: np.ndarray) -> np.ndarray:
    """Unit vector (n, 3) from the obstacle's line of flight to the ownship, across its velocity."""
    delta = own - obstacle
    speed_sq = np.sum(obstacle_velocity * obstacle_velocity, axis=-1, keepdims=True)
    along = np.sum(delta * obstacle_velocity, axis=-1, keepdims=True)
    with np.errstate(divide="ignore", invalid="ignore"):
        across = np.where(speed_sq > 1e-12, delta - obstacle_velocity * along / speed_sq, delta)
    norm = np.linalg.norm(across, axis=-1, keepdims=True)
    return np.where(norm > 1e-9, across / np.maximum(norm, 1e-12), 0.0)
