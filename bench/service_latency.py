"""Decision latency of daa-service: from an ownship fix (tracks in the table) to the setpoint's bytes.

The service runs with a memory link and an injected clock; every fix falls on a policy time step
while engaged, so each timed ``handle`` projects every track, updates the alerts, builds the
observation, runs the policy and packs the setpoint. Latency is measured up to the moment the
setpoint's MAVLink bytes exist (COLLISION reports, sent after it, are not counted). ADS-B updates
between fixes are not timed. With 1, 10 and 100 tracks every track is a threat (beyond 3, more
than the general policy's envelope: the resolver decides, ``decided_by_resolver``); a fourth row
has 100 tracks of which 3 are threats and the rest pass 4-8 km away (the policy decides, its
observation built over all 100). Usage: ``python bench/service_latency.py [--decisions N]
[--policy NAME ...]`` (shipped policies only, e.g. ``--policy general``; default: all of them and
the paper-sized untrained ones).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from bench._machine import machine_info
from daa_service.cli import configure_logging
from daa_service.core.observation import RelativePositionSpec, RelativeStateSpec
from daa_service.geodesy import offset_to_lat_lon
from daa_service.link import MemoryLink
from daa_service.policy import Policy, PolicyMetadata, load_policy
from daa_service.policy.network import NetworkSpec, QNetwork
from daa_service.service import Service
from daa_service.settings import ServiceSettings
from tests.support.vehicle import ScriptedVehicle

POLICIES = Path(__file__).resolve().parent.parent / "policies"
SHIPPED = ("general", "general-dqfd", "head-on")  # the default, the DQN of the same shape, a paper policy
LAT0, LON0, ALT = 47.0, 8.0, 100.0
TARGET_MS = 0.5


class TimedLink(MemoryLink):
    """Notes when the setpoint's bytes are packed."""

    def __init__(self) -> None:
        super().__init__()
        self.setpoint_at: tuple[float, float] | None = None

    def send(self, message) -> None:
        super().send(message)
        if message.get_type() == "SET_POSITION_TARGET_LOCAL_NED" and self.setpoint_at is None:
            self.setpoint_at = (time.perf_counter(), time.thread_time())


def paper_sized_policy(spec) -> Policy:
    network = QNetwork(NetworkSpec(input_size=spec.size, output_size=5))
    return Policy.from_network(network, PolicyMetadata(observation=spec, dt_s=1.0, network=network.spec))


