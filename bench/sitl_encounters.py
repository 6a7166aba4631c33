"""ArduPilot SITL encounters in bulk: separation, hand-back, reaction time and loopback parity.

For each vehicle and geometry, ``--seeds`` encounters (seeds 0…N-1) are flown on ArduCopter /
ArduPlane 4.5.7 SITL with daa-service (default policy, the harness's default arguments), several
SITL instances side by side; the first ``--baseline-seeds`` of them are also flown unequipped to
show the encounters are real conflicts, and each equipped run gets a loopback twin (the same
encounter on daa-sim against the same service). Prints one JSON object: figures per vehicle and
geometry, the targets met or not, the machine; ``--out`` keeps every run's result.

    nice -n 10 .venv/bin/python bench/sitl_encounters.py --seeds 20 --parallel 3 --out bench/sitl_runs.json

Targets (the issue's): 0 losses of 50 m (and 0 NMACs); every hand-back back in AUTO within 2 s of
release and the next waypoint reached; p95 time from the first HIGH report (the engagement) to a
measurable track change ≤ 3 s for the copter.
"""

from __future__ import annotations

import argparse
import json
import shlex
import signal
import sys
import time
from concurrent.futures import ThreadPoolExecutor, as_completed
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from bench._machine import machine_info
from sim.sitl import processes
from sim.sitl.encounter import DEFAULT_SERVICE_ARGS, EncounterConfig, run_encounter, service_lag_s
from sim.sitl.geometry import GEOMETRIES
from sim.sitl.parity import fly_twin, parity

RESUME_TARGET_S = 2.0
REACTION_P95_TARGET_S = {"copter": 3.0}


def fly(config: EncounterConfig, twin: bool) -> dict:
    started = time.monotonic()
    try:
        result, _ = run_encounter(config)
    except Exception as error:  # one failed run is a figure too
        return {"vehicle": config.vehicle, "encounter": config.kind, "seed": config.seed,
                "service": config.service, "error": f"{type(error).__name__}: {error}"}  # fmt: skip
    if twin and config.service:
        try:
            result["parity"] = parity(result, fly_twin(result, config.service_args, config.service_command))
        except Exception as error:
            result["parity"] = {"error": f"{type(error).__name__}: {error}"}
    result["bench_wall_s"] = round(time.monotonic() - started, 1)
    return result


def _quantiles(values: list[float]) -> dict:
    if not values:
        return {"n": 0}
    array = np.array(values, dtype=float)
    return {
        "n": len(values),
        "median": round(float(np.median(array)), 2),
        "p95": round(float(np.percentile(array, 95)), 2),
        "max": round(float(array.max()), 2),
    }


def summarise(runs: list[dict]) -> dict:
    """Figures of the equipped runs of one vehicle and geometry (and its baselines)."""
    equipped = [r for r in runs if r["service"] and "error" not in r]
    baseline = [r for r in runs if not r["service"] and "error" not in r]
    handbacks = [r["handback"] for r in equipped if r.get("handback")]
    twins = [r["parity"] for r in equipped if r.get("parity") and "error" not in r["parity"]]
    return {
        "runs": len(equipped),
        "failed_runs": [f"seed {r['seed']}: {r['error']}" for r in runs if "error" in r],
        "losses": sum(bool(r["loss"]) for r in equipped),
        "nmacs": sum(bool(r["nmac"]) for r in equipped),
        "min_range_m": _quantiles([r["min_range_m"] for r in equipped])
        | {"min": min((r["min_range_m"] for r in equipped), default=None)},
        "never_engaged": sum(r["engaged_s"] is None for r in equipped),
        "released": len(handbacks),
        "resumed_within_2s": sum(
            h["resume_delay_s"] is not None and h["resume_delay_s"] <= RESUME_TARGET_S for h in handbacks
        ),
        "reached_next_waypoint": sum(h["reached_leg_item_s"] is not None for h in handbacks),
        "resume_delay_s": _quantiles(
            [h["resume_delay_s"] for h in handbacks if h["resume_delay_s"] is not None]
        ),
        "reaction_s": _quantiles([r["reaction_s"] for r in equipped if r["reaction_s"] is not None]),
        "refused_commands": sum(
            n for r in equipped for ack, n in r["acks"].items() if not ack.endswith(":ACCEPTED")
        ),
        "baseline": {
            "runs": len(baseline),
            "losses": sum(bool(r["loss"]) for r in baseline),
            "min_range_m": _quantiles([r["min_range_m"] for r in baseline]),
        },
        "parity": {
            "twins": len(twins),
            "same_verdict": sum(t["same_verdict"] for t in twins),
            "abs_difference_m": _quantiles([abs(t["difference_m"]) for t in twins]),
            "loopback_minus_sitl_m": _quantiles([t["difference_m"] for t in twins]),
        },
        "wall_s_per_run": _quantiles([r["bench_wall_s"] for r in equipped]),
        "service_lag_s": _quantiles(lags := [lag for r in equipped if (lag := _lag(r)) is not None]),
        "service_lagged_over_1s": sum(lag > 1.0 for lag in lags),
    }


