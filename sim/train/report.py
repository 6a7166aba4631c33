"""The plumbing every training algorithm shares: what it returns, checkpoints, and what a run leaves behind.

An algorithm (:mod:`sim.train.loop` for the DQN, :mod:`sim.train.imitation` for DAgger) returns a
:class:`TrainResult`, built by a :class:`RunRecord` of its episodes (metrics, tracks, checkpoints
and the best network), and :func:`write_outputs` turns the result into metrics.csv, curves, track
plots, summary.json and the policy directory.
"""

from __future__ import annotations

import copy
import csv
import dataclasses
import json
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from matplotlib.figure import Figure

from daa_service.core.observation import ObservationSpec
from daa_service.policy.network import NetworkSpec, QNetwork
from daa_service.policy.policy_file import Policy, PolicyMetadata, load_policy, save_policy
from sim.controllers import PolicyController
from sim.envs import default_observation
from sim.evaluate import EvaluationReport, evaluate
from sim.plots import save_tracks_figure
from sim.scenarios import Scenario
from sim.simulator import EncounterSimulator, RewardConfig
from sim.train.config import TrainConfig

CONVERGENCE_WINDOW = 10
CONVERGENCE_TOLERANCE = 0.05


@dataclass
class EpisodeMetrics:
    """One row of metrics.csv."""

    episode: int
    avg_reward: float
    avg_q: float
    epsilon: float
    success_rate: float
    collision_rate: float
    loss: float  # mean training loss of the episode's updates (NaN before learning starts)
    steps: int
    checkpoint_collisions: float = float("nan")  # greedy collisions at a checkpoint evaluation
    checkpoint_violation_rate: float = float("nan")  # its flights inside the protected volume
    teacher_share: float = float("nan")  # imitation only: 1 if the teacher flew the episode, else 0


@dataclass
class TrainResult:
    """What a training algorithm returns (:func:`sim.train.train`), whichever it is."""

    config: TrainConfig
    scenario: Scenario
    observation: ObservationSpec
    network: QNetwork
    metrics: list[EpisodeMetrics]
    tracks: dict[int, tuple[np.ndarray, np.ndarray]]  # episode -> (tracks, present) of its encounters
    best_episode: int  # the episode whose network ``network`` is (the last without checkpoints)
    env_steps: int  # encounter-steps simulated during training
    gradient_updates: int
    seconds: float
    start_checkpoint_collisions: int | None = None  # the init_policy's, on the checkpoint encounters


def track_positions(sim: EncounterSimulator) -> np.ndarray:
    """Ownship then intruder positions (N, 1 + K, 2) of every slot, for track plots."""
    picture = sim.picture()
    return np.concatenate([picture.own_position[:, None, :], picture.intruder_position], axis=1)


@dataclass
class RunStart:
    """What every algorithm starts from: the run's numpy generator, the observation and a fresh network."""

    rng: np.random.Generator
    scenario: Scenario
    observation: ObservationSpec
    network: QNetwork


def start_run(config: TrainConfig) -> RunStart:
    """Seed numpy and torch (deterministic, ``torch_threads`` threads), then build the network.

    The order is part of the run's determinism: the network's initial weights are torch's first draws.
    """
    torch.manual_seed(config.seed)
    torch.set_num_threads(config.torch_threads)
    torch.set_flush_denormal(config.flush_denormal)
    torch.use_deterministic_algorithms(True)
    rng = np.random.default_rng(config.seed)
    scenario = config.scenario
    observation = config.observation or default_observation(scenario)
    spec = NetworkSpec(
        input_size=observation.size,
        output_size=config.actions.size,
        hidden_layers=config.hidden_layers,
        activation=config.activation,
        dueling=config.dueling,
    )
    return RunStart(rng, scenario, observation, QNetwork(spec))


def as_policy(
    network: QNetwork,
    observation: ObservationSpec,
    config: TrainConfig,
    evaluation: dict | None = None,
    training: dict | None = None,
) -> Policy:
    """The network as a policy with its metadata, as saved and as ``daa-eval`` flies it."""
    metadata = PolicyMetadata(
        observation=observation,
        actions=config.actions,
        dt_s=config.scenario.dt_s,
        protection=config.volume,
        network=network.spec,
        outputs=config.outputs,
        scenario=config.scenario.model_dump(mode="json"),
        training=training or {},
        evaluation=evaluation or {},
    )
    return Policy.from_network(network, metadata)


