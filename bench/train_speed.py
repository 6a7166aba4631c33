"""Wall clock of the paper's training protocol on head-on (200 episodes × 20 simulations).

Trains with the default :class:`~sim.train.TrainConfig` (the paper's protocol) and reports the
training wall clock, encounter-steps per second during training (every live encounter stepped
counts one), gradient updates, and the machine. Nothing is written to disk. Target: under 60 s.
Usage: ``python bench/train_speed.py [--scenario head-on] [--episodes 200] [--seed 0]``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from bench._machine import machine_info
from sim.train import build_config, train


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="head-on")
    parser.add_argument("--episodes", type=int, default=200)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    config = build_config(scenario=args.scenario, episodes=args.episodes, seed=args.seed, eval_encounters=0)
    began = time.perf_counter()
    result = train(config)
    wall = time.perf_counter() - began
    print(
        json.dumps(
            {
                "benchmark": "train_speed",
                "scenario": args.scenario,
                "episodes": config.episodes,
                "simulations_per_episode": config.simulations_per_episode,
                "wall_clock_s": round(wall, 2),
                "training_loop_s": round(result.seconds, 2),
                "env_steps": result.env_steps,
                "env_steps_per_s": round(result.env_steps / result.seconds, 1),
                "simulator_steps": sum(m.steps for m in result.metrics),
                "gradient_updates": result.gradient_updates,
                "target_s": 60.0,
                "under_target": wall < 60.0,
                "final_success_rate_10": sum(m.success_rate for m in result.metrics[-10:]) / 10,
                "machine": machine_info(),
            },
            indent=2,
        )
    )


if __name__ == "__main__":
    main()
