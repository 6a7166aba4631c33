"""The protected volumes and the 3-D simulator's rules on them."""

import json
import math

import numpy as np
import pytest

from daa_service.core.actions import ActionSet, VerticalActions
from daa_service.core.protection import (
    NMAC,
    PRESETS,
    ProtectedVolume,
    ProtectionError,
    alert_defaults,
    resolve_protection,
    smaller_volume_problem,
)
from sim.controllers import GeometricController, OracleController, StraightController
from sim.evaluate import rollout, sample_encounters
from sim.scenarios import Encounters, for_protection, load_encounter_file, make_scenario
from sim.simulator import EncounterSimulator

FT = 0.3048
SCENARIO = make_scenario("head-on", area_m=(1e6, 1e6), max_steps=1000)


def test_presets_are_the_published_numbers():
    assert PRESETS["paper"].horizontal_m == 50.0 and PRESETS["paper"].vertical_m is None
    assert PRESETS["nmac"].horizontal_m == pytest.approx(152.4) and PRESETS[
        "nmac"
    ].vertical_m == pytest.approx(30.48)
    assert PRESETS["f3442"].horizontal_m == pytest.approx(609.6)
    assert PRESETS["f3442"].vertical_m == pytest.approx(76.2)
    do365 = PRESETS["do365"]
    assert (do365.horizontal_m, do365.vertical_m) == pytest.approx((4000 * FT, 450 * FT))
    assert do365.tau_mod_s == 35.0 and do365.hmd_m == pytest.approx(4000 * FT)
    assert NMAC is PRESETS["nmac"]


def test_cylinder_inside_needs_both_parts():
    nmac = PRESETS["nmac"]
    still = np.zeros(2)
    # Directly above, 40 m: no NMAC (the vertical limit is 30.5 m); 20 m: an NMAC.
    assert not nmac.inside(np.zeros(2), still, 40.0)
    assert nmac.inside(np.zeros(2), still, 20.0)
    assert not nmac.inside(np.array([160.0, 0.0]), still, 0.0)
    # The paper volume has no vertical limit.
    assert PRESETS["paper"].inside(np.array([30.0, 0.0]), still, 5000.0)


def test_modified_tau_puts_a_fast_closing_intruder_inside_do365():
    do365 = PRESETS["do365"]
    position, closing = np.array([0.0, 3000.0]), np.array([0.0, -100.0])
    # r = 3000 m, DMOD = 1219.2 m: tau_mod = (DMOD² - r²) / (r ṙ) = 25.0 s <= 35 s, HMD 0.
    assert do365.inside(position, closing, 0.0)
    assert not do365.inside(position, -closing, 0.0)  # opening
    assert not do365.inside(position, closing / 2.0, 0.0)  # tau_mod 50 s
    assert not do365.inside(position, closing, 200.0)  # vertically clear


def test_covers_and_the_refusal_line():
    assert PRESETS["f3442"].covers(PRESETS["nmac"]) and not PRESETS["nmac"].covers(PRESETS["f3442"])
    assert not PRESETS["paper"].covers(PRESETS["nmac"])  # 50 m < 152.4 m
    assert PRESETS["paper"].covers(PRESETS["paper"])
    line = smaller_volume_problem(PRESETS["paper"], PRESETS["nmac"])
    assert line is not None and "\n" not in line and "smaller" in line
    assert smaller_volume_problem(PRESETS["f3442"], PRESETS["nmac"]) is None


def test_custom_volume_from_json_and_toml(tmp_path):
    (tmp_path / "wide.json").write_text(json.dumps({"horizontal_m": 300.0, "vertical_m": 50.0}))
    (tmp_path / "tall.toml").write_text("horizontal_m = 100.0\nvertical_m = 90.0\n")
    assert resolve_protection(tmp_path / "wide.json") == ProtectedVolume(
        name="wide", horizontal_m=300.0, vertical_m=50.0
    )
    assert resolve_protection(str(tmp_path / "tall.toml")).vertical_m == 90.0
    (tmp_path / "bad.json").write_text(json.dumps({"horizontal_m": -1}))
    for bad, message in (("nowhere", "neither a preset"), (tmp_path / "bad.json", "horizontal_m")):
        with pytest.raises(ProtectionError, match=message):
            resolve_protection(bad)


