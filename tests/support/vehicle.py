"""A scripted vehicle for tests and benchmarks: the MAVLink frames an autopilot and ADS-B receiver send.

SI values in, MAVLink 2 frames (bytes) out, through :mod:`daa_service.mavlink_units`. Not used by
the running service.
"""

from __future__ import annotations

import math

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from daa_service import mavlink_units as units

ADSB_ALL_VALID = 1 | 2 | 4 | 8 | 16 | 32 | 64 | 128 | 256  # every flag but SOURCE_UAT
COPTER_GUIDED = (mavlink2.MAV_TYPE_QUADROTOR, mavlink2.COPTER_MODE_GUIDED)
PLANE_GUIDED = (mavlink2.MAV_TYPE_FIXED_WING, mavlink2.PLANE_MODE_GUIDED)
ARMED_GUIDED_BASE_MODE = 1 | 8 | 16 | 128  # custom mode, guided, stabilize, armed


class ScriptedVehicle:
    """Encodes an autopilot (component 1) and its ADS-B receiver (component 156) of one system."""

    def __init__(self, system_id: int = 1) -> None:
        self.autopilot = mavlink2.MAVLink(None, srcSystem=system_id, srcComponent=1)
        self.receiver = mavlink2.MAVLink(None, srcSystem=system_id, srcComponent=156)

    def heartbeat(self, vehicle: tuple[int, int] = COPTER_GUIDED, armed: bool = True) -> bytes:
        vehicle_type, mode = vehicle
        base_mode = ARMED_GUIDED_BASE_MODE if armed else ARMED_GUIDED_BASE_MODE & ~128
        message = self.autopilot.heartbeat_encode(
            vehicle_type, mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA, base_mode, mode, 4
        )
        return message.pack(self.autopilot)

    def position(
        self,
        time_s: float,
        lat_deg: float,
        lon_deg: float,
        alt_m: float,
        v_east_mps: float,
        v_north_mps: float,
        heading_rad: float | None = None,
    ) -> bytes:
        """GLOBAL_POSITION_INT; the heading defaults to the course of the velocity."""
        if heading_rad is None:
            heading_rad = math.atan2(v_east_mps, v_north_mps)
        message = self.autopilot.global_position_int_encode(
            units.s_to_ms(time_s),
            units.deg_to_deg_e7(lat_deg),
            units.deg_to_deg_e7(lon_deg),
            units.m_to_mm(alt_m),
            units.m_to_mm(alt_m),
            units.m_to_cm(v_north_mps),
            units.m_to_cm(v_east_mps),
            0,
            units.rad_to_cdeg(heading_rad),
        )
        return message.pack(self.autopilot)

    def adsb(
        self, icao: int, *place_and_velocity: float, tslc_s: int = 1, flags: int = ADSB_ALL_VALID
    ) -> bytes:
        """ADSB_VEHICLE as ArduPilot's simulated receiver sends it (QNH altitude, squawk 1200):
        ``place_and_velocity`` is lat_deg, lon_deg, alt_m, v_east_mps, v_north_mps."""
        message = units.encode_adsb_vehicle(
            self.receiver,
            icao,
            *place_and_velocity,
            f"T{icao & 0xFFFF:04X}".encode(),
            mavlink2.ADSB_EMITTER_TYPE_UAV,
            tslc_s,
            flags,
        )
        return message.pack(self.receiver)

    def ack(self, command: int, result: int, target_system: int = 1, target_component: int = 196) -> bytes:
        message = self.autopilot.command_ack_encode(command, result, 0, 0, target_system, target_component)
        return message.pack(self.autopilot)
