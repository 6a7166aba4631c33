"""A head-on over real UDP on 127.0.0.1: a scripted pymavlink vehicle against a ``daa-service`` process.

The peer plays an ArduCopter in GUIDED (``udpout:`` towards the service's ``udp:`` listener) with
its ADS-B receiver, at five times real time, and flies the velocity setpoints it receives under
a 10°/s turn-rate limit.
"""

from __future__ import annotations

import math
import os
import signal
import subprocess
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil

from daa_service.geodesy import offset_to_lat_lon
from tests.support.vehicle import ScriptedVehicle

LAT0, LON0, ALT = -35.363261, 149.165230, 584.0
ICAO = 0xC0FFEE
SPEEDUP = 5.0
TICK_S = 0.1
TURN_RATE = math.radians(10.0)
COLLISION_M = 50.0


def fly_head_on(
    service_command: list[str],
    tmp_path: Path,
    spawn,
    port: int,
    interrupt: Callable[[subprocess.Popen], None] = lambda process: process.send_signal(signal.SIGINT),
) -> str:
    """Fly the head-on against ``service_command`` (``--mavlink`` and logging flags are added here);
    assert the avoidance, the reports and a clean exit after ``interrupt`` (SIGINT to the process
    started); return the service's stderr."""
    log = tmp_path / "decisions.jsonl"
    command = [*service_command, "--mavlink", f"udp:127.0.0.1:{port}"]
    service = spawn([*command, "--system-id", "1", "--decision-log", str(log), "--log-format", "json"])
    peer = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=1, source_component=1)
    vehicle = ScriptedVehicle(system_id=1)
    received = []
    try:
        # Until the service answers with its heartbeat (it can only answer peers it has heard).
        deadline = time.monotonic() + 60.0
        service_heartbeat = None
        while service_heartbeat is None and time.monotonic() < deadline:
            assert service.poll() is None, service.communicate()[1]
            peer.write(vehicle.heartbeat())
            message = peer.recv_match(type="HEARTBEAT", blocking=True, timeout=0.5)
            if message is not None and message.get_srcComponent() == 196:
                service_heartbeat = message
        assert service_heartbeat is not None, "no heartbeat from the service"
        assert (service_heartbeat.type, service_heartbeat.autopilot) == (18, 8)
        assert service_heartbeat.get_srcSystem() == 1

        own, own_v = np.array([0.0, 0.0]), np.array([12.0, 0.0])
        intruder, intruder_v = np.array([500.0, 0.0]), np.array([-13.0, 0.0])
        commanded = math.pi / 2
        min_range = math.inf
        t = 10.0

        def lat_lon(p):
            lat, lon = offset_to_lat_lon(LAT0, LON0, p[0], p[1])
            return float(lat), float(lon)

        peer.write(vehicle.position(t - TICK_S, *lat_lon(own - own_v * TICK_S), ALT, *own_v))
        for tick in range(int(45.0 / TICK_S)):
            wall_deadline = time.monotonic() + TICK_S / SPEEDUP
            if tick % 10 == 0:
                peer.write(vehicle.heartbeat())
                then = intruder - intruder_v * (1.0 + TICK_S)  # where it was tslc before the last fix
                peer.write(vehicle.adsb(ICAO, *lat_lon(then), ALT, *intruder_v))
            peer.write(vehicle.position(t, *lat_lon(own), ALT, *own_v))
            while True:
                remaining = wall_deadline - time.monotonic()
                message = peer.recv_match(blocking=True, timeout=max(remaining, 0.0))
                if message is None:
                    break
                received.append(message)
                if message.get_type() == "SET_POSITION_TARGET_LOCAL_NED":
                    assert message.type_mask == 2503 and message.target_component == 1
                    commanded = math.atan2(message.vy, message.vx)
            # fly: turn towards the commanded course within the rate limit, keep the speed
            course = math.atan2(own_v[0], own_v[1])
            error = (commanded - course + math.pi) % (2 * math.pi) - math.pi
            course += max(-TURN_RATE * TICK_S, min(TURN_RATE * TICK_S, error))
            speed = float(np.hypot(*own_v))
            own_v = speed * np.array([math.sin(course), math.cos(course)])
            own, intruder = own + own_v * TICK_S, intruder + intruder_v * TICK_S
            min_range = min(min_range, float(np.hypot(*(intruder - own))))
            t = round(t + TICK_S, 6)
    finally:
        if service.poll() is None:
            interrupt(service)
        try:
            _, stderr = service.communicate(timeout=30)
        except subprocess.TimeoutExpired:
            service.kill()
            _, stderr = service.communicate()
        peer.close()

    assert service.returncode == 0, stderr
    kinds = [m.get_type() for m in received]
    setpoints = [m for m in received if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED"]
    headings = [math.degrees(math.atan2(s.vy, s.vx)) % 360 for s in setpoints]
    assert setpoints and max(abs(h - 90.0) for h in headings) >= 10.0, "no turning setpoints"
    collisions = [m for m in received if m.get_type() == "COLLISION"]
    assert collisions and collisions[0].id == ICAO and collisions[0].threat_level == 2
    texts = [(m.severity, m.text) for m in received if m.get_type() == "STATUSTEXT"]
    assert any(sev == 4 and text.startswith("DAA engaged") for sev, text in texts), texts
    assert any(sev == 6 and text.startswith("DAA released") for sev, text in texts), texts
    assert kinds.count("HEARTBEAT") >= 5
    assert min_range > COLLISION_M, f"collision: {min_range:.1f} m"
    assert log.read_text().count("\n") >= 10
    assert '"event": "engaged"' in stderr and '"event": "stopped"' in stderr
    return stderr
