"""The oracle's plan scoring, compiled: exact minimum separations of "hold, then fly straight" plans.

Kernels (numba, one encounter at a time, parallel over encounters), on the simulator's motion
(turn, climb stopped at the floor and ceiling, intruders levelling off) and the normalised
separation ``max(horizontal / R, |vertical| / H)`` of the protected volume:

``tail_values``
    the minimum separation over the whole future if the ownship flies straight from now;

``hold_values``
    for every action ``a`` and every ``m`` from 1 to ``holds[a]``, the minimum separation over the
    whole future of the plan "hold ``a`` for ``m`` steps, then fly straight for ever", and of the
    straight plan itself (column 0): the oracle's first search (``OracleController._family``).
``return_values``
    the minimum separation of the turn back to the intended course and height started now (each
    step the turn and the vertical speed that bring heading and height nearest the intended ones
    without overshooting, for ``back_steps`` steps, then straight), and that turn's first action.

The straight tail is exact: the separation of two constant velocities is convex in the step count
``k``, so its minimum over the integers is at the floor or ceiling of one of the continuous
candidates (either term's minimiser, the steps where the terms are equal, the ends of the
piece); an intruder that levels off moves in two such pieces. ``tests/test_protection.py``
compares it with brute force over all future steps.
"""

from __future__ import annotations

import math

import numba
import numpy as np

_TIE = 1e-9


@numba.njit(cache=True, inline="always")
def _term(k, px, py, vx, vy, z0, w, inv_r, inv_h):
    x = px + k * vx
    y = py + k * vy
    return max(math.sqrt(x * x + y * y) * inv_r, abs(z0 + k * w) * inv_h)


@numba.njit(cache=True)
def _piece_min(px, py, vx, vy, z0, w, inv_r, inv_h, lo, hi):
    """min over integers k in [lo, hi] (hi may be infinite) of max(|p + k v| / R, |z0 + k w| / H)."""
    reals = np.full(5, np.nan)  # the continuous candidates besides the ends
    speed_sq = vx * vx + vy * vy
    if speed_sq > 1e-18:
        reals[0] = -(px * vx + py * vy) / speed_sq
    if inv_h > 0.0:
        if w != 0.0:
            reals[1] = -z0 / w
        r2, h2 = inv_r * inv_r, inv_h * inv_h
        qa = speed_sq * r2 - w * w * h2
        qb = 2.0 * ((px * vx + py * vy) * r2 - z0 * w * h2)
        qc = (px * px + py * py) * r2 - z0 * z0 * h2
        if abs(qa) > 1e-18:
            disc = qb * qb - 4.0 * qa * qc
            if disc >= 0.0:
                reals[2] = (-qb + math.sqrt(disc)) / (2.0 * qa)
                reals[3] = (-qb - math.sqrt(disc)) / (2.0 * qa)
        elif qb != 0.0:
            reals[4] = -qc / qb
    best = _term(lo, px, py, vx, vy, z0, w, inv_r, inv_h)
    if math.isfinite(hi):
        best = min(best, _term(hi, px, py, vx, vy, z0, w, inv_r, inv_h))
    for kr in reals:
        if math.isfinite(kr) and abs(kr) < 1e9:
            below = float(math.floor(kr))
            for k in (below, below + 1.0):
                best = min(best, _term(min(max(k, lo), hi), px, py, vx, vy, z0, w, inv_r, inv_h))
    return best


@numba.njit(cache=True)
def _tail(own, own_v, tail_vz, intr, iz, ivz, level, present, dt, inv_r, inv_h):
    """Nearest separation over every future step if the ownship flies straight at ``tail_vz`` (NaN: keep)."""
    best = np.inf
    oz = own_v[0]
    own_step = (own_v[1] if np.isnan(tail_vz) else tail_vz) * dt
    for j in range(len(present)):
        if not present[j]:
            continue
        px, py = intr[j, 0] - own[0], intr[j, 2] - own[2]
        vx, vy = (intr[j, 1] - own[1]) * dt, (intr[j, 3] - own[3]) * dt
        dz = iz[j] - oz
        if inv_h == 0.0:
            best = min(best, _piece_min(px, py, vx, vy, 0.0, 0.0, inv_r, 0.0, 1.0, np.inf))
            continue
        level_k = np.nan
        if ivz[j] != 0.0 and math.isfinite(level[j]):
            level_k = (level[j] - iz[j]) / (ivz[j] * dt)
        if not math.isfinite(level_k):
            sep = _piece_min(px, py, vx, vy, dz, ivz[j] * dt - own_step, inv_r, inv_h, 1.0, np.inf)
        else:
            first_level = max(math.ceil(level_k), 1.0)
            sep = _piece_min(px, py, vx, vy, level[j] - oz, -own_step, inv_r, inv_h, first_level, np.inf)
            if first_level > 1.0:
                climbing = ivz[j] * dt - own_step
                sep = min(sep, _piece_min(px, py, vx, vy, dz, climbing, inv_r, inv_h, 1.0, first_level - 1.0))
        best = min(best, sep)
    return best


