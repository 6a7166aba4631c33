"""Per-autopilot adapters: how a flight mode is named, encoded in DO_SET_MODE and read from HEARTBEAT.

The service takes control and hands it back through an :class:`Autopilot`; the setpoint
messages themselves (:mod:`daa_service.actuation`) are the same for ArduPilot and PX4.
"""

from __future__ import annotations

from daa_service.autopilots.ardupilot import ArduPilot
from daa_service.autopilots.base import Autopilot, Mode
from daa_service.autopilots.px4 import PX4
from daa_service.decode import MAV_AUTOPILOT_ARDUPILOTMEGA, MAV_AUTOPILOT_PX4, Heartbeat

__all__ = ["PX4", "ArduPilot", "Autopilot", "Mode", "autopilot_for"]


def autopilot_for(heartbeat: Heartbeat) -> Autopilot | None:
    """The adapter for the autopilot that sent ``heartbeat``; None for one we cannot command modes of."""
    if heartbeat.autopilot == MAV_AUTOPILOT_ARDUPILOTMEGA:
        return ArduPilot(plane=heartbeat.is_fixed_wing)
    if heartbeat.autopilot == MAV_AUTOPILOT_PX4:
        return PX4(plane=heartbeat.is_fixed_wing)
    return None
