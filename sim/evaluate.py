"""Evaluation: fly a controller through a set of encounters on the batched simulator and measure it.

One evaluation flight per encounter:

1. the encounter, under the simulator's rules, until it collides, is *resolved* (the simulator's
   success: every intruder's range opening and above the collision distance) or truncates;
2. after resolution, a *recovery* flight of ``recovery_s`` more seconds with the same controller,
   so that returning to the intended course is measured (the simulator itself stops at
   resolution; the rollout loop re-arms the slot). The recovery flight ignores the area and step
   limits; a collision during it still counts as a collision.

"Last threat" is the moment of resolution: after it, no intruder is closing while the ownship
holds its heading. The figures (:class:`EvaluationReport`):

* ``collision_rate`` and its 95 % Wilson score interval: the flights the simulator ended badly
  (entering the protected volume, or an NMAC for a well-clear volume);
* ``nmac_rate`` (inside 152.4 m / ±30.5 m at any step) and ``violation_rate`` (inside the chosen
  protected volume at any step), each with its Wilson interval;
* ``min_separation_m``: percentiles over encounters of the smallest horizontal range flown;
  ``cpa_horizontal_m`` / ``cpa_vertical_m``: percentiles of both separations at the closest
  approach (the step of smallest normalised separation, ``max(horizontal / R, vertical / H)``);
* ``mean_path_stretch``: extra distance flown per metre of progress along the intended course,
  ``Σ distance flown / Σ max(progress along course, 0) - 1`` over all encounters: a ratio of
  sums, so one encounter with little progress cannot dominate; an encounter that ends behind its
  start counts as no progress (all its distance was extra); infinite (JSON null) if none progressed;
* ``mean_heading_deviation_deg``: per encounter the mean over its steps of ``|heading - course|``,
  averaged over encounters; ``mean_manoeuvres``: turning steps per encounter;
* ``success_rate``: resolved and no collision in the whole flight;
* ``back_on_course_rate``: resolved, no collision, and the heading within
  ``course_tolerance_deg`` of the intended course and the height within ``altitude_tolerance_m``
  of the intended one at some step within ``recovery_s`` of resolution (a step counts from the
  moment of resolution itself);
* ``altitude_limit_crossings``: flights that went below the action set's floor or above its
  ceiling (from inside the band); ``mean_altitude_deviation_m``: per encounter the mean over its
  steps of ``|height - intended height|``, averaged over encounters;
* ``mean_final_cross_track_m``: distance from the intended course line at the end of the flight.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, fields
from typing import Any

import numpy as np
from pydantic import BaseModel, ConfigDict, Field
from tqdm import tqdm

from daa_service.core.actions import ActionSet
from daa_service.core.geometry import heading_to_unit, velocity_heading_rad, wrap_angle_rad
from daa_service.core.protection import ProtectedVolume
from sim.controllers import Controller
from sim.scenarios import Encounters, Scenario
from sim.simulator import EncounterSimulator, RewardConfig, default_protection

WILSON_Z95 = 1.959963984540054
"""Standard normal quantile of 0.975."""
_ANGLE_SLACK_DEG = 1e-6


def wilson_interval(successes: int, trials: int, z: float = WILSON_Z95) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion (default 95 %); (0, 1) for no trials."""
    if trials == 0:
        return 0.0, 1.0
    p = successes / trials
    denominator = 1.0 + z * z / trials
    centre = (p + z * z / (2 * trials)) / denominator
    half = z * math.sqrt(p * (1 - p) / trials + z * z / (4 * trials * trials)) / denominator
    low = 0.0 if successes == 0 else max(0.0, centre - half)
    high = 1.0 if successes == trials else min(1.0, centre + half)
    return low, high


