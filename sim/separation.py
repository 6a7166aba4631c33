"""The predicted normalised separation, compiled: the simulator's twin of the runtime's numpy definition.

:func:`min_normalised_separation` takes the arguments of
:func:`daa_service.core.separation.min_normalised_separation` and performs the same floating-point
operations in the same order, one element at a time (a numba ufunc, so arrays broadcast without
copies and no temporaries are made), so its results are bit for bit those of the numpy definition
(``tests/test_separation_kernel.py``). :func:`build_observation` builds a policy's observation with
it; the runtime keeps the numpy definition (it imports no numba).
"""

from __future__ import annotations

import math

import numba
import numpy as np

from daa_service.core.observation import TrafficPicture


@numba.njit(cache=True, inline="always")
def _maximum(a, b):
    """``np.maximum`` of two floats (NaN propagates)."""
    return a if a >= b or a != a else b


@numba.njit(cache=True, inline="always")
def _minimum(a, b):
    """``np.minimum`` of two floats (NaN propagates)."""
    return a if a <= b or a != a else b


@numba.njit(cache=True, inline="always")
def _value_at(t, t0, t1, px, py, vx, vy, z0, w, r2, h2):
    """The squared normalised separation at candidate ``t`` (non-finite: ``t0``) clipped to [t0, t1]."""
    if not math.isfinite(t):
        t = t0
    t = _minimum(_maximum(t, t0), t1)
    x, y, z = px + t * vx, py + t * vy, z0 + t * w
    return _maximum((x * x + y * y) * r2, z * z * h2)


@numba.njit(cache=True, error_model="numpy")
def _piece_min(px, py, vx, vy, z0, w, r2, h2, t0, t1):
    """``daa_service.core.separation._piece_min`` of one element."""
    speed_sq = vx * vx + vy * vy
    closing = px * vx + py * vy
    qa = speed_sq * r2 - w * w * h2
    qb = 2.0 * (closing * r2 - z0 * w * h2)
    qc = (px * px + py * py) * r2 - z0 * z0 * h2
    root = np.sqrt(qb * qb - 4.0 * qa * qc)
    if abs(qa) <= 1e-18:
        upper, lower = -qc / qb, np.nan
    else:
        upper, lower = (-qb + root) / (2.0 * qa), (-qb - root) / (2.0 * qa)
    best = _value_at(t0, t0, t1, px, py, vx, vy, z0, w, r2, h2)
    for t in (t1, -closing / speed_sq, -z0 / w, upper, lower):
        best = _minimum(best, _value_at(t, t0, t1, px, py, vx, vy, z0, w, r2, h2))
    return best


@numba.vectorize(
    ["float64(float64, float64, float64, float64, float64, float64, float64, float64, "
     "float64, float64, float64, float64, float64)"],
    cache=True,
)  # fmt: skip
def _min_separation(px, py, vx, vy, dz, iw, z, c, horizon_s, r2, h2, floor, ceiling):
    if c > 0:
        limit = _maximum(z, ceiling)
    elif c < 0:
        limit = _minimum(z, floor)
    else:
        limit = np.inf
    reach = (limit - z) / c if c != 0 else np.inf
    if reach != reach:
        reach = np.inf
    reach = _minimum(_maximum(reach, 0.0), horizon_s)
    moving = _piece_min(px, py, vx, vy, dz, iw - c, r2, h2, 0.0, reach)
    held_dz = dz - (limit - z if math.isfinite(limit) else 0.0)
    held = _piece_min(px, py, vx, vy, held_dz, iw, r2, h2, reach, horizon_s)
    return np.sqrt(_minimum(moving, held))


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
    """:func:`daa_service.core.separation.min_normalised_separation`, compiled (same arguments)."""
    p = np.asarray(relative_position, dtype=np.float64)
    v = np.asarray(relative_velocity, dtype=np.float64)
    r2 = 1.0 / radius_m**2
    h2 = 0.0 if np.isinf(half_height_m) else 1.0 / half_height_m**2
    floor, ceiling = altitude_limits_m
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        return _min_separation(
            p[..., 0], p[..., 1], v[..., 0], v[..., 1], relative_height_m, intruder_climb_mps,
            own_height_m, own_climb_mps, float(horizon_s), r2, h2, float(floor), float(ceiling),
        )  # fmt: skip


def build_observation(spec, picture: TrafficPicture) -> np.ndarray:
    """``spec.build(picture)``; a ``volume_state`` spec's separations by the compiled kernel."""
    if spec.kind == "volume_state":
        return spec.build(picture, separation=min_normalised_separation)
    return spec.build(picture)
