"""MAVLink messages → SI value objects: the one layer that reads MAVLink fields.

Every conversion goes through :mod:`daa_service.mavlink_units`. A message that cannot be used
(invalid sentinel, value out of range, validity flag missing, unknown or corrupt frame) is dropped
and counted in :attr:`Decoder.dropped` under ``"<MESSAGE>.<reason>"``; nothing here raises on input.

Time: ownship fixes carry the autopilot's ``time_boot_ms`` (vehicle time, seconds). Messages
without a usable timestamp (ADS-B reports, other systems' positions) are stamped with the vehicle
time at arrival, which the caller passes in, and ADS-B reports are back-dated by ``tslc``.
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass
from enum import IntEnum
from typing import Any, NamedTuple

from daa_service.mavlink_units import (
    INT32_MAX,
    UINT16_MAX,
    cdeg_to_rad,
    cm_to_m,
    deg_e7_to_deg,
    hpa_to_pressure_altitude_m,
    mm_to_m,
    ms_to_s,
)

# ADSB_FLAGS (common.xml)
ADSB_VALID_COORDS = 1
ADSB_VALID_ALTITUDE = 2
ADSB_VALID_HEADING = 4
ADSB_VALID_VELOCITY = 8
ADSB_VERTICAL_VELOCITY_VALID = 128
ADSB_ALTITUDE_TYPE_PRESSURE = 0  # ADSB_ALTITUDE_TYPE_PRESSURE_QNH; 1 is GEOMETRIC (GNSS)
MIN_PRESSURE_HPA, MAX_PRESSURE_HPA = 100.0, 1100.0

MAV_AUTOPILOT_ARDUPILOTMEGA = 3
MAV_AUTOPILOT_PX4 = 12
MAV_AUTOPILOT_INVALID = 8
MAV_MODE_FLAG_SAFETY_ARMED = 128
MAV_RESULT_ACCEPTED = 0
MAV_RESULT_IN_PROGRESS = 5
MAV_LANDED_STATE_ON_GROUND = 1
MAV_LANDED_STATE_TAKEOFF = 3
MAV_MISSION_TYPE_MISSION = 0
NAV_COMMANDS_WITH_POSITION = frozenset({16, 17, 18, 19, 21, 31, 82})
"""MAV_CMD_NAV_WAYPOINT, LOITER_UNLIM, LOITER_TURNS, LOITER_TIME, LAND, LOITER_TO_ALT, SPLINE_WAYPOINT."""
GLOBAL_FRAMES = frozenset({0, 3, 5, 6, 10, 11})
"""MAV_FRAME_GLOBAL, GLOBAL_RELATIVE_ALT, their _INT forms, GLOBAL_TERRAIN_ALT and its _INT form."""
NON_VEHICLE_TYPES = frozenset({6, 18, 26, 27})  # GCS, onboard controller, gimbal, ADS-B
FIXED_WING_TYPES = frozenset({1, 19, 20, 21, 22, 23, 24, 25})  # fixed wing and VTOL planes

MAX_ALTITUDE_M = 30_000.0
MIN_ALTITUDE_M = -1_000.0
MAX_TRAFFIC_SPEED_MPS = 400.0
"""Faster reports are implausible for the air traffic a small UAV meets; they are dropped."""


class TrafficSource(IntEnum):
    """Where a track comes from; the values are MAV_COLLISION_SRC."""

    ADSB = 0
    MAVLINK = 1


class TrafficReport(NamedTuple):
    """One position report of another aircraft, valid at ``time_s`` (vehicle time).

    A named tuple rather than a frozen dataclass: it is built for every ADS-B message, and
    constructing a tuple is several times cheaper.
    """

    source: TrafficSource
    id: int  # ICAO address, or system id for MAVLink traffic
    time_s: float
    lat_deg: float
    lon_deg: float
    alt_m: float | None  # None: altitude unknown
    v_east_mps: float
    v_north_mps: float
    v_up_mps: float
    callsign: str = ""

    @property
    def key(self) -> tuple[int, int]:
        return (int(self.source), self.id)


@dataclass(frozen=True, slots=True)
class OwnshipFix:
    """GLOBAL_POSITION_INT of the autopilot: position, velocity and heading at vehicle time."""

    time_s: float
    lat_deg: float
    lon_deg: float
    alt_m: float  # MSL
    v_east_mps: float
    v_north_mps: float
    v_up_mps: float
    heading_rad: float | None  # None: the autopilot did not report it
    height_m: float | None = None  # above home (relative_alt), taken as height above ground


@dataclass(frozen=True, slots=True)
class Attitude:
    yaw_rad: float


@dataclass(frozen=True, slots=True)
class VfrHud:
    groundspeed_mps: float
    heading_rad: float


@dataclass(frozen=True, slots=True)
class Heartbeat:
    system_id: int
    component_id: int
    vehicle_type: int
    autopilot: int
    base_mode: int
    custom_mode: int

    @property
    def is_vehicle(self) -> bool:
        """An autopilot (not a ground station, companion, gimbal or ADS-B receiver)."""
        return self.autopilot != MAV_AUTOPILOT_INVALID and self.vehicle_type not in NON_VEHICLE_TYPES

    @property
    def armed(self) -> bool:
        return bool(self.base_mode & MAV_MODE_FLAG_SAFETY_ARMED)

    @property
    def is_fixed_wing(self) -> bool:
        return self.vehicle_type in FIXED_WING_TYPES


@dataclass(frozen=True, slots=True)
class CommandAck:
    system_id: int
    command: int
    result: int
    target_system: int  # 0: not stated (MAVLink 1 sender)

    @property
    def refused(self) -> bool:
        return self.result not in (MAV_RESULT_ACCEPTED, MAV_RESULT_IN_PROGRESS)


@dataclass(frozen=True, slots=True)
class Pressure:
    """SCALED_PRESSURE of the autopilot: the ownship's pressure altitude."""

    pressure_altitude_m: float


