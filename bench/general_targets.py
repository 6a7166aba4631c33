"""The general policies' targets, the imitation policy and its DQN measured side by side in one run.

The random scenario (1-3 intruders, 10,000 encounters of seed 0, 30 s recovery) flown by
straight, geometric, oracle, the default general policy (``policies/general``, DAgger) and its
DQN (``policies/general-dqfd``) on the same encounters: one ``daa-eval --compare`` run; then both
policies on each paper scenario (10,000 encounters of seed 0 each); then the decision latency of
both through the service (``bench/service_latency.py``'s measurement, the two policies alternated
so that the load falls on both alike). Each target is checked for each policy:

- collision rate ≤ the oracle's + 0.2 percentage points, and ≤ half the geometric controller's;
- mean path stretch ≤ the geometric controller's; back on course within 30 s ≥ 95 %;
- 0 collisions in each paper scenario;
- decision latency no worse than the imitation policy's: service-thread CPU p50 within 10 % of
  it (the spread of repeated measurements of one policy on this shared machine).

Usage: ``python bench/general_targets.py [--encounters N] [--paper-encounters N] [--decisions N]``;
prints one JSON object (figures, target checks, the better policy by the targets, more met
first, then fewer collisions; the default daa-service flies; machine).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from bench._machine import machine_info  # noqa: E402
from bench.protection_targets import daa_eval  # noqa: E402
from bench.service_latency import measure  # noqa: E402
from daa_service.cli import POLICY_PREFERENCE, configure_logging  # noqa: E402
from daa_service.policy import load_policy  # noqa: E402
from daa_service.settings import ServiceSettings  # noqa: E402

POLICIES = {"imitation": "policies/general", "dqn": "policies/general-dqfd"}
"""The two general policies: the default (DAgger) and the DQN trained from it."""
LATENCY_TOLERANCE = 1.10
"""DQN CPU p50 may exceed the imitation's by this factor: repeated runs of one policy spread as much."""


def compare(scenario: str, encounters: int, flown: str) -> dict[str, dict]:
    """``daa-eval --compare`` on ``encounters`` of seed 0, with the imitation policy as ``policy``;
    the reports by controller, the policies named ``imitation`` and ``dqn``."""
    with tempfile.TemporaryDirectory() as scratch:  # the comparison plot is not kept
        run = daa_eval(
            "--policy", POLICIES["imitation"], "--scenario", scenario, "--encounters", str(encounters),
            "--seed", "0", "--compare", flown, "--plot", str(Path(scratch) / "compare.png"),
        )  # fmt: skip
    names = {"policy": "imitation", f"policy:{POLICIES['dqn']}": "dqn"}
    return {names.get(name, name): report for name, report in run["controllers"].items()}


def random_rows(encounters: int) -> dict[str, dict]:
    """Baselines and both policies on the same random encounters, one run."""
    reports = compare("random", encounters, f"straight,geometric,oracle,policy,policy:{POLICIES['dqn']}")
    return {
        name: {
            "collisions": report["collisions"],
            "collision_rate": report["collision_rate"],
            "ci95_low": report["collision_rate_ci95"][0],
            "ci95_high": report["collision_rate_ci95"][1],
            "separation_p1_m": report["min_separation_m"]["p1"],
            "path_stretch": report["mean_path_stretch"],
            "back_on_course_rate": report["back_on_course_rate"],
            "manoeuvres": report["mean_manoeuvres"],
        }
        for name, report in reports.items()
    }


def paper_collisions(encounters: int) -> dict[str, dict[str, int]]:
    """Collisions of both policies in each paper scenario (one run each, the same encounters)."""
    rows = {}
    for scenario in ("head-on", "head-on-crossing"):
        reports = compare(scenario, encounters, f"policy,policy:{POLICIES['dqn']}")
        rows[scenario] = {name: reports[name]["collisions"] for name in POLICIES}
    return rows


def latency(decisions: int, rounds: int = 3) -> dict[str, dict[str, float]]:
    """Service-thread CPU p50 and p99 (ms) of each policy at 100 tracks, 3 of them threats (the policy
    decides), alternated ``rounds`` times; the median round of each."""
    torch.set_num_threads(1)
    configure_logging(ServiceSettings(log_level="error"))
    loaded = {name: load_policy(ROOT / path) for name, path in POLICIES.items()}
    runs: dict[str, list[dict]] = {name: [] for name in loaded}
    for round_ in range(rounds):
        for name, policy in loaded.items():
            runs[name].append(measure(policy, 100, decisions, round_, threats=3))
    middle = rounds // 2
    return {
        name: {
            "cpu_p50_ms": sorted(row["cpu_p50_ms"] for row in rows)[middle],
            "cpu_p99_ms": sorted(row["cpu_p99_ms"] for row in rows)[middle],
        }
        for name, rows in runs.items()
    }


def checks(random: dict, paper: dict, timing: dict) -> dict[str, dict[str, bool]]:
    """Each policy's targets, True/False."""
    oracle, geometric = random["oracle"], random["geometric"]
    result = {}
    for name in POLICIES:
        policy = random[name]
        rate = policy["collision_rate"]
        result[name] = {
            "collisions_within_oracle_plus_0.2pp": rate <= oracle["collision_rate"] + 0.002,
            "collisions_at_most_half_geometric": rate <= 0.5 * geometric["collision_rate"],
            "path_stretch_at_most_geometric": policy["path_stretch"] <= geometric["path_stretch"],
            "back_on_course_95pct": policy["back_on_course_rate"] >= 0.95,
            "paper_scenarios_zero_collisions": all(row[name] == 0 for row in paper.values()),
            "latency_no_worse_than_imitation": timing[name]["cpu_p50_ms"]
            <= LATENCY_TOLERANCE * timing["imitation"]["cpu_p50_ms"],
        }
    return result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--encounters", type=int, default=10_000, help="random encounters (seed 0)")
    parser.add_argument("--paper-encounters", type=int, default=10_000, help="encounters per paper scenario")
    parser.add_argument("--decisions", type=int, default=300, help="timed decisions per latency round")
    args = parser.parse_args()
    began = time.perf_counter()
    random = random_rows(args.encounters)
    paper = paper_collisions(args.paper_encounters)
    timing = latency(args.decisions)
    targets = checks(random, paper, timing)
    met = {name: all(verdicts.values()) for name, verdicts in targets.items()}
    better = max(POLICIES, key=lambda name: (sum(targets[name].values()), -random[name]["collisions"]))
    result = {
        "benchmark": "general_targets",
        "what": f"the general policies' targets: random scenario, {args.encounters:,} encounters of "
        f"seed 0; paper scenarios, {args.paper_encounters:,} each; latency at 100 tracks, 3 threats",
        "target": "every target met by the DQN (policies/general-dqfd)",
        "policies": POLICIES,
        "random": random,
        "paper_collisions": paper,
        "latency": timing,
        "targets": targets,
        "collision_rate_needed": random["oracle"]["collision_rate"] + 0.002,
        "targets_met": met,
        "better": POLICIES[better],
        "default": f"policies/{POLICY_PREFERENCE[0]}",
        "target_met": met["dqn"],
        "load_average": os.getloadavg(),
        "wall_seconds": round(time.perf_counter() - began, 1),
        "machine": machine_info(),
    }
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
