"""The lossy relay itself, over real UDP on 127.0.0.1: every fault by its setting, seeded, bounded."""

from __future__ import annotations

import itertools
import json
import socket
import subprocess
import sys
import threading
import time

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sim.loopback.relay import Faults, MessageLog, Relay, RelayError, main, message_id

pytestmark = pytest.mark.timeout(60)


class Endpoint:
    """A UDP socket on 127.0.0.1 that records (arrival time, payload) in a thread."""

    def __init__(self) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.05)
        self.arrivals: list[tuple[float, bytes]] = []
        self.senders: list[tuple[str, int]] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._receive, daemon=True)
        self._thread.start()

    @property
    def address(self) -> tuple[str, int]:
        return self.sock.getsockname()

    def _receive(self) -> None:
        while not self._stop.is_set():
            try:
                data, sender = self.sock.recvfrom(65535)
            except TimeoutError:
                continue
            except OSError:
                return
            self.senders.append(sender)
            self.arrivals.append((time.monotonic(), data))

    def payloads(self, count: int, timeout_s: float = 10.0) -> list[bytes]:
        """What arrived, once ``count`` datagrams have (the relay and this thread may lag on a loaded
        machine); then a moment more, so that one more than expected would be seen too."""
        limit = time.monotonic() + timeout_s
        while len(self.arrivals) < count and time.monotonic() < limit:
            time.sleep(0.005)
        time.sleep(0.05)
        return [data for _, data in self.arrivals]

    def close(self) -> None:
        self._stop.set()
        self._thread.join(1.0)
        self.sock.close()


@pytest.fixture
def ends():
    vehicle, service = Endpoint(), Endpoint()
    yield vehicle, service
    vehicle.close()
    service.close()


def send(sender: Endpoint, to, count: int, pause_every: int = 50) -> list[tuple[float, bytes]]:
    sent = []
    for i in range(count):
        data = f"{i:06d}".encode()
        sent.append((time.monotonic(), data))
        sender.sock.sendto(data, to)
        if i % pause_every == pause_every - 1:
            time.sleep(0.002)  # let the relay keep up with the socket buffers
    return sent


def relay_for(service: Endpoint, faults: Faults | None = None, **kwargs) -> Relay:
    return Relay(("127.0.0.1", 0), service.address, faults or Faults(), **kwargs).start()


def settled(relay: Relay, received: int, timeout_s: float = 10.0) -> dict[str, int]:
    """The relay's counts towards the service once it has taken in ``received`` datagrams and
    forwarded or dropped every copy of them (nothing left in its queue)."""
    limit = time.monotonic() + timeout_s
    while time.monotonic() < limit:
        counts = relay.stats()["to_service"]
        taken = counts.get("received", 0) + counts.get("duplicated", 0)
        done = sum(counts.get(key, 0) for key in ("forwarded", "dropped_loss", "dropped_outage"))
        if counts.get("received", 0) >= received and done >= taken:
            return counts
        time.sleep(0.005)
    return relay.stats()["to_service"]


def test_loss_is_its_probability_and_the_same_seed_drops_the_same_datagrams(ends):
    vehicle, service = ends
    arrived = []
    for seed in (7, 7, 8):
        service.arrivals.clear()
        relay = relay_for(service, Faults(loss=0.2), seed=seed)
        send(vehicle, relay.address, 1000)
        counts = settled(relay, 1000)
        arrived.append(set(service.payloads(counts["forwarded"])))
        relay.stop()
        assert counts["received"] == 1000 and counts["forwarded"] + counts["dropped_loss"] == 1000
    assert 150 <= 1000 - len(arrived[0]) <= 250
    assert arrived[0] == arrived[1] and arrived[0] != arrived[2]


def test_delay_and_jitter_bound_each_datagram_and_jitter_reorders(ends):
    vehicle, service = ends
    relay = relay_for(service, Faults(delay_s=0.05, jitter_s=0.05))
    sent = dict((data, at) for at, data in send(vehicle, relay.address, 200, pause_every=1))
    service.payloads(200)
    relay.stop()
    delays = [at - sent[data] for at, data in service.arrivals]
    # Never early; how late beyond delay + jitter depends on the machine's load (wall clock).
    assert len(delays) == 200 and min(delays) >= 0.05
    order = [data for _, data in service.arrivals]
    assert order != sorted(order)  # jitter alone reorders


def test_duplicates_and_held_back_datagrams(ends):
    vehicle, service = ends
    relay = relay_for(service, Faults(duplicate=0.3, reorder=0.2, reorder_hold_s=0.03), seed=1)
    send(vehicle, relay.address, 300, pause_every=1)
    counts = settled(relay, 300)
    order = service.payloads(counts["forwarded"])
    relay.stop()
    assert len(order) == 300 + counts["duplicated"] and 60 <= counts["duplicated"] <= 120
    assert set(order) == {f"{i:06d}".encode() for i in range(300)}
    overtaken = sum(1 for a, b in itertools.pairwise(order) if a > b)
    assert overtaken >= 20 and counts["reordered"] >= 40


