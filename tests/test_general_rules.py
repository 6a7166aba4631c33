"""The episode rule the general policy trains with: safe only once clear and back on course."""

import numpy as np
import pytest

from sim.scenarios import Encounters, make_scenario
from sim.simulator import EncounterSimulator, RewardConfig

LEFT_10, STRAIGHT, RIGHT_10 = 0, 2, 4


def passed_encounter() -> Encounters:
    """Eastbound ownship at 10 m/s, a stationary intruder 1 km behind it: clear from the first step."""
    ownship = np.array([[5e5, 10.0, 5e5, 0.0]])
    intruders = np.array([[[5e5 - 1000.0, 0.0, 5e5, 0.0]]])
    return Encounters(ownship, intruders, np.ones((1, 1), dtype=bool))


def simulator(reward: RewardConfig) -> EncounterSimulator:
    sim = EncounterSimulator(make_scenario("head-on", area_m=(1e6, 1e6)), 1, reward=reward)
    sim.load(passed_encounter())
    return sim


def test_default_rule_is_safe_as_soon_as_clear_even_off_course():
    sim = simulator(RewardConfig())
    result = sim.step(np.array([RIGHT_10]))
    assert result.success[0] and result.terminated[0] and result.reward[0] == 1.0


def test_safe_on_course_waits_for_the_heading_and_charges_the_costs():
    reward = RewardConfig(course_cost_per_rad=2.0, manoeuvre_cost=0.5, safe_on_course_deg=0.0)
    sim = simulator(reward)
    first = sim.step(np.array([RIGHT_10]))
    assert not first.terminated[0]
    assert first.reward[0] == pytest.approx(-2.0 * np.deg2rad(10.0) - 0.5)
    held = sim.step(np.array([STRAIGHT]))
    assert not held.terminated[0] and held.reward[0] == pytest.approx(-2.0 * np.deg2rad(10.0))
    back = sim.step(np.array([LEFT_10]))
    assert back.success[0] and back.reward[0] == 1.0 and sim.steps[0] == 3


def test_safe_on_course_tolerance_in_degrees():
    sim = simulator(RewardConfig(safe_on_course_deg=5.0))
    assert not sim.step(np.array([RIGHT_10])).success[0]
    assert sim.step(np.array([1])).success[0]  # 5 deg left: within 5 deg of the course
