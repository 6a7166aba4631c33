"""Geodetic positions ↔ a local East-North plane centred on a reference point (WGS-84).

Offsets are computed on the ellipsoid with pyproj's geodesic solver (Karney's algorithm): east and
north are the geodesic distance along its initial azimuth from the reference, i.e. an azimuthal
equidistant projection at the reference, which is within centimetres of the tangent plane at 20 km.
Every position the service projects (tracks, the picture the policy sees) goes through it.

:func:`nearby_offset` is the one flat-earth shortcut, for two checks that only compare distances
of a few kilometres against tolerances of tens of metres and run once per report or per track at
every fix: the plausibility of successive reports of one aircraft and the ranking of aircraft
waiting for a place in a full track table. Why not pyproj there: ``python bench/geodesy.py``
measures pyproj at over three times the shortcut's CPU cost for the 50 tracks of a full table, the
difference about a tenth of the 1 ms a decision may take, for results that differ by under a metre
at 3 km (the figures: docs/benchmarks.md).
"""

from __future__ import annotations

import numpy as np
from pyproj import Geod

Degrees = np.ndarray | float
Metres = np.ndarray | float

_WGS84 = Geod(ellps="WGS84")
_WGS84_A_M = 6_378_137.0
_WGS84_E2 = 6.694_379_990_14e-3


def east_north_offset(
    ref_lat_deg: Degrees, ref_lon_deg: Degrees, lat_deg: Degrees, lon_deg: Degrees
) -> tuple[np.ndarray, np.ndarray]:
    """East and north (m) of points from the reference point; arrays broadcast."""
    if np.ndim(ref_lat_deg) == np.ndim(ref_lon_deg) == 0 and np.ndim(lat_deg) == np.ndim(lon_deg) == 1:
        return offsets_from(float(ref_lat_deg), float(ref_lon_deg), lat_deg, lon_deg)
    ref_lat, ref_lon, lat, lon = _float_arrays(ref_lat_deg, ref_lon_deg, lat_deg, lon_deg)
    azimuth_deg, _, distance_m = _WGS84.inv(ref_lon, ref_lat, lon, lat)
    return _east_north(azimuth_deg, distance_m)


def offsets_from(
    ref_lat_deg: float, ref_lon_deg: float, lat_deg: np.ndarray, lon_deg: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`east_north_offset` of points (1-D arrays) from one reference point (the ownship at
    every fix): fresh arrays that pyproj overwrites with its results (inplace), which spares it
    copying each input."""
    count = len(lat_deg)
    lon, lat = np.array(lon_deg, dtype=np.float64), np.array(lat_deg, dtype=np.float64)
    ref_lon = np.full(count, ref_lon_deg, dtype=np.float64)
    ref_lat = np.full(count, ref_lat_deg, dtype=np.float64)
    azimuth_deg, _, distance_m = _WGS84.inv(ref_lon, ref_lat, lon, lat, inplace=True)
    return _east_north(azimuth_deg, distance_m)


def _east_north(azimuth_deg: np.ndarray, distance_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    azimuth = np.radians(azimuth_deg)
    return distance_m * np.sin(azimuth), distance_m * np.cos(azimuth)


def offset_to_lat_lon(
    ref_lat_deg: Degrees, ref_lon_deg: Degrees, east_m: Metres, north_m: Metres
) -> tuple[np.ndarray, np.ndarray]:
    """Latitude and longitude (deg) of points east/north (m) of the reference point."""
    ref_lat, ref_lon, east, north = _float_arrays(ref_lat_deg, ref_lon_deg, east_m, north_m)
    azimuth_deg = np.degrees(np.arctan2(east, north))
    lon, lat, _ = _WGS84.fwd(ref_lon, ref_lat, azimuth_deg, np.hypot(east, north))
    return lat, lon


def metres_per_degree(lat_deg: Degrees) -> tuple[np.ndarray, np.ndarray]:
    """Metres per degree of longitude and of latitude at ``lat_deg`` on the WGS-84 ellipsoid (from
    its prime-vertical and meridian radii there)."""
    phi = np.radians(lat_deg)
    w2 = 1.0 - _WGS84_E2 * np.sin(phi) ** 2
    meridian_m = _WGS84_A_M * (1.0 - _WGS84_E2) / w2**1.5
    normal_m = _WGS84_A_M / np.sqrt(w2)
    return np.radians(normal_m * np.cos(phi)), np.radians(meridian_m)


def nearby_offset(
    ref_lat_deg: Degrees, ref_lon_deg: Degrees, lat_deg: Degrees, lon_deg: Degrees
) -> tuple[np.ndarray, np.ndarray]:
    """East and north (m) on the plane tangent at the reference, scaled by :func:`metres_per_degree`
    there: off :func:`east_north_offset` by at most 0.1 m at 1 km and 0.9 m at 3 km at 47°, 1.1 m
    and 9.3 m up to ±85° latitude (tested), for short distances only. Arrays broadcast."""
    east_per_deg, north_per_deg = metres_per_degree(ref_lat_deg)
    east = wrap_lon_deg(np.subtract(lon_deg, ref_lon_deg)) * east_per_deg
    return east, np.subtract(lat_deg, ref_lat_deg) * north_per_deg


def wrap_lon_deg(delta_deg: Degrees) -> Degrees:
    """A longitude difference into [-180, 180) degrees (across the antimeridian)."""
    return (delta_deg + 180.0) % 360.0 - 180.0


def _float_arrays(*values: Degrees | Metres) -> list[np.ndarray]:
    arrays = [np.asarray(v, dtype=np.float64) for v in values]
    shape = np.broadcast_shapes(*(a.shape for a in arrays))
    return [
        a if a.shape == shape else np.full(shape, a) if not a.ndim else np.broadcast_to(a, shape)
        for a in arrays
    ]
