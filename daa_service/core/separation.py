"""Predicted separation in units of the protected volume, under constant velocities (numpy, batched).

The *normalised separation* of an intruder is ``max(horizontal / R, |vertical| / H)`` (below 1:
inside the cylinder of radius ``R`` and half-height ``H``). With constant velocities it is convex
in time, so its minimum over an interval is at an end, at either term's own minimiser, or where
the two terms are equal; :func:`min_normalised_separation` evaluates exactly those candidates. An
ownship climbing or descending stops at its altitude floor or ceiling, which splits the flight
into two such pieces.
"""

from __future__ import annotations

import numpy as np


def piece_terms(px, py, vx, vy, z0, w, r2, h2):
    """|v|², p·v and the coefficients of ``qa t² + qb t + qc``, zero where the two terms are equal.

    Plain arithmetic, so that arrays (here) and floats (the simulator's compiled twin) share it.
    """
    speed_sq = vx * vx + vy * vy
    closing = px * vx + py * vy
    qa = speed_sq * r2 - w * w * h2
    qb = 2.0 * (closing * r2 - z0 * w * h2)
    qc = (px * px + py * py) * r2 - z0 * z0 * h2
    return speed_sq, closing, qa, qb, qc


def _piece_min(px, py, vx, vy, z0, w, r2, h2, t0, t1):
    """min over t in [t0, t1] of max(|p + t v|² / R², (z0 + t w)² / H²), elementwise (arrays broadcast)."""
    speed_sq, closing, qa, qb, qc = piece_terms(px, py, vx, vy, z0, w, r2, h2)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        root = np.sqrt(qb * qb - 4.0 * qa * qc)
        linear = np.abs(qa) <= 1e-18
        candidates = [
            t1,
            -closing / speed_sq,
            -z0 / w,
            np.where(linear, -qc / qb, (-qb + root) / (2.0 * qa)),
            np.where(linear, np.nan, (-qb - root) / (2.0 * qa)),
        ]
    best = None
    for t in [t0, *candidates]:
        t = np.clip(np.where(np.isfinite(t), t, t0), t0, t1)
        x, y, z = px + t * vx, py + t * vy, z0 + t * w
        value = np.maximum((x * x + y * y) * r2, z * z * h2)
        best = value if best is None else np.minimum(best, value)
    return best


def min_normalised_separation(
    relative_position: np.ndarray,
    relative_velocity: np.ndarray,
    relative_height_m: np.ndarray,
    intruder_climb_mps: np.ndarray,
    own_height_m: np.ndarray,
    own_climb_mps: np.ndarray,
    horizon_s: float,
    radius_m: float,
    half_height_m: float,
    altitude_limits_m: tuple[float, float] = (-np.inf, np.inf),
) -> np.ndarray:
    """Smallest normalised separation within ``horizon_s`` (arrays broadcast; positions (..., 2)).

    ``relative_position`` and ``relative_velocity`` are horizontal, intruder minus ownship;
    ``relative_height_m`` the intruder's height above the ownship and ``intruder_climb_mps`` its
    vertical speed; the ownship at ``own_height_m`` climbs at ``own_climb_mps`` until it reaches
    the floor or ceiling of ``altitude_limits_m`` (or holds where it is, if already beyond them).
    ``half_height_m`` may be infinite (the vertical never separates).
    """
    p = np.asarray(relative_position, dtype=np.float64)
    v = np.asarray(relative_velocity, dtype=np.float64)
    # Broadcast once into contiguous arrays: numpy's broadcasting arithmetic is many times slower.
    px, py, vx, vy, dz, iw, z, c = (
        np.ascontiguousarray(x, dtype=np.float64)
        for x in np.broadcast_arrays(
            p[..., 0],
            p[..., 1],
            v[..., 0],
            v[..., 1],
            relative_height_m,
            intruder_climb_mps,
            own_height_m,
            own_climb_mps,
        )
    )
    r2 = 1.0 / radius_m**2
    h2 = 0.0 if np.isinf(half_height_m) else 1.0 / half_height_m**2
    floor, ceiling = altitude_limits_m
    limit = np.where(c > 0, np.maximum(z, ceiling), np.where(c < 0, np.minimum(z, floor), np.inf))
    with np.errstate(divide="ignore", invalid="ignore"):
        reach = np.where(c != 0, (limit - z) / c, np.inf)
    reach = np.clip(np.nan_to_num(reach, nan=np.inf), 0.0, horizon_s)
    moving = _piece_min(px, py, vx, vy, dz, iw - c, r2, h2, 0.0, reach)
    held_dz = dz - np.where(np.isfinite(limit), limit - z, 0.0)
    held = _piece_min(px, py, vx, vy, held_dz, iw, r2, h2, reach, horizon_s)
    return np.sqrt(np.minimum(moving, held))
