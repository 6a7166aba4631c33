"""The observation specs: values, ordering and padding rules."""

from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pydantic import TypeAdapter, ValidationError

from daa_service.core import geometry
from daa_service.core.geometry import rotate_clockwise, velocity_heading_rad, wrap_angle_rad
from daa_service.core.observation import (
    Encounter,
    HeadingBands,
    ObservationSpec,
    RelativePositionSpec,
    RelativeStateSpec,
    TrafficPicture,
    VolumeStateSpec,
)

POLICIES = Path(__file__).resolve().parent.parent / "policies"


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


@pytest.mark.parametrize(
    "spec",
    [
        RelativePositionSpec(max_intruders=2),
        RelativeStateSpec(max_intruders=2),
        VolumeStateSpec(horizontal_unit_m=152.4, vertical_unit_m=30.48, floor_m=10.0, ceiling_m=120.0),
    ],
)
def test_a_picture_without_intruders_is_one_with_an_absent_intruder(spec):
    """The service can ask with no intruder left (a HIGH threat outside the vertical band)."""
    none = picture(np.zeros((0, 4)))
    absent = picture([(500.0, 0.0, -20.0, 0.0)], present=[False])
    np.testing.assert_array_equal(spec.build(none), spec.build(absent))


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


# The fast kernels against the direct formulas: closest approach of every (candidate, intruder) pair
# as (..., 2) vectors, the candidates turned by rotate_clockwise, then min / argmin. The observation
# must be bit for bit what these give (shipped policies were trained on it).


def _direct_bands(spec: RelativeStateSpec, pic: TrafficPicture) -> np.ndarray:
    bands = spec.bands
    heading = velocity_heading_rad(pic.own_velocity)
    offsets = np.broadcast_to(np.deg2rad(bands.offsets_deg), (len(heading), len(bands.offsets_deg)))
    offsets = np.concatenate([offsets, wrap_angle_rad(pic.intended_course_rad - heading)[:, None]], 1)
    velocity = rotate_clockwise(pic.own_velocity[:, None, :], offsets)
    rel_pos = (pic.intruder_position - pic.own_position[:, None, :])[:, None]
    with np.errstate(divide="ignore", invalid="ignore"):
        _, miss = _direct_closest_approach(
            rel_pos, pic.intruder_velocity[:, None] - velocity[:, :, None], spec.horizon_s
        )
    nearest = np.where(pic.present[:, None, :], miss, np.inf).min(axis=2, initial=np.inf)
    return (np.minimum(nearest, bands.range_cap_m) / bands.range_cap_m).astype(np.float32)


def _direct_relative_state(spec: RelativeStateSpec, pic: TrafficPicture) -> np.ndarray:
    """The slots, course offset and speed: intruders ranked by closest approach, turned by -heading."""
    rel_pos = pic.intruder_position - pic.own_position[:, None, :]
    rel_vel = pic.intruder_velocity - pic.own_velocity[:, None, :]
    _, min_range = _direct_closest_approach(rel_pos, rel_vel, spec.horizon_s)
    key = np.where(pic.present, min_range, np.inf)
    order = np.argsort(key, axis=1, kind="stable")[:, : spec.max_intruders]
    order = np.pad(order, ((0, 0), (0, spec.max_intruders - order.shape[1])))
    present = np.isfinite(np.take_along_axis(key, order, axis=1))
    present &= np.arange(spec.max_intruders) < key.shape[1]
    chosen = np.where(present, order, 0)[..., None]
    heading = velocity_heading_rad(pic.own_velocity)[:, None]
    pos = rotate_clockwise(np.take_along_axis(rel_pos, chosen, axis=1), -heading) / spec.position_scale_m
    vel = rotate_clockwise(np.take_along_axis(rel_vel, chosen, axis=1), -heading) / spec.velocity_scale_mps
    slots = np.concatenate([pos, vel, present[..., None]], axis=-1)
    slots[~present] = 0.0
    offset = wrap_angle_rad(heading[:, 0] - pic.intended_course_rad) / np.pi
    speed = np.hypot(pic.own_velocity[:, 0], pic.own_velocity[:, 1]) / spec.velocity_scale_mps
    return np.concatenate([slots.reshape(len(slots), -1), offset[:, None], speed[:, None]], 1).astype(
        np.float32
    )


def _direct_closest_approach(p, v, horizon_s):
    speed_sq = np.sum(v * v, axis=-1)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.clip(np.where(speed_sq > 1e-12, -np.sum(p * v, axis=-1) / speed_sq, 0.0), 0.0, horizon_s)
    miss = p + v * t[..., None]
    return t, np.hypot(miss[..., 0], miss[..., 1])


def _random_picture(
    rng: np.random.Generator, n: int, k: int, grid_m: float, spread_m: float
) -> TrafficPicture:
    position = rng.normal(0, spread_m, (n, k, 2))  # 8 km: many beyond reach of every heading band
    if grid_m:  # equal distances: ties between intruders
        position = np.round(position / grid_m) * grid_m
    velocity = rng.normal(0, 25, (n, k, 2))
    own_velocity = rng.normal(0, 15, (n, 2))
    if k:  # one intruder flying with the ownship: zero relative speed for the current heading
        velocity[:, 0] = own_velocity
    return TrafficPicture(
        rng.normal(0, 100, (n, 2)), own_velocity, rng.uniform(0, 2 * np.pi, n),
        position, velocity, rng.random((n, k)) < 0.8,
    )  # fmt: skip


