"""One interface for every training algorithm: train, evaluate the greedy policy, write the outputs.

:func:`train` picks the algorithm the configuration names (DAgger with an ``[imitation]`` table,
else the DQN); :func:`run` is a complete ``daa-train`` run.
"""

from __future__ import annotations

from typing import Any

from sim.controllers import PolicyController
from sim.evaluate import evaluate
from sim.train.config import TrainConfig
from sim.train.imitation import train_by_imitation
from sim.train.loop import train_dqn
from sim.train.report import TrainResult, as_policy, write_outputs


def train(
    config: TrainConfig, progress: bool = False, track_episodes: tuple[int, ...] | None = None
) -> TrainResult:
    """Train as ``config`` says; keep the tracks of ``track_episodes`` (default: the algorithm's)."""
    algorithm = train_dqn if config.imitation is None else train_by_imitation
    return algorithm(config, progress=progress, track_episodes=track_episodes)


def evaluate_result(result: TrainResult) -> dict[str, Any]:
    """``daa-eval``'s figures for the trained network on ``eval_encounters`` fresh encounters."""
    config = result.config
    if config.eval_encounters == 0:
        return {}
    policy = as_policy(result.network, result.observation, config)
    report = evaluate(
        PolicyController(policy),
        result.scenario,
        config.eval_encounters,
        config.eval_seed,
        protection=config.volume,
    )
    return {"seed": config.eval_seed, **report.model_dump(mode="json")}


def run(config: TrainConfig, progress: bool = False) -> dict[str, Any]:
    """Train as ``config`` says and write the run directory and the policy; return the report."""
    result = train(config, progress=progress)
    return write_outputs(result, evaluate_result(result))
