"""The envelope monitor and the fallback resolver: each trigger, and the resolver's choice."""

import json
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from daa_service import monitor
from daa_service.core import geometry
from daa_service.core.geometry import closest_approach_xy
from daa_service.monitor import Bands, EnvelopeMonitor, FallbackReason, HeadingBandsResolver
from daa_service.policy import Envelope, load_policy
from tests.support.harness import HEAD_ON, Harness
from tests.support.policies import fixed_action_policy, shipped_policy

ENVELOPE = Envelope(
    ownship_speed_mps=(10.0, 15.0),
    intruder_speed_mps=(10.0, 16.0),
    max_intruders=1,
    protected_radius_m=50.0,
    dt_s=1.0,
)


def test_envelope_triggers():
    monitor = EnvelopeMonitor(ENVELOPE, HeadingBandsResolver(60.0, 50.0), late_s=10.0)
    assert monitor.outside(12.0, np.array([13.0])) is None
    assert monitor.outside(16.4, np.array([13.0])) is None  # within the 10 % margin
    assert monitor.outside(25.0, np.array([13.0])) is FallbackReason.OWNSHIP_SPEED
    assert monitor.outside(12.0, np.array([60.0])) is FallbackReason.INTRUDER_SPEED
    assert monitor.outside(12.0, np.array([13.0, 12.0])) is FallbackReason.INTRUDERS
    assert EnvelopeMonitor(None, HeadingBandsResolver(60.0, 50.0), 10.0).outside(99.0, np.ones(9)) is None


def test_the_resolver_takes_the_clear_heading_nearest_the_intended_course():
    resolver = HeadingBandsResolver(horizon_s=60.0, protected_radius_m=50.0)
    position, velocity = np.array([[500.0, 0.0]]), np.array([[-13.0, 0.0]])  # head-on, flying east
    bands = resolver.bands(12.0, position, velocity)
    heading, clear = resolver.resolve(bands, math.pi / 2, math.pi / 2)
    assert clear
    assert (
        bands.separation_m[np.argmin(np.abs(bands.heading_rad - math.pi / 2))] < 1.0
    )  # straight on: collision
    deviation = math.degrees(abs(math.remainder(heading - math.pi / 2, 2 * math.pi)))
    assert 0.0 < deviation <= 15.0 + 1e-6  # the first clear band off the course
    others = bands.separation_m > 50.0
    nearer = np.abs(
        np.degrees(np.remainder(bands.heading_rad - math.pi / 2 + math.pi, 2 * math.pi) - math.pi)
    )
    assert deviation <= nearer[others].min() + 1e-6
    # mirror-symmetric encounter: the right turn wins the tie, every time
    assert math.degrees(heading) > 90.0
    assert resolver.resolve(bands, math.pi / 2, math.pi / 2) == (heading, True)


def test_the_resolver_keeps_the_side_the_avoidance_turns_to():
    """A head-on is clear on either side; once the avoidance turns left (or the policy it overrules
    does), the resolver stays left instead of reversing into a right turn across the intruder."""
    resolver = HeadingBandsResolver(horizon_s=60.0, protected_radius_m=50.0)
    bands = resolver.bands(12.0, np.array([[500.0, 0.0]]), np.array([[-13.0, 0.0]]))
    east = math.pi / 2
    right, _ = resolver.resolve(bands, east, east)
    left, clear = resolver.resolve(bands, east, east, side=-0.1)
    assert clear and math.degrees(right) > 90.0 and math.degrees(left) < 90.0
    assert left == pytest.approx(2 * east - right)  # the mirror image: still nearest the intended course
    # already turned right of the course, the right side is kept even from a course left of it
    assert resolver.resolve(bands, east, east - 0.2, side=0.3) == (right, True)
    # a side with no clear heading is given up: only 100-140° (right of east) clear
    clear_right = (bands.heading_rad > math.radians(99.0)) & (bands.heading_rad < math.radians(141.0))
    blocked = Bands(bands.heading_rad, np.where(clear_right, 80.0, 10.0), bands.time_s)
    assert resolver.resolve(blocked, east, east, side=-0.1) == (pytest.approx(math.radians(100.0)), True)


