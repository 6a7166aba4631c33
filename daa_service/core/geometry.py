"""Plane geometry in SI units: x east, y north, metres, m/s, headings clockwise from north.

All functions but :func:`wrap_angle` and :func:`closest_approach_of` (Python floats) are vectorised over
leading array dimensions.
"""

from __future__ import annotations

import math

import numpy as np

try:  # the clip ufunc itself: np.clip adds microseconds of argument checks to every call
    from numpy._core.umath import clip as _clip
except ImportError:  # numpy 1.x
    from numpy.core.umath import clip as _clip

TWO_PI = 2.0 * math.pi


def heading_to_unit(heading_rad: np.ndarray | float) -> np.ndarray:
    """Unit vector (east, north) of a heading measured clockwise from north."""
    heading_rad = np.asarray(heading_rad, dtype=np.float64)
    unit = np.empty((*heading_rad.shape, 2))
    np.sin(heading_rad, out=unit[..., 0])
    np.cos(heading_rad, out=unit[..., 1])
    return unit


def velocity_heading_rad(velocity: np.ndarray) -> np.ndarray:
    """Heading (clockwise from north, in [0, 2π)) of velocity vectors (..., 2)."""
    velocity = np.asarray(velocity, dtype=np.float64)
    return heading_of(velocity[..., 0], velocity[..., 1])


def heading_of(east: np.ndarray | float, north: np.ndarray | float) -> np.ndarray:
    """:func:`velocity_heading_rad` of components (arrays that broadcast, or floats: then a numpy
    scalar, computed by the same ufuncs)."""
    return np.mod(np.arctan2(east, north), 2.0 * np.pi)


def wrap_angle_rad(angle_rad: np.ndarray | float) -> np.ndarray:
    """Wrap angles to [-π, π)."""
    return np.mod(np.asarray(angle_rad) + np.pi, 2.0 * np.pi) - np.pi


def wrap_angle(angle_rad: float) -> float:
    """:func:`wrap_angle_rad` of one float, in Python arithmetic (the same IEEE operations)."""
    return (angle_rad + math.pi) % TWO_PI - math.pi


def rotate_clockwise(vectors: np.ndarray, angle_rad: np.ndarray | float) -> np.ndarray:
    """Rotate (east, north) vectors clockwise by ``angle_rad`` (a positive heading change)."""
    vectors = np.asarray(vectors, dtype=np.float64)
    cos, sin = np.cos(angle_rad), np.sin(angle_rad)
    east, north = vectors[..., 0], vectors[..., 1]
    return np.stack([east * cos + north * sin, north * cos - east * sin], axis=-1)


def closest_approach(
    relative_position: np.ndarray,
    relative_velocity: np.ndarray,
    horizon_s: float = np.inf,
) -> tuple[np.ndarray, np.ndarray]:
    """Time (s) and distance (m) of closest approach under constant velocity.

    ``relative_position`` and ``relative_velocity`` are (..., 2): intruder minus ownship.
    The time is limited to [0, horizon_s]: when the range is already opening the closest
    approach is now, and past the horizon it is the range at the horizon.
    """
    p = np.asarray(relative_position, dtype=np.float64)
    v = np.asarray(relative_velocity, dtype=np.float64)
    return closest_approach_xy(p[..., 0], p[..., 1], v[..., 0], v[..., 1], horizon_s)