@settings(max_examples=300, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    n=st.integers(1, 6),
    k=st.integers(1, 120),
    grid_m=st.sampled_from([0.0, 100.0]),
    spread_m=st.sampled_from([1500.0, 8000.0]),
    hypot_everywhere=st.sampled_from([0, geometry.HYPOT_EVERYWHERE]),
)
def test_the_observation_is_bit_identical_to_the_direct_computation(
    seed, n, k, grid_m, spread_m, hypot_everywhere
):
    spec = RelativeStateSpec(ownship_speed=True, bands=HeadingBands())
    pic = _random_picture(np.random.default_rng(seed), n, k, grid_m, spread_m)
    with pytest.MonkeyPatch.context() as patch:  # both paths of nearest_approach_xy
        patch.setattr(geometry, "HYPOT_EVERYWHERE", hypot_everywhere)
        observation = spec.build(pic)
    np.testing.assert_array_equal(observation[:, -spec.bands.size :], _direct_bands(spec, pic))
    np.testing.assert_array_equal(observation[:, : -spec.bands.size], _direct_relative_state(spec, pic))
    _, range_now = _direct_closest_approach(
        pic.intruder_position - pic.own_position[:, None],
        pic.intruder_velocity - pic.own_velocity[:, None],
        60.0,
    )
    _, fast = geometry.closest_approach(
        pic.intruder_position - pic.own_position[:, None],
        pic.intruder_velocity - pic.own_velocity[:, None],
        60.0,
    )
    np.testing.assert_array_equal(fast, range_now)


@settings(max_examples=200, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), candidates=st.integers(1, 80), k=st.integers(0, 60))
def test_nearest_approach_is_the_argmin_of_every_pair(seed, candidates, k):
    rng = np.random.default_rng(seed)
    position, velocity = rng.normal(0, 1000, (k, 2)), rng.normal(0, 20, (k, 2))
    own = rng.normal(0, 20, (candidates, 2))
    present = rng.random(k) < 0.8
    pairs = velocity[None] - own[:, None]
    t, miss = _direct_closest_approach(position[None], pairs, 60.0)
    miss = np.where(present, miss, np.inf)
    for everywhere in (0, 10**9):
        with pytest.MonkeyPatch.context() as patch:
            patch.setattr(geometry, "HYPOT_EVERYWHERE", everywhere)
            time, nearest = geometry.nearest_approach_xy(
                position[:, 0], position[:, 1], pairs[..., 0], pairs[..., 1], 60.0, present
            )
        np.testing.assert_array_equal(nearest, miss.min(axis=1, initial=np.inf))
        with pytest.MonkeyPatch.context() as patch:
            patch.setattr(geometry, "HYPOT_EVERYWHERE", everywhere)
            kept = present.nonzero()[0]
            alone = geometry.nearest_miss_xy(
                position[kept, 0], position[kept, 1], pairs[:, kept, 0], pairs[:, kept, 1], 60.0
            )
        np.testing.assert_array_equal(alone, nearest)
        expected_time = (
            t[np.arange(candidates), miss.argmin(axis=1)] if present.any() else np.zeros(candidates)
        )
        np.testing.assert_array_equal(time, expected_time)


SHIPPED_SPECS = {
    name: TypeAdapter(ObservationSpec).validate_python(
        __import__("json").loads((POLICIES / name / "policy.json").read_text())["observation"]
    )
    for name in sorted(p.name for p in POLICIES.iterdir() if (p / "policy.json").is_file())
}


@pytest.mark.parametrize(
    "spec",
    [
        *SHIPPED_SPECS.values(),
        RelativeStateSpec(),
        RelativeStateSpec(max_intruders=5, ownship_speed=True, bands=HeadingBands(course=False)),
        RelativePositionSpec(max_intruders=3),
    ],
    ids=[*SHIPPED_SPECS, "relative_state", "relative_state-5-no-course", "relative_position"],
)
@pytest.mark.parametrize("k", [1, 2, 3, 7, 8, 40])
def test_one_encounter_is_built_bit_identically_to_its_row_of_a_batch(spec, k):
    """The service builds one encounter (``build_encounter``), the simulator batches: the same vector
    to the last bit, every intruder count (fewer than the slots, the many-intruder path from 8),
    absent intruders of the batch left out of the encounter, far ones beyond the band cap."""
    rng = np.random.default_rng(k)
    n = 300
    pictures = TrafficPicture(
        own_position=rng.uniform(-100.0, 100.0, (n, 2)),
        own_velocity=rng.uniform(-30.0, 30.0, (n, 2)),
        intended_course_rad=rng.uniform(0.0, 2 * np.pi, n),
        intruder_position=rng.uniform(-4000.0, 4000.0, (n, k, 2)),
        intruder_velocity=rng.uniform(-40.0, 40.0, (n, k, 2)),
        present=np.concatenate([np.ones((n, 1), bool), rng.random((n, k - 1)) < 0.7], axis=1),
        own_vertical=rng.uniform(0.0, 300.0, (n, 2)),
        intruder_vertical=rng.uniform(0.0, 300.0, (n, k, 2)),
        intended_z=rng.uniform(0.0, 300.0, n),
    )
    batch = spec.build(pictures)
    for row in range(n):
        present = pictures.present[row]
        one = Encounter(
            pictures.own_velocity[row],
            float(pictures.intended_course_rad[row]),
            pictures.intruder_position[row][present] - pictures.own_position[row],
            pictures.intruder_velocity[row][present],
            pictures.own_vertical[row],
            pictures.intruder_vertical[row][present],
            float(pictures.intended_z[row]),
        )
        built = spec.build_encounter(one)
        assert built.dtype == np.float32 and built.shape == (spec.size,)
        np.testing.assert_array_equal(built.view(np.uint32), batch[row].view(np.uint32))
