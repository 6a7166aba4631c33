"""PX4, by its documented encoding (untested against PX4 itself: no PX4 SITL here).

HEARTBEAT ``custom_mode`` holds the main mode in bits 16-23 and the sub mode in bits 24-31
(``px4_custom_mode``); MAV_CMD_DO_SET_MODE takes MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, the main mode
and the sub mode as param1..3. OFFBOARD is accepted only while setpoints already stream (PX4
refuses the switch otherwise and leaves offboard when they stop for COM_OF_LOSS_T), so the
service streams them for :attr:`setpoints_before_guided_s` before asking for it.
"""

from __future__ import annotations

from daa_service.autopilots.base import MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, Autopilot, Mode

MAIN_MANUAL, MAIN_ALTCTL, MAIN_POSCTL, MAIN_AUTO, MAIN_ACRO, MAIN_OFFBOARD, MAIN_STABILIZED = (
    1,
    2,
    3,
    4,
    5,
    6,
    7,
)
AUTO_READY, AUTO_TAKEOFF, AUTO_LOITER, AUTO_MISSION, AUTO_RTL, AUTO_LAND = 1, 2, 3, 4, 5, 6
MAIN_NAMES = {
    MAIN_MANUAL: "manual",
    MAIN_ALTCTL: "altctl",
    MAIN_POSCTL: "posctl",
    MAIN_ACRO: "acro",
    MAIN_OFFBOARD: "guided",
    MAIN_STABILIZED: "stabilized",
}
AUTO_NAMES = {AUTO_READY: "ready", AUTO_TAKEOFF: "takeoff", AUTO_LOITER: "loiter", AUTO_MISSION: "auto",
              AUTO_RTL: "rtl", AUTO_LAND: "land"}  # fmt: skip


def custom_mode(main: int, sub: int = 0) -> int:
    return (sub << 24) | (main << 16)


class PX4(Autopilot):
    name = "px4"
    setpoints_before_guided_s = 1.0

    def mode(self, custom: int) -> Mode:
        main, sub = (custom >> 16) & 0xFF, (custom >> 24) & 0xFF
        if main == MAIN_AUTO:
            return Mode(custom_mode(main, sub), AUTO_NAMES.get(sub, f"auto.{sub}"))
        return Mode(custom_mode(main), MAIN_NAMES.get(main, f"main {main}"))  # sub modes of others: ignored

    def named(self, name: str) -> Mode:
        for main, main_name in MAIN_NAMES.items():
            if main_name == name:
                return Mode(custom_mode(main), name)
        for sub, sub_name in AUTO_NAMES.items():
            if sub_name == name:
                return Mode(custom_mode(MAIN_AUTO, sub), name)
        raise KeyError(name)

    def set_mode_params(self, mode: Mode) -> tuple[float, float, float]:
        main, sub = (mode.custom_mode >> 16) & 0xFF, (mode.custom_mode >> 24) & 0xFF
        return float(MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), float(main), float(sub)
