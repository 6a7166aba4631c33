"""The general policy's training devices: shaping, n-step returns, demonstrations, init_policy."""

from pathlib import Path

import numpy as np
import pytest
import torch

from daa_service.core.observation import RelativePositionSpec, RelativeStateSpec, TrafficPicture
from daa_service.policy import load_policy, save_policy
from daa_service.policy.network import NetworkSpec, QNetwork
from sim.controllers import TeacherOracle
from sim.scenarios import make_scenario
from sim.simulator import EncounterSimulator
from sim.train import build_config, train
from sim.train.config import ConfigError, read_toml
from sim.train.demonstrations import DemonstrationConfig, Demonstrator, large_margin_loss
from sim.train.dqn import Batch, DQNLearner
from sim.train.nstep import NStepReturns
from sim.train.report import as_policy, start_run
from sim.train.shaping import ShapingConfig, shaping_term, threat_potential
from tests.support.policies import SHIPPED, shipped_policy

SPEC = RelativeStateSpec(max_intruders=2)
SHAPING = ShapingConfig(weight=10.0, distance_m=100.0, horizon_s=60.0)


def observe(intruder_position, intruder_velocity, own_velocity=(0.0, 20.0)):
    picture = TrafficPicture.single((0.0, 0.0), own_velocity, intruder_position, intruder_velocity)
    return SPEC.build(picture)


def test_potential_counts_each_intruder_by_its_predicted_miss():
    head_on = observe([[0.0, 1000.0]], [[0.0, -20.0]])  # dead ahead, closing: miss 0
    offset = observe([[50.0, 1000.0]], [[0.0, -20.0]])  # passes 50 m abeam
    clear = observe([[300.0, 1000.0]], [[0.0, -20.0]])
    both = observe([[0.0, 1000.0], [50.0, 1000.0]], [[0.0, -20.0], [0.0, -20.0]])
    values = [threat_potential(SHAPING, SPEC, o)[0] for o in (head_on, offset, clear, both)]
    assert values == pytest.approx([-10.0, -5.0, 0.0, -15.0], abs=1e-4)


def test_shaping_pays_for_widening_the_miss_and_ends_at_zero():
    before, after = observe([[0.0, 1000.0]], [[0.0, -20.0]]), observe([[50.0, 1000.0]], [[0.0, -20.0]])
    assert shaping_term(SHAPING, SPEC, before, after, np.array([0.0]), 1.0)[0] == pytest.approx(5.0, abs=1e-4)
    assert shaping_term(SHAPING, SPEC, before, after, np.array([1.0]), 1.0)[0] == pytest.approx(
        10.0, abs=1e-4
    )


def test_shaping_refuses_the_paper_observation():
    with pytest.raises(ValueError, match="relative_state"):
        threat_potential(SHAPING, RelativePositionSpec(), np.zeros((1, 2), dtype=np.float32))


def step(returns, live, rewards, ended=(), terminal=()):
    n = len(live)
    obs = np.arange(n, dtype=np.float32)[:, None] * np.ones((1, 2), dtype=np.float32)
    end = np.isin(np.arange(n), ended)
    term = np.isin(np.arange(n), terminal)
    return returns.push(
        np.array(live), obs, np.zeros(n, np.int64), np.array(rewards, float), obs + 100, end, term
    )


