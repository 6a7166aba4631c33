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


@numba.vectorize(
    ["float64(float64, float64, float64, float64, float64, float64, float64, float64, "
     "float64, float64, float64, float64, float64)"],
    cache=True,
)  # fmt: skip
def _min_separation(px, py, vx, vy, dz, iw, z, c, horizon_s, r2, h2, floor, ceiling):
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


def min_normalised_separation(p, v, dz, iw, z, c, horizon_s, radius_m, half_height_m, limits):
    """:func:`daa_service.core.separation.min_normalised_separation` compiled, its arguments in order
    (relative position and velocity, relative height, intruder climb, own height and climb, ...)."""
    p, v = np.asarray(p, dtype=np.float64), np.asarray(v, dtype=np.float64)
    inv_h2 = 0.0 if np.isinf(half_height_m) else 1.0 / half_height_m**2
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        return _min_separation(
            p[..., 0], p[..., 1], v[..., 0], v[..., 1], dz, iw, z, c,
            float(horizon_s), 1.0 / radius_m**2, inv_h2, float(limits[0]), float(limits[1]),
        )  # fmt: skip


def build_observation(spec, picture: TrafficPicture) -> np.ndarray:
    """``spec.build(picture)``; a ``volume_state`` spec's separations by the compiled kernel."""
    if spec.kind == "volume_state":
        return spec.build(picture, separation=min_normalised_separation)
    return spec.build(picture)
