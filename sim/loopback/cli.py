"""``daa-sim``: fly one simulator encounter over MAVLink against a detect-and-avoid service.

Exit status: 0 no collision, 1 collision, 2 bad input (one message, no traceback), 130 interrupted.
"""

from __future__ import annotations

import argparse
import json
import math
import signal
import sys
from pathlib import Path

from daa_service.core.protection import ProtectionError, resolve_protection
from daa_service.signing import SigningError, load_signing_key
from sim.encounter_model.sensor import AdsbSensorModel
from sim.loopback.link import LinkError
from sim.loopback.runner import ARDUPILOT_SITL_HOME, LoopbackConfig, LoopbackRun
from sim.loopback.vehicle import VehicleLimits
from sim.loopback.world import select_encounter
from sim.scenarios import SCENARIO_NAMES, ScenarioError, for_protection, load_encounter_file, make_scenario


class UsageError(Exception):
    """Bad input: the message is for the user."""


def _origin(text: str) -> tuple[float, float, float]:
    try:
        lat, lon, alt = (float(part) for part in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not LAT,LON,ALT (degrees, degrees, metres)") from None
    if not (abs(lat) <= 89.0 and abs(lon) <= 180.0 and math.isfinite(alt)):
        raise argparse.ArgumentTypeError(
            f"{text!r}: latitude within ±89°, longitude within ±180°, altitude finite"
        )
    return lat, lon, alt


def _positive(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"{text!r} is not a positive number")
    return value


def _non_negative(text: str) -> float:
    return 0.0 if text.strip() in ("0", "0.0") else _positive(text)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="daa-sim",
        description="Play the ownship's autopilot and ADS-B receiver over MAVLink for one simulator "
        "encounter, fly the setpoints a detect-and-avoid service sends, and print the outcome as JSON.",
    )
    parser.add_argument("--mavlink", default="udpout:127.0.0.1:14550", help="pymavlink connection string")
    parser.add_argument("--scenario", default="head-on", choices=[n for n in SCENARIO_NAMES if n != "file"])
    parser.add_argument(
        "--seed", type=int, default=0, help="encounter seed (as EncounterEnv.reset(seed=...))"
    )
    parser.add_argument("--encounters-file", type=Path, help="fly an encounter of this file instead")
    parser.add_argument("--index", type=int, default=0, help="which encounter of --encounters-file")
    parser.add_argument("--speedup", type=_positive, default=1.0, help="vehicle seconds per wall second")
    parser.add_argument("--vehicle", choices=("copter", "plane"), default="copter")
    parser.add_argument(
        "--origin",
        type=_origin,
        default=ARDUPILOT_SITL_HOME,
        help="LAT,LON,ALT of the encounter's (0, 0) (default: ArduPilot SITL's home)",
    )
    parser.add_argument(
        "--adsb-age",
        type=_non_negative,
        default=0.5,
        help="age (s) of the intruder position in each ADS-B report; tslc carries its whole seconds",
    )
    parser.add_argument(
        "--adsb-sensor",
        action="store_true",
        help="send ADS-B through daa-eval's sensor model (NACp 9, NACv 2, 0.6 s latency, 5%% dropouts), "
        "seeded by --seed",
    )
    parser.add_argument("--turn-rate-deg-s", type=_positive, default=10.0, help="vehicle's largest turn rate")
    parser.add_argument("--system-id", type=int, default=1, help="vehicle's MAVLink system id (1-255)")
    parser.add_argument(
        "--wait-for-service",
        type=_non_negative,
        default=5.0,
        help="seconds to wait for the service's heartbeat",
    )
    parser.add_argument("--tracks-file", type=Path, help="write the tracks flown (JSON) here")
    parser.add_argument(
        "--reference-policy",
        type=Path,
        help="also fly the encounter in process with this policy and report it as in_process",
    )
    parser.add_argument(
        "--signing-key-file",
        type=Path,
        help="MAVLink 2 signing key file, as daa-service's (32 raw bytes or 64 hex characters, chmod 600)",
    )
    parser.add_argument(
        "--protection",
        default="paper",
        help="protected volume the rules judge: paper, nmac, f3442, do365 or a JSON/TOML file "
        "(a random scenario draws its conflicts inside it)",
    )
    parser.add_argument("--json", action="store_true", help="print only the result, as one JSON line")
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    log = (lambda line: None) if args.json else (lambda line: print(f"daa-sim: {line}", file=sys.stderr))
    try:
        if not 1 <= args.system_id <= 255:
            raise UsageError(f"--system-id {args.system_id} is not within 1-255")
        if args.seed < 0:
            raise UsageError(f"--seed {args.seed} is negative")
        volume = resolve_protection(args.protection)
        if args.encounters_file is not None:
            scenario, index = load_encounter_file(args.encounters_file), args.index
        else:
            scenario, index = for_protection(make_scenario(args.scenario), volume), None
        encounter = select_encounter(scenario, args.seed, index)
        key = load_signing_key(args.signing_key_file) if args.signing_key_file else None
        config = LoopbackConfig(
            mavlink=args.mavlink,
            speedup=args.speedup,
            vehicle=args.vehicle,
            origin=args.origin,
            limits=VehicleLimits(turn_rate_rad_s=math.radians(args.turn_rate_deg_s)),
            system_id=args.system_id,
            wait_for_service_s=args.wait_for_service,
            signing_key=key,
            adsb_age_s=args.adsb_age,
            adsb_sensor=AdsbSensorModel() if args.adsb_sensor else None,
            adsb_sensor_seed=args.seed,
            protection=volume,
        )
        reference = None
        if args.reference_policy is not None:
            reference = _in_process(args.reference_policy, scenario, args.seed, index)
        run = LoopbackRun(config, scenario, encounter, log)
        signal.signal(signal.SIGTERM, _interrupt)
        result = run.run()
    except (ScenarioError, UsageError, LinkError, SigningError, ProtectionError) as error:
        print(f"daa-sim: {error}", file=sys.stderr)
        return 2
    identity = {"scenario": scenario.name, "seed": None if args.encounters_file else args.seed}
    if args.encounters_file is not None:
        identity |= {"encounters_file": str(args.encounters_file), "index": args.index}
    result = identity | result
    if reference is not None:
        result["in_process"] = reference | {
            "min_separation_difference_m": round(
                result["min_separation_m"] - reference["min_separation_m"], 3
            )
        }
    if args.tracks_file is not None:
        args.tracks_file.write_text(json.dumps(identity | run.tracks()) + "\n")
    print(json.dumps(result) if args.json else json.dumps(result, indent=2))
    if result["outcome"] == "interrupted":
        return 130
    return 1 if result["collision"] else 0


def _in_process(policy_dir: Path, scenario, seed: int, index: int | None) -> dict:
    """The in-process rollout of the same encounter (imports torch, so only when asked for)."""
    import torch

    from daa_service.policy import PolicyError, load_policy
    from sim.controllers import ControllerError
    from sim.loopback.parity import in_process_outcome

    torch.set_num_threads(1)
    try:
        return in_process_outcome(load_policy(policy_dir), scenario, seed, index)
    except (PolicyError, ControllerError) as error:
        raise UsageError(str(error)) from None


def _interrupt(signum, frame) -> None:
    raise KeyboardInterrupt


if __name__ == "__main__":
    sys.exit(main())
