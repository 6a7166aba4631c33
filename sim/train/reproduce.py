"""Reproduce the paper's convergence table: the paper protocol, 5 seeds, both scenarios.

``python -m sim.train.reproduce [--seeds 0 1 2 3 4] [--out runs/reproduce]`` trains each
(scenario, seed) with the default :class:`~sim.train.TrainConfig` (the paper's protocol), then
prints a Markdown table of the episode at which the reward first reached, and the episode from
which it stayed at, the best level (:mod:`sim.train.report`) next to the paper's, with the greedy
policy's collisions on ``--eval-encounters`` encounters. ``--tabulate`` only re-reads the runs.
Each run's directory (metrics, plots, policy) is kept under ``--out``; ``table.md`` and
``results.json`` summarise them. ``--config FILE.toml`` and ``--set KEY=VALUE`` (as for
``daa-train``) change the protocol, e.g. ``--set epsilon_decay_episodes=15``.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

from tqdm import tqdm

from sim.simulator import RewardConfig
from sim.train.cli import set_pairs
from sim.train.config import ConfigError, build_config, read_toml
from sim.train.report import convergence_episode, first_reached_episode, read_metrics
from sim.train.run import run

PAPER_CONVERGENCE = {"head-on": 30, "head-on-crossing": 80}


def run_dir(out: Path, scenario: str, seed: int) -> Path:
    return out / f"{scenario}-seed{seed}"


def train_all(
    seeds: list[int], out: Path, evaluations: int, base: dict[str, Any] | None, overrides: dict[str, Any]
) -> None:
    """Train every (scenario, seed) into its run directory under ``out``."""
    jobs = [(scenario, seed) for scenario in PAPER_CONVERGENCE for seed in seeds]
    for scenario, seed in tqdm(jobs, desc="reproduce", unit="run"):
        directory = run_dir(out, scenario, seed)
        fixed = {"scenario": scenario, "seed": seed, "out": directory, "eval_encounters": evaluations}
        run(build_config(base, **{**overrides, **fixed}))


def result_row(directory: Path, scenario: str, seed: int) -> dict[str, Any]:
    """The figures of one finished run, from its metrics.csv and summary.json."""
    report = json.loads((directory / "summary.json").read_text())
    rewards = [row["avg_reward"] for row in read_metrics(directory / "metrics.csv")]
    reward = RewardConfig.model_validate(report["config"]["reward"])
    evaluation = report["evaluation"]
    return {
        "scenario": scenario,
        "seed": seed,
        "convergence_episode": convergence_episode(rewards, reward),
        "first_reached_episode": first_reached_episode(rewards, reward),
        "seconds": report["summary"]["seconds"],
        "final_success_rate_10": report["summary"]["final_success_rate_10"],
        "eval_encounters": evaluation.get("encounters", 0),
        "eval_collisions": evaluation.get("collisions"),
    }


def table(rows: list[dict[str, Any]]) -> str:
    """Markdown: one line per scenario, the seeds' convergence episodes and the paper's."""
    lines = [
        "| scenario | paper | reward first reached the bar, per seed (median) | "
        "stayed there from, per seed (median) | greedy collisions per seed |",
        "| --- | --- | --- | --- | --- |",
    ]
    for scenario, paper in PAPER_CONVERGENCE.items():
        mine = [r for r in rows if r["scenario"] == scenario]
        reached = _episodes(mine, "first_reached_episode")
        stays = _episodes(mine, "convergence_episode")
        collisions = ", ".join(f"{r['eval_collisions']}/{r['eval_encounters']}" for r in mine)
        lines.append(f"| {scenario} | ~{paper} | {reached} | {stays} | {collisions} |")
    return "\n".join(lines)


def _episodes(rows: list[dict[str, Any]], key: str) -> str:
    """``e1, e2, … (median m)``; a run that never got there counts as later than all (``never``)."""
    values = [r[key] for r in rows]
    shown = ", ".join("never" if v is None else str(v) for v in values)
    ranked = sorted(values, key=lambda v: math.inf if v is None else v)
    middle = ranked[(len(ranked) - 1) // 2]  # the (lower) median
    return f"{shown} (median {'never' if middle is None else middle})"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m sim.train.reproduce", description=__doc__.split("\n")[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    parser.add_argument("--out", type=Path, default=Path("runs/reproduce"))
    parser.add_argument("--eval-encounters", type=int, default=1000)
    parser.add_argument("--config", help="TOML config to train with instead of the paper defaults.")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="As for daa-train.")
    parser.add_argument("--tabulate", action="store_true", help="Only tabulate the runs already under --out.")
    args = parser.parse_args(argv)
    try:
        base = read_toml(args.config) if args.config else None
        overrides = set_pairs(args.set)
        build_config(base, **overrides)
    except ConfigError as error:
        print(f"reproduce: {error}", file=sys.stderr)
        return 2
    if not args.tabulate:
        train_all(args.seeds, args.out, args.eval_encounters, base, overrides)
    try:
        rows = [
            result_row(run_dir(args.out, scenario, seed), scenario, seed)
            for scenario in PAPER_CONVERGENCE
            for seed in args.seeds
        ]
    except FileNotFoundError as error:
        print(f"reproduce: a run is missing: {error.filename}", file=sys.stderr)
        return 2
    (args.out / "results.json").write_text(json.dumps(rows, indent=2) + "\n")
    markdown = table(rows)
    (args.out / "table.md").write_text(markdown + "\n")
    print(markdown)
    return 0


if __name__ == "__main__":
    sys.exit(main())
