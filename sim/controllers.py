"""Controllers: what flies the ownship during an evaluation, on the batched simulator.

Every controller has the same two methods over an :class:`~sim.simulator.EncounterSimulator`:
``reset(sim)`` right after ``sim.load(...)``, then ``act(sim)`` once per step, returning one action
index (N,) per slot (slots already done may get any action). All of them fly the simulator's
action set, so they are compared on equal terms.

``straight``
    No avoidance: the unequipped aircraft.
``geometric``
    The classic non-learned strategy. Each step, for every action, predict the closest approach to
    each intruder over ``horizon_s`` (30 s) if the ownship took that heading change and then flew
    at constant velocity (:func:`~daa_service.core.geometry.closest_approach`). An action is
    *safe* when its predicted miss distance to every intruder is at least ``separation_m`` (twice
    the collision distance). Among safe actions it takes the one that brings the heading closest
    to the intended course (so it flies straight when nothing threatens and returns to its course
    afterwards); when none is safe, the one whose nearest predicted miss is largest, then the
    second nearest, and so on (leximin over intruders). The look-ahead is one heading change, so
    it is myopic: an intruder whose miss distance hardly depends on the next 10° can beat it.
    Ties (within 1 mm or 1e-9 rad) go to the smallest turn, then to the right turn (the rules of
    the air turn right in a head-on).
``oracle``
    Knows the intruders' futures (they fly straight) and plans the whole flight once, at reset,
    scoring a plan by its exact minimum range at the simulator's step times over the infinite
    future. Its search, for each encounter:

    1. exhaustive over the family "hold one action for m steps, then fly straight for ever", for
       every action and every m from 0 up to a full 360° turn (compiled: :mod:`sim.planning`);
    2. if no plan of that family stays clear, a beam search over arbitrary action sequences of
       length ``horizon_s / dt`` (beam width ``beam_width``), each prefix scored by completing it
       with straight flight.

    It takes the clear plan of family 1 with the smallest total heading change (then fewest turning
    steps, then right before left); else the clear plan the beam found; else the plan with the
    largest minimum range (and collides). To a clear plan it then appends the earliest turn back
    to the intended course that keeps the whole flight clear (hold the heading h steps, then turn
    back at the largest rate that does not overshoot, for the smallest h), so it also shows how
    little deviation avoidance needs. The search is not exhaustive over all sequences, so the
    oracle's collision rate is an upper bound on the fraction of encounters no controller can
    avoid; ``tests/test_controllers.py`` compares it with brute force on short encounters.
``oracle-replanning``
    The same planner run afresh from the current state at every step, keeping a wider clearance
    (80 m): the teacher the general policy imitates (``sim.train.imitation``). Slower than
    ``oracle`` (a plan per step), but its actions depend only on the current state.
``oracle-teacher``
    The replanning oracle's decision without its beam search, compiled (:mod:`sim.planning`):
    every step, the least manoeuvre among "hold an action for m steps, then straight" that keeps
    its clearance (1.6 volumes), and the turn back when straight flight does. The teacher of the
    3-D policies: on the same encounters its NMAC rate equals the oracle's (docs/protection.md).
``ap-avoidance``
    ArduPilot AP_Avoidance's documented behaviour, copter defaults (:mod:`sim.ap_avoidance`).
``policy``
    A trained policy: observations from its own spec, batched greedy inference. It refuses a
    simulator whose time step or action set differs from the policy's.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import numba
import numpy as np

from daa_service.alerting import CpaDetector, StackedThresholds, ThreatLevel, Threshold
from daa_service.core.actions import ActionSet
from daa_service.core.geometry import (
    closest_approach,
    heading_to_unit,
    rotate_clockwise,
    velocity_heading_rad,
    wrap_angle_rad,
)
from daa_service.core.observation import TrafficPicture
from daa_service.core.protection import PAPER, ProtectedVolume, alert_defaults
from daa_service.policy import Policy, load_policy
from daa_service.settings import ServiceSettings
from daa_service.tracks import Projection
from sim.ap_avoidance import ApAvoidanceController
from sim.planning import PlanState, hold_values, return_values, tail_values
from sim.separation import build_observation, float_clip, float_maximum, float_minimum
from sim.simulator import EncounterSimulator

CONTROLLER_NAMES = (
    "policy",
    "service",
    "straight",
    "geometric",
    "oracle",
    "oracle-replanning",
    "oracle-teacher",
    "ap-avoidance",
)
_DISTANCE_TIE_M = 1e-3
_ANGLE_TIE_RAD = 1e-9


@dataclass(frozen=True)
class Situation:
    """What a planner plans from: the encounters as they are now and the rules they are flown under."""

    picture: TrafficPicture
    actions: ActionSet
    dt_s: float
    protection: ProtectedVolume = PAPER
    level_off_z: np.ndarray | None = None

    @classmethod
    def of(cls, sim: EncounterSimulator, rows: np.ndarray | None = None) -> Situation:
        """The simulator's encounters now (only ``rows`` if given)."""
        picture, level_off_z = sim.picture(), sim.level_off_z
        if rows is not None:
            picture, level_off_z = picture.take(rows), level_off_z[rows]
        return cls(picture, sim.actions, sim.scenario.dt_s, sim.protection, level_off_z)


class ControllerError(ValueError):
    """A controller that cannot fly this evaluation; the message is meant for the user."""


