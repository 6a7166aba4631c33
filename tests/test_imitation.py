"""DAgger (sim.train.imitation): the replanning teacher, labelling, and a short run that learns to avoid."""

from pathlib import Path

import numpy as np
import pytest
import torch

from daa_service.core.actions import ActionSet
from daa_service.core.observation import HeadingBands, RelativeStateSpec, TrafficPicture
from daa_service.core.protection import resolve_protection
from daa_service.policy import load_policy, save_policy
from daa_service.policy.network import NetworkSpec, QNetwork
from sim.controllers import (
    PolicyController,
    ReplanningOracle,
    Situation,
    StraightController,
    best_hold_separation,
)
from sim.evaluate import evaluate, rollout, sample_encounters
from sim.scenarios import for_protection, make_scenario
from sim.simulator import EncounterSimulator, RewardConfig
from sim.train import build_config
from sim.train.config import ConfigError, ImitationConfig, read_toml
from sim.train.imitation import _Job, fit, fly_and_label, thin_starts, train_by_imitation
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


def test_regrets_are_the_teachers_plan_values_below_the_best_capped_at_the_clearance():
    # Head-on: flying straight collides, so at the first step straight costs separation that a
    # turn keeps; the best action of every state costs nothing; the labels do not change.
    encounters = sample_encounters(HEAD_ON, 4, seed=2)
    imitation = ImitationConfig(teacher="oracle-teacher", clearance_m=80.0, regret_weight=3.0)
    flights = fly_and_label(
        _Job(HEAD_ON, ActionSet(), RewardConfig(), SPEC, imitation, encounters, None, None)
    )
    clearance = 80.0 / 50.0
    assert flights.regrets.shape == (len(flights.labels), ActionSet().size)
    assert (flights.regrets >= 0.0).all() and (flights.regrets <= clearance).all()
    assert (flights.regrets.min(axis=1) == 0.0).all()
    assert (flights.regrets[: len(encounters), ActionSet().no_turn_index] > 0.0).all()
    plain = ImitationConfig(teacher="oracle-teacher", clearance_m=80.0)
    unweighted = fly_and_label(
        _Job(HEAD_ON, ActionSet(), RewardConfig(), SPEC, plain, encounters, None, None)
    )
    assert unweighted.regrets.shape == (len(flights.labels), 0)
    assert np.array_equal(unweighted.labels, flights.labels)
    with pytest.raises(ValueError, match="regret_weight needs teacher oracle-teacher"):
        ImitationConfig(regret_weight=1.0)


def test_thin_margin_weight_falls_on_the_states_where_no_plan_keeps_the_clearance():
    # Head-on at 50 m, until each encounter is resolved: a plan keeps 80 m, so conflicts weigh
    # conflict_weight; none keeps 400 m, so then every state weighs thin_margin_weight.
    encounters = sample_encounters(HEAD_ON, 4, seed=2)

    def weights(clearance_m):
        imitation = ImitationConfig(
            teacher="oracle-teacher", clearance_m=clearance_m, conflict_weight=5.0,
            thin_margin_weight=7.0, recovery_s=0.0,
        )  # fmt: skip
        return fly_and_label(
            _Job(HEAD_ON, ActionSet(), RewardConfig(), SPEC, imitation, encounters, None, None)
        ).weights

    assert set(np.unique(weights(80.0)).tolist()) == {1.0, 5.0}
    assert set(np.unique(weights(400.0)).tolist()) == {7.0}
    with pytest.raises(ValueError, match="thin_margin_weight needs teacher oracle-teacher"):
        ImitationConfig(thin_margin_weight=2.0)


def test_thin_starts_are_the_first_draws_whose_first_state_has_no_plan_keeping_the_clearance():
    volume = resolve_protection("nmac")
    scenario = for_protection(make_scenario("random-3d"), volume)
    actions = ActionSet(vertical={"speeds_mps": [-2.5, 0.0, 2.5]})

    def first_separations(encounters):
        sim = EncounterSimulator(scenario, len(encounters), actions, protection=volume)
        sim.load(encounters)
        return best_hold_separation(Situation.of(sim))

    thin = thin_starts(scenario, actions, volume, 1.8, 4, np.random.default_rng(3))
    drawn = scenario.sample(np.random.default_rng(3), 32)  # the first draw of 8 * 4 candidates
    expected = np.nonzero(first_separations(drawn) < 1.8)[0][:4]
    assert len(expected) == 4  # a sixth of the draws start thin
    np.testing.assert_array_equal(thin.ownship, drawn.ownship[expected])
    assert (first_separations(thin) < 1.8).all()
    with pytest.raises(ValueError, match="0 of 4 encounters found in 64 draws"):
        thin_starts(scenario, actions, volume, 0.0, 4, np.random.default_rng(3), attempts=2)


def test_regret_term_moves_the_choice_to_the_action_that_costs_nothing():
    # Labels split evenly between actions 1 and 2; only action 2 keeps the separation. The
    # cross-entropy alone cannot tell them apart, the regret term picks action 2.
    rng = np.random.default_rng(0)
    x = rng.normal(size=(512, 4)).astype(np.float32)
    y = np.tile([1, 2], 256).astype(np.int64)
    regrets = np.ones((512, 3), dtype=np.float32)
    regrets[:, 2] = 0.0
    weights = np.ones(512, dtype=np.float32)

    def chosen(regret_weight):
        torch.manual_seed(0)
        network = QNetwork(NetworkSpec(input_size=4, output_size=3, hidden_layers=(16,)))
        fit(network, x, y, weights, regrets, regret_weight, 30, 64, 0.01, torch.Generator().manual_seed(0))
        with torch.no_grad():
            return np.bincount(network(torch.from_numpy(x)).argmax(dim=1).numpy(), minlength=3)

    assert chosen(5.0)[2] == 512
    assert chosen(0.0)[2] < 400


def test_dagger_from_init_policy_starts_every_refit_from_its_weights(tmp_path):
    quick = dict(
        scenario="head-on", observation=SPEC.model_dump(), episodes=2, simulations_per_episode=4,
        hidden_layers=[16], eval_encounters=0,
    )  # fmt: skip
    first = build_config(imitation={"epochs": 1, "recovery_s": 0.0}, **quick)
    started = train_by_imitation(first)
    save_policy(tmp_path, started.network, as_policy(started.network, started.observation, first).metadata)
    warm = build_config(
        imitation={"epochs": 1, "recovery_s": 0.0, "teacher_episodes": 0}, init_policy=str(tmp_path),
        learning_rate=1e-12, seed=5, **quick,
    )  # fmt: skip
    result = train_by_imitation(warm)
    assert [m.teacher_share for m in result.metrics] == [0.0, 0.0]  # its network flew
    start = load_policy(tmp_path).weights
    for name, tensor in result.network.state_dict().items():
        np.testing.assert_allclose(tensor.numpy(), start[name], atol=1e-6, err_msg=name)
    with pytest.raises(ConfigError, match="init_policy"):
        train_by_imitation(build_config(warm.model_dump(mode="json"), hidden_layers=[8]))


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