@numba.njit(cache=True, inline="always")
def _step(own, own_v, intr, iv, level, present, cos, sin, climb, dt, floor, ceiling, inv_r, inv_h):
    """One simulator step of the ownship (turn, climb) and the intruders; the nearest separation after it.

    ``own`` is [x, ẋ, y, ẏ], ``own_v`` [z, ż]; ``intr`` (K, 4), ``iv`` (K, 2): updated in place.
    """
    vx = own[1] * cos + own[3] * sin
    vy = own[3] * cos - own[1] * sin
    own[0] += dt * vx
    own[1] = vx
    own[2] += dt * vy
    own[3] = vy
    z = own_v[0]
    vz = own_v[1] if np.isnan(climb) else climb
    new_z = z + dt * vz
    if vz < 0.0 and new_z < floor:
        new_z = min(z, floor)
    elif vz > 0.0 and new_z > ceiling:
        new_z = max(z, ceiling)
    own_v[0] = new_z
    own_v[1] = (new_z - z) / dt
    nearest = np.inf
    for j in range(len(present)):
        intr[j, 0] += dt * intr[j, 1]
        intr[j, 2] += dt * intr[j, 3]
        jz = iv[j, 0] + dt * iv[j, 1]
        if (jz - level[j]) * iv[j, 1] >= 0.0:
            jz = level[j]
            iv[j, 1] = 0.0
        iv[j, 0] = jz
        if present[j]:
            dx, dy = intr[j, 0] - own[0], intr[j, 2] - own[2]
            sep = max(math.sqrt(dx * dx + dy * dy) * inv_r, abs(jz - new_z) * inv_h)
            nearest = min(nearest, sep)
    return nearest


@numba.njit(cache=True, parallel=True)
def _tail_values(
    own, own_vertical, intr, intr_vertical, level_off_z, present, tail_vz, dt, inv_r, inv_h, out
):
    for i in numba.prange(own.shape[0]):
        out[i] = _tail(
            own[i], own_vertical[i], tail_vz, intr[i], intr_vertical[i, :, 0], intr_vertical[i, :, 1],
            level_off_z[i], present[i], dt, inv_r, inv_h,
        )  # fmt: skip


@numba.njit(cache=True, parallel=True)
def _hold_values(
    own, own_vertical, intr, intr_vertical, level_off_z, present,
    turn_cos, turn_sin, climbs, holds, columns, straight, tail_vz, dt, floor, ceiling, inv_r, inv_h, out,
):  # fmt: skip
    n = own.shape[0]
    for i in numba.prange(n):
        out[i, 0] = _tail(
            own[i], own_vertical[i], tail_vz, intr[i], intr_vertical[i, :, 0], intr_vertical[i, :, 1],
            level_off_z[i], present[i], dt, inv_r, inv_h,
        )  # fmt: skip
        for a in range(len(holds)):
            if a == straight or holds[a] == 0:
                continue
            o, ov = own[i].copy(), own_vertical[i].copy()
            x, xv = intr[i].copy(), intr_vertical[i].copy()
            prefix = np.inf
            for m in range(holds[a]):
                sep = _step(o, ov, x, xv, level_off_z[i], present[i], turn_cos[a], turn_sin[a], climbs[a],
                            dt, floor, ceiling, inv_r, inv_h)  # fmt: skip
                prefix = min(prefix, sep)
                tail = _tail(
                    o, ov, tail_vz, x, xv[:, 0], xv[:, 1], level_off_z[i], present[i], dt, inv_r, inv_h
                )
                out[i, columns[a] + m] = min(prefix, tail)


@numba.njit(cache=True, inline="always")
def _nearest(offset, changes, scale):
    """Index of the change bringing ``offset + change * scale`` nearest 0; ties to the smaller change."""
    best, best_miss = 0, np.inf
    for c in range(len(changes)):
        miss = abs(offset + changes[c] * scale) + _TIE * abs(changes[c])
        if miss < best_miss:
            best, best_miss = c, miss
    return best