def test_shipped_policies_declare_the_envelope_of_their_training_scenario():
    """The paper's head-on-crossing policy was trained against two intruders, the crossing one from
    9 m/s: both intruders HIGH is inside its envelope, not a reason to overrule it."""
    envelope = load_policy(shipped_policy("head-on-crossing")).metadata.envelope
    assert envelope.max_intruders == 2 and envelope.intruder_speed_mps == (9.0, 16.0)
    assert load_policy(shipped_policy("head-on")).metadata.envelope.max_intruders == 1
    general = load_policy(shipped_policy("general")).metadata.envelope
    assert general.max_intruders == 3 and general.intruder_speed_mps == (5.0, 40.0)


def test_no_clear_heading_takes_the_largest_separation():
    resolver = HeadingBandsResolver(horizon_s=60.0, protected_radius_m=5000.0)
    bands = resolver.bands(12.0, np.array([[500.0, 0.0]]), np.array([[-13.0, 0.0]]))
    heading, clear = resolver.resolve(bands, math.pi / 2, math.pi / 2)
    assert (
        not clear
        and bands.separation_m[np.argmin(np.abs(bands.heading_rad - heading))] == bands.separation_m.max()
    )


def decisions(log):
    return [r for r in map(json.loads, log.read_text().splitlines()) if "decided_by" in r]


def test_a_policy_that_flies_straight_into_the_intruder_is_overruled(tmp_path):
    straight = fixed_action_policy(tmp_path / "straight", action=2)  # 0°: never turns
    log = tmp_path / "d.jsonl"
    h = Harness(straight, HEAD_ON, decision_log=log)
    h.run(40.0)
    records = decisions(log)
    assert records[0]["decided_by"] == "policy"  # CPA 20 s away: not late yet
    overruled = [r for r in records if r["decided_by"] == "resolver"]
    assert overruled and {r["fallback_reason"] for r in overruled} == {"policy heading unsafe"}
    assert h.min_range > 50.0, h.min_range
    texts = [m.text for m in h.sent("STATUSTEXT")]
    assert "DAA fallback: policy heading unsafe" in texts
    assert h.service.counters["fallback.unsafe"] == len(overruled)


def test_traffic_outside_the_envelope_goes_to_the_resolver(tmp_path):
    policy = fixed_action_policy(tmp_path / "p", action=4)
    assert policy.metadata.envelope is None  # a policy with no training scenario declares none
    from daa_service.policy import save_policy

    metadata = policy.metadata.model_copy(update={"envelope": ENVELOPE})
    narrow = load_policy(save_policy(tmp_path / "narrow", policy, metadata))
    log = tmp_path / "d.jsonl"
    fast = [((900.0, 0.0), (-40.0, 0.0))]  # 40 m/s: the envelope ends at 16 m/s
    h = Harness(narrow, fast, decision_log=log)
    h.run(20.0)
    records = decisions(log)
    assert records and {r["fallback_reason"] for r in records} == {"intruder speed outside envelope"}
    assert h.min_range > 50.0


def test_a_policy_that_raises_is_replaced(tmp_path, monkeypatch):
    policy = fixed_action_policy(tmp_path / "p")
    log = tmp_path / "d.jsonl"
    h = Harness(policy, HEAD_ON, decision_log=log)

    def broken(picture):
        raise FloatingPointError("weights went bad")

    monkeypatch.setattr(h.service.decider, "decide", broken)
    h.run(40.0)
    records = decisions(log)
    assert records and {r["fallback_reason"] for r in records} == {"policy error"}
    assert h.min_range > 50.0
    assert h.service.counters["handler_error"] == 0


def test_without_a_policy_the_resolver_flies(tmp_path):
    from daa_service.link import MemoryLink  # noqa: F401  (the harness builds its own)

    h = Harness(None, HEAD_ON, decision_log=tmp_path / "d.jsonl")
    h.run(40.0)
    records = decisions(tmp_path / "d.jsonl")
    assert records and {r["fallback_reason"] for r in records} == {"no policy"}
    assert h.min_range > 50.0
    assert "DAA fallback: no policy" in [m.text for m in h.sent("STATUSTEXT")]


