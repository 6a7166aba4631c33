"""The shipped general policy (policies/general): the relative-state observation, and it avoids.

The bounds are the targets the policy was made for (docs/results.md), judged against the
controllers flown through the very same encounters (seed 1, which neither training nor the
documented figures used): collisions at most half the geometric controller's, a path stretch no
worse than its, back on course within 30 s in at least 95 % of the encounters, and no collision
in the paper's scenarios.
"""

from __future__ import annotations

import pytest

from daa_service.core.observation import RelativeStateSpec
from daa_service.policy import load_policy
from sim.controllers import GeometricController, PolicyController, StraightController
from sim.evaluate import evaluate
from sim.scenarios import make_scenario
from tests.support.policies import shipped_policy


@pytest.fixture(scope="module")
def policy():
    return load_policy(shipped_policy("general"))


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
    straight = evaluate(StraightController(), scenario, num_encounters=1000, seed=1)
    # The scenario puts every intruder on a collision course: this guards that the encounters are
    # real conflicts, so that the bounds below mean something.
    assert straight.collision_rate >= 0.99
    assert flown.collisions <= geometric.collisions / 2
    assert flown.mean_path_stretch <= geometric.mean_path_stretch
    assert flown.back_on_course_rate >= 0.95


@pytest.mark.parametrize("scenario", ["head-on", "head-on-crossing"])
def test_general_policy_solves_the_paper_scenarios(policy, scenario):
    report = evaluate(PolicyController(policy), make_scenario(scenario), num_encounters=500, seed=1)
    assert report.collisions == 0
    assert report.min_separation_m.p1 > make_scenario(scenario).collision_distance_m


@pytest.fixture(scope="module")
def dqn():
    return load_policy(shipped_policy("general-dqfd"))


def test_the_dqn_general_policy_is_a_dqn_of_the_same_network_from_the_imitation_weights(policy, dqn):
    """DQfD from the imitation policy's weights: Q-values out, the same observation and network (so the
    same decision cost), and the starting weights recorded by their SHA-256."""
    training = dqn.metadata.training
    assert training["algorithm"] == "dqn" and dqn.metadata.outputs == "q_values"
    assert training["config"]["demonstrations"]["pretrain_updates"] > 0
    assert dqn.observation == policy.observation and dqn.metadata.network == policy.metadata.network
    assert training["data"]["init_policy"]["weights_sha256"] == policy.metadata.weights_sha256


@pytest.mark.parametrize("scenario", ["head-on", "head-on-crossing"])
def test_the_dqn_general_policy_solves_the_paper_scenarios(dqn, scenario):
    report = evaluate(PolicyController(dqn), make_scenario(scenario), num_encounters=500, seed=1)
    assert report.collisions == 0
    assert report.min_separation_m.p1 > make_scenario(scenario).collision_distance_m
