"""Hostile input: the decode layer and the service take anything and still avoid the next encounter.

Property tests (hypothesis) over every field of the messages the service reads; the frames of
:mod:`tests.support.hostile` through a service in process; and over real UDP a running
``daa-service`` process fuzzed on its MAVLink port, which keeps its heartbeat and bounded memory
and then avoids a head-on encounter flown by daa-sim.
"""

from __future__ import annotations

import itertools
import math
import os
import socket
import time

import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from daa_service.decode import Decoder, OwnshipFix, TrafficReport
from daa_service.geodesy import offset_to_lat_lon
from daa_service.link import MemoryLink
from daa_service.policy import load_policy
from daa_service.service import Service
from daa_service.settings import ServiceSettings
from sim.loopback.runner import LoopbackConfig, LoopbackRun
from sim.loopback.world import select_encounter
from sim.scenarios import make_scenario
from tests.support.flights import service_events, start_service
from tests.support.hostile import KINDS, HostileFrames
from tests.support.policies import shipped_policy
from tests.support.vehicle import ADSB_ALL_VALID, ScriptedVehicle

torch.set_num_threads(1)

u8, u16, i16 = st.integers(0, 2**8 - 1), st.integers(0, 2**16 - 1), st.integers(-(2**15), 2**15 - 1)
u32, i32 = st.integers(0, 2**32 - 1), st.integers(-(2**31), 2**31 - 1)


def _or_any(usual: st.SearchStrategy, anything: st.SearchStrategy) -> st.SearchStrategy:
    """Mostly values the decoder accepts (so both branches are exercised), often anything of the type."""
    return st.one_of(usual, usual, anything)


ADSB_FIELDS = st.tuples(
    u32,  # ICAO
    _or_any(st.integers(-900_000_000, 900_000_000), i32),  # lat degE7
    _or_any(st.integers(-1_800_000_000, 1_800_000_000), i32),  # lon degE7
    u8,  # altitude type
    _or_any(st.integers(-1_000_000, 30_000_000), i32),  # altitude mm
    _or_any(st.integers(0, 35_999), u16),  # heading cdeg
    _or_any(st.integers(0, 40_000), u16),  # hor_velocity cm/s
    i16,
    st.binary(max_size=9),
    u8,
    _or_any(st.integers(0, 5), u8),  # tslc s
    _or_any(st.sampled_from([ADSB_ALL_VALID, 1 | 4 | 8, 1 | 2 | 4 | 8 | 128]), u16),  # flags
    u16,
)


def _parsed(message) -> object:
    """``message`` packed by the autopilot's ADS-B receiver and parsed back, as the link does."""
    frame = message.pack(mavlink2.MAVLink(None, srcSystem=1, srcComponent=156))
    parser = mavlink2.MAVLink(None)
    parser.robust_parsing = True
    (parsed,) = parser.parse_buffer(frame)
    return parsed


def _policy():
    return load_policy(shipped_policy("head-on"))


def _decode_adsb(fields: tuple, now_s: float) -> tuple[TrafficReport | None, Decoder]:
    decoder = Decoder(own_icao=0xABCDEF)
    return decoder.decode(_parsed(mavlink2.MAVLink_adsb_vehicle_message(*fields)), now_s), decoder


@settings(max_examples=300, deadline=None)
@given(ADSB_FIELDS, st.floats(0.0, 1e6))
def test_any_adsb_vehicle_decodes_to_a_sane_report_or_a_counted_drop(fields, now_s):
    report, decoder = _decode_adsb(fields, now_s)
    if report is None:
        assert sum(decoder.dropped.values()) == 1
        return
    assert isinstance(report, TrafficReport) and report.id != 0xABCDEF
    values = [report.time_s, report.lat_deg, report.lon_deg, report.v_east_mps, report.v_north_mps]
    assert all(math.isfinite(v) for v in values) and math.isfinite(report.v_up_mps)
    assert -90 <= report.lat_deg <= 90 and -180 <= report.lon_deg <= 180
    assert math.hypot(report.v_east_mps, report.v_north_mps) <= 400.0
    assert now_s - 5.0 <= report.time_s <= now_s
    assert report.alt_m is None or -1000.0 <= report.alt_m <= 30_000.0


