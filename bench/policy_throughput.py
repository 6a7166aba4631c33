"""Policy-flown encounters per second on one core, and what bounds it.

The policies fly (1) encounter-model encounters (``fwse``, ``nmac`` volume, ADS-B sensor model,
90 s each, blocks of 1000 flown side by side) as two controllers: ``policy`` (the network decides
every second of every encounter) and ``service`` (as daa-service flies it: the network decides
only while a threat is HIGH), and (2) the ``random`` scenario's encounters (3 intruders, batched
evaluation with its 30 s recovery flight) as ``policy``. ``policies/general`` (the paper volume,
turns only) and ``policies/general-nmac`` (the NMAC volume, turns and climbs, the volume_state
observation with its 20 × 3 heading-and-climb bands) each. OpenBLAS and OpenMP run one thread, so
CPU seconds are one core's. Besides the rates: the CPU cost per decision of the observation and of
the network's forward pass, each on a batch of 1000 (the observation as the simulator builds it
and, for ``volume_state``, as the runtime's numpy definition does: ``runtime_observation_us``), the
decisions per encounter each controller asked for, and ``network_bound_encounters_per_s``, the rate
the forward pass alone would allow at one decision a second.
Each encounter-model rate is the median of ``--rounds`` flights of the run.
Usage: ``python bench/policy_throughput.py [--encounters N] [--rounds R]``.
"""

from __future__ import annotations

import os

os.environ["OPENBLAS_NUM_THREADS"] = "1"  # before numpy loads: one core
os.environ["OMP_NUM_THREADS"] = "1"

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from bench._machine import machine_info
from daa_service.core.protection import NMAC, PRESETS
from daa_service.policy import load_policy
from sim import controllers
from sim.controllers import make_controller
from sim.encounter_model.run import BlockFlyer, ModelRun, run_blocks_here
from sim.evaluate import evaluate_outcomes, sample_encounters
from sim.scenarios import make_scenario
from sim.separation import build_observation
from sim.simulator import EncounterSimulator

ROOT = Path(__file__).resolve().parent.parent
POLICIES = ("general", "general-nmac")
BLOCK = 1000
TARGET_PER_CORE = 2000


class _Counting:
    """The controllers' ``build_observation``, counting the rows it builds (one decision each)."""

    def __init__(self) -> None:
        self.decisions = 0

    def __call__(self, spec, picture):
        self.decisions += len(picture.present)
        return build_observation(spec, picture)


def encounter_model_rate(encounters: int, policy_dir: Path, controller: str, rounds: int) -> dict:
    """The run flown ``rounds`` times: the median CPU time (the load moves each round's)."""
    run = ModelRun(
        model="fwse", encounters=encounters, seed=0, block_size=BLOCK, controllers=(controller,),
        policy=str(policy_dir),
    )  # fmt: skip
    flyer = BlockFlyer(NMAC, PRESETS["f3442"], NMAC)
    run_blocks_here(run.model_copy(update={"encounters": 50, "block_size": 50}), flyer)  # compile, load
    counting = _Counting()
    controllers.build_observation = counting
    cpu_s, wall_s = [], []
    try:
        for _ in range(rounds):
            began = time.process_time()
            results = run_blocks_here(run, flyer)
            cpu_s.append(time.process_time() - began)
            wall_s.append(sum(r.seconds[controller] for r in results))
    finally:
        controllers.build_observation = build_observation
    return {
        "encounters": encounters,
        "rounds": rounds,
        "cpu_seconds": round(statistics.median(cpu_s), 2),
        "encounters_per_cpu_s": round(encounters / statistics.median(cpu_s), 1),
        "rounds_encounters_per_cpu_s": [round(encounters / s, 1) for s in cpu_s],
        "flying_wall_seconds": round(statistics.median(wall_s), 2),
        "decisions_per_encounter": round(counting.decisions / encounters / rounds, 2),
        "seconds_per_encounter": run.pairing.duration_s,
    }


