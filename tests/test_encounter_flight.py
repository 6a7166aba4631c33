"""Paired encounters flown in 3-D: the cylinder rules, trajectory following, AP_Avoidance, files, figures."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from daa_service.core.protection import NMAC, PRESETS
from sim.ap_avoidance import HIGH, LOW, NONE, ApAvoidanceController
from sim.controllers import StraightController, make_controller
from sim.encounter_model.figures import ratio_with_interval, safety_figures, weighted_rate
from sim.encounter_model.files import has_trajectories, paired_from_file, write_encounter_file
from sim.encounter_model.flight import FlightOutcomes, fly, segment_inside
from sim.encounter_model.pairing import PairedEncounters
from sim.scenarios import load_encounter_file

F3442 = PRESETS["f3442"]
DURATION_S = 90
TCA_S = 60


def straight_encounter(
    hmd_m: float,
    vmd_m: float,
    own_speed: float = 15.0,
    intruder_speed: float = 50.0,
    angle_deg: float = 180.0,
) -> PairedEncounters:
    """One level encounter, ownship north-bound, the intruder straight at ``angle_deg`` to it."""
    t = np.arange(DURATION_S + 1, dtype=np.float64)
    own_v = np.array([0.0, own_speed, 0.0])
    own0 = np.array([0.0, -own_speed * TCA_S, 60.0])
    heading = math.radians(angle_deg)
    v = intruder_speed * np.array([math.sin(heading), math.cos(heading), 0.0])
    relative = v - own_v
    across = np.array([relative[1], -relative[0], 0.0]) / np.linalg.norm(relative[:2])
    at_tca = hmd_m * across + np.array([0.0, 0.0, 60.0 + vmd_m])
    track = at_tca + (t - TCA_S)[:, None] * v
    return PairedEncounters(
        own_position_m=own0[None],
        own_velocity_mps=own_v[None],
        intruder_m=track[None],
        weight=np.ones(1),
        hmd_m=np.array([hmd_m]),
        vmd_m=np.array([vmd_m]),
        tca_s=np.array([float(TCA_S)]),
    )


def combined(*encounters: PairedEncounters) -> PairedEncounters:
    return PairedEncounters.concatenate(list(encounters))


def test_a_crossing_between_two_samples_is_caught():
    # 400 m/s relative, the samples 200 m either side of a 10 m miss: both samples are outside.
    start, end = np.array([[-200.0, 10.0]]), np.array([[200.0, 10.0]])
    assert segment_inside(start, end, np.array([0.0]), np.array([0.0]), 152.4, 30.48)[0]
    assert not segment_inside(start, end, np.array([40.0]), np.array([40.0]), 152.4, 30.48)[0]
    # Climbing through the layer while outside horizontally: no.
    assert not segment_inside(
        np.array([[300.0, 0.0]]), np.array([[250.0, 0.0]]), np.array([-50.0]), np.array([50.0]), 152.4, 30.48
    )[0]
    # Inside horizontally the whole second, vertical separation passing through zero: yes.
    assert segment_inside(
        np.array([[10.0, 0.0]]), np.array([[12.0, 0.0]]), np.array([-50.0]), np.array([50.0]), 152.4, 30.48
    )[0]


def test_segment_inside_is_the_minimum_over_the_segment():
    """Against 2001 fractions of each segment: never misses a sampled point inside, and a segment
    found inside has a sampled point within the grid's resolution of the cylinder."""
    rng = np.random.default_rng(11)
    n = 4000
    start = rng.normal(0, 250, (n, 2))
    end = start + np.where(rng.random((n, 1)) < 0.1, 0.0, rng.normal(0, 150, (n, 2)))  # some still
    start_z = rng.normal(0, 50, n)
    end_z = start_z + np.where(rng.random(n) < 0.2, 0.0, rng.normal(0, 30, n))  # some level
    got = segment_inside(start, end, start_z, end_z, 152.4, 30.48)
    s = np.linspace(0.0, 1.0, 2001)[:, None]
    x, y = start[:, 0] + s * (end[:, 0] - start[:, 0]), start[:, 1] + s * (end[:, 1] - start[:, 1])
    z = start_z + s * (end_z - start_z)
    excess = np.maximum(np.hypot(x, y) - 152.4, np.abs(z) - 30.48).min(axis=0)  # metres outside, at best
    assert (got | (excess >= 0)).all()
    assert (excess[got] < 0.5).all()  # 150 m/s over 2000 steps: < 0.1 m between samples
    assert 0.1 < got.mean() < 0.9


