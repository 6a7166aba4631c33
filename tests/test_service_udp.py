"""Over real UDP on 127.0.0.1: a scripted pymavlink vehicle flies a head-on encounter against ``daa-service``.

The peer plays an ArduCopter in GUIDED (``udpout:`` towards the service's ``udp:`` listener) with
its ADS-B receiver, at five times real time, and flies the velocity setpoints it receives under
a 10°/s turn-rate limit. The service runs as a real process with the shipped head-on policy.
"""

import os
import signal
import socket
import sys
import time

import pytest

os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil

from daa_service.cli import EXIT_PORT_IN_USE
from daa_service.geodesy import offset_to_lat_lon
from tests.support.head_on import ALT, ICAO, LAT0, LON0, fly_head_on
from tests.support.policies import fixed_action_policy, shipped_policy
from tests.support.vehicle import ScriptedVehicle


@pytest.mark.timeout(120)
def test_head_on_over_udp(tmp_path, spawn, udp_port):
    command = [sys.executable, "-m", "daa_service", "--policy", str(shipped_policy("head-on"))]
    fly_head_on(command, tmp_path, spawn, udp_port())


@pytest.mark.timeout(120)
def test_sigterm_cancels_the_override_and_exits_0(tmp_path, spawn, udp_port):
    """A plane engaged by the service: on SIGTERM it hands the heading back (HEADING_TYPE_DEFAULT)."""

    fixed_action_policy(tmp_path / "policy")
    port = udp_port()
    command = [sys.executable, "-m", "daa_service", "--mavlink", f"udp:127.0.0.1:{port}"]
    service = spawn([*command, "--policy", str(tmp_path / "policy"), "--log-level", "warning"])
    peer = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=1, source_component=1)
    vehicle = ScriptedVehicle(system_id=1)
    plane = (1, 15)  # MAV_TYPE_FIXED_WING in GUIDED
    try:
        changes = []
        t = 50.0
        deadline = time.monotonic() + 60.0
        while not changes and time.monotonic() < deadline:
            assert service.poll() is None, service.communicate()[1]
            peer.write(vehicle.heartbeat(plane))
            peer.write(vehicle.position(t - 0.1, LAT0, LON0, ALT, 15.0, 0.0))
            lat, lon = offset_to_lat_lon(LAT0, LON0, 600.0, 0.0)
            peer.write(vehicle.adsb(ICAO, float(lat), float(lon), ALT, -15.0, 0.0))
            peer.write(vehicle.position(t, LAT0, LON0, ALT, 15.0, 0.0))
            t += 1.0
            message = peer.recv_match(type="COMMAND_INT", blocking=True, timeout=0.5)
            if message is not None:
                changes.append(message)
        assert changes and changes[0].command == 43002 and changes[0].param1 == 0
        service.send_signal(signal.SIGTERM)
        cancel = None
        end = time.monotonic() + 30.0
        while cancel is None and time.monotonic() < end:
            message = peer.recv_match(type="COMMAND_INT", blocking=True, timeout=0.5)
            if message is not None and message.param1 == 2:
                cancel = message
        assert cancel is not None and cancel.command == 43002 and cancel.target_component == 1
        assert service.wait(timeout=30) == 0
    finally:
        if service.poll() is None:
            service.kill()
        service.communicate()
        peer.close()


@pytest.mark.timeout(60)
def test_a_taken_port_is_one_line_and_its_own_exit_status(spawn):
    """Another process holds the UDP port: one line naming it, and the status a caller can retry on."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as holder:
        holder.bind(("127.0.0.1", 0))
        port = holder.getsockname()[1]
        command = [sys.executable, "-m", "daa_service", "--mavlink", f"udpin:127.0.0.1:{port}"]
        service = spawn([*command, "--policy", str(shipped_policy("head-on"))])
        _, err = service.communicate(timeout=50)
    assert service.returncode == EXIT_PORT_IN_USE
    assert err.strip().count("\n") == 0 and "Address already in use" in err, err