class Controller(Protocol):
    """Picks every slot's action each step. One that never looks at traffic may say so with a class
    attribute ``reads_traffic = False``: evaluations then simulate no sensor for it. One that takes
    the vehicle off its mission at an alert level has ``engaged`` (N,): the encounter evaluation
    counts its alert from the first engaged step, even one that holds the course."""

    name: str

    def reset(self, sim: EncounterSimulator) -> None:
        """Prepare for the encounters just loaded into every slot of ``sim``."""

    def act(self, sim: EncounterSimulator) -> np.ndarray:
        """Action indices (N,) for the current state of every slot."""


def _preference_order(actions: ActionSet) -> np.ndarray:
    """Action indices from most to least preferred on a tie: smallest turn, then right turn first,
    then the smallest vertical speed, descending before climbing (a small drone below manned traffic)."""
    turns, climbs = actions.turns_deg, np.nan_to_num(actions.climbs_mps)
    return np.array(
        sorted(range(actions.size), key=lambda i: (abs(turns[i]), -turns[i], abs(climbs[i]), climbs[i]))
    )


def _clamped_height(
    z: np.ndarray, climb: np.ndarray, t: np.ndarray, limits: tuple[float, float]
) -> np.ndarray:
    """Height after climbing at ``climb`` for ``t`` from ``z``, stopped at the floor and ceiling."""
    floor, ceiling = limits
    moved = z + climb * t
    low = np.minimum(z, floor)
    high = np.maximum(z, ceiling)
    return np.clip(moved, low, high)


def _normalised(horizontal_m: np.ndarray, vertical_m: np.ndarray, volume: ProtectedVolume) -> np.ndarray:
    """``max(horizontal / R, |vertical| / H)``: the separation in units of the protected volume."""
    return np.maximum(horizontal_m / volume.horizontal_m, np.abs(vertical_m) / volume.half_height_m)


def _first_preferred(candidates: np.ndarray, order: np.ndarray) -> np.ndarray:
    """For each row of the boolean (N, A) ``candidates``, the most preferred candidate action."""
    return order[np.argmax(candidates[:, order], axis=1)]


def _nearest_course(
    sim: EncounterSimulator, own_velocity: np.ndarray, climb: np.ndarray, allowed: np.ndarray
) -> np.ndarray:
    """Among the ``allowed`` actions (N, A), those whose heading after the step is nearest the
    intended course and, among them, whose height is nearest the intended one (``climb`` (N, A):
    each action's vertical speed)."""
    heading = velocity_heading_rad(own_velocity)
    turn = np.deg2rad(sim.actions.turns_deg)
    offset = np.abs(wrap_angle_rad(heading[:, None] + turn[None, :] - sim.intended_course_rad[:, None]))
    offset = np.where(allowed, offset, np.inf)
    on_course = allowed & (offset <= offset.min(axis=1, keepdims=True) + _ANGLE_TIE_RAD)
    own_z = sim.own_vertical[:, 0]
    height = _clamped_height(own_z[:, None], climb, sim.scenario.dt_s, sim.actions.altitude_limits_m)
    height_off = np.where(on_course, np.abs(height - sim.intended_z[:, None]), np.inf)
    return on_course & (height_off <= height_off.min(axis=1, keepdims=True) + _DISTANCE_TIE_M)


@numba.njit(cache=True, error_model="numpy")
def _mission_actions(
    own_velocity, intended_course, own_z, intended_z, turn_rad, climb, dt_s, floor, ceiling, preference, rows
):
    """``_first_preferred(_nearest_course(...)[rows], preference)`` with every action allowed,
    compiled: the same operations on one row at a time."""
    offset = np.empty(len(turn_rad))
    on_course = np.empty(len(turn_rad), dtype=np.bool_)
    height_off = np.empty(len(turn_rad))
    chosen = np.empty(len(rows), dtype=np.int64)
    for r in range(len(rows)):
        i = rows[r]
        heading = np.mod(np.arctan2(own_velocity[i, 0], own_velocity[i, 1]), 2.0 * np.pi)
        nearest = np.inf
        for a in range(len(turn_rad)):
            offset[a] = abs(np.mod(heading + turn_rad[a] - intended_course[i] + np.pi, 2.0 * np.pi) - np.pi)
            nearest = offset[a] if a == 0 else float_minimum(nearest, offset[a])
        z = own_z[i]
        lowest = np.inf
        for a in range(len(turn_rad)):
            height_off[a] = np.inf
            on_course[a] = offset[a] <= nearest + _ANGLE_TIE_RAD
            if on_course[a]:
                height = float_clip(z + climb[a] * dt_s, float_minimum(z, floor), float_maximum(z, ceiling))
                height_off[a] = abs(height - intended_z[i])
            lowest = height_off[a] if a == 0 else float_minimum(lowest, height_off[a])
        chosen[r] = preference[0]  # no candidate: np.argmax of all False
        for a in preference:
            if on_course[a] and height_off[a] <= lowest + _DISTANCE_TIE_M:
                chosen[r] = a
                break
    return chosen


def _own_state(sim: EncounterSimulator) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    picture = sim.picture()
    return (
        picture.own_position,
        picture.own_velocity,
        picture.intruder_position,
        picture.intruder_velocity,
    )


class StraightController:
    """No avoidance: always the no-turn action."""

    name = "straight"
    reads_traffic = False

    def reset(self, sim: EncounterSimulator) -> None:
        pass

    def act(self, sim: EncounterSimulator) -> np.ndarray:
        return np.full(sim.num_encounters, sim.actions.no_turn_index, dtype=np.int64)


