"""Encounter-model Monte Carlo: throughput against Ray workers, and the safety targets.

    python bench/encounter_model.py --throughput 4000 --targets 100000 --out bench/encounter_model.json

**Throughput** (``--throughput N``): the same run of N ``fwse`` encounters (``nmac`` volume, ADS-B
sensor, controllers straight, ap-avoidance, geometric) single-process, then on a local Ray with 1
and 2 workers. ``seconds`` is wall time from starting Ray to the table (Ray's start, its workers
starting, importing and loading included); ``steady_seconds`` the same run again on the same
workers (what a long run sees); ``encounters_per_s`` = N × controllers / wall seconds, and
``identical`` says whether both tables equal the single-process one. The single-process run is
timed before and after the Ray runs; speedups are against the mean of the two. The policy controller's own
speed, ``policy_encounters_per_s``, is N / its flying seconds in the single-process run (1 thread:
per core).

**Targets** (``--targets N``): N encounters for each model (fwse, rotorcraft) and volume (nmac,
f3442), every controller, and the issue's checks: policy risk ratio ≤ 0.05 and ≤ half of
AP_Avoidance's; loss-of-well-clear ratio ≤ half of AP_Avoidance's; alert rate no higher than
AP_Avoidance's. Runs are long: start it under ``nice -n 10``. Prints (and writes) one JSON object.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import sys
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from bench._machine import machine_info
from daa_service.core.protection import NMAC, PRESETS
from sim.encounter_model.distributed import RayUnavailable, ray_session, run_blocks_on_ray
from sim.encounter_model.run import BlockFlyer, ModelRun, combine, run_blocks_here

ROOT = Path(__file__).resolve().parent.parent
POLICY = ROOT / "policies" / "general"
THROUGHPUT_CONTROLLERS = ("straight", "ap-avoidance", "geometric")
TARGET_CONTROLLERS = ("straight", "ap-avoidance", "geometric", "oracle", "policy")


def _cpu_s() -> float:
    own = resource.getrusage(resource.RUSAGE_SELF)
    children = resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + children.ru_utime + children.ru_stime


def _timed(run: ModelRun, flyer: BlockFlyer, on_ray: bool = False) -> tuple[float, list[dict]]:
    """Wall seconds of ``run`` here (or on the Ray this process runs), and its table."""
    began = time.perf_counter()
    results = run_blocks_on_ray(run, flyer) if on_ray else run_blocks_here(run, flyer)
    _, figures = combine(run, results)
    return time.perf_counter() - began, [f.model_dump(exclude={"seconds"}) for f in figures]


def throughput(encounters: int, workers: list[int], block_size: int) -> dict:
    run = ModelRun(
        model="fwse", encounters=encounters, seed=0, block_size=block_size, controllers=THROUGHPUT_CONTROLLERS
    )
    flyer = BlockFlyer(NMAC, PRESETS["f3442"], NMAC)
    # Warm-up (model tables, compiled kernels) so the single-process figure is not charged for it.
    run_blocks_here(run.model_copy(update={"encounters": 50, "block_size": 50}), flyer)
    single_s, reference = _timed(run, flyer)
    rows = [{"workers": "single process", "seconds": single_s, "identical": True}]
    for n in workers:
        try:
            began = time.perf_counter()
            with ray_session(workers=n):
                start_s = time.perf_counter() - began
                first_s, first = _timed(run, flyer, on_ray=True)  # workers start, import, load
                steady_s, steady = _timed(run, flyer, on_ray=True)  # the same workers again
        except RayUnavailable as error:
            rows.append({"workers": n, "error": str(error)})
            continue
        rows.append(
            {
                "workers": n,
                "ray_start_seconds": start_s,
                "seconds": start_s + first_s,
                "steady_seconds": steady_s,
                "identical": first == reference and steady == reference,
            }
        )
    # The single-process run again: the machine's other load drifts, so the ratios use the mean of both.
    again_s, again = _timed(run, flyer)
    rows.append({"workers": "single process, again", "seconds": again_s, "identical": again == reference})
    single_s = 0.5 * (single_s + again_s)
    work = encounters * len(THROUGHPUT_CONTROLLERS)
    for row in rows:
        for key, prefix in (("seconds", ""), ("steady_seconds", "steady_")):
            if key in row:
                row[f"{prefix}encounters_per_s"] = work / row[key]
                row[f"{prefix}speedup_vs_single"] = single_s / row[key]
    policy_run = ModelRun(
        model="fwse", encounters=min(encounters, 2000), seed=0, block_size=block_size,
        controllers=("policy",), policy=str(POLICY),
    )  # fmt: skip
    results = run_blocks_here(policy_run, flyer)
    policy_s = sum(r.seconds["policy"] for r in results)
    return {
        "encounters": encounters,
        "block_size": block_size,
        "controllers": list(THROUGHPUT_CONTROLLERS),
        "rows": rows,
        "policy": str(POLICY.relative_to(ROOT)),
        "policy_encounters": policy_run.encounters,
        "policy_encounters_per_s": policy_run.encounters / policy_s,
        "encounter_seconds": policy_run.pairing.duration_s,
    }


def targets(encounters: int, workers: int | None, block_size: int) -> list[dict]:
    out = []
    for model in ("fwse", "rotorcraft"):
        for volume in ("nmac", "f3442"):
            run = ModelRun(
                model=model, encounters=encounters, seed=0, block_size=block_size,
                controllers=TARGET_CONTROLLERS, policy=str(POLICY),
            )  # fmt: skip
            flyer = BlockFlyer(PRESETS[volume], PRESETS["f3442"], NMAC)
            began, cpu = time.perf_counter(), _cpu_s()
            results = (
                run_blocks_on_ray(run, flyer, workers=workers) if workers else run_blocks_here(run, flyer)
            )
            _, figures = combine(run, results)
            by_name = {f.controller: f for f in figures}
            policy, baseline = by_name["policy"], by_name["ap-avoidance"]
            rr, base_rr = policy.risk_ratio, baseline.risk_ratio
            lowc, base_lowc = policy.lowc_ratio, baseline.lowc_ratio
            checks = {
                "policy_risk_ratio_le_0.05": rr is not None and rr <= 0.05,
                "policy_risk_ratio_le_half_ap_avoidance": None
                if rr is None or base_rr is None
                else rr <= 0.5 * base_rr,
                "policy_lowc_ratio_le_half_ap_avoidance": None
                if lowc is None or base_lowc is None
                else lowc <= 0.5 * base_lowc,
                "policy_alert_rate_le_ap_avoidance": policy.alert_rate <= baseline.alert_rate,
            }
            out.append(
                {
                    "model": model,
                    "protection": volume,
                    "encounters": encounters,
                    "seconds": time.perf_counter() - began,
                    "cpu_seconds": _cpu_s() - cpu,
                    "controllers": {f.controller: f.model_dump() for f in figures},
                    "checks": checks,
                }
            )
            print(json.dumps(out[-1]["checks"] | {"model": model, "protection": volume}), file=sys.stderr)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--throughput", type=int, default=2000, help="Encounters of the throughput run (0: skip)."
    )
    parser.add_argument("--workers", default="1,2", help="Ray worker counts of the throughput run.")
    parser.add_argument("--targets", type=int, default=0, help="Encounters per model and volume (0: skip).")
    parser.add_argument("--target-workers", type=int, help="Run the targets on a local Ray with this many.")
    parser.add_argument("--block-size", type=int, default=1000)
    parser.add_argument("--out", type=Path, help="Also write the JSON here.")
    args = parser.parse_args()
    report: dict = {"machine": machine_info(), "load_average_at_start": os.getloadavg()}
    if args.throughput:
        workers = [int(w) for w in args.workers.split(",") if w]
        report["throughput"] = throughput(args.throughput, workers, args.block_size)
    if args.targets:
        report["targets"] = targets(args.targets, args.target_workers, args.block_size)
    report["load_average_at_end"] = os.getloadavg()
    text = json.dumps(report, indent=1)
    if args.out is not None:
        args.out.write_text(text)
    print(text)


if __name__ == "__main__":
    main()
