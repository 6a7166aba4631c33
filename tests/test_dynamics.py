"""The dynamics against the paper's equations (1)-(3), and the episode rules."""

import numpy as np
import pytest

from sim.dynamics import propagate, transition_matrix
from sim.scenarios import Encounters, make_scenario
from sim.simulator import EncounterSimulator, RewardConfig

STRAIGHT, RIGHT_10 = 2, 4


def encounter(ownship, intruders):
    """Encounters of one ownship [x, vx, y, vy] and its intruders."""
    intruders = np.asarray(intruders, dtype=float).reshape(1, -1, 4)
    present = np.ones(intruders.shape[:2], dtype=bool)
    return Encounters(np.asarray(ownship, dtype=float).reshape(1, 4), intruders, present)


OFFSET = np.array([5e5, 0.0, 5e5, 0.0])
"""Puts test geometry in the middle of a 1000 km area, so nothing leaves it."""


def simulator(ownship, intruders, **scenario):
    params = {"area_m": (1e6, 1e6), "max_steps": 1000, **scenario}
    sim = EncounterSimulator(make_scenario("head-on", **params), 1)
    sim.load(encounter(np.add(ownship, OFFSET), np.add(intruders, OFFSET)))
    return sim


def test_transition_matrix_is_equation_3():
    t = 0.5
    expected = np.array([[1, t, 0, 0], [0, 1, 0, 0], [0, 0, 1, t], [0, 0, 0, 1]], dtype=float)
    np.testing.assert_array_equal(transition_matrix(t), expected)


@pytest.mark.parametrize("dt", [1.0, 0.25, 2.0])
def test_straight_flight_is_x_k_equals_F_x_k_minus_1(dt):
    own, intruder = [0.0, 12.0, 10.0, -3.0], [3000.0, -11.0, 40.0, 2.0]
    sim = simulator(own, [intruder], dt_s=dt)
    expected_own, expected_intruder = np.add(own, OFFSET), np.add(intruder, OFFSET)
    F = transition_matrix(dt)
    for _ in range(20):
        sim.step(np.array([STRAIGHT]))
        expected_own, expected_intruder = F @ expected_own, F @ expected_intruder
        np.testing.assert_allclose(sim.ownship[0], expected_own, rtol=0, atol=1e-9)
        np.testing.assert_allclose(sim.intruders[0, 0], expected_intruder, rtol=0, atol=1e-9)
    np.testing.assert_allclose(propagate(np.array(own), dt), F @ np.array(own))


def test_turn_rotates_velocity_clockwise_then_moves():
    sim = simulator([0.0, 0.0, 0.0, 10.0], [[5000.0, 0.0, 5000.0, 0.0]])  # northbound at 10 m/s
    sim.step(np.array([RIGHT_10]))  # +10°: towards east
    heading = np.deg2rad(10.0)
    velocity = 10.0 * np.array([np.sin(heading), np.cos(heading)])
    expected = OFFSET + np.array([velocity[0], velocity[0], velocity[1], velocity[1]])
    np.testing.assert_allclose(sim.ownship[0], expected)
    assert np.hypot(sim.ownship[0, 1], sim.ownship[0, 3]) == pytest.approx(10.0)
    assert np.rad2deg(sim.heading_offset_rad[0]) == pytest.approx(10.0)


def test_head_on_straight_collides_with_minus_200():
    sim = simulator([300.0, 12.0, 500.0, 0.0], [[800.0, -13.0, 500.0, 0.0]])
    rewards = []
    while not sim.done[0]:
        result = sim.step(np.array([STRAIGHT]))
        rewards.append(result.reward[0])
    assert result.collision[0] and result.terminated[0] and not result.success[0]
    assert rewards[-1] == -200.0 and set(rewards[:-1]) == {0.0}
    assert sim.min_separation_m[0] < 50.0
    # 500 m closing at 25 m/s: below 50 m after 18 s (450 m).
    assert sim.steps[0] == 19


def test_passing_wide_is_safe_plus_one_once_range_opens():
    sim = simulator([0.0, 10.0, 0.0, 0.0], [[400.0, -10.0, 100.0, 0.0]])  # CPA 100 m at t = 20
    while not sim.done[0]:
        result = sim.step(np.array([STRAIGHT]))
    assert result.success[0] and result.reward[0] == 1.0
    assert sim.steps[0] == 21  # range opens right after the closest approach
    assert sim.min_separation_m[0] == pytest.approx(100.0)