@dataclass(frozen=True, slots=True)
class AutopilotText:
    """STATUSTEXT of the autopilot: kept in the decision log."""

    severity: int
    text: str


@dataclass(frozen=True, slots=True)
class LandedState:
    """EXTENDED_SYS_STATE of the autopilot: on the ground, taking off, in the air, landing."""

    state: int

    @property
    def taking_off(self) -> bool:
        """On the ground (armed, about to go) or climbing out: not a time to take the vehicle over."""
        return self.state in (MAV_LANDED_STATE_ON_GROUND, MAV_LANDED_STATE_TAKEOFF)


@dataclass(frozen=True, slots=True)
class TimeSyncRequest:
    """A TIMESYNC request (``tc1`` 0): a MAVLink component answers it with its own time."""

    request_ns: int


@dataclass(frozen=True, slots=True)
class MissionCurrent:
    """The mission item the autopilot is flying to."""

    sequence: int


@dataclass(frozen=True, slots=True)
class MissionWaypoint:
    """A mission item of the autopilot (MISSION_ITEM_INT) and where it leads; ``lat_deg`` and
    ``lon_deg`` None: an item without a position of its own (a command, a local frame, 0/0 for
    "here")."""

    sequence: int
    lat_deg: float | None
    lon_deg: float | None


@dataclass(frozen=True, slots=True)
class ParamValue:
    name: str
    value: float


Decoded = (
    LandedState
    | TimeSyncRequest
    | TrafficReport
    | OwnshipFix
    | Attitude
    | VfrHud
    | Heartbeat
    | CommandAck
    | AutopilotText
    | MissionCurrent
    | MissionWaypoint
    | ParamValue
    | Pressure
)


class Rejected(Exception):
    """A message that cannot be used; ``args[0]`` is the reason counted."""