def test_the_adsb_strategy_makes_reports_of_both_outcomes():
    """Guards the strategy above: a property test that never accepts (or never drops) tests little."""
    accepted: list[bool] = []

    @settings(max_examples=300, deadline=None, derandomize=True, database=None)
    @given(ADSB_FIELDS, st.floats(0.0, 1e6))
    def decode(fields, now_s):
        accepted.append(_decode_adsb(fields, now_s)[0] is not None)

    decode()
    assert accepted.count(True) > 30 and accepted.count(False) > 30, accepted.count(True)


@settings(max_examples=200, deadline=None)
@given(
    st.tuples(
        u32,
        _or_any(st.integers(-900_000_000, 900_000_000), i32),
        _or_any(st.integers(-1_800_000_000, 1_800_000_000), i32),
        _or_any(st.integers(-1_000_000, 30_000_000), i32),
        i32,
        i16,
        i16,
        i16,
        _or_any(st.integers(0, 35_999), u16),
    )
)
def test_any_global_position_int_of_the_autopilot_is_a_sane_fix_or_a_counted_drop(fields):
    decoder = Decoder()
    decoder.autopilot_system = 1
    fix = decoder.decode(_parsed(mavlink2.MAVLink_global_position_int_message(*fields)), None)
    if fix is None:
        assert sum(decoder.dropped.values()) == 1
        return
    assert isinstance(fix, OwnshipFix)
    assert all(math.isfinite(v) for v in (fix.time_s, fix.lat_deg, fix.lon_deg, fix.alt_m, fix.v_east_mps))
    assert fix.heading_rad is None or 0.0 <= fix.heading_rad < 2 * math.pi


@pytest.fixture(scope="module")
def policy():
    return _policy()


ARBITRARY_BYTES = st.binary(min_size=1, max_size=400).flatmap(
    lambda data: st.sampled_from([data, b"\xfd" + data])
)
"""Any bytes, also behind a MAVLink 2 start byte so that the parser reads on."""
HOSTILE_FRAMES = HostileFrames(seed=0).strategy().map(lambda kind_frame: kind_frame[1])
"""Every kind of :class:`HostileFrames`, drawn (and shrunk) by hypothesis."""


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.lists(st.one_of(ARBITRARY_BYTES, HOSTILE_FRAMES), min_size=1, max_size=16))
def test_arbitrary_and_hostile_datagrams_never_reach_a_handler_error(policy, datagrams):
    link = MemoryLink()
    service = Service(ServiceSettings(), policy, link, clock=lambda: 0.0)
    vehicle = ScriptedVehicle()
    link.inject(vehicle.heartbeat())
    link.inject(vehicle.position(10.0, 47.0, 8.0, 500.0, 12.0, 0.0))
    for data in datagrams:
        link.inject(data)
    for message in link.recv(0.0):
        service.handle(message)
    assert service.counters["handler_error"] == 0
    assert service.decoder.autopilot_system == 1


def _head_on(service: Service, link: MemoryLink, clock: list[float], start_s: float) -> list[float]:
    """A head-on encounter (500 m, closing at 25 m/s) fed open loop; the setpoint headings (deg)."""
    vehicle, lat0, lon0 = ScriptedVehicle(), 47.0, 8.0
    headings = []
    link.inject(vehicle.heartbeat())
    for tick in range(150):
        t = start_s + tick / 10
        clock[0] += 0.1
        own_east, intruder_east = 12.0 * tick / 10, 500.0 - 13.0 * tick / 10
        if tick % 10 == 0:
            lat, lon = offset_to_lat_lon(lat0, lon0, intruder_east + 13.0, 0.0)  # 1 s old (tslc)
            link.inject(vehicle.adsb(0xC0FFEE, float(lat), float(lon), 500.0, -13.0, 0.0))
        lat, lon = offset_to_lat_lon(lat0, lon0, own_east, 0.0)
        link.inject(vehicle.position(t, float(lat), float(lon), 500.0, 12.0, 0.0))
        for message in link.recv(0.0):
            service.handle(message)
        link.sent_messages, sent = [], link.sent_messages
        headings += [
            math.degrees(math.atan2(m.vy, m.vx)) % 360
            for m in sent
            if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED"
        ]
    return headings


