"""Spoofing and trust: implausible tracks, the ownship's own reports, MAVLink 2 signing, policy integrity."""

from __future__ import annotations

import contextlib
import hashlib
import json
import math
import os
import pickle
import re
import shutil
import socket
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import structlog
import torch

os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from daa_service import cli
from daa_service.core.observation import RelativePositionSpec
from daa_service.decode import TrafficReport, TrafficSource
from daa_service.geodesy import offset_to_lat_lon
from daa_service.link import MemoryLink
from daa_service.policy import Policy, PolicyMetadata
from daa_service.policy.network import NetworkSpec, QNetwork
from daa_service.service import Service
from daa_service.settings import ServiceSettings
from daa_service.signing import Signing, SigningError, load_signing_key
from daa_service.tracks import OwnshipState, TrackTable, TrustRules
from sim.loopback import cli as sim_cli
from tests.support.flights import start_service
from tests.support.policies import shipped_policy
from tests.support.vehicle import ScriptedVehicle

LAT0, LON0, ALT = 47.0, 8.0, 500.0
torch.set_num_threads(1)


@pytest.fixture(autouse=True)
def _logging_back_to_defaults():
    """``cli.main`` configures structlog onto this test's captured stderr; later tests must not log there."""
    yield
    structlog.reset_defaults()


def _report(icao: int, t: float, east: float, north: float, v_east: float, v_north: float) -> TrafficReport:
    lat, lon = offset_to_lat_lon(LAT0, LON0, east, north)
    return TrafficReport(TrafficSource.ADSB, icao, t, float(lat), float(lon), ALT, v_east, v_north, 0.0)


def _ownship(t: float) -> OwnshipState:
    return OwnshipState(t, LAT0, LON0, ALT, np.array([0.0, 12.0]), 0.0, 0.0)


def _untrained_policy() -> Policy:
    spec = RelativePositionSpec()
    network = QNetwork(NetworkSpec(input_size=spec.size, output_size=5))
    return Policy.from_network(network, PolicyMetadata(observation=spec, dt_s=1.0, network=network.spec))


# ---- plausibility ------------------------------------------------------------------------


def test_a_turning_accelerating_aircraft_with_coarse_timestamps_is_not_flagged():
    table = TrackTable(trust=TrustRules())
    rng = np.random.default_rng(0)
    position, course, speed = np.array([-3000.0, 2000.0]), 0.0, 60.0
    for second in range(60):
        velocity = speed * np.array([math.sin(course), math.cos(course)])
        stamped = second + rng.uniform(0.0, 0.99)  # tslc is whole seconds: the time is up to 1 s off
        table.update(_report(0xA1, stamped, *position, *velocity))
        table.project(_ownship(stamped))
        course += math.radians(3.0)  # a standard-rate turn …
        speed += 2.0  # … while accelerating
        position = position + 0.5 * (velocity + speed * np.array([math.sin(course), math.cos(course)]))
    assert table.flagged["implausible_jump"] == 0
    assert len(table.project(_ownship(60.0))) == 1


def test_a_track_that_jumps_is_flagged_left_out_and_trusted_again_after_distrust_s():
    table = TrackTable(trust=TrustRules(distrust_s=10.0))
    key = (int(TrafficSource.ADSB), 0xB2)
    for t in range(5):  # flying east at 50 m/s, 3 km north
        table.update(_report(0xB2, t, 50.0 * t, 3000.0, 50.0, 0.0))
        assert key in table.project(_ownship(t)).keys
    table.update(_report(0xB2, 5.0, 250.0 + 2000.0, 3000.0, 50.0, 0.0))  # 2 km beyond its velocity
    projection = table.project(_ownship(5.0))
    assert table.flagged["implausible_jump"] == 1 and table.newly_flagged == [key]
    assert key not in projection.keys and table.untrusted(5.0) == [key] and key in table
    for t in range(6, 17):  # consistent again from the new place
        table.update(_report(0xB2, t, 2250.0 + 50.0 * (t - 5), 3000.0, 50.0, 0.0))
        in_projection = key in table.project(_ownship(t)).keys
        assert in_projection == (t >= 15), t  # untrusted until 10 s after the jump
    assert table.flagged["implausible_jump"] == 1


