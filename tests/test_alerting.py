"""Closest-approach maths, the vertical filter, threat levels and hysteresis."""

import math

import numpy as np
import pytest

from daa_service.alerting import Alerter, CpaDetector, Detection, StackedThresholds, ThreatLevel, Threshold
from daa_service.core.geometry import closest_approach
from daa_service.tracks import Projection


def projection(rel_pos, rel_vel, dz=0.0, dvz=0.0):
    rel_pos = np.atleast_2d(np.asarray(rel_pos, float))
    count = len(rel_pos)
    return Projection(
        keys=[(0, i) for i in range(count)],
        position=rel_pos,
        velocity=np.atleast_2d(np.asarray(rel_vel, float)),
        relative_velocity=np.atleast_2d(np.asarray(rel_vel, float)),
        altitude_delta_m=np.full(count, dz, float),
        vertical_rate_delta_mps=np.full(count, dvz, float),
        age_s=np.zeros(count),
    )


def test_cpa_head_on_offset_crossing_and_opening():
    t, d = closest_approach(
        np.array([[1000.0, 0.0], [1000.0, 100.0]]), np.array([[-25.0, 0.0], [-20.0, 0.0]])
    )
    np.testing.assert_allclose(t, [40.0, 50.0])
    np.testing.assert_allclose(d, [0.0, 100.0])
    # 90° crossing: intruder 600 m north flying east-to-west across our path, ownship east
    t, d = closest_approach(np.array([0.0, 600.0]), np.array([0.0, -30.0]) - np.array([10.0, 0.0]))
    expected_t = 600.0 * 30.0 / (30.0**2 + 10.0**2)
    assert t == pytest.approx(expected_t)
    assert d == pytest.approx(abs(600.0 * 10.0) / math.hypot(10.0, 30.0))
    t, d = closest_approach(np.array([300.0, 0.0]), np.array([5.0, 0.0]))  # opening
    assert t == 0.0 and d == pytest.approx(300.0)
    t, d = closest_approach(np.array([3000.0, 0.0]), np.array([-10.0, 0.0]), horizon_s=60.0)
    assert t == 60.0 and d == pytest.approx(2400.0)  # beyond the horizon: range at the horizon


def test_vertical_filter():
    detector = CpaDetector(horizon_s=60.0, vertical_threshold_m=300.0)
    near = detector.detect(projection([1000.0, 0.0], [-20.0, 0.0], dz=250.0))
    far = detector.detect(projection([1000.0, 0.0], [-20.0, 0.0], dz=500.0))
    converging = detector.detect(projection([1000.0, 0.0], [-20.0, 0.0], dz=500.0, dvz=-10.0))
    unknown = detector.detect(projection([1000.0, 0.0], [-20.0, 0.0], dz=float("nan")))
    assert near.vertically_close[0] and not far.vertically_close[0]
    assert converging.vertically_close[0]  # 500 m apart now, 0 m at CPA (50 s)
    assert converging.vertical_m[0] == pytest.approx(0.0)
    assert unknown.vertically_close[0]  # unknown altitude is treated as co-altitude


def alerter(hold_s=2.0):
    return Alerter(
        CpaDetector(60.0, 300.0), low=Threshold(60.0, 300.0), high=Threshold(30.0, 150.0), hold_s=hold_s
    )


def test_levels_from_thresholds():
    a = alerter()
    levels = a.raw_levels(
        a.detector.detect(
            projection(
                [[500.0, 0.0], [500.0, 200.0], [1600.0, 0.0], [500.0, 400.0], [300.0, 0.0]],
                [[-20.0, 0.0], [-20.0, 0.0], [-20.0, 0.0], [-20.0, 0.0], [20.0, 0.0]],
            )
        )
    )
    # head-on in 25 s: HIGH; 200 m miss: LOW; CPA in 80 s (400 m off at the horizon): NONE;
    # 400 m miss: NONE; opening at 300 m: LOW
    assert levels.tolist() == [2, 1, 0, 0, 1]


def test_a_vertical_limit_counts_the_altitude_difference_at_the_closest_approach():
    """HIGH with a 61 m vertical limit: 50 m above at the closest approach is within it, 100 m is not
    (a LOW without a limit still reports it), converging from 200 m to 0 m is, unknown altitude is."""
    a = Alerter(
        CpaDetector(60.0, 300.0), low=Threshold(60.0, 300.0), high=Threshold(30.0, 150.0, 61.0), hold_s=2.0
    )
    head_on = ([500.0, 0.0], [-20.0, 0.0])  # closest approach in 25 s
    cases = {50.0: (50.0, 0.0), 100.0: (100.0, 0.0), "converging": (200.0, -8.0), "unknown": (math.nan, 0.0)}
    levels = {
        name: int(a.raw_levels(a.detector.detect(projection(*head_on, dz=dz, dvz=dvz)))[0])
        for name, (dz, dvz) in cases.items()
    }
    assert levels == {50.0: 2, 100.0: 1, "converging": 2, "unknown": 2}


def test_the_distance_modifier_can_reach_farther_than_the_miss_distance():
    """An intruder overtaking at 10 m/s from 400 m (closest approach in 40 s, beyond 25 s) is HIGH
    once it is within the threshold's range (457 m), although the miss distance limit is 229 m."""
    overtaking = CpaDetector(60.0, 300.0).detect(projection([-400.0, 0.0], [10.0, 0.0]))
    late = Threshold(25.0, 228.6)
    modified = Threshold(25.0, 228.6, range_m=457.2)
    assert StackedThresholds(((ThreatLevel.HIGH, late),)).levels(overtaking).tolist() == [0]
    assert StackedThresholds(((ThreatLevel.HIGH, modified),)).levels(overtaking).tolist() == [2]


