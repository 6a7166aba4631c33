"""Encounter-model Monte Carlo: whole commands single-process and on Ray, and the safety targets.

    python bench/encounter_model.py --throughput 3000 --targets 100000 --record

**Throughput** (``--throughput N``): one ``daa-eval`` command of N ``fwse`` encounters (``nmac``
volume, ADS-B sensor, controllers straight, ap-avoidance, geometric), timed as a whole process
(imports, Ray's start and stop included): single-process, ``--workers 2`` (this process flies
blocks while Ray starts) and ``--workers 2 --driver-idle``, then single-process again (the load
drifts: speedups are against the mean of both single runs); the tables must be identical. Then,
in this process, the same run on a Ray already running (``steady``: what a long run sees). From
them: each mode's fixed cost (whole-command seconds minus the work at the steady rate) and the
crossover, the run size from which ``--workers 2`` is 1.8× faster than one process.

**Alerting** (``--alerting N``): the service's HIGH threshold (time to the closest approach, its
distance in volume radii and the altitude difference at it in half-heights; the service's default
first) against the risk ratio, the loss-of-well-clear ratio and the alert rate it gives, on N
``fwse`` encounters per volume (``--volumes``) with its shipped policy, beside AP_Avoidance.

**Targets** (``--targets N``): N encounters per model (fwse, rotorcraft) and volume (nmac, f3442).
Controllers: straight, ap-avoidance, geometric (``--baselines``; the oracle with ``--oracle``),
and, for a volume that has a shipped policy (``policies/general-<volume>``), ``service`` (the
policy as daa-service flies it) and ``policy`` (the network every second; ``--policy-rows``);
``--models`` and ``--volumes`` choose parts.
Checks, per policy row: risk ratio (NMAC) ≤ 0.05 (the value, and the upper end of its 95 %
interval) and ≤ half of AP_Avoidance's, loss-of-well-clear ratio ≤ half of AP_Avoidance's, alert
rate no higher than AP_Avoidance's. One process, one thread (start it under ``nice -n 10``).

``--record`` merges the result into ``bench/results.json`` as ``encounter_model`` (the parts run,
and each model and volume run, replace theirs) and regenerates docs/benchmarks.md. Prints one
JSON object.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import numpy as np

from bench._machine import machine_info
from daa_service.core.protection import NMAC, PRESETS, alert_defaults
from scripts import bench_docs
from sim.controllers import ServiceController
from sim.encounter_model.distributed import RayUnavailable, ray_session, run_blocks_on_ray
from sim.encounter_model.flight import fly
from sim.encounter_model.run import (
    BlockFlyer,
    BlockResult,
    ModelRun,
    combine,
    load_run_policy,
    make_run_controller,
    run_blocks_here,
    sample_block,
)

ROOT = Path(__file__).resolve().parent.parent
RESULTS = ROOT / "bench" / "results.json"
THROUGHPUT_CONTROLLERS = ("straight", "ap-avoidance", "geometric")
SPEEDUP_TARGET = 1.8
DAA_EVAL = Path(sys.executable).with_name("daa-eval")


def _command(encounters: int, block_size: int, *extra: str) -> tuple[float, dict]:
    """Wall seconds of one whole ``daa-eval`` process, and its JSON without the timing."""
    args = [
        str(DAA_EVAL), "--encounter-model", "fwse", "--encounters", str(encounters), "--seed", "0",
        "--protection", "nmac", "--block-size", str(block_size),
        "--compare", ",".join(THROUGHPUT_CONTROLLERS),
        "--json", "--plot", str(Path(tempfile.gettempdir()) / f"bench-encounter-model-{os.getpid()}.png"),
        *extra,
    ]  # fmt: skip
    began = time.perf_counter()
    done = subprocess.run(args, capture_output=True, text=True, check=True, timeout=1800)
    seconds = time.perf_counter() - began
    table = json.loads(done.stdout)
    for figures in table["controllers"].values():
        figures.pop("seconds")
    return seconds, table


def throughput(encounters: int, block_size: int) -> dict:
    run = ModelRun(
        model="fwse", encounters=encounters, seed=0, block_size=block_size, controllers=THROUGHPUT_CONTROLLERS
    )
    flyer = BlockFlyer(NMAC, PRESETS["f3442"], NMAC)
    work = encounters * len(THROUGHPUT_CONTROLLERS)
    modes = (
        ("single process", ()),
        ("workers 2", ("--workers", "2")),
        ("workers 2, driver idle", ("--workers", "2", "--driver-idle")),
        ("single process, again", ()),
    )
    rows, tables = [], []
    for label, extra in modes:
        load = os.getloadavg()[0]
        seconds, table = _command(encounters, block_size, *extra)
        driver_blocks = table.pop("blocks_flown_here")
        tables.append(table)
        rows.append({"command": label, "seconds": seconds, "driver_blocks": driver_blocks, "load_1min": load})
    single_s = 0.5 * (rows[0]["seconds"] + rows[-1]["seconds"])
    for row in rows:
        row["encounters_per_s"] = work / row["seconds"]
        row["speedup_vs_single"] = single_s / row["seconds"]
    run_blocks_here(run.model_copy(update={"encounters": 50, "block_size": 50}), flyer)  # compile, load
    began = time.perf_counter()
    run_blocks_here(run, flyer)
    steady_single_s = time.perf_counter() - began
    steady: dict = {"single_process_seconds": steady_single_s}
    try:
        with ray_session(workers=2):
            run_blocks_on_ray(run, flyer, driver_flies=False)  # the workers start, import, load
            began = time.perf_counter()
            run_blocks_on_ray(run, flyer, driver_flies=False)
            steady["workers_2_seconds"] = time.perf_counter() - began
    except RayUnavailable as error:
        steady["error"] = str(error)
    result = {
        "encounters": encounters,
        "block_size": block_size,
        "controllers": list(THROUGHPUT_CONTROLLERS),
        "commands": rows,
        "identical_tables": all(t == tables[0] for t in tables),
        "steady": steady,
    }
    if "workers_2_seconds" in steady:
        single_rate, ray_rate = work / steady_single_s, work / steady["workers_2_seconds"]
        fixed_single = single_s - work / single_rate
        fixed_ray = min(r["seconds"] for r in rows[1:3]) - work / ray_rate
        steady["speedup"] = ray_rate / single_rate
        result["fixed_seconds"] = {"single_process": fixed_single, "workers_2": fixed_ray}
        denominator = 1 / single_rate - SPEEDUP_TARGET / ray_rate
        crossover = (SPEEDUP_TARGET * fixed_ray - fixed_single) / denominator if denominator > 0 else None
        result["crossover_encounters_for_1.8x"] = (
            None if crossover is None else max(0.0, crossover) / len(THROUGHPUT_CONTROLLERS)
        )
    whole = rows[1]["speedup_vs_single"]
    result["whole_command_speedup_workers_2"] = whole
    result["steady_speedup_workers_2"] = steady.get("speedup")
    result["target_met_whole_command"] = whole >= SPEEDUP_TARGET and result["identical_tables"]
    return result


def _shipped_policy(volume: str) -> Path | None:
    directory = ROOT / "policies" / f"general-{volume}"
    return directory if (directory / "policy.json").exists() else None


def _checks(row, baseline) -> dict:
    rr, base_rr = row.risk_ratio, baseline.risk_ratio
    lowc, base_lowc = row.lowc_ratio, baseline.lowc_ratio
    return {
        "risk_ratio_le_0.05": rr is not None and rr <= 0.05,
        "risk_ratio_ci_high_le_0.05": row.risk_ratio_ci[1] is not None and row.risk_ratio_ci[1] <= 0.05,
        "risk_ratio_le_half_ap_avoidance": None if rr is None or base_rr is None else rr <= 0.5 * base_rr,
        "lowc_ratio_le_half_ap_avoidance": None
        if lowc is None or base_lowc is None
        else lowc <= 0.5 * base_lowc,
        "alert_rate_le_ap_avoidance": row.alert_rate <= baseline.alert_rate,
    }


def targets(
    encounters: int,
    block_size: int,
    models: list[str],
    volumes: list[str],
    oracle: bool,
    policy_rows: list[str],
    baselines: list[str],
) -> dict:
    """Every model and volume's figures and checks, by ``"<model> <volume>"``."""
    out = {}
    for model in models:
        for volume in volumes:
            policy = _shipped_policy(volume)
            controllers = ["straight", *baselines] + (["oracle"] if oracle else [])
            controllers += list(policy_rows) if policy is not None else []
            run = ModelRun(
                model=model, encounters=encounters, seed=0, block_size=block_size,
                controllers=tuple(controllers), policy=None if policy is None else str(policy),
            )  # fmt: skip
            flyer = BlockFlyer(PRESETS[volume], PRESETS["f3442"], NMAC)
            began, cpu, load = time.perf_counter(), time.process_time(), os.getloadavg()[0]
            _, figures = combine(run, run_blocks_here(run, flyer))
            by_name = {f.controller: f for f in figures}
            entry = {
                "model": model,
                "protection": volume,
                "encounters": encounters,
                "policy": None if policy is None else str(policy.relative_to(ROOT)),
                "seconds": time.perf_counter() - began,
                "cpu_seconds": time.process_time() - cpu,
                "load_1min_start_end": [load, os.getloadavg()[0]],
                "controllers": {f.controller: _row(f) for f in figures},
            }
            if policy is not None:
                entry["checks"] = {
                    name: _checks(by_name[name], by_name["ap-avoidance"]) for name in policy_rows
                }
            out[f"{model} {volume}"] = entry
            print(
                json.dumps({"model": model, "protection": volume, **entry.get("checks", {})}), file=sys.stderr
            )
    return out


