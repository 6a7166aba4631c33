"""Hostile MAVLink input for fuzz tests and benchmarks (not part of the runtime).

:class:`TrafficFlood` is the other kind of hostility: many more intruders than the track table
holds, reporting far faster than usual, with known closest approaches.

:class:`HostileFrames` produces frames of five kinds: random bytes, bit-flipped valid frames,
truncated valid frames, and well-formed messages with extreme values — every field of every
message the service reads at 0, its type's minimum and maximum, and the MAVLink sentinels (for
floats NaN and ±inf), ADS-B flags 0, ``tslc`` 255, positions on the antimeridian and at the
poles, and one ICAO reported at contradicting places — sent from the autopilot's own system and
component ids (the most trusted sender) and from others.
"""

from __future__ import annotations

import math
import random
from collections.abc import Iterator

import numpy as np
from hypothesis import strategies as st
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from daa_service.geodesy import offset_to_lat_lon
from tests.support.vehicle import ADSB_ALL_VALID, ScriptedVehicle

KINDS = ("random_bytes", "bit_flipped", "truncated", "extreme_values", "duplicate_icao")
_INT_RANGES = {
    "uint8_t": (0, 2**8 - 1),
    "int8_t": (-(2**7), 2**7 - 1),
    "uint16_t": (0, 2**16 - 1),
    "int16_t": (-(2**15), 2**15 - 1),
    "uint32_t": (0, 2**32 - 1),
    "int32_t": (-(2**31), 2**31 - 1),
    "uint64_t": (0, 2**64 - 1),
    "int64_t": (-(2**63), 2**63 - 1),
}
_FLOATS = (0.0, math.nan, math.inf, -math.inf, 3.4e38, -3.4e38, 1e-45)
_E7 = 10_000_000
_POSITIONS = [  # (lat, lon) degE7: antimeridian both sides, poles, just beyond both
    (0, 180 * _E7),
    (0, -180 * _E7),
    (0, 180 * _E7 - 1),
    (10 * _E7, -180 * _E7 + 1),
    (90 * _E7, 0),
    (-90 * _E7, 123 * _E7),
    (90 * _E7 + 1, 0),
    (0, 180 * _E7 + 1),
    (89 * _E7 + 9_999_999, 179 * _E7 + 9_999_999),
]


def _valid_messages() -> list[mavlink2.MAVLink_message]:
    """One plausible instance of each message the service reads (near 47° N, 8° E)."""
    return [
        mavlink2.MAVLink_adsb_vehicle_message(
            0xABCDEF, 47 * _E7, 8 * _E7, 1, 500_000, 9000, 3000, 0, b"FUZZ", 14, 1, ADSB_ALL_VALID, 1200
        ),
        mavlink2.MAVLink_global_position_int_message(
            100_000, 47 * _E7, 8 * _E7, 500_000, 400_000, 0, 1200, 0, 9000
        ),
        mavlink2.MAVLink_attitude_message(100_000, 0.0, 0.0, 1.5, 0.0, 0.0, 0.0),
        mavlink2.MAVLink_vfr_hud_message(12.0, 12.0, 90, 50, 500.0, 0.0),
        mavlink2.MAVLink_heartbeat_message(2, 3, 217, 4, 4, 3),
        mavlink2.MAVLink_command_ack_message(43002, 0, 0, 0, 1, 196),
    ]


def _extremes(field_type: str) -> tuple:
    if field_type in _INT_RANGES:
        low, high = _INT_RANGES[field_type]
        return tuple(sorted({0, low, high, 1, high - 1}))
    if field_type in ("float", "double"):
        return _FLOATS
    return (b"", b"\xff" * 9, b"\x00" * 9, b"ABCDEFGHI", "é".encode() * 4)  # char[]


