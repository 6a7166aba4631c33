"""Decoding MAVLink into SI value objects: units, validity flags, sentinels, tslc, drop counts."""

import math

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from daa_service.decode import (
    Attitude,
    CommandAck,
    Decoder,
    Heartbeat,
    MissionWaypoint,
    OwnshipFix,
    TrafficReport,
    TrafficSource,
    VfrHud,
)
from daa_service.mavlink_units import INT32_MAX, UINT16_MAX
from tests.support.vehicle import PLANE_GUIDED, ScriptedVehicle

ALL_FLAGS = 1 | 2 | 4 | 8 | 16 | 32 | 64 | 128 | 256


def parse(frame: bytes):
    parser = mavlink2.MAVLink(None)
    parser.robust_parsing = True
    (message,) = parser.parse_buffer(frame)
    return message


def adsb(**fields):
    """An ADSB_VEHICLE frame from component 156 of system 1 with the given raw fields."""
    values = dict(
        ICAO_address=0xABC123,
        lat=473977420,
        lon=85455940,
        altitude_type=0,
        altitude=584_000,
        heading=9000,
        hor_velocity=1250,
        ver_velocity=-150,
        callsign=b"DAA1",
        emitter_type=14,
        tslc=1,
        flags=ALL_FLAGS,
        squawk=1200,
    )
    values.update(fields)
    mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=156)
    return parse(mav.adsb_vehicle_encode(**values).pack(mav))


@pytest.fixture
def decoder():
    d = Decoder(own_icao=0x123456, max_tslc_s=5.0)
    d.autopilot_system = 1
    return d


def test_adsb_units_and_tslc_back_dating(decoder):
    report = decoder.decode(adsb(), vehicle_time_s=100.0)
    assert isinstance(report, TrafficReport)
    assert report.source is TrafficSource.ADSB and report.id == 0xABC123
    assert report.time_s == pytest.approx(99.0)  # stamped at arrival, back-dated by tslc
    assert report.lat_deg == pytest.approx(47.3977420) and report.lon_deg == pytest.approx(8.5455940)
    assert report.alt_m == pytest.approx(584.0)
    assert report.v_east_mps == pytest.approx(12.5) and abs(report.v_north_mps) < 1e-9  # heading 90°
    assert report.v_up_mps == pytest.approx(-1.5)
    assert report.callsign == "DAA1"
    assert not decoder.dropped


def test_adsb_heading_is_course_clockwise_from_north(decoder):
    report = decoder.decode(adsb(heading=22500, hor_velocity=1000), 0.0)  # south-west
    assert report.v_east_mps == pytest.approx(-10 / math.sqrt(2))
    assert report.v_north_mps == pytest.approx(-10 / math.sqrt(2))


def test_adsb_flags_honoured(decoder):
    no_alt = decoder.decode(adsb(flags=ALL_FLAGS & ~2), 10.0)
    assert no_alt.alt_m is None
    no_vz = decoder.decode(adsb(flags=ALL_FLAGS & ~128), 10.0)
    assert no_vz.v_up_mps == 0.0
    assert decoder.decode(adsb(flags=ALL_FLAGS & ~1), 10.0) is None
    assert decoder.decode(adsb(flags=ALL_FLAGS & ~8), 10.0) is None
    assert decoder.decode(adsb(flags=ALL_FLAGS & ~4), 10.0) is None
    assert decoder.decode(adsb(flags=0), 10.0) is None
    assert decoder.dropped == {
        "ADSB_VEHICLE.no_coords": 2,
        "ADSB_VEHICLE.no_velocity": 2,
    }


@pytest.mark.parametrize(
    ("fields", "reason"),
    [
        ({"lat": INT32_MAX}, "position_invalid"),
        ({"lon": INT32_MAX}, "position_invalid"),
        ({"lat": 900_000_001}, "position_range"),
        ({"lon": -1_800_000_001}, "position_range"),
        ({"heading": UINT16_MAX}, "heading_invalid"),
        ({"heading": 36000}, "heading_range"),
        ({"hor_velocity": UINT16_MAX}, "speed_invalid"),
        ({"hor_velocity": 40_001}, "speed_range"),
        ({"altitude": INT32_MAX}, "altitude_invalid"),
        ({"altitude": 40_000_000}, "altitude_range"),
        ({"tslc": 6}, "stale"),
        ({"ICAO_address": 0x123456}, "own_icao"),
    ],
)
def test_adsb_rejections_counted_by_reason(decoder, fields, reason):
    assert decoder.decode(adsb(**fields), 10.0) is None
    assert decoder.dropped == {f"ADSB_VEHICLE.{reason}": 1}


def test_adsb_edges_accepted(decoder):
    assert decoder.decode(adsb(lat=900_000_000, lon=-1_800_000_000, heading=35999), 10.0) is not None
    assert decoder.decode(adsb(tslc=5), 10.0).time_s == pytest.approx(5.0)


def test_adsb_without_vehicle_time_is_dropped(decoder):
    assert decoder.decode(adsb(), None) is None
    assert decoder.dropped == {"ADSB_VEHICLE.no_vehicle_time": 1}


def test_own_icao_only_ignored_when_configured():
    decoder = Decoder(own_icao=None)
    assert decoder.decode(adsb(ICAO_address=0x123456), 1.0) is not None


