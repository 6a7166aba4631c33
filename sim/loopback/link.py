"""The vehicle's end of the MAVLink link: an ArduPilot autopilot and its ADS-B receiver.

Outgoing, the autopilot (component 1) sends HEARTBEAT, GLOBAL_POSITION_INT and ATTITUDE, and the
ADS-B receiver (component 156, its own sequence numbers) sends ADSB_VEHICLE as ArduPilot's
simulated receiver does: altitude type QNH, squawk 1200, every flag but SOURCE_UAT, and ``tslc``
as ArduPilot computes it, the whole seconds since the report was received.
Every wire unit goes through ``daa_service.mavlink_units`` and every lat/lon through
``daa_service.geodesy``.

Incoming, what the avoidance service sends is decoded here, at the boundary, into value objects:
:class:`CourseCommand` and :class:`CancelOverride` from SET_POSITION_TARGET_LOCAL_NED /
_GLOBAL_INT (velocity, or yaw), MAV_CMD_GUIDED_CHANGE_HEADING and MAV_CMD_CONDITION_YAW (the two
commands by COMMAND_INT or COMMAND_LONG, each answered with a COMMAND_ACK; a plane answers
CONDITION_YAW UNSUPPORTED, as ArduPlane 4.5.7 does); :class:`Alert` from
COLLISION and STATUSTEXT; :class:`ServiceHeartbeat` from an onboard controller's HEARTBEAT.
"""

from __future__ import annotations

import math
import os
import time
from dataclasses import dataclass

os.environ.setdefault("MAVLINK20", "1")  # before pymavlink: MAVLink 2 framing

from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from daa_service import mavlink_units as units
from daa_service.geodesy import offset_to_lat_lon
from daa_service.signing import Signing

AUTOPILOT_COMPONENT = 1
ADSB_COMPONENT = mavlink.MAV_COMP_ID_ADSB
ADSB_FLAGS = sum(
    getattr(mavlink, f"ADSB_FLAGS_{name}")
    for name in (
        "VALID_COORDS",
        "VALID_ALTITUDE",
        "VALID_HEADING",
        "VALID_VELOCITY",
        "VALID_CALLSIGN",
        "VALID_SQUAWK",
        "SIMULATED",
        "VERTICAL_VELOCITY_VALID",
        "BARO_VALID",
    )
)
ICAO_BASE = 0xA00001
VEHICLES = {
    "copter": (mavlink.MAV_TYPE_QUADROTOR, mavlink.COPTER_MODE_GUIDED),
    "plane": (mavlink.MAV_TYPE_FIXED_WING, mavlink.PLANE_MODE_GUIDED),
}
_BASE_MODE = (
    mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    | mavlink.MAV_MODE_FLAG_GUIDED_ENABLED
    | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
    | mavlink.MAV_MODE_FLAG_SAFETY_ARMED
)
_VELOCITY_IGNORED = mavlink.POSITION_TARGET_TYPEMASK_VX_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_VY_IGNORE
_NED_VELOCITY_FRAMES = {
    mavlink.MAV_FRAME_LOCAL_NED,
    mavlink.MAV_FRAME_LOCAL_OFFSET_NED,
    mavlink.MAV_FRAME_GLOBAL_INT,
    mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
    mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT,
}
HEADING_TYPE_DEFAULT = 2


class LinkError(Exception):
    """The connection string cannot be opened; the message is for the user."""


@dataclass(frozen=True)
class CourseCommand:
    """Fly this course (rad, clockwise from north), or turn by it when ``relative``."""

    course_rad: float
    source: str
    speed_mps: float | None = None
    rate_rad_s: float | None = None
    relative: bool = False
    vertical_speed_mps: float | None = None  # up positive; None: the command says nothing vertical


@dataclass(frozen=True)
class AltitudeCommand:
    """Climb or descend to ``altitude_m`` (m above mean sea level) at ``rate_mps`` at most."""

    altitude_m: float
    rate_mps: float
    source: str = "change_altitude"


@dataclass(frozen=True)
class CancelOverride:
    """Hand the course back to the autopilot's own navigation."""

    source: str


@dataclass(frozen=True)
class Alert:
    """A COLLISION report (``threat_level`` set) or a STATUSTEXT (``text`` set) from the service."""

    kind: str
    severity: int = 0
    text: str = ""
    icao: int = 0
    threat_level: int = 0


@dataclass(frozen=True)
class ServiceHeartbeat:
    system_id: int
    component_id: int


@dataclass(frozen=True)
class TimeSyncAnswer:
    """The service's TIMESYNC answer to the request stamped ``request_ns``: it has handled everything
    the vehicle sent before that request."""

    request_ns: int


Event = CourseCommand | AltitudeCommand | CancelOverride | Alert | ServiceHeartbeat | TimeSyncAnswer