def test_alert_thresholds_derive_from_the_volume():
    paper = alert_defaults(PRESETS["paper"])  # the paper's world: 150 m within 30 s, 300 m within 60 s
    assert (paper.high_time_s, paper.high_distance_m, paper.low_time_s, paper.low_distance_m) == (
        30,
        150,
        60,
        300,
    )
    assert paper.vertical_m == 300.0
    f3442 = alert_defaults(PRESETS["f3442"])  # HIGH: a loss of well clear predicted within 30 s
    assert (f3442.high_distance_m, f3442.low_distance_m, f3442.vertical_m) == pytest.approx(
        (609.6, 6 * 609.6, 4 * 76.2)
    )
    assert (f3442.high_time_s, f3442.low_time_s) == (30, 60)
    assert (paper.high_vertical_m, f3442.high_vertical_m) == (math.inf, pytest.approx(76.2))
    nmac = alert_defaults(PRESETS["nmac"])  # DAIDALUS's 25 s warning time, 2 radii, 1.5 half-heights
    assert (nmac.high_time_s, nmac.high_distance_m, nmac.high_vertical_m) == pytest.approx((25, 304.8, 45.72))
    assert nmac.high_keep_vertical_m == pytest.approx(60.96)  # a HIGH threat is kept within 2 half-heights
    assert (f3442.high_keep_vertical_m, paper.high_keep_vertical_m) == (pytest.approx(2 * 76.2), math.inf)
    assert (nmac.high_range_m, f3442.high_range_m) == pytest.approx((3 * 152.4, 3 * 609.6))
    assert (nmac.low_time_s, nmac.low_distance_m, nmac.vertical_m) == pytest.approx((60, 6 * 152.4, 121.92))


def _one(own, own_vertical, intruder, intruder_vertical, level_off_z=np.nan):
    return Encounters(
        np.array([own], dtype=float),
        np.array([[intruder]], dtype=float),
        np.ones((1, 1), dtype=bool),
        np.array([own_vertical], dtype=float),
        np.array([[intruder_vertical]], dtype=float),
        np.array([[level_off_z]]),
    )


def _fly(encounters, volume, actions=None, action=None, steps=200, through=False):
    """Fly ``steps`` steps of ``action`` (default straight and level); ``through``: past the episode's end."""
    sim = EncounterSimulator(SCENARIO, len(encounters), actions, protection=volume)
    sim.load(encounters)
    neutral = np.full(len(encounters), sim.actions.no_turn_index if action is None else action)
    for _ in range(steps):
        if through:
            sim.done[:] = False
        if sim.done.all():
            break
        sim.step(neutral)
    return sim


def test_an_overflight_40_m_above_is_no_nmac_and_20_m_is():
    base = np.array([5e5, 10.0, 5e5, 0.0])
    head_on = base + np.array([500.0, -20.0, 0.0, 0.0])
    above = _fly(_one(base, [100.0, 0.0], head_on, [140.0, 0.0]), PRESETS["nmac"])
    assert above.done[0] and above.steps[0] == 1  # vertically clear and not closing: safe at once
    above = _fly(_one(base, [100.0, 0.0], head_on, [140.0, 0.0]), PRESETS["nmac"], steps=30, through=True)
    assert above.min_separation_m[0] < 20.0  # it passed right over
    assert not above.ever_nmac[0] and not above.ever_violated[0]
    assert above.cpa_vertical_m[0] == pytest.approx(40.0)
    close = _fly(_one(base, [100.0, 0.0], head_on, [120.0, 0.0]), PRESETS["nmac"])
    assert close.ever_nmac[0] and close.ever_violated[0] and close.done[0]
    # The paper volume has no vertical limit: 40 m above is still a collision there.
    paper = _fly(_one(base, [100.0, 0.0], head_on, [140.0, 0.0]), PRESETS["paper"])
    assert paper.ever_violated[0] and paper.ever_nmac[0] is np.False_


