"""The training loop: episodes of ``simulations_per_episode`` encounters flown together.

Each episode loads fresh encounters into one :class:`EncounterSimulator` and steps all of them
until every one has ended; each step's transitions of the encounters still live go into the
replay memory, and the learner trains on it as configured. The episode's reward is the mean of
its encounters' returns, as in the paper.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import torch
from tqdm import tqdm

from daa_service.core.observation import ObservationSpec
from daa_service.policy.network import NetworkSpec, QNetwork
from sim.envs import default_observation
from sim.scenarios import Encounters, Scenario
from sim.simulator import EncounterSimulator, StepResult
from sim.train.config import TrainConfig
from sim.train.dqn import DQNLearner, ReplayBuffer, epsilon_at

StepHook = Callable[[np.ndarray, np.ndarray, np.ndarray, StepResult, np.ndarray], None]
"""Called after each step with (live, observation, action, result, next_observation)."""


@dataclass
class Rollout:
    """Outcome of flying a batch of encounters to their end."""

    returns: np.ndarray  # (N,) summed rewards
    collision: np.ndarray  # (N,) bool
    success: np.ndarray  # (N,) bool
    steps: int  # simulator steps until all were done
    mean_max_q: float  # mean over visited states of max_a Q
    tracks: np.ndarray  # (T + 1, N, 1 + K, 2) ownship then intruder positions


@dataclass
class EpisodeMetrics:
    """One row of metrics.csv."""

    episode: int
    avg_reward: float
    avg_q: float
    epsilon: float
    success_rate: float
    collision_rate: float
    loss: float  # mean TD loss of the episode's updates (NaN before learning starts)
    steps: int


@dataclass
class TrainResult:
    """What :func:`train` produced."""

    config: TrainConfig
    scenario: Scenario
    observation: ObservationSpec
    network: QNetwork
    metrics: list[EpisodeMetrics]
    tracks: dict[int, tuple[np.ndarray, np.ndarray]]  # episode -> (tracks, present) of its encounters
    env_steps: int  # encounter-steps simulated during training
    seconds: float
    extra: dict[str, float] = field(default_factory=dict)


def seed_everything(seed: int, threads: int) -> np.random.Generator:
    """Seed torch, make it deterministic and single-threaded; return the run's numpy generator."""
    torch.manual_seed(seed)
    torch.set_num_threads(threads)
    torch.use_deterministic_algorithms(True)
    return np.random.default_rng(seed)


def fly(
    sim: EncounterSimulator,
    observation: ObservationSpec,
    encounters: Encounters,
    q_values: Callable[[np.ndarray], np.ndarray],
    choose: Callable[[np.ndarray], np.ndarray],
    on_step: StepHook | None = None,
) -> Rollout:
    """Fly ``encounters`` in ``sim`` until all are done, acting with ``choose(q_values(obs))``."""
    sim.load(encounters)
    n = sim.num_encounters
    returns = np.zeros(n)
    collision = np.zeros(n, dtype=bool)
    success = np.zeros(n, dtype=bool)
    q_sum, q_count, steps = 0.0, 0, 0
    tracks = [_positions(sim)]
    obs = observation.build(sim.picture())
    while not sim.done.all():
        live = ~sim.done
        q = q_values(obs)
        q_sum += float(q.max(axis=1)[live].sum())
        q_count += int(live.sum())
        action = choose(q)
        result = sim.step(action)
        next_obs = observation.build(sim.picture())
        if on_step is not None:
            on_step(live, obs, action, result, next_obs)
        returns += result.reward
        collision |= result.collision
        success |= result.success
        tracks.append(_positions(sim))
        obs = next_obs
        steps += 1
    return Rollout(returns, collision, success, steps, q_sum / max(q_count, 1), np.stack(tracks))


def _positions(sim: EncounterSimulator) -> np.ndarray:
    picture = sim.picture()
    return np.concatenate([picture.own_position[:, None, :], picture.intruder_position], axis=1)


def network_spec(config: TrainConfig, observation: ObservationSpec) -> NetworkSpec:
    return NetworkSpec(
        input_size=observation.size,
        output_size=config.actions.size,
        hidden_layers=config.hidden_layers,
        activation=config.activation,
        dueling=config.dueling,
    )


