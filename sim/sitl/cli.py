"""``daa-sitl``: fly one encounter on ArduCopter or ArduPlane SITL with (and optionally without) daa-service.

Exit status: 0 no loss of separation, 1 a loss of separation with the service (or, with
``--no-service``, none: the encounter would not have tested anything), 2 bad input or SITL not
usable (one line on stderr), 130 interrupted.
"""

from __future__ import annotations

import argparse
import json
import shlex
import signal
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

from sim.sitl.encounter import DEFAULT_SERVICE_ARGS, KINDS, EncounterConfig, run_encounter
from sim.sitl.processes import SERVICE_COMMAND, SITL_DIR_ENV, SitlError, stop_all


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="daa-sitl",
        description="Start ArduPilot SITL (loopback only), take off, fly an AUTO mission, inject an "
        "intruder as ADSB_VEHICLE (or use SITL's own simulated traffic), let daa-service avoid it, "
        "and print what happened as JSON.",
    )
    parser.add_argument("--vehicle", choices=("copter", "plane"), default="copter")
    parser.add_argument("--encounter", choices=KINDS, default="head-on")
    parser.add_argument("--seed", type=int, default=0, help="draws the encounter's timing, speeds and angles")
    parser.add_argument("--speedup", type=float, default=5.0, help="SITL's --speedup (vehicle s per wall s)")
    parser.add_argument("--router", choices=("direct", "mavproxy"), default="direct")
    parser.add_argument(
        "--sitl-dir", type=Path, help=f"SITL binaries (default ${SITL_DIR_ENV} or ../shared/sitl)"
    )
    parser.add_argument("--no-service", action="store_true", help="fly it unequipped (no daa-service)")
    parser.add_argument("--baseline", action="store_true", help="also fly it unequipped, in parallel")
    parser.add_argument(
        "--service-arg",
        action="append",
        default=list(DEFAULT_SERVICE_ARGS),
        help=f"a daa-service argument (repeatable; default {' '.join(DEFAULT_SERVICE_ARGS)})",
    )
    parser.add_argument(
        "--service-command",
        help="how to start the service, e.g. 'daa-service' for an installed one (default: this checkout's)",
    )
    parser.add_argument("--timeout", type=float, default=600.0, help="wall-clock limit of the encounter (s)")
    parser.add_argument("--plot", type=Path, help="draw the tracks to this PNG")
    parser.add_argument("--tracks-file", type=Path, help="write the recorded tracks (JSON) here")
    parser.add_argument("--json", action="store_true", help="print only the result, as one JSON line")
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    log = (lambda line: None) if args.json else (lambda line: print(f"daa-sitl: {line}", file=sys.stderr))
    signal.signal(signal.SIGTERM, _interrupt)
    configs = [
        EncounterConfig(
            vehicle=args.vehicle,
            kind=args.encounter,
            seed=args.seed,
            service=service,
            router=args.router,
            speedup=args.speedup,
            sitl_dir=args.sitl_dir,
            service_args=args.service_arg,
            service_command=tuple(shlex.split(args.service_command))
            if args.service_command
            else SERVICE_COMMAND,
            wall_timeout_s=args.timeout,
        )
        for service in ([False] if args.no_service else [True, False] if args.baseline else [True])
    ]
    pool = ThreadPoolExecutor(len(configs))
    try:
        for config in configs:
            config.check()
        futures = [pool.submit(run_encounter, config, log) for config in configs]
        runs = [future.result() for future in futures]
    except SitlError as error:
        print(f"daa-sitl: {error}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        stop_all()  # the runs' threads then fail fast on their dead processes
        print("daa-sitl: interrupted", file=sys.stderr)
        return 130
    finally:
        pool.shutdown(wait=False, cancel_futures=True)
    result = runs[0][0] | ({"baseline": runs[1][0]} if len(runs) > 1 else {})
    if args.plot is not None:
        from sim.sitl.plot import save_tracks

        save_tracks(args.plot, runs, f"{args.vehicle}, {args.encounter}, seed {args.seed}")
    if args.tracks_file is not None:
        args.tracks_file.write_text(json.dumps([tracks for _, tracks in runs]) + "\n")
    print(json.dumps(result) if args.json else json.dumps(result, indent=2))
    loss = bool(runs[0][0].get("loss"))
    return int(not loss) if args.no_service else int(loss)


def _interrupt(signum, frame) -> None:
    raise KeyboardInterrupt


if __name__ == "__main__":
    sys.exit(main())
