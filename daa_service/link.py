"""The link: the only module that opens sockets (or serial ports), via pymavlink.

A link gives the service decoded pymavlink messages (``recv``) and sends the messages it builds
(``send``), packing them as MAVLink 2 from the service's system and component id.
:class:`MemoryLink` is the same interface without a socket, for tests and benchmarks.
"""

from __future__ import annotations

import errno
import os
import socket
from collections import deque
from typing import Any, NamedTuple, Protocol

os.environ["MAVLINK20"] = "1"  # before mavutil is imported: MAVLink 2 framing

from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from daa_service.signing import Signing

MAX_BATCH = 256
"""Most messages one ``recv`` returns, so the service keeps its wall-clock duties under a flood."""


UDP_PEER_TIMEOUT_S = 10.0
"""A listening UDP link stops answering a peer it has not heard from for this long (one is kept)."""


_ADSB = mavlink2.MAVLink_adsb_vehicle_message
_ADSB_PAYLOAD = _ADSB.unpacker.size
_ADSB_CRC_EXTRA = bytes([_ADSB.crc_extra])
_ADSB_ID = _ADSB.id.to_bytes(3, "little")
_MAVLINK2_MAGIC = 0xFD
_HEADER, _CRC = 10, 2


class AdsbFrame(NamedTuple):
    """ADSB_VEHICLE as :func:`parse_datagram`'s fast path gives it: pymavlink's field names and values."""

    ICAO_address: int
    lat: int
    lon: int
    altitude: int
    heading: int
    hor_velocity: int
    ver_velocity: int
    flags: int
    squawk: int
    altitude_type: int
    callsign: str
    emitter_type: int
    tslc: int
    src_system: int
    src_component: int

    def get_type(self) -> str:
        return "ADSB_VEHICLE"

    def get_srcSystem(self) -> int:
        return self.src_system

    def get_srcComponent(self) -> int:
        return self.src_component


assert list(AdsbFrame._fields[:-2]) == _ADSB.ordered_fieldnames, "pymavlink's ADSB_VEHICLE layout changed"


def parse_datagram(parser: Any, data: bytes, fast: bool = True) -> list[Any]:
    """The messages of one datagram, through ``parser`` (a pymavlink ``MAVLink``).

    Fast path (``fast`` and nothing left in the parser from earlier datagrams): a datagram that is
    exactly one unsigned MAVLink 2 ADSB_VEHICLE frame with a valid checksum is unpacked directly
    into an :class:`AdsbFrame` — the same fields and values pymavlink gives, without its
    per-message machinery (a quarter of the cost). Everything else goes to pymavlink. Not for
    signed links: unsigned frames must be refused there.
    """
    if fast and len(data) >= _HEADER + _CRC and data[0] == _MAVLINK2_MAGIC and not parser.buf_len():
        length = data[1]
        if (
            data[2] == 0  # incompat flags: not signed
            and data[7:10] == _ADSB_ID
            and len(data) == _HEADER + length + _CRC
            and length <= _ADSB_PAYLOAD
            and _crc16(data[1 : _HEADER + length] + _ADSB_CRC_EXTRA) == data[-2] | data[-1] << 8
        ):
            fields = list(_ADSB.unpacker.unpack(data[_HEADER:-_CRC] + bytes(_ADSB_PAYLOAD - length)))
            fields[10] = fields[10].split(b"\x00", 1)[0].decode("ascii", errors="replace")  # as pymavlink
            return [AdsbFrame(*fields, data[5], data[6])]
    return parser.parse_buffer(data) or []


def _crc16(data: bytes) -> int:
    """MAVLink's CRC-16/MCRF4XX, by the C routine pymavlink uses when it has it."""
    if mavlink2.mcrf4xx is not None:
        return mavlink2.mcrf4xx(data, 0xFFFF)
    return mavlink2.x25crc(data).crc


