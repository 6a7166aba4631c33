"""The simulator's compiled separation and observation are the runtime's numpy definitions, bit for bit."""

import numba
import numpy as np
import pytest

from daa_service.core.actions import ActionSet, VerticalActions
from daa_service.core.observation import TrafficPicture, VolumeBands, VolumeStateSpec
from daa_service.core.protection import PRESETS
from daa_service.core.separation import min_normalised_separation as numpy_separation
from sim.evaluate import sample_encounters
from sim.scenarios import for_protection, make_scenario
from sim.separation import build_observation, normalised_separation
from sim.simulator import EncounterSimulator

NMAC = PRESETS["nmac"]


@numba.vectorize(["float64(" + ", ".join(["float64"] * 13) + ")"])
def _separations(px, py, vx, vy, dz, iw, z, c, horizon_s, r2, h2, floor, ceiling):
    return normalised_separation(px, py, vx, vy, dz, iw, z, c, horizon_s, r2, h2, floor, ceiling)


def compiled_separation(p, v, dz, iw, z, c, horizon_s, radius_m, half_height_m, limits):
    """The compiled kernel over arrays, with the numpy definition's arguments."""
    p, v = np.asarray(p, dtype=np.float64), np.asarray(v, dtype=np.float64)
    inv_h2 = 0.0 if np.isinf(half_height_m) else 1.0 / half_height_m**2
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        return _separations(
            p[..., 0], p[..., 1], v[..., 0], v[..., 1], dz, iw, z, c,
            float(horizon_s), 1.0 / radius_m**2, inv_h2, float(limits[0]), float(limits[1]),
        )  # fmt: skip


def _random_cases(rng, n):
    """Random geometries with the edge cases mixed in: zero velocities, level flight, heights at,
    beyond and between the floor and ceiling, intruders on the ownship."""
    p, v = rng.normal(0, 800, (n, 2)), rng.normal(0, 40, (n, 2))
    v[rng.random(n) < 0.1] = 0.0  # no relative horizontal motion
    p[rng.random(n) < 0.05] = 0.0  # on top of the ownship
    dz, iw = rng.normal(0, 60, n), rng.choice([-5.0, -2.5, 0.0, 0.0, 1.3, 2.5], n)
    z = rng.choice([0.0, 10.0, 10.0 + 1e-9, 60.0, 120.0, 130.0, 200.0], n) + rng.choice([0.0, 0.0, 3.7], n)
    c = rng.choice([-5.0, -2.5, 0.0, 2.5, 5.0, 1e-12], n)
    dz[rng.random(n) < 0.05] = 0.0
    return p, v, dz, iw, z, c


@pytest.mark.parametrize("half_height_m", [30.48, np.inf])
@pytest.mark.parametrize("limits", [(10.0, 120.0), (-np.inf, np.inf), (50.0, 50.0)])
@pytest.mark.parametrize("horizon_s", [60.0, 0.0])
def test_compiled_separation_equals_the_numpy_definition(half_height_m, limits, horizon_s):
    """Floor and ceiling (or none, or one height), infinite half-height, zero velocities, zero horizon."""
    rng = np.random.default_rng(7)
    args = (*_random_cases(rng, 20_000), horizon_s, 152.4, half_height_m, limits)
    expected = numpy_separation(*args)
    got = compiled_separation(*args)
    assert got.shape == expected.shape and got.dtype == expected.dtype
    np.testing.assert_array_equal(got, expected)  # bit for bit: the same operations in the same order
    assert np.isfinite(expected).all()


def test_compiled_separation_broadcasts_like_the_numpy_definition():
    """The observation's shapes: (N, B, V, K) bands against (N, 1, 1, K) intruders."""
    rng = np.random.default_rng(8)
    n, b, v, k = 50, 7, 3, 4
    p, vel = rng.normal(0, 800, (n, 1, 1, k, 2)), rng.normal(0, 40, (n, b, v, k, 2))
    dz, iw = rng.normal(0, 60, (n, 1, 1, k)), rng.normal(0, 2, (n, 1, 1, k))
    z, c = rng.uniform(0, 130, (n, 1, 1, 1)), np.broadcast_to([-2.5, 0.0, 2.5], (n, b, v))[..., None]
    args = (p, vel, dz, iw, z, c, 60.0, 152.4, 30.48, (10.0, 120.0))
    expected = numpy_separation(*args)
    assert expected.shape == (n, b, v, k)
    np.testing.assert_array_equal(compiled_separation(*args), expected)


def test_the_simulators_observation_is_the_runtimes():
    """volume_state built with the compiled kernel is the spec's own (numpy) observation, exactly."""
    scenario = for_protection(make_scenario("random-3d"), NMAC)
    actions = ActionSet(vertical=VerticalActions())
    sim = EncounterSimulator(scenario, 300, actions, protection=NMAC)
    sim.load(sample_encounters(scenario, 300, seed=4))
    spec = VolumeStateSpec().fitted(NMAC, actions)
    for _ in range(3):
        picture = sim.picture()
        np.testing.assert_array_equal(build_observation(spec, picture), spec.build(picture))
        sim.step(np.full(sim.num_encounters, actions.no_turn_index))


def _random_picture(rng, n, k):
    """Pictures with absent intruders, duplicated ones (ranking ties), intruders on the ownship and
    heights at, beyond and between the floor and ceiling."""
    intruder_position = rng.normal(0, 900, (n, k, 2))
    intruder_position[:, -1] = intruder_position[:, 0]  # ties in the ranking key
    intruder_position[rng.random((n, k)) < 0.05] = 0.0
    own_z = rng.choice([0.0, 10.0, 60.0, 120.0, 130.0], n) + rng.choice([0.0, 3.7], n)
    intruder_vertical = np.stack([rng.normal(60, 50, (n, k)), rng.choice([-3.0, 0.0, 2.5], (n, k))], -1)
    intruder_vertical[:, -1] = intruder_vertical[:, 0]
    own_velocity = rng.normal(0, 15, (n, 2))
    own_velocity[rng.random(n) < 0.05] = 0.0
    return TrafficPicture(
        own_position=rng.normal(0, 100, (n, 2)),
        own_velocity=own_velocity,
        intended_course_rad=rng.uniform(-4.0, 8.0, n),
        intruder_position=intruder_position,
        intruder_velocity=rng.normal(0, 40, (n, k, 2)),
        present=rng.random((n, k)) < 0.7,
        own_vertical=np.stack([own_z, rng.choice([-2.5, 0.0, 2.5, 1.1], n)], -1),
        intruder_vertical=intruder_vertical,
        intended_z=own_z + rng.choice([0.0, -20.0, 15.0], n),
    )


@pytest.mark.parametrize("intruders", [1, 3, 5])
@pytest.mark.parametrize(
    "bands", [VolumeBands(), VolumeBands(offsets_deg=(-45.0, 0.0, 30.0), course=False, climbs_mps=(0.0, 4.0))]
)
def test_the_compiled_volume_state_is_the_spec_bit_for_bit(intruders, bands):
    """Fewer, as many and more intruders than the spec's 3 slots; other bands; edge geometries."""
    actions = ActionSet(vertical=VerticalActions())
    spec = VolumeStateSpec(bands=bands).fitted(NMAC, actions)
    picture = _random_picture(np.random.default_rng(intruders), 2000, intruders)
    got = build_observation(spec, picture)
    assert got.dtype == np.float32 and got.shape == (2000, spec.size)
    np.testing.assert_array_equal(got, spec.build(picture))