def _lag(run: dict) -> float | None:
    """The run's service lag (recomputed from the kept commands, so older result files have it too)."""
    return service_lag_s(run["service_commands"], run["engaged_s"], run["released_s"])


def targets(summary: dict) -> dict:
    met = {}
    for vehicle, geometries in summary.items():
        cells = list(geometries.values())
        p95 = [c["reaction_s"].get("p95") for c in cells if c["reaction_s"]["n"]]
        met[vehicle] = {
            "no_loss_of_50m": all(c["losses"] == 0 and not c["failed_runs"] for c in cells),
            "no_nmac": all(c["nmacs"] == 0 for c in cells),
            "every_handback_resumed_within_2s": all(c["resumed_within_2s"] == c["runs"] for c in cells),
            "every_handback_reached_next_waypoint": all(
                c["reached_next_waypoint"] == c["runs"] for c in cells
            ),
        }
        if vehicle in REACTION_P95_TARGET_S:
            met[vehicle]["reaction_p95_within_3s"] = bool(p95) and max(p95) <= REACTION_P95_TARGET_S[vehicle]
    return met


COLUMNS = (
    "vehicle", "geometry", "runs", "losses < 50 m", "NMACs", "min range: min / median (m)",
    "unequipped: losses / runs", "AUTO ≤ 2 s after release", "next waypoint reached",
    "reaction: median / p95 (s)", "loopback − SITL: median / max abs (m)", "same verdict",
    "service lagged > 1 s",
)  # fmt: skip