class RunRecord:
    """What an algorithm records while it trains, and the :class:`TrainResult` it ends with.

    One :class:`EpisodeMetrics` row per episode; the tracks of ``track_episodes``; and checkpoint
    evaluations: the greedy network on fixed encounters (seed ``eval_seed + 1``) through
    :func:`sim.evaluate.evaluate` as ``daa-eval`` flies it, the best one kept
    (:func:`checkpoint_score`; ties go to the later one, which has trained longer).
    """

    def __init__(self, begun: RunStart, config: TrainConfig, track_episodes: tuple[int, ...]) -> None:
        self.begun, self.config, self.track_episodes = begun, config, track_episodes
        rng = np.random.default_rng(config.eval_seed + 1)
        self.checkpoint_encounters = begun.scenario.sample(rng, config.checkpoint_encounters)
        self.metrics: list[EpisodeMetrics] = []
        self.tracks: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        self.best: tuple[tuple[float, float, float], int, dict] | None = None  # score, episode, weights
        self.start_collisions: int | None = None
        self.started = time.perf_counter()

    def add(self, row: EpisodeMetrics, tracks: tuple[np.ndarray, np.ndarray] | None = None) -> None:
        """Record an episode (and its tracks, if it is one of ``track_episodes``)."""
        self.metrics.append(row)
        if tracks is not None and row.episode in self.track_episodes:
            self.tracks[row.episode] = tracks

    def _fly_checkpoint(self, network: QNetwork) -> EvaluationReport:
        policy = as_policy(network, self.begun.observation, self.config)
        return evaluate(
            PolicyController(policy),
            self.begun.scenario,
            encounters=self.checkpoint_encounters,
            protection=self.config.volume,
        )

    def checkpoint_start(self, network: QNetwork) -> None:
        """Fly the starting network on the checkpoint encounters and record its collisions (it is
        no candidate for the saved network: that is one the run trained)."""
        self.start_collisions = self._fly_checkpoint(network).collisions

    def checkpoint(self, row: EpisodeMetrics, network: QNetwork) -> None:
        """Fly the network, record its collisions in ``row`` and keep it if it is the best so far."""
        report = self._fly_checkpoint(network)
        row.checkpoint_collisions = report.collisions
        row.checkpoint_violation_rate = report.violation_rate
        score = checkpoint_score(report)
        if self.best is None or score >= self.best[0]:
            self.best = (score, row.episode, copy.deepcopy(network.state_dict()))

    def finish(self, network: QNetwork, env_steps: int, gradient_updates: int) -> TrainResult:
        """The result, with the best checkpoint loaded into ``network`` (the last network without one)."""
        episode = self.config.episodes - 1
        if self.best is not None:
            _, episode, state = self.best
            network.load_state_dict(state)
        begun = self.begun
        return TrainResult(
            self.config,
            begun.scenario,
            begun.observation,
            network.eval(),
            self.metrics,
            self.tracks,
            episode,
            env_steps,
            gradient_updates,
            time.perf_counter() - self.started,
            self.start_collisions,
        )


def checkpoint_score(report: EvaluationReport) -> tuple[float, float, float, float]:
    """Higher is better: fewest flights inside the protected volume (for NMAC and paper volumes,
    the collisions; for a well-clear volume, its losses), then fewest collisions, then success
    rate, then 1st-percentile separation."""
    return (-report.violation_rate, -report.collisions, report.success_rate, report.min_separation_m.p1)


def _good_windows(rewards, reward: RewardConfig, window: int, tolerance: float) -> np.ndarray:
    """For each run of ``window`` episodes (by first episode): is its mean reward near the best?"""
    rewards = np.asarray(rewards, dtype=float)
    if len(rewards) < window:
        return np.zeros(0, dtype=bool)
    threshold = reward.safe - tolerance * (reward.safe - reward.collision)
    return np.convolve(rewards, np.ones(window) / window, mode="valid") >= threshold


def convergence_episode(
    rewards: list[float] | np.ndarray,
    reward: RewardConfig,
    window: int = CONVERGENCE_WINDOW,
    tolerance: float = CONVERGENCE_TOLERANCE,
) -> int | None:
    """The first episode from which the rolling mean reward stays near the best possible.

    Converged at episode ``e`` means: the mean reward of every run of ``window`` consecutive
    episodes starting at ``e`` or later is at least ``safe - tolerance * (safe - collision)``
    (with the paper's rewards ≥ -9.05: on average fewer than one collision in 20 encounters).
    Returns the first such ``e``, or ``None`` if the run never converged.
    """
    good = _good_windows(rewards, reward, window, tolerance)
    failing = np.nonzero(~good)[0]
    first = 0 if len(failing) == 0 else int(failing[-1]) + 1
    return first if first < len(good) else None


def first_reached_episode(
    rewards: list[float] | np.ndarray,
    reward: RewardConfig,
    window: int = CONVERGENCE_WINDOW,
    tolerance: float = CONVERGENCE_TOLERANCE,
) -> int | None:
    """The first episode whose run of ``window`` episodes meets the same bar (it may fall back later)."""
    good = np.nonzero(_good_windows(rewards, reward, window, tolerance))[0]
    return int(good[0]) if len(good) else None


def write_metrics(path: Path, metrics: list[EpisodeMetrics]) -> None:
    """One row per episode."""
    names = [f.name for f in dataclasses.fields(EpisodeMetrics)]
    with path.open("w", newline="") as file:
        writer = csv.writer(file)
        writer.writerow(names)
        for row in metrics:
            writer.writerow([_csv_value(getattr(row, name)) for name in names])


