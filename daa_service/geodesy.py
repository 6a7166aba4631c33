"""Geodetic positions ↔ a local East-North plane centred on a reference point (WGS-84).

Offsets are computed on the ellipsoid with pyproj's geodesic solver (Karney's algorithm): east and
north are the geodesic distance along its initial azimuth from the reference, i.e. an azimuthal
equidistant projection at the reference, which is within centimetres of the tangent plane at 20 km.
"""

from __future__ import annotations

import numpy as np
from pyproj import Geod

_WGS84 = Geod(ellps="WGS84")


def east_north_offset(
    ref_lat_deg: np.ndarray | float,
    ref_lon_deg: np.ndarray | float,
    lat_deg: np.ndarray | float,
    lon_deg: np.ndarray | float,
) -> tuple[np.ndarray, np.ndarray]:
    """East and north (m) of points from the reference point; arrays broadcast."""
    ref_lat, ref_lon, lat, lon = _float_arrays(ref_lat_deg, ref_lon_deg, lat_deg, lon_deg)
    azimuth_deg, _, distance_m = _WGS84.inv(ref_lon, ref_lat, lon, lat)
    azimuth = np.radians(azimuth_deg)
    return distance_m * np.sin(azimuth), distance_m * np.cos(azimuth)


def offset_to_lat_lon(
    ref_lat_deg: np.ndarray | float,
    ref_lon_deg: np.ndarray | float,
    east_m: np.ndarray | float,
    north_m: np.ndarray | float,
) -> tuple[np.ndarray, np.ndarray]:
    """Latitude and longitude (deg) of points east/north (m) of the reference point."""
    ref_lat, ref_lon, east, north = _float_arrays(ref_lat_deg, ref_lon_deg, east_m, north_m)
    azimuth_deg = np.degrees(np.arctan2(east, north))
    lon, lat, _ = _WGS84.fwd(ref_lon, ref_lat, azimuth_deg, np.hypot(east, north))
    return lat, lon


def _float_arrays(*values: np.ndarray | float) -> list[np.ndarray]:
    return np.broadcast_arrays(*(np.asarray(v, dtype=np.float64) for v in values))
