"""The shipped general policy (policies/general): the relative-state observation, and it avoids.

Figures on encounters of seed 1 (README: seed 0, 10,000 encounters): the bounds are the measured
figures with a margin, and the geometric controller on the very same encounters is the baseline.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from daa_service.core.observation import RelativeStateSpec
from daa_service.policy import load_policy
from sim.controllers import GeometricController, PolicyController
from sim.evaluate import evaluate
from sim.scenarios import make_scenario

GENERAL = Path(__file__).resolve().parent.parent / "policies" / "general"


@pytest.fixture(scope="module")
def policy():
    return load_policy(GENERAL)


def test_general_policy_uses_the_relative_state_of_three_intruders_with_bands(policy):
    assert isinstance(policy.observation, RelativeStateSpec)
    assert policy.observation.max_intruders == 3
    assert policy.observation.ownship_speed and policy.observation.bands is not None
    config = policy.metadata.training["config"]
    assert config["scenario"]["name"] == "random"
    assert config["imitation"]["clearance_m"] == 80.0


def test_general_policy_beats_geometric_on_random_encounters_and_returns_to_course(policy):
    scenario = make_scenario("random")
    flown = evaluate(PolicyController(policy), scenario, num_encounters=1000, seed=1)
    geometric = evaluate(GeometricController(), scenario, num_encounters=1000, seed=1)
    assert geometric.collisions >= 80  # measured 94
    assert flown.collisions <= 6  # measured 2
    assert flown.back_on_course_rate >= 0.97  # measured 0.987
    assert flown.mean_path_stretch <= geometric.mean_path_stretch  # measured 0.045 (geometric 0.069)


@pytest.mark.parametrize("scenario", ["head-on", "head-on-crossing"])
def test_general_policy_solves_the_paper_scenarios(policy, scenario):
    report = evaluate(PolicyController(policy), make_scenario(scenario), num_encounters=500, seed=1)
    assert report.collisions == 0
    assert report.min_separation_m.p1 > 1.5 * make_scenario(scenario).collision_distance_m  # measured 79.8
