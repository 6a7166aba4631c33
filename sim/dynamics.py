"""The constant-velocity dynamics and episode rules, in three dimensions, batched over N encounters.

The horizontal state is the paper's ``[x, ẋ, y, ẏ]`` (equation 2), advanced as
``x_k = F_cv x_{k-1}`` (equation 1) with ``F_cv`` of equation 3: positions gain ``T`` times
velocity, velocities stay. The vertical state ``[z, ż]`` (height above ground, up positive) sits
beside it in its own array, so the paper's 2-D layout is unchanged and a level encounter is the
paper's encounter.

The ownship's controls are a heading change applied to its velocity before it moves and, with a
vertical action set, a commanded vertical speed (held while it would cross the altitude floor or
ceiling: the ownship stops there). Intruders fly straight; one with a level-off altitude climbs or
descends until it reaches it, then flies level.

The episode rules are judged on the protected volume (:mod:`daa_service.core.protection`), a
cylinder of radius ``R`` and half-height ``H``, optionally with DO-365's modified-tau test; NMAC
(152.4 m / 30.5 m) is judged beside it. The *normalised separation* of an intruder is
``max(horizontal / R, |vertical| / H)``: below 1 is inside the cylinder.

``step_encounters`` is the whole step for every encounter in one compiled pass (numba): plain
scalar code, one encounter at a time, so it reads like the equations.
"""

from __future__ import annotations

import os
import types

import numba
import numpy as np

POS = slice(0, 4, 2)
"""(x, y) of a state [x, ẋ, y, ẏ], as a view."""
VEL = slice(1, 4, 2)
"""(ẋ, ẏ) of a state [x, ẋ, y, ẏ], as a view."""
Z, VZ = 0, 1
"""Indices of the vertical state [z, ż]."""


def transition_matrix(dt_s: float) -> np.ndarray:
    """``F_cv`` for the time step ``dt_s`` (equation 3)."""
    return np.array(
        [[1.0, dt_s, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, dt_s], [0.0, 0.0, 0.0, 1.0]]
    )


def propagate(states: np.ndarray, dt_s: float) -> np.ndarray:
    """``F_cv x`` for states (..., 4), as a matrix product: the equations' reference form."""
    return np.asarray(states, dtype=np.float64) @ transition_matrix(dt_s).T


