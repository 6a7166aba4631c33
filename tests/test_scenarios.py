"""Scenario laws (bounds, seeding) and clear errors for bad scenario input."""

import json

import numpy as np
import pytest

from daa_service.core.geometry import closest_approach
from sim.scenarios import ScenarioError, load_encounter_file, make_scenario


def test_head_on_follows_the_paper():
    e = make_scenario("head-on").sample(np.random.default_rng(0), 5000)
    assert np.all(e.ownship[:, [0, 2]] == [300.0, 500.0]) and np.all(e.intruders[:, 0, [0, 2]] == [800, 500])
    assert e.ownship[:, 1].min() >= 10.0 and e.ownship[:, 1].max() <= 15.0
    assert e.intruders[:, 0, 1].min() >= -16.0 and e.intruders[:, 0, 1].max() <= -10.0
    assert np.all(e.ownship[:, 3] == 0.0) and np.all(e.intruders[:, 0, 3] == 0.0)
    # Uniform: the draws fill the range.
    assert e.ownship[:, 1].min() < 10.1 and e.ownship[:, 1].max() > 14.9


def test_head_on_crossing_follows_the_paper():
    e = make_scenario("head-on-crossing").sample(np.random.default_rng(0), 2000)
    assert np.all(e.ownship[:, [0, 2]] == [200.0, 600.0])
    assert np.all(e.intruders[:, 0, [0, 2]] == [500.0, 600.0])
    assert np.all(e.intruders[:, 1, [0, 2]] == [500.0, 100.0])
    assert np.all(e.intruders[:, 1, 1] == 0.0)
    assert e.intruders[:, 1, 3].min() >= 9.0 and e.intruders[:, 1, 3].max() <= 15.0


def test_seeding_is_deterministic():
    for name in ("head-on", "head-on-crossing", "random"):
        scenario = make_scenario(name)
        a = scenario.sample(np.random.default_rng(7), 50)
        b = scenario.sample(np.random.default_rng(7), 50)
        c = scenario.sample(np.random.default_rng(8), 50)
        np.testing.assert_array_equal(a.intruders, b.intruders)
        assert not np.array_equal(a.intruders, c.intruders)


def test_random_encounters_are_real_conflicts():
    scenario = make_scenario("random", max_intruders_k=3, conflict_time_s=(10.0, 60.0))
    e = scenario.sample(np.random.default_rng(1), 3000)
    counts = e.present.sum(axis=1)
    assert counts.min() == 1 and counts.max() == 3
    rel_pos = e.intruders[..., [0, 2]] - e.ownship[:, None, [0, 2]]
    rel_vel = e.intruders[..., [1, 3]] - e.ownship[:, None, [1, 3]]
    t, d = closest_approach(rel_pos, rel_vel)
    assert np.all(d[e.present] < scenario.collision_distance_m)
    # Placed inside the disc at a time in [10, 60] s: the CPA is within the disc's crossing time.
    slack = scenario.collision_distance_m / np.linalg.norm(rel_vel, axis=-1)
    assert np.all(np.abs(np.clip(t, 10.0, 60.0) - t)[e.present] <= slack[e.present])
    assert np.linalg.norm(rel_pos, axis=-1)[e.present].min() >= scenario.min_start_range_m
    speeds = np.hypot(e.intruders[..., 1], e.intruders[..., 3])[e.present]
    assert speeds.min() >= 5.0 and speeds.max() <= 40.0
    bearings = np.arctan2(rel_pos[..., 0], rel_pos[..., 1])[e.present]
    assert np.histogram(bearings, bins=8)[0].min() > 100  # from every bearing


@pytest.mark.parametrize(
    ("name", "params", "field"),
    [
        ("head-on", {"ownship_speed_mps": (-1.0, 5.0)}, "ownship_speed_mps"),
        ("head-on", {"ownship_speed_mps": (15.0, 10.0)}, "ownship_speed_mps"),
        ("head-on", {"collision_distance_m": float("nan")}, "collision_distance_m"),
        ("random", {"intruder_speed_mps": (5.0, float("inf"))}, "intruder_speed_mps"),
        ("random", {"max_intruders_k": 0}, "max_intruders_k"),
        ("head-on", {"no_such_field": 1}, "no_such_field"),
        ("file", {"encounters": []}, "encounters"),
    ],
)
def test_bad_parameters_name_the_field(name, params, field):
    with pytest.raises(ScenarioError, match=field):
        make_scenario(name, **params)


def test_unknown_scenario_lists_the_known_ones():
    with pytest.raises(ScenarioError, match=r"unknown scenario 'tail-chase'.*head-on"):
        make_scenario("tail-chase")


def test_encounter_file_round_trip(tmp_path):
    path = tmp_path / "set.json"
    path.write_text(json.dumps({
        "collision_distance_m": 30.0,
        "encounters": [
            {"name": "h0", "ownship": {"x": 300.0, "y": 500.0, "vx": 12.0, "vy": 0.0},
             "intruders": [{"x": 800.0, "y": 500.0, "vx": -13.0, "vy": 0.0}]},
            {"name": "two", "ownship": {"x": 0.0, "y": 0.0, "vx": 0.0, "vy": 10.0},
             "intruders": [{"x": 0.0, "y": 900.0, "vx": 0.0, "vy": -10.0},
                           {"x": 500.0, "y": 500.0, "vx": -10.0, "vy": 0.0}]},
        ],
    }))  # fmt: skip
    scenario = load_encounter_file(path)
    assert scenario.collision_distance_m == 30.0 and scenario.dt_s == 1.0
    assert scenario.area_m == (1000.0, 1000.0) and scenario.max_intruders == 2
    e = scenario.all_encounters()
    np.testing.assert_array_equal(e.ownship[0], [300.0, 12.0, 500.0, 0.0])
    assert e.present.tolist() == [[True, False], [True, True]]
    np.testing.assert_array_equal(e.intruders[1, 1], [500.0, -10.0, 500.0, 0.0])


@pytest.mark.parametrize(
    ("content", "message"),
    [
        ("{not json", "not valid JSON"),
        ("[]", "must hold a JSON object"),
        ('{"encounters": []}', "encounters"),
        ('{"encounters": [{"ownship": {"x": 0, "y": 0, "vx": 1}, "intruders": []}]}', "vy"),
        ('{"encounters": [{"ownship": {"x": 0, "y": 0, "vx": 1, "vy": 0}, "intruders": []}]}', "intruders"),
        ('{"dt_s": -1, "encounters": []}', "dt_s"),
    ],
)
def test_malformed_encounter_files_get_clear_errors(tmp_path, content, message):
    path = tmp_path / "bad.json"
    path.write_text(content)
    with pytest.raises(ScenarioError, match=message):
        load_encounter_file(path)
    with pytest.raises(ScenarioError, match="no such file"):
        load_encounter_file(tmp_path / "missing.json")
