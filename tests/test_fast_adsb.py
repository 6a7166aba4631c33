"""The link's fast path for ADSB_VEHICLE datagrams: exactly what pymavlink gives, never on signed links."""

from __future__ import annotations

import os
import socket
import time

from hypothesis import given, settings
from hypothesis import strategies as st

os.environ["MAVLINK20"] = "1"
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from daa_service.decode import Decoder
from daa_service.link import AdsbFrame, MavlinkLink, parse_datagram
from tests.support.hostile import HostileFrames
from tests.support.vehicle import ScriptedVehicle

FIELDS = mavlink2.MAVLink_adsb_vehicle_message.ordered_fieldnames
u8, u16, i16 = st.integers(0, 2**8 - 1), st.integers(0, 2**16 - 1), st.integers(-(2**15), 2**15 - 1)
u32, i32 = st.integers(0, 2**32 - 1), st.integers(-(2**31), 2**31 - 1)


def _parser():
    parser = mavlink2.MAVLink(None)
    parser.robust_parsing = True
    return parser


def _same(frame: bytes) -> list:
    fast, slow = parse_datagram(_parser(), frame), _parser().parse_buffer(frame) or []
    assert [m.get_type() for m in fast] == [m.get_type() for m in slow]
    for a, b in zip(fast, slow, strict=True):
        if b.get_type() == "ADSB_VEHICLE":
            assert [getattr(a, n) for n in FIELDS] == [getattr(b, n) for n in FIELDS]
            assert (a.get_srcSystem(), a.get_srcComponent()) == (b.get_srcSystem(), b.get_srcComponent())
            assert Decoder().decode(a, 100.0) == Decoder().decode(b, 100.0)
    return fast


@settings(max_examples=300, deadline=None)
@given(st.tuples(u32, i32, i32, u8, i32, u16, u16, i16, st.binary(max_size=9), u8, u8, u16, u16), u8, u8)
def test_any_adsb_vehicle_frame_parses_as_pymavlink_parses_it(fields, system, component):
    frame = mavlink2.MAVLink_adsb_vehicle_message(*fields).pack(
        mavlink2.MAVLink(None, srcSystem=system, srcComponent=component)
    )
    (message,) = _same(frame)
    assert isinstance(message, AdsbFrame)  # the fast path took it (zero-trimmed payloads too)


def test_hostile_datagrams_parse_as_pymavlink_parses_them():
    fast_taken = 0
    for _kind, frame in HostileFrames(seed=3).frames(5000):
        fast_taken += any(isinstance(m, AdsbFrame) for m in _same(frame))
    assert fast_taken > 300


def test_a_signed_link_never_takes_the_fast_path(udp_port):
    port = udp_port()
    link = MavlinkLink(f"udp:127.0.0.1:{port}", 1, 196, signing_key=os.urandom(32))
    try:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as out:
            out.sendto(ScriptedVehicle().adsb(0xABC, 47.0, 8.0, 500.0, 10.0, 0.0), ("127.0.0.1", port))
        deadline, messages = time.monotonic() + 5.0, []
        while not messages and time.monotonic() < deadline:
            messages = link.recv(0.1)
    finally:
        link.close()
    assert [m.get_type() for m in messages] == ["BAD_DATA"]
    assert link.signing.refused == {"unsigned": 1}