def _row(figures) -> dict:
    """The figures a table shows (every one is in the JSON of ``daa-eval --json``)."""
    keys = (
        "nmacs", "p_nmac", "p_nmac_ci", "risk_ratio", "risk_ratio_ci", "p_lowc", "lowc_ratio",
        "lowc_ratio_ci", "alert_rate", "nuisance_alert_rate", "alert_to_cpa_s_median", "seconds",
    )  # fmt: skip
    dumped = figures.model_dump()
    return {key: _interval(dumped[key]) if key.endswith("_ci") else dumped[key] for key in keys}


def _interval(bounds) -> str:
    return "[" + ", ".join("–" if b is None else f"{b:.4g}" for b in bounds) + "]"


ALERTING_GRID = {
    "nmac": ((30, 3, None), (30, 3, 2), (30, 2, 2), (25, 2, 2), (25, 2, 1.5), (25, 2, None), (20, 2, 2),
             (25, 1.5, 2), (25, 1.5, None), (30, 1.5, None), (25, 1.2, None)),
    "f3442": ((30, 3, None), (30, 3, 2), (30, 2, 2), (35, 1.5, 2), (30, 1.5, None), (25, 1.5, 2),
              (30, 1.2, 1), (30, 1, None), (30, 1, 1.2), (30, 1, 1), (20, 1, 1), (15, 1, None)),
}  # fmt: skip
"""HIGH thresholds of the alerting study per volume: time (s), miss distance (volume radii),
altitude difference at the closest approach (half-heights; None: no limit), each raised and kept
within it; the distance modifier stays the volume's default (3 radii) and the default threshold
is flown first."""