def test_ownship_position_velocity_heading(decoder):
    vehicle = ScriptedVehicle(system_id=1)
    fix = decoder.decode(parse(vehicle.position(12.345, 47.0, 8.0, 500.0, 3.0, -4.0)), None)
    assert isinstance(fix, OwnshipFix)
    assert fix.time_s == pytest.approx(12.345)
    assert (fix.lat_deg, fix.lon_deg, fix.alt_m) == (
        pytest.approx(47.0),
        pytest.approx(8.0),
        pytest.approx(500.0),
    )
    assert (fix.v_east_mps, fix.v_north_mps) == (pytest.approx(3.0), pytest.approx(-4.0))
    assert fix.heading_rad == pytest.approx(math.atan2(3.0, -4.0) % (2 * math.pi), abs=1e-3)


def test_ownship_unknown_heading_and_other_systems():
    decoder = Decoder(cooperative_traffic=True, own_system=200)
    other = ScriptedVehicle(system_id=7)
    assert decoder.decode(parse(other.position(1.0, 47.0, 8.0, 500.0, 1.0, 0.0)), 5.0) is None
    assert decoder.dropped == {"GLOBAL_POSITION_INT.no_autopilot_yet": 1}
    decoder.autopilot_system = 1
    mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    raw = mav.global_position_int_encode(1000, 470000000, 80000000, 500000, 0, 100, 0, 0, UINT16_MAX)
    assert decoder.decode(parse(raw.pack(mav)), None).heading_rad is None
    traffic = decoder.decode(parse(other.position(1.0, 47.0, 8.0, 500.0, 1.0, 0.0)), 5.0)
    assert isinstance(traffic, TrafficReport)
    assert traffic.source is TrafficSource.MAVLINK and traffic.id == 7 and traffic.time_s == 5.0
    decoder.cooperative_traffic = False
    assert decoder.decode(parse(other.position(1.0, 47.0, 8.0, 500.0, 1.0, 0.0)), 5.0) is None
    assert decoder.dropped["GLOBAL_POSITION_INT.other_system"] == 1


def test_attitude_vfr_hud_heartbeat_ack(decoder):
    mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    attitude = decoder.decode(parse(mav.attitude_encode(0, 0.0, 0.0, -math.pi / 2, 0, 0, 0).pack(mav)), None)
    assert attitude == Attitude(pytest.approx(1.5 * math.pi))
    hud = decoder.decode(parse(mav.vfr_hud_encode(14.0, 12.5, 270, 50, 100.0, 0.0).pack(mav)), None)
    assert hud == VfrHud(12.5, pytest.approx(1.5 * math.pi))
    beat = decoder.decode(parse(ScriptedVehicle().heartbeat(PLANE_GUIDED)), None)
    assert isinstance(beat, Heartbeat)
    assert beat.is_vehicle and beat.armed and beat.is_fixed_wing and beat.custom_mode == 15  # GUIDED
    ack = decoder.decode(parse(ScriptedVehicle().ack(43002, 4)), None)
    assert ack == CommandAck(1, 43002, 4, 1) and ack.refused
    bad_yaw = mav.attitude_encode(0, 0.0, 0.0, float("nan"), 0, 0, 0).pack(mav)
    assert decoder.decode(parse(bad_yaw), None) is None
    assert decoder.dropped == {"ATTITUDE.yaw_invalid": 1}


def test_companion_heartbeat_is_not_a_vehicle(decoder):
    mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=196)
    beat = decoder.decode(parse(mav.heartbeat_encode(18, 8, 0, 0, 4).pack(mav)), None)
    assert not beat.is_vehicle


def test_corrupt_and_unknown_frames_counted(decoder):
    frame = bytearray(ScriptedVehicle().adsb(0xABC, 47.0, 8.0, 500.0, 10.0, 0.0))
    frame[-3] ^= 0xFF  # payload byte flipped: CRC fails
    parser = mavlink2.MAVLink(None)
    parser.robust_parsing = True
    messages = parser.parse_buffer(bytes(frame))
    # an unknown message id with a valid-looking frame
    unknown = bytes([0xFD, 1, 0, 0, 0, 1, 1, 0x39, 0x30, 0x00, 0x42, 0x00, 0x00])
    messages += parser.parse_buffer(unknown) or []
    for message in messages:
        assert decoder.decode(message, 1.0) is None
    assert decoder.dropped["BAD_DATA"] >= 1
    assert set(decoder.dropped) <= {"BAD_DATA", "UNKNOWN"}


def mission_item(seq=3, command=16, frame=6, x=474_100_000, y=85_450_000, target_system=1, mission_type=0):
    """A MISSION_ITEM_INT frame from the autopilot (system 1, component 1) to system 1."""
    mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    message = mav.mission_item_int_encode(
        target_system, 196, seq, frame, command, 0, 1, 0.0, 0.0, 0.0, 0.0, x, y, 60.0, mission_type
    )
    return message.pack(mav)


def test_a_mission_waypoint_is_decoded_in_degrees_and_items_without_a_position_have_none():
    d = Decoder(own_system=1)
    d.autopilot_system = 1
    assert d.decode(parse(mission_item()), None) == MissionWaypoint(3, 47.41, 8.545)
    assert d.decode(parse(mission_item(command=178)), None) == MissionWaypoint(3, None, None)  # a DO_ item
    assert d.decode(parse(mission_item(frame=1)), None) == MissionWaypoint(3, None, None)  # local frame
    assert d.decode(parse(mission_item(x=0, y=0)), None) == MissionWaypoint(3, None, None)  # "here"
    assert d.decode(parse(mission_item(target_system=9)), None) is None  # an answer to someone else
    assert d.decode(parse(mission_item(mission_type=1)), None) is None  # a fence item
    assert d.decode(parse(mission_item(x=INT32_MAX)), None) is None
    assert d.dropped == {"MISSION_ITEM_INT.not_ours": 2, "MISSION_ITEM_INT.position_invalid": 1}