@pytest.mark.timeout(120)
def test_cli_with_an_unusable_policy_and_policy_failure_fallback_starts(tmp_path):
    import subprocess
    import sys

    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "policy.json").write_text("{}")
    command = [sys.executable, "-m", "daa_service", "--policy", str(bad), "--mavlink", "udp:127.0.0.1:0"]
    refused = subprocess.run(command, capture_output=True, text=True, timeout=60)
    assert refused.returncode == 2 and "policy" in refused.stderr
    service = subprocess.Popen([*command, "--policy-failure", "fallback", "--log-format", "json"],
                               stderr=subprocess.PIPE, text=True)  # fmt: skip
    try:
        for line in service.stderr:
            if '"event": "started"' in line:
                break
        else:
            pytest.fail("the service did not start")
        assert service.poll() is None
    finally:
        service.terminate()
        service.communicate(timeout=30)
    assert service.returncode == 0


@settings(max_examples=150, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), k=st.integers(1, 120), spread_m=st.sampled_from([800.0, 8000.0]))
def test_the_bands_leave_out_only_intruders_that_cannot_be_the_nearest(seed, k, spread_m):
    # Leaving out intruders beyond reach of every heading must give the very bands of all of them.
    rng = np.random.default_rng(seed)
    position, velocity = rng.normal(0, spread_m, (k, 2)), rng.normal(0, 25, (k, 2))
    speed = float(rng.uniform(3, 30))
    resolver = HeadingBandsResolver(horizon_s=60.0, protected_radius_m=50.0)
    pruned = resolver.bands(speed, position, velocity)
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(monitor, "MANY_INTRUDERS", 10**9)
        every = resolver.bands(speed, position, velocity)
    np.testing.assert_array_equal(pruned.separation_m, every.separation_m)
    np.testing.assert_array_equal(pruned.time_s, every.time_s)


@settings(max_examples=150, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), k=st.integers(1, 60), spread_m=st.sampled_from([100.0, 500.0, 3000.0]))
def test_late_with_ranges_and_speeds_predicts_only_intruders_that_could_be_late(seed, k, spread_m):
    # Given the ranges and speeds, `late` leaves out intruders no heading brings within the protected
    # radius within late_s: the answer must be the one over every intruder, for every heading.
    rng = np.random.default_rng(seed)
    position, velocity = rng.normal(0, spread_m, (k, 2)), rng.normal(0, 25, (k, 2))
    speed = float(rng.uniform(3, 30))
    known = {"range_m": np.hypot(*position.T), "intruder_speed_mps": np.hypot(*velocity.T)}
    check = EnvelopeMonitor(ENVELOPE, HeadingBandsResolver(60.0, 50.0), late_s=10.0)
    answers = [
        (
            check.late(heading, speed, position, velocity, **known),
            check.late(heading, speed, position, velocity),
        )
        for heading in np.radians(np.arange(0.0, 360.0, 15.0))
    ]
    assert all(pruned == every for pruned, every in answers)


def test_one_pair_in_floats_is_the_closest_approach_of_the_arrays_bit_for_bit():
    # closest_approach_of repeats closest_approach_xy's operations on floats: closing, opening,
    # beyond the horizon, no relative motion and a near-zero one.
    rng = np.random.default_rng(7)
    east, north = rng.normal(0, 3000, (2, 2000))
    v_east, v_north = rng.normal(0, 30, (2, 2000))
    v_east[:3], v_north[:3] = 0.0, 0.0
    v_east[3:6], v_north[3:6] = 1e-7, -1e-7
    time, miss = closest_approach_xy(east, north, v_east, v_north, 60.0)
    pairs = [
        geometry.closest_approach_of(*pair, 60.0) for pair in zip(east, north, v_east, v_north, strict=True)
    ]
    np.testing.assert_array_equal(np.array(pairs).view(np.uint64), np.stack([time, miss], 1).view(np.uint64))
    assert {0.0, 60.0} <= set(time.tolist())


@settings(max_examples=100, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), k=st.integers(1, 6))
def test_late_in_floats_is_late_in_arrays(seed, k):
    rng = np.random.default_rng(seed)
    position, velocity = rng.normal(0, 300, (k, 2)), rng.normal(0, 25, (k, 2))
    check = EnvelopeMonitor(ENVELOPE, HeadingBandsResolver(60.0, 50.0), late_s=10.0)
    headings = np.radians(np.arange(0.0, 360.0, 10.0))
    floats = [check.late(heading, 12.0, position, velocity) for heading in headings]
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(monitor, "FEW_INTRUDERS", 0)
        arrays = [check.late(heading, 12.0, position, velocity) for heading in headings]
    assert floats == arrays
