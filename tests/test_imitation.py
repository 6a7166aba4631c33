"""DAgger (sim.train.imitation): the replanning teacher, labelling, and a short run that learns to avoid."""

from pathlib import Path

import numpy as np
import pytest
import torch

from daa_service.core.actions import ActionSet
from daa_service.core.observation import HeadingBands, RelativeStateSpec, TrafficPicture
from sim.controllers import PolicyController, ReplanningOracle, Situation, StraightController
from sim.evaluate import evaluate, rollout, sample_encounters
from sim.scenarios import make_scenario
from sim.simulator import RewardConfig
from sim.train import build_config
from sim.train.config import ConfigError, ImitationConfig, read_toml
from sim.train.imitation import _Job, fly_and_label, train_by_imitation
from sim.train.report import as_policy

torch.set_num_threads(1)
HEAD_ON = make_scenario("head-on")
SPEC = RelativeStateSpec(max_intruders=1, ownship_speed=True, bands=HeadingBands())
GENERAL_CONFIG = Path(__file__).resolve().parent.parent / "configs" / "general.toml"


def test_replanning_teacher_keeps_its_wider_clearance_when_it_can():
    outcomes = rollout(
        ReplanningOracle(clearance=80.0 / 50.0), HEAD_ON, sample_encounters(HEAD_ON, 40, seed=4)
    )
    assert not outcomes.collision.any()
    assert outcomes.min_separation_m.min() >= 79.0
    assert np.nanmax(outcomes.time_to_course_s) <= 30.0  # and it turns back


def test_replanning_teacher_flies_straight_on_course_without_a_threat():
    picture = TrafficPicture.single(
        (0.0, 0.0), (0.0, 15.0), [(2000.0, 0.0)], [(0.0, 10.0)]
    )  # abeam, parallel
    sim_actions = make_scenario("random")
    teacher = ReplanningOracle()
    from daa_service.core.actions import ActionSet

    actions = ActionSet()
    labels = teacher.actions_for(Situation(picture, actions, sim_actions.dt_s))
    assert labels.tolist() == [actions.no_turn_index]


def test_labels_do_not_depend_on_how_the_encounters_are_split():
    encounters = make_scenario("random").sample(np.random.default_rng(3), 6)

    def job(rows):
        scenario, part = make_scenario("random"), encounters.take(rows)
        return _Job(scenario, ActionSet(), RewardConfig(), SPEC, ImitationConfig(), part, None, None)

    whole = fly_and_label(job(slice(0, 6)))
    halves = [fly_and_label(job(slice(0, 3))), fly_and_label(job(slice(3, 6)))]

    def labelled_states(*flights):
        return sorted(
            (*map(float, x.round(5)), int(y))
            for f in flights
            for x, y in zip(f.observations, f.labels, strict=True)
        )

    assert labelled_states(whole) == labelled_states(*halves)
    assert not whole.outcomes.collision.any() and whole.outcomes.resolved.all()  # the teacher flew them


def test_conflict_weight_falls_on_the_states_where_straight_flight_loses_the_clearance():
    # Head-on: flying straight collides, so the first states are conflicts; once the teacher has
    # turned away and the intruder has passed, straight flight keeps 80 m and the weight is 1.
    encounters = sample_encounters(HEAD_ON, 4, seed=2)
    imitation = ImitationConfig(conflict_weight=5.0)
    job = _Job(HEAD_ON, ActionSet(), RewardConfig(), SPEC, imitation, encounters, None, None)
    flights = fly_and_label(job)
    assert set(np.unique(flights.weights).tolist()) == {1.0, 5.0}
    assert flights.weights.shape == flights.labels.shape
    first_states = flights.weights[: len(encounters)]  # every encounter's first step, all live
    assert (first_states == 5.0).all()
    unweighted = fly_and_label(
        _Job(HEAD_ON, ActionSet(), RewardConfig(), SPEC, ImitationConfig(), encounters, None, None)
    )
    assert (unweighted.weights == 1.0).all()
    assert np.array_equal(unweighted.labels, flights.labels)  # the weight does not change the teacher


def test_short_dagger_run_learns_to_avoid_head_on():
    config = build_config(
        scenario="head-on",
        observation=SPEC.model_dump(),
        imitation={"epochs": 80, "recovery_s": 10.0},
        episodes=3,
        learning_rate=0.003,
        simulations_per_episode=40,
        hidden_layers=[64, 64],
        batch_size=256,
        eval_encounters=0,
    )
    result = train_by_imitation(config)
    assert [m.teacher_share for m in result.metrics] == [1.0, 0.0, 0.0]
    assert result.metrics[0].collision_rate == 0.0  # the teacher's episode
    policy = as_policy(result.network, result.observation, config)
    flown = evaluate(PolicyController(policy), HEAD_ON, num_encounters=200, seed=9)
    straight = evaluate(StraightController(), HEAD_ON, num_encounters=200, seed=9)
    assert straight.collisions == 200
    assert flown.collisions == 0
    assert flown.back_on_course_rate >= 0.9


def test_general_config_is_dagger_and_refuses_dqn_only_options():
    base = read_toml(GENERAL_CONFIG)
    config = build_config(base)
    assert config.imitation is not None and config.observation.bands is not None
    with pytest.raises(ConfigError, match="shaping apply to DQN only"):
        build_config(base, shaping={"weight": 1.0})
