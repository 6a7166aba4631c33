"""Tracks: projection to ownship time, staleness, the bounded table, ownship fallbacks."""

import math

import numpy as np
import pytest

from daa_service.decode import Attitude, OwnshipFix, TrafficReport, TrafficSource, VfrHud
from daa_service.geodesy import offset_to_lat_lon
from daa_service.tracks import OwnshipEstimator, TrackTable

LAT0, LON0 = 47.0, 8.0


def ownship(time_s, east=0.0, north=0.0, v=(10.0, 0.0)):
    lat, lon = offset_to_lat_lon(LAT0, LON0, east, north)
    return OwnshipEstimator().fix(OwnshipFix(time_s, float(lat), float(lon), 100.0, v[0], v[1], 0.0, None))


def report(ident, time_s, east, north, v=(-10.0, 0.0), alt=100.0):
    lat, lon = offset_to_lat_lon(LAT0, LON0, east, north)
    return TrafficReport(TrafficSource.ADSB, ident, time_s, float(lat), float(lon), alt, v[0], v[1], 0.0)


def test_projection_to_ownship_time_relative_to_ownship():
    table = TrackTable()
    table.update(report(1, 9.0, 1000.0, 200.0, v=(-20.0, 5.0)))
    projection = table.project(ownship(10.0, east=100.0))
    assert projection.keys == [(0, 1)]
    # 1 s of constant velocity, then relative to the ownship 100 m east
    np.testing.assert_allclose(projection.position[0], [1000.0 - 20.0 - 100.0, 205.0], atol=0.05)
    np.testing.assert_allclose(projection.relative_velocity[0], [-30.0, 5.0])
    assert projection.age_s[0] == pytest.approx(1.0)
    assert projection.altitude_delta_m[0] == pytest.approx(0.0)


def test_unknown_altitude_is_nan():
    table = TrackTable()
    table.update(report(1, 0.0, 500.0, 0.0, alt=None))
    assert math.isnan(table.project(ownship(0.0)).altitude_delta_m[0])


def test_stale_tracks_dropped_and_newer_reports_replace():
    table = TrackTable(stale_s=5.0)
    table.update(report(1, 0.0, 500.0, 0.0))
    table.update(report(2, 4.0, 800.0, 0.0))
    assert not table.update(report(2, 3.0, 900.0, 0.0))  # older than the track: dropped
    assert table.update(report(2, 4.5, 790.0, 0.0))
    projection = table.project(ownship(5.5))
    assert projection.keys == [(0, 2)]
    assert table.dropped == {"out_of_order": 1, "stale": 1}


def test_full_table_keeps_the_most_threatening():
    table = TrackTable(max_tracks=3, horizon_s=60.0)
    # Ownship east at 10 m/s. Head-on threats at 0 m, 100 m, 400 m miss distance.
    for ident, miss in ((1, 0.0), (2, 100.0), (3, 400.0)):
        assert table.update(report(ident, 0.0, 1000.0, miss))
    table.project(ownship(0.0))
    # Newcomers wait for the next projection, at most max_tracks of them; when the waiting room is
    # full, a newcomer takes the place of the least threatening one waiting (a rough estimate).
    assert table.update(report(4, 0.0, 1000.0, 50.0))  # more threatening than the 400 m one
    assert table.update(report(5, 0.0, 1000.0, 3000.0))  # less threatening than all
    assert table.update(report(6, 0.0, 1000.0, 20.0, alt=2000.0))  # close, but far above
    assert table.update(report(7, 0.0, 1000.0, 10.0))  # takes the place of 6 (vertically apart)
    assert not table.update(report(8, 0.0, 1000.0, 6000.0))  # less threatening than every one waiting
    assert table.update(report(2, 0.1, 1000.0, 100.0))  # known aircraft always update
    projection = table.project(ownship(0.2))
    assert set(table.keys) == {(0, 1), (0, 4), (0, 7)}
    assert projection.keys == [(0, 1), (0, 4), (0, 7)]
    assert table.dropped == {"evicted": 2, "table_full": 3}
    np.testing.assert_allclose(projection.position[1], [1000.0 - 10.0 * 0.2, 50.0], atol=0.05)
    assert table.update(report(2, 0.5, 1000.0, 100.0))  # waits again, and is still not threatening enough
    projection = table.project(ownship(0.6))
    assert (0, 2) not in table and len(table) == 3
    assert table.dropped == {"evicted": 2, "table_full": 4}
    # the tracks held, as projected when nobody waits
    alone = table.project(ownship(0.6))
    assert projection.keys == alone.keys == table.keys
    for field in ("position", "velocity", "altitude_delta_m", "cpa_distance_m", "speed_mps"):
        np.testing.assert_array_equal(getattr(projection, field), getattr(alone, field))


def test_ownship_course_from_velocity_and_fallbacks():
    estimator = OwnshipEstimator()
    moving = estimator.fix(OwnshipFix(1.0, LAT0, LON0, 0.0, 0.0, -12.0, 0.0, 0.3))
    assert moving.course_rad == pytest.approx(math.pi)  # velocity wins over the reported heading
    assert moving.ground_speed_mps == pytest.approx(12.0)
    estimator.attitude(Attitude(1.0))
    estimator.vfr_hud(VfrHud(8.0, 2.0))
    hovering = estimator.fix(OwnshipFix(2.0, LAT0, LON0, 0.0, 0.1, 0.0, 0.0, None))
    assert hovering.course_rad == pytest.approx(1.0)  # no hdg: ATTITUDE yaw
    assert hovering.ground_speed_mps == pytest.approx(8.0)  # VFR_HUD ground speed
    np.testing.assert_allclose(hovering.velocity, 8.0 * np.array([math.sin(1.0), math.cos(1.0)]))
    only_hud = OwnshipEstimator()
    only_hud.vfr_hud(VfrHud(5.0, 0.5))
    assert only_hud.fix(OwnshipFix(3.0, LAT0, LON0, 0.0, 0.0, 0.0, None, None)).course_rad == pytest.approx(
        0.5
    )
