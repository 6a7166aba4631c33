"""The protected-volume targets measured side by side: one ``daa-eval --compare`` run per row group.

For ``nmac`` and ``f3442``: 3-D random encounters (``random-3d``: 1-3 intruders at 5-90 m/s, a
third climbing or descending, conflicts inside the volume, 30 s recovery) flown by straight,
geometric, oracle and the shipped policy for the volume, on the policy's action set (heading
changes and climb/descend at 2.5 m/s, floor 10 m, ceiling 120 m); where no policy is shipped for
the volume, the same without the policy row (``--vertical 2.5``). Optionally
(``--heading-encounters N``) straight, geometric and oracle with heading changes only, and
(``--teacher-encounters N``) the oracle against the policies' teacher (``oracle-teacher``), and
(``--candidate DIR``) another policy for the volume flown beside the shipped one on the same
encounters, its targets checked alike. For ``paper``, the paper's two scenarios with their shipped
policies.

Usage: ``python bench/protection_targets.py [--encounters N] [--paper-encounters N]
[--heading-encounters N] [--teacher-encounters N] [--volumes nmac,f3442] [--candidate DIR]
[--out FILE]``; prints one JSON object (figures, target checks, machine) and writes it to ``--out``.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from bench._machine import machine_info  # noqa: E402
from daa_service.cli import POLICY_FOR_PROTECTION  # noqa: E402
from sim.eval_cli import POLICY_PREFIX as CANDIDATE_PREFIX  # noqa: E402

KEYS = (
    "nmac_rate",
    "nmac_rate_ci95",
    "violation_rate",
    "violation_rate_ci95",
    "collision_rate",
    "mean_path_stretch",
    "back_on_course_rate",
    "altitude_limit_crossings",
    "cpa_horizontal_m",
    "cpa_vertical_m",
    "seconds",
)


def daa_eval(*args: str) -> dict:
    """One ``daa-eval --json`` run in a child process; its JSON object."""
    command = [sys.executable, "-m", "sim.eval_cli", *args, "--json"]
    done = subprocess.run(command, cwd=ROOT, capture_output=True, text=True, check=False, timeout=7200)
    if done.returncode != 0:
        raise SystemExit(f"daa-eval {' '.join(args)} failed: {done.stderr.strip()}")
    return json.loads(done.stdout)


def _figures(run: dict) -> dict:
    return {name: {key: report[key] for key in KEYS} for name, report in run["controllers"].items()}


def volume_rows(
    volume: str, encounters: int, heading_encounters: int, teacher_encounters: int, candidate: Path | None
) -> dict:
    shipped = POLICY_FOR_PROTECTION.get(volume, ())
    policy = next((ROOT / "policies" / name for name in shipped if (ROOT / "policies" / name).is_dir()), None)
    common = ["--scenario", "random-3d", "--protection", volume, "--seed", "0"]
    if candidate is not None and policy is None:
        raise SystemExit(f"--candidate {candidate}: no shipped policy for {volume} to fly it beside")
    if policy is not None:
        beside = f",{CANDIDATE_PREFIX}{candidate}" if candidate else ""
        compared = "straight,geometric,oracle,policy" + beside
        flown = ["--compare", compared, "--policy", str(policy)]
    else:
        flown = ["--compare", "straight,geometric,oracle", "--vertical", "2.5"]
    run = daa_eval(*common, "--encounters", str(encounters), *flown)
    rows = {"policy": str(policy.relative_to(ROOT)) if policy else None, "policy_actions": _figures(run)}
    if candidate is not None:
        rows["candidate"] = str(candidate)
    if heading_encounters:
        flat = daa_eval(
            *common, "--encounters", str(heading_encounters), "--compare", "straight,geometric,oracle"
        )
        rows["heading_actions"] = _figures(flat)
    if teacher_encounters:
        pair = ["--compare", "oracle,oracle-teacher", "--vertical", "2.5"]
        teacher = daa_eval(*common, "--encounters", str(teacher_encounters), *pair)
        rows["teacher"] = _figures(teacher)
    return rows


def _checks(volume: str, rows: dict, row: str = "policy") -> dict:
    """The issue's targets for this volume, each True/False, for the policy of ``row``."""
    table = rows["policy_actions"]
    crossed = all(report["altitude_limit_crossings"] == 0 for report in table.values())
    if row not in table:
        return {"policy_shipped": False, "altitude_limits_never_crossed": crossed}
    policy, oracle, geometric = table[row], table["oracle"], table["geometric"]
    checks = {
        "policy_nmac_within_oracle_plus_0.2pp": policy["nmac_rate"] <= oracle["nmac_rate"] + 0.002,
        "policy_nmac_at_most_half_geometric": policy["nmac_rate"] <= 0.5 * geometric["nmac_rate"],
        "policy_path_stretch_at_most_geometric": policy["mean_path_stretch"]
        <= geometric["mean_path_stretch"],
        "policy_back_on_course_95pct": policy["back_on_course_rate"] >= 0.95,
        "altitude_limits_never_crossed": crossed,
    }
    if volume == "f3442":
        checks["policy_lowc_at_most_half_geometric"] = (
            policy["violation_rate"] <= 0.5 * geometric["violation_rate"]
        )
    return checks


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--encounters", type=int, default=10_000, help="random-3d encounters per volume")
    parser.add_argument(
        "--paper-encounters", type=int, default=10_000, help="encounters per paper scenario (0: none)"
    )
    parser.add_argument("--volumes", default="nmac,f3442", help="comma-separated volumes")
    parser.add_argument("--heading-encounters", type=int, default=0, help="heading-only rows (0: none)")
    parser.add_argument("--teacher-encounters", type=int, default=0, help="oracle vs teacher rows (0: none)")
    parser.add_argument(
        "--candidate", type=Path, help="a policy directory flown beside the shipped policy (one volume)"
    )
    parser.add_argument("--out", type=Path, help="also write the JSON here")
    args = parser.parse_args()
    began = time.perf_counter()
    result: dict = {"benchmark": "protection_targets", "encounters": args.encounters, "volumes": {}}
    volumes = args.volumes.split(",")
    if args.candidate is not None and len(volumes) != 1:
        raise SystemExit("--candidate is a policy for one volume: give one --volumes")
    candidate = args.candidate.resolve() if args.candidate is not None else None
    for volume in volumes:
        counts = args.encounters, args.heading_encounters, args.teacher_encounters
        rows = volume_rows(volume, *counts, candidate)
        rows["targets"] = _checks(volume, rows)
        if "candidate" in rows:
            rows["candidate_targets"] = _checks(volume, rows, f"{CANDIDATE_PREFIX}{candidate}")
        result["volumes"][volume] = rows
    paper = {}
    scenarios = ("head-on", "head-on-crossing") if args.paper_encounters else ()
    for scenario in scenarios:
        run = daa_eval(
            "--scenario", scenario, "--protection", "paper", "--encounters", str(args.paper_encounters),
            "--seed", "0", "--policy", str(ROOT / "policies" / scenario),
        )  # fmt: skip
        paper[scenario] = {"collisions": run["collisions"], "nmac_rate": run["nmac_rate"]}
    result["paper"] = paper
    if paper:
        result["paper_target_zero_collisions"] = all(row["collisions"] == 0 for row in paper.values())
    result["wall_seconds"] = round(time.perf_counter() - began, 1)
    result["machine"] = machine_info()
    text = json.dumps(result, indent=2)
    print(text)
    if args.out is not None:
        args.out.write_text(text + "\n")


if __name__ == "__main__":
    main()