def test_between_two_projections_the_newest_report_is_the_one_checked():
    # Reports are checked as they arrive, against the report held at the previous projection; of
    # several between two fixes the newest counts: a bad report corrected before the fix is not a
    # jump, a good one followed by a bad one is.
    table = TrackTable(trust=TrustRules())
    key = (int(TrafficSource.ADSB), 0xC3)
    table.update(_report(0xC3, 0.0, 0.0, 3000.0, 50.0, 0.0))
    table.project(_ownship(0.0))
    table.update(_report(0xC3, 0.5, 2025.0, 3000.0, 50.0, 0.0))  # 2 km off …
    table.update(_report(0xC3, 1.0, 50.0, 3000.0, 50.0, 0.0))  # … and back where it should be
    assert key in table.project(_ownship(1.0)).keys and table.flagged["implausible_jump"] == 0
    table.update(_report(0xC3, 1.5, 75.0, 3000.0, 50.0, 0.0))
    table.update(_report(0xC3, 2.0, 2100.0, 3000.0, 50.0, 0.0))  # the newest 2 km off
    assert key not in table.project(_ownship(2.0)).keys and table.newly_flagged == [key]
    assert table.untrusted(2.0) == [key]


def test_untrusted_tracks_are_used_when_the_setting_says_so_and_evicted_first():
    table = TrackTable(max_tracks=2, trust=TrustRules(use_untrusted=True))
    table.update(_report(0xC1, 0.0, 0.0, 2000.0, 0.0, -20.0))  # head-on, the biggest threat
    table.update(_report(0xC2, 0.0, 1500.0, 5000.0, 0.0, 0.0))
    table.project(_ownship(0.0))
    table.update(_report(0xC1, 1.0, 0.0, 200.0, 0.0, -20.0))  # jumps 1.8 km closer
    assert (int(TrafficSource.ADSB), 0xC1) in table.project(_ownship(1.0)).keys  # used, but flagged
    table.update(_report(0xC3, 1.0, 4000.0, 6000.0, 0.0, 0.0))  # a newcomer to the full table
    kept = table.project(_ownship(1.0)).keys
    assert table.flagged["implausible_jump"] == 1
    assert sorted(k[1] for k in kept) == [0xC2, 0xC3]  # the untrusted one went, though nearest


def _fly_service(settings: ServiceSettings, reports) -> Service:
    """Ownship flying north at 12 m/s for 20 s; ``reports(t)`` gives ADS-B frames each second.

    ``service.engaged_at_s``: seconds into the flight of the first engagement (None: never).
    """
    link, clock = MemoryLink(), [0.0]
    service = Service(settings, _untrained_policy(), link, clock=lambda: clock[0])
    service.engaged_at_s = None
    vehicle = ScriptedVehicle()
    link.inject(vehicle.heartbeat())
    for tick in range(200):
        t, clock[0] = 10.0 + tick / 10, tick / 10
        lat, lon = offset_to_lat_lon(LAT0, LON0, 0.0, 12.0 * tick / 10)
        if tick % 10 == 0:
            for frame in reports(vehicle, tick / 10):
                link.inject(frame)
        link.inject(vehicle.position(t, float(lat), float(lon), ALT, 0.0, 12.0))
        for message in link.recv(0.0):
            service.handle(message)
        if service.counters["engagements"] and service.engaged_at_s is None:
            service.engaged_at_s = tick / 10
    return service


def _adsb(vehicle, icao, east, north, v_east, v_north):
    lat, lon = offset_to_lat_lon(LAT0, LON0, east - v_east, north - v_north)  # tslc 1 s
    return vehicle.adsb(icao, float(lat), float(lon), ALT, v_east, v_north)


def _spoofer(vehicle, s: float):
    """Far away and harmless, then (at 5 s) suddenly 500 m ahead, head-on."""
    if s < 5.0:
        return [_adsb(vehicle, 0x5F00F, 3000.0, 3000.0 + 12.0 * s, 0.0, 12.0)]
    return [_adsb(vehicle, 0x5F00F, 0.0, 12.0 * s + 500.0 - 25.0 * (s - 5.0), 0.0, -13.0)]


def test_a_spoofed_jump_onto_a_collision_course_is_not_flown_while_untrusted():
    ignored = _fly_service(ServiceSettings(distrust_s=30.0), _spoofer)
    assert ignored.stats()["flagged"] == {"implausible_jump": 1}
    assert ignored.counters["engagements"] == 0 and ignored.counters["setpoints"] == 0
    # trusted again once consistent for distrust_s (default 10 s) after the jump at 5 s
    retrusted = _fly_service(ServiceSettings(), _spoofer)
    assert retrusted.counters["engagements"] == 1 and 13.8 <= retrusted.engaged_at_s <= 14.5
    used = _fly_service(ServiceSettings(untrusted_tracks="use"), _spoofer)
    assert used.stats()["flagged"] == {"implausible_jump": 1}
    assert used.counters["engagements"] == 1 and used.engaged_at_s == 5.0


# ---- the ownship's own reports ----------------------------------------------------------------


def _echo_and_intruder(vehicle, s: float):
    """Our own ADS-B out heard back (where we are, our velocity), and a real intruder 5 km away."""
    return [
        _adsb(vehicle, 0x0E0E0E, 0.0, 12.0 * s, 0.0, 12.0),
        _adsb(vehicle, 0x1A1A1A, 5000.0, 0.0, 0.0, 0.0),
    ]


