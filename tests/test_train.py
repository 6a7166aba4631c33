"""daa-train: the algorithm's parts in isolation, a short real training run, the command line."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest
import torch

from daa_service.policy import load_policy
from daa_service.policy.network import NetworkSpec, QNetwork
from sim.controllers import PolicyController, StraightController
from sim.evaluate import evaluate
from sim.scenarios import make_scenario
from sim.simulator import RewardConfig
from sim.train import ConfigError, build_config, train
from sim.train.cli import main
from sim.train.dqn import Batch, DQNLearner, ReplayBuffer, epsilon_at, td_target, update_target
from sim.train.report import as_policy, checkpoint_score, convergence_episode


def _fill(buffer: ReplayBuffer, start: int, count: int) -> None:
    values = np.arange(start, start + count, dtype=np.float32)
    buffer.add(values[:, None], values.astype(np.int64), values, values[:, None] + 0.5, np.zeros(count))


def test_replay_buffer_keeps_the_newest_transitions_up_to_capacity():
    buffer = ReplayBuffer(5, 1, np.random.default_rng(0))
    _fill(buffer, 0, 3)
    assert len(buffer) == 3
    _fill(buffer, 3, 4)  # 7 transitions into 5 slots: 0 and 1 are overwritten
    assert len(buffer) == 5
    assert sorted(buffer.reward.tolist()) == [2, 3, 4, 5, 6]
    _fill(buffer, 10, 8)  # a batch larger than the capacity keeps its newest
    assert sorted(buffer.reward.tolist()) == [13, 14, 15, 16, 17]


def test_replay_buffer_samples_stored_transitions_whole_and_uniformly():
    buffer = ReplayBuffer(100, 1, np.random.default_rng(1))
    _fill(buffer, 0, 10)
    batch = buffer.sample(5000)
    assert batch.observation.shape == (5000, 1) and batch.action.dtype == torch.int64
    reward = batch.reward.numpy()
    assert set(reward.tolist()) == set(range(10))  # only what was stored, all of it
    np.testing.assert_array_equal(batch.observation[:, 0].numpy(), reward)  # rows stay together
    np.testing.assert_array_equal(batch.next_observation[:, 0].numpy(), reward + 0.5)
    counts = np.bincount(reward.astype(int), minlength=10)
    assert counts.min() > 400 and counts.max() < 600
    with pytest.raises(ValueError, match="empty"):
        ReplayBuffer(3, 1, np.random.default_rng(0)).sample(1)


def test_replay_buffer_oversamples_marked_encounters_with_importance_weights():
    buffer = ReplayBuffer(100, 1, np.random.default_rng(2), marked_weight=9.0, importance_exponent=1.0)
    values = np.arange(100, dtype=np.float32)
    encounter = np.arange(100) // 10  # ten encounters of ten transitions
    buffer.add(values[:, None], values.astype(np.int64), values, values[:, None], np.zeros(100), encounter)
    assert buffer.sample(4).weight is None  # nothing marked: uniform, unweighted
    buffer.mark(np.array([3]))
    batch = buffer.sample(20000)
    lost = (batch.reward.numpy() // 10) == 3
    # 10 transitions weighted 9 against 90 weighted 1: half the draws, each 9 times as likely
    assert 0.48 < lost.mean() < 0.52
    # (N·P)^-1 over the batch's largest: 1 for the others, 1/9 for the oversampled ones
    np.testing.assert_allclose(batch.weight.numpy()[lost], 1 / 9, rtol=1e-6)
    np.testing.assert_allclose(batch.weight.numpy()[~lost], 1.0)
    _fill(buffer, 0, 100)  # overwritten transitions are no longer marked
    assert buffer.sample(8).weight is None


def test_importance_weights_scale_the_td_loss():
    spec = NetworkSpec(input_size=1, output_size=2, hidden_layers=(4,))
    torch.manual_seed(0)
    learner = DQNLearner(QNetwork(spec), learning_rate=0.0, gamma=0.9)
    buffer = ReplayBuffer(4, 1, np.random.default_rng(0))
    buffer.add(np.ones((4, 1), np.float32), np.zeros(4, np.int64), np.ones(4), np.ones((4, 1)), np.ones(4))
    batch = buffer.sample(4)
    plain = learner.update(batch)
    halved = learner.update(Batch(**{**batch.__dict__, "weight": torch.full((4,), 0.5)}))
    assert halved == pytest.approx(plain / 2)


def test_epsilon_falls_linearly_in_steps_of_five_episodes_and_holds():
    eps = [epsilon_at(e, 1.0, 0.01, decay_episodes=50, step_episodes=5) for e in range(60)]
    assert eps[:5] == [1.0] * 5
    assert eps[5] == pytest.approx(1.0 - 0.99 * 5 / 50)
    assert all(eps[e] == eps[e - e % 5] for e in range(60))  # constant within each 5-episode step
    drops = np.diff(eps[:51:5])
    np.testing.assert_allclose(drops, -0.099)  # linear
    assert eps[50:] == [pytest.approx(0.01)] * 10
    assert epsilon_at(7, 1.0, 0.1, decay_episodes=0, step_episodes=5) == pytest.approx(0.1)


def test_td_target_dqn_and_double_dqn():
    reward = torch.tensor([1.0, 0.0, -200.0])
    terminal = torch.tensor([0.0, 0.0, 1.0])
    next_target = torch.tensor([[1.0, 3.0], [2.0, -1.0], [9.0, 9.0]])
    next_online = torch.tensor([[5.0, 0.0], [0.0, 4.0], [1.0, 0.0]])
    dqn = td_target(reward, terminal, next_target, gamma=0.5)
    np.testing.assert_allclose(dqn, [1.0 + 0.5 * 3.0, 0.5 * 2.0, -200.0])
    # Double DQN: the online network picks a*, the target network values it.
    double = td_target(reward, terminal, next_target, gamma=0.5, next_q_online=next_online)
    np.testing.assert_allclose(double, [1.0 + 0.5 * 1.0, 0.5 * -1.0, -200.0])


def test_target_network_follows_the_online_network_on_schedule():
    torch.manual_seed(0)
    spec = NetworkSpec(input_size=2, output_size=3, hidden_layers=(8,))
    online, target = QNetwork(spec), QNetwork(spec)
    update_target(target, online, tau=0.5)
    other = QNetwork(spec)
    before = [p.clone() for p in other.parameters()]
    update_target(other, online, tau=0.25)
    for new, old, source in zip(other.parameters(), before, online.parameters(), strict=True):
        torch.testing.assert_close(new, 0.75 * old + 0.25 * source)

    learner = DQNLearner(QNetwork(spec), learning_rate=0.01, gamma=0.9, target_update_period=3)
    buffer = ReplayBuffer(16, 2, np.random.default_rng(0))
    buffer.add(
        np.ones((16, 2), np.float32), np.zeros(16, np.int64), np.ones(16), np.ones((16, 2)), np.ones(16)
    )

    def same() -> bool:
        pairs = zip(learner.online.parameters(), learner.target.parameters(), strict=True)
        return all(torch.equal(a, b) for a, b in pairs)

    assert same()
    for update in range(1, 7):
        learner.update(buffer.sample(8))
        assert same() == (update % 3 == 0)  # copied after every third gradient step only


def test_convergence_episode():
    paper = RewardConfig()
    rewards = [-100.0] * 20 + [1.0] * 30
    assert convergence_episode(rewards, paper) == 20
    dip = [*rewards[:35], -200.0, *rewards[36:]]  # one bad episode later: -19 in its windows
    assert convergence_episode(dip, paper) == 36
    assert convergence_episode([-100.0] * 50, paper) is None
    assert convergence_episode([1.0] * 5, paper) is None


def _greedy(result, encounters=300, seed=1):
    policy = as_policy(result.network, result.observation, result.config)
    return evaluate(PolicyController(policy), result.scenario, encounters, seed)


def test_a_short_training_run_learns_to_avoid_head_on():
    # Seed 5's untrained network flies into the intruder every time; 25 episodes fix that.
    config = build_config(
        scenario="head-on", seed=5, episodes=25, epsilon_decay_episodes=12, epsilon_step_episodes=1
    )
    untrained = train(build_config(config.model_dump(), episodes=1, epsilon_start=0.0, epsilon_end=0.0))
    before = _greedy(untrained)
    result = train(config)
    after = _greedy(result)
    assert before.collision_rate > 0.9
    assert after.collision_rate < 0.1 and after.success_rate > 0.9
    assert len(result.metrics) == 25 and result.env_steps > 25 * 20 * 10


def test_cli_run_writes_metrics_plots_and_a_policy_and_repeats_exactly(tmp_path, capsys):
    config = tmp_path / "train.toml"
    config.write_text("episodes = 3\nlearning_starts = 32\n[reward]\ncollision = -100.0\n")
    outs = []
    for name in ("a", "b"):
        out = tmp_path / name
        args = ["--config", str(config), "--scenario", "head-on", "--seed", "5", "--out", str(out)]
        assert main([*args, "--eval-encounters", "50", "--double-dqn", "--no-progress"]) == 0
        outs.append(out)
    printed = json.loads(capsys.readouterr().out.split("\n}\n")[0] + "\n}")
    assert printed["episodes"] == 3 and printed["evaluation"]["encounters"] == 50

    rows = list(csv.DictReader((outs[0] / "metrics.csv").open()))
    assert [int(r["episode"]) for r in rows] == [0, 1, 2]
    assert set(rows[0]) >= {"episode", "avg_reward", "avg_q", "epsilon", "success_rate", "loss"}
    for png in ("reward.png", "q_value.png", "tracks.png"):
        assert (outs[0] / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    policy = load_policy(outs[0] / "policy")
    training = policy.metadata.training["config"]
    assert training["seed"] == 5 and training["double_dqn"] and training["reward"]["collision"] == -100.0
    assert policy.metadata.scenario["name"] == "head-on"
    assert policy.metadata.evaluation["encounters"] == 50
    assert policy.observation.kind == "relative_position"
    # Same config and seed: the same run, to the bit.
    assert (outs[0] / "metrics.csv").read_text() == (outs[1] / "metrics.csv").read_text()
    second = load_policy(outs[1] / "policy")
    assert policy.metadata.weights_sha256 == second.metadata.weights_sha256


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--episodes", "0"], "episodes: Input should be greater than or equal to 1"),
        (["--scenario", "sideways"], "unknown scenario 'sideways'"),
        (["--loss", "cubic"], "loss: Input should be 'mse' or 'huber'"),
        (["--set", "reward.manoeuvre_cost=-1"], "reward.manoeuvre_cost: Input should be greater"),
        (["--set", "scenario.max_intruders_k=2"], "scenario.head-on.max_intruders_k: Extra inputs"),
        (["--set", "gamma"], "--set 'gamma': expected KEY=VALUE"),
        (["--config", "/nonexistent/train.toml"], "no such file"),
        (["--out", "/proc/daa-train-run"], "cannot create /proc/daa-train-run"),
    ],
)
def test_bad_configuration_is_refused_with_one_clear_line(args, message, capsys):
    assert main(args) == 2
    err = capsys.readouterr().err
    assert err.startswith("daa-train: ") and message in err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err


def test_bad_toml_and_unknown_keys_are_refused(tmp_path):
    broken = tmp_path / "broken.toml"
    broken.write_text("episodes = = 3\n")
    with pytest.raises(ConfigError, match="not valid TOML"):
        main_config(broken)
    unknown = tmp_path / "unknown.toml"
    unknown.write_text("episodez = 3\n")
    with pytest.raises(ConfigError, match="episodez: Extra inputs are not permitted"):
        main_config(unknown)


def main_config(path):
    from sim.train.cli import config_from_args, parser

    return config_from_args(parser().parse_args(["--config", str(path)]))


def test_random_scenario_with_relative_state_and_shaping_is_configurable():
    config = build_config(
        {"scenario": {"name": "random", "max_intruders_k": 2}, "observation": {"kind": "relative_state"}},
        **{"reward.course_cost_per_rad": 0.1, "reward.manoeuvre_cost": 0.05, "episodes": 1},
        simulations_per_episode=4,
    )
    result = train(config)
    assert result.observation.kind == "relative_state" and result.network.spec.input_size == 16
    assert result.scenario.max_intruders == 2 and len(result.metrics) == 1


def test_checkpoints_keep_the_best_greedy_network(tmp_path):
    config = build_config(
        scenario="head-on",
        seed=5,
        episodes=6,
        epsilon_decay_episodes=3,
        epsilon_step_episodes=1,
        checkpoint_every_episodes=1,
        checkpoint_encounters=200,
    )
    result = train(config)
    evaluated = {
        m.episode: m.checkpoint_collisions for m in result.metrics if not np.isnan(m.checkpoint_collisions)
    }
    assert sorted(evaluated) == [3, 4, 5]  # from the end of exploration on
    assert evaluated[result.best_episode] == min(evaluated.values())
    # The returned network is that checkpoint: it scores the same on the same encounters.
    policy = as_policy(result.network, result.observation, config)
    again = evaluate(PolicyController(policy), result.scenario, 200, seed=config.eval_seed + 1)
    assert again.collisions == evaluated[result.best_episode]


def test_checkpoints_rank_losses_of_the_protected_volume_before_collisions():
    # For a well-clear volume the flights inside it, not the rarer NMACs, say which network keeps
    # its volume; for the paper and NMAC volumes the two counts are the same flights.
    report = evaluate(StraightController(), make_scenario("head-on"), 20, seed=0)
    fewer_losses = report.model_copy(update={"violation_rate": 0.30, "collisions": 3})
    more_losses = report.model_copy(update={"violation_rate": 0.35, "collisions": 1})
    assert checkpoint_score(fewer_losses) > checkpoint_score(more_losses)
    same_losses = report.model_copy(update={"violation_rate": 0.30, "collisions": 1})
    assert checkpoint_score(same_losses) > checkpoint_score(fewer_losses)


def test_reproduce_tabulates_runs_next_to_the_paper(tmp_path, capsys):
    from sim.train import reproduce

    for scenario in reproduce.PAPER_CONVERGENCE:
        out = tmp_path / f"{scenario}-seed0"
        args = ["--scenario", scenario, "--out", str(out), "--episodes", "2", "--eval-encounters", "20"]
        assert main([*args, "--no-progress"]) == 0
    capsys.readouterr()
    assert reproduce.main(["--tabulate", "--seeds", "0", "--out", str(tmp_path)]) == 0
    table = capsys.readouterr().out
    assert "| head-on | ~30 | never (median never) | never (median never) |" in table
    assert "| head-on-crossing | ~80 |" in table and "/20 |" in table
    assert (tmp_path / "table.md").read_text().strip() == table.strip()
    assert reproduce.main(["--tabulate", "--seeds", "1", "--out", str(tmp_path)]) == 2