class GeometricController:
    """Closest-approach look-ahead on the same action set (see the module docstring)."""

    name = "geometric"

    def __init__(self, horizon_s: float = 30.0, separation: float = 2.0) -> None:
        """``separation``: the predicted miss a safe action keeps, in units of the protected volume."""
        self.horizon_s = horizon_s
        self.separation = separation

    def reset(self, sim: EncounterSimulator) -> None:
        pass

    def act(self, sim: EncounterSimulator) -> np.ndarray:
        own_pos, own_vel, intr_pos, intr_vel = _own_state(sim)
        turn = np.deg2rad(sim.actions.turns_deg)  # (A,)
        velocity = rotate_clockwise(own_vel[:, None, :], turn[None, :])  # (N, A, 2)
        rel_pos = (intr_pos - own_pos[:, None, :])[:, None]  # (N, 1, K, 2)
        rel_vel = intr_vel[:, None] - velocity[:, :, None]  # (N, A, K, 2)
        t, miss = closest_approach(rel_pos, rel_vel, self.horizon_s)  # (N, A, K)
        # The vertical separation at the horizontal closest approach (and now, if less), the
        # ownship climbing at each action's speed and stopping at the altitude limits.
        own_z, own_vz = sim.own_vertical[:, 0], sim.own_vertical[:, 1]
        climb = np.where(
            np.isnan(sim.actions.climbs_mps)[None, :], own_vz[:, None], sim.actions.climbs_mps[None, :]
        )
        own_z_cpa = _clamped_height(own_z[:, None, None], climb[:, :, None], t, sim.actions.altitude_limits_m)
        intr_z = sim.intruder_vertical[:, None, :, 0]
        intr_z_cpa = intr_z + sim.intruder_vertical[:, None, :, 1] * t
        vertical = np.minimum(np.abs(intr_z_cpa - own_z_cpa), np.abs(intr_z - own_z[:, None, None]))
        miss = _normalised(miss, vertical, sim.protection)
        miss = np.sort(np.where(sim.present[:, None, :], miss, np.inf), axis=2)  # (N, A, K) nearest first

        safe = miss[:, :, 0] >= self.separation
        on_course = _nearest_course(sim, own_vel, climb, safe)
        widest = np.ones_like(safe)
        for k in range(miss.shape[2]):  # leximin: largest smallest miss, then second smallest, ...
            best = np.where(widest, miss[:, :, k], -np.inf).max(axis=1, keepdims=True)
            widest &= (miss[:, :, k] >= best - _DISTANCE_TIE_M) | np.isinf(best)
        candidates = np.where(safe.any(axis=1, keepdims=True), on_course, widest)
        return _first_preferred(candidates, _preference_order(sim.actions))


class _Flight:
    """Ownship and intruder states of a set of candidate plans, stepped like the simulator.

    Separations are normalised by the protected volume (``max(horizontal / R, |vertical| / H)``).
    """

    def __init__(self, arrays: dict[str, np.ndarray], dt_s: float, volume: ProtectedVolume, limits) -> None:
        self.a = arrays  # own_pos, own_vel (..., 2); own_z, own_vz (...); intr_* (..., K, ·); present
        self.dt_s, self.volume, self.limits = dt_s, volume, limits

    @classmethod
    def of(
        cls, picture: TrafficPicture, level_off_z: np.ndarray | None, dt_s: float, volume, limits
    ) -> _Flight:
        level = np.full(picture.present.shape, np.nan) if level_off_z is None else level_off_z
        arrays = {
            "own_pos": picture.own_position, "own_vel": picture.own_velocity,
            "own_z": picture.own_vertical[:, 0], "own_vz": picture.own_vertical[:, 1],
            "intr_pos": picture.intruder_position, "intr_vel": picture.intruder_velocity,
            "intr_z": picture.intruder_vertical[..., 0], "intr_vz": picture.intruder_vertical[..., 1],
            "level_z": level, "present": picture.present,
        }  # fmt: skip
        return cls(arrays, dt_s, volume, limits)

    def map(self, transform) -> _Flight:
        """The same flight with ``transform`` applied to every array (to select, repeat, reshape)."""
        return _Flight({k: transform(x) for k, x in self.a.items()}, self.dt_s, self.volume, self.limits)

    def copy(self) -> _Flight:
        return _Flight(dict(self.a), self.dt_s, self.volume, self.limits)

    def _separation(self, rel_pos: np.ndarray, rel_z: np.ndarray) -> np.ndarray:
        horizontal = np.hypot(rel_pos[..., 0], rel_pos[..., 1])
        sep = _normalised(horizontal, rel_z, self.volume)
        return np.where(self.a["present"], sep, np.inf).min(axis=-1)

    def step(self, turn_rad: np.ndarray, climb_mps: np.ndarray) -> np.ndarray:
        """Turn by ``turn_rad``, climb at ``climb_mps`` (NaN: keep), move one step; nearest separation."""
        a, dt = self.a, self.dt_s
        a["own_vel"] = rotate_clockwise(a["own_vel"], turn_rad)
        a["own_pos"] = a["own_pos"] + dt * a["own_vel"]
        vz = np.where(np.isnan(climb_mps), a["own_vz"], climb_mps)
        z = _clamped_height(a["own_z"], vz, dt, self.limits)
        a["own_vz"], a["own_z"] = (z - a["own_z"]) / dt, z
        a["intr_pos"] = a["intr_pos"] + dt * a["intr_vel"]
        iz = a["intr_z"] + dt * a["intr_vz"]
        levelled = (iz - a["level_z"]) * a["intr_vz"] >= 0.0  # False for NaN
        a["intr_z"] = np.where(levelled, a["level_z"], iz)
        a["intr_vz"] = np.where(levelled, 0.0, a["intr_vz"])
        rel = a["intr_pos"] - a["own_pos"][..., None, :]
        return self._separation(rel, a["intr_z"] - a["own_z"][..., None])

    def straight_tail(self, climb_mps: float) -> np.ndarray:
        """Nearest separation (...) over the future if the ownship now flies straight at ``climb_mps``
        (NaN: at its vertical speed): exact, :func:`sim.planning.tail_values`."""
        shape = self.a["own_z"].shape
        flat = self.map(lambda x: x.reshape(-1, *x.shape[len(shape) :]))
        return tail_values(PlanState(**flat.a), climb_mps, self.dt_s, self.volume).reshape(shape)


