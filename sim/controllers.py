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
       every action and every m from 0 up to a full 360° turn;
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
``ap-avoidance``
    ArduPilot AP_Avoidance's documented behaviour, copter defaults (:mod:`sim.ap_avoidance`).
``policy``
    A trained policy: observations from its own spec, batched greedy inference. It refuses a
    simulator whose time step or action set differs from the policy's.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Protocol

import numpy as np

from daa_service.core.actions import ActionSet
from daa_service.core.geometry import closest_approach, rotate_clockwise, velocity_heading_rad, wrap_angle_rad
from daa_service.core.observation import TrafficPicture
from daa_service.policy import Policy, load_policy
from sim.ap_avoidance import ApAvoidanceController
from sim.simulator import EncounterSimulator

CONTROLLER_NAMES = ("policy", "straight", "geometric", "oracle", "oracle-replanning", "ap-avoidance")
_DISTANCE_TIE_M = 1e-3
_ANGLE_TIE_RAD = 1e-9


class ControllerError(ValueError):
    """A controller that cannot fly this evaluation; the message is meant for the user."""


class Controller(Protocol):
    name: str

    def reset(self, sim: EncounterSimulator) -> None:
        """Prepare for the encounters just loaded into every slot of ``sim``."""

    def act(self, sim: EncounterSimulator) -> np.ndarray:
        """Action indices (N,) for the current state of every slot."""


def _preference_order(actions: ActionSet) -> np.ndarray:
    """Action indices from most to least preferred on a tie: smallest turn, then right turn first."""
    changes = actions.heading_changes_deg
    return np.array(sorted(range(actions.size), key=lambda i: (abs(changes[i]), -changes[i])))


def _first_preferred(candidates: np.ndarray, order: np.ndarray) -> np.ndarray:
    """For each row of the boolean (N, A) ``candidates``, the most preferred candidate action."""
    return order[np.argmax(candidates[:, order], axis=1)]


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

    def reset(self, sim: EncounterSimulator) -> None:
        pass

    def act(self, sim: EncounterSimulator) -> np.ndarray:
        return np.full(sim.num_encounters, sim.actions.no_turn_index, dtype=np.int64)


class GeometricController:
    """Closest-approach look-ahead on the same action set (see the module docstring)."""

    name = "geometric"

    def __init__(self, horizon_s: float = 30.0, separation_m: float | None = None) -> None:
        """``separation_m`` defaults to twice the scenario's collision distance."""
        self.horizon_s = horizon_s
        self.separation_m = separation_m

    def reset(self, sim: EncounterSimulator) -> None:
        pass

    def act(self, sim: EncounterSimulator) -> np.ndarray:
        own_pos, own_vel, intr_pos, intr_vel = _own_state(sim)
        turn = np.deg2rad(np.asarray(sim.actions.heading_changes_deg))  # (A,)
        velocity = rotate_clockwise(own_vel[:, None, :], turn[None, :])  # (N, A, 2)
        rel_pos = (intr_pos - own_pos[:, None, :])[:, None]  # (N, 1, K, 2)
        rel_vel = intr_vel[:, None] - velocity[:, :, None]  # (N, A, K, 2)
        _, miss = closest_approach(rel_pos, rel_vel, self.horizon_s)
        miss = np.sort(np.where(sim.present[:, None, :], miss, np.inf), axis=2)  # (N, A, K) nearest first

        separation = self.separation_m or 2.0 * sim.scenario.collision_distance_m
        safe = miss[:, :, 0] >= separation
        heading = velocity_heading_rad(own_vel)
        offset = np.abs(wrap_angle_rad(heading[:, None] + turn[None, :] - sim.intended_course_rad[:, None]))
        offset = np.where(safe, offset, np.inf)
        on_course = safe & (offset <= offset.min(axis=1, keepdims=True) + _ANGLE_TIE_RAD)
        widest = np.ones_like(safe)
        for k in range(miss.shape[2]):  # leximin: largest smallest miss, then second smallest, ...
            best = np.where(widest, miss[:, :, k], -np.inf).max(axis=1, keepdims=True)
            widest &= (miss[:, :, k] >= best - _DISTANCE_TIE_M) | np.isinf(best)
        candidates = np.where(safe.any(axis=1, keepdims=True), on_course, widest)
        return _first_preferred(candidates, _preference_order(sim.actions))


