"""The 3-D policies' parts: predicted separation, the volume_state observation, the compiled teacher,
the vertical "clear" rule and the service's 3-D picture."""

import numpy as np
import pytest

from daa_service.core.actions import ActionSet, VerticalActions
from daa_service.core.observation import TrafficPicture, VolumeBands, VolumeStateSpec
from daa_service.core.protection import PRESETS
from daa_service.core.separation import min_normalised_separation
from daa_service.decision import encounter
from daa_service.tracks import OwnshipState
from sim.controllers import ReplanningOracle, Situation, TeacherOracle
from sim.evaluate import sample_encounters
from sim.scenarios import Encounters, for_protection, make_scenario
from sim.simulator import EncounterSimulator

NMAC = PRESETS["nmac"]
LIMITS = (10.0, 120.0)


def test_predicted_separation_is_the_minimum_over_the_horizon():
    """Against a 1 ms grid: climbing and descending ownships stopping at the floor and ceiling."""
    rng = np.random.default_rng(3)
    n = 300
    p, v = rng.uniform(-3000, 3000, (n, 2)), rng.uniform(-100, 100, (n, 2))
    dz, iw = rng.uniform(-150, 150, n), rng.uniform(-10, 10, n)
    z, c = rng.uniform(0, 130, n), rng.choice([-5.0, -2.5, 0.0, 2.5, 5.0], n)
    got = min_normalised_separation(p, v, dz, iw, z, c, 60.0, 152.4, 30.48, LIMITS)
    t = np.linspace(0.0, 60.0, 60_001)[:, None]
    limit = np.where(c > 0, np.maximum(z, LIMITS[1]), np.minimum(z, LIMITS[0]))
    own = np.where(c != 0, np.clip(z + c * t, np.minimum(z, limit), np.maximum(z, limit)), z)
    vertical = np.abs(z + dz + iw * t - own) / 30.48
    horizontal = np.hypot(p[:, 0] + v[:, 0] * t, p[:, 1] + v[:, 1] * t) / 152.4
    brute = np.maximum(horizontal, vertical).min(axis=0)
    assert got == pytest.approx(brute, abs=2e-3)  # the grid's resolution (speeds up to 140 m/s)
    assert (got <= brute + 1e-9).all()  # exact: never above any sampled time


def _picture(intruders, own_z=60.0, own_vz=0.0, intended_z=None):
    """Ownship at the origin northbound at 20 m/s; intruders [(x, y, vx, vy, z, vz)]."""
    intruders = np.asarray(intruders, dtype=float).reshape(1, -1, 6)
    return TrafficPicture(
        own_position=np.zeros((1, 2)),
        own_velocity=np.array([[0.0, 20.0]]),
        intended_course_rad=np.zeros(1),
        intruder_position=intruders[..., 0:2],
        intruder_velocity=intruders[..., 2:4],
        present=np.ones(intruders.shape[:2], dtype=bool),
        own_vertical=np.array([[own_z, own_vz]]),
        intruder_vertical=intruders[..., 4:6],
        intended_z=np.array([own_z if intended_z is None else intended_z]),
    )


def _spec(**options):
    return VolumeStateSpec(max_intruders=2, **options).fitted(NMAC, ActionSet(vertical=VerticalActions()))


def test_volume_state_is_in_units_of_the_volume():
    spec = _spec()
    assert (spec.horizontal_unit_m, spec.vertical_unit_m, spec.floor_m, spec.ceiling_m) == (
        NMAC.horizontal_m, NMAC.vertical_m, 10.0, 120.0,
    )  # fmt: skip
    # Head-on 2 km ahead, 15 m above, descending to meet the ownship (10 m below its intended height).
    obs = spec.build(_picture([(0.0, 2000.0, 0.0, -40.0, 75.0, -0.45)], own_z=60.0, intended_z=70.0))
    assert obs.shape == (1, spec.size) == (1, 8 * 2 + 6 + 20 * 3)
    right, forward, v_right, v_forward, height, climb, predicted, flag = obs[0, :8]
    assert (right, forward) == pytest.approx((0.0, 2000.0 / (20 * NMAC.horizontal_m)), abs=1e-6)
    assert (v_right, v_forward) == pytest.approx((0.0, -60.0 / 50.0), abs=1e-6)
    assert (height, climb, flag) == pytest.approx((15.0 / NMAC.vertical_m, -0.045, 1.0), abs=1e-6)
    assert predicted == pytest.approx(0.0, abs=1e-6)  # it meets the ownship: 0 volumes
    np.testing.assert_array_equal(obs[0, 8:16], 0.0)  # the empty slot
    own = obs[0, 16:22]
    assert own == pytest.approx(
        [0.0, 0.4, 0.0, -10.0 / NMAC.vertical_m, 50.0 / NMAC.vertical_m, 60.0 / NMAC.vertical_m]
    )
    bands = obs[0, 22:].reshape(20, 3)  # headings (current + 18 offsets + course) x (descend, level, climb)
    straight = 9  # the offset 0
    assert bands[straight, 1] == pytest.approx(0.0, abs=1e-6)  # straight and level: the collision
    assert bands[straight, 0] > 1.0 / 3.0  # descending 2.5 m/s for 33 s escapes the 30.5 m half-height
    assert bands[0, 1] > bands[straight, 1]  # turning 90° left widens the miss


def test_volume_state_stops_the_climb_band_at_the_ceiling():
    spec = _spec()
    # Level intruder 40 m above the ownship, which flies at 115 m: climbing stops at the ceiling.
    near_ceiling = spec.build(_picture([(0.0, 3000.0, 0.0, -40.0, 155.0, 0.0)], own_z=115.0))
    low = spec.build(_picture([(0.0, 3000.0, 0.0, -40.0, 100.0, 0.0)], own_z=60.0))
    climb_band = 22 + 9 * 3 + 2
    assert near_ceiling[0, climb_band] == pytest.approx(35.0 / NMAC.vertical_m / 3.0, abs=1e-6)
    assert low[0, climb_band] < near_ceiling[0, climb_band]  # climbing from 60 m goes towards it


