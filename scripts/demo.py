"""``make demo``: the detect-and-avoid service flying the paper's encounters and random traffic over MAVLink.

For each scenario (the paper's head-on and head-on-crossing, then ``random``: 1–3 intruders from
any bearing) it starts ``daa-service`` with ``--policy`` (default the service's default,
``policies/general``) on an ephemeral UDP port of 127.0.0.1, flies the encounter of ``--seed``
with ``daa-sim`` (a copter, then a plane) against it, prints each outcome beside the in-process
rollout of the same encounter and policy, and draws the tracks flown over MAVLink into
``demo-out/loopback-tracks.png``. Then, when the ArduPilot SITL binaries are there
(../shared/sitl), one head-on on ArduCopter SITL with ``daa-sitl``, flown with and without the
service side by side, drawn into ``demo-out/sitl-copter-head-on.png`` (about a minute).
Service logs, decision logs and the tracks (JSON) are kept in ``demo-out/`` too.
Exit status 1 if any encounter collided (or the SITL one lost separation with the service).
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import subprocess
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from sim.loopback.parity import PARITY_TOLERANCE_M  # noqa: E402
from sim.plots import save_tracks_figure  # noqa: E402
from sim.scenarios import make_scenario  # noqa: E402
from sim.sitl.processes import missing_binaries, sitl_dir  # noqa: E402

SCENARIOS = ("head-on", "head-on-crossing", "random")
VEHICLES = ("copter", "plane")
ENV = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONUNBUFFERED": "1"}


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def fly(scenario: str, vehicle: str, port: int, seed: int, speedup: float, out: Path, policy: Path) -> dict:
    tracks = out / f"{scenario}-{vehicle}-tracks.json"
    command = [
        sys.executable, "-m", "sim.loopback", "--mavlink", f"udpout:127.0.0.1:{port}",
        "--scenario", scenario, "--seed", str(seed), "--vehicle", vehicle, "--speedup", str(speedup),
        "--wait-for-service", "30", "--json", "--tracks-file", str(tracks),
    ]  # fmt: skip
    command += ["--reference-policy", str(policy)]
    done = subprocess.run(command, cwd=ROOT, env=ENV, capture_output=True, text=True, timeout=300)
    if done.returncode not in (0, 1):
        raise SystemExit(f"demo: daa-sim failed ({done.returncode}): {done.stderr.strip()}")
    return json.loads(done.stdout) | {"tracks": json.loads(tracks.read_text())}


def run_scenario(scenario: str, seed: int, speedup: float, out: Path, policy: Path) -> list[dict]:
    port = free_udp_port()
    command = [sys.executable, "-m", "daa_service", "--mavlink", f"udp:127.0.0.1:{port}"]
    command += ["--decision-log", str(out / f"{scenario}-decisions.jsonl"), "--policy", str(policy)]
    with open(out / f"{scenario}-service.log", "w") as log:
        service = subprocess.Popen(command, cwd=ROOT, env=ENV, stdout=log, stderr=subprocess.STDOUT)
        try:
            results = [fly(scenario, vehicle, port, seed, speedup, out, policy) for vehicle in VEHICLES]
        finally:
            service.terminate()
            service.wait(10)
    for result in results:
        result["policy"] = str(policy.relative_to(ROOT)) if policy.is_relative_to(ROOT) else str(policy)
    return results


def _shown(path: Path) -> Path:
    return path.relative_to(ROOT) if path.is_relative_to(ROOT) else path


def fly_sitl(seed: int, out: Path, policy: Path) -> dict | None:
    """The copter head-on on ArduPilot SITL, with and without the service; None without SITL."""
    if missing_binaries(sitl_dir(), ("copter",)):
        print(f"ArduPilot SITL: not in {sitl_dir()}, skipped")
        return None
    plot = out / "sitl-copter-head-on.png"
    command = [
        sys.executable, "-m", "sim.sitl.cli", "--vehicle", "copter", "--encounter", "head-on",
        "--seed", str(seed), "--baseline", "--speedup", "8", "--json", "--plot", str(plot),
        "--service-arg=--policy", f"--service-arg={policy}",
    ]  # fmt: skip
    done = subprocess.run(command, cwd=ROOT, env=ENV, capture_output=True, text=True, timeout=600)
    if done.returncode not in (0, 1):
        raise SystemExit(f"demo: daa-sitl failed ({done.returncode}): {done.stderr.strip()}")
    result = json.loads(done.stdout)
    (out / "sitl-copter-head-on.json").write_text(json.dumps(result, indent=1) + "\n")
    handback = result["handback"] or {}
    print(
        f"ArduCopter 4.5.7 SITL head-on (seed {seed}): min {result['min_range_m']:.1f} m with daa-service, "
        f"{result['baseline']['min_range_m']:.1f} m without; back in {handback.get('mode_after', '-')} "
        f"{handback.get('resume_delay_s', '-')} s after release; tracks: {_shown(plot)}"
    )
    return result


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=0, help="encounter seed of every scenario")
    parser.add_argument(
        "--policy", type=Path, default=ROOT / "policies" / "general", help="policy the service flies"
    )
    parser.add_argument("--speedup", type=float, default=10.0, help="vehicle seconds per wall second")
    parser.add_argument("--out", type=Path, default=ROOT / "demo-out")
    parser.add_argument("--no-sitl", action="store_true", help="skip the ArduPilot SITL encounter")
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)

    policy = args.policy.resolve()
    results = [r for s in SCENARIOS for r in run_scenario(s, args.seed, args.speedup, args.out, policy)]
    header = (
        f"{'scenario':<17} {'vehicle':<7} {'policy':<26} {'outcome':<10} {'min sep (m)':>11} "
        f"{'in-process':>10} {'setpoints':>9} {'alerts':>6} {'latency p50':>11}"
    )
    print(f"daa-service + daa-sim over MAVLink on 127.0.0.1, seed {args.seed}, speedup {args.speedup:g}")
    print(header)
    panels = []
    for r in results:
        setpoints = sum(v for k, v in r["setpoints"].items() if k not in ("first_s", "last_s"))
        reference = f"{r['in_process']['min_separation_m']:.1f}" if "in_process" in r else "-"
        latency = r["decision_latency_ms"]["p50"]
        print(
            f"{r['scenario']:<17} {r['vehicle']:<7} {r['policy']:<26} {r['outcome']:<10} "
            f"{r['min_separation_m']:>11.1f} {reference:>10} {setpoints:>9} "
            f"{r['alerts']['collision_reports']:>6} {(f'{latency:.1f} ms' if latency else '-'):>11}"
        )
        tracks = r["tracks"]
        title = f"{r['scenario']}, {r['vehicle']}: {r['outcome']}, min {r['min_separation_m']:.0f} m"
        panels.append(
            (title, make_scenario(r["scenario"]), np.array(tracks["ownship"]), np.array(tracks["intruders"]))
        )
    figure = save_tracks_figure(args.out / "loopback-tracks.png", panels)
    print(
        f"in-process: the same encounter and policy flown by the simulator (parity ±{PARITY_TOLERANCE_M:g} m)"
    )
    print(f"tracks flown over MAVLink: {figure.relative_to(ROOT) if figure.is_relative_to(ROOT) else figure}")
    sitl = None if args.no_sitl else fly_sitl(args.seed, args.out, policy)
    return 1 if any(r["collision"] for r in results) or (sitl is not None and sitl["loss"]) else 0


if __name__ == "__main__":
    sys.exit(main())