def level(alerter, now_s, projection):
    (value,) = alerter.update(now_s, projection).level
    return ThreatLevel(int(value))


def test_hysteresis_upgrades_at_once_downgrades_after_hold():
    a = alerter(hold_s=2.0)
    high, low, none = (
        projection([500.0, 0.0], [-20.0, 0.0]),
        projection([500.0, 200.0], [-20.0, 0.0]),
        projection([5000.0, 0.0], [-20.0, 0.0]),
    )
    assert level(a, 0.0, low) is ThreatLevel.LOW
    assert level(a, 0.1, high) is ThreatLevel.HIGH  # at once
    assert level(a, 1.0, none) is ThreatLevel.HIGH
    assert level(a, 2.0, none) is ThreatLevel.HIGH  # 1.9 s < hold
    assert level(a, 2.2, none) is ThreatLevel.NONE  # held 2.1 s
    assert level(a, 2.3, high) is ThreatLevel.HIGH
    assert level(a, 2.4, low) is ThreatLevel.HIGH
    assert level(a, 3.0, high) is ThreatLevel.HIGH  # support renewed at 3.0
    assert level(a, 4.5, low) is ThreatLevel.HIGH
    assert level(a, 5.0, low) is ThreatLevel.LOW
    gone = projection(np.zeros((0, 2)), np.zeros((0, 2)))
    assert len(a.update(5.1, gone)) == 0  # the track is gone: its state is dropped
    assert level(a, 5.2, low) is ThreatLevel.LOW


def test_an_intruder_already_within_the_distance_is_a_threat_before_the_time_limit():
    """Overtaking from behind at 2 m/s closure: the closest approach is beyond both time limits, but an
    intruder already within a level's distance, whose closest approach is within it too, reaches it."""
    a = alerter()
    levels = a.raw_levels(
        a.detector.detect(projection([[0.0, -140.0], [0.0, -160.0]], [[0.0, 2.0], [0.0, 2.0]]))
    )
    assert levels.tolist() == [2, 1]  # 140 m: within 150 m, HIGH; 160 m: within 300 m only, LOW


@pytest.mark.parametrize("shape", [(40,), (6, 7)])
def test_stacked_thresholds_give_the_highest_level_whose_threshold_holds(shape):
    # Every level's test at once (stacked thresholds) against each threshold tested on its own.
    rng = np.random.default_rng(len(shape))
    vertical = rng.uniform(0.0, 200.0, shape)
    vertical[rng.random(shape) < 0.2] = np.nan  # unknown altitude: within any vertical limit
    detection = Detection(
        time_s=rng.uniform(0.0, 60.0, shape),
        distance_m=rng.uniform(0.0, 400.0, shape),
        range_m=rng.uniform(0.0, 3000.0, shape),
        vertical_m=vertical,
        vertically_close=rng.random(shape) < 0.8,
    )
    thresholds = (
        (ThreatLevel.LOW, Threshold(50.0, 300.0)),
        (ThreatLevel.HIGH, Threshold(25.0, 150.0, 61.0, 400.0, keep_vertical_m=200.0)),
    )
    held = np.where(rng.random(shape) < 0.8, int(ThreatLevel.HIGH), rng.integers(0, 2, shape))

    def expected_levels(held):
        expected = np.zeros(shape, dtype=np.int64)
        for level, limit in thresholds:
            soon = (detection.time_s <= limit.time_s) | (detection.range_m <= limit.modifier_m)
            vertical = np.where(held >= int(level), limit.kept_vertical_m, limit.vertical_m)
            within = (detection.distance_m <= limit.distance_m) & ~(detection.vertical_m > vertical)
            expected = np.where(soon & within & detection.vertically_close, int(level), expected)
        return expected

    expected = expected_levels(np.zeros(shape, dtype=np.int64))
    assert (expected == ThreatLevel.HIGH).any() and (expected == ThreatLevel.LOW).any()
    np.testing.assert_array_equal(StackedThresholds(tuple(thresholds)).levels(detection), expected)
    kept = expected_levels(held)  # held levels within their keep limit
    assert (kept > expected).any()
    np.testing.assert_array_equal(StackedThresholds(tuple(thresholds)).levels(detection, held), kept)
    assert StackedThresholds(()).levels(detection).tolist() == np.zeros(shape, dtype=np.int64).tolist()


def test_a_held_level_is_kept_within_its_keep_limit():
    """HIGH raised within 45.7 m vertically at the closest approach and kept within 61 m: a threat
    passing 50 m above is not raised; one raised at 40 m stays HIGH at 50 m and falls after the hold
    once it will pass 70 m above."""
    a = Alerter(
        CpaDetector(60.0, 300.0), low=Threshold(60.0, 300.0),
        high=Threshold(30.0, 150.0, 45.72, keep_vertical_m=60.96), hold_s=2.0,
    )  # fmt: skip
    head_on = ([500.0, 0.0], [-20.0, 0.0])
    assert level(a, 0.0, projection(*head_on, dz=50.0)) is ThreatLevel.LOW
    assert level(a, 1.0, projection(*head_on, dz=40.0)) is ThreatLevel.HIGH
    assert [level(a, t, projection(*head_on, dz=50.0)) for t in (2.0, 5.0)] == [ThreatLevel.HIGH] * 2
    assert [level(a, t, projection(*head_on, dz=70.0)) for t in (6.0, 6.5)] == [ThreatLevel.HIGH] * 2
    assert level(a, 7.0, projection(*head_on, dz=70.0)) is ThreatLevel.LOW  # 2 s without support