def test_n_step_returns_discount_and_flush_at_the_end():
    returns = NStepReturns(n=3, gamma=0.5, num_slots=2, observation_size=2)
    assert len(step(returns, [True, True], [1.0, 10.0])[2]) == 0
    assert len(step(returns, [True, True], [2.0, 20.0])[2]) == 0
    _, _, ret, _, term, _ = step(returns, [True, True], [4.0, 40.0])
    assert ret.tolist() == [1.0 + 1.0 + 1.0, 10.0 + 10.0 + 10.0] and term.tolist() == [0.0, 0.0]
    # slot 0 terminates: all three pending transitions leave, with the rewards up to the end.
    _, _, ret, _, term, _ = step(returns, [True, True], [8.0, 80.0], ended=[0], terminal=[0])
    assert sorted(ret.tolist()) == [2.0 + 2.0 + 2.0, 4.0 + 4.0, 8.0, 20.0 + 20.0 + 20.0]
    assert sorted(term.tolist()) == [0.0, 1.0, 1.0, 1.0]
    assert returns.length.tolist() == [0, 2]
    # a done slot pushes nothing; a truncated one flushes without the terminal flag
    _, _, ret, _, term, _ = step(returns, [False, True], [0.0, 160.0], ended=[1])
    assert sorted(ret.tolist()) == [40.0 + 40.0 + 40.0, 80.0 + 80.0, 160.0] and term.tolist() == [0.0] * 3
    assert returns.length.tolist() == [0, 0]


def test_one_step_returns_are_the_transitions():
    returns = NStepReturns(n=1, gamma=0.9, num_slots=2, observation_size=2)
    obs, _, ret, nxt, term, slot = step(returns, [True, True], [3.0, -1.0], ended=[1], terminal=[1])
    assert ret.tolist() == [3.0, -1.0] and term.tolist() == [0.0, 1.0] and (nxt == obs + 100).all()
    assert slot.tolist() == [0, 1]


def test_large_margin_loss_is_zero_only_when_the_expert_action_leads_by_the_margin():
    q = torch.tensor([[0.0, 10.0, 4.0], [3.0, 0.0, 0.0]])
    expert = torch.tensor([1, 0])
    assert float(large_margin_loss(q, expert, margin=5.0)) == pytest.approx((0.0 + 2.0) / 2)
    assert float(large_margin_loss(q, expert, margin=1.0)) == 0.0


def test_demonstrations_pull_the_greedy_action_towards_the_demonstrated_one():
    torch.manual_seed(0)
    network = QNetwork(NetworkSpec(input_size=3, output_size=4, hidden_layers=(16,)))
    learner = DQNLearner(network, learning_rate=1e-2, gamma=0.9)
    rng = np.random.default_rng(0)
    obs = torch.from_numpy(rng.normal(size=(32, 3)).astype(np.float32))
    expert = torch.full((32,), 2)
    zeros = torch.zeros(32)
    shown = Batch(obs, expert, zeros, obs, torch.ones(32))
    own = Batch(obs, torch.zeros(32, dtype=torch.int64), zeros, obs, torch.ones(32))
    for _ in range(100):
        learner.update(own, shown, margin=1.0, margin_weight=1.0)
    assert (learner.q_values(obs.numpy()).argmax(axis=1) == 2).all()


@pytest.mark.parametrize("controller", ["oracle", "oracle-replanning"])
def test_demonstrator_flies_only_its_share_of_the_slots(controller):
    scenario = make_scenario("random")
    sim = EncounterSimulator(scenario, 8)
    sim.load(scenario.sample(np.random.default_rng(0), 8))
    demonstrator = Demonstrator(DemonstrationConfig(controller=controller, fraction=0.25), 8)
    demonstrator.begin(sim)
    action = demonstrator.override(np.full(8, 7))
    assert demonstrator.slots.tolist() == [True, True] + [False] * 6
    assert (action[2:] == 7).all() and (action[:2] < 5).all()


def test_demonstrations_keep_their_clearance():
    """The oracle demonstrates plans that keep clearance_m (80 m), not just the 50 m volume."""
    scenario = make_scenario("random")
    sim = EncounterSimulator(scenario, 64)
    sim.load(scenario.sample(np.random.default_rng(3), 64))
    demonstrator = Demonstrator(DemonstrationConfig(clearance_m=80.0), 64, everyone=True)
    demonstrator.begin(sim)
    while not sim.done.all():
        sim.step(demonstrator.override(np.zeros(64, dtype=np.int64)))
    assert np.median(sim.min_separation_m) > 75.0 and sim.min_separation_m.min() > 50.0


