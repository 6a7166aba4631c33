"""The oracle of encounter-model flights: it knows the intruder's whole trajectory.

The project's ``oracle`` plans against intruders flying straight; a model intruder turns, speeds
up and climbs, so here the oracle plans once, at the start, against the trajectory itself. Its
plans are the family "turn by one action for m steps, then hold the heading" (m from 0 up to
``max_turn_steps``), each flown exactly as the simulator flies the ownship and judged on every
one-second segment against the protected volume (horizontal radius and vertical half-height, the
ownship level). It flies the clear plan with the least total heading change (then the fewest
turning steps, then right before left); when no plan is clear, the one whose closest approach,
in units of the volume, is largest. It is an upper bound on what a horizontal manoeuvre of that
family achieves with perfect knowledge, not on every manoeuvre.
"""

from __future__ import annotations

import numpy as np

from daa_service.core.geometry import velocity_heading_rad
from sim.encounter_model.flight import segment_inside

_CHUNK = 128
"""Encounters planned together (bounds the memory of the plans' tracks)."""


class TrajectoryOracle:
    """Plans with the intruders' true future trajectories (see the module docstring)."""

    name = "oracle"

    def __init__(self, max_turn_steps: int = 18) -> None:
        self.max_turn_steps = max_turn_steps
        self.plan = np.zeros((0, 0), dtype=np.int64)
        self._step = 0

    def reset(self, sim) -> None:
        future = sim.future_traffic()  # (n, T + 1, 3) true intruder positions from now on
        picture = sim.picture()
        n, horizon = future.shape[0], future.shape[1] - 1
        self.plan = np.full((n, horizon + 1), sim.actions.no_turn_index, dtype=np.int64)
        for first in range(0, n, _CHUNK):
            rows = slice(first, first + _CHUNK)
            self.plan[rows] = self._plan(
                picture.take(rows), future[rows], sim.own_altitude_m[rows], sim.volume, sim.actions,
                sim.scenario.dt_s,
            )  # fmt: skip
        self._step = 0

    def _plan(self, picture, future, own_z, volume, actions, dt_s) -> np.ndarray:
        n, horizon = future.shape[0], future.shape[1] - 1
        turns = np.deg2rad(np.asarray(actions.heading_changes_deg, dtype=np.float64))
        straight = actions.no_turn_index
        turning_actions = [a for a in range(len(turns)) if a != straight]
        steps = np.arange(1, self.max_turn_steps + 1)
        action = np.array(
            [straight, *np.repeat(turning_actions, len(steps))]
        )  # plan p turns by action[p] ...
        hold = np.array([0, *np.tile(steps, len(turning_actions))])  # ... for hold[p] steps
        t = np.arange(horizon)
        heading0 = velocity_heading_rad(picture.own_velocity)
        speed = np.hypot(picture.own_velocity[:, 0], picture.own_velocity[:, 1])
        turned = turns[action][:, None] * np.minimum(t[None, :] + 1, hold[:, None])  # (P, T)
        heading = heading0[:, None, None] + turned[None]  # (n, P, T)
        step_xy = speed[:, None, None, None] * dt_s * np.stack([np.sin(heading), np.cos(heading)], axis=-1)
        own = picture.own_position[:, None, None, :] + np.concatenate(
            [np.zeros((n, len(action), 1, 2)), np.cumsum(step_xy, axis=2)], axis=2
        )  # (n, P, T + 1, 2)
        rel_xy = future[:, None, :, :2] - own
        rel_z = np.broadcast_to((future[..., 2] - own_z[:, None])[:, None, :], rel_xy.shape[:-1])
        inside = segment_inside(
            rel_xy[:, :, :-1], rel_xy[:, :, 1:], rel_z[..., :-1], rel_z[..., 1:],
            volume.horizontal_m, volume.half_height_m,
        ).any(axis=2)  # fmt: skip
        scaled = np.maximum(
            np.hypot(rel_xy[..., 0], rel_xy[..., 1]) / volume.horizontal_m,
            np.abs(rel_z) / volume.half_height_m,
        ).min(axis=2)  # (n, P): closest approach in units of the volume, at the steps
        cost = np.abs(turns[action]) * hold
        order = np.lexsort((-np.sign(turns[action]), hold, cost))  # preferred plans first
        clear = ~inside[:, order]
        chosen = np.where(clear.any(axis=1), order[np.argmax(clear, axis=1)], np.argmax(scaled, axis=1))
        plan = np.full((n, horizon + 1), straight, dtype=np.int64)
        plan[:, :-1] = np.where(t[None, :] < hold[chosen][:, None], action[chosen][:, None], straight)
        return plan

    def act(self, sim) -> np.ndarray:
        column = min(self._step, self.plan.shape[1] - 1)
        self._step += 1
        return self.plan[:, column]