class Decoder:
    """Turns pymavlink messages into value objects, counting what it drops and why.

    ``autopilot_system`` is the system id of the ownship's autopilot (learned by the caller
    from its heartbeat); position messages from other systems are cooperative traffic.
    """

    def __init__(
        self,
        own_icao: int | None = None,
        max_tslc_s: float = 5.0,
        cooperative_traffic: bool = True,
        own_system: int | None = None,
    ) -> None:
        self.own_icao = own_icao
        self.max_tslc_s = max_tslc_s
        self.cooperative_traffic = cooperative_traffic
        self.own_system = own_system
        self.autopilot_system: int | None = None
        self.pressure_to_ownship_m: float | None = None
        """Added to ADS-B pressure altitudes to compare them with the ownship's altitude: the ownship's
        GLOBAL_POSITION_INT altitude minus its own pressure altitude; None: compared as they are."""
        self.dropped: Counter[str] = Counter()
        self._handlers = {
            "ADSB_VEHICLE": self._adsb_vehicle,
            "GLOBAL_POSITION_INT": self._global_position_int,
            "ATTITUDE": self._attitude,
            "VFR_HUD": self._vfr_hud,
            "HEARTBEAT": self._heartbeat,
            "COMMAND_ACK": self._command_ack,
            "STATUSTEXT": self._statustext,
            "MISSION_CURRENT": self._mission_current,
            "MISSION_ITEM_INT": self._mission_item_int,
            "PARAM_VALUE": self._param_value,
            "SCALED_PRESSURE": self._scaled_pressure,
            "TIMESYNC": self._timesync,
            "EXTENDED_SYS_STATE": self._extended_sys_state,
        }

    def decode(self, message: Any, vehicle_time_s: float | None) -> Decoded | None:
        """The value object of ``message``, or None if it is dropped or not used."""
        kind = message.get_type()
        handler = self._handlers.get(kind)
        if handler is None:
            if kind == "BAD_DATA" or kind.startswith("UNKNOWN_"):
                self.dropped[kind if kind == "BAD_DATA" else "UNKNOWN"] += 1
            return None
        try:
            return handler(message, vehicle_time_s)
        except Rejected as rejected:
            self.dropped[f"{kind}.{rejected.args[0]}"] += 1
        except (AttributeError, TypeError, ValueError, OverflowError):
            self.dropped[f"{kind}.malformed"] += 1
        return None

    def _adsb_vehicle(self, m: Any, now_s: float | None) -> TrafficReport:
        if now_s is None:
            raise Rejected("no_vehicle_time")
        if self.own_icao is not None and m.ICAO_address == self.own_icao:
            raise Rejected("own_icao")
        flags = m.flags
        if not flags & ADSB_VALID_COORDS:
            raise Rejected("no_coords")
        if not (flags & ADSB_VALID_VELOCITY and flags & ADSB_VALID_HEADING):
            raise Rejected("no_velocity")
        lat, lon = _lat_lon(m.lat, m.lon)
        if m.heading == UINT16_MAX:
            raise Rejected("heading_invalid")
        if not 0 <= m.heading < 36000:
            raise Rejected("heading_range")
        if m.hor_velocity == UINT16_MAX:
            raise Rejected("speed_invalid")
        speed = cm_to_m(m.hor_velocity)
        if speed > MAX_TRAFFIC_SPEED_MPS:
            raise Rejected("speed_range")
        if m.tslc > self.max_tslc_s:
            raise Rejected("stale")
        alt = _altitude(m.altitude) if flags & ADSB_VALID_ALTITUDE else None
        offset = self.pressure_to_ownship_m
        if alt is not None and offset is not None and m.altitude_type == ADSB_ALTITUDE_TYPE_PRESSURE:
            alt += offset  # pressure against pressure: like with like
        v_up = cm_to_m(m.ver_velocity) if flags & ADSB_VERTICAL_VELOCITY_VALID else 0.0
        course = cdeg_to_rad(m.heading)
        callsign = m.callsign
        if isinstance(callsign, bytes):
            callsign = callsign.decode("ascii", "replace")
        return TrafficReport(
            source=TrafficSource.ADSB,
            id=int(m.ICAO_address),
            time_s=now_s - m.tslc,
            lat_deg=lat,
            lon_deg=lon,
            alt_m=alt,
            v_east_mps=speed * math.sin(course),
            v_north_mps=speed * math.cos(course),
            v_up_mps=v_up,
            callsign=callsign.rstrip("\x00 "),
        )

    def _global_position_int(self, m: Any, now_s: float | None) -> OwnshipFix | TrafficReport:
        system = m.get_srcSystem()
        if self.autopilot_system is None:
            raise Rejected("no_autopilot_yet")
        lat, lon = _lat_lon(m.lat, m.lon)
        alt = _altitude(m.alt)
        if m.hdg == UINT16_MAX:
            heading = None
        elif 0 <= m.hdg < 36000:
            heading = cdeg_to_rad(m.hdg)
        else:
            raise Rejected("hdg_range")
        v_north, v_east, v_up = cm_to_m(m.vx), cm_to_m(m.vy), -cm_to_m(m.vz)
        if system == self.autopilot_system:
            height = None if m.relative_alt == INT32_MAX else mm_to_m(m.relative_alt)
            return OwnshipFix(ms_to_s(m.time_boot_ms), lat, lon, alt, v_east, v_north, v_up, heading, height)
        if not self.cooperative_traffic or system == self.own_system:
            raise Rejected("other_system")
        if now_s is None:
            raise Rejected("no_vehicle_time")
        if math.hypot(v_east, v_north) > MAX_TRAFFIC_SPEED_MPS:
            raise Rejected("speed_range")
        return TrafficReport(TrafficSource.MAVLINK, system, now_s, lat, lon, alt, v_east, v_north, v_up)

    def _attitude(self, m: Any, _now_s: float | None) -> Attitude:
        self._require_autopilot(m)
        if not math.isfinite(m.yaw):
            raise Rejected("yaw_invalid")
        return Attitude(m.yaw % (2.0 * math.pi))

    def _vfr_hud(self, m: Any, _now_s: float | None) -> VfrHud:
        self._require_autopilot(m)
        if not (math.isfinite(m.groundspeed) and 0.0 <= m.groundspeed <= MAX_TRAFFIC_SPEED_MPS):
            raise Rejected("groundspeed_range")
        if not 0 <= m.heading <= 360:
            raise Rejected("heading_range")
        return VfrHud(float(m.groundspeed), math.radians(m.heading % 360))

    def _heartbeat(self, m: Any, _now_s: float | None) -> Heartbeat:
        return Heartbeat(
            m.get_srcSystem(), m.get_srcComponent(), m.type, m.autopilot, m.base_mode, m.custom_mode
        )

    def _command_ack(self, m: Any, _now_s: float | None) -> CommandAck:
        self._require_autopilot(m)
        return CommandAck(m.get_srcSystem(), m.command, m.result, getattr(m, "target_system", 0))

    def _scaled_pressure(self, m: Any, _now_s: float | None) -> Pressure:
        self._require_autopilot(m)
        if not (math.isfinite(m.press_abs) and MIN_PRESSURE_HPA <= m.press_abs <= MAX_PRESSURE_HPA):
            raise Rejected("pressure_range")
        return Pressure(hpa_to_pressure_altitude_m(m.press_abs))

    def _extended_sys_state(self, m: Any, _now_s: float | None) -> LandedState:
        self._require_autopilot(m)
        return LandedState(int(m.landed_state))

    def _timesync(self, m: Any, _now_s: float | None) -> TimeSyncRequest | None:
        self._require_autopilot(m)
        return TimeSyncRequest(int(m.ts1)) if m.tc1 == 0 else None  # tc1 set: an answer to someone

    def _statustext(self, m: Any, _now_s: float | None) -> AutopilotText:
        self._require_autopilot(m)
        text = m.text
        if isinstance(text, bytes):
            text = text.decode("ascii", "replace")
        return AutopilotText(int(m.severity), text.rstrip("\x00"))

    def _mission_current(self, m: Any, _now_s: float | None) -> MissionCurrent:
        self._require_autopilot(m)
        return MissionCurrent(int(m.seq))

    def _mission_item_int(self, m: Any, _now_s: float | None) -> MissionWaypoint:
        self._require_autopilot(m)
        ours = self.own_system is None or m.target_system in (0, self.own_system)
        if not ours or getattr(m, "mission_type", 0) != MAV_MISSION_TYPE_MISSION:
            raise Rejected("not_ours")  # an answer to someone else, or a fence or rally point
        if m.command not in NAV_COMMANDS_WITH_POSITION or m.frame not in GLOBAL_FRAMES or m.x == m.y == 0:
            return MissionWaypoint(int(m.seq), None, None)
        lat, lon = _lat_lon(m.x, m.y)
        return MissionWaypoint(int(m.seq), lat, lon)

    def _param_value(self, m: Any, _now_s: float | None) -> ParamValue:
        self._require_autopilot(m)
        name = m.param_id
        if isinstance(name, bytes):
            name = name.decode("ascii", "replace")
        if not math.isfinite(m.param_value):
            raise Rejected("value_invalid")
        return ParamValue(name.rstrip("\x00"), float(m.param_value))

    def _require_autopilot(self, m: Any) -> None:
        if m.get_srcSystem() != self.autopilot_system:
            raise Rejected("other_system")


def _lat_lon(lat_e7: int, lon_e7: int) -> tuple[float, float]:
    if lat_e7 == INT32_MAX or lon_e7 == INT32_MAX:
        raise Rejected("position_invalid")
    lat, lon = deg_e7_to_deg(lat_e7), deg_e7_to_deg(lon_e7)
    if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
        raise Rejected("position_range")
    return lat, lon


def _altitude(alt_mm: int) -> float:
    if alt_mm == INT32_MAX:
        raise Rejected("altitude_invalid")
    alt = mm_to_m(alt_mm)
    if not MIN_ALTITUDE_M <= alt <= MAX_ALTITUDE_M:
        raise Rejected("altitude_range")
    return alt