def test_the_3d_teacher_demonstrates_climbs_and_turns_that_keep_its_clearance_in_volumes():
    """oracle-teacher on the nmac setup: 274.32 m is 1.8 volumes (the half-height scaled alike); it
    flies both heading and vertical actions, stays inside the floor and ceiling, and keeps the
    clearance in most encounters (some leave no plan that does)."""
    config = build_config(read_toml(NMAC_DQFD_CONFIG))
    sim = EncounterSimulator(config.scenario, 48, config.actions, config.reward, config.volume)
    sim.load(config.scenario.sample(np.random.default_rng(5), 48))
    teacher = DemonstrationConfig(controller="oracle-teacher", clearance_m=274.32)
    demonstrator = Demonstrator(teacher, 48, everyone=True)
    demonstrator.begin(sim)
    assert isinstance(demonstrator.controller, TeacherOracle)
    assert demonstrator.controller.clearance == pytest.approx(1.8)
    flown, lowest, highest = [], np.inf, -np.inf
    while not sim.done.all():
        live = ~sim.done
        action = demonstrator.override(np.full(48, -1, dtype=np.int64))
        flown.extend(action[live].tolist())
        sim.step(action)
        heights = sim.own_vertical[live, 0]
        lowest, highest = min(lowest, heights.min()), max(highest, heights.max())
    climbs = np.asarray(config.actions.climbs_mps)[flown]
    turns = np.asarray(config.actions.turns_deg)[flown]
    assert (climbs != 0).any() and (turns != 0).any()
    assert config.actions.vertical.floor_m <= lowest and highest <= config.actions.vertical.ceiling_m
    assert np.median(sim.min_normalised) > 1.7 and (sim.min_normalised > 1.0).mean() >= 0.9


def test_pretraining_learns_from_the_demonstrations_alone_before_the_first_episode():
    base = read_toml(DQN_CONFIG)
    shown = {"demonstrations.pretrain_encounters": 16, "demonstrations.pretrain_updates": 40}
    quick = dict(episodes=1, simulations_per_episode=4, learning_starts=10**6, eval_encounters=0)
    before = train(build_config(base, **quick))
    config = build_config(base, **quick, **{"demonstrations.fraction": 0.0, **shown})
    result = train(config)
    assert (before.gradient_updates, result.gradient_updates) == (0, 40)
    changed = [
        not torch.equal(tensor, before.network.state_dict()[name])
        for name, tensor in result.network.state_dict().items()
    ]
    assert all(changed)
    assert config.encounters == 4 + 16
    again = train(config)  # the demonstrations and the pre-training repeat exactly
    for name, tensor in again.network.state_dict().items():
        assert torch.equal(tensor, result.network.state_dict()[name]), name


def test_flush_denormal_makes_subnormal_floats_zero_for_the_run_only_when_asked():
    base = read_toml(DQN_CONFIG)
    try:
        start_run(build_config(base, flush_denormal=True))
        assert float(torch.tensor([1e-30]) * 1e-10) == 0.0  # 1e-40 is below float32's smallest normal
        start_run(build_config(base))
        assert float(torch.tensor([1e-30]) * 1e-10) > 0.0
    finally:
        torch.set_flush_denormal(False)


DQN_CONFIG = Path(__file__).resolve().parent.parent / "configs" / "general-dqn.toml"
NMAC_DQFD_CONFIG = DQN_CONFIG.with_name("general-nmac-dqfd.toml")


@pytest.mark.parametrize("name", SHIPPED)
def test_a_policy_records_its_algorithm_and_names_its_outputs_by_it(name):
    """A DQN's outputs are Q-values and DAgger's are logits; the shipped files say which, and how they
    were trained, as the trainer writes them."""
    metadata = load_policy(shipped_policy(name)).metadata
    config = build_config(metadata.training["config"])
    assert metadata.training["algorithm"] == config.algorithm
    assert metadata.outputs == {"dqn": "q_values", "dagger": "logits"}[config.algorithm]
    assert metadata.training["seeds"]["training"] == config.seed
    assert metadata.training["data"]["encounters"] == config.encounters
    network = QNetwork(metadata.network)
    assert as_policy(network, metadata.observation, config).metadata.outputs == metadata.outputs