def test_vertical_separation_decides_nmac_and_well_clear():
    encounters = combined(
        straight_encounter(0.0, 0.0), straight_encounter(0.0, 40.0), straight_encounter(0.0, 100.0)
    )
    out = fly(StraightController(), encounters, NMAC, F3442, NMAC, sensor=None)
    # 40 m apart vertically and 0 m horizontally is no NMAC, but a loss of F3442 well clear (76.2 m).
    assert out.nmac.tolist() == [True, False, False]
    assert out.lowc.tolist() == [True, True, False]
    np.testing.assert_allclose(out.min_horizontal_m, 0.0, atol=1.0)
    assert not out.alerted.any()


def test_the_simulator_flies_the_trajectory():
    """A turning, climbing intruder: after every step the simulator's intruder sits on its trajectory."""
    t = np.arange(DURATION_S + 1, dtype=np.float64)
    heading = 0.02 * t**1.2
    step = 40.0 * np.stack([np.sin(heading), np.cos(heading)], axis=1)
    xy = np.vstack([[0.0, 0.0], np.cumsum(step[:-1], axis=0)]) + np.array([-1500.0, -300.0])
    track = np.column_stack([xy, 60.0 + 2.0 * t])
    encounters = PairedEncounters(
        own_position_m=np.array([[0.0, -600.0, 60.0]]),
        own_velocity_mps=np.array([[0.0, 10.0, 0.0]]),
        intruder_m=track[None],
        weight=np.ones(1),
        hmd_m=np.zeros(1),
        vmd_m=np.zeros(1),
        tca_s=np.array([60.0]),
    )
    seen = []

    class Recorder(StraightController):
        def act(self, sim):
            seen.append((int(sim.steps[0]), sim.intruders[0, 0, [0, 2]].copy()))
            return super().act(sim)

    fly(Recorder(), encounters, NMAC, F3442, NMAC, sensor=None)
    assert len(seen) == DURATION_S
    for steps, position in seen:
        np.testing.assert_allclose(position, track[steps, :2], atol=1e-6)


def test_ap_avoidance_acts_only_inside_its_fail_distances():
    geometries = combined(
        straight_encounter(0.0, 0.0),  # head-on, level: HIGH
        straight_encounter(150.0, 0.0),  # passes 150 m abeam: inside warn 300 m, outside fail 100 m
        straight_encounter(0.0, 120.0),  # overhead 120 m: outside fail 100 m vertically
        straight_encounter(0.0, 0.0, angle_deg=90.0),  # crossing from the left, level: HIGH
    )
    controller = ApAvoidanceController()
    out = fly(controller, geometries, NMAC, F3442, NMAC, sensor=None)
    assert out.alerted.tolist() == [True, False, False, True]
    # Moving perpendicular out of the head-on intruder's path clears the 100 m fail distance, which
    # is inside the NMAC radius (152.4 m): with copter defaults AP_Avoidance does not prevent the NMAC.
    assert 100.0 < out.min_horizontal_m[0] < 152.4 and out.nmac[0]
    # It turned about 30 s (+2 s escape) before the closest approach, not earlier.
    assert TCA_S - 35 <= out.alert_time_s[0] <= TCA_S - 25


def test_ap_avoidance_threat_levels_and_hysteresis():
    controller = ApAvoidanceController()
    controller.reset(_Stub(n=1))
    controller._update_level(np.array([HIGH]))
    assert controller.level[0] == HIGH
    controller._time_s += 1.0
    controller._update_level(np.array([NONE]))
    assert controller.level[0] == HIGH  # falls no sooner than 2 s after the rise
    controller._time_s += 1.0
    controller._update_level(np.array([LOW]))
    assert controller.level[0] == LOW


class _Stub:
    def __init__(self, n: int) -> None:
        self.num_encounters = n


def test_ap_avoidance_climb_descend_moves_away_vertically():
    above, below = straight_encounter(0.0, 20.0), straight_encounter(0.0, -20.0)
    encounters = combined(above, below)
    seen = {}

    class Vertical(ApAvoidanceController):
        def act(self, sim):
            action = super().act(sim)
            seen.setdefault("climb", []).append(self.vertical_rate_mps(sim).copy())
            return action

    out = fly(Vertical(action="climb-descend"), encounters, NMAC, F3442, NMAC, sensor=None)
    climb = np.array(seen["climb"])
    assert climb[:, 0].min() == -1.5 and climb[:, 1].max() == 2.5  # descend from above, climb over below
    assert out.alerted.all() and not out.nmac.any()


