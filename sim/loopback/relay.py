"""``daa-relay``: a lossy UDP relay between a vehicle (or ``daa-sim``) and a MAVLink program, for testing.

    daa-service --mavlink udp:127.0.0.1:14550 &
    daa-relay --listen 127.0.0.1:14551 --to 127.0.0.1:14550 --loss 0.2 --jitter-ms 300 --seed 1 &
    daa-sim --mavlink udpout:127.0.0.1:14551 --scenario head-on

The vehicle side sends to ``--listen``; the relay forwards each datagram to ``--to`` from a socket
of its own and sends what comes back to the vehicle's address (the last one it heard). Each
direction, ``to_service`` and ``to_vehicle``, applies the same :class:`Faults` to every datagram,
with its own random stream seeded from ``seed``: dropped with probability ``loss``; otherwise
delayed by ``delay_s`` plus a uniform draw in ``[0, jitter_s]`` (so jitter alone reorders), held
back a further ``reorder_hold_s`` with probability ``reorder`` (later datagrams overtake it), and
sent twice with probability ``duplicate`` (the copy with a delay of its own). An :class:`Outage`
drops one direction's datagrams, all or only some MAVLink message types (the first frame's id),
for a window of time: scheduled, or opened and closed on command (:meth:`Relay.cut`).

Bounds: at most ``max_queue`` datagrams wait per direction (beyond that they are dropped and
counted); the relay stops by itself after ``duration_s`` or ``max_datagrams`` received. It only
talks to loopback addresses: it is a test tool, not a router. Times are wall-clock
(``time.monotonic``): at ``--speedup S`` a wall delay ``d`` is ``S·d`` of vehicle time.
"""

from __future__ import annotations

import argparse
import heapq
import ipaddress
import json
import math
import random
import selectors
import signal
import socket
import sys
import threading
import time
from collections import Counter
from collections.abc import Callable, Iterable
from dataclasses import asdict, dataclass, field

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from daa_service import mavlink_units as units

DIRECTIONS = ("to_service", "to_vehicle")
MAX_DATAGRAM = 65_535
POLL_S = 0.05


class RelayError(Exception):
    """Settings the relay cannot use; the message is for the user."""