QUICK = dict(episodes=1, simulations_per_episode=4, learning_starts=10**6, eval_encounters=0)


def saved_start(directory: Path) -> dict:
    """The DQN config's table, a quick run of it (no updates: learning_starts) saved into ``directory``."""
    base = read_toml(DQN_CONFIG)
    first = build_config(base, **QUICK)
    started = train(first)
    save_policy(directory, started.network, as_policy(started.network, started.observation, first).metadata)
    return base


def test_init_policy_starts_from_the_policy_weights_and_refuses_another_network(tmp_path):
    base, quick = saved_start(tmp_path), QUICK
    result = train(build_config(base, init_policy=str(tmp_path), seed=7, **quick))
    start = load_policy(tmp_path).weights
    for name, tensor in result.network.state_dict().items():
        assert np.array_equal(tensor.numpy(), start[name]), name
    with pytest.raises(ConfigError, match="init_policy"):
        train(build_config(base, init_policy=str(tmp_path), hidden_layers=[32], **quick))
    sha256 = load_policy(tmp_path).metadata.weights_sha256
    train(build_config(base, init_policy=str(tmp_path), init_policy_sha256=sha256, **quick))
    with pytest.raises(ConfigError, match="another start"):
        train(build_config(base, init_policy=str(tmp_path), init_policy_sha256="0" * 64, **quick))


def test_the_start_margin_holds_the_starting_decisions_against_the_td_loss():
    """TD targets that price the start's greedy action low in every state overturn it without the
    start margin (or, with start_margin_where_lost off, in the transitions of encounters that lost
    separation); with it that action stays ahead (the others pushed below it) while TD learns its value."""
    rng = np.random.default_rng(0)
    obs = torch.from_numpy(rng.normal(size=(32, 3)).astype(np.float32))
    held = {}
    for weight, where_lost in ((0.0, True), (1.0, True), (1.0, False)):
        torch.manual_seed(0)
        network = QNetwork(NetworkSpec(input_size=3, output_size=4, hidden_layers=(16,)))
        start = network(obs).argmax(dim=1).detach()
        learner = DQNLearner(
            network,
            learning_rate=1e-2,
            gamma=0.9,
            start_margin_weight=weight,
            start_margin_where_lost=where_lost,
        )
        lost = torch.ones(32, dtype=torch.bool)
        priced_low = Batch(obs, start, torch.full((32,), -5.0), obs, torch.ones(32), lost=lost)
        for _ in range(1000):
            learner.update(priced_low)
        q = learner.q_values(obs.numpy())
        assert np.allclose(q[np.arange(32), start.numpy()], -5.0, atol=0.5)  # TD learns its value
        held[weight, where_lost] = (q.argmax(axis=1) == start.numpy()).mean()
    assert held[1.0, True] == 1.0
    assert held[0.0, True] < 0.25 and held[1.0, False] < 0.25  # all but where the others fell with it


def test_a_run_from_a_policy_measures_the_start_on_the_checkpoint_encounters(tmp_path):
    base, quick = saved_start(tmp_path), QUICK
    with pytest.raises(ConfigError, match="init_policy"):
        build_config(base, start_margin_weight=1.0, **quick)
    checkpoints = dict(checkpoint_every_episodes=1, checkpoint_encounters=20)
    config = build_config(base, init_policy=str(tmp_path), start_margin_weight=1.0, **quick, **checkpoints)
    result = train(config)
    # no update happened (learning_starts), so the episode's checkpoint flies the start's network
    assert result.start_checkpoint_collisions == result.metrics[0].checkpoint_collisions
    assert result.start_checkpoint_collisions is not None