def random_scenario_rate(encounters: int, policy) -> dict:
    scenario = make_scenario("random")
    sampled = sample_encounters(scenario, encounters, seed=0)
    controller = make_controller("policy", policy)
    evaluate_outcomes(controller, scenario, encounters=sample_encounters(scenario, 50, seed=1))  # warm up
    began = time.process_time()
    report, outcomes = evaluate_outcomes(controller, scenario, encounters=sampled)
    cpu_s = time.process_time() - began
    return {
        "encounters": encounters,
        "cpu_seconds": round(cpu_s, 2),
        "encounters_per_cpu_s": round(encounters / cpu_s, 1),
        "mean_steps": round(float(outcomes.steps.mean()), 2),
        "collision_rate": report.collision_rate,
    }


def per_decision_costs(policy, name: str) -> dict:
    """CPU µs per decision of the observation and of the forward pass, on a batch of ``BLOCK``."""
    scenario = make_scenario("random" if name == "general" else "random-3d")
    sim = EncounterSimulator(scenario, BLOCK, policy.actions)
    sim.load(sample_encounters(scenario, BLOCK, seed=2))
    picture = sim.picture()
    observation = policy.observation.build(picture)

    def cpu_us(call, repeats: int = 20) -> float:
        call()
        began = time.process_time()
        for _ in range(repeats):
            call()
        return (time.process_time() - began) / repeats / BLOCK * 1e6

    costs = {"observation_us": round(cpu_us(lambda: build_observation(policy.observation, picture)), 2)}
    if policy.observation.kind == "volume_state":  # the simulator's separations are compiled
        costs["runtime_observation_us"] = round(cpu_us(lambda: policy.observation.build(picture)), 2)
    return {
        **costs,
        "forward_us": round(cpu_us(lambda: policy.scores(observation)), 2),
        "intruders": int(picture.present.shape[1]),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--encounters", type=int, default=2000)
    parser.add_argument("--rounds", type=int, default=3, help="flights of each encounter-model run")
    args = parser.parse_args()
    rows = {}
    for name in POLICIES:
        directory = ROOT / "policies" / name
        policy = load_policy(directory)
        costs = per_decision_costs(policy, name)
        network = policy.metadata.network
        row = {
            "network": f"{network.input_size} -> {' -> '.join(map(str, network.hidden_layers))} -> "
            f"{network.output_size}",
            "observation": policy.metadata.observation.kind,
            **{f"{k}_per_decision_batch_1000": v for k, v in costs.items()},
            "network_bound_encounters_per_s": round(1e6 / (costs["forward_us"] * 90), 1),
        }
        for controller in ("policy", "service"):
            model = encounter_model_rate(args.encounters, directory, controller, args.rounds)
            row[f"fwse_{controller}"] = model
        if name == "general":
            row["random_scenario_policy"] = random_scenario_rate(args.encounters, policy)
        rows[name] = row
    served = rows["general-nmac"]["fwse_service"]["encounters_per_cpu_s"]
    print(
        json.dumps(
            {
                "benchmark": "policy_throughput",
                "what": "policy-flown encounters per CPU second (one core): the network every second "
                "(policy) and as daa-service consults it (service)",
                "policies": rows,
                "nmac_policy_as_the_service_flies_it_encounters_per_cpu_s": served,
                "target": f">= {TARGET_PER_CORE} policy encounters/s per core",
                "target_met": served >= TARGET_PER_CORE,
                "note": "CPU time of this process (one thread); the machine is shared: compare load_average "
                "with cpu_count. network_bound_encounters_per_s: the forward pass alone at 90 decisions. "
                "target_met judges policies/general-nmac flown as daa-service flies it",
                "load_average": os.getloadavg(),
                "machine": machine_info(),
            },
            indent=2,
        )
    )


if __name__ == "__main__":
    main()
