"""Fuzzing daa-service: a million hostile frames, frames/s, drops by kind, and memory.

In process: frames of :class:`tests.support.hostile.HostileFrames` (random bytes, bit-flipped,
truncated, extreme values, duplicate ICAO) go through the path of the socket link — one
pymavlink ``parse_buffer`` per datagram (robust parsing, as ``mavutil`` sets it), then
``Service.handle`` — via :class:`~daa_service.link.MemoryLink`, with the service's wall-clock
duties (``tick``) every 100 frames. Only that is timed (generating the frames is not). Memory:
resident set size along the run, and tracemalloc's peak over a sample. Over real UDP on 127.0.0.1
a sample is sent by another process to a service on a real ``MavlinkLink`` (``Service.run``).
Usage: ``python bench/fuzz.py [--frames N] [--udp-frames N]``.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import os
import resource
import socket
import sys
import time
import tracemalloc
from collections import Counter
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from bench._machine import machine_info
from daa_service.cli import configure_logging
from daa_service.link import MavlinkLink, MemoryLink
from daa_service.policy import load_policy
from daa_service.service import Service
from daa_service.settings import ServiceSettings
from tests.support.hostile import HostileFrames
from tests.support.vehicle import ScriptedVehicle

POLICY = Path(__file__).resolve().parent.parent / "policies" / "head-on"
CHUNK = 10_000


def rss_kib() -> int:
    with open("/proc/self/status") as status:
        return next(int(line.split()[1]) for line in status if line.startswith("VmRSS:"))


def in_process(policy, frames: int, seed: int) -> dict:
    link = MemoryLink()
    service = Service(ServiceSettings(log_level="error"), policy, link)
    link.inject(ScriptedVehicle().heartbeat())  # the real autopilot, there first
    hostile = HostileFrames(seed)
    kinds: Counter[str] = Counter()
    seconds, done, rss = 0.0, 0, {}
    checkpoints = {frames // 10, frames // 2, frames}
    while done < frames:
        chunk = list(hostile.frames(min(CHUNK, frames - done)))
        kinds.update(kind for kind, _ in chunk)
        begin = time.perf_counter()
        for i, (_kind, frame) in enumerate(chunk):
            link.inject(frame)
            for message in link.recv(0.0):
                service.handle(message)
            if i % 100 == 0:
                service.tick()
        seconds += time.perf_counter() - begin
        done += len(chunk)
        if done in checkpoints:
            rss[f"after_{done}_frames"] = rss_kib()
    tracemalloc.start()
    for _kind, frame in hostile.frames(50_000):
        link.inject(frame)
        for message in link.recv(0.0):
            service.handle(message)
    traced_peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    stats = service.stats()
    return {
        "frames": frames,
        "frames_by_kind": dict(kinds),
        "seconds": round(seconds, 2),
        "frames_per_s": round(frames / seconds),
        "messages_handled": stats["counters"]["received"],
        "handler_errors": stats["counters"].get("handler_error", 0),
        "dropped_by_kind": dict(sorted(stats["dropped"].items(), key=lambda kv: -kv[1])),
        "flagged": stats["flagged"],
        "tracks_at_end": stats["tracks"],
        "heartbeats_sent": stats["counters"].get("heartbeats", 0),
        "rss_kib": rss,
        "rss_growth_second_half_kib": rss[f"after_{frames}_frames"] - rss[f"after_{frames // 2}_frames"],
        "tracemalloc_peak_kib_over_50k_more_frames": round(traced_peak / 1024),
        "peak_rss_kib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss,
    }


def send_frames(port: int, count: int, seed: int, rate: float) -> None:
    """Sender process: the autopilot's heartbeat, then ``count`` hostile frames at ``rate``/s."""
    frames = [frame for _kind, frame in HostileFrames(seed).frames(count)]
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as out:
        out.sendto(ScriptedVehicle().heartbeat(), ("127.0.0.1", port))
        time.sleep(0.2)
        begin = time.monotonic()
        for i in range(0, count, 100):
            time.sleep(max(0.0, begin + i / rate - time.monotonic()))
            for frame in frames[i : i + 100]:
                out.sendto(frame, ("127.0.0.1", port))


def udp_errors() -> int:
    """RcvbufErrors of the whole host (/proc/net/snmp): datagrams the kernel dropped, buffer full."""
    with open("/proc/net/snmp") as snmp:
        rows = [line.split() for line in snmp if line.startswith("Udp:")]
    return int(rows[1][rows[0].index("RcvbufErrors")])


def over_udp(policy, frames: int, seed: int, rate: float) -> dict:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    link = MavlinkLink(f"udp:127.0.0.1:{port}", 1, 196, ServiceSettings().receive_buffer_bytes)
    service = Service(ServiceSettings(log_level="error"), policy, link)
    errors_before = udp_errors()
    sender = multiprocessing.get_context("fork").Process(target=send_frames, args=(port, frames, seed, rate))
    begin = time.monotonic()
    sender.start()
    idle = {"since": time.monotonic()}

    def done() -> bool:
        if sender.is_alive() or service.counters["received"] != idle.get("count"):
            idle.update(count=service.counters["received"], since=time.monotonic())
            return False
        return time.monotonic() - idle["since"] > 1.0

    service.run(done)
    wall = time.monotonic() - begin - 1.0
    sender.join()
    link.close()
    stats = service.stats()
    return {
        "frames_sent": frames,
        "offered_per_s": rate,
        "messages_handled": stats["counters"]["received"],
        "handler_errors": stats["counters"].get("handler_error", 0),
        "heartbeats_sent": stats["counters"].get("heartbeats", 0),
        "wall_s": round(wall, 2),
        "host_udp_receive_buffer_errors": udp_errors() - errors_before,
        "dropped_by_kind": dict(sorted(stats["dropped"].items(), key=lambda kv: -kv[1])[:12]),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=1_000_000)
    parser.add_argument("--udp-frames", type=int, default=100_000)
    parser.add_argument("--udp-rate", type=float, default=10_000.0)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    torch.set_num_threads(1)
    configure_logging(ServiceSettings(log_level="error"))  # logs to stderr; stdout is the JSON
    policy = load_policy(POLICY)
    print(
        json.dumps(
            {
                "benchmark": "fuzz",
                "what": "hostile MAVLink frames into daa-service: in process through the socket link's "
                "parse path (the 1M figure), and a sample over real loopback UDP",
                "in_process": in_process(policy, args.frames, args.seed),
                "udp": over_udp(policy, args.udp_frames, args.seed + 1, args.udp_rate),
                "load_average": os.getloadavg(),
                "machine": machine_info(),
            },
            indent=2,
        )
    )


if __name__ == "__main__":
    main()