class LinkError(Exception):
    """The connection cannot be opened; the message is meant for the user."""

    def __init__(self, message: str, port_in_use: bool = False) -> None:
        super().__init__(message)
        self.port_in_use = port_in_use


class Link(Protocol):
    def recv(self, timeout_s: float) -> list[Any]:
        """Messages received, waiting up to ``timeout_s`` for the first one."""

    def send(self, message: Any) -> None: ...

    def close(self) -> None: ...


class MavlinkLink:
    """A pymavlink connection (``udp:``, ``udpin:``, ``udpout:``, ``tcp:``, serial, …).

    With ``signing_key`` (32 bytes) everything sent is signed and anything received without a
    valid signature is refused (:mod:`daa_service.signing`; counts in ``signing.refused``).
    """

    def __init__(
        self,
        connection: str,
        system_id: int,
        component_id: int,
        receive_buffer_bytes: int | None = None,
        signing_key: bytes | None = None,
    ) -> None:
        try:
            self._conn = mavutil.mavlink_connection(
                connection,
                source_system=system_id,
                source_component=component_id,
                dialect="ardupilotmega",
                autoreconnect=True,
                udp_timeout=UDP_PEER_TIMEOUT_S,
            )
        except (OSError, ValueError) as error:
            in_use = isinstance(error, OSError) and error.errno == errno.EADDRINUSE
            raise LinkError(f"cannot open MAVLink connection {connection!r}: {error}", in_use) from None
        sock = getattr(self._conn, "port", None)
        self._datagrams = isinstance(self._conn, mavutil.mavudp)
        if receive_buffer_bytes is not None and isinstance(sock, socket.socket):
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, receive_buffer_bytes)
        self.signing = Signing(self._conn.mav, signing_key) if signing_key is not None else None
        self.sent = 0

    def recv(self, timeout_s: float) -> list[Any]:
        messages = self._drain()
        if not messages and timeout_s > 0 and self._conn.select(timeout_s):
            messages = self._drain()
        return messages

    def send(self, message: Any) -> None:
        self._conn.mav.send(message)
        self.sent += 1

    def close(self) -> None:
        self._conn.close()

    def _drain(self) -> list[Any]:
        messages: list[Any] = []
        if self._datagrams:
            # One datagram at a time straight into the parser: pymavlink's per-message
            # bookkeeping in recv_msg (which we do not use) costs as much as the parsing.
            while len(messages) < MAX_BATCH:
                data = self._conn.recv()
                if not data:
                    break
                messages.extend(parse_datagram(self._conn.mav, data, fast=self.signing is None))
            return messages
        while len(messages) < MAX_BATCH:
            message = self._conn.recv_msg()
            if message is None:
                break
            messages.append(message)
        return messages


class MemoryLink:
    """A link without a socket: ``inject`` frames (bytes) to receive, ``sent_messages`` to inspect.

    Sent messages are packed as on the wire (``sent_bytes``), so tests see what a peer would see.
    """

    def __init__(self, system_id: int = 1, component_id: int = 196) -> None:
        self._mav = mavlink2.MAVLink(None, srcSystem=system_id, srcComponent=component_id)
        self._parser = mavlink2.MAVLink(None)
        self._parser.robust_parsing = True
        self._inbox: deque[Any] = deque()
        self.sent_messages: list[Any] = []
        self.sent_bytes: list[bytes] = []

    def inject(self, frame: bytes) -> None:
        """Receive ``frame`` as one datagram (the parse path of a UDP :class:`MavlinkLink`)."""
        self._inbox.extend(parse_datagram(self._parser, frame))

    def recv(self, timeout_s: float) -> list[Any]:
        messages = list(self._inbox)
        self._inbox.clear()
        return messages

    def send(self, message: Any) -> None:
        self.sent_bytes.append(message.pack(self._mav))
        self._mav.seq = (self._mav.seq + 1) % 256
        self.sent_messages.append(message)

    def close(self) -> None:
        pass