def test_hostile_frames_in_process_then_the_service_still_avoids(policy):
    clock = [0.0]
    link = MemoryLink()
    service = Service(ServiceSettings(setpoint_mode="velocity"), policy, link, clock=lambda: clock[0])
    link.inject(ScriptedVehicle().heartbeat())  # the real autopilot is there first
    kinds = dict.fromkeys(KINDS, 0)
    for kind, frame in HostileFrames(seed=1).frames(20_000):
        kinds[kind] += 1
        link.inject(frame)
        for message in link.recv(0.0):
            service.handle(message)
    stats = service.stats()
    assert min(kinds.values()) > 3000
    assert service.counters["handler_error"] == 0
    dropped = stats["dropped"]
    assert dropped["BAD_DATA"] > 1000 and dropped["UNKNOWN"] > 0
    for reason in ("position_range", "speed_invalid", "stale", "no_coords", "heading_range"):
        assert dropped[f"ADSB_VEHICLE.{reason}"] > 0, reason
    assert service.decoder.autopilot_system == 1
    assert len(service.tracks) <= service.settings.max_tracks
    assert stats["flagged"].get("implausible_jump", 0) > 0  # the duplicated ICAO jumps around

    headings = _head_on(service, link, clock, start_s=service.vehicle_time_s or 0.0)
    assert service.counters["engagements"] >= 1
    assert headings and max(abs((h - 90.0 + 180) % 360 - 180) for h in headings) >= 10.0


def _rss_kib(pid: int) -> int:
    with open(f"/proc/{pid}/status") as status:
        return next(int(line.split()[1]) for line in status if line.startswith("VmRSS:"))


@pytest.mark.timeout(120)
def test_fuzzed_over_udp_the_service_lives_keeps_its_heartbeat_and_avoids(spawn, udp_port, tmp_path):
    port = udp_port()
    log_file = tmp_path / "service.log"
    service = start_service(spawn, port, shipped_policy("head-on"), log_file)
    peer = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=1, source_component=1)
    vehicle = ScriptedVehicle()
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:  # the vehicle's heartbeat first, as in the air
        assert service.poll() is None, log_file.read_text()
        peer.write(vehicle.heartbeat())
        heartbeat = peer.recv_match(type="HEARTBEAT", blocking=True, timeout=0.5)
        if heartbeat is not None and heartbeat.get_srcComponent() == 196:
            break
    else:
        pytest.fail("no heartbeat from the service")

    fuzzer = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    frames = HostileFrames(seed=2).frames(60_000)
    heartbeats, rss = [], []
    for half in range(2):
        begin = time.monotonic()
        for i, (_kind, frame) in enumerate(itertools.islice(frames, 30_000)):
            fuzzer.sendto(frame, ("127.0.0.1", port))
            if i % 500 == 499:
                time.sleep(0.05)  # ~10,000 frames/s: the service reads them, not the kernel's drops
                while peer.recv_match(type="HEARTBEAT", blocking=False) is not None:
                    heartbeats.append(half)
        rss.append(_rss_kib(service.pid))
        assert service.poll() is None, log_file.read_text()[-3000:]
        assert time.monotonic() - begin > 2.0
    fuzzer.close()
    # Never silent: its 1 Hz heartbeat arrives in each half (each lasts over 2 s, asserted above).
    assert heartbeats.count(0) >= 1 and heartbeats.count(1) >= 1, heartbeats
    assert rss[1] - rss[0] < 20_000, f"RSS grew {rss[1] - rss[0]} KiB over the second 30,000 frames"

    scenario = make_scenario("head-on")
    config = LoopbackConfig(mavlink=f"udpout:127.0.0.1:{port}", speedup=20.0, wait_for_service_s=30.0)
    result = LoopbackRun(config, scenario, select_encounter(scenario, 0)).run()
    assert result["outcome"] == "safe" and result["setpoints"]["velocity"] > 0, result
    assert result["max_course_change_deg"] >= 10.0, result
    peer.close()

    service.terminate()
    assert service.wait(20) == 0
    [stopped] = [event for event in service_events(log_file) if event["event"] == "stopped"]
    assert "handler_error" not in stopped["counters"]
    assert stopped["dropped"]["BAD_DATA"] > 1000 and stopped["dropped"]["UNKNOWN"] > 0