def _step_encounters(
    ownship,  # (N, 4) horizontal state, updated
    own_vertical,  # (N, 2) [z, ż], updated
    intruders,  # (N, K, 4) horizontal states, updated
    intruder_vertical,  # (N, K, 2) [z, ż], updated
    level_off_z,  # (N, K) altitude where a climbing/descending intruder levels off; NaN: never
    present,  # (N, K) bool
    done,  # (N,) bool, updated
    action,  # (N,) int action indices
    turn_rad,  # (A,) heading change of each action
    turn_cos,  # (A,) its cosine
    turn_sin,  # (A,) its sine
    climb_mps,  # (A,) commanded vertical speed of each action; NaN: keep the current one
    neutral_action,  # index of the no-turn, no-climb action
    dt_s,
    radius_m,  # protected volume: horizontal radius
    half_height_m,  # ... vertical half-height (inf: unlimited)
    tau_s,  # ... modified-tau threshold (0: none)
    hmd_m,  # ... HMD* of the tau test
    end_at_violation,  # True: a violation ends the episode; False: only an NMAC does
    nmac_radius_m,
    nmac_half_height_m,
    floor_m,  # the ownship never goes below this (unless it starts below)
    ceiling_m,  # ... nor above this
    max_steps,
    area_width_m,
    area_height_m,
    inside_area,  # (N,) bool: the ownship started inside the area
    reward_collision,
    reward_safe,
    reward_step,
    reward_violation,  # each step inside the volume that does not end the episode
    course_cost_per_rad,
    altitude_cost_per_m,
    manoeuvre_cost,
    margin_cost,  # cost per step at the edge of the volume, falling linearly to 0 at margin
    margin,  # normalised separation (1: the volume's edge) from which the margin costs nothing
    safe_course_tolerance_rad,  # safe also needs |heading - course| <= this (inf: the paper's rule)
    safe_altitude_tolerance_m,  # ... and |z - intended z| <= this
    intended_z,  # (N,) the ownship's intended altitude
    heading_offset_rad,  # (N,) updated: heading minus intended course, wrapped to [-π, π)
    steps,  # (N,) updated
    min_separation_m,  # (N,) updated: smallest horizontal range
    min_normalised,  # (N,) updated: smallest normalised separation
    cpa_horizontal_m,  # (N,) updated: horizontal separation at the smallest normalised one
    cpa_vertical_m,  # (N,) updated: vertical separation there
    ever_violated,  # (N,) updated
    ever_nmac,  # (N,) updated
    own_z_range,  # (N, 2) updated: lowest and highest altitude flown
    manoeuvres,  # (N,) updated
    heading_deviation_sum_rad,  # (N,) updated
    altitude_deviation_sum_m,  # (N,) updated
    reward,  # (N,) out
    collision,  # (N,) out: the event that ended the episode badly (violation or NMAC)
    success,  # (N,) out
    truncated,  # (N,) out
):
    """Turn, climb, move and judge every encounter not yet done; done encounters stay as they are."""
    n, k = present.shape
    inv_r_sq = 1.0 / (radius_m * radius_m)
    inv_h = 0.0 if half_height_m == np.inf else 1.0 / half_height_m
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
        z = own_vertical[i, 0]
        vz = own_vertical[i, 1] if np.isnan(climb_mps[a]) else climb_mps[a]
        new_z = z + dt_s * vz
        # Stop at the floor or ceiling (or where it is, if beyond it). Here and below, & and |
        # rather than and/or, and both stopping heights computed before the choice: no branch on
        # what the random actions decide, which mispredicts (a third of the 3-D step's time).
        at_floor = (vz < 0.0) & (new_z < floor_m)
        at_ceiling = (vz > 0.0) & (new_z > ceiling_m)
        stopped_low, stopped_high = min(z, floor_m), max(z, ceiling_m)
        new_z = stopped_low if at_floor else (stopped_high if at_ceiling else new_z)
        own_vertical[i, 0] = new_z
        own_vertical[i, 1] = (new_z - z) / dt_s
        vz = own_vertical[i, 1]
        z = new_z

        nearest_sq = np.inf
        closest = np.inf  # smallest normalised separation, squared
        closest_h_sq = np.inf
        closest_v = np.inf
        all_clear = True
        violated = False
        nmac = False
        for j in range(k):
            intruders[i, j, 0] += dt_s * intruders[i, j, 1]
            intruders[i, j, 2] += dt_s * intruders[i, j, 3]
            iz = intruder_vertical[i, j, 0] + dt_s * intruder_vertical[i, j, 1]
            level = level_off_z[i, j]
            if (iz - level) * intruder_vertical[i, j, 1] >= 0.0:  # False for NaN: never levels off
                iz = level
                intruder_vertical[i, j, 1] = 0.0
            intruder_vertical[i, j, 0] = iz
            if not present[i, j]:
                continue
            dx = intruders[i, j, 0] - ownship[i, 0]
            dy = intruders[i, j, 2] - ownship[i, 2]
            dz = iz - z
            range_sq = dx * dx + dy * dy
            nearest_sq = min(nearest_sq, range_sq)
            normalised = max(range_sq * inv_r_sq, dz * dz * inv_h * inv_h)
            if normalised < closest:
                closest, closest_h_sq, closest_v = normalised, range_sq, abs(dz)
            dvx = intruders[i, j, 1] - vx
            dvy = intruders[i, j, 3] - vy
            dvz = intruder_vertical[i, j, 1] - vz
            closure = dx * dvx + dy * dvy
            vertically_inside = abs(dz) < half_height_m
            horizontally_inside = range_sq < radius_m * radius_m
            if tau_s > 0.0 and closure < 0.0 and not horizontally_inside:
                speed_sq = dvx * dvx + dvy * dvy
                hmd_sq = range_sq - closure * closure / speed_sq
                tau = (range_sq - radius_m * radius_m) / -closure
                horizontally_inside = (tau <= tau_s) & (hmd_sq <= hmd_m * hmd_m)
            violated |= vertically_inside & horizontally_inside
            nmac |= (abs(dz) < nmac_half_height_m) & (range_sq < nmac_radius_m * nmac_radius_m)
            horizontally_clear = (closure > 0.0) & (range_sq > radius_m * radius_m)
            # Vertically clear of the current and of the intended height, closing on neither: an
            # intruder the ownship has climbed or descended away from is not passed yet.
            dz_intended = iz - intended_z[i]
            vertically_clear = (
                (not vertically_inside)
                & (dz * dvz >= 0.0)
                & (abs(dz_intended) >= half_height_m)
                & (dz_intended * intruder_vertical[i, j, 1] >= 0.0)
            )
            all_clear &= horizontally_clear | vertically_clear

        offset = heading_offset_rad[i] + turn_rad[a]
        if offset >= np.pi:
            offset -= 2.0 * np.pi
        elif offset < -np.pi:
            offset += 2.0 * np.pi
        heading_offset_rad[i] = offset
        altitude_offset = abs(z - intended_z[i])
        manoeuvred = a != neutral_action
        steps[i] += 1
        min_separation_m[i] = min(min_separation_m[i], np.sqrt(nearest_sq))
        if closest < min_normalised[i] * min_normalised[i]:
            min_normalised[i] = np.sqrt(closest)
            cpa_horizontal_m[i] = np.sqrt(closest_h_sq)
            cpa_vertical_m[i] = closest_v
        ever_violated[i] |= violated
        ever_nmac[i] |= nmac
        own_z_range[i, 0] = min(own_z_range[i, 0], z)
        own_z_range[i, 1] = max(own_z_range[i, 1], z)
        manoeuvres[i] += manoeuvred
        heading_deviation_sum_rad[i] += abs(offset)
        altitude_deviation_sum_m[i] += altitude_offset

        x, y = ownship[i, 0], ownship[i, 2]
        left_area = inside_area[i] and not (0.0 <= x <= area_width_m and 0.0 <= y <= area_height_m)
        if violated if end_at_violation else nmac:
            collision[i] = True
            reward[i] = reward_collision
        elif (
            all_clear
            and abs(offset) <= safe_course_tolerance_rad
            and altitude_offset <= safe_altitude_tolerance_m
        ):
            success[i] = True
            reward[i] = reward_safe
        else:
            reward[i] = (
                reward_step
                - course_cost_per_rad * abs(offset)
                - altitude_cost_per_m * altitude_offset
                - manoeuvre_cost * manoeuvred
                - margin_cost * min(1.0, max(0.0, (margin - np.sqrt(closest)) / (margin - 1.0)))
            )
            if violated:
                reward[i] += reward_violation
            truncated[i] = steps[i] >= max_steps or left_area
        done[i] = collision[i] or success[i] or truncated[i]


