"""How often other policies choose the reference policy's greedy action, in the states it flies.

The reference flies ``--encounters`` encounters of the setup it was trained on (seed ``--seed``)
greedily to their end; every state it visits is scored by each candidate. Printed as JSON: the
states, the reference's score gap between its best and second-best action (percentiles), and per
candidate the share of states where its greedy action is the reference's, overall and where that
gap is below 1 (the reference's closest calls). Usage: ``python scripts/greedy_agreement.py
--reference policies/general-nmac CANDIDATE_DIR ...``.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from daa_service.policy import load_policy
from daa_service.policy.policy_file import PolicyError
from sim.separation import build_observation
from sim.simulator import EncounterSimulator
from sim.train import build_config


def reference_states(reference, encounters: int, seed: int) -> np.ndarray:
    """The observations (M, size) of every state the reference visits flying encounters of the
    setup it was trained on (its recorded training configuration)."""
    config = build_config(reference.metadata.training["config"])
    sim = EncounterSimulator(config.scenario, encounters, config.actions, config.reward, config.volume)
    sim.load(config.scenario.sample(np.random.default_rng(seed), encounters))
    states = []
    while not sim.done.all():
        live = np.flatnonzero(~sim.done)
        observation = build_observation(reference.observation, sim.picture().take(live))
        states.append(observation)
        action = np.full(encounters, config.actions.no_turn_index, dtype=np.int64)
        action[live] = reference.act(observation)
        sim.step(action)
    return np.concatenate(states)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("candidates", nargs="+", help="policy directories")
    parser.add_argument("--reference", required=True, help="the policy directory that flies")
    parser.add_argument("--encounters", type=int, default=300)
    parser.add_argument("--seed", type=int, default=99)
    args = parser.parse_args(argv)
    try:
        reference = load_policy(args.reference)
        candidates = {path: load_policy(path) for path in args.candidates}
    except PolicyError as error:
        print(f"greedy_agreement: {error}", file=sys.stderr)
        return 2
    states = reference_states(reference, args.encounters, args.seed)
    scores = reference.scores(states)
    ranked = np.sort(scores, axis=1)
    gap = ranked[:, -1] - ranked[:, -2]
    close = gap < 1.0
    chosen = scores.argmax(axis=1)
    report = {
        "reference": args.reference,
        "encounters": args.encounters,
        "seed": args.seed,
        "states": len(states),
        "gap_p10_p50_p90": np.percentile(gap, [10, 50, 90]).round(3).tolist(),
        "gap_below_1_share": round(float(close.mean()), 4),
        "agreement": {},
    }
    for path, candidate in candidates.items():
        agree = candidate.act(states) == chosen
        report["agreement"][path] = {
            "all": round(float(agree.mean()), 4),
            "gap_below_1": round(float(agree[close].mean()), 4),
        }
    print(json.dumps(report, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
