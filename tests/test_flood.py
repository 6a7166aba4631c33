"""Load: 500 intruders at 10 times the usual ADS-B rate, for a table of 50 tracks.

Behaviour only (timings are in ``bench/flood.py``): the table stays within its bound, it holds
the most threatening tracks (known from the flood's geometry, not from the service's arithmetic),
newcomers waiting for a place are bounded, the service engages and decides, and over real UDP it
keeps its heartbeat while flooded.
"""

from __future__ import annotations

import socket
import threading
import time

import pytest
import torch

from daa_service.core.observation import RelativePositionSpec
from daa_service.link import MavlinkLink, MemoryLink
from daa_service.policy import Policy, PolicyMetadata
from daa_service.policy.network import NetworkSpec, QNetwork
from daa_service.service import Service
from daa_service.settings import ServiceSettings
from tests.support.hostile import TrafficFlood

torch.set_num_threads(1)
TICK_S = 0.1  # ownship fixes at 10 Hz; every intruder reports once per fix: 10 Hz instead of 1 Hz


@pytest.fixture(scope="module")
def policy() -> Policy:
    spec = RelativePositionSpec()
    network = QNetwork(NetworkSpec(input_size=spec.size, output_size=5))
    return Policy.from_network(network, PolicyMetadata(observation=spec, dt_s=1.0, network=network.spec))


def _icaos(service: Service) -> set[int]:
    return {key[1] for key in service.tracks.keys}


def test_500_intruders_at_10x_rate_keep_the_table_bounded_and_the_most_threatening(policy):
    flood = TrafficFlood(intruders=500, threats=10, apart=50)
    link, clock = MemoryLink(), [0.0]
    settings = ServiceSettings(setpoint_mode="velocity", max_tracks=50)
    service = Service(settings, policy, link, clock=lambda: clock[0])
    link.inject(flood.vehicle.heartbeat())
    expected = flood.most_threatening(50)
    assert len(expected & set(flood.icao[:10].tolist())) == 10  # every collision course among them
    for tick in range(40):
        t = 10.0 + tick * TICK_S
        clock[0] = tick * TICK_S
        link.inject(flood.fix(t))
        for frame in reversed(flood.reports(t)):  # the collision courses last; tslc 0
            link.inject(frame)
        for message in link.recv(0.0):
            service.handle(message)
            assert len(service.tracks) <= 50 and service.tracks.waiting <= 50
        if tick >= 1:  # from the first projection after every intruder reported
            assert _icaos(service) == expected, tick
    stats = service.stats()
    assert stats["counters"]["received"] == 1 + 40 + 40 * 500
    assert stats["dropped"]["table_full"] > 10_000 and not stats["flagged"]
    assert service.counters["engagements"] == 1 and service.counters["decisions"] >= 3
    assert len(service.alerts.keys) == 50
    assert len(service.collisions._last_threat) <= 50


@pytest.mark.timeout(60)
def test_flooded_over_udp_the_service_keeps_its_heartbeat_and_its_bounds(policy, udp_port):
    flood = TrafficFlood(intruders=500, threats=10, apart=50, seed=1)
    port = udp_port()
    link = MavlinkLink(f"udp:127.0.0.1:{port}", 1, 196, receive_buffer_bytes=1 << 20)
    service = Service(ServiceSettings(setpoint_mode="velocity", ownship_stale_s=5.0), policy, link)
    ticks = [
        (10.0 + i * TICK_S, [flood.fix(10.0 + i * TICK_S), *flood.reports(10.0 + i * TICK_S)])
        for i in range(30)
    ]
    sent = [0]

    def send() -> None:  # 5,000 reports and 10 fixes per second of wall time, for 3 s
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as out:
            out.sendto(flood.vehicle.heartbeat(), ("127.0.0.1", port))
            sent[0] += 1
            begin = time.monotonic()
            for i, (_t, frames) in enumerate(ticks):
                time.sleep(max(0.0, begin + i * TICK_S - time.monotonic()))
                for frame in frames:
                    out.sendto(frame, ("127.0.0.1", port))
                    sent[0] += 1

    sender = threading.Thread(target=send, daemon=True)
    stop_at = time.monotonic() + 4.0
    sender.start()
    try:
        service.run(lambda: time.monotonic() > stop_at)
    finally:
        sender.join(5.0)
        link.close()
    assert sent[0] == 1 + 30 * 501
    assert 0 < service.counters["received"] <= sent[0]  # what was not read, the kernel dropped
    assert service.counters["heartbeats"] >= 2  # not silent though flooded (1 Hz over 4 s unloaded)
    assert len(service.tracks) <= 50 and service.tracks.waiting <= 50
    assert _icaos(service) == flood.most_threatening(50)
