"""The paper's constant-velocity dynamics and episode rules, batched over N encounters.

A state is ``[x, ẋ, y, ẏ]`` (equation 2) and advances as ``x_k = F_cv x_{k-1}`` (equation 1)
with ``F_cv`` of equation 3: positions gain ``T`` times velocity, velocities stay. The ownship's
only control is a heading change applied to its velocity before it moves; intruders fly straight.

``step_encounters`` is the whole step for every encounter in one compiled pass (numba): it is
what makes 10⁷–10⁸ encounter-steps per second possible, and it is plain scalar code, one
encounter at a time, so it reads like the equations.
"""

from __future__ import annotations

import numba
import numpy as np

POS = slice(0, None, 2)
"""(x, y) of a state [x, ẋ, y, ẏ], as a view."""
VEL = slice(1, None, 2)
"""(ẋ, ẏ) of a state [x, ẋ, y, ẏ], as a view."""


def transition_matrix(dt_s: float) -> np.ndarray:
    """``F_cv`` for the time step ``dt_s`` (equation 3)."""
    return np.array(
        [[1.0, dt_s, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, dt_s], [0.0, 0.0, 0.0, 1.0]]
    )


def propagate(states: np.ndarray, dt_s: float) -> np.ndarray:
    """``F_cv x`` for states (..., 4), as a matrix product: the equations' reference form."""
    return np.asarray(states, dtype=np.float64) @ transition_matrix(dt_s).T


def _step_encounters(
    ownship,  # (N, 4) state, updated
    intruders,  # (N, K, 4) states, updated
    present,  # (N, K) bool
    done,  # (N,) bool, updated
    action,  # (N,) int action indices
    turn_rad,  # (A,) heading change of each action
    turn_cos,  # (A,) its cosine
    turn_sin,  # (A,) its sine
    straight_action,  # index of the no-turn action
    dt_s,
    collision_distance_m,
    max_steps,
    area_width_m,
    area_height_m,
    inside_area,  # (N,) bool: the ownship started inside the area
    reward_collision,
    reward_safe,
    reward_step,
    course_cost_per_rad,
    manoeuvre_cost,
    safe_course_tolerance_rad,  # safe also needs |heading - course| <= this (inf: the paper's rule)
    heading_offset_rad,  # (N,) updated: heading minus intended course, wrapped to [-π, π)
    steps,  # (N,) updated
    min_separation_m,  # (N,) updated
    manoeuvres,  # (N,) updated
    heading_deviation_sum_rad,  # (N,) updated
    reward,  # (N,) out
    collision,  # (N,) out
    success,  # (N,) out
    truncated,  # (N,) out
):
    """Turn, move and judge every encounter not yet done; done encounters stay as they are."""
    n, k = present.shape
    for i in numba.prange(n):  # a plain range when compiled without parallel
        reward[i] = 0.0
        collision[i] = False
        success[i] = False
        truncated[i] = False
        if done[i]:
            continue
        a = action[i]
        cos, sin = turn_cos[a], turn_sin[a]
        vx = ownship[i, 1] * cos + ownship[i, 3] * sin  # clockwise rotation of (east, north)
        vy = ownship[i, 3] * cos - ownship[i, 1] * sin
        ownship[i, 0] += dt_s * vx
        ownship[i, 1] = vx
        ownship[i, 2] += dt_s * vy
        ownship[i, 3] = vy

        nearest = np.inf
        all_clear = True
        for j in range(k):
            intruders[i, j, 0] += dt_s * intruders[i, j, 1]
            intruders[i, j, 2] += dt_s * intruders[i, j, 3]
            if not present[i, j]:
                continue
            dx = intruders[i, j, 0] - ownship[i, 0]
            dy = intruders[i, j, 2] - ownship[i, 2]
            distance = np.sqrt(dx * dx + dy * dy)
            nearest = min(nearest, distance)
            opening = dx * (intruders[i, j, 1] - vx) + dy * (intruders[i, j, 3] - vy) > 0.0
            if not (opening and distance > collision_distance_m):
                all_clear = False

        offset = heading_offset_rad[i] + turn_rad[a]
        if offset >= np.pi:
            offset -= 2.0 * np.pi
        elif offset < -np.pi:
            offset += 2.0 * np.pi
        heading_offset_rad[i] = offset
        turned = a != straight_action
        steps[i] += 1
        min_separation_m[i] = min(min_separation_m[i], nearest)
        manoeuvres[i] += turned
        heading_deviation_sum_rad[i] += abs(offset)

        x, y = ownship[i, 0], ownship[i, 2]
        left_area = inside_area[i] and not (0.0 <= x <= area_width_m and 0.0 <= y <= area_height_m)
        if nearest < collision_distance_m:
            collision[i] = True
            reward[i] = reward_collision
        elif all_clear and abs(offset) <= safe_course_tolerance_rad:
            success[i] = True
            reward[i] = reward_safe
        else:
            reward[i] = reward_step - course_cost_per_rad * abs(offset) - manoeuvre_cost * turned
            truncated[i] = steps[i] >= max_steps or left_area
        done[i] = collision[i] or success[i] or truncated[i]


_step_serial = numba.njit(cache=True)(_step_encounters)
_step_parallel = numba.njit(parallel=True, cache=True)(_step_encounters)
PARALLEL_MIN_ENCOUNTERS = 4096
"""Below this batch size one thread is faster than waking a second (and never waits on it)."""


def step_encounters(ownship: np.ndarray, *arrays_and_parameters) -> None:
    """One step of every encounter; see ``_step_encounters`` for the arguments."""
    kernel = _step_parallel if len(ownship) >= PARALLEL_MIN_ENCOUNTERS else _step_serial
    kernel(ownship, *arrays_and_parameters)
