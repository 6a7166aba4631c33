"""The batched encounter simulator: N encounters stepped together as numpy arrays, in 3-D.

Both the Gymnasium environments (N = 1, or a native vector env) and the trainer and evaluator
run on this class, so there is one implementation of the episode rules, judged on the protected
volume (:class:`~daa_service.core.protection.ProtectedVolume`; by default a cylinder of the
scenario's collision distance with no vertical limit, the paper's rule):

* collision → terminated, reward ``collision`` (-200): for a volume no wider than NMAC
  (``paper``, ``nmac``), entering the volume; for a well-clear volume (``f3442``, ``do365``), an
  NMAC: a loss of well clear is not the end of the flight, it costs ``violation`` per step;
* safe: every intruder is clear (horizontally opening and outside the radius, or vertically
  outside the half-height of both the ownship's height and its intended height and closing on
  neither) → terminated, reward ``safe`` (+1); with
  ``RewardConfig.safe_on_course_deg`` (and ``safe_on_altitude_m``) set, the heading (and height)
  must also be back on the intended course (and height);
* otherwise reward ``step`` (0) less the optional course, altitude, manoeuvre and margin costs;
* truncated (not a success): the step limit, or the ownship leaving the area it started in.
"""

from __future__ import annotations

import ctypes
import math
from dataclasses import dataclass

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from daa_service.core.actions import ActionSet
from daa_service.core.geometry import heading_to_unit, velocity_heading_rad
from daa_service.core.observation import TrafficPicture
from daa_service.core.protection import NMAC, ProtectedVolume
from sim.dynamics import POS, VEL, Z, step_encounters
from sim.scenarios import Encounters, Scenario, X, Y, default_protection

_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3  # glibc's mallopt parameters


def keep_freed_memory() -> None:
    """Have glibc's malloc serve arrays up to 32 MB from its heap and keep what is freed.

    A batched step allocates many temporary arrays of about a megabyte (1000 encounters × 38
    candidate headings × intruders); by default glibc maps each from the kernel and unmaps it when
    freed, so every step pays the page faults of touching fresh memory again: the heading bands of
    1000 encounters cost three times as much. Done once, when this module loads; where there is
    no glibc (no ``mallopt``), nothing."""
    try:
        mallopt = ctypes.CDLL("libc.so.6").mallopt
    except (OSError, AttributeError):
        return
    mallopt(_M_MMAP_THRESHOLD, 32 * 2**20)  # glibc's largest
    mallopt(_M_TRIM_THRESHOLD, 2**30)


keep_freed_memory()