def alerting(encounters: int, block_size: int, volumes: list[str]) -> dict:
    """The service's HIGH threshold against its risk ratio, LoWC ratio and alert rate (fwse, shipped
    policy of each volume), beside AP_Avoidance."""
    study = {}
    for volume_name in volumes:
        volume = PRESETS[volume_name]
        default = alert_defaults(volume)
        vertical = default.high_vertical_m / volume.vertical_m
        keep = default.high_keep_vertical_m / volume.vertical_m
        kept = f", kept {keep:g} H" if keep != vertical else ""
        thresholds = {
            f"service HIGH {default.high_time_s:g} s, {default.high_distance_m / volume.horizontal_m:g} R, "
            f"{vertical:g} H{kept} (default)": (None, None, None)
        }
        for time_s, radii, half_heights in ALERTING_GRID[volume_name]:
            vertical_label = "no H" if half_heights is None else f"{half_heights:g} H"
            name = f"service HIGH {time_s:g} s, {radii:g} R, {vertical_label}"
            limit = math.inf if half_heights is None else half_heights * volume.vertical_m
            thresholds[name] = (float(time_s), radii * volume.horizontal_m, limit)
        run = ModelRun(
            model="fwse",
            encounters=encounters,
            seed=0,
            block_size=block_size,
            controllers=("straight", "ap-avoidance", *thresholds),
        )
        policy = _shipped_policy(volume_name)
        loaded = load_run_policy(str(policy))
        results = []
        for block in range(run.blocks):
            encounters_b = sample_block(run, block)
            controllers = {name: make_run_controller(name, None) for name in ("straight", "ap-avoidance")}
            for name, (time_s, distance_m, vertical_m) in thresholds.items():
                controllers[name] = ServiceController(
                    loaded, high_time_s=time_s, high_distance_m=distance_m, high_vertical_m=vertical_m
                )
            seed = np.random.SeedSequence([run.seed, block, 1])
            outcomes = {
                name: fly(c, encounters_b, volume, PRESETS["f3442"], NMAC, run.sensor, seed=seed)
                for name, c in controllers.items()
            }
            seconds = dict.fromkeys(outcomes, 0.0)
            results.append(BlockResult(block, encounters_b.weight, encounters_b.tca_s, outcomes, seconds))
        _, figures = combine(run, results)
        study[volume_name] = {
            "model": "fwse",
            "encounters": encounters,
            "policy": str(policy.relative_to(ROOT)),
            "controllers": {f.controller: _row(f) for f in figures},
        }
    return study


