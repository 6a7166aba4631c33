"""Evaluation speed: encounters per second of each controller on 10,000 encounters (1 torch thread).

Each figure is wall-clock (``seconds``) next to the process's CPU time (``cpu_seconds``), since the
machine may be shared; every evaluation includes the default 30 s recovery flight.

The policy controller flies ``policies/head-on`` when it exists, otherwise a randomly initialised
Q-network of the paper's architecture (which rarely resolves, so it flies every encounter to the
step limit or out of the area: a pessimistic figure). Prints one JSON object.
"""

from __future__ import annotations

import json
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import torch

from bench._machine import machine_info
from daa_service.core.observation import RelativePositionSpec
from daa_service.policy import PolicyMetadata, load_policy, save_policy
from daa_service.policy.network import NetworkSpec, QNetwork
from sim.controllers import make_controller
from sim.evaluate import evaluate_outcomes, sample_encounters
from sim.scenarios import make_scenario

ROOT = Path(__file__).resolve().parent.parent
ENCOUNTERS = 10_000
SHIPPED = ROOT / "policies" / "head-on"


def _policy(directory: Path):
    if (SHIPPED / "policy.json").is_file():
        return load_policy(SHIPPED), str(SHIPPED.relative_to(ROOT))
    torch.manual_seed(0)
    spec = RelativePositionSpec(max_intruders=1)
    network = NetworkSpec(input_size=spec.size, output_size=5)
    metadata = PolicyMetadata(observation=spec, dt_s=1.0, network=network)
    return load_policy(
        save_policy(directory, QNetwork(network), metadata)
    ), "random-init (paper architecture)"


def main() -> None:
    torch.set_num_threads(1)
    results: dict[str, object] = {}
    with tempfile.TemporaryDirectory() as tmp:
        policy, policy_source = _policy(Path(tmp) / "policy")
        for scenario_name in ("head-on", "head-on-crossing", "random"):
            scenario = make_scenario(scenario_name)
            encounters = sample_encounters(scenario, ENCOUNTERS, seed=0)
            evaluate_outcomes(make_controller("straight"), scenario, encounters=encounters)  # warm up
            figures = {}
            for name in ("straight", "geometric", "oracle", "policy"):
                if name == "policy" and scenario_name != "head-on":
                    continue
                controller = make_controller(name, policy)
                began, cpu_began = time.perf_counter(), time.process_time()
                report, outcomes = evaluate_outcomes(controller, scenario, encounters=encounters)
                seconds = time.perf_counter() - began
                figures[name] = {
                    "seconds": round(seconds, 3),
                    "cpu_seconds": round(time.process_time() - cpu_began, 3),
                    "encounters_per_s": round(ENCOUNTERS / seconds),
                    "collision_rate": report.collision_rate,
                    "mean_steps": round(float(outcomes.steps.mean()), 2),
                }
            results[scenario_name] = figures
    print(
        json.dumps(
            {
                "benchmark": "eval_speed",
                "encounters": ENCOUNTERS,
                "recovery_s": 30.0,
                "policy": policy_source,
                "target": "policy on 10,000 head-on encounters in under 10 s",
                "results": results,
                "machine": machine_info(),
            },
            indent=2,
        )
    )


if __name__ == "__main__":
    main()