@dataclass
class Outcomes:
    """Per-encounter results of an evaluation, arrays of shape (n,)."""

    collision: np.ndarray
    collision_after_resolution: np.ndarray
    nmac: np.ndarray
    violation: np.ndarray
    cpa_horizontal_m: np.ndarray
    cpa_vertical_m: np.ndarray
    altitude_limit_crossed: np.ndarray
    mean_altitude_deviation_m: np.ndarray
    resolved: np.ndarray
    steps: np.ndarray  # steps flown, recovery included
    min_separation_m: np.ndarray
    distance_flown_m: np.ndarray
    along_course_m: np.ndarray
    manoeuvres: np.ndarray
    mean_heading_deviation_rad: np.ndarray
    time_to_course_s: np.ndarray  # from resolution to heading within tolerance; nan if never
    final_cross_track_m: np.ndarray
    returns: np.ndarray  # summed simulator rewards until resolution (or the end of the flight)

    def __len__(self) -> int:
        return len(self.collision)

    @classmethod
    def concatenate(cls, parts: Sequence[Outcomes]) -> Outcomes:
        return cls(**{f.name: np.concatenate([getattr(p, f.name) for p in parts]) for f in fields(cls)})


class Percentiles(BaseModel):
    p1: float
    p50: float


class EvaluationReport(BaseModel):
    """The figures of one controller on one set of encounters (the ``--json`` output)."""

    model_config = ConfigDict(extra="forbid", ser_json_inf_nan="null")

    controller: str
    scenario: str
    protection: str = Field(description="The protected volume the flights were judged on.")
    seed: int | None = Field(description="Seed the encounters were sampled with; None for given ones.")
    encounters: int
    collisions: int
    collisions_after_resolution: int = Field(description="Of the collisions, those in the recovery flight.")
    collision_rate: float
    collision_rate_ci95: tuple[float, float] = Field(description="Wilson score interval.")
    nmac_rate: float = Field(description="Flights inside 152.4 m / ±30.5 m at some step.")
    nmac_rate_ci95: tuple[float, float]
    violation_rate: float = Field(description="Flights inside the protected volume at some step.")
    violation_rate_ci95: tuple[float, float]
    min_separation_m: Percentiles
    cpa_horizontal_m: Percentiles
    cpa_vertical_m: Percentiles
    altitude_limit_crossings: int
    mean_altitude_deviation_m: float
    mean_path_stretch: float
    mean_heading_deviation_deg: float
    mean_manoeuvres: float
    success_rate: float
    back_on_course_rate: float
    mean_final_cross_track_m: float
    recovery_s: float
    course_tolerance_deg: float
    altitude_tolerance_m: float
    seconds: float


def rollout(
    controller: Controller,
    scenario: Scenario,
    encounters: Encounters,
    actions: ActionSet | None = None,
    recovery_s: float = 30.0,
    course_tolerance_deg: float = 5.0,
    bar: tqdm | None = None,
    on_step: Callable[[EncounterSimulator], None] | None = None,
    reward: RewardConfig | None = None,
    protection: ProtectedVolume | None = None,
    altitude_tolerance_m: float = 5.0,
) -> Outcomes:
    """Fly ``controller`` through ``encounters`` in one simulator; per-encounter outcomes.

    ``bar`` (a tqdm progress bar) advances by each encounter whose flight ends; ``on_step`` sees
    the simulator after loading and after every step; ``reward`` is the simulator's (default the
    paper's), which only ``Outcomes.returns`` reads; ``protection`` the volume it judges (default
    the scenario's collision distance).
    """
    n = len(encounters)
    sim = EncounterSimulator(scenario, n, actions, reward, protection)
    sim.load(encounters)
    controller.reset(sim)
    if on_step is not None:
        on_step(sim)
    start = sim.picture().own_position.copy()
    course = sim.intended_course_rad.copy()
    recovery_steps = math.ceil(recovery_s / scenario.dt_s - 1e-9)
    tolerance = course_tolerance_deg + _ANGLE_SLACK_DEG

    resolved_at = np.full(n, -1, dtype=np.int64)
    collision = np.zeros(n, dtype=bool)
    late_collision = np.zeros(n, dtype=bool)
    finished = np.zeros(n, dtype=bool)
    time_to_course = np.full(n, np.nan)
    returns = np.zeros(n)
    while not finished.all():
        result = sim.step(controller.act(sim))
        returns += np.where(resolved_at < 0, result.reward, 0.0)
        newly = result.success & (resolved_at < 0)
        resolved_at[newly] = sim.steps[newly]
        resolved = resolved_at >= 0
        collision |= result.collision
        late_collision |= result.collision & resolved

        heading = velocity_heading_rad(sim.picture().own_velocity)
        on_course = np.degrees(np.abs(wrap_angle_rad(heading - course))) <= tolerance
        on_course &= np.abs(sim.own_vertical[:, 0] - sim.intended_z) <= altitude_tolerance_m + 1e-9
        since = sim.steps - resolved_at
        first = resolved & ~finished & ~collision & on_course & np.isnan(time_to_course)
        time_to_course[first] = since[first] * scenario.dt_s

        ending = ~finished & (result.collision | result.truncated | (resolved & (since >= recovery_steps)))
        finished |= ending
        if bar is not None:
            bar.update(int(ending.sum()))
        sim.done[resolved & ~finished] = False  # keep flying the recovery
        if on_step is not None:
            on_step(sim)

    flown_to = sim.picture().own_position - start
    normal = heading_to_unit(course + math.pi / 2)
    floor, ceiling = sim.actions.altitude_limits_m
    start_z = sim.intended_z
    below = (sim.own_z_range[:, 0] < floor - 1e-6) & (start_z >= floor)
    above = (sim.own_z_range[:, 1] > ceiling + 1e-6) & (start_z <= ceiling)
    return Outcomes(
        collision=collision,
        collision_after_resolution=late_collision,
        nmac=sim.ever_nmac.copy(),
        violation=sim.ever_violated.copy(),
        cpa_horizontal_m=sim.cpa_horizontal_m.copy(),
        cpa_vertical_m=sim.cpa_vertical_m.copy(),
        altitude_limit_crossed=below | above,
        mean_altitude_deviation_m=sim.altitude_deviation_sum_m / np.maximum(sim.steps, 1),
        resolved=resolved_at >= 0,
        steps=sim.steps.copy(),
        min_separation_m=sim.min_separation_m.copy(),
        distance_flown_m=np.asarray(sim.distance_flown_m, dtype=np.float64).copy(),
        along_course_m=np.asarray(sim.along_course_m, dtype=np.float64).copy(),
        manoeuvres=sim.manoeuvres.copy(),
        mean_heading_deviation_rad=sim.heading_deviation_sum_rad / np.maximum(sim.steps, 1),
        time_to_course_s=time_to_course,
        final_cross_track_m=np.abs(np.sum(flown_to * normal, axis=1)),
        returns=returns,
    )


