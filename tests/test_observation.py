"""The observation specs: values, ordering and padding rules."""

import numpy as np
import pytest
from pydantic import TypeAdapter, ValidationError

from daa_service.core.observation import (
    HeadingBands,
    ObservationSpec,
    RelativePositionSpec,
    RelativeStateSpec,
    TrafficPicture,
)


def picture(intruders, own=((0.0, 0.0), (0.0, 10.0)), course_deg=0.0, present=None):
    """One encounter: ownship (position, velocity) and intruders [(x, y, vx, vy)]."""
    intruders = np.asarray(intruders, dtype=float).reshape(1, -1, 4)
    present = np.ones(intruders.shape[:2], bool) if present is None else np.array([present])
    return TrafficPicture(
        own_position=np.array([own[0]], float),
        own_velocity=np.array([own[1]], float),
        intended_course_rad=np.array([np.deg2rad(course_deg)]),
        intruder_position=intruders[..., :2],
        intruder_velocity=intruders[..., 2:],
        present=present,
    )


def test_relative_position_nearest_first_and_normalised():
    spec = RelativePositionSpec(max_intruders=2)
    obs = spec.build(picture([(900.0, 0.0, 0, 0), (0.0, -300.0, 0, 0)], own=((100.0, 0.0), (10.0, 0))))
    assert obs.dtype == np.float32 and obs.shape == (1, spec.size) == (1, 4)
    np.testing.assert_allclose(obs[0], [-0.1, -0.3, 0.8, 0.0])


def test_relative_position_pads_by_repeating_the_farthest_present():
    spec = RelativePositionSpec(max_intruders=3)
    obs = spec.build(
        picture([(0, 200.0, 0, 0), (0, 500.0, 0, 0), (0, 100.0, 0, 0)], present=[True, False, True])
    )
    np.testing.assert_allclose(obs[0], [0, 0.1, 0, 0.2, 0, 0.2])
    empty = spec.build(picture([(0, 200.0, 0, 0)], present=[False]))
    np.testing.assert_allclose(empty[0], np.ones(6))


def test_relative_state_in_heading_frame_with_presence_and_course_offset():
    spec = RelativeStateSpec(max_intruders=2, position_scale_m=1000.0, velocity_scale_mps=10.0)
    # Ownship eastbound; intruder 1 km ahead flying at it, westbound.
    obs = spec.build(picture([(1000.0, 0.0, -10.0, 0.0)], own=((0, 0), (10.0, 0.0)), course_deg=45.0))
    assert obs.shape == (1, spec.size) == (1, 11)
    right, forward, v_right, v_forward, flag = obs[0, :5]
    assert (right, forward, v_right, v_forward, flag) == pytest.approx((0.0, 1.0, 0.0, -2.0, 1.0), abs=1e-6)
    np.testing.assert_array_equal(obs[0, 5:10], 0.0)  # empty slot
    assert obs[0, 10] == pytest.approx(45.0 / 180.0)  # heading 90°, course 45°


def test_relative_state_appends_speed_and_heading_bands():
    bands = HeadingBands(offsets_deg=(0.0, 90.0), range_cap_m=500.0)
    spec = RelativeStateSpec(max_intruders=1, velocity_scale_mps=10.0, ownship_speed=True, bands=bands)
    # Ownship northbound at 10 m/s, course 90° (east); intruder 1 km ahead flying south at 10 m/s.
    obs = spec.build(picture([(0.0, 1000.0, 0.0, -10.0)], course_deg=90.0))
    assert obs.shape == (1, spec.size) == (1, 5 + 1 + 1 + 3)
    speed, straight_on, turned_right, on_course = obs[0, 6:]
    assert speed == pytest.approx(1.0)
    assert straight_on == pytest.approx(0.0)  # head-on: the predicted miss is zero
    # Heading east, relative velocity (-10, -10): CPA after 50 s at (-500, 500), 707 m, capped at 500.
    assert turned_right == pytest.approx(1.0)
    assert on_course == turned_right  # the course is the 90° candidate
    near = HeadingBands(offsets_deg=(90.0,), course=False, range_cap_m=1000.0)
    value = near.build(picture([(0.0, 1000.0, 0.0, -10.0)]), horizon_s=60.0)
    assert value[0, 0] == pytest.approx(np.hypot(500.0, 500.0) / 1000.0)
    assert near.build(picture([(0.0, 1000.0, 0.0, -10.0)], present=[False]), 60.0)[0, 0] == 1.0


def test_relative_state_orders_by_threat_not_range():
    spec = RelativeStateSpec(max_intruders=1, position_scale_m=1000.0)
    near_diverging = (0.0, -300.0, 0.0, -20.0)  # behind, flying away
    far_converging = (0.0, 1500.0, 0.0, -20.0)  # ahead, head-on
    obs = spec.build(picture([near_diverging, far_converging]))
    assert obs[0, 1] == pytest.approx(1.5)


def test_spec_is_data_that_round_trips():
    adapter = TypeAdapter(ObservationSpec)
    for spec in (
        RelativePositionSpec(max_intruders=2),
        RelativeStateSpec(),
        RelativeStateSpec(ownship_speed=True, bands=HeadingBands()),
    ):
        assert adapter.validate_json(spec.model_dump_json()) == spec
    with pytest.raises(ValidationError):
        adapter.validate_python({"kind": "polar"})