def measure(
    policy: Policy, tracks: int, decisions: int, seed: int, threats: int | None = None
) -> dict[str, float]:
    """``threats`` (default: all) tracks close on the ownship; the others pass 4-8 km away."""
    rng = np.random.default_rng(seed)
    clock = [0.0]
    link = TimedLink()
    # The geometry restarts every 20 s: each restart is a jump the trust rules flag; the tracks stay in
    # the picture (untrusted_tracks=use) so that every decision sees them all.
    settings = ServiceSettings(max_tracks=max(tracks, 1), setpoint_mode="velocity", untrusted_tracks="use")
    service = Service(settings, policy, link, clock=lambda: clock[0])
    vehicle = ScriptedVehicle()
    # Every intruder closes on the ownship to a closest approach 22-28 s after each 20 s cycle
    # starts (the geometry restarts), so every track stays a HIGH threat.
    bearing = rng.uniform(0, 2 * np.pi, tracks)
    closing = rng.uniform(10.0, 40.0, tracks)
    relative_velocity = -closing[:, None] * np.stack([np.sin(bearing), np.cos(bearing)], axis=1)
    start = -relative_velocity * rng.uniform(22.0, 28.0, (tracks, 1))
    far = np.arange(tracks) >= (tracks if threats is None else threats)
    drift = rng.uniform(0.0, 2 * np.pi, tracks)
    relative_velocity[far] = (
        rng.uniform(0.0, 8.0, (far.sum(), 1)) * np.stack([np.sin(drift), np.cos(drift)], 1)[far]
    )
    start[far] = (
        rng.uniform(4000.0, 8000.0, (far.sum(), 1)) * np.stack([np.sin(bearing), np.cos(bearing)], 1)[far]
    )
    own_velocity = np.array([12.0, 0.0])
    velocity = relative_velocity + own_velocity

    def feed(frame: bytes) -> None:
        link.inject(frame)
        for message in link.recv(0.0):
            service.handle(message)

    def fix_frame(t: float) -> bytes:
        lat, lon = offset_to_lat_lon(LAT0, LON0, own_velocity[0] * t, 0.0)
        return vehicle.position(t, float(lat), float(lon), ALT, *own_velocity)

    feed(vehicle.heartbeat())
    feed(fix_frame(0.0))
    latencies = []
    for step in range(decisions + 5):
        t = float(step + 1)
        clock[0] = t / 10.0  # well within the stale limit
        phase = (t % 20.0) - 1.0  # reports are 1 s old (tslc)
        relative = start + relative_velocity * phase
        own_east = own_velocity[0] * (t - 1.0)
        lat, lon = offset_to_lat_lon(LAT0, LON0, own_east + relative[:, 0], relative[:, 1])
        for i in range(tracks):
            feed(vehicle.adsb(0x100000 + i, float(lat[i]), float(lon[i]), ALT, *velocity[i]))
        frame = fix_frame(t)
        link.inject(frame)
        (message,) = link.recv(0.0)
        link.setpoint_at = None
        begin = (time.perf_counter(), time.thread_time())
        service.handle(message)
        if step >= 5 and link.setpoint_at is not None:  # the first few warm up
            latencies.append((link.setpoint_at[0] - begin[0], link.setpoint_at[1] - begin[1]))
    assert len(service.tracks) == tracks, "every track must be in the table"
    wall, cpu = (np.array(latencies) * 1e3).T
    return {
        "tracks": tracks,
        "threats": tracks if threats is None else threats,
        "decisions": len(wall),
        "p50_ms": round(float(np.percentile(wall, 50)), 4),
        "p99_ms": round(float(np.percentile(wall, 99)), 4),
        "max_ms": round(float(wall.max()), 4),
        "cpu_p50_ms": round(float(np.percentile(cpu, 50)), 4),
        "cpu_p99_ms": round(float(np.percentile(cpu, 99)), 4),
        "decided_by_resolver": f"{service.counters['fallback_decisions']}/{service.counters['decisions']}",
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--decisions", type=int, default=1000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--policy", action="append", choices=SHIPPED, help="only these shipped policies")
    args = parser.parse_args()
    torch.set_num_threads(1)
    configure_logging(ServiceSettings(log_level="error"))  # logs to stderr; stdout is the JSON
    policies = {
        f"shipped policies/{name}": load_policy(POLICIES / name)
        for name in args.policy or SHIPPED
        if (POLICIES / name / "policy.json").is_file()
    }
    if not args.policy:
        policies["paper-sized relative_state (3 slots), untrained"] = paper_sized_policy(RelativeStateSpec())
    if not args.policy and not policies.keys() & {"shipped policies/head-on"}:
        policies["paper-sized relative_position, untrained"] = paper_sized_policy(RelativePositionSpec())
    results = {
        name: [measure(policy, n, args.decisions, args.seed) for n in (1, 10, 100)]
        for name, policy in policies.items()
    }
    for name in results:  # a busy sky: 100 tracks, 3 of them threats (the policy's envelope)
        results[name].append(measure(policies[name], 100, args.decisions, args.seed, threats=3))
    default = results.get("shipped policies/general") or next(iter(results.values()))
    at_100 = max((row for row in default if row["tracks"] == 100), key=lambda row: row["p99_ms"])
    print(
        json.dumps(
            {
                "benchmark": "service_latency",
                "what": "ownship fix -> setpoint bytes, engaged, one decision per fix",
                "results": results,
                "target": f"p99 <= {TARGET_MS} ms at 100 tracks with the default policy (policies/general)",
                "p99_ms_at_100_tracks": at_100["p99_ms"],
                "cpu_p99_ms_at_100_tracks": at_100["cpu_p99_ms"],
                "target_met": at_100["p99_ms"] <= TARGET_MS,
                "note": "wall latency includes time the process waits for a CPU; cpu_* is the time the "
                "service thread itself ran (time.thread_time). Compare load_average with cpu_count.",
                "load_average": os.getloadavg(),
                "machine": machine_info(),
            },
            indent=2,
        )
    )


if __name__ == "__main__":
    main()
