"""What the service needs to know of an autopilot's flight modes."""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

MAV_CMD_DO_SET_MODE = 176
MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 1
AUTOPILOT_COMPONENT = 1


@dataclass(frozen=True)
class Mode:
    """A flight mode as the autopilot's HEARTBEAT reports it (``custom_mode``), with its name."""

    custom_mode: int
    name: str


class Autopilot(ABC):
    """Flight modes of one autopilot family for one vehicle kind (``plane`` or not)."""

    name: str
    setpoints_before_guided_s: float = 0.0
    """How long setpoints must already stream before the guided mode is accepted (PX4 OFFBOARD)."""

    def __init__(self, plane: bool) -> None:
        self.plane = plane

    @abstractmethod
    def mode(self, custom_mode: int) -> Mode:
        """The mode a HEARTBEAT's ``custom_mode`` means."""

    @abstractmethod
    def named(self, name: str) -> Mode:
        """A mode by its name (``guided``, ``auto``, ``loiter``, ``rtl``); KeyError if it has none."""

    @abstractmethod
    def set_mode_params(self, mode: Mode) -> tuple[float, float, float]:
        """param1..param3 of MAV_CMD_DO_SET_MODE for ``mode``."""

    def is_guided(self, custom_mode: int) -> bool:
        return self.mode(custom_mode) == self.named("guided")

    def is_takeoff(self, custom_mode: int) -> bool:
        """A take-off mode (ArduPlane TAKEOFF, PX4 AUTO.TAKEOFF; ArduCopter has none)."""
        return self.mode(custom_mode).name == "takeoff"

    def is_mission(self, mode: Mode) -> bool:
        """The mode that flies the mission (resumed at MISSION_SET_CURRENT's item)."""
        return mode == self.named("auto")

    def set_mode(self, target_system: int, mode: Mode) -> Any:
        p1, p2, p3 = self.set_mode_params(mode)
        return mavlink2.MAVLink_command_long_message(
            target_system, AUTOPILOT_COMPONENT, MAV_CMD_DO_SET_MODE, 0, p1, p2, p3, 0.0, 0.0, 0.0, 0.0
        )

    def mission_set_current(self, target_system: int, sequence: int) -> Any:
        return mavlink2.MAVLink_mission_set_current_message(target_system, AUTOPILOT_COMPONENT, sequence)
