"""Plane geometry in SI units: x east, y north, metres, m/s, headings clockwise from north.

All functions are vectorised over leading array dimensions.
"""

from __future__ import annotations

import numpy as np


def heading_to_unit(heading_rad: np.ndarray | float) -> np.ndarray:
    """Unit vector (east, north) of a heading measured clockwise from north."""
    heading_rad = np.asarray(heading_rad, dtype=np.float64)
    return np.stack([np.sin(heading_rad), np.cos(heading_rad)], axis=-1)


def velocity_heading_rad(velocity: np.ndarray) -> np.ndarray:
    """Heading (clockwise from north, in [0, 2π)) of velocity vectors (..., 2)."""
    velocity = np.asarray(velocity, dtype=np.float64)
    return np.mod(np.arctan2(velocity[..., 0], velocity[..., 1]), 2.0 * np.pi)


def wrap_angle_rad(angle_rad: np.ndarray | float) -> np.ndarray:
    """Wrap angles to [-π, π)."""
    return np.mod(np.asarray(angle_rad) + np.pi, 2.0 * np.pi) - np.pi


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
    speed_sq = np.sum(v * v, axis=-1)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(speed_sq > 1e-12, -np.sum(p * v, axis=-1) / speed_sq, 0.0)
    t = np.clip(t, 0.0, horizon_s)
    miss = p + v * t[..., None]
    return t, np.hypot(miss[..., 0], miss[..., 1])
