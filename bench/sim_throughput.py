"""Encounter-steps per second: the batched simulator (2-D and 3-D) against the single Gymnasium env loop.

All are measured in the same run, interleaved over several rounds; the JSON gives the median of
each and their ratios, and the 3-D head-on rate per CPU second (one core's, whatever the load).
"2-D" is the paper's encounter (level, heading actions, 50 m with no vertical limit); "3-D" is
the same kernel with a climbing intruder, climb/descend actions (floor and ceiling) and the NMAC
cylinder. Usage:
``python bench/sim_throughput.py [--encounters N] [--rounds R]``.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from pathlib import Path

import gymnasium as gym
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import sim  # noqa: F401  (registers the environments)
from bench._machine import machine_info
from daa_service.core.actions import ActionSet, VerticalActions
from daa_service.core.protection import NMAC
from sim.scenarios import Encounters, make_scenario
from sim.simulator import EncounterSimulator


def batched_rate(
    scenario_name: str, encounters: int, steps: int, seed: int, three_d: bool = False
) -> tuple[float, float]:
    """Encounter-steps per second of the batched simulator with random actions, and per CPU second
    of this process (all its threads: what one core does, whatever the other jobs take).

    Every encounter is kept live (``done`` cleared before each step, a few microseconds), so
    finished encounters, which the kernel skips, cannot inflate the figure.
    """
    scenario = make_scenario(scenario_name, area_m=(1e9, 1e9), max_steps=10**9)
    drawn = scenario.sample(np.random.default_rng(seed), encounters)
    actions_set, volume = ActionSet(), None
    if three_d:
        actions_set, volume = ActionSet(vertical=VerticalActions(floor_m=-1e9, ceiling_m=1e9)), NMAC
        k = drawn.present.shape[1]
        climbing = np.tile([0.0, 3.0], (encounters, k, 1))  # every intruder climbs 3 m/s from 0 m
        own = np.tile([60.0, 0.0], (encounters, 1))
        drawn = Encounters(
            drawn.ownship, drawn.intruders, drawn.present, own, climbing, np.full((encounters, k), 1e9)
        )
    simulator = EncounterSimulator(scenario, encounters, actions_set, protection=volume)
    simulator.load(drawn)
    actions = np.random.default_rng(seed).integers(0, actions_set.size, size=(steps, encounters))
    simulator.step(actions[0])  # compiled kernels are loaded before timing
    start, cpu_start = time.perf_counter(), time.process_time()
    for step_actions in actions[1:]:
        simulator.done[:] = False
        simulator.step(step_actions)
    done = encounters * (steps - 1)
    return done / (time.perf_counter() - start), done / (time.process_time() - cpu_start)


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

    runs = {
        "head-on": ("head-on", False),
        "random": ("random", False),
        "head-on-3d": ("head-on", True),
        "random-3d": ("random", True),
    }
    batched: dict[str, list[tuple[float, float]]] = {name: [] for name in runs}
    single = []
    for round_index in range(args.rounds):
        for name, (scenario, three_d) in runs.items():
            batched[name].append(batched_rate(scenario, args.encounters, args.steps, round_index, three_d))
        single.append(single_env_rate("daa/HeadOn-v0", args.single_steps, round_index))
    median = {name: statistics.median(wall for wall, _ in rates) for name, rates in batched.items()}
    per_cpu_s = statistics.median(cpu for _, cpu in batched["head-on-3d"])
    single_median = statistics.median(single)
    print(json.dumps({
        "benchmark": "sim_throughput",
        "encounters": args.encounters,
        "rounds": args.rounds,
        "batched_head_on_steps_per_s": median["head-on"],
        "batched_random_3_intruders_steps_per_s": median["random"],
        "batched_head_on_3d_steps_per_s": median["head-on-3d"],
        "batched_random_3_intruders_3d_steps_per_s": median["random-3d"],
        "batched_head_on_3d_steps_per_cpu_s": per_cpu_s,
        "ratio_3d_to_2d_head_on": median["head-on-3d"] / median["head-on"],
        "single_env_steps_per_s": single_median,
        "ratio_batched_to_single": median["head-on"] / single_median,
        "targets": {"batched_steps_per_s": 20e6, "batched_3d_head_on_steps_per_s": 50e6, "ratio": 100},
        "target": ">= 50 M encounter-steps/s, batched 3-D head-on",
        "target_met": median["head-on-3d"] >= 50e6,
        "note": "wall clock on a shared machine: compare load_average with cpu_count. "
        "batched_head_on_3d_steps_per_cpu_s: per CPU second of every thread, one core's rate",
        "load_average": os.getloadavg(),
        "machine": machine_info(),
    }, indent=2))  # fmt: skip


if __name__ == "__main__":
    main()