def closest_approach_xy(
    east_m: np.ndarray,
    north_m: np.ndarray,
    v_east_mps: np.ndarray,
    v_north_mps: np.ndarray,
    horizon_s: float = np.inf,
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`closest_approach` of components (float64 arrays that broadcast): the same arithmetic,
    without the pairs' last axis, so that candidate velocities × intruders are one broadcast."""
    t, east, north = _closest_offsets(east_m, north_m, v_east_mps, v_north_mps, horizon_s)
    return t, np.hypot(east, north)


def closest_approach_of(
    east_m: float, north_m: float, v_east_mps: float, v_north_mps: float, horizon_s: float
) -> tuple[float, float]:
    """:func:`closest_approach_xy` of one pair in Python floats: the same IEEE operations in the
    same order (numpy's clip included: -0 and below become 0), so the same time and distance."""
    speed_sq = v_east_mps * v_east_mps + v_north_mps * v_north_mps
    t = -(east_m * v_east_mps + north_m * v_north_mps) / speed_sq if speed_sq > 1e-12 else 0.0
    t = (t if t > 0.0 else 0.0) if t < horizon_s else horizon_s
    return t, float(np.hypot(east_m + v_east_mps * t, north_m + v_north_mps * t))


def nearest_approach_xy(
    east_m: np.ndarray,
    north_m: np.ndarray,
    v_east_mps: np.ndarray,
    v_north_mps: np.ndarray,
    horizon_s: float,
    present: np.ndarray | None = None,
    axis: int = -1,
) -> tuple[np.ndarray, np.ndarray]:
    """Along ``axis`` (intruders), the closest approach (:func:`closest_approach_xy`) of the one
    that comes nearest: its time and miss distance for each position along the other axes ((R,),
    flattened in their order; time 0 and miss inf where none is ``present``; ties to the first).
    The same values as ``min`` and ``argmin`` of the full miss array; on large arrays with many
    intruders per row the (slow) ``np.hypot`` runs on each row's smallest squared miss alone, and
    on whole rows only where another is within a relative 1e-9 of it (where the squares might not
    order the distances as hypot does). Broadcasting is fastest with the longest axis last:
    numpy's inner loop runs along it."""
    t, east, north = _closest_offsets(east_m, north_m, v_east_mps, v_north_mps, horizon_s)
    return _nearest_along(t, east, north, present, axis)


def nearest_miss_xy(
    east_m: np.ndarray, north_m: np.ndarray, v_east_mps: np.ndarray, v_north_mps: np.ndarray, horizon_s: float
) -> np.ndarray:
    """The miss distance of :func:`nearest_approach_xy` alone, along the last axis (every intruder
    present; inf where there is none): for few intruders or pairs the minimum of the full miss
    array, the same value with fewer operations."""
    t, east, north = _closest_offsets(east_m, north_m, v_east_mps, v_north_mps, horizon_s)
    if t.shape[-1] < MANY_INTRUDERS or t.size <= HYPOT_EVERYWHERE:
        return np.hypot(east, north).min(axis=-1, initial=np.inf)
    return _nearest_along(t, east, north, None, -1)[1]


def _nearest_along(
    t: np.ndarray, east: np.ndarray, north: np.ndarray, present: np.ndarray | None, axis: int
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`nearest_approach_xy` from the closest approach's time and offsets."""
    shape, width = t.shape, t.shape[axis]
    if not width:  # no intruder
        rows = int(np.prod(np.delete(shape, axis)))
        return np.zeros(rows), np.full(rows, np.inf)
    last = axis % len(shape)
    order = (*(i for i in range(len(shape)) if i != last), last)  # ``axis`` moved last
    t, east, north = (a.transpose(order).reshape(-1, width) for a in (t, east, north))
    absent = None
    if present is not None and not present.all():
        absent = ~np.broadcast_to(present, shape).transpose(order).reshape(-1, width)
    rows = np.arange(len(t))
    if width < MANY_INTRUDERS or t.size <= HYPOT_EVERYWHERE:
        miss = np.hypot(east, north)
        if absent is not None:
            miss[absent] = np.inf
        first = miss.argmin(axis=1)
        nearest = miss[rows, first]
        return np.where(nearest < np.inf, t[rows, first], 0.0), nearest
    miss_sq = east * east + north * north
    if absent is not None:
        miss_sq[absent] = np.inf
    first = miss_sq.argmin(axis=1)
    least = miss_sq[rows, first]
    miss_sq[rows, first] = np.inf  # then the second smallest: is another within 1e-9 of the least?
    ties = miss_sq[rows, miss_sq.argmin(axis=1)] <= least * (1.0 + 1e-9) + 1e-200
    nearest = np.hypot(east[rows, first], north[rows, first])
    if ties.any():
        miss = np.hypot(east[ties], north[ties])
        if absent is not None:
            miss[absent[ties]] = np.inf
        first[ties] = miss.argmin(axis=1)
        nearest[ties] = miss[np.arange(len(miss)), first[ties]]
    nearest[least == np.inf] = np.inf  # none present
    return np.where(nearest < np.inf, t[rows, first], 0.0), nearest


HYPOT_EVERYWHERE = 2048
"""Up to this many candidate × intruder pairs :func:`nearest_approach_xy` takes every hypot."""
MANY_INTRUDERS = 8
"""From this many intruders, :func:`nearest_approach_xy` takes hypots of row minima only, and the
heading bands leave out the intruders :func:`beyond_reach` (fewer: it costs more than it saves)."""


def beyond_reach(
    range_m: np.ndarray, intruder_speed_mps: np.ndarray, own_speed_mps: np.ndarray, horizon_s: float,
    distance_m: np.ndarray | float,
) -> np.ndarray:  # fmt: skip
    """Intruders that stay farther than ``distance_m`` over ``horizon_s`` whatever heading the ownship
    flies at its speed: their range less both speeds times the horizon exceeds it, by a margin
    (1e-9 relative, 1 µm) larger than any rounding of the closest-approach arithmetic."""
    reach_m = (intruder_speed_mps + own_speed_mps) * horizon_s
    return range_m - reach_m > distance_m * (1.0 + 1e-9) + 1e-6


def _closest_offsets(
    east_m: np.ndarray, north_m: np.ndarray, v_east_mps: np.ndarray, v_north_mps: np.ndarray, horizon_s: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Time of closest approach in [0, horizon_s] and the offsets then (:func:`closest_approach`)."""
    speed_sq = v_east_mps * v_east_mps + v_north_mps * v_north_mps
    t = np.asarray(-(east_m * v_east_mps + north_m * v_north_mps))
    if speed_sq.min(initial=np.inf) > 1e-12:  # the usual case: every pair moving, one plain division
        np.divide(t, speed_sq, out=t)
    else:
        moving = np.asarray(speed_sq > 1e-12)
        np.divide(t, speed_sq, out=t, where=moving)
        t[~moving] = 0.0
    _clip(t, 0.0, horizon_s, out=t)
    return t, east_m + v_east_mps * t, north_m + v_north_mps * t