def test_a_climbing_intruder_climbs_levels_off_and_is_judged_on_the_cylinder():
    base = np.array([5e5, 0.0, 5e5, 0.0])  # the ownship hovers at 60 m
    intruder = base + np.array([2000.0, -50.0, 0.0, 0.0])  # CPA (0 m horizontally) after 40 s
    # Climbing 3 m/s from 0 m, levelling off at 60 m after 20 s: co-altitude at the CPA.
    sim = _fly(_one(base, [60.0, 0.0], intruder, [0.0, 3.0], level_off_z=60.0), PRESETS["nmac"], steps=19)
    assert sim.intruder_vertical[0, 0] == pytest.approx([57.0, 3.0])
    sim.step(np.array([sim.actions.no_turn_index]))
    assert sim.intruder_vertical[0, 0] == pytest.approx([60.0, 0.0])  # levelled off
    for _ in range(25):
        sim.step(np.array([sim.actions.no_turn_index]))
    assert sim.ever_nmac[0] and sim.done[0]
    # Without the level-off it would be 60 m above at the CPA: no NMAC.
    free = _fly(_one(base, [60.0, 0.0], intruder, [0.0, 3.0]), PRESETS["nmac"], steps=60, through=True)
    assert not free.ever_nmac[0] and free.cpa_vertical_m[0] > 30.5


def test_well_clear_loss_does_not_end_the_flight_but_nmac_does():
    base = np.array([5e5, 10.0, 5e5, 0.0])
    passing = base + np.array([2000.0, -20.0, 300.0, 0.0])  # 300 m abeam: inside 609.6 m, no NMAC
    sim = _fly(_one(base, [60.0, 0.0], passing, [60.0, 0.0]), PRESETS["f3442"])
    assert sim.ever_violated[0] and not sim.ever_nmac[0]
    assert sim.steps[0] > 67  # flew on past the closest approach (t = 66.7 s)


def test_the_floor_and_ceiling_are_never_crossed():
    actions = ActionSet(vertical=VerticalActions(speeds_mps=(-4.0, 0.0, 4.0), floor_m=10.0, ceiling_m=120.0))
    far = np.array([9e5, 0.0, 9e5, 0.0])
    own = np.array([5e5, 10.0, 5e5, 0.0])
    descend, climb = actions.size // 2 - 1, actions.size // 2 + 1
    assert actions.climb_mps(descend) == -4.0 and actions.climb_mps(climb) == 4.0
    low = _fly(_one(own, [21.0, 0.0], far, [0.0, 0.0]), PRESETS["nmac"], actions, descend, 10, through=True)
    assert low.own_vertical[0, 0] == 10.0 and low.own_z_range[0, 0] == 10.0
    high = _fly(_one(own, [100.0, 0.0], far, [0.0, 0.0]), PRESETS["nmac"], actions, climb, 10, through=True)
    assert high.own_vertical[0, 0] == 120.0 and high.own_z_range[0, 1] == 120.0


def test_old_encounter_files_load_as_level_flight(tmp_path):
    old = {
        "encounters": [
            {
                "ownship": {"x": 0, "y": 0, "vx": 10, "vy": 0},
                "intruders": [{"x": 500, "y": 0, "vx": -10, "vy": 0}],
            }
        ]
    }
    (tmp_path / "old.json").write_text(json.dumps(old))
    encounters = load_encounter_file(tmp_path / "old.json").all_encounters()
    assert encounters.ownship.tolist() == [[0.0, 10.0, 0.0, 0.0]]
    assert (encounters.own_vertical == 0).all() and (encounters.intruder_vertical == 0).all()
    assert np.isnan(encounters.level_off_z).all()
    new = json.loads(json.dumps(old))
    new["encounters"][0]["intruders"][0].update(z=150.0, vz=-3.0, level_off_z=60.0)
    (tmp_path / "new.json").write_text(json.dumps(new))
    climbing = load_encounter_file(tmp_path / "new.json").all_encounters()
    assert climbing.intruder_vertical[0, 0].tolist() == [150.0, -3.0] and climbing.level_off_z[0, 0] == 60.0


