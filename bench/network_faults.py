"""daa-service against daa-sim through the lossy relay: outcomes under loss and jitter, and restarts.

Loss sweep: for each paper scenario with a shipped policy, each loss rate (both directions) and
each seed, one encounter flown by daa-sim (in this process) against a ``daa-service`` process
through :class:`sim.loopback.relay.Relay`, with 300 ms of jitter in vehicle time: speedup S and
300/S ms of wall jitter, daa-sim's lockstep off (it would hide the delays), as in
``tests/test_network_faults.py``. Per (scenario, loss): collisions, outcomes, minimum separation
p50 / min, and the engagement delay: vehicle time from the first ownship fix the service got to
the first setpoint the vehicle got (lost ADS-B reports and setpoints lengthen it).

Restart: ``kill -9`` of the service 3 vehicle seconds into an avoidance (test_e2e's head-on from
760 m, speedup 3, lockstep on), a new service on the same port; the relay holds the vehicle's
messages until the new one answers, and the re-engagement delay is the vehicle (and wall) time
from the first fix it got to its first setpoint, as in ``tests/test_restart.py``; without loss
and with 20 % loss both ways (plus the jitter above).

Usage: ``python bench/network_faults.py [--seeds N] [--losses 0,0.1,0.2,0.4] [--restarts R]
[--restart-losses 0,0.2]``;
prints one JSON object. The default run takes about 2-3 minutes.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
from tqdm import tqdm

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from bench._machine import machine_info
from sim.loopback.relay import Faults, MessageLog, Relay
from sim.loopback.runner import LoopbackConfig, LoopbackRun
from sim.loopback.world import select_encounter
from sim.scenarios import load_encounter_file, make_scenario

ROOT = Path(__file__).resolve().parent.parent
SCENARIOS = ("head-on", "head-on-crossing")
SPEEDUP = 20.0
JITTER_VEHICLE_S = 0.3
RESTART_SPEEDUP = 3.0
LONG_HEAD_ON = {
    "area_m": [2000, 1000],
    "encounters": [
        {
            "ownship": {"x": 100, "y": 500, "vx": 12, "vy": 0},
            "intruders": [{"x": 860, "y": 500, "vx": -12, "vy": 0}],
        }
    ],
}
"""tests/test_e2e.py's restart encounter: the service engages ~30 s before the closest approach."""
HELD_BACK = ("GLOBAL_POSITION_INT", "ATTITUDE", "ADSB_VEHICLE", "COMMAND_ACK")
CHILD_ENV = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONUNBUFFERED": "1"}


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def start_service(port: int, policy: Path) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "daa_service", "--mavlink", f"udp:127.0.0.1:{port}", "--policy", str(policy)],
        env=CHILD_ENV,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
    )


def end(process: subprocess.Popen, sig: int = signal.SIGTERM) -> None:
    if process.poll() is None:
        os.killpg(process.pid, sig)
        try:
            process.wait(10)
        except subprocess.TimeoutExpired:
            os.killpg(process.pid, signal.SIGKILL)
            process.wait(10)


def setpoint_walls(log: MessageLog, after: float = -np.inf) -> list[float]:
    return [wall for wall, _ in log.find("to_vehicle", "SET_POSITION_TARGET_LOCAL_NED", after)]


def fly(
    port: int, scenario, encounter, faults: Faults, seed: int, **config
) -> tuple[dict, MessageLog, Relay]:
    log = MessageLog()
    with Relay(("127.0.0.1", 0), ("127.0.0.1", port), faults, seed=seed, tap=log) as relay:
        loopback = LoopbackConfig(
            mavlink=f"udpout:127.0.0.1:{relay.address[1]}", wait_for_service_s=30.0, **config
        )
        result = LoopbackRun(loopback, scenario, encounter).run()
    return result, log, relay


def engagement_delay_s(log: MessageLog) -> float | None:
    fixes = log.find("to_service", "GLOBAL_POSITION_INT")
    walls = setpoint_walls(log)
    if not fixes or not walls:
        return None
    return round(log.vehicle_time_s(walls[0]) - log.vehicle_time_s(fixes[0][0]), 3)


def percentile(values: list[float], q: float) -> float | None:
    return round(float(np.percentile(values, q)), 3) if values else None


def loss_sweep(policies: dict[str, Path], losses: list[float], seeds: int) -> list[dict]:
    ports = {name: free_port() for name in policies}
    services = {name: (port, start_service(port, policies[name])) for name, port in ports.items()}
    rows = []
    try:
        runs = [(name, loss, seed) for name in policies for loss in losses for seed in range(seeds)]
        results: dict[tuple[str, float], list] = {}
        for name, loss, seed in tqdm(runs, desc="loss sweep", file=sys.stderr):
            scenario = make_scenario(name)
            faults = Faults(loss=loss, jitter_s=JITTER_VEHICLE_S / SPEEDUP)
            result, log, relay = fly(
                services[name][0], scenario, select_encounter(scenario, seed), faults, seed,
                speedup=SPEEDUP, lockstep_timeout_s=0.0,
            )  # fmt: skip
            results.setdefault((name, loss), []).append((result, engagement_delay_s(log), relay.stats()))
        for (name, loss), group in results.items():
            separations = [r["min_separation_m"] for r, _, _ in group]
            delays = [d for _, d, _ in group if d is not None]
            received = sum(s[d].get("received", 0) for _, _, s in group for d in s)
            lost = sum(s[d].get("dropped_loss", 0) for _, _, s in group for d in s)
            outcomes: dict[str, int] = {}
            for r, _, _ in group:
                outcomes[r["outcome"]] = outcomes.get(r["outcome"], 0) + 1
            rows.append(
                {
                    "scenario": name,
                    "loss": loss,
                    "runs": len(group),
                    "collisions": sum(r["collision"] for r, _, _ in group),
                    "outcomes": outcomes,
                    "min_separation_m": {
                        "p50": percentile(separations, 50),
                        "min": round(min(separations), 3),
                    },
                    "engagement_delay_s": {"p50": percentile(delays, 50), "max": max(delays, default=None)},
                    "never_commanded": len(group) - len(delays),
                    "datagrams_lost_fraction": round(lost / received, 4) if received else None,
                }
            )
    finally:
        for _, process in services.values():
            end(process)
    return rows


