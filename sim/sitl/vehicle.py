"""The harness's own MAVLink link to the autopilot: set-up, mission, modes, ADS-B injection, truth.

The harness is a ground station (system 255, component 190) on SITL's SERIAL0. Everything it
hears is recorded with the vehicle time of the latest GLOBAL_POSITION_INT (``time_boot_ms``):
the true state (SIM_STATE, the physics model's own position, not the EKF's estimate), the
estimated state, modes from HEARTBEAT, the mission item being flown and those reached,
STATUSTEXT, and the COMMAND_ACKs of its own commands. Intruders are injected as ADSB_VEHICLE,
the way an ADS-B receiver on a serial port delivers them to ArduPilot (``ADSB_TYPE 1``,
uAvionix MAVLink): the autopilot keeps its own vehicle list and streams it to its other links.
"""

from __future__ import annotations

import math
import os
import socket
import time
from dataclasses import dataclass, field

os.environ.setdefault("MAVLINK20", "1")  # before pymavlink: MAVLink 2 framing

from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from daa_service import mavlink_units as units
from daa_service.geodesy import east_north_offset, offset_to_lat_lon
from sim.sitl.processes import SitlError

HARNESS_SYSTEM, HARNESS_COMPONENT = 255, 190
RECEIVE_BUFFER_BYTES = 4 << 20
"""Harness socket receive buffer (the kernel's rmem_max caps it)."""

MODES = {
    "copter": {"STABILIZE": 0, "AUTO": 3, "GUIDED": 4, "LOITER": 5, "RTL": 6, "BRAKE": 17},
    "plane": {
        "MANUAL": 0,
        "INITIALISING": 16,
        "AUTO": 10,
        "GUIDED": 15,
        "TAKEOFF": 13,
        "RTL": 11,
        "LOITER": 12,
        "CRUISE": 7,
    },
}
MODE_NAMES = {vehicle: {number: name for name, number in table.items()} for vehicle, table in MODES.items()}
ADSB_FLAGS = (
    mavlink.ADSB_FLAGS_VALID_COORDS
    | mavlink.ADSB_FLAGS_VALID_ALTITUDE
    | mavlink.ADSB_FLAGS_VALID_HEADING
    | mavlink.ADSB_FLAGS_VALID_VELOCITY
    | mavlink.ADSB_FLAGS_VALID_CALLSIGN
    | mavlink.ADSB_FLAGS_VALID_SQUAWK
    | mavlink.ADSB_FLAGS_SIMULATED
    | mavlink.ADSB_FLAGS_VERTICAL_VELOCITY_VALID
)
STREAMS_HZ = {"GLOBAL_POSITION_INT": 10.0, "SIM_STATE": 10.0, "MISSION_CURRENT": 2.0}


@dataclass(frozen=True)
class Waypoint:
    """A mission item east/north of home (m) at a height above home (m)."""

    east_m: float
    north_m: float
    height_m: float
    command: int = mavlink.MAV_CMD_NAV_WAYPOINT
    param1: float = 0.0


@dataclass
class Record:
    """What the harness heard, each entry stamped with vehicle time (s)."""

    truth: list[tuple] = field(default_factory=list)
    """(t_s, east_m, north_m, up_m, v_east_mps, v_north_mps, v_up_mps) from SIM_STATE."""
    modes: list[tuple[float, str]] = field(default_factory=list)
    mission_current: list[tuple[float, int]] = field(default_factory=list)
    reached: list[tuple[float, int]] = field(default_factory=list)
    statustext: list[tuple[float, str]] = field(default_factory=list)
    acks: list[tuple[float, str, str]] = field(default_factory=list)
    adsb_sent: int = 0
    wall_to_vehicle: list[tuple[float, float]] = field(default_factory=list)
    """(time.time(), vehicle time) of every fix: maps the wall timestamps of other logs."""