class RewardConfig(BaseModel):
    """Rewards of an episode. The defaults are the paper's."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    collision: float = Field(default=-200.0, description="Reward when a collision ends the episode.")
    safe: float = Field(default=1.0, description="Reward when the conflict is resolved.")
    step: float = Field(default=0.0, description="Reward of every other step.")
    course_cost_per_rad: float = Field(
        default=0.0, ge=0, description="Cost per step per radian off the intended course."
    )
    manoeuvre_cost: float = Field(default=0.0, ge=0, description="Cost of each non-zero turn or climb.")
    margin_cost: float = Field(
        default=0.0,
        ge=0,
        description="Cost per step of the nearest intruder's normalised separation s (1: the protected "
        "volume's edge) below margin: margin_cost · (margin - s) / (margin - 1), at most margin_cost.",
    )
    margin: float = Field(
        default=1.6, gt=1, description="Normalised separation from which the margin costs nothing."
    )
    altitude_cost_per_m: float = Field(
        default=0.0, ge=0, description="Cost per step per metre off the intended height."
    )
    violation: float = Field(
        default=-10.0,
        description="Reward of each step inside a well-clear volume (one that does not end the episode).",
    )
    safe_on_altitude_m: float | None = Field(
        default=None,
        ge=0,
        description="If set, a safe ending also needs the height within this of the intended one.",
    )
    safe_on_course_deg: float | None = Field(
        default=None,
        ge=0,
        description="If set, an episode is safe only once it is clear AND the heading is within this "
        "many degrees of the intended course; until then the step reward and costs apply "
        "(unset: the paper's rule, safe as soon as it is clear).",
    )

    @property
    def safe_course_tolerance_rad(self) -> float:
        """The heading tolerance of a safe ending, in radians (infinite: the paper's rule)."""
        if self.safe_on_course_deg is None:
            return math.inf
        return math.radians(self.safe_on_course_deg) + 1e-9

    @property
    def safe_altitude_tolerance_m(self) -> float:
        return math.inf if self.safe_on_altitude_m is None else self.safe_on_altitude_m + 1e-9


@dataclass
class StepResult:
    """Per-encounter outcome of one step, arrays of shape (N,)."""

    reward: np.ndarray
    terminated: np.ndarray
    truncated: np.ndarray
    collision: np.ndarray
    success: np.ndarray


class EncounterSimulator:
    """Holds N encounters; ``load`` fills slots, ``step`` advances every slot not yet done.

    Horizontal states use the paper's layout ``[x, ẋ, y, ẏ]``, so ``state[..., POS]`` is (x, y)
    and ``state[..., VEL]`` is (ẋ, ẏ), both as views; ``own_vertical`` and ``intruder_vertical``
    hold ``[z, ż]``.
    """

    def __init__(
        self,
        scenario: Scenario,
        num_encounters: int,
        actions: ActionSet | None = None,
        reward: RewardConfig | None = None,
        protection: ProtectedVolume | None = None,
    ) -> None:
        self.scenario = scenario
        self.actions = actions or ActionSet()
        self.reward = reward or RewardConfig()
        self.protection = protection or default_protection(scenario)
        self.ends_at_violation = self.protection.horizontal_m <= NMAC.horizontal_m + 1e-9
        self.num_encounters = n = num_encounters
        k = scenario.max_intruders
        self.ownship = np.zeros((n, 4))
        self.own_vertical = np.zeros((n, 2))
        self.intruders = np.zeros((n, k, 4))
        self.intruder_vertical = np.zeros((n, k, 2))
        self.level_off_z = np.full((n, k), np.nan)
        self.present = np.zeros((n, k), dtype=bool)
        self.start_position = np.zeros((n, 2))
        self.speed_mps = np.zeros(n)
        self.intended_course_rad = np.zeros(n)
        self.heading_offset_rad = np.zeros(n)
        self.inside_area = np.zeros(n, dtype=bool)
        self.done = np.ones(n, dtype=bool)
        self.steps = np.zeros(n, dtype=np.int64)
        self.min_separation_m = np.full(n, np.inf)
        self.manoeuvres = np.zeros(n, dtype=np.int64)
        self.heading_deviation_sum_rad = np.zeros(n)
        self.intended_z = np.zeros(n)
        self.min_normalised = np.full(n, np.inf)
        self.cpa_horizontal_m = np.full(n, np.inf)
        self.cpa_vertical_m = np.full(n, np.inf)
        self.ever_violated = np.zeros(n, dtype=bool)
        self.ever_nmac = np.zeros(n, dtype=bool)
        self.own_z_range = np.zeros((n, 2))
        self.altitude_deviation_sum_m = np.zeros(n)
        self._turn_rad = np.deg2rad(self.actions.turns_deg)
        self._turn_cos, self._turn_sin = np.cos(self._turn_rad), np.sin(self._turn_rad)
        self._climb = self.actions.climbs_mps
        self._straight = self.actions.no_turn_index

    def load(self, encounters: Encounters, slots: np.ndarray | slice = slice(None)) -> None:
        """Start ``encounters`` in ``slots`` (all slots by default)."""
        k = encounters.intruders.shape[1]
        self.ownship[slots] = encounters.ownship
        self.own_vertical[slots] = encounters.own_vertical
        self.intruders[slots] = 0.0
        self.intruders[slots, :k] = encounters.intruders
        self.intruder_vertical[slots] = 0.0
        self.intruder_vertical[slots, :k] = encounters.intruder_vertical
        self.level_off_z[slots] = np.nan
        self.level_off_z[slots, :k] = encounters.level_off_z
        self.present[slots] = False
        self.present[slots, :k] = encounters.present
        velocity = encounters.ownship[:, VEL]
        self.start_position[slots] = encounters.ownship[:, POS]
        self.speed_mps[slots] = np.hypot(velocity[:, 0], velocity[:, 1])
        self.intended_course_rad[slots] = velocity_heading_rad(velocity)
        self.heading_offset_rad[slots] = 0.0
        self.inside_area[slots] = self._in_area(encounters.ownship)
        self.done[slots] = False
        self.steps[slots] = 0
        self.min_separation_m[slots] = np.min(self._ranges()[slots], axis=1)
        self.manoeuvres[slots] = 0
        self.heading_deviation_sum_rad[slots] = 0.0
        own_z = encounters.own_vertical[:, Z]
        self.intended_z[slots] = own_z
        self.own_z_range[slots] = own_z[:, None]
        self.altitude_deviation_sum_m[slots] = 0.0
        self.min_normalised[slots] = np.inf
        self.cpa_horizontal_m[slots] = np.inf
        self.cpa_vertical_m[slots] = np.inf
        self.ever_violated[slots] = False
        self.ever_nmac[slots] = False

    @property
    def distance_flown_m(self) -> np.ndarray:
        """Distance flown by each ownship (its speed never changes)."""
        return self.speed_mps * self.scenario.dt_s * self.steps

    @property
    def along_course_m(self) -> np.ndarray:
        """Progress of each ownship along its intended course."""
        course = heading_to_unit(self.intended_course_rad)
        return np.sum((self.ownship[:, POS] - self.start_position) * course, axis=1)

    def picture(self) -> TrafficPicture:
        """The current traffic picture of every slot, for building observations."""
        return TrafficPicture(
            own_position=self.ownship[:, POS],
            own_velocity=self.ownship[:, VEL],
            intended_course_rad=self.intended_course_rad,
            intruder_position=self.intruders[..., POS],
            intruder_velocity=self.intruders[..., VEL],
            present=self.present,
            own_vertical=self.own_vertical,
            intruder_vertical=self.intruder_vertical,
            intended_z=self.intended_z,
        )

    def step(self, action_index: np.ndarray) -> StepResult:
        """Turn (and climb) each ownship by its action, move everything one step, apply the episode rules.

        Slots already done stay where they are and report zero reward.
        """
        n = self.num_encounters
        result = StepResult(np.empty(n), *(np.empty(n, dtype=bool) for _ in range(4)))
        scenario, cfg, volume = self.scenario, self.reward, self.protection
        step_encounters(
            self.ownship, self.own_vertical, self.intruders, self.intruder_vertical, self.level_off_z,
            self.present, self.done,
            np.asarray(action_index, dtype=np.int64), self._turn_rad, self._turn_cos, self._turn_sin,
            self._climb, self._straight, scenario.dt_s,
            volume.horizontal_m, volume.half_height_m, volume.tau_s, volume.miss_m, self.ends_at_violation,
            NMAC.horizontal_m, NMAC.half_height_m, *self.actions.altitude_limits_m,
            scenario.max_steps, *scenario.area_m, self.inside_area,
            cfg.collision, cfg.safe, cfg.step, cfg.violation, cfg.course_cost_per_rad,
            cfg.altitude_cost_per_m, cfg.manoeuvre_cost, cfg.margin_cost, cfg.margin,
            cfg.safe_course_tolerance_rad,
            cfg.safe_altitude_tolerance_m, self.intended_z,
            self.heading_offset_rad, self.steps, self.min_separation_m, self.min_normalised,
            self.cpa_horizontal_m, self.cpa_vertical_m, self.ever_violated, self.ever_nmac,
            self.own_z_range, self.manoeuvres, self.heading_deviation_sum_rad,
            self.altitude_deviation_sum_m,
            result.reward, result.collision, result.success, result.truncated,
        )  # fmt: skip
        result.terminated[:] = result.collision | result.success
        return result

    def _ranges(self) -> np.ndarray:
        """Range (N, K) from the ownship to each intruder; absent intruders are infinitely far."""
        delta = self.intruders[..., POS] - self.ownship[:, None, POS]
        return np.where(self.present, np.hypot(delta[..., 0], delta[..., 1]), np.inf)

    def _in_area(self, ownship: np.ndarray) -> np.ndarray:
        width, height = self.scenario.area_m
        x, y = ownship[:, X], ownship[:, Y]
        return (x >= 0.0) & (x <= width) & (y >= 0.0) & (y <= height)
