"""The predicted normalised separation, compiled: the simulator's twin of the runtime's numpy definition.

:func:`normalised_separation` takes one intruder's arguments of
:func:`daa_service.core.separation.min_normalised_separation` and performs the same floating-point
operations in the same order, so its results are bit for bit those of the numpy definition
(``tests/test_separation_kernel.py``). :func:`build_observation` builds a policy's observation; a
``volume_state`` vector whole, compiled (:func:`volume_state`: the spec's operations row by row,
bit for bit those of ``VolumeStateSpec.build``). The runtime keeps the numpy definitions (it
imports no numba).
"""

from __future__ import annotations

import math

import numba
import numpy as np

from daa_service.core.observation import TrafficPicture, _cos_sin
from daa_service.core.separation import piece_terms

_piece_terms = numba.njit(cache=True, inline="always")(piece_terms)


@numba.njit(cache=True, inline="always")
def float_maximum(a, b):
    """``np.maximum`` of two floats (NaN propagates)."""
    return a if a >= b or a != a else b


@numba.njit(cache=True, inline="always")
def float_minimum(a, b):
    """``np.minimum`` of two floats (NaN propagates)."""
    return a if a <= b or a != a else b


@numba.njit(cache=True, inline="always")
def _value_at(t, t0, t1, px, py, vx, vy, z0, w, r2, h2):
    """The squared normalised separation at candidate ``t`` (non-finite: ``t0``) clipped to [t0, t1]."""
    if not math.isfinite(t):
        t = t0
    t = float_minimum(float_maximum(t, t0), t1)
    x, y, z = px + t * vx, py + t * vy, z0 + t * w
    return float_maximum((x * x + y * y) * r2, z * z * h2)


@numba.njit(cache=True, error_model="numpy")
def _piece_min(px, py, vx, vy, z0, w, r2, h2, t0, t1):
    """``daa_service.core.separation._piece_min`` of one element."""
    if t1 <= t0:  # every candidate clips to t0
        return _value_at(t0, t0, t1, px, py, vx, vy, z0, w, r2, h2)
    speed_sq, closing, qa, qb, qc = _piece_terms(px, py, vx, vy, z0, w, r2, h2)
    root = np.sqrt(qb * qb - 4.0 * qa * qc)
    if abs(qa) <= 1e-18:
        upper, lower = -qc / qb, np.nan
    else:
        upper, lower = (-qb + root) / (2.0 * qa), (-qb - root) / (2.0 * qa)
    best = _value_at(t0, t0, t1, px, py, vx, vy, z0, w, r2, h2)
    for t in (t1, -closing / speed_sq, -z0 / w, upper, lower):
        best = float_minimum(best, _value_at(t, t0, t1, px, py, vx, vy, z0, w, r2, h2))
    return best


@numba.njit(cache=True, error_model="numpy", inline="always")
def normalised_separation(px, py, vx, vy, dz, iw, z, c, horizon_s, r2, h2, floor, ceiling):
    """The predicted normalised separation of one intruder: relative position and velocity, relative
    height, intruder climb, own height and climb, horizon, 1/R², 1/H² (0: no vertical limit), floor
    and ceiling."""
    if c > 0:
        limit = float_maximum(z, ceiling)
    elif c < 0:
        limit = float_minimum(z, floor)
    else:
        limit = np.inf
    reach = (limit - z) / c if c != 0 else np.inf
    if reach != reach:
        reach = np.inf
    reach = float_minimum(float_maximum(reach, 0.0), horizon_s)
    moving = _piece_min(px, py, vx, vy, dz, iw - c, r2, h2, 0.0, reach)
    held_dz = dz - (limit - z if math.isfinite(limit) else 0.0)
    held = _piece_min(px, py, vx, vy, held_dz, iw, r2, h2, reach, horizon_s)
    return np.sqrt(float_minimum(moving, held))


@numba.njit(cache=True, error_model="numpy", inline="always")
def _wrap_angle(angle):
    """``daa_service.core.geometry.wrap_angle_rad`` of one angle."""
    return np.mod(angle + np.pi, 2.0 * np.pi) - np.pi


@numba.njit(cache=True, error_model="numpy", inline="always")
def float_clip(value, low, high):
    """``np.clip`` of one float."""
    return float_minimum(float_maximum(value, low), high)


