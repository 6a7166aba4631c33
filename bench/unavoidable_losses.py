"""How many losses of a protected volume no controller could avoid, on ``daa-eval``'s encounters.

The encounters are ``daa-eval --scenario random-3d --protection VOLUME --seed S --encounters N``'s
(conflicts fitted to the volume), the ownship on the 3-D policies' action set (heading changes of
−10 … +10° per step, climb or descend at ``--climb`` m/s between 10 m and 120 m). Three shares:

``unavoidable``
    a strict lower bound on any controller's loss rate: at some step ``t`` every position the
    ownship can reach (any path at its speed, so within ``speed · t`` horizontally, whatever its
    turn rate; any height between the floor and ceiling within ``climb · t``) lies inside an
    intruder's volume (intruders fly straight and level off as the simulator moves them);
``no_clear_plan``
    no plan "hold one action for m steps, then fly straight" (the oracle's first search and the
    teacher's plans, exact minimum separations: :func:`sim.planning.hold_values`) keeps out of the
    volume from the start: what the teacher loses;
``reaches_within_s``
    an intruder reaches the volume's radius within 5, 10, 15, 20 s of the start if nobody turned.

Usage: ``python bench/unavoidable_losses.py [--protection f3442] [--encounters N] [--seed S]
[--climb M/S]``; prints one JSON object with the machine.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from bench._machine import machine_info
from daa_service.core.actions import ActionSet, VerticalActions
from daa_service.core.protection import resolve_protection
from sim.controllers import Situation, best_hold_separation
from sim.evaluate import sample_encounters
from sim.scenarios import Encounters, for_protection, make_scenario
from sim.simulator import EncounterSimulator

REACH_SECONDS = (5, 10, 15, 20)


def unavoidable(encounters: Encounters, volume, actions: ActionSet, climb_mps: float, steps: int, dt_s):
    """(n,) True where every position the ownship can reach is inside an intruder's volume at some step."""
    own, intruders, present = encounters.ownship, encounters.intruders, encounters.present
    speed = np.hypot(own[:, 1], own[:, 3])[:, None]
    own_z = encounters.own_vertical[:, 0][:, None]
    intruder_z0, intruder_vz = encounters.intruder_vertical[..., 0], encounters.intruder_vertical[..., 1]
    level = encounters.level_off_z
    floor, ceiling = actions.altitude_limits_m
    caught = np.zeros(len(own), dtype=bool)
    for step in range(steps + 1):
        t = step * dt_s
        x = intruders[..., 0] + t * intruders[..., 1] - own[:, None, 0]
        y = intruders[..., 2] + t * intruders[..., 3] - own[:, None, 2]
        z = intruder_z0 + t * intruder_vz
        z = np.where(np.isfinite(level) & ((z - level) * intruder_vz >= 0.0), level, z)
        lowest = np.maximum(floor, own_z - climb_mps * t)
        highest = np.minimum(ceiling, own_z + climb_mps * t)
        vertical = (np.abs(z - lowest) < volume.vertical_m) & (np.abs(z - highest) < volume.vertical_m)
        horizontal = np.hypot(x, y) + speed * t < volume.horizontal_m
        caught |= (present & horizontal & vertical).any(axis=1)
    return caught


def no_clear_plan(encounters: Encounters, scenario, volume, actions: ActionSet) -> np.ndarray:
    """(n,) True where no "hold, then straight" plan keeps out of the volume from the start."""
    sim = EncounterSimulator(scenario, len(encounters), actions, None, volume)
    sim.load(encounters)
    return best_hold_separation(Situation.of(sim)) < 1.0


def reach_times_s(encounters: Encounters, volume) -> np.ndarray:
    """(n,) seconds until the first intruder reaches the volume's radius if nobody turned (inf: never)."""
    relative = encounters.intruders - encounters.ownship[:, None, :]
    position, velocity = relative[..., [0, 2]], relative[..., [1, 3]]
    distance = np.hypot(position[..., 0], position[..., 1])
    closing = -(position * velocity).sum(axis=-1) / distance
    seconds = np.where(
        encounters.present & (closing > 0),
        (distance - volume.horizontal_m) / np.maximum(closing, 1e-9),
        np.inf,
    )
    return seconds.min(axis=1)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--protection", default="f3442")
    parser.add_argument("--encounters", type=int, default=10_000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--climb", type=float, default=2.5, help="climb and descent rate, m/s")
    args = parser.parse_args()
    began = time.perf_counter()
    volume = resolve_protection(args.protection)
    scenario = for_protection(make_scenario("random-3d"), volume)
    encounters = sample_encounters(scenario, args.encounters, args.seed)
    actions = ActionSet(
        heading_changes_deg=[-10.0, -5.0, 0.0, 5.0, 10.0],
        vertical=VerticalActions(speeds_mps=[-args.climb, 0.0, args.climb]),
    )
    forced = unavoidable(encounters, volume, actions, args.climb, scenario.max_steps, scenario.dt_s)
    unplanned = no_clear_plan(encounters, scenario, volume, actions)
    reach = reach_times_s(encounters, volume)
    result = {
        "benchmark": "unavoidable_losses",
        "command": " ".join(sys.argv[1:]),
        "protection": volume.name,
        "encounters": len(encounters),
        "seed": args.seed,
        "climb_mps": args.climb,
        "unavoidable": float(forced.mean()),
        "no_clear_plan": float(unplanned.mean()),
        "unavoidable_with_a_clear_plan": int((forced & ~unplanned).sum()),  # 0, or a bound is wrong
        "reaches_within_s": {
            str(s): {
                "share": float((reach < s).mean()),
                "of_them_no_clear_plan": float(unplanned[reach < s].mean()),
            }
            for s in REACH_SECONDS
        },
        "wall_seconds": round(time.perf_counter() - began, 1),
        "machine": machine_info(),
    }
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