class VehicleLink:
    """pymavlink connection playing one vehicle (``system_id``) and its ADS-B receiver."""

    def __init__(
        self, connection: str, system_id: int, vehicle: str, origin: tuple[float, float, float]
    ) -> None:
        try:
            self.conn = mavutil.mavlink_connection(
                connection, source_system=system_id, source_component=AUTOPILOT_COMPONENT
            )
        except (OSError, ValueError) as error:
            raise LinkError(f"cannot open --mavlink {connection}: {error}") from None
        self.adsb = mavlink.MAVLink(self.conn, srcSystem=system_id, srcComponent=ADSB_COMPONENT)
        self.system_id = system_id
        self.vehicle_type, self.custom_mode = VEHICLES[vehicle]
        self.origin_lat, self.origin_lon, self.altitude_m = origin
        self.ignored = 0
        """Messages addressed to this vehicle that it does not act on."""

    def enable_signing(self, key: bytes) -> None:
        """MAVLink 2 signing of both components' messages; unsigned input is refused."""
        self.signing = [Signing(self.conn.mav, key), Signing(self.adsb, key)]

    def close(self) -> None:
        self.conn.close()

    def _lat_lon_e7(self, east_m, north_m) -> tuple[int, int]:
        lat, lon = offset_to_lat_lon(self.origin_lat, self.origin_lon, east_m, north_m)
        return units.deg_to_deg_e7(float(lat)), units.deg_to_deg_e7(float(lon))

    def send_timesync(self, request_ns: int) -> None:
        """A TIMESYNC request (``tc1`` 0) stamped ``request_ns``; a MAVLink component answers it."""
        self.conn.mav.timesync_send(0, request_ns)

    def send_heartbeat(self) -> None:
        self.conn.mav.heartbeat_send(
            self.vehicle_type,
            mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
            _BASE_MODE,
            self.custom_mode,
            mavlink.MAV_STATE_ACTIVE,
        )

    def send_ownship(
        self,
        time_s: float,
        position,
        course_rad: float,
        speed_mps: float,
        turn_rate: float,
        yaw_rad: float | None = None,
        yaw_rate: float | None = None,
        height_m: float = 0.0,
        vertical_speed_mps: float = 0.0,
    ) -> None:
        """GLOBAL_POSITION_INT and ATTITUDE at vehicle time ``time_s`` (level flight, home at MSL).

        The velocity is along ``course_rad``; the heading (``hdg``, ATTITUDE yaw) is ``yaw_rad``,
        the course unless the nose points elsewhere.
        """
        yaw_rad = course_rad if yaw_rad is None else yaw_rad
        yaw_rate = turn_rate if yaw_rate is None else yaw_rate
        time_ms = units.s_to_ms(time_s)
        lat, lon = self._lat_lon_e7(position[0], position[1])
        alt_mm = units.m_to_mm(self.altitude_m + height_m)
        north = speed_mps * math.cos(course_rad)
        east = speed_mps * math.sin(course_rad)
        self.conn.mav.global_position_int_send(
            time_ms,
            lat,
            lon,
            alt_mm,
            units.m_to_mm(height_m),  # relative_alt: above home, at the origin's altitude
            units.m_to_cm(north),
            units.m_to_cm(east),
            units.m_to_cm(-vertical_speed_mps),
            units.rad_to_cdeg(yaw_rad),
        )
        roll = math.atan2(speed_mps * turn_rate, 9.80665)  # coordinated turn
        yaw = math.remainder(yaw_rad, 2.0 * math.pi)
        self.conn.mav.attitude_send(time_ms, roll, 0.0, yaw, 0.0, 0.0, yaw_rate)

    def send_adsb(
        self, index: int, position, velocity, tslc_s: int, height_m: float = 0.0, v_up_mps: float = 0.0
    ) -> None:
        """One ADSB_VEHICLE for intruder ``index``: ``position`` (m) and ``velocity`` (m/s), east, north,
        height above the origin and vertical speed, received ``tslc_s`` whole seconds ago."""
        lat, lon = offset_to_lat_lon(self.origin_lat, self.origin_lon, position[0], position[1])
        message = units.encode_adsb_vehicle(
            self.adsb,
            ICAO_BASE + index,
            float(lat),
            float(lon),
            self.altitude_m + float(height_m),
            float(velocity[0]),
            float(velocity[1]),
            f"INTR{index + 1}".encode(),
            mavlink.ADSB_EMITTER_TYPE_LIGHT,
            tslc_s,
            ADSB_FLAGS,
            float(v_up_mps),
        )
        self.adsb.send(message)

    def receive(self, deadline: float) -> Event | None:
        """The next event before the ``time.monotonic()`` deadline; None once it has passed."""
        while True:
            remaining = deadline - time.monotonic()
            msg = self.conn.recv_match(blocking=remaining > 0, timeout=max(remaining, 0.0))
            if msg is None:
                return None
            event = self._decode(msg)
            if event is not None:
                return event

    def _addressed_to_me(self, msg) -> bool:
        return msg.target_system in (0, self.system_id) and msg.target_component in (0, AUTOPILOT_COMPONENT)

    def _decode(self, msg) -> Event | None:
        kind = msg.get_type()
        if kind == "HEARTBEAT":
            if msg.type == mavlink.MAV_TYPE_ONBOARD_CONTROLLER:
                return ServiceHeartbeat(msg.get_srcSystem(), msg.get_srcComponent())
            return None
        if kind in ("SET_POSITION_TARGET_LOCAL_NED", "SET_POSITION_TARGET_GLOBAL_INT"):
            return self._position_target(msg) if self._addressed_to_me(msg) else None
        if kind in ("COMMAND_INT", "COMMAND_LONG"):
            return self._command(msg) if self._addressed_to_me(msg) else None
        if kind == "TIMESYNC":
            return TimeSyncAnswer(msg.ts1) if msg.tc1 != 0 else None
        if kind == "COLLISION":
            return Alert("collision", icao=msg.id, threat_level=msg.threat_level)
        if kind == "STATUSTEXT":
            return Alert("statustext", severity=msg.severity, text=msg.text)
        return None

    def _position_target(self, msg) -> CourseCommand | None:
        if msg.coordinate_frame not in _NED_VELOCITY_FRAMES:
            self.ignored += 1
            return None
        speed = math.hypot(msg.vx, msg.vy)
        vertical = None if msg.type_mask & mavlink.POSITION_TARGET_TYPEMASK_VZ_IGNORE else -msg.vz
        if not msg.type_mask & _VELOCITY_IGNORED and speed > 0.1:
            return CourseCommand(
                math.atan2(msg.vy, msg.vx), "velocity", speed_mps=speed, vertical_speed_mps=vertical
            )
        if not msg.type_mask & mavlink.POSITION_TARGET_TYPEMASK_YAW_IGNORE:
            return CourseCommand(msg.yaw, "velocity")
        self.ignored += 1
        return None

    def _command(self, msg) -> CourseCommand | AltitudeCommand | CancelOverride | None:
        result, event = mavlink.MAV_RESULT_UNSUPPORTED, None
        plane = self.vehicle_type == mavlink.MAV_TYPE_FIXED_WING
        if msg.command == mavlink.MAV_CMD_GUIDED_CHANGE_HEADING:
            result, event = self._change_heading(msg)
        elif msg.command == mavlink.MAV_CMD_GUIDED_CHANGE_ALTITUDE and plane and hasattr(msg, "frame"):
            result, event = self._change_altitude(msg)  # as a COMMAND_INT
        elif (
            msg.command == mavlink.MAV_CMD_CONDITION_YAW and self.vehicle_type != mavlink.MAV_TYPE_FIXED_WING
        ):
            result, event = self._condition_yaw(msg)  # ArduPlane 4.5.7 answers UNSUPPORTED (SITL)
        else:
            self.ignored += 1
        self.conn.mav.command_ack_send(
            msg.command, result, target_system=msg.get_srcSystem(), target_component=msg.get_srcComponent()
        )
        return event

    @staticmethod
    def _change_altitude(msg) -> tuple[int, AltitudeCommand | None]:
        """ArduPlane's GUIDED_CHANGE_ALTITUDE: altitude (MSL) in ``z``, rate in param3 (0: at once)."""
        if msg.frame != mavlink.MAV_FRAME_GLOBAL or not math.isfinite(msg.z) or msg.z in (-1.0, 0.0):
            return mavlink.MAV_RESULT_DENIED, None
        rate = abs(msg.param3) if msg.param3 else math.inf
        return mavlink.MAV_RESULT_ACCEPTED, AltitudeCommand(msg.z, rate)

    @staticmethod
    def _change_heading(msg) -> tuple[int, CourseCommand | CancelOverride | None]:
        heading_type, heading_deg = round(msg.param1), msg.param2
        if heading_type == HEADING_TYPE_DEFAULT:
            return mavlink.MAV_RESULT_ACCEPTED, CancelOverride("change_heading")
        if heading_type not in (0, 1) or not 0.0 <= heading_deg < 360.0:
            return mavlink.MAV_RESULT_DENIED, None
        return mavlink.MAV_RESULT_ACCEPTED, CourseCommand(math.radians(heading_deg), "change_heading")

    @staticmethod
    def _condition_yaw(msg) -> tuple[int, CourseCommand | None]:
        angle_deg, rate_deg_s, direction, relative = msg.param1, msg.param2, msg.param3, msg.param4
        if not math.isfinite(angle_deg) or abs(angle_deg) > 360.0 or direction not in (-1.0, 0.0, 1.0):
            return mavlink.MAV_RESULT_DENIED, None
        rate = math.radians(rate_deg_s) if rate_deg_s > 0 else None
        if relative:
            turn = math.radians(angle_deg) * (-1.0 if direction < 0 else 1.0)
            return mavlink.MAV_RESULT_ACCEPTED, CourseCommand(
                turn, "condition_yaw", rate_rad_s=rate, relative=True
            )
        return mavlink.MAV_RESULT_ACCEPTED, CourseCommand(
            math.radians(angle_deg), "condition_yaw", rate_rad_s=rate
        )
