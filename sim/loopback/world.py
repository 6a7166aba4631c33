"""One encounter flown at the autopilot's rate, with the simulator's episode rules.

The encounter comes from a scenario exactly as the Gymnasium environment draws it: seed ``s``
gives ``scenario.sample(np.random.default_rng(s), 1)``, the encounter ``EncounterEnv`` starts
on ``reset(seed=s)``. An encounter file's encounter is picked by its index instead.

Rules, as ``sim.simulator.EncounterSimulator`` applies them on the protected volume (by default
the scenario's collision distance with no vertical limit), checked every tick (10 Hz): collision
when an intruder enters the volume (for a well-clear volume wider than NMAC: an NMAC; the loss
of well clear is recorded); safe when every present intruder is clear (horizontally opening and
outside the radius, or vertically outside the half-height and not closing); otherwise the episode
ends at the scenario's time limit (``max_steps × dt_s``) or when the ownship leaves the area it
started in. Heights are the encounter's ``z`` (above the origin's altitude); a climbing intruder
levels off at its ``level_off_z``.
"""

from __future__ import annotations

import numpy as np

from daa_service.core.geometry import heading_to_unit
from daa_service.core.protection import NMAC, ProtectedVolume
from sim.loopback.vehicle import Vehicle, VehicleLimits
from sim.scenarios import VX, VY, Encounters, FileScenario, Scenario, ScenarioError, X, Y, default_protection


def select_encounter(scenario: Scenario, seed: int, index: int | None = None) -> Encounters:
    """The encounter of ``seed`` (or, for an encounter file, the one at ``index``), n = 1."""
    if index is not None:
        if not isinstance(scenario, FileScenario):
            raise ScenarioError("--index picks an encounter of an encounter file; give --encounters-file")
        count = len(scenario.encounters)
        if not 0 <= index < count:
            raise ScenarioError(f"--index {index} is out of range: the file holds {count} encounters")
        return scenario.all_encounters().take(slice(index, index + 1))
    return scenario.sample(np.random.default_rng(seed), 1)


