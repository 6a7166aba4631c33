"""The DQN's training loop: episodes of ``simulations_per_episode`` encounters flown together.

Each episode loads fresh encounters into one :class:`EncounterSimulator` and steps all of them
until every one has ended; each step's transitions of the encounters still live go into the
replay memory, and the learner trains on it as configured. The episode's reward is the mean of
its encounters' returns, as in the paper.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from tqdm import tqdm

from daa_service.core.observation import ObservationSpec
from daa_service.policy.network import QNetwork
from daa_service.policy.policy_file import PolicyError, load_policy
from sim.scenarios import Encounters, Scenario
from sim.simulator import EncounterSimulator, StepResult
from sim.train.config import ConfigError, TrainConfig
from sim.train.demonstrations import Demonstrator
from sim.train.dqn import DQNLearner, ReplayBuffer, epsilon_at
from sim.train.nstep import NStepReturns
from sim.train.report import EpisodeMetrics, RunRecord, TrainResult, start_run, track_positions
from sim.train.shaping import shaping_term


@dataclass
class Rollout:
    """Outcome of flying a batch of encounters to their end."""

    returns: np.ndarray  # (N,) summed rewards
    collision: np.ndarray  # (N,) bool
    success: np.ndarray  # (N,) bool
    steps: int  # simulator steps until all were done
    mean_max_q: float  # mean over visited states of max_a Q
    tracks: np.ndarray  # (T + 1, N, 1 + K, 2) ownship then intruder positions


class _Agent:
    """ε-greedy acting and learning from each step's transitions, as the config says."""

    def __init__(
        self,
        config: TrainConfig,
        learner: DQNLearner,
        buffer: ReplayBuffer,
        rng,
        observation: ObservationSpec,
        slots: int,
    ) -> None:
        self.config = config
        self.learner = learner
        self.buffer = buffer
        self.rng = rng
        self.observation = observation
        self.n_step = NStepReturns(config.n_step, config.gamma, slots, observation.size)
        self.demonstrator = None  # flies its share of each episode's simulations
        if config.demonstrations is not None:
            if config.demonstrations.fraction > 0:
                self.demonstrator = Demonstrator(config.demonstrations, slots)
            self.demo_buffer = ReplayBuffer(config.replay_capacity, observation.size, rng)
            self.demo_n_step = NStepReturns(config.n_step, config.gamma, slots, observation.size)
        self.epsilon = config.epsilon_start
        self.losses: list[float] = []
        self.sim_steps = 0
        self.slots = slots
        self.episodes_begun = 0  # encounter id of slot ``j`` this episode: (episodes_begun - 1) · slots + j

    def begin(self, sim: EncounterSimulator) -> None:
        """Called once the episode's encounters are loaded into ``sim``."""
        self.episodes_begun += 1
        if self.demonstrator is not None:
            self.demonstrator.begin(sim)

    def choose(self, q: np.ndarray) -> np.ndarray:
        explore = self.rng.random(len(q)) < self.epsilon
        action = np.where(explore, self.rng.integers(0, q.shape[1], size=len(q)), q.argmax(axis=1))
        return action if self.demonstrator is None else self.demonstrator.override(action)

    def _store(self, buffer, n_step, live, obs, action, reward, next_obs, result: StepResult) -> None:
        first_id = (self.episodes_begun - 1) * self.slots
        if self.config.n_step == 1:
            ids = first_id + np.flatnonzero(live)
            buffer.add(obs[live], action[live], reward[live], next_obs[live], result.terminated[live], ids)
        else:
            ended = result.terminated | result.truncated
            *transitions, slot = n_step.push(live, obs, action, reward, next_obs, ended, result.terminated)
            buffer.add(*transitions, first_id + slot)

    def _reward(self, obs, next_obs, result: StepResult) -> np.ndarray:
        """The step's reward, plus the shaping term if configured."""
        config = self.config
        if config.shaping is None:
            return result.reward
        return result.reward + shaping_term(
            config.shaping, self.observation, obs, next_obs, result.terminated, config.gamma
        )

    def pretrain(self, scenario: Scenario) -> None:
        """DQfD's pre-training: the demonstrator flies ``pretrain_encounters`` into its memory, then
        ``pretrain_updates`` gradient steps learn from that memory alone."""
        config, demo = self.config, self.config.demonstrations
        if demo is None or demo.pretrain_encounters == 0:
            return
        count = demo.pretrain_encounters
        sim = EncounterSimulator(scenario, count, config.actions, config.reward, config.volume)
        sim.load(scenario.sample(self.rng, count))
        demonstrator = Demonstrator(demo, count, everyone=True)
        demonstrator.begin(sim)
        n_step = NStepReturns(config.n_step, config.gamma, count, self.observation.size)
        obs = self.observation.build(sim.picture())
        while not sim.done.all():
            live = ~sim.done
            action = demonstrator.override(np.full(count, config.actions.no_turn_index, dtype=np.int64))
            result = sim.step(action)
            next_obs = self.observation.build(sim.picture())
            reward = self._reward(obs, next_obs, result)
            self._store(self.demo_buffer, n_step, live, obs, action, reward, next_obs, result)
            obs = next_obs
        for _ in range(demo.pretrain_updates):
            shown = self.demo_buffer.sample(config.batch_size)
            self.losses.append(self.learner.update(None, shown, demo.margin, demo.loss_weight))

    def observe(self, live, obs, action, result: StepResult, next_obs) -> None:
        """Store the live slots' transitions (live, obs, action, result, next_obs are per slot);
        train every ``train_frequency`` simulator steps."""
        config = self.config
        reward = self._reward(obs, next_obs, result)
        demo = config.demonstrations
        if demo is None:
            self._store(self.buffer, self.n_step, live, obs, action, reward, next_obs, result)
        else:
            shown = self.demonstrator.slots if self.demonstrator else np.zeros_like(live)
            self._store(self.buffer, self.n_step, live & ~shown, obs, action, reward, next_obs, result)
            self._store(
                self.demo_buffer, self.demo_n_step, live & shown, obs, action, reward, next_obs, result
            )
        lost = np.flatnonzero(live & result.collision)
        if len(lost):
            self.buffer.mark((self.episodes_begun - 1) * self.slots + lost)
        self.sim_steps += 1
        if len(self.buffer) >= config.learning_starts and self.sim_steps % config.train_frequency == 0:
            for _ in range(config.updates_per_train):
                if demo is None:
                    self.losses.append(self.learner.update(self.buffer.sample(config.batch_size)))
                    continue
                shown_size = round(demo.batch_fraction * config.batch_size)
                batch = self.buffer.sample(config.batch_size - shown_size)
                shown_batch = self.demo_buffer.sample(shown_size)
                self.losses.append(self.learner.update(batch, shown_batch, demo.margin, demo.loss_weight))