def summarise(
    outcomes: Outcomes,
    controller: str,
    scenario: str,
    seed: int | None,
    seconds: float,
    recovery_s: float = 30.0,
    course_tolerance_deg: float = 5.0,
    protection: str = "scenario",
    altitude_tolerance_m: float = 5.0,
) -> EvaluationReport:
    """The report of per-encounter ``outcomes``."""
    n = len(outcomes)
    collisions = int(outcomes.collision.sum())
    nmacs, violations = int(outcomes.nmac.sum()), int(outcomes.violation.sum())
    success = outcomes.resolved & ~outcomes.collision
    back = success & (np.nan_to_num(outcomes.time_to_course_s, nan=np.inf) <= recovery_s + 1e-9)
    p1, p50 = np.percentile(outcomes.min_separation_m, [1, 50])
    progress = np.maximum(outcomes.along_course_m, 0.0).sum()
    flown = outcomes.distance_flown_m.sum()
    # Progress along a line never exceeds the distance flown, so stretch >= 0 but for rounding.
    stretch = max(0.0, float(flown / progress - 1.0)) if progress > 0 else math.inf
    return EvaluationReport(
        controller=controller,
        scenario=scenario,
        protection=protection,
        seed=seed,
        encounters=n,
        collisions=collisions,
        collisions_after_resolution=int(outcomes.collision_after_resolution.sum()),
        collision_rate=collisions / n,
        collision_rate_ci95=wilson_interval(collisions, n),
        nmac_rate=nmacs / n,
        nmac_rate_ci95=wilson_interval(nmacs, n),
        violation_rate=violations / n,
        violation_rate_ci95=wilson_interval(violations, n),
        min_separation_m=Percentiles(p1=float(p1), p50=float(p50)),
        cpa_horizontal_m=_percentiles(outcomes.cpa_horizontal_m),
        cpa_vertical_m=_percentiles(outcomes.cpa_vertical_m),
        altitude_limit_crossings=int(outcomes.altitude_limit_crossed.sum()),
        mean_altitude_deviation_m=float(outcomes.mean_altitude_deviation_m.mean()),
        mean_path_stretch=stretch,
        mean_heading_deviation_deg=float(np.degrees(outcomes.mean_heading_deviation_rad.mean())),
        mean_manoeuvres=float(outcomes.manoeuvres.mean()),
        success_rate=float(success.mean()),
        back_on_course_rate=float(back.mean()),
        mean_final_cross_track_m=float(outcomes.final_cross_track_m.mean()),
        recovery_s=recovery_s,
        course_tolerance_deg=course_tolerance_deg,
        altitude_tolerance_m=altitude_tolerance_m,
        seconds=seconds,
    )