def test_sensor_errors_are_flown_and_deterministic():
    encounters = combined(*(straight_encounter(h, 0.0) for h in (0.0, 60.0, 120.0, 300.0)))
    from sim.encounter_model.sensor import AdsbSensorModel

    sensor = AdsbSensorModel(nacp=7, dropout_probability=0.3)
    geometric = make_controller("geometric")
    a = fly(geometric, encounters, NMAC, F3442, NMAC, sensor=sensor, seed=5)
    b = fly(geometric, encounters, NMAC, F3442, NMAC, sensor=sensor, seed=5)
    truth = fly(geometric, encounters, NMAC, F3442, NMAC, sensor=None)
    np.testing.assert_array_equal(a.min_horizontal_m, b.min_horizontal_m)
    assert not np.allclose(a.min_horizontal_m, truth.min_horizontal_m)


def test_trajectory_files_round_trip_and_old_files_load_unchanged(tmp_path):
    encounters = combined(straight_encounter(10.0, 5.0), straight_encounter(-200.0, -30.0, angle_deg=45.0))
    path = write_encounter_file(tmp_path / "enc.json", encounters, NMAC.horizontal_m)
    scenario = load_encounter_file(path)
    assert has_trajectories(scenario)
    back = paired_from_file(scenario)
    for field in ("own_position_m", "own_velocity_mps", "intruder_m", "weight", "tca_s"):
        np.testing.assert_array_equal(getattr(back, field), getattr(encounters, field))
    old = tmp_path / "old.json"
    ownship, intruder = {"x": 0, "y": 0, "vx": 10, "vy": 0}, {"x": 500, "y": 0, "vx": -10, "vy": 0}
    old.write_text(json.dumps({"encounters": [{"ownship": ownship, "intruders": [intruder]}]}))
    legacy = load_encounter_file(old)
    assert not has_trajectories(legacy)
    assert legacy.encounters[0].ownship.z == 0.0 and legacy.encounters[0].weight == 1.0
    np.testing.assert_array_equal(legacy.all_encounters().intruders[0, 0], [500.0, -10.0, 0.0, 0.0])


def test_weighted_figures():
    weight = np.array([1.0, 1.0, 2.0, 4.0])
    p, (low, high) = weighted_rate(weight, np.array([True, False, False, True]))
    assert p == pytest.approx(5 / 8) and low < p < high
    ratio, (r_low, r_high) = ratio_with_interval(
        np.ones(200), np.arange(200) < 10, np.arange(200) < 40, seed=0
    )
    assert ratio == pytest.approx(0.25) and r_low < 0.25 < r_high
    assert ratio_with_interval(np.ones(3), np.zeros(3, bool), np.zeros(3, bool), 0)[0] is None


def test_ratio_interval_is_the_paired_poisson_bootstrap():
    # 100 of 400 unequipped NMACs remain: the bootstrap's ratio E*/(E*+F*) has the binomial-like
    # spread sqrt(R(1-R)/400); with 400 replicates its 95 % width is within 20 % of 2*1.96 of that.
    n, unequipped, equipped = 2000, np.arange(2000) < 400, np.arange(2000) < 100
    ratio, (low, high) = ratio_with_interval(np.ones(n), equipped, unequipped, seed=3)
    spread = math.sqrt(0.25 * 0.75 / 400)
    assert ratio == pytest.approx(0.25) and 0.8 < (high - low) / (2 * 1.96 * spread) < 1.2
    # Encounters with no event in either flight do not move a replicate: padding them changes nothing.
    pad = np.zeros(5000, dtype=bool)
    padded = ratio_with_interval(
        np.ones(n + 5000), np.concatenate([pad, equipped]), np.concatenate([pad, unequipped]), seed=3
    )
    assert padded == (ratio, (low, high))


def test_safety_figures_of_a_known_set():
    n = 4
    false = np.zeros(n, dtype=bool)

    def outcome(nmac, alerted, alert_time):
        return FlightOutcomes(
            nmac=np.array(nmac), lowc=np.array(nmac), violation=np.array(nmac), alerted=np.array(alerted),
            alert_time_s=np.array(alert_time, dtype=float), min_horizontal_m=np.zeros(n),
            vertical_at_min_m=np.zeros(n), steps=np.zeros(n, dtype=int),
        )  # fmt: skip

    unequipped = outcome([True, True, False, False], false, [np.nan] * n)
    equipped = outcome([False, True, False, False], [True, True, True, False], [30, 40, 50, np.nan])
    figures = safety_figures("x", equipped, unequipped, np.ones(n), np.full(n, 60.0), seed=0, seconds=1.0)
    assert figures.risk_ratio == pytest.approx(0.5)
    assert figures.alert_rate == pytest.approx(0.75)
    assert figures.nuisance_alert_rate == pytest.approx(0.5)  # one of the two encounters that stay clear
    assert figures.alert_to_cpa_s_median == pytest.approx(20.0)