def run_episode(
    sim: EncounterSimulator, observation: ObservationSpec, encounters: Encounters, agent: _Agent
) -> Rollout:
    """Fly ``encounters`` in ``sim`` until all are done; the agent acts on and learns from each step."""
    sim.load(encounters)
    agent.begin(sim)
    n = sim.num_encounters
    returns = np.zeros(n)
    collision = np.zeros(n, dtype=bool)
    success = np.zeros(n, dtype=bool)
    q_sum, q_count, steps = 0.0, 0, 0
    tracks = [track_positions(sim)]
    obs = observation.build(sim.picture())
    while not sim.done.all():
        live = ~sim.done
        q = agent.learner.q_values(obs)
        q_sum += float(q.max(axis=1)[live].sum())
        q_count += int(live.sum())
        action = agent.choose(q)
        result = sim.step(action)
        next_obs = observation.build(sim.picture())
        agent.observe(live, obs, action, result, next_obs)
        returns += result.reward
        collision |= result.collision
        success |= result.success
        tracks.append(track_positions(sim))
        obs = next_obs
        steps += 1
    return Rollout(returns, collision, success, steps, q_sum / max(q_count, 1), np.stack(tracks))


def initial_weights(config: TrainConfig, observation: ObservationSpec, network: QNetwork) -> dict:
    """The state dict of ``config.init_policy``; refuses one of another network or observation."""
    try:
        start = load_policy(config.init_policy)
    except PolicyError as error:
        raise ConfigError(f"init_policy: {error}") from None
    if start.metadata.observation != observation or start.metadata.network != network.spec:
        raise ConfigError(
            f"init_policy {config.init_policy}: its network or observation differs from the config's"
        )
    expected = config.init_policy_sha256
    if expected is not None and start.metadata.weights_sha256 != expected:
        raise ConfigError(
            f"init_policy {config.init_policy}: weights SHA-256 {start.metadata.weights_sha256[:12]}…, "
            f"not the configured {expected[:12]}… (another start)"
        )
    return {name: torch.from_numpy(value.copy()) for name, value in start.weights.items()}


