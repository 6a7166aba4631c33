"""ADS-B ingest of daa-service over loopback UDP, beside pymavlink's raw decoding rate.

A sender process sends pre-packed ADSB_VEHICLE frames (50 aircraft, one frame per datagram, as
an ADS-B receiver does) to the service's real link (``udp:`` listener, pymavlink) at a ladder of
offered rates; the service takes each one in (pymavlink parse → decode → track table). For each
rate: frames sent, frames handled, reports accepted into tracks, lost, and the rate taken in.
The figure is the highest offered rate taken in with none lost. In the same run: pymavlink's
raw decoding rate (``parse_buffer`` over the same bytes, no socket) and the link alone
(socket + pymavlink, no service). Usage: ``python bench/service_ingest.py [--frames N]``.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import os
import socket
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from bench._machine import machine_info
from daa_service.cli import configure_logging
from daa_service.core.observation import RelativePositionSpec
from daa_service.link import MavlinkLink
from daa_service.policy import Policy, PolicyMetadata
from daa_service.policy.network import NetworkSpec, QNetwork
from daa_service.service import Service
from daa_service.settings import ServiceSettings
from tests.support.vehicle import ScriptedVehicle

RATES = (10_000, 15_000, 20_000, 25_000, 30_000, 40_000)
AIRCRAFT = 50
RECEIVE_BUFFER = ServiceSettings().receive_buffer_bytes
IDLE_S = 1.0


def frames(count: int) -> list[bytes]:
    vehicle = ScriptedVehicle()
    return [
        vehicle.adsb(0xA00000 + i % AIRCRAFT, 47.0 + (i % AIRCRAFT) * 1e-4, 8.01, 500.0, -12.0, 3.0)
        for i in range(count)
    ]


def send_paced(port: int, payload: list[bytes], rate: float, start_at: float) -> None:
    """Send ``payload`` at ``rate`` frames/s in bursts of 50 (sender process)."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, RECEIVE_BUFFER)
    while time.monotonic() < start_at:
        time.sleep(0.001)
    begin = time.monotonic()
    for i in range(0, len(payload), 50):
        wait = begin + i / rate - time.monotonic()
        if wait > 0:
            time.sleep(wait)  # sleeping, not spinning: the receiver needs the CPU
        for frame in payload[i : i + 50]:
            sock.sendto(frame, ("127.0.0.1", port))
    sock.close()


def raw_decode_rate(payload: list[bytes]) -> float:
    parser = mavlink2.MAVLink(None)
    parser.robust_parsing = True
    begin = time.perf_counter()
    count = sum(len(parser.parse_buffer(frame) or ()) for frame in payload)
    return count / (time.perf_counter() - begin)


def receive(link: MavlinkLink, expected: int, handle) -> tuple[int, float]:
    """Handle messages until ``expected`` arrived or the link is idle; (count, seconds from first)."""
    count, first, last = 0, None, time.perf_counter()
    while count < expected:
        messages = link.recv(0.05)
        now = time.perf_counter()
        if not messages:
            if now - last > IDLE_S:
                break
            continue
        first = first if first is not None else now
        for message in messages:
            handle(message)
        count += len(messages)
        last = time.perf_counter()
    return count, (last - first) if first is not None else 0.0


def run_level(link, port, payload, rate, handle) -> dict[str, float]:
    sender = multiprocessing.get_context("fork").Process(
        target=send_paced, args=(port, payload, rate, time.monotonic() + 0.2)
    )
    sender.start()
    count, seconds = receive(link, len(payload), handle)
    sender.join()
    return {
        "offered_per_s": rate,
        "sent": len(payload),
        "received": count,
        "lost": len(payload) - count,
        "taken_in_per_s": round(count / seconds) if seconds else 0,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--frames",
        type=int,
        default=50_000,
        help="frames per offered rate (well above what the buffer holds)",
    )
    args = parser.parse_args()
    torch.set_num_threads(1)
    configure_logging(ServiceSettings(log_level="error"))  # logs to stderr; stdout is the JSON
    payload = frames(args.frames)
    raw = max(raw_decode_rate(payload) for _ in range(3))

    spec = RelativePositionSpec()
    network = QNetwork(NetworkSpec(input_size=spec.size, output_size=5))
    policy = Policy.from_network(network, PolicyMetadata(observation=spec, dt_s=1.0, network=network.spec))
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    link = MavlinkLink(f"udp:127.0.0.1:{port}", 1, 196, receive_buffer_bytes=RECEIVE_BUFFER)
    settings = ServiceSettings(ownship_stale_s=3600.0, log_level="error")
    service = Service(settings, policy, link)
    # An autopilot and one ownship fix, so that reports can be stamped with vehicle time.
    vehicle = ScriptedVehicle()
    for frame in (vehicle.heartbeat(), vehicle.position(100.0, 47.0, 8.0, 500.0, 12.0, 0.0)):
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as out:
            out.sendto(frame, ("127.0.0.1", port))
    receive(link, 2, service.handle)
    assert service.vehicle_time_s == 100.0

    link_only = [run_level(link, port, payload, rate, lambda _m: None) for rate in RATES]
    ladder = []
    for rate in RATES:
        handled_before = service.counters["received"]
        dropped_before = sum(service.stats()["dropped"].values())
        row = run_level(link, port, payload, rate, service.handle)
        row["handled"] = service.counters["received"] - handled_before
        row["dropped_by_service"] = sum(service.stats()["dropped"].values()) - dropped_before
        ladder.append(row)
    best = max((row["offered_per_s"] for row in ladder if row["lost"] == 0), default=0)
    best_link = max((row["offered_per_s"] for row in link_only if row["lost"] == 0), default=0)
    link.close()
    print(
        json.dumps(
            {
                "benchmark": "service_ingest",
                "what": "ADSB_VEHICLE over loopback UDP into the service (pymavlink link, decode, tracks)",
                "pymavlink_raw_decode_per_s": round(raw),
                "link_only": link_only,
                "link_only_max_lossless_offered_per_s": best_link,
                "service": ladder,
                "service_max_lossless_offered_per_s": best,
                "service_peak_taken_in_per_s": max(row["taken_in_per_s"] for row in ladder),
                "tracks_in_table": len(service.tracks),
                "receive_buffer_bytes": RECEIVE_BUFFER,
                "target": ">= 20000 msgs/s with none lost",
                "target_met": best >= 20_000,
                "load_average": os.getloadavg(),
                "machine": machine_info(),
            },
            indent=2,
        )
    )


if __name__ == "__main__":
    main()
