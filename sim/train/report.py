"""What a training run leaves behind: metrics.csv, curves and track plots, the policy directory."""

from __future__ import annotations

import csv
import dataclasses
import json
import math
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.figure import Figure

from daa_service.policy.policy_file import save_policy
from sim.plots import save_tracks_figure
from sim.simulator import RewardConfig
from sim.train.loop import EpisodeMetrics, TrainResult, as_policy

CONVERGENCE_WINDOW = 10
CONVERGENCE_TOLERANCE = 0.05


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
    write_metrics(out / "metrics.csv", result.metrics)
    scenario = result.scenario.name
    save_curve(out / "reward.png", episodes, rewards, "average reward", f"{scenario}: reward per episode")
    q = np.array([m.avg_q for m in result.metrics])
    save_curve(out / "q_value.png", episodes, q, "average max Q", f"{scenario}: Q-value per episode")
    if result.tracks:
        save_track_plots(out / "tracks.png", result)
    training = {"config": config.model_dump(mode="json", exclude={"out", "policy_dir"}), **summary}
    policy = as_policy(result.network, result.observation, config, evaluation, training)
    save_policy(config.policy_path, result.network, policy.metadata)
    report = {"summary": summary, "evaluation": evaluation, "config": config.model_dump(mode="json")}
    (out / "summary.json").write_text(json.dumps(report, indent=2) + "\n")
    return report