def extreme_messages() -> list[mavlink2.MAVLink_message]:
    """Every field of every message read at each of its extremes, the others as in a valid message."""
    out = []
    for base in _valid_messages():
        cls = type(base)
        values = [_raw(getattr(base, name)) for name in cls.fieldnames]
        for i, field_type in enumerate(cls.fieldtypes):
            for extreme in _extremes(field_type):
                out.append(cls(*values[:i], extreme, *values[i + 1 :]))
    adsb = _valid_messages()[0]
    fields = {name: _raw(getattr(adsb, name)) for name in type(adsb).fieldnames}
    for lat, lon in _POSITIONS:
        out.append(mavlink2.MAVLink_adsb_vehicle_message(**(fields | {"lat": lat, "lon": lon})))
        own = mavlink2.MAVLink_global_position_int_message(100_000, lat, lon, 500_000, 0, 0, 1200, 0, 9000)
        out.append(own)
    for flags, tslc in ((0, 1), (ADSB_ALL_VALID, 255), (0, 255), (1, 0), (8, 0)):
        out.append(mavlink2.MAVLink_adsb_vehicle_message(**(fields | {"flags": flags, "tslc": tslc})))
    return out


class HostileFrames:
    """Frames (bytes) of every kind in :data:`KINDS`, reproducible from ``seed``."""

    def __init__(self, seed: int = 0, system_id: int = 1) -> None:
        self.rng = random.Random(seed)
        senders = [(system_id, 1), (system_id, 156), (system_id, 196), (255, 190), (0, 0), (250, 1)]
        self._packers = [mavlink2.MAVLink(None, srcSystem=s, srcComponent=c) for s, c in senders]
        self.extreme = [self._pack(m, 0) for m in extreme_messages()]
        self.valid = [self._pack(m, i) for i, m in enumerate(_valid_messages()) for _ in range(2)]
        self.duplicates = [self._duplicate() for _ in range(256)]
        self._pool = self.extreme + self.valid

    def _pack(self, message: mavlink2.MAVLink_message, sender: int) -> bytes:
        mav = self._packers[sender % len(self._packers)]
        frame = message.pack(mav)
        mav.seq = (mav.seq + 1) % 256
        return frame

    def frames(self, count: int) -> Iterator[tuple[str, bytes]]:
        """``count`` (kind, frame) pairs, the kinds in equal shares, shuffled."""
        for _ in range(count):
            kind = self.rng.choice(KINDS)
            yield kind, self.make(kind, self.rng)

    def make(self, kind: str, rng: random.Random) -> bytes:
        """One frame of ``kind``, drawn with ``rng`` (the seeded one, or hypothesis's)."""
        return getattr(self, kind)(rng)

    def random_bytes(self, rng: random.Random) -> bytes:
        data = rng.randbytes(rng.randint(1, 300))
        if rng.random() < 0.5:  # start like a MAVLink 2 frame, so the parser reads on
            data = b"\xfd" + data
        return data

    def bit_flipped(self, rng: random.Random) -> bytes:
        frame = bytearray(rng.choice(self._pool))
        for _ in range(rng.randint(1, 8)):
            bit = rng.randrange(8 * len(frame))
            frame[bit // 8] ^= 1 << (bit % 8)
        return bytes(frame)

    def truncated(self, rng: random.Random) -> bytes:
        frame = rng.choice(self._pool)
        return frame[: rng.randrange(1, len(frame))]

    def extreme_values(self, rng: random.Random) -> bytes:
        return rng.choice(self.extreme)

    def duplicate_icao(self, rng: random.Random) -> bytes:
        return rng.choice(self.duplicates)

    def strategy(self) -> st.SearchStrategy[tuple[str, bytes]]:
        """The same frames as a hypothesis strategy: hypothesis draws the kind and drives the random
        source, so a failing frame is shrunk and replayed like any other example."""
        return st.tuples(st.sampled_from(KINDS), st.randoms(use_true_random=False)).map(
            lambda drawn: (drawn[0], self.make(*drawn))
        )

    def _duplicate(self) -> bytes:
        """One ICAO at contradicting places, speeds and altitudes, from the autopilot's receiver."""
        r = self.rng.randint
        message = mavlink2.MAVLink_adsb_vehicle_message(
            0xDEAD01, r(-90 * _E7, 90 * _E7), r(-180 * _E7, 180 * _E7), 1, r(-10**6, 10**7),
            r(0, 35999), r(0, 40000), 0, b"DUP", 14, r(0, 2), ADSB_ALL_VALID, 1200,
        )  # fmt: skip
        return self._pack(message, 1)


def _raw(value):
    """A field as its constructor takes it (pymavlink keeps char[] decoded as str)."""
    return value.encode() if isinstance(value, str) else value


class TrafficFlood:
    """Many intruders on straight lines whose closest approaches to the ownship are known in advance.

    The ownship flies east at ``own_speed_mps`` from (``lat0``, ``lon0``). Intruder ``i`` closes
    at 15-40 m/s to its closest approach 20-45 s after time 0, missing by ``miss_m[i]``: the first
    ``threats`` by 0-100 m (collision courses), then ``apart`` vertically separated ones (1000 m
    above) by 30-80 m, the rest by 1 km and more, each miss distinct. So the most threatening
    ``n`` tracks (:meth:`most_threatening`) are known without the service's own arithmetic.
    """

    def __init__(
        self,
        intruders: int = 500,
        threats: int = 10,
        apart: int = 50,
        seed: int = 0,
        origin: tuple[float, float, float] = (47.0, 8.0, 500.0),
        own_speed_mps: float = 12.0,
    ) -> None:
        rng = np.random.default_rng(seed)
        self.origin = origin
        self.vehicle = ScriptedVehicle()
        self.icao = 0x100000 + np.arange(intruders)
        self.miss_m = np.concatenate(
            [
                np.linspace(0.0, 100.0, threats),
                30.0 + rng.permutation(apart),
                1000.0 + 25.0 * rng.permutation(intruders - threats - apart),
            ]
        )
        self.apart = np.zeros(intruders, dtype=bool)
        self.apart[threats : threats + apart] = True
        cpa_s = rng.uniform(25.0, 45.0, intruders)
        cpa_s[:threats] = rng.uniform(20.0, 28.0, threats)
        bearing = rng.uniform(0.0, 2.0 * np.pi, intruders)
        towards = np.stack([np.sin(bearing), np.cos(bearing)], axis=1)
        side = np.stack([towards[:, 1], -towards[:, 0]], axis=1)
        self.relative_velocity = -rng.uniform(15.0, 40.0, (intruders, 1)) * towards
        self.relative_start = -self.relative_velocity * cpa_s[:, None] + self.miss_m[:, None] * side
        self.own_velocity = np.array([own_speed_mps, 0.0])
        self.altitude_m = origin[2] + 1000.0 * self.apart

    def most_threatening(self, n: int) -> set[int]:
        """ICAOs of the ``n`` tracks a table of ``n`` must keep: vertically close ones by miss distance."""
        order = np.lexsort((self.miss_m, self.apart))
        return set(self.icao[order[:n]].tolist())

    def fix(self, t: float) -> bytes:
        lat, lon = self._lat_lon(self.own_velocity * t)
        return self.vehicle.position(t, float(lat), float(lon), self.origin[2], *self.own_velocity)

    def reports(self, t: float) -> list[bytes]:
        """Every intruder's ADS-B report of its position at vehicle time ``t`` (tslc 0)."""
        lat, lon = self._lat_lon(self.own_velocity * t + self.relative_start + self.relative_velocity * t)
        velocity = self.relative_velocity + self.own_velocity
        adsb = self.vehicle.adsb
        return [
            adsb(icao, la, lo, alt, ve, vn, tslc_s=0)
            for icao, la, lo, alt, (ve, vn) in zip(
                self.icao.tolist(),
                lat.tolist(),
                lon.tolist(),
                self.altitude_m.tolist(),
                velocity.tolist(),
                strict=True,
            )
        ]

    def _lat_lon(self, east_north: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        lat0, lon0, _ = self.origin
        return offset_to_lat_lon(lat0, lon0, east_north[..., 0], east_north[..., 1])