def default_track_episodes(config: TrainConfig) -> tuple[int, ...]:
    """Early (half-way through exploration) and last episode."""
    early = min(config.episodes - 1, config.epsilon_decay_episodes // 2)
    return tuple(sorted({early, config.episodes - 1}))


def train_dqn(
    config: TrainConfig,
    progress: bool = False,
    track_episodes: tuple[int, ...] | None = None,
) -> TrainResult:
    """Train a Q-network as ``config`` says; keep the tracks of ``track_episodes`` (default: early, last)."""
    begun = start_run(config)
    rng, scenario, observation, network = begun.rng, begun.scenario, begun.observation, begun.network
    if config.init_policy is not None:
        network.load_state_dict(initial_weights(config, observation, network))
    learner = DQNLearner(
        network,
        learning_rate=config.learning_rate,
        gamma=config.gamma**config.n_step,
        double_dqn=config.double_dqn,
        loss=config.loss,
        max_grad_norm=config.max_grad_norm,
        target_update_period=config.target_update_period,
        tau=config.tau,
        start_margin=config.start_margin,
        start_margin_weight=config.start_margin_weight,
        start_margin_where_lost=config.start_margin_where_lost,
    )
    buffer = ReplayBuffer(
        config.replay_capacity,
        observation.size,
        rng,
        marked_weight=config.collision_replay_weight,
        importance_exponent=config.replay_importance_exponent,
    )
    agent = _Agent(config, learner, buffer, rng, observation, config.simulations_per_episode)
    sim = EncounterSimulator(
        scenario, config.simulations_per_episode, config.actions, config.reward, config.volume
    )
    record = RunRecord(
        begun, config, default_track_episodes(config) if track_episodes is None else track_episodes
    )
    if config.init_policy is not None and config.checkpoint_every_episodes:
        record.checkpoint_start(network)
        network.train()
    agent.pretrain(scenario)
    env_steps = 0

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
        rollout = run_episode(sim, observation, encounters, agent)
        env_steps += int(sim.steps.sum())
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
        if _is_checkpoint(config, episode):
            record.checkpoint(row, network)
            network.train()
        record.add(row, (rollout.tracks, sim.present.copy()))
        bar.set_postfix(
            eps=f"{row.epsilon:.2f}", reward=f"{row.avg_reward:.1f}", success=f"{row.success_rate:.2f}"
        )
    return record.finish(network, env_steps, learner.updates)


def _is_checkpoint(config: TrainConfig, episode: int) -> bool:
    """Every ``checkpoint_every_episodes`` once exploration has ended, and the last episode."""
    every = config.checkpoint_every_episodes
    if not every:
        return False
    last = episode == config.episodes - 1
    return last or (episode >= config.epsilon_decay_episodes and (episode + 1) % every == 0)