def _renamed(function, name: str):
    """``function`` under another name: numba caches compilations by name, not by options, so the
    serial and the parallel kernel of one function would load each other's cached code."""
    copy = types.FunctionType(function.__code__, function.__globals__, name, function.__defaults__)
    copy.__qualname__ = name
    return copy


# OpenMP threads (numba's parallel kernels) sleep between kernels instead of spinning: on a shared
# machine a spinning thread takes the core a running one needs (3-D head-on, 100,000 encounters,
# load 7 on 2 cores: 5.3 M encounter-steps/s spinning, 11.9 M passive, 13.2 M on one thread).
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
_step_serial = numba.njit(cache=True)(_renamed(_step_encounters, "_step_serial"))
_step_parallel = numba.njit(parallel=True, cache=True)(_renamed(_step_encounters, "_step_parallel"))
PARALLEL_MIN_ENCOUNTERS = 4096
"""Below this batch size one thread is faster than waking a second (and never waits on it)."""


def step_encounters(ownship: np.ndarray, *arrays_and_parameters) -> None:
    """One step of every encounter; see ``_step_encounters`` for the arguments."""
    kernel = _step_parallel if len(ownship) >= PARALLEL_MIN_ENCOUNTERS else _step_serial
    kernel(ownship, *arrays_and_parameters)
