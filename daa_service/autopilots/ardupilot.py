"""ArduPilot (ArduCopter, ArduPlane): ``custom_mode`` is the mode number, DO_SET_MODE param2 carries it."""

from __future__ import annotations

from daa_service.autopilots.base import MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, Autopilot, Mode

COPTER_MODES = {
    "stabilize": 0,
    "alt_hold": 2,
    "auto": 3,
    "guided": 4,
    "loiter": 5,
    "rtl": 6,
    "land": 9,
    "brake": 17,
}
PLANE_MODES = {
    "manual": 0, "fbwa": 5, "cruise": 7, "auto": 10, "rtl": 11, "loiter": 12, "takeoff": 13, "guided": 15,
}  # fmt: skip


class ArduPilot(Autopilot):
    name = "ardupilot"

    def __init__(self, plane: bool) -> None:
        super().__init__(plane)
        self._numbers = PLANE_MODES if plane else COPTER_MODES
        self._names = {number: name for name, number in self._numbers.items()}

    def mode(self, custom_mode: int) -> Mode:
        return Mode(custom_mode, self._names.get(custom_mode, f"mode {custom_mode}"))

    def named(self, name: str) -> Mode:
        return Mode(self._numbers[name], name)

    def set_mode_params(self, mode: Mode) -> tuple[float, float, float]:
        return float(MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), float(mode.custom_mode), 0.0
