"""The 3-D policies' teacher at several clearances, on ``daa-eval``'s encounters.

The encounters are the first N of ``daa-eval --scenario random-3d --protection VOLUME --seed S
--encounters 10000`` (conflicts fitted to the volume), flown on the 3-D policies' action set
(``policies/general-<VOLUME>``'s) by ``oracle-teacher`` replanning at every step, once per
clearance (in volumes), and once more at the first clearance as the network sees the traffic: not
knowing where a climbing or descending intruder levels off (its level-off heights hidden from the
teacher's plans; the simulator still levels it off). Per row: the share of encounters that enter
the volume (for a well-clear volume, its losses), NMACs, back on course and height within the
recovery flight, path stretch.

Usage: ``python bench/teacher_clearance.py [--protection f3442] [--encounters N]
[--clearances 1.0,1.05,1.1]``; prints one JSON object with the machine.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from bench._machine import machine_info
from daa_service.core.protection import resolve_protection
from daa_service.policy import load_policy
from sim.controllers import Situation, TeacherOracle
from sim.evaluate import evaluate_outcomes, sample_encounters
from sim.scenarios import for_protection, make_scenario

POLICIES = Path(__file__).resolve().parent.parent / "policies"


class LevelOffBlindTeacher(TeacherOracle):
    """The teacher planning as if no intruder levelled off (what the observation shows)."""

    name = "oracle-teacher, blind to level-offs"

    def actions_for(self, situation: Situation) -> np.ndarray:
        hidden = np.full_like(situation.level_off_z, np.nan)
        return super().actions_for(dataclasses.replace(situation, level_off_z=hidden))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--protection", default="f3442")
    parser.add_argument("--encounters", type=int, default=2000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--clearances", default="1.0,1.05,1.1", help="in volumes, comma-separated")
    args = parser.parse_args()
    volume = resolve_protection(args.protection)
    scenario = for_protection(make_scenario("random-3d"), volume)
    encounters = sample_encounters(scenario, 10_000, args.seed).take(np.arange(args.encounters))
    actions = load_policy(POLICIES / f"general-{args.protection}").actions
    clearances = [float(c) for c in args.clearances.split(",")]
    teachers = [(f"clearance {c:g}", TeacherOracle(c)) for c in clearances]
    blind = LevelOffBlindTeacher(clearances[0])
    teachers.append((f"clearance {clearances[0]:g}, blind to level-offs", blind))
    rows = {}
    for label, teacher in teachers:
        begun = time.perf_counter()
        report, outcomes = evaluate_outcomes(
            teacher, scenario, encounters=encounters, actions=actions, protection=volume
        )
        rows[label] = {
            "violation_rate": report.violation_rate,
            "nmacs": int(outcomes.nmac.sum()),
            "back_on_course_rate": report.back_on_course_rate,
            "mean_path_stretch": round(report.mean_path_stretch, 4),
            "seconds": round(time.perf_counter() - begun, 1),
        }
    print(
        json.dumps(
            {
                "benchmark": "teacher_clearance",
                "protection": args.protection,
                "encounters": args.encounters,
                "seed": args.seed,
                "teachers": rows,
                "machine": machine_info(),
            },
            indent=2,
        )
    )


if __name__ == "__main__":
    main()
