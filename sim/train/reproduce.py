"""Reproduce the paper's convergence table: the paper protocol, 5 seeds, both scenarios.

``python -m sim.train.reproduce [--seeds 0 1 2 3 4] [--out runs/reproduce]`` trains each
(scenario, seed) with the default :class:`~sim.train.TrainConfig` (the paper's protocol), then
prints a Markdown table of the convergence episode (:func:`~sim.train.report.convergence_episode`)
next to the paper's, with the greedy policy's collisions on ``--eval-encounters`` encounters.
Each run's directory (metrics, plots, policy) is kept under ``--out``; ``table.md`` and
``results.json`` summarise them. ``--config`` trains with a TOML config instead of the defaults.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
from pathlib import Path
from typing import Any

from tqdm import tqdm

from sim.train.config import ConfigError, build_config, read_toml
from sim.train.run import run

PAPER_CONVERGENCE = {"head-on": 30, "head-on-crossing": 80}


def reproduce(
    seeds: list[int], out: Path, evaluations: int, base: dict[str, Any] | None = None
) -> list[dict[str, Any]]:
    """Train every (scenario, seed); one result row each."""
    rows = []
    jobs = [(scenario, seed) for scenario in PAPER_CONVERGENCE for seed in seeds]
    for scenario, seed in tqdm(jobs, desc="reproduce", unit="run"):
        run_dir = out / f"{scenario}-seed{seed}"
        config = build_config(base, scenario=scenario, seed=seed, out=run_dir, eval_encounters=evaluations)
        report = run(config)
        summary, evaluation = report["summary"], report["evaluation"]
        rows.append(
            {
                "scenario": scenario,
                "seed": seed,
                "convergence_episode": summary["convergence_episode"],
                "seconds": summary["seconds"],
                "final_success_rate_10": summary["final_success_rate_10"],
                "eval_encounters": evaluation.get("encounters", 0),
                "eval_collisions": evaluation.get("collisions"),
            }
        )
    return rows


def table(rows: list[dict[str, Any]]) -> str:
    """Markdown: one line per scenario, the seeds' convergence episodes and the paper's."""
    lines = [
        "| scenario | paper | convergence episode per seed | median | greedy collisions per seed |",
        "| --- | --- | --- | --- | --- |",
    ]
    for scenario, paper in PAPER_CONVERGENCE.items():
        mine = [r for r in rows if r["scenario"] == scenario]
        episodes = [r["convergence_episode"] for r in mine]
        converged = [e for e in episodes if e is not None]
        median = f"{statistics.median(converged):g}" if len(converged) == len(episodes) else "n/a"
        shown = ", ".join("never" if e is None else str(e) for e in episodes)
        collisions = ", ".join(f"{r['eval_collisions']}/{r['eval_encounters']}" for r in mine)
        lines.append(f"| {scenario} | ~{paper} | {shown} | {median} | {collisions} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m sim.train.reproduce", description=__doc__.split("\n")[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    parser.add_argument("--out", type=Path, default=Path("runs/reproduce"))
    parser.add_argument("--eval-encounters", type=int, default=1000)
    parser.add_argument("--config", help="TOML config to train with instead of the paper defaults.")
    args = parser.parse_args(argv)
    try:
        base = read_toml(args.config) if args.config else None
        build_config(base)
    except ConfigError as error:
        print(f"reproduce: {error}", file=sys.stderr)
        return 2
    rows = reproduce(args.seeds, args.out, args.eval_encounters, base)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "results.json").write_text(json.dumps(rows, indent=2) + "\n")
    markdown = table(rows)
    (args.out / "table.md").write_text(markdown + "\n")
    print(markdown)
    return 0


if __name__ == "__main__":
    sys.exit(main())
