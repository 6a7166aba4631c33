"""Geodesy against references computed independently: WGS-84 ECEF → local ENU, written out here.

The reference converts both points to Earth-centred coordinates with the textbook WGS-84 formulas
and rotates the difference into the East-North-Up frame at the reference point; its horizontal
part is the tangent-plane offset, which differs from the function's geodesic offset by
d³/(6R²) ≈ 3 cm at 20 km, so 1 m is a meaningful bound.
"""

import numpy as np
import pytest
from pyproj import Geod

from daa_service.geodesy import (
    TangentPlane,
    east_north_offset,
    nearby_offset,
    offset_to_lat_lon,
    surface_ecef,
)

A = 6378137.0
F = 1 / 298.257223563
E2 = F * (2 - F)


def ecef(lat_deg, lon_deg, h=0.0):
    lat, lon = np.radians(lat_deg), np.radians(lon_deg)
    n = A / np.sqrt(1 - E2 * np.sin(lat) ** 2)
    return np.array(
        [
            (n + h) * np.cos(lat) * np.cos(lon),
            (n + h) * np.cos(lat) * np.sin(lon),
            (n * (1 - E2) + h) * np.sin(lat),
        ]
    )


def enu_reference(ref_lat, ref_lon, lat, lon):
    d = ecef(lat, lon) - ecef(ref_lat, ref_lon)
    phi, lam = np.radians(ref_lat), np.radians(ref_lon)
    east = -np.sin(lam) * d[0] + np.cos(lam) * d[1]
    north = -np.sin(phi) * np.cos(lam) * d[0] - np.sin(phi) * np.sin(lam) * d[1] + np.cos(phi) * d[2]
    return east, north


REFERENCES = [(0.0, 0.0), (47.3977, 8.5456), (-70.0, 120.0), (60.0, 179.9), (-33.9, -70.6)]


@pytest.mark.parametrize(("ref_lat", "ref_lon"), REFERENCES)
@pytest.mark.parametrize("bearing_deg", [0.0, 45.0, 135.0, 200.0, 290.0])
def test_offset_matches_tangent_plane_within_1m_at_20km(ref_lat, ref_lon, bearing_deg):
    # Place a point about 20 km away along the bearing, with a crude spherical step (any point will do).
    distance = 20_000.0
    b = np.radians(bearing_deg)
    lat = ref_lat + np.degrees(distance * np.cos(b) / A)
    lon = ref_lon + np.degrees(distance * np.sin(b) / (A * np.cos(np.radians(ref_lat))))
    lon = (lon + 180.0) % 360.0 - 180.0  # across the antimeridian
    east, north = east_north_offset(ref_lat, ref_lon, lat, lon)
    ref_east, ref_north = enu_reference(ref_lat, ref_lon, lat, lon)
    assert np.hypot(ref_east, ref_north) > 19_000.0
    assert abs(east - ref_east) < 1.0 and abs(north - ref_north) < 1.0


def test_published_meridian_arc():
    # One degree of latitude at the equator on WGS-84: 110 574.3 m (meridian arc, published tables).
    east, north = east_north_offset(0.0, 0.0, 1.0, 0.0)
    assert abs(east) < 1e-6
    assert north == pytest.approx(110_574.3, abs=0.5)


def test_round_trip_and_vectorised():
    east = np.array([0.0, 1500.0, -20_000.0, 7.0])
    north = np.array([0.0, -800.0, 12_000.0, 19_999.0])
    lat, lon = offset_to_lat_lon(47.0, 8.0, east, north)
    back_east, back_north = east_north_offset(47.0, 8.0, lat, lon)
    np.testing.assert_allclose(back_east, east, atol=1e-3)
    np.testing.assert_allclose(back_north, north, atol=1e-3)


@pytest.mark.parametrize(("distance_m", "bound_m"), [(1000.0, 1.1), (3000.0, 9.3)])
@pytest.mark.parametrize("ref_lat", [0.0, 47.0, 70.0, -85.0, 85.0])
@pytest.mark.parametrize("ref_lon", [8.0, 179.99])
def test_the_flat_shortcut_stays_within_its_bound_of_the_geodesic(distance_m, bound_m, ref_lat, ref_lon):
    # The shortcut serves checks whose tolerances are 150 m (a report's plausible jump) and a rough
    # ranking; the bound is what its docstring promises, at every bearing and across the antimeridian.
    bearing = np.radians(np.arange(0.0, 360.0, 15.0))
    lat, lon = offset_to_lat_lon(ref_lat, ref_lon, distance_m * np.sin(bearing), distance_m * np.cos(bearing))
    east, north = east_north_offset(ref_lat, ref_lon, lat, lon)
    flat_east, flat_north = nearby_offset(ref_lat, ref_lon, lat, lon)
    assert np.hypot(flat_east - east, flat_north - north).max() <= bound_m


@pytest.mark.parametrize(
    ("distance_m", "bound_m"), [(3_000.0, 1e-4), (30_000.0, 1e-3), (100_000.0, 0.02), (300_000.0, 0.5)]
)
@pytest.mark.parametrize("ref_lat", [0.0, 47.0, -70.0, 85.0, 89.9])
@pytest.mark.parametrize("ref_lon", [8.0, 179.99])
def test_the_tangent_plane_stays_within_its_bound_of_the_geodesic(distance_m, bound_m, ref_lat, ref_lon):
    # The track table projects every track with it at every fix: the bound is its docstring's, at
    # every bearing and distance up to the one given (ADS-B is heard to a few hundred kilometres),
    # across the antimeridian and next to the pole, against pyproj's geodesic (Karney).
    bearing = np.radians(np.arange(0.0, 360.0, 7.5))
    distance = np.linspace(0.0, distance_m, 11)[:, None]
    east_true, north_true = (distance * np.sin(bearing)).ravel(), (distance * np.cos(bearing)).ravel()
    lat, lon = offset_to_lat_lon(ref_lat, ref_lon, east_true, north_true)
    points = np.array([surface_ecef(a, b) for a, b in zip(lat.tolist(), lon.tolist(), strict=True)])
    east, north = TangentPlane(ref_lat, ref_lon).offsets(points).T
    geodesic_east, geodesic_north = east_north_offset(ref_lat, ref_lon, lat, lon)
    assert np.hypot(east - geodesic_east, north - geodesic_north).max() <= bound_m


@pytest.mark.parametrize("ref_lat", [0.0, 47.0, -85.0])
def test_the_tangent_plane_never_brings_a_far_point_near(ref_lat):
    # A report from the other side of the earth (a bad position) must stay far: within 1 % of its
    # geodesic distance at any range, up to nearly the antipode.
    rng = np.random.default_rng(0)
    distance = rng.uniform(300e3, 19_900e3, 400)
    bearing = rng.uniform(0.0, 2 * np.pi, 400)
    lat, lon = offset_to_lat_lon(ref_lat, 8.0, distance * np.sin(bearing), distance * np.cos(bearing))
    points = np.array([surface_ecef(a, b) for a, b in zip(lat.tolist(), lon.tolist(), strict=True)])
    east, north = TangentPlane(ref_lat, 8.0).offsets(points).T
    _, _, geodesic = Geod(ellps="WGS84").inv(np.full(400, 8.0), np.full(400, ref_lat), lon, lat)
    assert (np.abs(np.hypot(east, north) - geodesic) <= 0.01 * geodesic).all()