def record(report: dict) -> None:
    """Merge into bench/results.json as ``encounter_model`` and regenerate docs/benchmarks.md."""
    results = json.loads(RESULTS.read_text())
    entry = results.get("encounter_model", {})
    runs = entry.get("targets", {}) | report.pop("targets", {})
    if "alerting" in report:  # per volume: a volume run replaces its own study only
        entry["alerting"] = entry.get("alerting", {}) | report.pop("alerting")
    entry.update(report)
    if runs:
        entry["targets"] = dict(sorted(runs.items()))
    verdicts = [c for run in runs.values() for c in run.get("checks", {}).get("service", {}).values()]
    if "throughput" in entry:
        verdicts.append(entry["throughput"]["target_met_whole_command"])
    entry["target"] = (
        "service (the shipped policy as daa-service flies it): risk ratio <= 0.05 and <= half of "
        "AP_Avoidance's, LoWC ratio <= half of AP_Avoidance's, alert rate <= AP_Avoidance's; "
        "daa-eval --workers 2 >= 1.8x one process, identical tables"
    )
    entry["target_met"] = bool(verdicts) and all(v is True for v in verdicts)
    entry["benchmark"] = "encounter_model"
    entry["ran"] = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
    results["encounter_model"] = entry
    RESULTS.write_text(json.dumps(results, indent=2) + "\n")
    bench_docs.main([])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--throughput", type=int, default=2000, help="Encounters of the throughput run (0: skip)."
    )
    parser.add_argument("--targets", type=int, default=0, help="Encounters per model and volume (0: skip).")
    parser.add_argument("--models", default="fwse,rotorcraft", help="Encounter models of the targets.")
    parser.add_argument("--volumes", default="nmac,f3442", help="Protected volumes of the targets.")
    parser.add_argument("--alerting", type=int, default=0, help="Encounters of the alerting study (0: skip).")
    parser.add_argument("--baselines", default="ap-avoidance,geometric", help="Baselines beside straight.")
    parser.add_argument("--policy-rows", default="service,policy", help="How the targets fly the policy.")
    parser.add_argument("--oracle", action="store_true", help="Also fly the oracle in the targets.")
    parser.add_argument("--block-size", type=int, default=1000)
    parser.add_argument("--record", action="store_true", help="Merge into bench/results.json and the docs.")
    args = parser.parse_args()
    report: dict = {
        "what": "encounter-model runs: whole daa-eval commands single-process and on a local Ray; "
        "the safety targets",
        "machine": machine_info(),
        "load_average_at_start": os.getloadavg(),
    }
    if args.throughput:
        report["throughput"] = throughput(args.throughput, args.block_size)
    if args.alerting:
        report["alerting"] = alerting(args.alerting, args.block_size, args.volumes.split(","))
    if args.targets:
        models, volumes = args.models.split(","), args.volumes.split(",")
        rows = args.policy_rows.split(",")
        baselines = args.baselines.split(",")
        report["targets"] = targets(
            args.targets, args.block_size, models, volumes, args.oracle, rows, baselines
        )
    report["load_average_at_end"] = os.getloadavg()
    if args.record:
        record(report)
    print(json.dumps(report, indent=1))


if __name__ == "__main__":
    main()