def _straight_min_range(rel_pos: np.ndarray, rel_vel: np.ndarray, dt_s: float) -> np.ndarray:
    """Exact minimum over steps k = 1, 2, ... of ``|rel_pos + k dt rel_vel|`` (arrays (..., 2)).

    The squared range is a convex quadratic in k, so its minimum over the integers k >= 1 lies at
    the floor or the ceiling of the continuous minimiser (clipped to 1).
    """
    step = rel_vel * dt_s
    speed_sq = np.sum(step * step, axis=-1)
    with np.errstate(divide="ignore", invalid="ignore"):
        k_star = np.where(speed_sq > 1e-18, -np.sum(rel_pos * step, axis=-1) / speed_sq, 0.0)
    best = np.full(k_star.shape, np.inf)
    for k in (np.floor(k_star), np.ceil(k_star)):
        k = np.maximum(k, 1.0)[..., None]
        miss = rel_pos + k * step
        best = np.minimum(best, np.hypot(miss[..., 0], miss[..., 1]))
    return best


class _Flight:
    """Ownship and intruder states of a set of candidate plans, stepped like the simulator."""

    def __init__(self, own_pos, own_vel, intr_pos, intr_vel, present, dt_s: float) -> None:
        self.own_pos, self.own_vel = own_pos, own_vel  # (..., 2)
        self.intr_pos, self.intr_vel = intr_pos, intr_vel  # (..., K, 2)
        self.present = present  # (..., K)
        self.dt_s = dt_s

    def map(self, transform) -> _Flight:
        """The same flight with ``transform`` applied to every array (to select, repeat, reshape)."""
        arrays = (self.own_pos, self.own_vel, self.intr_pos, self.intr_vel, self.present)
        return _Flight(*(transform(x) for x in arrays), self.dt_s)

    def step(self, turn_rad: np.ndarray) -> np.ndarray:
        """Turn by ``turn_rad`` (...), move one step; return the nearest range (...) after the move."""
        self.own_vel = rotate_clockwise(self.own_vel, turn_rad)
        self.own_pos = self.own_pos + self.dt_s * self.own_vel
        self.intr_pos = self.intr_pos + self.dt_s * self.intr_vel
        delta = self.intr_pos - self.own_pos[..., None, :]
        return np.where(self.present, np.hypot(delta[..., 0], delta[..., 1]), np.inf).min(axis=-1)

    def straight_tail(self) -> np.ndarray:
        """The nearest range (...) over the whole future if the ownship now flies straight for ever."""
        rel_pos = self.intr_pos - self.own_pos[..., None, :]
        rel_vel = self.intr_vel - self.own_vel[..., None, :]
        tail = _straight_min_range(rel_pos, rel_vel, self.dt_s)
        return np.where(self.present, tail, np.inf).min(axis=-1)


