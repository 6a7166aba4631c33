"""Acting: heading setpoints as MAVLink messages for the autopilot, in one of three modes.

``velocity``  SET_POSITION_TARGET_LOCAL_NED, velocity along the heading at the given ground speed
              plus yaw (type mask 2503), with the commanded vertical speed as its down component;
              ArduCopter GUIDED, PX4 offboard. The service repeats it.
``plane``     COMMAND_INT MAV_CMD_GUIDED_CHANGE_HEADING (course over ground); ArduPlane GUIDED.
              Cancelled with HEADING_TYPE_DEFAULT. A vertical resolution is a target altitude:
              COMMAND_INT MAV_CMD_GUIDED_CHANGE_ALTITUDE (frame GLOBAL, metres above mean sea
              level, param3 the climb or descent rate), which ArduPlane accepts in GUIDED.
``yaw``       COMMAND_LONG MAV_CMD_CONDITION_YAW, absolute heading (yaw only, not the course).

Mode changes and hand-back are per autopilot (:mod:`daa_service.autopilots`,
:mod:`daa_service.handback`). Messages are built here and sent by the link; nothing in this
module touches a socket.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import StrEnum
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from daa_service.decode import Heartbeat

VELOCITY_YAW_TYPE_MASK = 2503
"""Ignore position (1, 2, 4), acceleration (64, 128, 256) and yaw rate (2048): velocity + yaw."""
MAV_FRAME_LOCAL_NED = 1
MAV_FRAME_GLOBAL = 0
MAV_CMD_GUIDED_CHANGE_HEADING = 43002
MAV_CMD_GUIDED_CHANGE_ALTITUDE = 43001
MAV_CMD_CONDITION_YAW = 115
MAV_CMD_SET_MESSAGE_INTERVAL = 511
HEADING_TYPE_COURSE_OVER_GROUND = 0
HEADING_TYPE_DEFAULT = 2
AUTOPILOT_COMPONENT = 1


class SetpointMode(StrEnum):
    VELOCITY = "velocity"
    PLANE = "plane"
    YAW = "yaw"


def default_mode(heartbeat: Heartbeat) -> SetpointMode:
    """Planes take a course command; everything else a velocity setpoint."""
    return SetpointMode.PLANE if heartbeat.is_fixed_wing else SetpointMode.VELOCITY


@dataclass(frozen=True)
class Setpoint:
    """A commanded heading (rad, clockwise from north) at a ground speed (m/s); optionally a vertical
    speed (m/s, up positive) and, for a plane, the altitude it leads to (m above mean sea level)."""

    mode: SetpointMode
    heading_rad: float
    speed_mps: float
    vertical_speed_mps: float = 0.0
    altitude_m: float | None = None

    def as_dict(self) -> dict[str, Any]:
        out = {
            "mode": str(self.mode),
            "heading_deg": round(math.degrees(self.heading_rad), 3),
            "speed_mps": round(self.speed_mps, 3),
            "vertical_speed_mps": round(self.vertical_speed_mps, 3),
        }
        if self.altitude_m is not None:
            out["altitude_m"] = round(self.altitude_m, 2)
        return out


class Actuator:
    """Builds the messages of a setpoint mode for the autopilot ``target_system``, component 1."""

    def __init__(
        self,
        mode: SetpointMode,
        target_system: int,
        yaw_rate_deg_s: float = 10.0,
        plane_turn_accel_mps2: float = 10.0,
    ) -> None:
        self.mode = mode
        self.target_system = target_system
        self.yaw_rate_deg_s = yaw_rate_deg_s
        self.plane_turn_accel_mps2 = plane_turn_accel_mps2

    def command(self, setpoint: Setpoint, time_boot_ms: int) -> Any:
        heading = setpoint.heading_rad % (2.0 * math.pi)
        if self.mode is SetpointMode.VELOCITY:
            north = setpoint.speed_mps * math.cos(heading)
            east = setpoint.speed_mps * math.sin(heading)
            return mavlink2.MAVLink_set_position_target_local_ned_message(
                time_boot_ms & 0xFFFFFFFF,
                self.target_system,
                AUTOPILOT_COMPONENT,
                MAV_FRAME_LOCAL_NED,
                VELOCITY_YAW_TYPE_MASK,
                0.0, 0.0, 0.0,
                north, east, -setpoint.vertical_speed_mps,
                0.0, 0.0, 0.0,
                heading, 0.0,
            )  # fmt: skip
        heading_deg = round(math.degrees(heading), 3) % 360.0  # as float32 on the wire, 359.99999… is 360.0
        if self.mode is SetpointMode.PLANE:
            return self._change_heading(HEADING_TYPE_COURSE_OVER_GROUND, heading_deg)
        return mavlink2.MAVLink_command_long_message(
            self.target_system, AUTOPILOT_COMPONENT, MAV_CMD_CONDITION_YAW, 0,
            heading_deg, self.yaw_rate_deg_s, 0.0, 0.0, 0.0, 0.0, 0.0,
        )  # fmt: skip

    def altitude(self, setpoint: Setpoint, rate_mps: float) -> Any | None:
        """A plane's altitude command for ``setpoint`` (None for other modes or without an altitude)."""
        if self.mode is not SetpointMode.PLANE or setpoint.altitude_m is None:
            return None
        return mavlink2.MAVLink_command_int_message(
            self.target_system, AUTOPILOT_COMPONENT, MAV_FRAME_GLOBAL, MAV_CMD_GUIDED_CHANGE_ALTITUDE, 0, 0,
            0.0, 0.0, abs(rate_mps), 0.0, 0, 0, setpoint.altitude_m,
        )  # fmt: skip

    def cancel(self) -> Any | None:
        """The message that hands the heading back to the autopilot, if the mode has one."""
        if self.mode is SetpointMode.PLANE:
            return self._change_heading(HEADING_TYPE_DEFAULT, 0.0)
        return None

    def _change_heading(self, heading_type: int, heading_deg: float) -> Any:
        return mavlink2.MAVLink_command_int_message(
            self.target_system, AUTOPILOT_COMPONENT, MAV_FRAME_GLOBAL, MAV_CMD_GUIDED_CHANGE_HEADING, 0, 0,
            heading_type, heading_deg, self.plane_turn_accel_mps2, 0.0, 0, 0, 0.0,
        )  # fmt: skip


def message_interval(target_system: int, message_id: int, rate_hz: float) -> Any:
    """MAV_CMD_SET_MESSAGE_INTERVAL: ask the autopilot to stream ``message_id`` at ``rate_hz``."""
    return mavlink2.MAVLink_command_long_message(
        target_system, AUTOPILOT_COMPONENT, MAV_CMD_SET_MESSAGE_INTERVAL, 0,
        float(message_id), 1e6 / rate_hz, 0.0, 0.0, 0.0, 0.0, 0.0,
    )  # fmt: skip


def param_request(target_system: int, name: str) -> Any:
    return mavlink2.MAVLink_param_request_read_message(
        target_system, AUTOPILOT_COMPONENT, name.encode("ascii"), -1
    )


def mission_request(target_system: int, sequence: int) -> Any:
    """MISSION_REQUEST_INT: ask for one item of the mission (the answer is MISSION_ITEM_INT)."""
    return mavlink2.MAVLink_mission_request_int_message(
        target_system, AUTOPILOT_COMPONENT, sequence, mavlink2.MAV_MISSION_TYPE_MISSION
    )