class Autopilot:
    """One SITL vehicle as the harness sees it, on ``udpin:127.0.0.1:port``."""

    def __init__(self, port: int, vehicle: str, home: tuple[float, float, float, float]) -> None:
        self.vehicle = vehicle
        self.home_lat, self.home_lon, self.home_alt_m = home[:3]
        self.conn = mavutil.mavlink_connection(
            f"udpin:127.0.0.1:{port}", source_system=HARNESS_SYSTEM, source_component=HARNESS_COMPONENT
        )
        # SITL bursts faster than a loaded test machine reads: the default 212 KB receive buffer
        # overflowed and dropped a MISSION_ITEM_REACHED once (UDP receive errors rose by ~3,500).
        self.conn.port.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RECEIVE_BUFFER_BYTES)
        self.record = Record()
        self.time_s = 0.0
        self.mode: str | None = None
        self.armed = False
        self.fix = None
        self.truth: tuple | None = None
        self._acks: list = []
        self._mission_requests: list = []
        self._params: dict[str, float] = {}
        self.check = lambda: None
        """Called while waiting: raises when the run cannot go on (a process died)."""

    def close(self) -> None:
        self.conn.close()

    # ---- receiving ----------------------------------------------------------------------

    def pump(self, wall_s: float = 0.0) -> None:
        """Receive and record for ``wall_s`` seconds (at least everything already waiting)."""
        end = time.monotonic() + wall_s
        while True:
            remaining = end - time.monotonic()
            message = self.conn.recv_match(blocking=remaining > 0, timeout=max(remaining, 0.0))
            if message is None:
                if remaining <= 0:
                    return
                continue
            self._take(message)

    def _take(self, m) -> None:
        kind = m.get_type()
        if m.get_srcSystem() != 1:
            return
        if kind == "GLOBAL_POSITION_INT":
            self.time_s = units.ms_to_s(m.time_boot_ms)
            self.fix = m
            self.record.wall_to_vehicle.append((time.time(), self.time_s))
        elif kind == "SIM_STATE":
            lat = units.deg_e7_to_deg(m.lat_int) if m.lat_int else m.lat
            lon = units.deg_e7_to_deg(m.lon_int) if m.lon_int else m.lon
            east, north = self.local(lat, lon)
            sample = (self.time_s, east, north, m.alt - self.home_alt_m, m.ve, m.vn, -m.vd)
            self.truth = sample
            if self.fix is not None:
                self.record.truth.append(tuple(round(float(v), 3) for v in sample))
        elif kind == "HEARTBEAT" and m.get_srcComponent() == 1:
            mode = MODE_NAMES[self.vehicle].get(m.custom_mode, str(m.custom_mode))
            self.armed = bool(m.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
            if mode != self.mode:
                self.mode = mode
                self.record.modes.append((round(self.time_s, 2), mode))
        elif kind == "MISSION_CURRENT":
            if not self.record.mission_current or self.record.mission_current[-1][1] != m.seq:
                self.record.mission_current.append((round(self.time_s, 2), m.seq))
        elif kind == "MISSION_ITEM_REACHED":
            self.record.reached.append((round(self.time_s, 2), m.seq))
        elif kind == "STATUSTEXT":
            self.record.statustext.append((round(self.time_s, 2), m.text))
        elif kind == "COMMAND_ACK":
            self._acks.append(m)
            self.record.acks.append(
                (round(self.time_s, 2), enum_name("MAV_CMD", m.command), result_name(m.result))
            )
        elif kind in ("MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"):
            self._mission_requests.append(m)
        elif kind == "PARAM_VALUE":
            self._params[m.param_id] = m.param_value

    def wait_for(self, predicate, wall_timeout_s: float, what: str) -> None:
        """Pump until ``predicate()``; :class:`SitlError` naming ``what`` after the timeout."""
        end = time.monotonic() + wall_timeout_s
        while not predicate():
            if time.monotonic() > end:
                raise SitlError(f"timed out after {wall_timeout_s:.0f} s waiting for {what}")
            self.check()
            self.pump(0.05)

    # ---- geometry -----------------------------------------------------------------------

    def local(self, lat_deg: float, lon_deg: float) -> tuple[float, float]:
        east, north = east_north_offset(self.home_lat, self.home_lon, lat_deg, lon_deg)
        return float(east), float(north)

    def global_position(self, east_m: float, north_m: float) -> tuple[float, float]:
        lat, lon = offset_to_lat_lon(self.home_lat, self.home_lon, east_m, north_m)
        return float(lat), float(lon)

    # ---- commands -----------------------------------------------------------------------

    def command(self, command: int, *params: float, wall_timeout_s: float = 15.0, tries: int = 3) -> int:
        """COMMAND_LONG to the autopilot; its COMMAND_ACK result (retried on silence)."""
        values = [*params, *[0.0] * (7 - len(params))]
        for _ in range(tries):
            self._acks.clear()
            self.conn.mav.command_long_send(1, 1, command, 0, *values)
            end = time.monotonic() + wall_timeout_s / tries
            while time.monotonic() < end:
                self.pump(0.05)
                for ack in self._acks:
                    if ack.command == command:
                        return ack.result
        raise SitlError(f"no COMMAND_ACK for {enum_name('MAV_CMD', command)}")

    def request_streams(self, rates_hz: dict[str, float] = STREAMS_HZ) -> None:
        for name, hz in rates_hz.items():
            message_id = getattr(mavlink, f"MAVLINK_MSG_ID_{name}")
            self.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, message_id, 1e6 / hz)

    def set_param(self, name: str, value: float, wall_timeout_s: float = 5.0) -> None:
        self._params.pop(name, None)
        for _ in range(3):
            self.conn.mav.param_set_send(1, 1, name.encode(), value, mavlink.MAV_PARAM_TYPE_REAL32)
            end = time.monotonic() + wall_timeout_s / 3
            while time.monotonic() < end and name not in self._params:
                self.pump(0.05)
            if name in self._params:
                if abs(self._params[name] - value) > 1e-3 * max(1.0, abs(value)):
                    raise SitlError(f"the autopilot kept {name} = {self._params[name]} (asked {value})")
                return
        raise SitlError(f"no PARAM_VALUE for {name}")

    def set_mode(self, name: str, wall_timeout_s: float = 15.0) -> None:
        number = MODES[self.vehicle][name]
        result = self.command(mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, number)
        if result != mavlink.MAV_RESULT_ACCEPTED:
            raise SitlError(f"mode {name} refused ({result_name(result)})")
        self.wait_for(lambda: self.mode == name, wall_timeout_s, f"mode {name}")

    def arm(self, wall_timeout_s: float) -> None:
        """Arm, retrying while the EKF settles (SITL refuses for its first ~40 s of vehicle time)."""
        end = time.monotonic() + wall_timeout_s
        while not self.armed:
            if time.monotonic() > end:
                texts = [text for _, text in self.record.statustext[-3:]]
                raise SitlError(f"not armed after {wall_timeout_s:.0f} s ({'; '.join(texts)})")
            self.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
            self.pump(0.5)

    def upload_mission(self, items: list[Waypoint], wall_timeout_s: float = 30.0, tries: int = 3) -> None:
        """The mission protocol: MISSION_COUNT, then each MISSION_ITEM_INT asked for, then MISSION_ACK.

        Item 0 is home (ArduPilot overwrites it); ``items`` are 1…n. A slow autopilot asks again
        for an item it is waiting for; requests older than the newest one are stale and skipped.
        A refused upload is started again, ``tries`` times in all.
        """
        for attempt in range(tries):
            refusal = self._upload(items, wall_timeout_s)
            if refusal is None:
                return
            if attempt == tries - 1:
                raise SitlError(f"mission refused {tries} times (last: {refusal})")
            self.pump(1.0)

    def _upload(self, items: list[Waypoint], wall_timeout_s: float) -> str | None:
        everything = [Waypoint(0.0, 0.0, 0.0), *items]
        self._mission_requests.clear()
        self.conn.mav.mission_count_send(1, 1, len(everything), mavlink.MAV_MISSION_TYPE_MISSION)
        end, newest = time.monotonic() + wall_timeout_s, -1
        while time.monotonic() < end:
            self.pump(0.05)
            while self._mission_requests:
                request = self._mission_requests.pop(0)
                if request.get_type() == "MISSION_ACK":
                    if request.type != mavlink.MAV_MISSION_ACCEPTED:
                        return enum_name("MAV_MISSION_RESULT", request.type)
                    return None
                if request.seq < newest:
                    continue
                newest = request.seq
                item = everything[request.seq]
                lat, lon = self.global_position(item.east_m, item.north_m)
                self.conn.mav.mission_item_int_send(
                    1, 1, request.seq, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, item.command,
                    0, 1, item.param1, 0.0, 0.0, math.nan,
                    units.deg_to_deg_e7(lat), units.deg_to_deg_e7(lon), item.height_m,
                    mavlink.MAV_MISSION_TYPE_MISSION,
                )  # fmt: skip
        raise SitlError("mission upload timed out")

    def send_adsb(self, icao: int, callsign: str, position_enu, velocity_enu) -> None:
        """One fresh report (``tslc`` 0) of an intruder at ``position_enu`` (m from home) now."""
        lat, lon = self.global_position(position_enu[0], position_enu[1])
        v_east, v_north, v_up = velocity_enu
        self.conn.mav.adsb_vehicle_send(
            icao,
            units.deg_to_deg_e7(lat),
            units.deg_to_deg_e7(lon),
            mavlink.ADSB_ALTITUDE_TYPE_GEOMETRIC,
            units.m_to_mm(self.home_alt_m + position_enu[2]),
            units.rad_to_cdeg(math.atan2(v_east, v_north)),
            units.m_to_cm(math.hypot(v_east, v_north)),
            units.m_to_cm(v_up),
            callsign.encode(),
            mavlink.ADSB_EMITTER_TYPE_LIGHT,
            0,
            ADSB_FLAGS,
            1200,
        )
        self.record.adsb_sent += 1


def enum_name(enum: str, value: int) -> str:
    entry = mavlink.enums.get(enum, {}).get(value)
    return entry.name if entry is not None else str(value)


def result_name(value: int) -> str:
    return enum_name("MAV_RESULT", value).removeprefix("MAV_RESULT_")