def _percentiles(values: np.ndarray) -> Percentiles:
    """p1 and p50 of ``values`` (infinite ones, e.g. an unlimited vertical, count as very large)."""
    p1, p50 = np.percentile(np.nan_to_num(values, posinf=1e12), [1, 50])
    return Percentiles(p1=float(p1), p50=float(p50))


def sample_encounters(scenario: Scenario, num_encounters: int, seed: int) -> Encounters:
    """The encounters every controller sees for this scenario, count and seed."""
    return scenario.sample(np.random.default_rng(seed), num_encounters)


def evaluate(
    controller: Controller, scenario: Scenario, num_encounters: int = 10_000, seed: int = 0, **options: Any
) -> EvaluationReport:
    """Evaluate ``controller``; the report of :func:`evaluate_outcomes` (same arguments)."""
    return evaluate_outcomes(controller, scenario, num_encounters, seed, **options)[0]


def evaluate_outcomes(
    controller: Controller,
    scenario: Scenario,
    num_encounters: int = 10_000,
    seed: int = 0,
    *,
    encounters: Encounters | None = None,
    actions: ActionSet | None = None,
    batch_size: int = 10_000,
    recovery_s: float = 30.0,
    course_tolerance_deg: float = 5.0,
    progress: bool = False,
    protection: ProtectedVolume | None = None,
    altitude_tolerance_m: float = 5.0,
) -> tuple[EvaluationReport, Outcomes]:
    """Evaluate ``controller`` on ``encounters``, or on ``num_encounters`` sampled with ``seed``.

    Encounters are flown in simulators of ``batch_size`` slots; ``progress`` shows a tqdm bar.
    ``actions`` defaults to the policy's action set for a policy controller, else the paper's;
    ``protection`` to the scenario's collision distance without vertical limit.
    """
    protection = protection or default_protection(scenario)
    actions = actions or getattr(controller, "actions", None)
    sampled_with = seed if encounters is None else None
    if encounters is None:
        encounters = sample_encounters(scenario, num_encounters, seed)
    if len(encounters) == 0:
        raise ValueError("no encounters to evaluate")
    began = time.perf_counter()
    parts = []
    bar = tqdm(
        total=len(encounters),
        desc=controller.name,
        unit="enc",
        disable=None if progress else True,
        leave=False,
    )
    with bar:
        for first in range(0, len(encounters), batch_size):
            batch = encounters.take(slice(first, first + batch_size))
            parts.append(
                rollout(
                    controller, scenario, batch, actions, recovery_s, course_tolerance_deg, bar,
                    protection=protection, altitude_tolerance_m=altitude_tolerance_m,
                )
            )  # fmt: skip
    outcomes = Outcomes.concatenate(parts)
    seconds = time.perf_counter() - began
    report = summarise(
        outcomes, controller.name, scenario.name, sampled_with, seconds, recovery_s, course_tolerance_deg,
        protection.name, altitude_tolerance_m,
    )  # fmt: skip
    return report, outcomes


def encounter_tracks(
    controller: Controller,
    scenario: Scenario,
    encounter: Encounters,
    actions: ActionSet | None = None,
    recovery_s: float = 30.0,
    protection: ProtectedVolume | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """The evaluation flight of one encounter: ownship track (T, 2) and present intruders' (T, K, 2)."""
    own: list[np.ndarray] = []
    intruders: list[np.ndarray] = []

    def record(sim: EncounterSimulator) -> None:
        picture = sim.picture()
        own.append(picture.own_position[0].copy())
        intruders.append(picture.intruder_position[0][picture.present[0]].copy())

    actions = actions or getattr(controller, "actions", None)
    rollout(
        controller, scenario, encounter.take(slice(0, 1)), actions, recovery_s, on_step=record,
        protection=protection,
    )  # fmt: skip
    return np.stack(own), np.stack(intruders)