@numba.njit(cache=True, error_model="numpy")
def _volume_state(
    own_position, own_velocity, intended_course, intruder_position, intruder_velocity, present,
    own_vertical, intruder_vertical, intended_z, offsets_cos, offsets_sin, course_band, climbs, slots,
    horizon_s, r2, h2, floor, ceiling, half_height, cap, range_scale, position_unit, velocity_scale,
    climb_scale, out,
):  # fmt: skip
    """``VolumeStateSpec.build`` row by row, the same operations in the same order, into ``out`` (N, size)."""
    n, k = present.shape
    now = np.empty(k)
    key = np.empty(k)
    chosen = np.empty(slots, dtype=np.int64)
    taken = np.empty(k, dtype=np.bool_)
    fixed = len(offsets_cos)
    for i in range(n):
        ox, oy = own_position[i, 0], own_position[i, 1]
        ovx, ovy = own_velocity[i, 0], own_velocity[i, 1]
        oz, ovz = own_vertical[i, 0], own_vertical[i, 1]
        for j in range(k):  # the predicted separation now, and the ranking key
            now[j], key[j] = np.inf, np.inf
            if present[i, j]:
                px, py = intruder_position[i, j, 0] - ox, intruder_position[i, j, 1] - oy
                sep = normalised_separation(
                    px, py, intruder_velocity[i, j, 0] - ovx, intruder_velocity[i, j, 1] - ovy,
                    intruder_vertical[i, j, 0] - oz, intruder_vertical[i, j, 1], oz, ovz,
                    horizon_s, r2, h2, floor, ceiling,
                )  # fmt: skip
                now[j] = float_minimum(sep, cap)
                key[j] = now[j] + 1e-9 * np.hypot(px, py)
            taken[j] = False
        filled = 0
        for s in range(slots):  # the smallest finite keys, the first on ties (a stable sort)
            best = -1
            for j in range(k):
                if not taken[j] and math.isfinite(key[j]) and (best < 0 or key[j] < key[best]):
                    best = j
            if best < 0:
                break
            taken[best] = True
            chosen[s] = best
            filled += 1
        heading = np.mod(np.arctan2(ovx, ovy), 2.0 * np.pi)
        cos, sin = np.cos(-heading), np.sin(-heading)
        for s in range(slots):
            row = out[i, 8 * s : 8 * s + 8]
            if s >= filled:
                row[:] = 0.0
                continue
            j = chosen[s]
            east, north = intruder_position[i, j, 0] - ox, intruder_position[i, j, 1] - oy
            row[0] = (east * cos + north * sin) / position_unit
            row[1] = (north * cos - east * sin) / position_unit
            east, north = intruder_velocity[i, j, 0] - ovx, intruder_velocity[i, j, 1] - ovy
            row[2] = (east * cos + north * sin) / velocity_scale
            row[3] = (north * cos - east * sin) / velocity_scale
            row[4] = float_clip((intruder_vertical[i, j, 0] - oz) / half_height, -range_scale, range_scale)
            row[5] = (intruder_vertical[i, j, 1] - ovz) / climb_scale
            row[6] = now[j] / cap
            row[7] = 1.0
        base = 8 * slots
        out[i, base] = _wrap_angle(heading - intended_course[i]) / np.pi
        out[i, base + 1] = np.hypot(ovx, ovy) / velocity_scale
        out[i, base + 2] = ovz / climb_scale
        out[i, base + 3] = (oz - intended_z[i]) / half_height
        out[i, base + 4] = float_clip((oz - floor) / half_height, 0.0, range_scale)
        out[i, base + 5] = float_clip((ceiling - oz) / half_height, 0.0, range_scale)
        base += 6
        for b in range(fixed + course_band):
            if b < fixed:
                band_cos, band_sin = offsets_cos[b], offsets_sin[b]
            else:
                offset = _wrap_angle(intended_course[i] - heading)
                band_cos, band_sin = np.cos(offset), np.sin(offset)
            vx, vy = ovx * band_cos + ovy * band_sin, ovy * band_cos - ovx * band_sin
            for v in range(len(climbs)):
                nearest = cap
                for j in range(k):
                    sep = np.inf
                    if present[i, j]:
                        sep = float_minimum(
                            normalised_separation(
                                intruder_position[i, j, 0] - ox, intruder_position[i, j, 1] - oy,
                                intruder_velocity[i, j, 0] - vx, intruder_velocity[i, j, 1] - vy,
                                intruder_vertical[i, j, 0] - oz, intruder_vertical[i, j, 1], oz, climbs[v],
                                horizon_s, r2, h2, floor, ceiling,
                            ),
                            cap,
                        )  # fmt: skip
                    nearest = float_minimum(nearest, sep)
                out[i, base + b * len(climbs) + v] = nearest / cap


def volume_state(spec, picture: TrafficPicture) -> np.ndarray:
    """``spec.build(picture)`` of a ``volume_state`` spec, compiled (bit for bit the same)."""
    radius, half_height, (floor, ceiling) = spec._units()
    bands = spec.bands
    out = np.empty((len(picture.present), spec.size), dtype=np.float32)
    arrays = (
        picture.own_position, picture.own_velocity, picture.intended_course_rad,
        picture.intruder_position, picture.intruder_velocity, picture.present,
        picture.own_vertical, picture.intruder_vertical, picture.intended_z,
    )  # fmt: skip
    _volume_state(
        *(np.ascontiguousarray(a, dtype=np.bool_ if a.dtype == np.bool_ else np.float64) for a in arrays),
        *_cos_sin(bands.offsets_deg), int(bands.course), np.asarray(bands.climbs_mps, dtype=np.float64),
        spec.max_intruders, float(spec.horizon_s), 1.0 / radius**2,
        0.0 if np.isinf(half_height) else 1.0 / half_height**2, float(floor), float(ceiling),
        float(half_height), float(bands.cap), float(spec.range_scale), spec.range_scale * radius,
        float(spec.velocity_scale_mps), float(spec.climb_scale_mps), out,
    )  # fmt: skip
    return out


def build_observation(spec, picture: TrafficPicture) -> np.ndarray:
    """``spec.build(picture)``; a ``volume_state`` spec compiled (:func:`volume_state`)."""
    if spec.kind == "volume_state":
        return volume_state(spec, picture)
    return spec.build(picture)