def test_volume_state_needs_its_volume():
    with pytest.raises(ValueError, match="volume_state needs"):
        VolumeStateSpec().build(_picture([(0.0, 2000.0, 0.0, -40.0, 75.0, 0.0)]))
    with pytest.raises(ValueError, match="vertical limit"):
        VolumeStateSpec().fitted(PRESETS["paper"], ActionSet(vertical=VerticalActions()))
    assert VolumeStateSpec(bands=VolumeBands(offsets_deg=(0.0,), course=False)).size == 8 * 3 + 6 + 3


def test_the_teacher_decides_like_the_replanning_oracle_where_a_hold_keeps_clear():
    scenario = for_protection(make_scenario("random-3d"), NMAC)
    actions = ActionSet(vertical=VerticalActions())
    sim = EncounterSimulator(scenario, 200, actions, protection=NMAC)
    sim.load(sample_encounters(scenario, 200, seed=5))
    teacher, oracle = TeacherOracle(clearance=1.6), ReplanningOracle(clearance=1.6)
    agree = total = 0
    for _ in range(12):  # states along the teacher's own flights
        situation = Situation(sim.picture(), actions, 1.0, NMAC, sim.level_off_z)
        mine = teacher.actions_for(situation)
        theirs = oracle.actions_for(situation)
        clear = oracle.planner.predicted_min_separation >= 1.6  # the oracle's family or return kept clear
        agree += int((mine[clear] == theirs[clear]).sum())
        total += int(clear.sum())
        sim.step(mine)
        sim.done[:] = False
    assert total > 1500
    assert agree / total > 0.97  # equally good plans, and plans only the oracle's beam finds, may differ


def test_a_descent_under_traffic_is_not_resolved_before_the_traffic_passes():
    """Descended 40 m below a level intruder that has not passed: clear of the ownship's height but
    not of the intended one, so the conflict is not over."""
    own = np.array([[5e5, 0.0, 5e5, 10.0]])
    intruder = np.array([[[5e5, 0.0, 5e5 + 600.0, -20.0]]])
    encounters = Encounters(
        own, intruder, np.ones((1, 1), bool), np.array([[60.0, 0.0]]), np.array([[[100.0, 0.0]]]),
        np.full((1, 1), np.nan),
    )  # fmt: skip
    sim = EncounterSimulator(
        make_scenario("random-3d"), 1, ActionSet(vertical=VerticalActions()), protection=NMAC
    )
    sim.load(encounters)
    sim.intended_z[:] = 100.0  # it was flying at the intruder's height and descended 40 m
    level = np.array([sim.actions.no_turn_index])
    result = sim.step(level)
    assert not result.success[0]
    for _ in range(25):  # closing at 30 m/s: it passes after 20 s and is 180 m behind at 26 s
        result = sim.step(level)
    assert result.success[0]


def test_the_service_picture_is_3d_from_heights_above_home():
    own = OwnshipState(10.0, 47.0, 8.0, 480.0, np.array([0.0, 15.0]), -1.0, 0.0, height_m=60.0)
    picture = encounter(
        own, np.array([[0.0, 900.0]]), np.array([[0.0, -30.0]]), 0.0,
        np.array([25.0, np.nan])[:1], np.array([2.0]), intended_height_m=65.0,
    ).picture()  # fmt: skip
    assert picture.own_vertical.tolist() == [[60.0, -1.0]]
    assert picture.intruder_vertical.tolist() == [[[85.0, 1.0]]]
    assert picture.intended_z.tolist() == [65.0]
    unknown = encounter(
        own, np.array([[0.0, 900.0]]), np.array([[0.0, -30.0]]), 0.0, np.array([np.nan]), np.array([np.nan])
    ).picture()
    assert unknown.intruder_vertical.tolist() == [[[60.0, -1.0]]]  # unknown altitude: at the ownship's
    assert unknown.intended_z.tolist() == [60.0]
    flat = encounter(own, np.array([[0.0, 900.0]]), np.array([[0.0, -30.0]]), 0.0).picture()
    assert flat.own_vertical.tolist() == [[0.0, 0.0]]  # horizontal policies see what they always saw


@pytest.mark.parametrize("name", ["nmac", "f3442"])
def test_each_3d_volume_flies_its_shipped_3d_policy(name):
    """daa-service and daa-eval pick policies/general-NAME for --protection NAME; it reads heights
    in units of that volume."""
    import json
    import subprocess
    import sys

    from daa_service.cli import shipped_policy
    from daa_service.policy import load_policy

    volume = PRESETS[name]
    path = shipped_policy(name)
    assert path.name == f"general-{name}"
    policy = load_policy(path)
    assert policy.metadata.protection == volume and policy.actions.vertical is not None
    assert (
        isinstance(policy.observation, VolumeStateSpec)
        and policy.observation.vertical_unit_m == volume.vertical_m
        and policy.observation.horizontal_unit_m == volume.horizontal_m
    )
    run = subprocess.run(
        [sys.executable, "-m", "sim.eval_cli", "--scenario", "random-3d", "--protection", name,
         "--controller", "policy", "--encounters", "20", "--json"],
        capture_output=True, text=True, timeout=300, check=True,
    )  # fmt: skip
    report = json.loads(run.stdout)
    assert report["protection"] == name and report["encounters"] == 20
    assert report["altitude_limit_crossings"] == 0
