"""A complete training run: train, evaluate the greedy policy with ``sim.evaluate``, write outputs."""

from __future__ import annotations

from typing import Any

from sim.controllers import PolicyController
from sim.evaluate import evaluate
from sim.train.config import TrainConfig
from sim.train.imitation import train_by_imitation
from sim.train.loop import TrainResult, as_policy, train
from sim.train.report import write_outputs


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
    result = (train if config.imitation is None else train_by_imitation)(config, progress=progress)
    return write_outputs(result, evaluate_result(result))