def test_random_3d_draws_true_conflicts_inside_the_volume_and_a_third_climbing():
    for name in ("nmac", "f3442"):
        volume = PRESETS[name]
        scenario = for_protection(make_scenario("random-3d"), volume)
        encounters = sample_encounters(scenario, 3000, seed=1)
        outcomes = rollout(StraightController(), scenario, encounters, protection=volume)
        # Unmitigated, nearly every one is inside the volume (a drawn miss is inside it at a step
        # time only up to one step of motion).
        assert outcomes.violation.mean() > 0.95, name
        climbing = encounters.intruder_vertical[..., 1] != 0
        share = climbing[encounters.present].mean()
        assert abs(share - 1 / 3) < 0.03, name
        speeds = np.hypot(encounters.intruders[..., 1], encounters.intruders[..., 3])[encounters.present]
        assert speeds.max() <= 90.0 and speeds.min() >= 5.0


def test_the_2d_random_scenario_draws_the_same_encounters_as_before():
    scenario = make_scenario("random")
    encounters = sample_encounters(scenario, 100, seed=0)
    assert (encounters.intruder_vertical == 0).all() and (encounters.own_vertical == 0).all()
    fitted = sample_encounters(for_protection(scenario, PRESETS["paper"]), 100, seed=0)
    np.testing.assert_array_equal(encounters.intruders, fitted.intruders)


def test_baselines_use_the_vertical_when_they_may():
    volume = PRESETS["nmac"]
    scenario = for_protection(make_scenario("random-3d"), volume)
    encounters = sample_encounters(scenario, 150, seed=2)
    vertical = ActionSet(vertical=VerticalActions())
    flat = rollout(OracleController(), scenario, encounters, protection=volume)
    both = rollout(OracleController(), scenario, encounters, vertical, protection=volume)
    assert both.nmac.sum() <= flat.nmac.sum()
    assert not both.altitude_limit_crossed.any()
    geometric = rollout(GeometricController(), scenario, encounters, vertical, protection=volume)
    assert (geometric.mean_altitude_deviation_m > 0).any()  # it does climb or descend
    assert not geometric.altitude_limit_crossed.any()
    assert math.isfinite(float(np.nanmax(both.time_to_course_s)))


def test_the_oracle_tail_is_the_exact_minimum_over_future_steps():
    """The straight-flight tail (convex pieces, level-offs) against brute force over 2000 steps."""
    from sim.controllers import _Flight

    rng = np.random.default_rng(7)
    n, k = 400, 2
    picture_args = {
        "own_position": rng.uniform(-50, 50, (n, 2)),
        "own_velocity": rng.uniform(-20, 20, (n, 2)),
        "intended_course_rad": np.zeros(n),
        "intruder_position": rng.uniform(-2000, 2000, (n, k, 2)),
        "intruder_velocity": rng.uniform(-60, 60, (n, k, 2)),
        "present": np.ones((n, k), dtype=bool),
        "own_vertical": np.stack([rng.uniform(30, 100, n), np.zeros(n)], axis=-1),
        "intruder_vertical": np.stack([rng.uniform(0, 200, (n, k)), rng.uniform(-8, 8, (n, k))], axis=-1),
    }
    from daa_service.core.observation import TrafficPicture

    picture = TrafficPicture(**picture_args)
    level = picture.intruder_vertical[..., 0] + picture.intruder_vertical[..., 1] * rng.uniform(1, 60, (n, k))
    level[rng.uniform(size=(n, k)) < 0.5] = np.nan  # half never level off
    for volume in (PRESETS["nmac"], PRESETS["f3442"], PRESETS["paper"]):
        flight = _Flight.of(picture, level, 1.0, volume, (-np.inf, np.inf))
        tail = flight.straight_tail(0.0)
        brute = np.full(n, np.inf)
        walker = flight.copy()
        for _ in range(2000):
            brute = np.minimum(brute, walker.step(np.zeros(n), np.zeros(n)))
        # Where every relative horizontal speed is at least 10 m/s, the horizontal range 2000 s on is
        # over 15 km and only grows: no later step can be nearer, so brute force is the exact minimum.
        relative = picture.intruder_velocity - picture.own_velocity[:, None, :]
        fast = (np.hypot(relative[..., 0], relative[..., 1]) >= 10.0).all(axis=1)
        assert fast.sum() > 300
        np.testing.assert_allclose(tail[fast], brute[fast], rtol=1e-9, atol=1e-9, err_msg=volume.name)
