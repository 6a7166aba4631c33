"""Geodetic positions ↔ a local East-North plane centred on a reference point (WGS-84).

:func:`east_north_offset` solves on the ellipsoid with pyproj's geodesic solver (Karney's
algorithm): east and north are the geodesic distance along its initial azimuth from the reference,
i.e. an azimuthal equidistant projection at the reference.

:class:`TangentPlane` is the same projection for the track table at every ownship fix, without a
geodesic solve per track: each report's point on the ellipsoid (:func:`surface_ecef`, Earth-centred
coordinates) is computed once when the report arrives; at a fix, one matrix product rotates every
track's offset from the ownship into east, north and up at the ownship, and the chord is bent onto
the sphere of the ellipsoid's mean radius of curvature there. Off the geodesic by under 1 mm up to
30 km, 2 cm at 100 km, 0.5 m at 300 km and 1 % at any range (tested against pyproj).

:func:`nearby_offset` is a flat-earth shortcut for the plausibility of successive reports of one
aircraft and the ranking of aircraft waiting for a place in a full track table: distances of a few
kilometres against tolerances of tens of metres, on each report as it arrives (plain floats).
"""

from __future__ import annotations

import math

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
        # One reference (the ownship) and its points: fresh arrays that pyproj overwrites with its
        # results (inplace), which spares it copying each input.
        count = len(lat_deg)
        lon, lat = np.array(lon_deg, dtype=np.float64), np.array(lat_deg, dtype=np.float64)
        ref_lon = np.full(count, ref_lon_deg, dtype=np.float64)
        ref_lat = np.full(count, ref_lat_deg, dtype=np.float64)
        azimuth_deg, _, distance_m = _WGS84.inv(ref_lon, ref_lat, lon, lat, inplace=True)
    else:
        ref_lat, ref_lon, lat, lon = _float_arrays(ref_lat_deg, ref_lon_deg, lat_deg, lon_deg)
        azimuth_deg, _, distance_m = _WGS84.inv(ref_lon, ref_lat, lon, lat)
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


def metres_per_degree(lat_deg: float) -> tuple[float, float]:
    """Metres per degree of longitude and of latitude at ``lat_deg`` on the WGS-84 ellipsoid (from
    its prime-vertical and meridian radii there)."""
    meridian_m, normal_m = _radii_m(lat_deg)
    return math.radians(normal_m * math.cos(math.radians(lat_deg))), math.radians(meridian_m)


def nearby_offset(
    ref_lat_deg: float, ref_lon_deg: float, lat_deg: Degrees, lon_deg: Degrees
) -> tuple[Degrees, Degrees]:
    """East and north (m) on the plane tangent at the reference, scaled by :func:`metres_per_degree`
    there: off :func:`east_north_offset` by at most 0.1 m at 1 km and 0.9 m at 3 km at 47°, 1.1 m
    and 9.3 m up to ±85° latitude (tested), for short distances only. Floats, or arrays of points."""
    east_per_deg, north_per_deg = metres_per_degree(ref_lat_deg)
    return wrap_lon_deg(lon_deg - ref_lon_deg) * east_per_deg, (lat_deg - ref_lat_deg) * north_per_deg


def surface_ecef(lat_deg: float, lon_deg: float) -> tuple[float, float, float]:
    """Earth-centred, Earth-fixed coordinates (m) of the point of the WGS-84 ellipsoid at that
    latitude and longitude (height 0: offsets along the surface do not depend on altitude)."""
    phi, lam = math.radians(lat_deg), math.radians(lon_deg)
    sin_phi, cos_phi = math.sin(phi), math.cos(phi)
    normal_m = _WGS84_A_M / math.sqrt(1.0 - _WGS84_E2 * sin_phi * sin_phi)
    return (
        normal_m * cos_phi * math.cos(lam),
        normal_m * cos_phi * math.sin(lam),
        normal_m * (1.0 - _WGS84_E2) * sin_phi,
    )


class TangentPlane:
    """East and north (m) of points from a reference point, given their :func:`surface_ecef`: the
    azimuthal equidistant offsets of :func:`east_north_offset` (see the module docstring)."""

    def __init__(self, ref_lat_deg: float, ref_lon_deg: float) -> None:
        self.origin = np.array(surface_ecef(ref_lat_deg, ref_lon_deg))
        phi, lam = math.radians(ref_lat_deg), math.radians(ref_lon_deg)
        sin_phi, cos_phi, sin_lam, cos_lam = math.sin(phi), math.cos(phi), math.sin(lam), math.cos(lam)
        self.rotation = np.array(
            [
                [-sin_lam, -sin_phi * cos_lam, cos_phi * cos_lam],
                [cos_lam, -sin_phi * sin_lam, cos_phi * sin_lam],
                [0.0, cos_phi, sin_phi],
            ]
        )  # columns: east, north, up at the reference
        meridian_m, normal_m = _radii_m(ref_lat_deg)
        self.radius_m = math.sqrt(meridian_m * normal_m)

    def offsets(self, ecef_m: np.ndarray) -> np.ndarray:
        """East and north (K, 2) of points (K, 3): the tangent-plane offset lengthened from the
        chord's projection to the arc, on the sphere of radius ``radius_m``."""
        enu = (ecef_m - self.origin) @ self.rotation
        east, north, up = enu.T
        chord = np.hypot(east, north)
        arc = np.arctan2(chord, up + self.radius_m)
        arc *= self.radius_m
        if chord.all():  # the scale; at the reference 0 · 0
            np.divide(arc, chord, out=arc)
        else:
            np.divide(arc, chord, out=arc, where=chord > 0.0)
        return enu[:, :2] * arc[:, None]


def _radii_m(lat_deg: float) -> tuple[float, float]:
    """Meridian and prime-vertical radii of curvature (m) of the WGS-84 ellipsoid at ``lat_deg``."""
    sin_phi = math.sin(math.radians(lat_deg))
    w2 = 1.0 - _WGS84_E2 * sin_phi * sin_phi
    return _WGS84_A_M * (1.0 - _WGS84_E2) / w2**1.5, _WGS84_A_M / math.sqrt(w2)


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
