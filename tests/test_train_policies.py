"""The shipped paper policies load, match their scenario, and avoid every intruder."""

from __future__ import annotations

import pytest

from daa_service.policy import load_policy
from sim.controllers import PolicyController
from sim.evaluate import evaluate
from sim.scenarios import make_scenario
from tests.support.policies import shipped_policy


@pytest.mark.parametrize("scenario", ["head-on", "head-on-crossing"])
def test_shipped_paper_policy_avoids_every_encounter_of_its_scenario(scenario):
    policy = load_policy(shipped_policy(scenario))
    assert policy.metadata.scenario["name"] == scenario
    assert policy.metadata.training["config"]["scenario"]["name"] == scenario
    assert policy.observation.kind == "relative_position"
    # Encounters neither training, checkpoint selection (seed 1) nor the README (seed 0) used.
    report = evaluate(PolicyController(policy), make_scenario(scenario), num_encounters=500, seed=7)
    assert report.encounters == 500
    assert report.collisions == 0
    assert report.success_rate == 1.0
    assert report.min_separation_m.p1 > make_scenario(scenario).collision_distance_m