def test_reports_of_the_ownship_itself_are_dropped_by_address_and_by_coincidence():
    by_position = _fly_service(ServiceSettings(), _echo_and_intruder)
    assert by_position.stats()["dropped"]["ownship_echo"] >= 19
    assert by_position.tracks.keys == [(0, 0x1A1A1A)] and by_position.counters["engagements"] == 0
    by_address = _fly_service(ServiceSettings(own_icao=0x0E0E0E), _echo_and_intruder)
    assert by_address.stats()["dropped"]["ADSB_VEHICLE.own_icao"] == 19  # the 20th: before any fix
    assert "ownship_echo" not in by_address.stats()["dropped"]
    # without the rule our own report, 0 m away, would be a collision threat
    fooled = _fly_service(ServiceSettings(ownship_echo_distance_m=0.0), _echo_and_intruder)
    assert fooled.counters["engagements"] == 1


def test_a_close_intruder_with_another_velocity_is_not_taken_for_the_ownship():
    table = TrackTable()
    table.update(_report(0xD1, 0.0, 30.0, 10.0, 0.0, -12.0))  # 32 m away, head-on
    table.update(_report(0xD2, 0.0, 20.0, 5.0, 0.0, 12.0))  # 21 m away, our velocity: an echo
    assert table.project(_ownship(0.0)).keys == [(0, 0xD1)] and table.dropped["ownship_echo"] == 1


