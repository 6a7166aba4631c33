"""Flooding daa-service: 500 intruders at 10 times the usual ADS-B rate, against a table of 50.

:class:`tests.support.hostile.TrafficFlood` flies the intruders (10 on collision courses, 50
vertically separated close passes, the rest passing at 1 km and more; every one reports once per
ownship fix, 10 Hz instead of ADS-B's ~1 Hz: 5,000 reports/s). The service runs in process with
a memory link and the default policy (policies/general). Reported: the largest track table and waiting room
seen, how often the table held exactly the 50 most threatening (known from the geometry) before
the first closest approach, decision latency (ownship fix → the setpoint's bytes, engaged,
decision instants), the whole handling of those fixes (COLLISION reports, sent after the
setpoint, included) and the cost of every fix,
ADS-B reports decoded and put in the table per CPU second (pymavlink parsing, done by the memory
link on injection, is not in it), memory, drops by
reason — beside the same service with 50 intruders at 1 Hz. Usage: ``python bench/flood.py``.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from bench._machine import machine_info
from bench.fuzz import rss_kib
from bench.service_latency import TimedLink
from daa_service.cli import configure_logging
from daa_service.policy import load_policy
from daa_service.service import Service
from daa_service.settings import ServiceSettings
from tests.support.hostile import TrafficFlood

POLICY = Path(__file__).resolve().parent.parent / "policies" / "general"
TICK_S = 0.1


def percentiles(values: list[float]) -> dict[str, float]:
    ms = np.array(values) * 1e3
    return {
        "count": int(ms.size),
        "p50_ms": round(float(np.percentile(ms, 50)), 4),
        "p99_ms": round(float(np.percentile(ms, 99)), 4),
        "max_ms": round(float(ms.max()), 4),
    }


def run(policy, intruders: int, reports_every: int, seconds: float, seed: int) -> dict:
    """``reports_every``: every intruder reports at every n-th fix (1: 10 Hz, 10: 1 Hz)."""
    flood = TrafficFlood(
        intruders=intruders, threats=min(10, intruders), apart=min(50, intruders // 5), seed=seed
    )
    clock = [0.0]
    link = TimedLink()
    settings = ServiceSettings(setpoint_mode="velocity", log_level="error")
    service = Service(settings, policy, link, clock=lambda: clock[0])
    link.inject(flood.vehicle.heartbeat())
    for message in link.recv(0.0):
        service.handle(message)
    expected = flood.most_threatening(settings.max_tracks)
    first_cpa_s = 19.0  # the collision courses reach their closest approach 20-28 s in
    decision_cpu, decision_fix_cpu, fix_cpu, report_cpu, reports = [], [], [], 0.0, 0
    most_threatening_held, checked, max_tracks, max_waiting = 0, 0, 0, 0
    rss_start = rss_kib()
    for tick in range(int(seconds / TICK_S)):
        t = round(tick * TICK_S, 6)
        clock[0] = t
        link.inject(flood.fix(t))
        (fix,) = link.recv(0.0)
        decisions = service.counters["decisions"]
        link.setpoint_at = None
        begin = time.thread_time()
        service.handle(fix)
        spent = time.thread_time() - begin
        fix_cpu.append(spent)
        if service.counters["decisions"] > decisions and link.setpoint_at is not None:
            decision_cpu.append(link.setpoint_at[1] - begin)
            decision_fix_cpu.append(spent)
        if tick % reports_every == 0:
            frames = flood.reports(t)[::-1]  # the collision courses report last
            for frame in frames:
                link.inject(frame)
            messages = link.recv(0.0)
            begin = time.thread_time()
            for message in messages:
                service.handle(message)
            report_cpu += time.thread_time() - begin
            reports += len(messages)
        max_tracks = max(max_tracks, len(service.tracks))
        max_waiting = max(max_waiting, service.tracks.waiting)
        if reports_every == 1 and 0.5 <= t < first_cpa_s:
            checked += 1
            most_threatening_held += {key[1] for key in service.tracks.keys} == expected
    stats = service.stats()
    return {
        "intruders": intruders,
        "report_rate_hz_per_intruder": round(1.0 / (TICK_S * reports_every), 1),
        "reports_per_s": round(intruders / (TICK_S * reports_every)),
        "vehicle_seconds": seconds,
        "max_tracks_setting": settings.max_tracks,
        "max_tracks_seen": max_tracks,
        "max_waiting_seen": max_waiting,
        "held_the_most_threatening": f"{most_threatening_held}/{checked} fixes" if checked else None,
        "decision_latency_cpu": percentiles(decision_cpu),
        "decision_fix_whole_cpu": percentiles(decision_fix_cpu),
        "every_fix_cpu": percentiles(fix_cpu),
        "reports_decoded_and_tracked_per_cpu_s": round(reports / report_cpu),
        "engagements": stats["counters"].get("engagements", 0),
        "dropped": stats["dropped"],
        "rss_growth_kib": rss_kib() - rss_start,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=30.0, help="vehicle seconds flown")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    torch.set_num_threads(1)
    configure_logging(ServiceSettings(log_level="error"))  # logs to stderr; stdout is the JSON
    policy = load_policy(POLICY)
    flood = run(policy, 500, 1, args.seconds, args.seed)
    usual = run(policy, 50, 10, args.seconds, args.seed)
    target_ms = 1.0
    print(
        json.dumps(
            {
                "benchmark": "flood",
                "what": "500 intruders at 10 Hz each (10x ADS-B's usual rate) into a table of 50, in process",
                "flood": flood,
                "usual_50_intruders_at_1_hz": usual,
                "target": f"decision latency p99 <= {target_ms} ms under the flood",
                "decision_p99_ms_under_flood": flood["decision_latency_cpu"]["p99_ms"],
                "target_met": flood["decision_latency_cpu"]["p99_ms"] <= target_ms,
                "peak_rss_kib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss,
                "note": "latency is CPU time of the service thread (time.thread_time): the machine is shared",
                "load_average": os.getloadavg(),
                "machine": machine_info(),
            },
            indent=2,
        )
    )


if __name__ == "__main__":
    main()