class _Agent:
    """ε-greedy acting and learning from each step's transitions, as the config says."""

    def __init__(self, config: TrainConfig, learner: DQNLearner, buffer: ReplayBuffer, rng) -> None:
        self.config = config
        self.learner = learner
        self.buffer = buffer
        self.rng = rng
        self.epsilon = config.epsilon_start
        self.losses: list[float] = []
        self.sim_steps = 0

    def choose(self, q: np.ndarray) -> np.ndarray:
        explore = self.rng.random(len(q)) < self.epsilon
        return np.where(explore, self.rng.integers(0, q.shape[1], size=len(q)), q.argmax(axis=1))

    def observe(self, live, obs, action, result: StepResult, next_obs) -> None:
        """Store the live slots' transitions; train every ``train_frequency`` simulator steps."""
        config = self.config
        self.buffer.add(obs[live], action[live], result.reward[live], next_obs[live], result.terminated[live])
        self.sim_steps += 1
        if len(self.buffer) >= config.learning_starts and self.sim_steps % config.train_frequency == 0:
            for _ in range(config.updates_per_train):
                self.losses.append(self.learner.update(self.buffer.sample(config.batch_size)))


def default_track_episodes(config: TrainConfig) -> tuple[int, ...]:
    """Early (half-way through exploration) and last episode."""
    early = min(config.episodes - 1, config.epsilon_decay_episodes // 2)
    return tuple(sorted({early, config.episodes - 1}))


def train(
    config: TrainConfig,
    progress: bool = False,
    track_episodes: tuple[int, ...] | None = None,
) -> TrainResult:
    """Train a Q-network as ``config`` says; keep the tracks of ``track_episodes`` (default: early, last)."""
    rng = seed_everything(config.seed, config.torch_threads)
    scenario = config.scenario
    observation = config.observation or default_observation(scenario)
    network = QNetwork(network_spec(config, observation))
    learner = DQNLearner(
        network,
        learning_rate=config.learning_rate,
        gamma=config.gamma,
        double_dqn=config.double_dqn,
        loss=config.loss,
        max_grad_norm=config.max_grad_norm,
        target_update_period=config.target_update_period,
        tau=config.tau,
    )
    agent = _Agent(config, learner, ReplayBuffer(config.replay_capacity, observation.size, rng), rng)
    sim = EncounterSimulator(scenario, config.simulations_per_episode, config.actions, config.reward)
    track_episodes = default_track_episodes(config) if track_episodes is None else track_episodes
    metrics: list[EpisodeMetrics] = []
    tracks: dict[int, tuple[np.ndarray, np.ndarray]] = {}
    env_steps = 0
    start = time.perf_counter()

    bar = tqdm(range(config.episodes), desc="daa-train", unit="ep", disable=not progress)
    for episode in bar:
        agent.epsilon = epsilon_at(
            episode,
            config.epsilon_start,
            config.epsilon_end,
            config.epsilon_decay_episodes,
            config.epsilon_step_episodes,
        )
        agent.losses = []
        encounters = scenario.sample(rng, sim.num_encounters)
        rollout = fly(sim, observation, encounters, learner.q_values, agent.choose, agent.observe)
        env_steps += int(sim.steps.sum())
        if episode in track_episodes:
            tracks[episode] = (rollout.tracks, sim.present.copy())
        row = EpisodeMetrics(
            episode=episode,
            avg_reward=float(rollout.returns.mean()),
            avg_q=rollout.mean_max_q,
            epsilon=agent.epsilon,
            success_rate=float(rollout.success.mean()),
            collision_rate=float(rollout.collision.mean()),
            loss=float(np.mean(agent.losses)) if agent.losses else float("nan"),
            steps=rollout.steps,
        )
        metrics.append(row)
        bar.set_postfix(
            eps=f"{row.epsilon:.2f}", reward=f"{row.avg_reward:.1f}", success=f"{row.success_rate:.2f}"
        )
    seconds = time.perf_counter() - start
    return TrainResult(config, scenario, observation, network.eval(), metrics, tracks, env_steps, seconds)


def greedy_rollout(result: TrainResult, encounters: int, seed: int) -> Rollout:
    """Fly ``encounters`` fresh encounters of the training scenario with the greedy policy."""
    config = result.config
    sim = EncounterSimulator(result.scenario, encounters, config.actions, config.reward)
    encounter_set = result.scenario.sample(np.random.default_rng(seed), encounters)

    @torch.no_grad()
    def q_values(obs: np.ndarray) -> np.ndarray:
        return result.network(torch.from_numpy(obs)).numpy()

    return fly(sim, result.observation, encounter_set, q_values, lambda q: q.argmax(axis=1))