def test_the_trajectory_oracle_avoids_a_turning_intruder_it_sees_coming():
    """An intruder that turns onto the ownship late: the oracle (planning with the trajectory) clears it."""
    from sim.encounter_model.oracle import TrajectoryOracle

    t = np.arange(DURATION_S + 1, dtype=np.float64)
    own0, own_v = np.array([0.0, -15.0 * TCA_S, 60.0]), np.array([0.0, 15.0, 0.0])
    # Flies west 800 m east of the meeting point, then turns at 3 deg/s to come head-on from the north.
    heading = np.where(t < 30, -np.pi / 2, np.maximum(-np.pi / 2 - np.radians(3.0) * (t - 30), -np.pi))
    step = 40.0 * np.stack([np.sin(heading), np.cos(heading)], axis=1)
    xy = np.vstack([[0.0, 0.0], np.cumsum(step[:-1], axis=0)])
    xy += own0[:2] + own_v[:2] * TCA_S - xy[TCA_S]  # on the ownship at the closest approach
    encounters = PairedEncounters(
        own_position_m=own0[None], own_velocity_mps=own_v[None],
        intruder_m=np.column_stack([xy, np.full(len(t), 60.0)])[None], weight=np.ones(1),
        hmd_m=np.zeros(1), vmd_m=np.zeros(1), tca_s=np.array([float(TCA_S)]),
    )  # fmt: skip
    assert fly(StraightController(), encounters, NMAC, F3442, NMAC).nmac[0]
    out = fly(TrajectoryOracle(), encounters, NMAC, F3442, NMAC, truth=True)
    assert not out.nmac[0] and out.min_horizontal_m[0] >= NMAC.horizontal_m
    assert out.alerted[0]
    with pytest.raises(RuntimeError, match="truth"):
        fly(TrajectoryOracle(), encounters, NMAC, F3442, NMAC, truth=False)


def test_vertical_actions_of_the_action_set_are_flown_and_judged():
    """Climbing through the action set's vertical speeds leaves a level head-on intruder below."""
    from daa_service.core.actions import ActionSet, VerticalActions

    actions = ActionSet(vertical=VerticalActions())

    class Climber(StraightController):
        def __init__(self):
            self.actions = actions

        def act(self, sim):
            climb = int(
                np.flatnonzero((np.asarray(actions.turns_deg) == 0) & (np.asarray(actions.climbs_mps) > 0))[0]
            )
            return np.full(sim.num_encounters, climb, dtype=np.int64)

    encounter = straight_encounter(0.0, 0.0)
    out = fly(Climber(), encounter, NMAC, F3442, NMAC)
    assert not out.nmac[0] and out.vertical_at_min_m[0] > NMAC.half_height_m and out.alerted[0]
    assert fly(StraightController(), encounter, NMAC, F3442, NMAC).nmac[0]


class _EngagedOnCourse(StraightController):
    """Flies its course throughout, but has taken the vehicle off its mission (engaged) from 10 s on."""

    def reset(self, sim) -> None:
        self.engaged = np.zeros(sim.num_encounters, dtype=bool)

    def act(self, sim) -> np.ndarray:
        self.engaged = np.full(sim.num_encounters, sim.steps[0] * sim.scenario.dt_s >= 10.0)
        return super().act(sim)


def test_an_engagement_is_an_alert_even_on_course():
    """The alert is the first step off the mission: an engagement that holds the course counts, as the
    service's engagement switches the vehicle to GUIDED whatever the policy then commands."""
    encounters = combined(straight_encounter(1000.0, 0.0), straight_encounter(1200.0, 0.0))
    out = fly(_EngagedOnCourse(), encounters, NMAC, F3442, NMAC, sensor=None)
    assert out.alerted.all() and out.alert_time_s.tolist() == [10.0, 10.0]
    assert not fly(StraightController(), encounters, NMAC, F3442, NMAC, sensor=None).alerted.any()
