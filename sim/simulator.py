"""The batched encounter simulator: N encounters stepped together as numpy arrays.

Both the Gymnasium environments (N = 1, or a native vector env) and the trainer and evaluator
run on this class, so there is one implementation of the episode rules:

* collision: the range to any intruder falls below the collision distance → terminated,
  reward ``collision`` (-200);
* safe: every intruder's range is opening and above the collision distance → terminated,
  reward ``safe`` (+1);
* otherwise reward ``step`` (0) less the optional course and manoeuvre costs;
* truncated (not a success): the step limit, or the ownship leaving the area it started in.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from daa_service.core.actions import ActionSet
from daa_service.core.geometry import heading_to_unit, velocity_heading_rad, wrap_angle_rad
from daa_service.core.observation import TrafficPicture
from sim.dynamics import propagate, turn
from sim.scenarios import VX, VY, Encounters, Scenario, X, Y


class RewardConfig(BaseModel):
    """Rewards of an episode. The defaults are the paper's."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    collision: float = Field(default=-200.0, description="Reward when a collision ends the episode.")
    safe: float = Field(default=1.0, description="Reward when the conflict is resolved.")
    step: float = Field(default=0.0, description="Reward of every other step.")
    course_cost_per_rad: float = Field(
        default=0.0, ge=0, description="Cost per step per radian off the intended course."
    )
    manoeuvre_cost: float = Field(default=0.0, ge=0, description="Cost of each non-zero turn.")


@dataclass
class StepResult:
    """Per-encounter outcome of one step, arrays of shape (N,)."""

    reward: np.ndarray
    terminated: np.ndarray
    truncated: np.ndarray
    collision: np.ndarray
    success: np.ndarray


class EncounterSimulator:
    """Holds N encounters; ``load`` fills slots, ``step`` advances every slot not yet done."""

    def __init__(
        self,
        scenario: Scenario,
        num_encounters: int,
        actions: ActionSet | None = None,
        reward: RewardConfig | None = None,
    ) -> None:
        self.scenario = scenario
        self.actions = actions or ActionSet()
        self.reward = reward or RewardConfig()
        self.num_encounters = n = num_encounters
        k = scenario.max_intruders
        self.ownship = np.zeros((n, 4))
        self.intruders = np.zeros((n, k, 4))
        self.present = np.zeros((n, k), dtype=bool)
        self.intended_course_rad = np.zeros(n)
        self.inside_area = np.zeros(n, dtype=bool)
        self.done = np.ones(n, dtype=bool)
        self.steps = np.zeros(n, dtype=np.int64)
        self.min_separation_m = np.full(n, np.inf)
        self.distance_flown_m = np.zeros(n)
        self.along_course_m = np.zeros(n)
        self.manoeuvres = np.zeros(n, dtype=np.int64)
        self.heading_deviation_sum_rad = np.zeros(n)
        self._turn_rad = np.deg2rad(np.asarray(self.actions.heading_changes_deg))
        self._straight = self.actions.no_turn_index

    def load(self, encounters: Encounters, slots: np.ndarray | slice = slice(None)) -> None:
        """Start ``encounters`` in ``slots`` (all slots by default)."""
        k = encounters.intruders.shape[1]
        self.ownship[slots] = encounters.ownship
        self.intruders[slots] = 0.0
        self.intruders[slots, :k] = encounters.intruders
        self.present[slots] = False
        self.present[slots, :k] = encounters.present
        self.intended_course_rad[slots] = velocity_heading_rad(encounters.ownship[:, [VX, VY]])
        self.inside_area[slots] = self._in_area(encounters.ownship)
        self.done[slots] = False
        self.steps[slots] = 0
        self.min_separation_m[slots] = np.min(self._ranges()[slots], axis=1)
        self.distance_flown_m[slots] = 0.0
        self.along_course_m[slots] = 0.0
        self.manoeuvres[slots] = 0
        self.heading_deviation_sum_rad[slots] = 0.0

    def picture(self) -> TrafficPicture:
        """The current traffic picture of every slot, for building observations."""
        return TrafficPicture(
            own_position=self.ownship[:, [X, Y]],
            own_velocity=self.ownship[:, [VX, VY]],
            intended_course_rad=self.intended_course_rad,
            intruder_position=self.intruders[..., [X, Y]],
            intruder_velocity=self.intruders[..., [VX, VY]],
            present=self.present,
        )

    def step(self, action_index: np.ndarray) -> StepResult:
        """Turn each ownship by its action, move everything one step, apply the episode rules.

        Slots already done are left as they are and report zero reward.
        """
        action_index = np.asarray(action_index, dtype=np.int64)
        live = ~self.done
        dt = self.scenario.dt_s
        ownship = propagate(turn(self.ownship, self._turn_rad[action_index]), dt)
        self.ownship = np.where(live[:, None], ownship, self.ownship)
        self.intruders = np.where(live[:, None, None], propagate(self.intruders, dt), self.intruders)

        ranges = self._ranges()
        nearest = ranges.min(axis=1)
        rel_pos = self.intruders[..., [X, Y]] - self.ownship[:, None, [X, Y]]
        rel_vel = self.intruders[..., [VX, VY]] - self.ownship[:, None, [VX, VY]]
        opening = np.sum(rel_pos * rel_vel, axis=-1) > 0.0
        clear = (opening & (ranges > self.scenario.collision_distance_m)) | ~self.present

        velocity = self.ownship[:, [VX, VY]]
        deviation = np.abs(wrap_angle_rad(velocity_heading_rad(velocity) - self.intended_course_rad))
        turned = action_index != self._straight
        self.steps += live
        self.min_separation_m = np.where(
            live, np.minimum(self.min_separation_m, nearest), self.min_separation_m
        )
        self.distance_flown_m += live * np.hypot(velocity[:, 0], velocity[:, 1]) * dt
        course = heading_to_unit(self.intended_course_rad)
        self.along_course_m += live * np.sum(velocity * course, axis=1) * dt
        self.manoeuvres += live & turned
        self.heading_deviation_sum_rad += live * deviation

        collision = live & (nearest < self.scenario.collision_distance_m)
        success = live & ~collision & clear.all(axis=1)
        terminated = collision | success
        left_area = self.inside_area & ~self._in_area(self.ownship)
        truncated = live & ~terminated & ((self.steps >= self.scenario.max_steps) | left_area)

        cfg = self.reward
        reward = cfg.step - cfg.course_cost_per_rad * deviation - cfg.manoeuvre_cost * turned
        reward = np.where(collision, cfg.collision, np.where(success, cfg.safe, reward))
        reward = np.where(live, reward, 0.0)
        self.done |= terminated | truncated
        return StepResult(reward, terminated, truncated, collision, success)

    def _ranges(self) -> np.ndarray:
        """Range (N, K) from the ownship to each intruder; absent intruders are infinitely far."""
        delta = self.intruders[..., [X, Y]] - self.ownship[:, None, [X, Y]]
        return np.where(self.present, np.hypot(delta[..., 0], delta[..., 1]), np.inf)

    def _in_area(self, ownship: np.ndarray) -> np.ndarray:
        width, height = self.scenario.area_m
        x, y = ownship[:, X], ownship[:, Y]
        return (x >= 0.0) & (x <= width) & (y >= 0.0) & (y <= height)