class LoopbackWorld:
    """The ownship vehicle and the straight-flying intruders, advanced in ticks of ``tick_s``."""

    def __init__(
        self,
        scenario: Scenario,
        encounter: Encounters,
        limits: VehicleLimits,
        tick_s: float,
        protection: ProtectedVolume | None = None,
    ) -> None:
        steps_per_decision = scenario.dt_s / tick_s
        if abs(steps_per_decision - round(steps_per_decision)) > 1e-9:
            raise ScenarioError(
                f"the scenario's dt_s {scenario.dt_s} is not a multiple of the tick {tick_s} s"
            )
        own = encounter.ownship[0]
        self.scenario = scenario
        self.tick_s = tick_s
        self.ticks_per_step = round(steps_per_decision)
        self.max_ticks = scenario.max_steps * self.ticks_per_step
        self.protection = protection or default_protection(scenario)
        self.vehicle = Vehicle(own[[X, Y]], own[[VX, VY]], limits, float(encounter.own_vertical[0, 0]))
        self.present = encounter.present[0].copy()
        self.intruder_position = encounter.intruders[0][self.present][:, [X, Y]].copy()
        self.intruder_velocity = encounter.intruders[0][self.present][:, [VX, VY]].copy()
        self.intruder_height_m = encounter.intruder_vertical[0][self.present][:, 0].copy()
        self.intruder_vertical_speed_mps = encounter.intruder_vertical[0][self.present][:, 1].copy()
        self.level_off_m = encounter.level_off_z[0][self.present].copy()
        self.nmac = self.violation = False
        self.ticks = 0
        self.outcome: str | None = None
        self.min_separation_m = self.min_separation_at_steps_m = float(self.ranges().min())
        self.distance_flown_m = 0.0
        self.along_course_m = 0.0
        self._course_unit = heading_to_unit(self.vehicle.mission_course_rad)
        self._started_inside = self._inside()
        self.trail = [self.positions()]

    @property
    def time_s(self) -> float:
        return self.ticks * self.tick_s

    def ranges(self) -> np.ndarray:
        """Range (m) to each intruder."""
        return np.hypot(*(self.intruder_position - self.vehicle.position).T)

    def heights(self) -> np.ndarray:
        """(1 + K,): the ownship's height, then each intruder's."""
        return np.concatenate([[self.vehicle.height_m], self.intruder_height_m])

    def positions(self) -> np.ndarray:
        """(1 + K, 2): the ownship, then each intruder."""
        return np.vstack([self.vehicle.position, self.intruder_position])

    def intruder_positions_at_age(self, age_s: float) -> np.ndarray:
        """Where the intruders were ``age_s`` seconds ago (they fly straight)."""
        return self.intruder_position - self.intruder_velocity * age_s

    def intruder_heights_at_age(self, age_s: float) -> np.ndarray:
        """The intruders' heights ``age_s`` seconds ago (at their present vertical speed)."""
        return self.intruder_height_m - self.intruder_vertical_speed_mps * age_s

    def advance(self) -> str | None:
        """Move everything one tick and apply the rules; returns the outcome once the episode ends."""
        dt = self.tick_s
        self.vehicle.step(dt)
        self.intruder_position += self.intruder_velocity * dt
        height = self.intruder_height_m + self.intruder_vertical_speed_mps * dt
        levelled = (height - self.level_off_m) * self.intruder_vertical_speed_mps >= 0.0  # False for NaN
        self.intruder_height_m = np.where(levelled, self.level_off_m, height)
        self.intruder_vertical_speed_mps[levelled] = 0.0
        self.ticks += 1
        velocity = self.vehicle.velocity
        self.distance_flown_m += self.vehicle.speed_mps * dt
        self.along_course_m += float(velocity @ self._course_unit) * dt
        self.trail.append(self.positions())

        ranges = self.ranges()
        nearest = float(ranges.min())
        self.min_separation_m = min(self.min_separation_m, nearest)
        if self.ticks % self.ticks_per_step == 0:
            self.min_separation_at_steps_m = min(self.min_separation_at_steps_m, nearest)
        relative_position = self.intruder_position - self.vehicle.position
        relative_velocity = self.intruder_velocity - velocity
        opening = np.sum(relative_position * relative_velocity, axis=1) > 0.0
        volume = self.protection
        dz = self.intruder_height_m - self.vehicle.height_m
        dvz = self.intruder_vertical_speed_mps - self.vehicle.vertical_speed_mps
        inside = volume.inside(relative_position, relative_velocity, dz)
        nmac = NMAC.inside(relative_position, relative_velocity, dz)
        self.violation |= bool(inside.any())
        self.nmac |= bool(nmac.any())
        ends = volume.horizontal_m <= NMAC.horizontal_m + 1e-9
        vertically_clear = (np.abs(dz) >= volume.half_height_m) & (dz * dvz >= 0.0)
        if (inside if ends else nmac).any():
            self.outcome = "collision"
        elif np.all((opening & (ranges > volume.horizontal_m)) | vertically_clear):
            self.outcome = "safe"
        elif self.ticks >= self.max_ticks:
            self.outcome = "time-limit"
        elif self._started_inside and not self._inside():
            self.outcome = "left-area"
        return self.outcome

    @property
    def path_stretch(self) -> float:
        """Extra distance flown over the distance made good along the starting course."""
        if self.along_course_m <= 0.0:
            return float("inf") if self.distance_flown_m > 0.0 else 0.0
        return self.distance_flown_m / self.along_course_m - 1.0

    def _inside(self) -> bool:
        width, height = self.scenario.area_m
        x, y = self.vehicle.position
        return bool(0.0 <= x <= width and 0.0 <= y <= height)