def markdown(summary: dict) -> str:
    """The figures as a Markdown table, one row per vehicle and geometry."""
    rows = [COLUMNS, ("---",) * len(COLUMNS)]
    for vehicle, geometries in summary.items():
        for geometry, c in geometries.items():
            failed = f" (+{len(c['failed_runs'])} failed)" if c["failed_runs"] else ""
            ranges, reaction, twins = c["min_range_m"], c["reaction_s"], c["parity"]
            rows.append((
                vehicle, geometry, f"{c['runs']}{failed}", c["losses"], c["nmacs"],
                f"{ranges.get('min')} / {ranges.get('median')}",
                f"{c['baseline']['losses']} / {c['baseline']['runs']}",
                f"{c['resumed_within_2s']} / {c['released']}",
                f"{c['reached_next_waypoint']} / {c['released']}",
                f"{reaction.get('median')} / {reaction.get('p95')}",
                f"{twins['loopback_minus_sitl_m'].get('median')} / {twins['abs_difference_m'].get('max')}",
                f"{twins['same_verdict']} / {twins['twins']}",
                c["service_lagged_over_1s"],
            ))  # fmt: skip
    return "".join("| " + " | ".join(str(v) for v in row) + " |\n" for row in rows)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--vehicles", default="copter,plane")
    parser.add_argument("--geometries", default=",".join(GEOMETRIES))
    parser.add_argument("--seeds", type=int, default=20)
    parser.add_argument("--baseline-seeds", type=int, default=2, help="seeds also flown unequipped")
    parser.add_argument("--parallel", type=int, default=3, help="SITL instances side by side")
    parser.add_argument("--speedup", type=float, default=8.0)
    parser.add_argument("--no-twins", action="store_true", help="skip the loopback twins")
    parser.add_argument("--out", type=Path, help="write every run's result here (JSON)")
    parser.add_argument("--service-command", help="how to start the service (default: this checkout's)")
    parser.add_argument(
        "--summarise",
        type=Path,
        nargs="+",
        help="summarise the runs of earlier --out files instead of flying",
    )
    parser.add_argument("--markdown", type=Path, help="also write the figures as a Markdown table here")
    args = parser.parse_args(argv)
    if args.summarise:
        runs = [run for path in args.summarise for run in json.loads(path.read_text())["runs"]]
        vehicles = sorted({r["vehicle"] for r in runs}, key=["copter", "plane"].index)
        geometries = [g for g in GEOMETRIES if any(r["encounter"] == g for r in runs)]
        summary = {
            v: {
                g: summarise([r for r in runs if r["vehicle"] == v and r["encounter"] == g])
                for g in geometries
            }
            for v in vehicles
        }
        report = {
            "benchmark": "sitl_encounters",
            "from": [str(p) for p in args.summarise],
            "summary": summary,
            "targets_met": targets(summary),
            "machine": machine_info(),
        }
        if args.markdown is not None:
            args.markdown.write_text(markdown(summary))
        print(json.dumps(report, indent=2))
        return 0
    missing = processes.missing_binaries(processes.sitl_dir())
    if missing:
        print(f"sitl_encounters: ArduPilot SITL absent ({', '.join(missing)})", file=sys.stderr)
        return 2
    vehicles, geometries = args.vehicles.split(","), args.geometries.split(",")
    command = tuple(shlex.split(args.service_command)) if args.service_command else processes.SERVICE_COMMAND
    configs = [
        EncounterConfig(
            vehicle=v,
            kind=g,
            seed=s,
            service=service,
            speedup=args.speedup,
            wall_timeout_s=600.0,
            service_command=command,
        )
        for s in range(args.seeds)
        for v in vehicles
        for g in geometries
        for service in ((True, False) if s < args.baseline_seeds else (True,))
    ]
    started = time.monotonic()
    signal.signal(signal.SIGTERM, _interrupt)
    pool = ThreadPoolExecutor(args.parallel)
    runs: list[dict] = []
    try:
        for future in as_completed([pool.submit(fly, c, not args.no_twins) for c in configs]):
            runs.append(future.result())
            if args.out is not None:  # as they come: an interrupted benchmark still leaves its runs
                args.out.write_text(json.dumps({"runs": runs}, indent=1) + "\n")
    except KeyboardInterrupt:
        processes.stop_all()  # the runs then fail fast and no new one starts
        print("sitl_encounters: interrupted", file=sys.stderr)
        return 130
    finally:
        pool.shutdown(wait=False, cancel_futures=True)
    summary = {
        v: {g: summarise([r for r in runs if r["vehicle"] == v and r["encounter"] == g]) for g in geometries}
        for v in vehicles
    }
    report = {
        "benchmark": "sitl_encounters",
        "command": " ".join(["bench/sitl_encounters.py", *(argv if argv is not None else sys.argv[1:])]),
        "seeds": args.seeds,
        "speedup": args.speedup,
        "parallel": args.parallel,
        "service_args": list(DEFAULT_SERVICE_ARGS),
        "service_command": list(command),
        "wall_s": round(time.monotonic() - started, 1),
        "summary": summary,
        "targets_met": targets(summary),
        "machine": machine_info(),
    }
    if args.out is not None:
        args.out.write_text(json.dumps({"report": report, "runs": runs}, indent=1) + "\n")
    if args.markdown is not None:
        args.markdown.write_text(markdown(summary))
    print(json.dumps(report, indent=2))
    return 0


def _interrupt(signum, frame) -> None:
    raise KeyboardInterrupt


if __name__ == "__main__":
    sys.exit(main())
