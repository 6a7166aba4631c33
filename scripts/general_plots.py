"""Encounter plots of a policy (default policies/general) for the README: docs/img/general-*.png.

Each panel flies one encounter with the policy until it is resolved, then ``recovery_s`` more
seconds (as ``daa-eval`` measures the return to course). Usage:
``python scripts/general_plots.py [--policy DIR] [--out docs/img] [--seed 3]``.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np
import torch
from matplotlib.figure import Figure

from daa_service.policy import load_policy
from sim.controllers import PolicyController
from sim.plots import draw_tracks
from sim.scenarios import Encounters, Scenario, make_scenario
from sim.simulator import EncounterSimulator


def fly(controller: PolicyController, scenario: Scenario, encounters: Encounters, recovery_s: float):
    """Tracks (T+1, N, 1+K, 2) of ``encounters``; each slot flies on ``recovery_s`` after resolution."""
    sim = EncounterSimulator(scenario, len(encounters))
    sim.load(encounters)
    controller.reset(sim)
    resolved_at = np.full(len(encounters), -1)
    recovery = math.ceil(recovery_s / scenario.dt_s)
    tracks = [_positions(sim)]
    finished = np.zeros(len(encounters), dtype=bool)
    while not finished.all():
        result = sim.step(controller.act(sim))
        resolved_at[result.success & (resolved_at < 0)] = sim.steps[result.success & (resolved_at < 0)]
        resolved = resolved_at >= 0
        finished |= result.collision | result.truncated | (resolved & (sim.steps - resolved_at >= recovery))
        sim.done[resolved & ~finished] = False
        tracks.append(_positions(sim))
    return np.stack(tracks), sim


def _positions(sim: EncounterSimulator) -> np.ndarray:
    picture = sim.picture()
    return np.concatenate([picture.own_position[:, None], picture.intruder_position], axis=1)


def panel(ax, scenario: Scenario, tracks: np.ndarray, present: np.ndarray, steps: int, title: str) -> None:
    """One encounter's tracks (until its own last step), zoomed on the aircraft rather than the area."""
    own, intruders = tracks[: steps + 1, 0], tracks[: steps + 1, 1:][:, present]
    draw_tracks(ax, scenario, own, intruders, title)
    points = np.concatenate([own, intruders.reshape(-1, 2)])
    low, high = points.min(axis=0) - 100.0, points.max(axis=0) + 100.0
    ax.set_xlim(low[0], high[0])
    ax.set_ylim(low[1], high[1])


def panels(controller: PolicyController, scenario: Scenario, encounters: Encounters, recovery_s: float):
    """``(scenario, tracks, present, steps, outcome)`` of each encounter flown by ``controller``."""
    tracks, sim = fly(controller, scenario, encounters, recovery_s)
    outcome = np.where(sim.min_separation_m < scenario.collision_distance_m, "collision", "avoided")
    return [
        (scenario, tracks[:, i], sim.present[i], int(sim.steps[i]), str(outcome[i]))
        for i in range(len(encounters))
    ]


def save(path: Path, titled_panels: list) -> None:
    fig = Figure(figsize=(5 * len(titled_panels), 5), dpi=100)
    for j, (title, (scenario, tracks, present, steps, outcome)) in enumerate(titled_panels):
        panel(
            fig.add_subplot(1, len(titled_panels), j + 1),
            scenario,
            tracks,
            present,
            steps,
            f"{title}: {outcome}",
        )
    fig.tight_layout()
    fig.savefig(path)
    print(path)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--policy", default="policies/general")
    parser.add_argument("--out", default="docs/img")
    parser.add_argument("--seed", type=int, default=3)
    parser.add_argument("--recovery-s", type=float, default=30.0)
    args = parser.parse_args()
    torch.set_num_threads(1)
    controller = PolicyController(load_policy(args.policy))
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(args.seed)

    random = make_scenario("random")
    sample = random.sample(rng, 200)
    count = sample.present.sum(axis=1)
    chosen = [int(np.nonzero(count == k)[0][0]) for k in (1, 2, 3)]
    flown = panels(controller, random, sample.take(np.array(chosen)), args.recovery_s)
    save(
        out / "general-random.png",
        [(f"random, {k} intruder(s)", p) for k, p in zip((1, 2, 3), flown, strict=True)],
    )

    paper = []
    for name in ("head-on", "head-on-crossing"):
        scenario = make_scenario(name)
        paper.append((name, panels(controller, scenario, scenario.sample(rng, 1), args.recovery_s)[0]))
    save(out / "general-paper.png", paper)


if __name__ == "__main__":
    main()