class OracleController:
    """Plans with perfect knowledge of the intruders' straight-line futures (see the module docstring)."""

    name = "oracle"

    def __init__(
        self, horizon_s: float = 60.0, beam_width: int = 16, clearance_m: float | None = None
    ) -> None:
        """``clearance_m``: the range a plan must keep to count as clear (default: the collision distance)."""
        self.horizon_s = horizon_s
        self.beam_width = beam_width
        self.clearance_m = clearance_m
        self.plan = np.zeros((0, 0), dtype=np.int64)
        self.predicted_min_separation_m = np.zeros(0)
        self._straight = 0

    def reset(self, sim: EncounterSimulator) -> None:
        self.plan_from(sim.picture(), sim.actions, sim.scenario.dt_s, sim.scenario.collision_distance_m)

    def plan_from(self, picture: TrafficPicture, actions: ActionSet, dt_s: float, collision_m: float) -> None:
        """Plan every encounter of ``picture`` from its current state (``self.plan``, row per encounter)."""
        flight = _Flight(
            picture.own_position,
            picture.own_velocity,
            picture.intruder_position,
            picture.intruder_velocity,
            picture.present,
            dt_s,
        )
        clear_m = collision_m if self.clearance_m is None else self.clearance_m
        self._straight = actions.no_turn_index
        plan, value = self._family(flight, actions, clear_m)
        stuck = np.nonzero(value < clear_m)[0]
        if len(stuck):
            depth = max(1, math.ceil(self.horizon_s / flight.dt_s))
            beam_plan, beam_value = self._beam(flight.map(lambda x: x[stuck]), actions, depth)
            better = beam_value > value[stuck]
            plan = self._widen(plan, depth)
            plan[stuck[better]] = self._straight
            plan[stuck[better], :depth] = beam_plan[better]
            value[stuck[better]] = beam_value[better]
        self.plan, self.predicted_min_separation_m = self._with_return(
            flight, plan, value, picture.intended_course_rad, actions, clear_m
        )

    def act(self, sim: EncounterSimulator) -> np.ndarray:
        index = np.minimum(sim.steps, self.plan.shape[1] - 1)
        action = self.plan[np.arange(sim.num_encounters), index]
        return np.where(sim.steps < self.plan.shape[1], action, self._straight)

    def _widen(self, plan: np.ndarray, width: int) -> np.ndarray:
        """``plan`` padded with straight flight to at least ``width`` steps."""
        return np.pad(plan, ((0, 0), (0, max(0, width - plan.shape[1]))), constant_values=self._straight)

    def _with_return(
        self,
        flight: _Flight,
        plan: np.ndarray,
        value: np.ndarray,
        course_rad: np.ndarray,
        actions: ActionSet,
        clear_m: float,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Append to each clear plan the earliest turn back to the intended course that stays clear.

        After a plan's last turn the ownship holds its heading for h = 0, 1, ... steps (up to the
        look-ahead), then turns back at the largest rate that does not overshoot the intended
        course, then flies straight; the first h whose whole flight stays clear is kept. Plans
        with no such h are left as they are. Returns the new plans and their values.
        """
        rows = np.nonzero(value >= clear_m)[0]
        flight, course_rad = flight.map(lambda x: x[rows]), course_rad[rows]
        turn = np.deg2rad(np.asarray(actions.heading_changes_deg))
        back_steps = math.ceil(math.pi / np.abs(turn).max()) + 1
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
                    offset = wrap_angle_rad(velocity_heading_rad(trial.own_vel) - course_rad[trying])
                    miss = np.abs(offset[:, None] + turn[None, :]) + 1e-9 * np.abs(turn)[None, :]
                    back[trying, r] = np.argmin(miss, axis=1)
                    low = np.minimum(low, trial.step(turn[back[trying, r]]))
                low = np.minimum(low, trial.straight_tail())
                found = trying[low >= clear_m]
                start[found], returned[found] = t, low[low >= clear_m]
            if (start >= 0).all():
                break
            action = own[:, t] if t < own.shape[1] else np.full(len(rows), self._straight)
            prefix = np.minimum(prefix, flight.step(turn[action]))
        found = np.nonzero(start >= 0)[0]
        plan = self._widen(plan, int(start.max(initial=0)) + back_steps)
        columns = start[found, None] + np.arange(back_steps)[None, :]
        plan[rows[found, None], columns] = back[found]
        value = value.copy()
        value[rows[found]] = returned[found]
        return plan, value

    def _family(self, flight: _Flight, actions: ActionSet, clear_m: float) -> tuple[np.ndarray, np.ndarray]:
        """Best plan (N, L) of "hold action a for m steps, then straight" and its minimum range (N,)."""
        n = len(flight.own_pos)
        candidates: list[tuple[float, int, bool, int, int]] = [(0.0, 0, False, self._straight, 0)]
        values = [flight.straight_tail()]
        for a, change in enumerate(actions.heading_changes_deg):
            if a == self._straight:
                continue
            turning = _Flight(
                flight.own_pos, flight.own_vel, flight.intr_pos, flight.intr_vel, flight.present, flight.dt_s
            )
            prefix = np.full(n, np.inf)
            for m in range(1, math.ceil(360.0 / abs(change)) + 1):
                prefix = np.minimum(prefix, turning.step(np.full(n, math.radians(change))))
                values.append(np.minimum(prefix, turning.straight_tail()))
                candidates.append((abs(change) * m, m, change < 0, a, m))
        value = np.stack(values, axis=1)  # (N, C)
        order = sorted(range(len(candidates)), key=lambda c: candidates[c][:3])
        clear = value[:, order] >= clear_m
        pick = np.where(
            clear.any(axis=1), np.array(order)[np.argmax(clear, axis=1)], np.argmax(value, axis=1)
        )
        length = max(m for *_, m in candidates)
        table = np.full((len(candidates), length), self._straight, dtype=np.int64)
        for c, (*_, a, m) in enumerate(candidates):
            table[c, :m] = a
        return table[pick], value[np.arange(n), pick]

    def _beam(self, flight: _Flight, actions: ActionSet, depth: int) -> tuple[np.ndarray, np.ndarray]:
        """Beam search over action sequences of length ``depth``; best plan (n, depth) and its value."""
        n, b, na = len(flight.own_pos), self.beam_width, actions.size
        turn = np.deg2rad(np.asarray(actions.heading_changes_deg))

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
            child_prefix = np.minimum(expand(prefix), children.step(np.broadcast_to(turn, (n, b, na))))
            child_value = np.minimum(child_prefix, children.straight_tail()).reshape(n, b * na)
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


class ReplanningOracle:
    """The oracle planning afresh from the current state at every step, with a wider clearance.

    Its first planned action is what it flies, so it can label any state, including the ones a
    learner reaches by its own mistakes (the teacher of ``sim.train.imitation``). Planning for a
    ``clearance_m`` above the collision distance leaves a margin for a learner's errors; where no
    plan keeps it, the oracle's fall-back (the plan of largest minimum range) applies.
    """

    name = "oracle-replanning"

    def __init__(self, clearance_m: float = 80.0, horizon_s: float = 60.0, beam_width: int = 16) -> None:
        self.planner = OracleController(horizon_s, beam_width, clearance_m)

    def reset(self, sim: EncounterSimulator) -> None:
        pass

    def actions_for(self, picture: TrafficPicture, actions: ActionSet, dt_s: float) -> np.ndarray:
        """The first planned action (N,) of every encounter of ``picture``."""
        if len(picture.own_position) == 0:
            return np.zeros(0, dtype=np.int64)
        self.planner.plan_from(picture, actions, dt_s, self.planner.clearance_m)
        return self.planner.plan[:, 0].copy()

    def act(self, sim: EncounterSimulator) -> np.ndarray:
        action = np.full(sim.num_encounters, sim.actions.no_turn_index, dtype=np.int64)
        live = np.nonzero(~sim.done)[0]
        action[live] = self.actions_for(sim.picture().take(live), sim.actions, sim.scenario.dt_s)
        return action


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
        if tuple(meta.actions.heading_changes_deg) != tuple(sim.actions.heading_changes_deg):
            raise ControllerError(
                f"{self.label} was trained with heading changes {list(meta.actions.heading_changes_deg)} deg "
                f"but the evaluation flies {list(sim.actions.heading_changes_deg)} deg"
            )

    def act(self, sim: EncounterSimulator) -> np.ndarray:
        action = np.full(sim.num_encounters, sim.actions.no_turn_index, dtype=np.int64)
        live = np.nonzero(~sim.done)[0]
        if len(live):
            observation = self.policy.observation.build(sim.picture())
            action[live] = self.policy.act(observation[live])
        return action


def make_controller(name: str, policy: Policy | str | Path | None = None) -> Controller:
    """A controller by name; ``policy`` (a loaded policy or its directory) is needed for ``policy``."""
    if name == "policy":
        if policy is None:
            raise ControllerError("the policy controller needs a policy (--policy DIR)")
        if isinstance(policy, Policy):
            return PolicyController(policy)
        return PolicyController(load_policy(policy), label=f"policy {policy}")
    if name == "straight":
        return StraightController()
    if name == "geometric":
        return GeometricController()
    if name == "oracle":
        return OracleController()
    if name == "oracle-replanning":
        return ReplanningOracle()
    if name == "ap-avoidance":
        return ApAvoidanceController()
    raise ControllerError(f"unknown controller {name!r} (choose from {', '.join(CONTROLLER_NAMES)})")