@contextlib.contextmanager
def _taken_port():
    """A UDP port of 127.0.0.1 held open: a service that opened its link first would fail on it."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as taken:
        taken.bind(("127.0.0.1", 0))
        yield taken.getsockname()[1]


# ---- signing key files ------------------------------------------------------------------------


def _key_file(path: Path, content: bytes, mode: int = 0o600) -> Path:
    path.write_bytes(content)
    path.chmod(mode)
    return path


def test_key_files_are_32_raw_bytes_or_64_hex_characters_readable_by_the_owner_only(tmp_path):
    key = os.urandom(32)
    assert load_signing_key(_key_file(tmp_path / "raw", key)) == key
    assert load_signing_key(_key_file(tmp_path / "hex", key.hex().encode() + b"\n")) == key
    problems = {
        "loose": (key, 0o644, "permissions 0644: group and others must have no access (chmod 600"),
        "group": (key, 0o640, "permissions 0640"),
        "short": (key[:31], 0o600, "must hold 32 raw bytes or 64 hexadecimal characters (found 31 bytes)"),
        "nothex": (b"z" * 64, 0o600, "must hold 32 raw bytes or 64 hexadecimal"),
    }
    for name, (content, mode, message) in problems.items():
        with pytest.raises(SigningError, match=re.escape(message)):
            load_signing_key(_key_file(tmp_path / name, content, mode))
    with pytest.raises(SigningError, match="does not exist"):
        load_signing_key(tmp_path / "missing")


def test_a_loose_key_file_stops_service_and_simulator_with_exit_2(tmp_path, capsys):
    loose = _key_file(tmp_path / "daa.key", os.urandom(32), 0o644)
    with _taken_port() as port:
        code = cli.main(["--signing-key-file", str(loose), "--mavlink", f"udp:127.0.0.1:{port}"])
    err = capsys.readouterr().err
    assert code == 2 and "permissions 0644" in err and "Traceback" not in err
    assert err.count("\n") == 1 and "cannot open" not in err
    assert sim_cli.main(["--signing-key-file", str(loose), "--wait-for-service", "0"]) == 2
    assert "permissions 0644" in capsys.readouterr().err


# ---- signing over UDP ---------------------------------------------------------------------------


def _forger_plays_a_threat(peer, vehicle: ScriptedVehicle, seconds: float) -> list:
    """The frames of an autopilot with a head-on intruder 300 m ahead; what the service sent back."""
    received, t, end = [], 50.0, time.monotonic() + seconds
    while time.monotonic() < end:
        t += 0.1
        peer.write(vehicle.heartbeat())
        peer.write(vehicle.position(t, LAT0, LON0, ALT, 0.0, 12.0))
        lat, lon = offset_to_lat_lon(LAT0, LON0, 0.0, 300.0)
        peer.write(vehicle.adsb(0xBAD, float(lat), float(lon), ALT, 0.0, -15.0))
        while (message := peer.recv_match(blocking=True, timeout=0.02)) is not None:
            received.append(message)
    return received


@pytest.mark.timeout(120)
def test_signed_service_refuses_a_forging_peer_and_flies_daa_sim_signed(spawn, udp_port, tmp_path):
    key = os.urandom(32)
    key_file = _key_file(tmp_path / "daa.key", key.hex().encode() + b"\n")
    port = udp_port()
    log_file = tmp_path / "service.log"
    service = start_service(
        spawn, port, shipped_policy("head-on"), log_file, "--signing-key-file", str(key_file)
    )

    unsigned_peer = mavutil.mavlink_connection(
        f"udpout:127.0.0.1:{port}", source_system=1, source_component=1
    )
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:  # wait until the service is up and answering
        assert service.poll() is None, log_file.read_text()
        unsigned_peer.write(ScriptedVehicle().heartbeat())
        heartbeat = unsigned_peer.recv_match(type="HEARTBEAT", blocking=True, timeout=0.5)
        if heartbeat is not None:
            break
    else:
        pytest.fail("no heartbeat from the service")
    assert heartbeat.get_signed() is False  # this peer cannot check it, but the frame carries a signature
    assert heartbeat.get_msgbuf()[2] & mavlink2.MAVLINK_IFLAG_SIGNED

    unsigned = _forger_plays_a_threat(unsigned_peer, ScriptedVehicle(), 1.5)
    wrong_key = ScriptedVehicle()
    for mav in (wrong_key.autopilot, wrong_key.receiver):
        Signing(mav, os.urandom(32))
        mav.signing.timestamp += 10**12  # far in the future: must not lock the real vehicle out
    wrongly_signed = _forger_plays_a_threat(unsigned_peer, wrong_key, 1.5)
    for received in (unsigned, wrongly_signed):
        kinds = {m.get_type() for m in received}
        assert "HEARTBEAT" in kinds and not kinds & {"SET_POSITION_TARGET_LOCAL_NED", "COLLISION"}, kinds
    unsigned_peer.close()

    sim = spawn(
        [sys.executable, "-m", "sim.loopback", "--mavlink", f"udpout:127.0.0.1:{port}", "--speedup", "20",
         "--signing-key-file", str(key_file), "--wait-for-service", "30", "--json"]
    )  # fmt: skip
    out, err = sim.communicate(timeout=90)
    result = json.loads(out)
    assert sim.returncode == 0 and result["outcome"] == "safe", err
    assert result["service_heard"] and result["setpoints"]["velocity"] > 0, result

    service.terminate()
    assert service.wait(20) == 0
    stopped = next(r for r in map(json.loads, log_file.read_text().splitlines()) if r["event"] == "stopped")
    refused = stopped["signing_refused"]
    assert refused["unsigned"] >= 40 and refused["bad_signature"] >= 40, refused
    assert stopped["counters"]["engagements"] == 1


# ---- policy integrity -------------------------------------------------------------------------------


def _copy_policy(tmp_path: Path) -> Path:
    return Path(shutil.copytree(shipped_policy("head-on"), tmp_path / "policy"))


def test_a_tampered_policy_stops_the_service_with_exit_2_before_the_link_opens(tmp_path, capsys):
    """Through ``daa-service``'s ``main`` (test_service_settings runs the command as a process)."""
    policy = _copy_policy(tmp_path)
    weights = bytearray((policy / "weights.safetensors").read_bytes())
    weights[-1] ^= 0x01  # one bit of one weight
    (policy / "weights.safetensors").write_bytes(bytes(weights))
    with _taken_port() as port:
        code = cli.main(["--policy", str(policy), "--mavlink", f"udp:127.0.0.1:{port}"])
    err = capsys.readouterr().err
    assert code == 2, err
    assert "does not match the SHA-256 recorded in its metadata (tampered or truncated)" in err
    assert "Traceback" not in err and "cannot open" not in err and err.count("\n") == 1


class _Bomb:
    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):
        return (open, (str(self.marker), "w"))  # unpickling would create the marker file


def test_loading_a_policy_never_runs_code_from_it(tmp_path, capsys):
    policy = _copy_policy(tmp_path)
    marker = tmp_path / "executed"
    bombs = {"pickle": pickle.dumps({"weights": _Bomb(marker)})}
    torch_file = tmp_path / "torch.pt"
    torch.save({"weights": _Bomb(marker), "w": torch.zeros(3)}, torch_file)
    bombs["torch.save"] = torch_file.read_bytes()
    assert not marker.exists()
    for name, payload in bombs.items():
        (policy / "weights.safetensors").write_bytes(payload)
        metadata = json.loads((policy / "policy.json").read_text())
        metadata["weights_sha256"] = hashlib.sha256(payload).hexdigest()  # the hash check passes
        (policy / "policy.json").write_text(json.dumps(metadata))
        with _taken_port() as port:
            assert cli.main(["--policy", str(policy), "--mavlink", f"udp:127.0.0.1:{port}"]) == 2, name
        err = capsys.readouterr().err
        assert "weights do not fit the recorded network" in err and "Traceback" not in err, err
        assert not marker.exists(), f"loading the {name} file ran code"
    pickle.loads(bombs["pickle"])  # the marker proves itself: unpickling does run the payload
    assert marker.exists()
