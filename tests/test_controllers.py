"""Controllers on the batched simulator: the baselines behave as claimed, the oracle is checked on
encounters whose answer is known and against brute force, the policy controller refuses mismatches."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
import torch

from daa_service.core.actions import ActionSet
from daa_service.core.observation import RelativePositionSpec, RelativeStateSpec
from daa_service.policy import PolicyMetadata, load_policy, save_policy
from daa_service.policy.network import NetworkSpec, QNetwork
from sim.controllers import (
    ControllerError,
    GeometricController,
    OracleController,
    PolicyController,
    StraightController,
    make_controller,
)
from sim.evaluate import evaluate, rollout, sample_encounters
from sim.scenarios import Encounters, make_scenario
from sim.simulator import EncounterSimulator

torch.set_num_threads(1)
HEAD_ON = make_scenario("head-on")


def _encounters(ownship: list[list[float]], intruders: list[list[list[float]]]) -> Encounters:
    """Encounters from states [x, vx, y, vy]; every intruder present."""
    intruders_array = np.array(intruders, dtype=np.float64)
    return Encounters(
        np.array(ownship, dtype=np.float64), intruders_array, np.ones(intruders_array.shape[:2], dtype=bool)
    )


def test_straight_collides_in_every_head_on():
    outcomes = rollout(StraightController(), HEAD_ON, sample_encounters(HEAD_ON, 300, seed=1))
    assert outcomes.collision.all()
    assert (outcomes.manoeuvres == 0).all()


def test_geometric_avoids_head_on_and_crossing_and_returns_to_course():
    for name in ("head-on", "head-on-crossing"):
        scenario = make_scenario(name)
        outcomes = rollout(GeometricController(), scenario, sample_encounters(scenario, 500, seed=2))
        assert outcomes.collision.mean() <= 0.01, name
        assert (outcomes.min_separation_m[~outcomes.collision] >= 50.0).all()
        assert np.nanmax(outcomes.time_to_course_s) <= 30.0


def test_geometric_flies_straight_without_a_threat():
    scenario = make_scenario("head-on", intruder_start_m=(800.0, 900.0))  # passes 400 m abeam
    encounters = sample_encounters(scenario, 50, seed=3)
    assert (rollout(GeometricController(), scenario, encounters).manoeuvres == 0).all()


def test_geometric_breaks_the_exact_head_on_tie_to_the_right():
    sim = EncounterSimulator(HEAD_ON, 1)
    sim.load(_encounters([[300.0, 12.0, 500.0, 0.0]], [[[800.0, -12.0, 500.0, 0.0]]]))
    action = GeometricController().act(sim)
    assert sim.actions.heading_changes_deg[action[0]] > 0


def test_oracle_avoids_every_paper_encounter_and_its_prediction_holds():
    for name in ("head-on", "head-on-crossing"):
        scenario = make_scenario(name)
        oracle = OracleController()
        outcomes = rollout(oracle, scenario, sample_encounters(scenario, 500, seed=4))
        assert not outcomes.collision.any(), name
        assert (outcomes.time_to_course_s <= 30.0).all(), name  # it turns back to its course
        np.testing.assert_allclose(
            outcomes.min_separation_m, 50.0 * oracle.predicted_min_separation, atol=1e-6
        )


def test_oracle_fails_what_cannot_be_avoided():
    encounters = _encounters(
        [[500.0, 10.0, 500.0, 0.0], [500.0, 15.0, 500.0, 0.0], [300.0, 15.0, 500.0, 0.0]],
        [
            [[520.0, 0.0, 500.0, 0.0]],  # starts 20 m away, intruder still: inside the disc
            [[560.0, -30.0, 500.0, 0.0]],  # 60 m ahead closing at 45 m/s
            [[800.0, -14.0, 500.0, 0.0]],  # head-on with 17 s to go: ample time
        ],
    )
    oracle = OracleController()
    outcomes = rollout(oracle, HEAD_ON, encounters)
    assert outcomes.collision.tolist() == [True, True, False]
    assert (oracle.predicted_min_separation[:2] < 1.0).all()


def _short_encounters(n: int, rng: np.random.Generator) -> Encounters:
    """Ownship north at 15 m/s from (500, 500); one intruder due to collide within 3-9 s."""
    t = rng.uniform(3.0, 9.0, n)
    bearing = rng.uniform(0.0, 2 * math.pi, n)
    speed = rng.uniform(10.0, 30.0, n)
    meet = np.stack([np.full(n, 500.0), 500.0 + 15.0 * t], axis=1)
    velocity = -speed[:, None] * np.stack([np.sin(bearing), np.cos(bearing)], axis=1)
    start = meet - velocity * t[:, None]
    ownship = np.stack([np.full(n, 500.0), np.zeros(n), np.full(n, 500.0), np.full(n, 15.0)], axis=1)
    intruder = np.stack([start[:, 0], velocity[:, 0], start[:, 1], velocity[:, 1]], axis=1)
    return Encounters(ownship, intruder[:, None, :], np.ones((n, 1), dtype=bool))


def test_oracle_matches_brute_force_on_short_encounters():
    """Every sequence of 5 actions then straight, flown in the real simulator, for 40 encounters."""
    scenario = make_scenario("head-on", area_m=(5000.0, 5000.0))
    encounters = _short_encounters(40, np.random.default_rng(5))
    actions = ActionSet()
    sequences = np.array(list(itertools.product(range(actions.size), repeat=5)))
    brute = np.zeros(len(encounters), dtype=bool)
    for i in range(len(encounters)):
        sim = EncounterSimulator(scenario, len(sequences))
        sim.load(encounters.take(np.full(len(sequences), i)))
        collided = np.zeros(len(sequences), dtype=bool)
        for step in range(scenario.max_steps):
            action = sequences[:, step] if step < 5 else np.full(len(sequences), actions.no_turn_index)
            collided |= sim.step(action).collision
            if sim.done.all():
                break
        brute[i] = not collided.all()
    assert 0 < brute.sum() < len(brute)  # both kinds are present
    oracle = rollout(OracleController(), scenario, encounters, recovery_s=0.0)
    assert (~oracle.collision[brute]).all()  # whatever brute force avoids, the oracle avoids


def test_make_controller_names_and_errors(tmp_path):
    assert isinstance(make_controller("straight"), StraightController)
    with pytest.raises(ControllerError, match="unknown controller"):
        make_controller("autopilot")
    with pytest.raises(ControllerError, match="needs a policy"):
        make_controller("policy")


def _random_policy(directory, dt_s=1.0, actions=None, intruders=1):
    torch.manual_seed(0)
    actions = actions or ActionSet()
    spec = RelativePositionSpec(max_intruders=intruders)
    network_spec = NetworkSpec(input_size=spec.size, output_size=actions.size)
    metadata = PolicyMetadata(observation=spec, actions=actions, dt_s=dt_s, network=network_spec)
    return save_policy(directory, QNetwork(network_spec), metadata)


def test_policy_controller_acts_greedily_on_its_observation(tmp_path):
    policy = load_policy(_random_policy(tmp_path / "p"))
    controller = make_controller("policy", tmp_path / "p")
    sim = EncounterSimulator(HEAD_ON, 64)
    sim.load(sample_encounters(HEAD_ON, 64, seed=6))
    controller.reset(sim)
    for _ in range(5):
        expected = policy.act(policy.observation.build(sim.picture()))
        action = controller.act(sim)
        np.testing.assert_array_equal(action[~sim.done], expected[~sim.done])
        sim.step(action)


def test_policy_controller_brings_its_action_set_and_flies_the_general_observation(tmp_path):
    actions = ActionSet(heading_changes_deg=(-15.0, -5.0, 0.0, 5.0, 15.0, 30.0))
    spec = RelativeStateSpec(max_intruders=3)
    network_spec = NetworkSpec(input_size=spec.size, output_size=actions.size)
    metadata = PolicyMetadata(observation=spec, actions=actions, dt_s=1.0, network=network_spec)
    controller = make_controller(
        "policy", load_policy(save_policy(tmp_path / "g", QNetwork(network_spec), metadata))
    )
    report = evaluate(controller, make_scenario("random"), 100, seed=8, recovery_s=0.0)
    assert report.encounters == 100 and report.mean_manoeuvres > 0


def test_policy_controller_refuses_a_mismatched_time_step_or_action_set(tmp_path):
    sim = EncounterSimulator(HEAD_ON, 4)
    sim.load(sample_encounters(HEAD_ON, 4, seed=7))
    slow = PolicyController(load_policy(_random_policy(tmp_path / "slow", dt_s=0.5)))
    with pytest.raises(ControllerError, match=r"every 0\.5 s .* every 1 s"):
        slow.reset(sim)
    coarse = PolicyController(
        load_policy(
            _random_policy(tmp_path / "coarse", actions=ActionSet(heading_changes_deg=(-15.0, 0.0, 15.0)))
        )
    )
    with pytest.raises(ControllerError, match="heading changes"):
        coarse.reset(sim)