def test_answers_go_back_to_the_vehicle_and_an_outage_cuts_one_message_type_of_one_direction(ends):
    vehicle, service = ends
    log = MessageLog()
    relay = relay_for(service, tap=log)
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    heartbeat = mavlink.MAVLink_heartbeat_message(2, 3, 0, 0, 4, 3).pack(mav)
    fix = mavlink.MAVLink_global_position_int_message(1500, 0, 0, 0, 0, 0, 0, 0, 0).pack(mav)
    assert message_id(fix) == mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT and message_id(b"xx") is None
    for frame in (heartbeat, fix):
        vehicle.sock.sendto(frame, relay.address)
    service.payloads(2)
    outage = relay.cut("to_service", ["GLOBAL_POSITION_INT"])
    for frame in (heartbeat, fix):
        vehicle.sock.sendto(frame, relay.address)
    settled(relay, 4)
    service.payloads(3)
    relay.restore(outage)
    vehicle.sock.sendto(fix, relay.address)
    got = service.payloads(4)
    back = [m for _, d, m in log.messages if d == "to_vehicle"]
    relay.stop()
    assert got == [heartbeat, fix, heartbeat, fix]
    assert relay.stats()["to_service"]["dropped_outage"] == 1 and back == []
    assert log.vehicle_time_s(time.monotonic()) == 1.5

    answering = relay_for(service)
    service.sock.sendto(fix, answering.back.getsockname())  # before the vehicle spoke: nobody to tell
    wait = time.monotonic() + 2.0
    while not answering.stats()["to_vehicle"].get("no_vehicle_yet") and time.monotonic() < wait:
        time.sleep(0.01)
    vehicle.sock.sendto(heartbeat, answering.address)
    service.payloads(5)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as stranger:  # only the service is answered
        stranger.sendto(heartbeat, service.senders[-1])
    service.sock.sendto(fix, service.senders[-1])  # the service answers whoever wrote to it
    assert vehicle.payloads(1) == [fix] and answering.stats()["to_vehicle"]["no_vehicle_yet"] == 1
    answering.stop()


def test_the_queue_is_bounded_and_the_relay_stops_by_itself(ends):
    vehicle, service = ends
    relay = relay_for(service, Faults(delay_s=5.0), max_queue=10, duration_s=2.0)
    send(vehicle, relay.address, 50)
    assert relay.wait(30.0)  # stopped after duration_s, with datagrams still queued
    counts = relay.stats()["to_service"]
    relay.stop()
    assert counts["dropped_queue_full"] == 40 and counts.get("forwarded", 0) == 0

    counted = relay_for(service, max_datagrams=5)
    send(vehicle, counted.address, 20)
    assert counted.wait(30.0) and counted.stats()["to_service"]["received"] == 5
    counted.stop()


def test_only_loopback_addresses_and_valid_settings(capsys):
    with pytest.raises(RelayError, match="not a loopback address"):
        Relay(("127.0.0.1", 0), ("192.0.2.1", 14550))
    with pytest.raises(RelayError, match="not a probability"):
        Faults(loss=1.5)
    for args, message in [
        (["--to", "10.1.2.3:14550"], "not a loopback address"),
        (["--jitter-ms", "-5"], "jitter_s -0.005 is not a finite number >= 0"),
        (["--outage-messages", "NO_SUCH_MESSAGE"], "unknown MAVLink message 'NO_SUCH_MESSAGE'"),
    ]:
        assert main(["--listen", "127.0.0.1:0", *args]) == 2
        err = capsys.readouterr().err
        assert err.startswith("daa-relay: ") and message in err and len(err.splitlines()) == 1


def test_command_line_relays_and_reports_its_counts(ends, udp_port):
    vehicle, service = ends
    port = udp_port()
    process = subprocess.Popen(
        [sys.executable, "-m", "sim.loopback.relay", "--listen", f"127.0.0.1:{port}", "--to",
         f"127.0.0.1:{service.address[1]}", "--duration", "2", "--loss", "0.5", "--seed", "3"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    while process.poll() is None:
        vehicle.sock.sendto(b"ping", ("127.0.0.1", port))
        time.sleep(0.005)
    out, err = process.communicate(timeout=30)
    assert process.returncode == 0, err
    report = json.loads(out)
    counts = report["counts"]["to_service"]
    assert report["faults"]["loss"] == 0.5 and report["seed"] == 3
    assert counts["received"] > 50 and counts["forwarded"] + counts["dropped_loss"] == counts["received"]
    assert len(service.payloads(counts["forwarded"])) == counts["forwarded"]