def read_metrics(path: Path) -> list[dict[str, float]]:
    with path.open(newline="") as file:
        return [{k: float(v) for k, v in row.items()} for row in csv.DictReader(file)]


def _csv_value(value: float | int) -> str:
    if isinstance(value, float):
        return "nan" if math.isnan(value) else f"{value:.6g}"
    return str(value)


def save_curve(path: Path, episodes: np.ndarray, values: np.ndarray, ylabel: str, title: str) -> Path:
    """A per-episode curve with its 10-episode rolling mean, as a PNG."""
    fig = Figure(figsize=(6, 4), dpi=100)
    ax = fig.add_subplot()
    ax.plot(episodes, values, color="tab:blue", lw=1, label="per episode")
    if len(values) >= CONVERGENCE_WINDOW:
        rolling = np.convolve(values, np.ones(CONVERGENCE_WINDOW) / CONVERGENCE_WINDOW, mode="valid")
        ax.plot(
            episodes[CONVERGENCE_WINDOW - 1 :], rolling, color="tab:orange", lw=2, label="10-episode mean"
        )
    ax.set_xlabel("episode")
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(loc="lower right", fontsize="small")
    fig.tight_layout()
    fig.savefig(path)
    return path


def save_track_plots(path: Path, result: TrainResult, per_episode: int = 2) -> Path:
    """Tracks of the first ``per_episode`` encounters of each tracked episode, one panel each."""
    panels = []
    for episode, (tracks, present) in sorted(result.tracks.items()):
        for slot in range(min(per_episode, tracks.shape[1])):
            intruders = tracks[:, slot, 1:][:, present[slot]]
            panels.append(
                (f"episode {episode}, encounter {slot + 1}", result.scenario, tracks[:, slot, 0], intruders)
            )
    return save_tracks_figure(path, panels)


def training_data(config: TrainConfig, env_steps: int) -> dict[str, Any]:
    """What the network learnt from: encounters, steps, teacher or demonstrator, starting weights."""
    data: dict[str, Any] = {
        "scenario": config.scenario.name,
        "encounters": config.encounters,
        "encounter_steps": env_steps,
    }
    if config.imitation is not None:
        data["teacher"] = f"{config.imitation.teacher}, clearance {config.imitation.clearance_m:g} m"
    shown = config.demonstrations
    if shown is not None:
        clearance = "" if shown.controller == "geometric" else f", clearance {shown.clearance_m:g} m"
        data["demonstrator"] = f"{shown.controller}{clearance}"
        data["demonstrated_encounters"] = shown.pretrain_encounters
    if config.init_policy is not None:
        start = load_policy(config.init_policy).metadata
        data["init_policy"] = {"path": str(config.init_policy), "weights_sha256": start.weights_sha256}
    return data


def write_outputs(result: TrainResult, evaluation: dict[str, Any]) -> dict[str, Any]:
    """Write everything into the output directory and the policy; return the run summary."""
    config = result.config
    out = config.output_dir
    out.mkdir(parents=True, exist_ok=True)
    episodes = np.array([m.episode for m in result.metrics])
    rewards = np.array([m.avg_reward for m in result.metrics])
    summary = {
        "episodes": len(result.metrics),
        "seconds": round(result.seconds, 2),
        "env_steps": result.env_steps,
        "env_steps_per_s": round(result.env_steps / result.seconds, 1),
        "gradient_updates": result.gradient_updates,
        "convergence_episode": convergence_episode(rewards, config.reward),
        "first_reached_episode": first_reached_episode(rewards, config.reward),
        "final_success_rate_10": float(np.mean([m.success_rate for m in result.metrics[-10:]])),
        "saved_episode": result.best_episode,
    }
    if result.start_checkpoint_collisions is not None:
        summary["start_checkpoint_collisions"] = result.start_checkpoint_collisions
    write_metrics(out / "metrics.csv", result.metrics)
    scenario = result.scenario.name
    save_curve(out / "reward.png", episodes, rewards, "average reward", f"{scenario}: reward per episode")
    q = np.array([m.avg_q for m in result.metrics])
    save_curve(out / "q_value.png", episodes, q, "average max Q", f"{scenario}: Q-value per episode")
    if result.tracks:
        save_track_plots(out / "tracks.png", result)
    training = {
        "algorithm": config.algorithm,
        "config": config.model_dump(mode="json", exclude={"out", "policy_dir"}),
        "data": training_data(config, result.env_steps),
        "seeds": {
            "training": config.seed,
            "checkpoints": config.eval_seed + 1,
            "evaluation": config.eval_seed,
        },
        **summary,
    }
    policy = as_policy(result.network, result.observation, config, evaluation, training)
    save_policy(config.policy_path, result.network, policy.metadata)
    report = {"summary": summary, "evaluation": evaluation, "config": config.model_dump(mode="json")}
    (out / "summary.json").write_text(json.dumps(report, indent=2) + "\n")
    return report
