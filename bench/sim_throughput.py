"""Encounter-steps per second: the batched simulator against the single Gymnasium env loop.

Both are measured in the same run, interleaved over several rounds; the JSON gives the median
of each and their ratio. Usage: ``python bench/sim_throughput.py [--encounters N] [--rounds R]``.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

import gymnasium as gym
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import sim  # noqa: F401  (registers the environments)
from bench._machine import machine_info
from sim.scenarios import make_scenario
from sim.simulator import EncounterSimulator


def batched_rate(scenario_name: str, encounters: int, steps: int, seed: int) -> float:
    """Encounter-steps/s of the batched simulator with random actions.

    Every encounter is kept live (``done`` cleared before each step, a few microseconds), so
    finished encounters, which the kernel skips, cannot inflate the figure.
    """
    scenario = make_scenario(scenario_name, area_m=(1e9, 1e9), max_steps=10**9)
    simulator = EncounterSimulator(scenario, encounters)
    simulator.load(scenario.sample(np.random.default_rng(seed), encounters))
    actions = np.random.default_rng(seed).integers(0, 5, size=(steps, encounters))
    simulator.step(actions[0])  # compiled kernels are loaded before timing
    start = time.perf_counter()
    for step_actions in actions[1:]:
        simulator.done[:] = False
        simulator.step(step_actions)
    return encounters * (steps - 1) / (time.perf_counter() - start)


def single_env_rate(env_id: str, steps: int, seed: int) -> float:
    """Encounter-steps/s of one Gymnasium env stepped in a Python loop, resetting as needed."""
    env = gym.make(env_id)
    env.reset(seed=seed)
    actions = np.random.default_rng(seed).integers(0, 5, size=steps)
    start = time.perf_counter()
    for action in actions:
        _, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            env.reset()
    return steps / (time.perf_counter() - start)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--encounters", type=int, default=100_000)
    parser.add_argument("--steps", type=int, default=51)
    parser.add_argument("--single-steps", type=int, default=5_000)
    parser.add_argument("--rounds", type=int, default=5)
    args = parser.parse_args()

    batched = {"head-on": [], "random": []}
    single = []
    for round_index in range(args.rounds):
        for name in batched:
            batched[name].append(batched_rate(name, args.encounters, args.steps, round_index))
        single.append(single_env_rate("daa/HeadOn-v0", args.single_steps, round_index))
    batched_median = statistics.median(batched["head-on"])
    single_median = statistics.median(single)
    print(json.dumps({
        "benchmark": "sim_throughput",
        "encounters": args.encounters,
        "rounds": args.rounds,
        "batched_head_on_steps_per_s": batched_median,
        "batched_random_3_intruders_steps_per_s": statistics.median(batched["random"]),
        "single_env_steps_per_s": single_median,
        "ratio_batched_to_single": batched_median / single_median,
        "targets": {"batched_steps_per_s": 20e6, "ratio": 100},
        "machine": machine_info(),
    }, indent=2))  # fmt: skip


if __name__ == "__main__":
    main()