@dataclass(frozen=True)
class Faults:
    """What happens to the datagrams of one direction."""

    loss: float = 0.0
    """Probability that a datagram is dropped."""
    delay_s: float = 0.0
    """Fixed one-way delay."""
    jitter_s: float = 0.0
    """Extra delay, uniform in [0, jitter_s], drawn per datagram."""
    duplicate: float = 0.0
    """Probability that a datagram is sent twice."""
    reorder: float = 0.0
    """Probability that a datagram is held back ``reorder_hold_s`` more, so that later ones overtake it."""
    reorder_hold_s: float = 0.05

    def __post_init__(self) -> None:
        for name in ("loss", "duplicate", "reorder"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise RelayError(f"{name} {getattr(self, name)} is not a probability within 0-1")
        for name in ("delay_s", "jitter_s", "reorder_hold_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise RelayError(f"{name} {value} is not a finite number >= 0")


@dataclass
class Outage:
    """Drop ``direction``'s datagrams (only ``message_ids`` if given) from ``start`` until ``end``."""

    direction: str
    start: float
    end: float = math.inf
    message_ids: frozenset[int] | None = None

    def drops(self, direction: str, message_id: int | None, now: float) -> bool:
        return (
            direction == self.direction
            and self.start <= now < self.end
            and (self.message_ids is None or message_id in self.message_ids)
        )


@dataclass(frozen=True)
class Captured:
    """A datagram as it was delivered: wall time (``time.monotonic``), direction, bytes."""

    wall_s: float
    direction: str
    data: bytes


@dataclass
class _Direction:
    faults: Faults
    rng: random.Random
    counts: Counter[str] = field(default_factory=Counter)
    queued: int = 0


def message_id(data: bytes) -> int | None:
    """The message id of the first MAVLink 1 or 2 frame in a datagram, None if it is not one."""
    if len(data) >= 10 and data[0] == mavlink.PROTOCOL_MARKER_V2:
        return data[7] | data[8] << 8 | data[9] << 16
    if len(data) >= 6 and data[0] == mavlink.PROTOCOL_MARKER_V1:
        return data[5]
    return None


def message_ids(names: Iterable[str]) -> frozenset[int]:
    """MAVLink message ids by name (``GLOBAL_POSITION_INT``); :class:`RelayError` for unknown ones."""
    ids = set()
    for name in names:
        number = getattr(mavlink, f"MAVLINK_MSG_ID_{name.strip().upper()}", None)
        if number is None:
            raise RelayError(f"unknown MAVLink message {name.strip()!r}")
        ids.add(number)
    return frozenset(ids)


class MessageLog:
    """A relay tap that decodes what is delivered: ``(wall_s, direction, message)``, at most ``limit``."""

    def __init__(self, limit: int = 500_000) -> None:
        self.limit = limit
        self.messages: list[tuple[float, str, object]] = []
        self._parsers = {direction: mavlink.MAVLink(None) for direction in DIRECTIONS}
        for parser in self._parsers.values():
            parser.robust_parsing = True

    def __call__(self, item: Captured) -> None:
        for message in self._parsers[item.direction].parse_buffer(item.data) or ():
            if len(self.messages) < self.limit and message.get_type() != "BAD_DATA":
                self.messages.append((item.wall_s, item.direction, message))

    def find(self, direction: str, kind: str, after: float = -math.inf, before: float = math.inf) -> list:
        """``(wall_s, message)`` of one direction and message type delivered in (after, before)."""
        return [
            (wall, message)
            for wall, way, message in list(self.messages)
            if way == direction and after < wall < before and message.get_type() == kind
        ]

    def vehicle_time_s(self, wall_s: float) -> float | None:
        """Vehicle time of the latest GLOBAL_POSITION_INT delivered to the service by ``wall_s``."""
        fixes = self.find("to_service", "GLOBAL_POSITION_INT", before=math.nextafter(wall_s, math.inf))
        return units.ms_to_s(fixes[-1][1].time_boot_ms) if fixes else None


def _loopback(address: tuple[str, int], what: str) -> tuple[str, int]:
    host, port = address
    try:
        loopback = ipaddress.ip_address(host).is_loopback
    except ValueError:
        loopback = False
    if not loopback:
        raise RelayError(f"{what} {host}:{port} is not a loopback address (the relay is a test tool)")
    if not 0 <= port <= 65_535:
        raise RelayError(f"{what} port {port} is not within 0-65535")
    return host, port


class Relay:
    """The relay; :meth:`start` runs it in a thread (or :meth:`run` in this one) until it stops itself."""

    def __init__(
        self,
        listen: tuple[str, int],
        target: tuple[str, int],
        faults: Faults | dict[str, Faults] = Faults(),
        seed: int = 0,
        outages: Iterable[Outage] = (),
        max_queue: int = 4096,
        duration_s: float = 600.0,
        max_datagrams: int = 10_000_000,
        tap: Callable[[Captured], None] | None = None,
    ) -> None:
        per_direction = faults if isinstance(faults, dict) else dict.fromkeys(DIRECTIONS, faults)
        self.directions = {
            name: _Direction(per_direction.get(name, Faults()), random.Random(f"{seed}:{name}"))
            for name in DIRECTIONS
        }
        self.target = _loopback(target, "--to")
        self.max_queue = max_queue
        self.duration_s = duration_s
        self.max_datagrams = max_datagrams
        self.tap = tap
        """Called (in the relay's thread) with every datagram delivered."""
        self._outages = list(outages)
        self._lock = threading.Lock()
        self._queue: list[tuple[float, int, str, bytes]] = []
        self._sequence = 0
        self._received = 0
        self._vehicle: tuple[str, int] | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.started = time.monotonic()
        self.front = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.back = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.front.bind(_loopback(listen, "--listen"))
            self.back.bind((self.target[0], 0))
        except OSError as error:
            self.close()
            raise RelayError(f"cannot listen on {listen[0]}:{listen[1]}: {error}") from None
        for sock in (self.front, self.back):
            sock.setblocking(False)

    @property
    def address(self) -> tuple[str, int]:
        """Where the vehicle side sends (useful when ``listen`` asked for port 0)."""
        return self.front.getsockname()

    # ---- control ------------------------------------------------------------------------

    def cut(self, direction: str, messages: Iterable[str] | None = None) -> Outage:
        """Start dropping ``direction`` (only ``messages`` if given) now, until :meth:`restore`."""
        if direction not in DIRECTIONS:
            raise RelayError(f"direction {direction!r} is not one of {', '.join(DIRECTIONS)}")
        outage = Outage(
            direction, time.monotonic(), message_ids=None if messages is None else message_ids(messages)
        )
        with self._lock:
            self._outages.append(outage)
        return outage

    def restore(self, outage: Outage) -> None:
        """End ``outage`` now."""
        with self._lock:
            outage.end = min(outage.end, time.monotonic())

    def start(self) -> Relay:
        self._thread = threading.Thread(target=self.run, name="daa-relay", daemon=True)
        self._thread.start()
        return self

    def wait(self, timeout_s: float) -> bool:
        """Wait up to ``timeout_s`` for the thread to end by itself; whether it has."""
        if self._thread is not None:
            self._thread.join(timeout_s)
        return self._thread is None or not self._thread.is_alive()

    def request_stop(self) -> None:
        """Ask the loop to end (safe from a signal handler)."""
        self._stop.set()

    def stop(self) -> None:
        """End the loop, wait for its thread, close the sockets."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(5.0)
        self.close()

    def close(self) -> None:
        self.front.close()
        self.back.close()

    def __enter__(self) -> Relay:
        return self.start()

    def __exit__(self, *_exc) -> None:
        self.stop()

    def stats(self) -> dict[str, dict[str, int]]:
        """Counts per direction: received, forwarded, and why datagrams were dropped, copied or held."""
        with self._lock:
            return {name: dict(d.counts) for name, d in self.directions.items()}

    # ---- loop ---------------------------------------------------------------------------

    def run(self) -> None:
        """Relay until stopped, ``duration_s`` has passed or ``max_datagrams`` were received."""
        selector = selectors.DefaultSelector()
        selector.register(self.front, selectors.EVENT_READ, "to_service")
        selector.register(self.back, selectors.EVENT_READ, "to_vehicle")
        end = self.started + self.duration_s
        try:
            while not self._stop.is_set() and self._received < self.max_datagrams:
                now = time.monotonic()
                if now >= end:
                    break
                wait = min(POLL_S, end - now)
                if self._queue:
                    wait = max(0.0, min(wait, self._queue[0][0] - now))
                for key, _ in selector.select(wait):
                    self._drain(key.fileobj, key.data)
                self._deliver(time.monotonic())
        finally:
            selector.close()

    def _drain(self, sock: socket.socket, direction: str) -> None:
        while self._received < self.max_datagrams:
            try:
                data, sender = sock.recvfrom(MAX_DATAGRAM)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:  # e.g. an ICMP error reported on the socket
                self.directions[direction].counts["socket_errors"] += 1
                return
            if direction == "to_service":
                self._vehicle = sender
            elif sender != self.target:
                continue  # only the target's answers go back
            self._received += 1
            self._accept(direction, data, time.monotonic())

    def _accept(self, direction: str, data: bytes, now: float) -> None:
        state = self.directions[direction]
        faults, rng = state.faults, state.rng
        with self._lock:
            state.counts["received"] += 1
            ident = message_id(data)
            if any(outage.drops(direction, ident, now) for outage in self._outages):
                state.counts["dropped_outage"] += 1
                return
            if rng.random() < faults.loss:
                state.counts["dropped_loss"] += 1
                return
            copies = 1
            if rng.random() < faults.duplicate:
                copies = 2
                state.counts["duplicated"] += 1
            for _ in range(copies):
                delay = faults.delay_s + rng.uniform(0.0, faults.jitter_s)
                if rng.random() < faults.reorder:
                    delay += faults.reorder_hold_s
                    state.counts["reordered"] += 1
                if state.queued >= self.max_queue:
                    state.counts["dropped_queue_full"] += 1
                    continue
                state.queued += 1
                self._sequence += 1
                heapq.heappush(self._queue, (now + delay, self._sequence, direction, data))

    def _deliver(self, now: float) -> None:
        while self._queue and self._queue[0][0] <= now:
            _, _, direction, data = heapq.heappop(self._queue)
            state = self.directions[direction]
            state.queued -= 1
            if direction == "to_service":
                sock, address = self.back, self.target
            else:
                sock, address = self.front, self._vehicle
            if address is None:  # the service spoke before the vehicle did: nobody to send it to
                state.counts["no_vehicle_yet"] += 1
                continue
            try:
                sock.sendto(data, address)
            except OSError:  # the peer's port closed (ICMP) or the socket buffer is full
                state.counts["send_errors"] += 1
                continue
            state.counts["forwarded"] += 1
            if self.tap is not None:
                self.tap(Captured(now, direction, data))


# ---- command line -----------------------------------------------------------------------


def _address(text: str) -> tuple[str, int]:
    host, _, port = text.rpartition(":")
    try:
        return host, int(port)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not HOST:PORT") from None


def _outage(text: str) -> tuple[float, float]:
    start, _, duration = text.partition("+")
    try:
        values = float(start), float(duration)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not START+DURATION (seconds)") from None
    if not all(math.isfinite(v) and v >= 0 for v in values):
        raise argparse.ArgumentTypeError(f"{text!r}: start and duration must be finite and >= 0")
    return values


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="daa-relay",
        description="Relay UDP between a vehicle and a MAVLink program on 127.0.0.1, losing, delaying, "
        "duplicating and reordering datagrams on purpose. Prints its counts as JSON when it stops.",
    )
    parser.add_argument(
        "--listen", type=_address, default=("127.0.0.1", 14551), help="HOST:PORT the vehicle sends to"
    )
    parser.add_argument("--to", type=_address, default=("127.0.0.1", 14550), help="HOST:PORT of the program")
    parser.add_argument("--loss", type=float, default=0.0, help="probability of dropping a datagram")
    parser.add_argument("--delay-ms", type=float, default=0.0, help="fixed one-way delay")
    parser.add_argument("--jitter-ms", type=float, default=0.0, help="extra delay, uniform in [0, J]")
    parser.add_argument(
        "--duplicate", type=float, default=0.0, help="probability of sending a datagram twice"
    )
    parser.add_argument("--reorder", type=float, default=0.0, help="probability of holding a datagram back")
    parser.add_argument("--reorder-hold-ms", type=float, default=50.0, help="how long a held datagram waits")
    parser.add_argument("--seed", type=int, default=0, help="seed of the random draws")
    parser.add_argument(
        "--outage",
        type=_outage,
        action="append",
        default=[],
        metavar="START+DURATION",
        help="drop the --outage-direction for DURATION seconds from START seconds after the relay starts",
    )
    parser.add_argument("--outage-direction", choices=DIRECTIONS, default="to_service")
    parser.add_argument("--outage-messages", help="comma-separated MAVLink message names (default: all)")
    parser.add_argument(
        "--max-queue", type=int, default=4096, help="datagrams waiting per direction, at most"
    )
    parser.add_argument("--duration", type=float, default=3600.0, help="stop after this many seconds")
    parser.add_argument(
        "--max-datagrams", type=int, default=10_000_000, help="stop after receiving this many"
    )
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        faults = Faults(
            loss=args.loss,
            delay_s=args.delay_ms / 1000.0,
            jitter_s=args.jitter_ms / 1000.0,
            duplicate=args.duplicate,
            reorder=args.reorder,
            reorder_hold_s=args.reorder_hold_ms / 1000.0,
        )
        if not (math.isfinite(args.duration) and args.duration > 0):
            raise RelayError(f"--duration {args.duration} is not a positive number")
        if args.max_queue < 1 or args.max_datagrams < 1:
            raise RelayError("--max-queue and --max-datagrams must be at least 1")
        ids = None if args.outage_messages is None else message_ids(args.outage_messages.split(","))
        now = time.monotonic()
        outages = [Outage(args.outage_direction, now + s, now + s + d, ids) for s, d in args.outage]
        relay = Relay(
            args.listen,
            args.to,
            faults,
            args.seed,
            outages,
            max_queue=args.max_queue,
            duration_s=args.duration,
            max_datagrams=args.max_datagrams,
        )
    except RelayError as error:
        print(f"daa-relay: {error}", file=sys.stderr)
        return 2
    signal.signal(signal.SIGTERM, lambda _number, _frame: relay.request_stop())
    try:
        relay.run()
    except KeyboardInterrupt:
        pass
    finally:
        relay.close()
    print(json.dumps({"faults": asdict(faults), "seed": args.seed, "counts": relay.stats()}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