@numba.njit(cache=True, parallel=True)
def _return_values(
    own, own_vertical, intr, intr_vertical, level_off_z, present, course, intended_z,
    turns, verticals, climbs, back_steps, tail_vz, dt, floor, ceiling, inv_r, inv_h, value, first,
):  # fmt: skip
    n = own.shape[0]
    nv = len(verticals)
    for i in numba.prange(n):
        o, ov = own[i].copy(), own_vertical[i].copy()
        x, xv = intr[i].copy(), intr_vertical[i].copy()
        low = np.inf
        for r in range(back_steps):
            heading = math.atan2(o[1], o[3])
            offset = (heading - course[i] + math.pi) % (2.0 * math.pi) - math.pi
            turn = _nearest(offset, turns, 1.0)
            climb = _nearest(ov[0] - intended_z[i], verticals, dt)
            action = turn * nv + climb
            if r == 0:
                first[i] = action
            cos, sin = math.cos(turns[turn]), math.sin(turns[turn])
            climb_mps = climbs[action]
            sep = _step(o, ov, x, xv, level_off_z[i], present[i], cos, sin, climb_mps, dt, floor, ceiling,
                        inv_r, inv_h)  # fmt: skip
            low = min(low, sep)
        tail = _tail(o, ov, tail_vz, x, xv[:, 0], xv[:, 1], level_off_z[i], present[i], dt, inv_r, inv_h)
        value[i] = min(low, tail)


class PlanState:
    """The arrays the kernels read, one encounter per row, in the simulator's layout (SI units)."""

    def __init__(
        self, own_pos, own_vel, own_z, own_vz, intr_pos, intr_vel, intr_z, intr_vz, level_z, present,
        course=None, intended_z=None,
    ) -> None:  # fmt: skip
        """Arrays as in ``sim.controllers._Flight``; ``course`` and ``intended_z`` only for returns."""
        self.own = np.stack([own_pos[:, 0], own_vel[:, 0], own_pos[:, 1], own_vel[:, 1]], 1)
        self.intr = np.ascontiguousarray(
            np.stack([intr_pos[..., 0], intr_vel[..., 0], intr_pos[..., 1], intr_vel[..., 1]], -1)
        )
        self.own_vertical = np.stack([own_z, own_vz], 1).astype(np.float64)
        self.intr_vertical = np.ascontiguousarray(np.stack([intr_z, intr_vz], -1), dtype=np.float64)
        self.level_off_z = np.ascontiguousarray(level_z, dtype=np.float64)
        self.present = np.ascontiguousarray(present)
        n = len(self.own)
        self.course = np.ascontiguousarray(np.zeros(n) if course is None else course, dtype=np.float64)
        self.intended_z = np.ascontiguousarray(
            np.zeros(n) if intended_z is None else intended_z, dtype=np.float64
        )

    def arrays(self) -> tuple[np.ndarray, ...]:
        return self.own, self.own_vertical, self.intr, self.intr_vertical, self.level_off_z, self.present


def _units(volume) -> tuple[float, float]:
    return 1.0 / volume.horizontal_m, 0.0 if volume.vertical_m is None else 1.0 / volume.vertical_m


def tail_values(state: PlanState, tail_vz: float, dt_s: float, volume) -> np.ndarray:
    """Nearest separation (N,) over every future step if the ownship flies straight now, climbing at
    ``tail_vz`` (NaN: at its current vertical speed; the altitude limits are not applied to it)."""
    out = np.empty(len(state.own))
    _tail_values(*state.arrays(), tail_vz, dt_s, *_units(volume), out)
    return out


def hold_values(
    state: PlanState, actions, holds: np.ndarray, tail_vz: float, dt_s: float, volume
) -> np.ndarray:
    """(N, 1 + Σ holds) minimum separations: the straight plan, then each action's holds 1..holds[a]."""
    turn = np.deg2rad(actions.turns_deg)
    holds = np.asarray(holds, dtype=np.int64)
    columns = (1 + np.concatenate([[0], np.cumsum(holds)[:-1]])).astype(np.int64)
    out = np.full((len(state.own), 1 + int(holds.sum())), np.inf)
    floor, ceiling = actions.altitude_limits_m
    _hold_values(
        *state.arrays(), np.cos(turn), np.sin(turn), np.ascontiguousarray(actions.climbs_mps),
        holds, columns, actions.no_turn_index, tail_vz, dt_s, floor, ceiling, *_units(volume), out,
    )  # fmt: skip
    return out


def return_values(state: PlanState, actions, back_steps: int, tail_vz: float, dt_s: float, volume):
    """The turn back started now: its minimum separation (N,) and its first action (N,)."""
    n = len(state.own)
    value, first = np.empty(n), np.zeros(n, dtype=np.int64)
    verticals = np.asarray(actions.vertical.speeds_mps if actions.vertical else (0.0,), dtype=np.float64)
    floor, ceiling = actions.altitude_limits_m
    _return_values(
        *state.arrays(), state.course, state.intended_z, np.deg2rad(np.asarray(actions.heading_changes_deg)),
        verticals, np.ascontiguousarray(actions.climbs_mps), back_steps, tail_vz, dt_s, floor, ceiling,
        *_units(volume), value, first,
    )  # fmt: skip
    return value, first