def restart_once(policy: Path, encounters: Path, loss: float, seed: int) -> dict:
    """One kill -9 and restart in the middle of an avoidance; the re-engagement delay."""
    port = free_port()
    first = start_service(port, policy)
    scenario = load_encounter_file(encounters)
    log = MessageLog()
    second = None
    try:
        faults = Faults(loss=loss, jitter_s=JITTER_VEHICLE_S / RESTART_SPEEDUP)
        with Relay(("127.0.0.1", 0), ("127.0.0.1", port), faults, seed=seed, tap=log) as relay:
            loopback = LoopbackConfig(
                mavlink=f"udpout:127.0.0.1:{relay.address[1]}",
                speedup=RESTART_SPEEDUP,
                wait_for_service_s=30.0,
            )
            run = LoopbackRun(loopback, scenario, select_encounter(scenario, 0, 0))
            flight: dict = {}
            thread = threading.Thread(target=lambda: flight.update(run.run()), daemon=True)
            thread.start()
            _wait(lambda: setpoint_walls(log), 60.0)
            time.sleep(max(0.0, setpoint_walls(log)[0] + 3.0 / RESTART_SPEEDUP - time.monotonic()))
            end(first, signal.SIGKILL)
            killed = time.monotonic()
            held = relay.cut("to_service", HELD_BACK)
            second = start_service(port, policy)
            _wait(lambda: log.find("to_vehicle", "HEARTBEAT", after=killed), 60.0)
            relay.restore(held)
            thread.join(120.0)
        first_fix = log.find("to_service", "GLOBAL_POSITION_INT", after=held.end)[0][0]
        resumed = setpoint_walls(log, held.end)
        return {
            "loss": loss,
            "outcome": flight.get("outcome"),
            "min_separation_m": flight.get("min_separation_m"),
            "restart_wall_s": round(held.end - killed, 3),
            "re_engagement_vehicle_s": round(
                log.vehicle_time_s(resumed[0]) - log.vehicle_time_s(first_fix), 3
            )
            if resumed
            else None,
            "re_engagement_wall_s": round(resumed[0] - first_fix, 3) if resumed else None,
        }
    finally:
        end(first)
        if second is not None:
            end(second)


def _wait(condition, timeout_s: float) -> None:
    limit = time.monotonic() + timeout_s
    while not condition():
        if time.monotonic() > limit:
            raise TimeoutError("the service did not answer")
        time.sleep(0.01)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=5, help="encounters per scenario and loss rate")
    parser.add_argument("--losses", default="0,0.1,0.2,0.4", help="comma-separated loss probabilities")
    parser.add_argument("--restarts", type=int, default=2, help="kill -9 / restart repetitions per loss")
    parser.add_argument("--restart-losses", default="0,0.2", help="loss probabilities of the restart runs")
    args = parser.parse_args()
    signal.signal(signal.SIGTERM, lambda _number, _frame: sys.exit(143))  # end the services on the way out
    policies = {
        n: ROOT / "policies" / n for n in SCENARIOS if (ROOT / "policies" / n / "policy.json").is_file()
    }
    losses = [float(x) for x in args.losses.split(",")]
    started = time.perf_counter()
    sweep = loss_sweep(policies, losses, args.seeds)
    with tempfile.TemporaryDirectory() as tmp:
        encounters = Path(tmp) / "long.json"
        encounters.write_text(json.dumps(LONG_HEAD_ON))
        runs = [
            (float(loss), seed) for loss in args.restart_losses.split(",") for seed in range(args.restarts)
        ]
        restarts = [
            restart_once(policies["head-on"], encounters, loss, seed)
            for loss, seed in tqdm(runs, desc="restarts", file=sys.stderr)
        ]
    by_loss: dict[float, list[float]] = {}
    for r in restarts:
        if r["re_engagement_vehicle_s"] is not None:
            by_loss.setdefault(r["loss"], []).append(r["re_engagement_vehicle_s"])
    print(
        json.dumps(
            {
                "benchmark": "network_faults",
                "settings": {
                    "speedup": SPEEDUP,
                    "jitter_vehicle_ms": JITTER_VEHICLE_S * 1000,
                    "jitter_wall_ms": JITTER_VEHICLE_S * 1000 / SPEEDUP,
                    "lockstep": False,
                    "seeds": args.seeds,
                    "losses": losses,
                    "faults_in": "both directions",
                },
                "loss_sweep": sweep,
                "restart": {
                    "speedup": RESTART_SPEEDUP,
                    "runs": restarts,
                    "re_engagement_vehicle_s": {
                        str(loss): {"p50": percentile(d, 50), "max": max(d)} for loss, d in by_loss.items()
                    },
                    "safe": sum(r["outcome"] == "safe" for r in restarts),
                },
                "seconds": round(time.perf_counter() - started, 1),
                "machine": machine_info(),
            },
            indent=2,
        )
    )


if __name__ == "__main__":
    main()
