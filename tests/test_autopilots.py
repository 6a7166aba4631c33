"""Per-autopilot mode encoding: ArduPilot mode numbers, PX4 main/sub custom modes (by PX4's documentation)."""

from daa_service.autopilots import PX4, ArduPilot, autopilot_for
from daa_service.autopilots.px4 import custom_mode
from daa_service.decode import Heartbeat


def test_ardupilot_modes_by_vehicle():
    copter, plane = ArduPilot(plane=False), ArduPilot(plane=True)
    assert copter.named("guided").custom_mode == 4 and plane.named("guided").custom_mode == 15
    assert copter.named("auto").custom_mode == 3 and plane.named("auto").custom_mode == 10
    assert copter.mode(5).name == "loiter" and plane.mode(12).name == "loiter"
    assert copter.is_guided(4) and not copter.is_guided(3)
    message = plane.set_mode(7, plane.named("auto"))
    assert (message.target_system, message.target_component, message.command) == (7, 1, 176)
    assert (message.param1, message.param2, message.param3) == (1.0, 10.0, 0.0)


def test_px4_custom_mode_is_main_mode_in_bits_16_23_and_sub_mode_in_24_31():
    px4 = PX4(plane=False)
    offboard = px4.named("guided")
    assert offboard.custom_mode == 6 << 16 and px4.is_guided(6 << 16)
    mission = px4.named("auto")
    assert mission.custom_mode == (4 << 24) | (4 << 16)  # AUTO.MISSION
    assert px4.mode((4 << 24) | (4 << 16)).name == "auto" and px4.is_mission(mission)
    assert px4.mode((3 << 24) | (4 << 16)).name == "loiter"  # AUTO.LOITER
    assert px4.mode(custom_mode(3)).name == "posctl"
    message = px4.set_mode(1, offboard)
    assert (message.command, message.param1, message.param2, message.param3) == (176, 1.0, 6.0, 0.0)
    message = px4.set_mode(1, px4.named("rtl"))
    assert (message.param2, message.param3) == (4.0, 5.0)  # AUTO.RTL


def test_px4_offboard_waits_for_streaming_setpoints():
    assert (
        PX4(plane=False).setpoints_before_guided_s > 0
        and ArduPilot(plane=False).setpoints_before_guided_s == 0
    )


def test_adapter_from_heartbeat():
    def beat(autopilot, vehicle_type):
        return Heartbeat(1, 1, vehicle_type, autopilot, 0, 0)

    assert isinstance(autopilot_for(beat(3, 2)), ArduPilot) and not autopilot_for(beat(3, 2)).plane
    assert autopilot_for(beat(3, 1)).plane
    assert isinstance(autopilot_for(beat(12, 2)), PX4)
    assert autopilot_for(beat(0, 2)) is None  # a generic autopilot: no mode changes