def _flight_of(situation: Situation) -> _Flight:
    return _Flight.of(
        situation.picture, situation.level_off_z, situation.dt_s, situation.protection,
        situation.actions.altitude_limits_m,
    )  # fmt: skip


def _tail_climb(actions: ActionSet) -> float:
    """The vertical speed of straight flight (NaN without vertical actions: keep the current one)."""
    return float(actions.climbs_mps[actions.no_turn_index])


def _hold_plans(situation: Situation, flight: _Flight, horizon_s: float) -> tuple[list, np.ndarray]:
    """The plans "hold one action for m steps, then fly straight" and their minimum separations (N, plans)."""
    candidates, holds = hold_candidates(situation.actions, situation.dt_s, horizon_s)
    value = hold_values(
        PlanState(**flight.a), situation.actions, holds, _tail_climb(situation.actions), situation.dt_s,
        situation.protection,
    )  # fmt: skip
    return candidates, value


def straight_separation(situation: Situation) -> np.ndarray:
    """Nearest normalised separation (N,) over the future if every ownship of ``situation`` now flew
    straight and level (at its current vertical speed without vertical actions)."""
    return _flight_of(situation).straight_tail(_tail_climb(situation.actions))


def best_hold_separation(situation: Situation, horizon_s: float = 60.0) -> np.ndarray:
    """Largest minimum normalised separation (N,) over the future of the plans "hold one action for
    m steps, then fly straight" (the teacher's plans, :func:`hold_candidates`)."""
    return _hold_plans(situation, _flight_of(situation), horizon_s)[1].max(axis=1)