def test_step_limit_and_leaving_the_area_truncate_without_success():
    far = [[50_000.0, 0.0, 50_000.0, 0.0]]
    sim = simulator([0.0, 10.0, 0.0, 10.0], far, max_steps=5)
    results = [sim.step(np.array([STRAIGHT])) for _ in range(5)]
    assert results[-1].truncated[0] and not results[-1].terminated[0] and sim.steps[0] == 5
    assert not any(r.truncated[0] for r in results[:-1])

    scenario = make_scenario("head-on", area_m=(100.0, 100.0), max_steps=1000)
    sim = EncounterSimulator(scenario, 1)
    sim.load(encounter([50.0, 20.0, 50.0, 0.0], far))
    steps = 0
    while not sim.done[0]:
        result = sim.step(np.array([STRAIGHT]))
        steps += 1
    assert result.truncated[0] and not result.success[0] and steps == 3  # x = 110 > 100


def test_done_encounters_stay_put_and_others_go_on():
    sim = EncounterSimulator(make_scenario("head-on", area_m=(1e6, 1e6)), 2)
    sim.load(Encounters(
        np.array([[300.0, 12.0, 500.0, 0.0], [300.0, 12.0, 500.0, 0.0]]),
        np.array([[[350.0, -13.0, 500.0, 0.0]], [[800.0, -13.0, 500.0, 0.0]]]),
        np.ones((2, 1), dtype=bool),
    ))  # fmt: skip
    first = sim.step(np.array([STRAIGHT, STRAIGHT]))
    assert first.collision.tolist() == [True, False]
    frozen = sim.ownship[0].copy()
    second = sim.step(np.array([RIGHT_10, STRAIGHT]))
    np.testing.assert_array_equal(sim.ownship[0], frozen)
    assert second.reward[0] == 0.0 and not second.terminated[0] and sim.steps.tolist() == [1, 2]


def test_course_and_manoeuvre_costs():
    reward = RewardConfig(course_cost_per_rad=2.0, manoeuvre_cost=0.5)
    sim = EncounterSimulator(make_scenario("head-on", area_m=(1e6, 1e6)), 1, reward=reward)
    sim.load(encounter([5e5, 10.0, 5e5, 0.0], [[6e5, 0.0, 5e5, 0.0]]))
    result = sim.step(np.array([RIGHT_10]))
    assert result.reward[0] == pytest.approx(-2.0 * np.deg2rad(10.0) - 0.5)
    result = sim.step(np.array([STRAIGHT]))
    assert result.reward[0] == pytest.approx(-2.0 * np.deg2rad(10.0))
    assert sim.manoeuvres[0] == 1


def test_margin_cost_falls_linearly_from_the_volume_edge_to_the_margin():
    """Cost per step of the nearest intruder's separation in protected-volume units (radius 50 m):
    full at the edge, half at 1.3 radii (65 m) with a 1.6 margin, nothing from 1.6 radii (80 m) on."""
    reward = RewardConfig(margin_cost=0.5, margin=1.6)
    costs = []
    for abeam_m in (50.0, 65.0, 80.0, 120.0):  # an intruder flying alongside, never closing or opening
        sim = EncounterSimulator(make_scenario("head-on", area_m=(1e6, 1e6)), 1, reward=reward)
        sim.load(encounter([5e5, 10.0, 5e5, 0.0], [[5e5, 10.0, 5e5 + abeam_m + 1e-6, 0.0]]))
        costs.append(-sim.step(np.array([STRAIGHT])).reward[0])
    assert costs == pytest.approx([0.5, 0.25, 0.0, 0.0], abs=1e-6)


def test_path_metrics():
    sim = simulator([0.0, 10.0, 0.0, 0.0], [[50_000.0, 0.0, 50_000.0, 0.0]])
    sim.step(np.array([RIGHT_10]))
    for _ in range(9):
        sim.step(np.array([STRAIGHT]))
    assert sim.distance_flown_m[0] == pytest.approx(100.0)
    assert sim.along_course_m[0] == pytest.approx(100.0 * np.cos(np.deg2rad(10.0)))