class OracleController:
    """Plans with perfect knowledge of the intruders' futures (see the module docstring)."""

    name = "oracle"
    CLIMB_COST_DEG_PER_M = 1.0
    """Plan cost of a metre of height change, in degrees of heading change."""

    def __init__(self, horizon_s: float = 60.0, beam_width: int = 16, clearance: float = 1.0) -> None:
        """``clearance``: the separation a clear plan keeps, in units of the protected volume."""
        self.horizon_s = horizon_s
        self.beam_width = beam_width
        self.clearance = clearance
        self.plan = np.zeros((0, 0), dtype=np.int64)
        self.predicted_min_separation = np.zeros(0)
        self._straight = 0

    def reset(self, sim: EncounterSimulator) -> None:
        self.plan_from(Situation.of(sim))

    def plan_from(self, situation: Situation) -> None:
        """Plan every encounter of the situation from its current state (``self.plan``, row per encounter)."""
        picture, actions = situation.picture, situation.actions
        flight = _Flight.of(
            picture, situation.level_off_z, situation.dt_s, situation.protection, actions.altitude_limits_m
        )
        self._straight = actions.no_turn_index
        plan, value = self._family(flight, actions)
        stuck = np.nonzero(value < self.clearance)[0]
        if len(stuck):
            depth = max(1, math.ceil(self.horizon_s / flight.dt_s))
            beam_plan, beam_value = self._beam(flight.map(lambda x: x[stuck]), actions, depth)
            better = beam_value > value[stuck]
            plan = self._widen(plan, depth)
            plan[stuck[better]] = self._straight
            plan[stuck[better], :depth] = beam_plan[better]
            value[stuck[better]] = beam_value[better]
        self.plan, self.predicted_min_separation = self._with_return(
            flight, plan, value, picture.intended_course_rad, picture.intended_z, actions
        )

    def act(self, sim: EncounterSimulator) -> np.ndarray:
        index = np.minimum(sim.steps, self.plan.shape[1] - 1)
        action = self.plan[np.arange(sim.num_encounters), index]
        return np.where(sim.steps < self.plan.shape[1], action, self._straight)

    def _widen(self, plan: np.ndarray, width: int) -> np.ndarray:
        """``plan`` padded with straight flight to at least ``width`` steps."""
        return np.pad(plan, ((0, 0), (0, max(0, width - plan.shape[1]))), constant_values=self._straight)

    def _tail_climb(self, actions: ActionSet) -> float:
        return float(actions.climbs_mps[self._straight])

    def _with_return(
        self,
        flight: _Flight,
        plan: np.ndarray,
        value: np.ndarray,
        course_rad: np.ndarray,
        intended_z: np.ndarray,
        actions: ActionSet,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Append to each clear plan the earliest return to the intended course and height that stays clear.

        After a plan's last manoeuvre the ownship holds its heading for h = 0, 1, ... steps (up to
        the look-ahead), then turns back at the largest rate that does not overshoot the intended
        course (and climbs or descends back to the intended height the same way), then flies
        straight; the first h whose whole flight stays clear is kept. Plans with no such h are
        left as they are. Returns the new plans and their values.
        """
        rows = np.nonzero(value >= self.clearance)[0]
        flight, course_rad, intended_z = flight.map(lambda x: x[rows]), course_rad[rows], intended_z[rows]
        turns = np.deg2rad(np.asarray(actions.heading_changes_deg))
        climbs = np.nan_to_num(np.asarray(actions.vertical.speeds_mps if actions.vertical else (0.0,)))
        v_count = actions.vertical_count
        back_steps = _return_steps(
            actions, flight.dt_s, self.horizon_s, np.abs(flight.a["own_z"] - intended_z)
        )
        turn_of, climb_of = np.deg2rad(actions.turns_deg), actions.climbs_mps
        tail_climb = self._tail_climb(actions)
        own = plan[rows]
        turning = own != self._straight
        last_turn = np.where(turning.any(axis=1), own.shape[1] - np.argmax(turning[:, ::-1], axis=1), 0)
        start = np.full(len(rows), -1)
        back = np.full((len(rows), back_steps), self._straight)
        returned = np.zeros(len(rows))
        prefix = np.full(len(rows), np.inf)
        for t in range(own.shape[1] + math.ceil(self.horizon_s / flight.dt_s) + 1):
            trying = np.nonzero((t >= last_turn) & (start < 0))[0]
            if len(trying):
                trial = flight.map(lambda x, trying=trying: x[trying])
                low = prefix[trying]
                for r in range(back_steps):
                    offset = wrap_angle_rad(velocity_heading_rad(trial.a["own_vel"]) - course_rad[trying])
                    miss = np.abs(offset[:, None] + turns[None, :]) + 1e-9 * np.abs(turns)[None, :]
                    height = trial.a["own_z"] - intended_z[trying]
                    high = (
                        np.abs(height[:, None] + climbs[None, :] * flight.dt_s)
                        + 1e-9 * np.abs(climbs)[None, :]
                    )
                    back[trying, r] = np.argmin(miss, axis=1) * v_count + np.argmin(high, axis=1)
                    low = np.minimum(low, trial.step(turn_of[back[trying, r]], climb_of[back[trying, r]]))
                low = np.minimum(low, trial.straight_tail(tail_climb))
                found = trying[low >= self.clearance]
                start[found], returned[found] = t, low[low >= self.clearance]
            if (start >= 0).all():
                break
            action = own[:, t] if t < own.shape[1] else np.full(len(rows), self._straight)
            prefix = np.minimum(prefix, flight.step(turn_of[action], climb_of[action]))
        found = np.nonzero(start >= 0)[0]
        plan = self._widen(plan, int(start.max(initial=0)) + back_steps)
        columns = start[found, None] + np.arange(back_steps)[None, :]
        plan[rows[found, None], columns] = back[found]
        value = value.copy()
        value[rows[found]] = returned[found]
        return plan, value

    def _family(self, flight: _Flight, actions: ActionSet) -> tuple[np.ndarray, np.ndarray]:
        """Best plan (N, L) of "hold action a for m steps, then straight" and its minimum separation (N,)."""
        candidates, holds = hold_candidates(actions, flight.dt_s, self.horizon_s)
        value = hold_values(
            PlanState(**flight.a), actions, holds, self._tail_climb(actions), flight.dt_s, flight.volume
        )
        pick = pick_hold(value, candidates, self.clearance)
        length = max(m for *_, m in candidates)
        table = np.full((len(candidates), length), self._straight, dtype=np.int64)
        for c, (_, a, m) in enumerate(candidates):
            table[c, :m] = a
        return table[pick], value[np.arange(len(value)), pick]

    def _beam(self, flight: _Flight, actions: ActionSet, depth: int) -> tuple[np.ndarray, np.ndarray]:
        """Beam search over action sequences of length ``depth``; best plan (n, depth) and its value."""
        n, b, na = len(flight.a["own_pos"]), self.beam_width, actions.size
        turn, climb = np.deg2rad(actions.turns_deg), actions.climbs_mps
        tail_climb = self._tail_climb(actions)

        def expand(x: np.ndarray) -> np.ndarray:  # (n, B, ...) -> (n, B, A, ...)
            return np.repeat(x[:, :, None], na, axis=2)

        nodes = flight.map(lambda x: np.repeat(x[:, None], b, axis=1))
        prefix = np.full((n, b), -np.inf)
        prefix[:, 0] = np.inf  # only the root is alive at first
        history = np.full((n, b, depth), self._straight, dtype=np.int64)
        best_value = np.full(n, -np.inf)
        best_plan = np.full((n, depth), self._straight, dtype=np.int64)
        rows = np.arange(n)[:, None]
        for d in range(depth):
            children = nodes.map(expand)
            moved = children.step(np.broadcast_to(turn, (n, b, na)), np.broadcast_to(climb, (n, b, na)))
            child_prefix = np.minimum(expand(prefix), moved)
            child_value = np.minimum(child_prefix, children.straight_tail(tail_climb)).reshape(n, b * na)
            top = np.argsort(-child_value, axis=1, kind="stable")[:, :b]
            parent, action = top // na, top % na
            history = history[rows, parent]
            history[:, :, d] = action
            winner = child_value[rows[:, 0], top[:, 0]]
            improved = winner > best_value
            best_value[improved] = winner[improved]
            best_plan[improved] = history[improved, 0]
            nodes = children.map(lambda x, top=top: x.reshape(n, b * na, *x.shape[3:])[rows, top])
            prefix = child_prefix.reshape(n, b * na)[rows, top]
        return best_plan, best_value


def _return_steps(actions: ActionSet, dt_s: float, horizon_s: float, height_offset_m: np.ndarray) -> int:
    """Steps a turn back to the course (and height) is flown before straight flight: a half turn at
    the largest rate, and with vertical actions the largest height offset and the look-ahead."""
    turns = np.deg2rad(np.asarray(actions.heading_changes_deg))
    climbs = np.nan_to_num(np.asarray(actions.vertical.speeds_mps if actions.vertical else (0.0,)))
    max_turn, max_climb = np.abs(turns).max(), np.abs(climbs).max()
    steps = math.ceil(math.pi / max_turn) + 1 if max_turn > 0 else 1
    if max_climb > 0:
        steps = max(steps, math.ceil(height_offset_m.max(initial=0.0) / (max_climb * dt_s)) + 2)
        steps = max(steps, math.ceil(horizon_s / dt_s))
    return steps


def hold_candidates(
    actions: ActionSet, dt_s: float, horizon_s: float
) -> tuple[list[tuple[tuple[float, int, bool, float], int, int]], np.ndarray]:
    """The plans "hold action a for m steps, then straight", in the columns of ``hold_values``.

    Each is (preference key, action, m): the key orders them by total manoeuvre (degrees of
    heading change, plus ``CLIMB_COST_DEG_PER_M`` per metre of height change), then fewer steps,
    right before left, descending before climbing. Also the holds per action: up to a full turn,
    and at least the look-ahead for a climbing or descending action.
    """
    straight = actions.no_turn_index
    climbs = np.nan_to_num(actions.climbs_mps)
    holds = np.zeros(actions.size, dtype=np.int64)
    candidates = [((0.0, 0, False, 0.0), straight, 0)]
    for a, change in enumerate(actions.turns_deg):
        if a == straight:
            continue
        turns_for = math.ceil(360.0 / abs(change)) if change else 0
        holds[a] = max(turns_for, math.ceil(horizon_s / dt_s) if climbs[a] else 0)
        for m in range(1, holds[a] + 1):
            cost = abs(change) * m + OracleController.CLIMB_COST_DEG_PER_M * abs(climbs[a]) * dt_s * m
            candidates.append(((cost, m, bool(change < 0), float(climbs[a])), a, m))
    return candidates, holds


def pick_hold(value: np.ndarray, candidates: list, clearance: float) -> np.ndarray:
    """Column (N,) of the most preferred plan whose minimum separation keeps ``clearance``; where
    none does, of the largest minimum separation."""
    order = np.array(sorted(range(len(candidates)), key=lambda c: candidates[c][0]))
    clear = value[:, order] >= clearance
    return np.where(clear.any(axis=1), order[np.argmax(clear, axis=1)], np.argmax(value, axis=1))


def first_action_values(value: np.ndarray, candidates: list, size: int) -> np.ndarray:
    """Per action (N, size), the largest minimum separation of the plans of ``value`` that start
    with it (-inf for an action no plan starts with)."""
    first = np.array([c[1] for c in candidates])
    out = np.full((len(value), size), -np.inf)
    for a in np.unique(first):
        out[:, a] = value[:, first == a].max(axis=1)
    return out


class ReplanningOracle:
    """The oracle planning afresh from the current state at every step, with a wider clearance.

    Its first planned action is what it flies, so it can label any state, including the ones a
    learner reaches by its own mistakes (the teacher of ``sim.train.imitation``). Planning for a
    clearance above the protected volume (``clearance``, in its units; 1.6 is 80 m for the paper's
    50 m) leaves a margin for a learner's errors; where no plan keeps it, the oracle's fall-back
    (the plan of largest minimum separation) applies.
    """

    name = "oracle-replanning"

    def __init__(self, clearance: float = 1.6, horizon_s: float = 60.0, beam_width: int = 16) -> None:
        self.planner = OracleController(horizon_s, beam_width, clearance)

    def reset(self, sim: EncounterSimulator) -> None:
        pass

    def actions_for(self, situation: Situation) -> np.ndarray:
        """The first planned action (N,) of every encounter of the situation."""
        if len(situation.picture.own_position) == 0:
            return np.zeros(0, dtype=np.int64)
        return self._decide(situation)

    def _decide(self, situation: Situation) -> np.ndarray:
        self.planner.plan_from(situation)
        return self.planner.plan[:, 0].copy()

    def act(self, sim: EncounterSimulator) -> np.ndarray:
        action = np.full(sim.num_encounters, sim.actions.no_turn_index, dtype=np.int64)
        live = np.nonzero(~sim.done)[0]
        action[live] = self.actions_for(Situation.of(sim, live))
        return action


class TeacherOracle(ReplanningOracle):
    """The replanning oracle's decision without its beam search, compiled: the teacher of the 3-D policies.

    From the state it is shown: every plan "hold an action for m steps, then fly straight" scored by
    its exact minimum separation over the future (:func:`sim.planning.hold_values`, the oracle's
    first search), the most preferred plan that keeps ``clearance`` taken, or, where none does,
    the one of largest minimum separation; when that is straight flight, the first step of the turn
    back to the intended course and height (:func:`sim.planning.return_values`) if the whole return
    keeps ``clearance``. Where a hold keeps clear this is the replanning oracle's first action; it
    leaves out the oracle's beam search over arbitrary sequences, which only runs where none does.
    """

    name = "oracle-teacher"

    def __init__(self, clearance: float = 1.6, horizon_s: float = 60.0) -> None:
        self.clearance = clearance
        self.horizon_s = horizon_s

    def _decide(self, situation: Situation) -> np.ndarray:
        return self.decide(situation)[0]

    def decide(self, situation: Situation) -> tuple[np.ndarray, np.ndarray]:
        """Its action (N,) and, per first action, the minimum separation of the best plan starting
        with it (N, actions: :func:`first_action_values`)."""
        picture, actions, dt_s = situation.picture, situation.actions, situation.dt_s
        n = len(picture.own_position)
        flight = _flight_of(situation)
        candidates, value = _hold_plans(situation, flight, self.horizon_s)
        by_action = first_action_values(value, candidates, actions.size)
        pick = pick_hold(value, candidates, self.clearance)
        action = np.array([candidates[c][1] for c in range(len(candidates))])[pick]
        straight = np.nonzero((pick == 0) & (value[np.arange(n), 0] >= self.clearance))[0]
        if len(straight):
            rows = flight.map(lambda x: x[straight])
            state = PlanState(
                **rows.a,
                course=picture.intended_course_rad[straight],
                intended_z=picture.intended_z[straight],
            )
            steps = _return_steps(actions, dt_s, self.horizon_s, np.abs(rows.a["own_z"] - state.intended_z))
            back, first = return_values(
                state, actions, steps, _tail_climb(actions), dt_s, situation.protection
            )
            action[straight] = np.where(back >= self.clearance, first, action[straight])
        return action, by_action


class PolicyController:
    """A trained policy flying greedily; refuses a simulator it was not trained for."""

    name = "policy"

    def __init__(self, policy: Policy, label: str = "policy") -> None:
        self.policy = policy
        self.label = label

    @property
    def actions(self) -> ActionSet:
        """The action set the policy was trained with (the evaluation's default)."""
        return self.policy.actions

    def reset(self, sim: EncounterSimulator) -> None:
        meta = self.policy.metadata
        if not math.isclose(meta.dt_s, sim.scenario.dt_s, rel_tol=1e-9):
            raise ControllerError(
                f"{self.label} decides every {meta.dt_s:g} s but the scenario steps every "
                f"{sim.scenario.dt_s:g} s"
            )
        if meta.actions.heading_changes_deg != sim.actions.heading_changes_deg:
            raise ControllerError(
                f"{self.label} was trained with heading changes {list(meta.actions.heading_changes_deg)} deg "
                f"but the evaluation flies {list(sim.actions.heading_changes_deg)} deg"
            )
        if meta.actions.vertical != sim.actions.vertical:
            raise ControllerError(
                f"{self.label} was trained with vertical actions {meta.actions.vertical} "
                f"but the evaluation flies {sim.actions.vertical}"
            )

    def act(self, sim: EncounterSimulator) -> np.ndarray:
        action = np.full(sim.num_encounters, sim.actions.no_turn_index, dtype=np.int64)
        live = np.nonzero(~sim.done)[0]
        if len(live):
            action[live] = self.policy.act(
                build_observation(self.policy.observation, sim.picture().take(live))
            )
        return action


class ServiceController:
    """A trained policy flown as ``daa-service`` flies it: consulted only while a threat is HIGH.

    The service's alerting (:class:`~daa_service.alerting.CpaDetector` and the HIGH threshold of
    :class:`~daa_service.alerting.Alerter`, as ``alert_defaults`` derives it from the protected
    volume; hold and horizon from the service's defaults) and its engagement
    (:mod:`daa_service.engagement`), for a batch: a threat level rises at once, is kept within its
    threshold's keep limit and falls after ``hold_s`` without it; engaged at the first HIGH; while
    engaged the policy decides whenever a threat is HIGH (on the vertically close intruders), and
    heading and height are held otherwise; released once nothing has been HIGH for ``hold_s`` and
    the intended course is clear of every vertically close intruder over the horizon (``resume``),
    after which the ownship turns back to its course and height as the autopilot's mission would.
    The envelope monitor's fallback to the heading-bands resolver is not modelled, nor the
    service's steering while holding (towards the resume course through clear courses), its check of
    the turn onto the resume course and its hold limit: here the heading is held until release. The network
    runs only on the rows that are engaged with a HIGH threat.
    """

    name = "service"

    def __init__(
        self,
        policy: Policy,
        label: str = "service",
        high_time_s: float | None = None,
        high_distance_m: float | None = None,
        high_vertical_m: float | None = None,
    ) -> None:
        """``high_time_s``, ``high_distance_m`` and ``high_vertical_m`` replace the service's HIGH
        threshold (to study it)."""
        self.policy = PolicyController(policy, label)
        defaults = ServiceSettings.model_fields
        self.high_time_s = high_time_s
        self.high_distance_m = high_distance_m
        self.high_vertical_m = high_vertical_m
        self.horizon_s = defaults["horizon_s"].default
        self.hold_s = defaults["hold_s"].default

    @property
    def actions(self) -> ActionSet:
        return self.policy.actions

    def reset(self, sim: EncounterSimulator) -> None:
        self.policy.reset(sim)
        alerting = alert_defaults(sim.protection)
        self.detector = CpaDetector(self.horizon_s, alerting.vertical_m)
        self.high = Threshold(
            self.high_time_s or alerting.high_time_s,
            self.high_distance_m or alerting.high_distance_m,
            self.high_vertical_m or alerting.high_vertical_m,
            alerting.high_range_m,
            alerting.high_keep_vertical_for(self.high_vertical_m),
        )
        self._high_levels = StackedThresholds(((ThreatLevel.HIGH, self.high),))
        n, k = sim.present.shape
        self.level = np.zeros((n, k), dtype=np.int64)  # held threat level of each intruder
        self.since = np.zeros((n, k))  # when it last changed
        self.engaged = np.zeros(n, dtype=bool)
        self.clear_since = np.full(n, np.nan)  # first step of the current run without HIGH
        actions = sim.actions
        self.preference = _preference_order(actions)
        self.turn_rad, self.climb_mps = np.deg2rad(actions.turns_deg), np.nan_to_num(actions.climbs_mps)
        self.hold_action = int(
            np.flatnonzero((actions.turns_deg == 0) & (np.nan_to_num(actions.climbs_mps) == 0))[0]
        )

    def act(self, sim: EncounterSimulator) -> np.ndarray:
        picture = sim.picture()
        now = sim.steps * sim.scenario.dt_s
        rel_xy = picture.intruder_position - picture.own_position[:, None, :]
        rel_z = picture.intruder_vertical[..., 0] - picture.own_vertical[:, None, 0]
        rel_vz = picture.intruder_vertical[..., 1] - picture.own_vertical[:, None, 1]
        detection = self.detector.detect(
            Projection(
                keys=[],
                position=rel_xy,
                velocity=picture.intruder_velocity,
                relative_velocity=picture.intruder_velocity - picture.own_velocity[:, None, :],
                altitude_delta_m=rel_z,
                vertical_rate_delta_mps=rel_vz,
                age_s=np.zeros_like(rel_z),
            )
        )
        high_now = self._update_levels(detection, picture.present, now)
        close = picture.present & detection.vertically_close
        self._update_engagement(high_now, now, picture, close)
        action = np.full(sim.num_encounters, self.hold_action, dtype=np.int64)
        idle = ~self.engaged
        if idle.any():  # the mission: back to the intended course and height
            action[idle] = _mission_actions(
                np.ascontiguousarray(picture.own_velocity), sim.intended_course_rad, sim.own_vertical[:, 0],
                sim.intended_z, self.turn_rad, self.climb_mps, sim.scenario.dt_s,
                *sim.actions.altitude_limits_m, self.preference, np.flatnonzero(idle),
            )  # fmt: skip
        deciding = np.flatnonzero(self.engaged & high_now)
        if len(deciding):
            shown = dataclasses.replace(picture, present=close).take(deciding)
            policy = self.policy.policy
            action[deciding] = policy.act(build_observation(policy.observation, shown))
        return action

    def _update_levels(self, detection, present: np.ndarray, now: np.ndarray) -> np.ndarray:
        """The held HIGH-or-not level of every intruder (``Alerter.update``); whether any is HIGH."""
        held = np.where(present, self.level, ThreatLevel.NONE)  # a track not seen before starts at NONE
        raw = np.where(present, self._high_levels.levels(detection, held), ThreatLevel.NONE)
        since = np.where(present, self.since, now[:, None])
        change = (raw >= held) | (now[:, None] - since >= self.hold_s)
        self.level = np.where(change, raw, held)
        self.since = np.where(change, now[:, None], since)
        return (self.level == ThreatLevel.HIGH).any(axis=1)

    def _update_engagement(
        self, high: np.ndarray, now: np.ndarray, picture: TrafficPicture, close: np.ndarray
    ) -> None:
        """:meth:`Engagement.update` for the batch (``resume_clear`` as the service's resume check)."""
        calm = self.engaged & ~high
        self.clear_since = np.where(calm, np.where(np.isnan(self.clear_since), now, self.clear_since), np.nan)
        due = calm & (now - self.clear_since >= self.hold_s)
        release = due.copy()
        if due.any():  # the resume check, on the rows that are due
            rows = np.flatnonzero(due)
            own_velocity = picture.own_velocity[rows]
            speed = np.hypot(own_velocity[:, 0], own_velocity[:, 1])
            resume_velocity = speed[:, None] * heading_to_unit(picture.intended_course_rad[rows])
            _, miss = closest_approach(
                picture.intruder_position[rows] - picture.own_position[rows, None, :],
                picture.intruder_velocity[rows] - resume_velocity[:, None, :],
                self.horizon_s,
            )
            release[rows] = np.all((miss > self.high.distance_m) | ~close[rows], axis=1)
        self.engaged = (self.engaged | high) & ~release
        self.clear_since[release] = np.nan


def make_controller(name: str, policy: Policy | str | Path | None = None) -> Controller:
    """A controller by name; ``policy`` (a loaded policy or its directory) is needed for ``policy``."""
    if name == "policy":
        if policy is None:
            raise ControllerError("the policy controller needs a policy (--policy DIR)")
        if isinstance(policy, Policy):
            return PolicyController(policy)
        return PolicyController(load_policy(policy), label=f"policy {policy}")
    if name == "service":
        if policy is None:
            raise ControllerError("the service controller needs a policy (--policy DIR)")
        return ServiceController(policy if isinstance(policy, Policy) else load_policy(policy))
    if name == "straight":
        return StraightController()
    if name == "geometric":
        return GeometricController()
    if name == "oracle":
        return OracleController()
    if name == "oracle-replanning":
        return ReplanningOracle()
    if name == "oracle-teacher":
        return TeacherOracle()
    if name == "ap-avoidance":
        return ApAvoidanceController()
    raise ControllerError(f"unknown controller {name!r} (choose from {', '.join(CONTROLLER_NAMES)})")
