"""The loopback's main loop: simulated time, the reports it sends, the commands it flies.

Time base. The simulation advances in ticks of 0.1 s of *vehicle* time. Vehicle time is what
GLOBAL_POSITION_INT.time_boot_ms carries (``boot_time_s`` plus the encounter's time); the
service stamps tracks, alerts and decisions with it, so the decisions fall at the same vehicle
times whatever the wall clock does. ``speedup`` only sets how much wall time a tick gets
(0.1 s / speedup). Each tick:

1. on whole seconds, a HEARTBEAT and one ADSB_VEHICLE per intruder, as ArduPilot forwards its
   receiver's reports: the position is the one received ``adsb_age_s`` earlier (the receiver
   hears each aircraft about once a second and the autopilot passes on the latest, so half a
   second old on average), and ``tslc`` is that age in whole seconds, as ArduPilot computes it
   (``(now - last_update_ms) / 1000``, truncated): 0 for a report under a second old. The
   service's back-dating by ``tslc`` therefore leaves the fraction of a second unaccounted for,
   as on a real autopilot. With ``adsb_sensor`` the reports go through the sensor model that
   ``daa-eval`` flies (:mod:`sim.encounter_model.sensor`: its latency and ``tslc``, NACp/NACv
   errors, dropouts); then GLOBAL_POSITION_INT and ATTITUDE of this tick;
2. *lockstep*: while the service answers, after each tick's reports the loop sends a TIMESYNC
   request and waits for the service's answer to it. The service handles its input in order and
   answers a TIMESYNC request once it has handled all that came before, so the answer says that
   every setpoint answering this tick's report has been sent (and, on 127.0.0.1, arrived before
   it). The wait is on that event, not on a wall-clock grace period, so a loaded machine slows the
   run but does not change it; ``lockstep_timeout_s`` only bounds the wait for a service that
   has stopped answering (counted in ``lockstep_timeouts``; the loop waits again once an answer
   comes back), and 0 turns lockstep off;
3. everything that arrives until the tick's wall deadline is applied, then the world moves one
   tick (the vehicle turns within its rate limit).

So a setpoint answering the report of vehicle time t acts from t on, as a heading change of the
encounter simulator does, at speedup 1 or 100; without lockstep a slow answer would act one or
more ticks later, and more often the faster the simulation runs. ``speedup`` is therefore an upper
bound on the pace: a tick lasts at least its wall time and at least the service's answer.

The encounter starts one tick early with a report of where the ownship was then, so that the
first ADS-B reports can be stamped and the service can decide at t = 0 as the simulator's policy
does.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from daa_service.core.protection import ProtectedVolume
from sim.encounter_model.sensor import AdsbSensorModel
from sim.loopback.link import (
    Alert,
    AltitudeCommand,
    CancelOverride,
    CourseCommand,
    ServiceHeartbeat,
    TimeSyncAnswer,
    VehicleLink,
)
from sim.loopback.vehicle import VehicleLimits
from sim.loopback.world import LoopbackWorld
from sim.scenarios import Encounters, Scenario

TICK_S = 0.1
"""Integration step and report period of the autopilot: 10 Hz of vehicle time."""
NS_PER_MS = 1_000_000
ARDUPILOT_SITL_HOME = (-35.363261, 149.165230, 584.0)
"""ArduPilot SITL's default home (lat, lon deg, alt m MSL): the default origin of the local plane."""


@dataclass(frozen=True)
class LoopbackConfig:
    """Everything about a loopback run except the encounter."""

    mavlink: str = "udpout:127.0.0.1:14550"
    """pymavlink connection string towards the service (``udpout:`` to a service on ``udp:``)."""
    speedup: float = 1.0
    """Vehicle seconds per wall second."""
    vehicle: str = "copter"
    """``copter`` (MAV_TYPE_QUADROTOR) or ``plane`` (MAV_TYPE_FIXED_WING)."""
    origin: tuple[float, float, float] = ARDUPILOT_SITL_HOME
    """Latitude, longitude (deg) and altitude (m MSL) of the encounter's (0, 0); everyone flies at it."""
    limits: VehicleLimits = field(default_factory=VehicleLimits)
    system_id: int = 1
    """MAVLink system id of the vehicle."""
    boot_time_s: float = 10.0
    """Vehicle time (time since boot) at the start of the encounter; a whole number of seconds."""
    wait_for_service_s: float = 5.0
    """Wall time to wait for the service's heartbeat before starting (0: start at once)."""
    lockstep_timeout_s: float = 1.0
    """Longest wall wait for the service's TIMESYNC answer after a tick's reports (0: no lockstep)."""
    signing_key: bytes | None = None
    """MAVLink 2 signing key (32 bytes): sign everything sent, refuse unsigned input."""
    adsb_age_s: float = 0.5
    """Age of the intruder position in each ADS-B report (s): received this long before it is sent."""
    adsb_sensor: AdsbSensorModel | None = None
    """ADS-B errors as ``daa-eval`` models them (its latency replaces ``adsb_age_s``); None: exact reports."""
    adsb_sensor_seed: int = 0
    """Seed of the sensor model's errors."""
    protection: ProtectedVolume | None = None
    """The volume the rules judge; None: the scenario's collision distance, no vertical limit."""


@dataclass
class _Tally:
    """What the vehicle saw from the service."""

    service_heard: bool = False
    setpoints: dict[str, int] = field(
        default_factory=lambda: {
            "velocity": 0,
            "change_heading": 0,
            "condition_yaw": 0,
            "change_altitude": 0,
            "cancel": 0,
        }
    )
    first_setpoint_s: float | None = None
    last_setpoint_s: float | None = None
    collision_reports: int = 0
    max_threat_level: int = 0
    statustext: list[dict] = field(default_factory=list)
    latency_ms: list[float] = field(default_factory=list)
    lockstep_timeouts: int = 0
    setpoint_log: list[dict] = field(default_factory=list)


class LoopbackRun:
    """One encounter flown over MAVLink against whatever listens at ``config.mavlink``."""

    def __init__(
        self,
        config: LoopbackConfig,
        scenario: Scenario,
        encounter: Encounters,
        log: Callable[[str], None] = lambda line: None,
    ) -> None:
        self.config = config
        self.world = LoopbackWorld(scenario, encounter, config.limits, TICK_S, config.protection)
        self.tally = _Tally()
        self.log = log
        self._report_wall = 0.0
        self._answered = True
        self._synced_ms = -1
        """The vehicle time (ms) of the latest TIMESYNC request the service has answered."""
        self._in_lockstep = True
        self._max_deviation_rad = 0.0
        self.link: VehicleLink | None = None
        self._sensor_rng = np.random.default_rng(config.adsb_sensor_seed)

    def vehicle_time_s(self, world_time_s: float) -> float:
        return self.config.boot_time_s + world_time_s

    def run(self) -> dict:
        """Fly the encounter to its end (or until interrupted) and return the result."""
        outcome = "interrupted"
        self.link = VehicleLink(
            self.config.mavlink, self.config.system_id, self.config.vehicle, self.config.origin
        )
        if self.config.signing_key is not None:
            self.link.enable_signing(self.config.signing_key)
        started = time.monotonic()
        try:
            self._wait_for_service()
            started = time.monotonic()
            outcome = self._fly()
        except KeyboardInterrupt:
            pass
        finally:
            self.link.close()
        return self._result(outcome, time.monotonic() - started)

    def _wait_for_service(self) -> None:
        limit = time.monotonic() + self.config.wait_for_service_s
        while not self.tally.service_heard and time.monotonic() < limit:
            self.link.send_heartbeat()
            self._receive_until(min(limit, time.monotonic() + 0.5))
        if self.tally.service_heard:
            self.log("service heard; starting the encounter")
        elif self.config.wait_for_service_s > 0:
            self.log(f"no service heard within {self.config.wait_for_service_s:g} s; flying without it")

    def _fly(self) -> str:
        world, link, vehicle = self.world, self.link, self.world.vehicle
        link.send_heartbeat()
        pre_roll = vehicle.position - vehicle.velocity * TICK_S
        link.send_ownship(self.vehicle_time_s(-TICK_S), pre_roll, vehicle.course_rad, vehicle.speed_mps, 0.0)
        tslc = math.floor(self.config.adsb_age_s)
        tick_wall = TICK_S / self.config.speedup
        deadline = time.monotonic()
        self.log(
            f"encounter started: {len(world.intruder_position)} intruder(s), speedup {self.config.speedup:g}"
        )
        while True:
            vehicle_ms = round(1000 * self.vehicle_time_s(world.time_s))
            if vehicle_ms % 1000 == 0:
                link.send_heartbeat()
                self._send_adsb(tslc)
            link.send_ownship(
                self.vehicle_time_s(world.time_s),
                vehicle.position,
                vehicle.course_rad,
                vehicle.speed_mps,
                vehicle.turn_rate_rad_s,
                vehicle.yaw_rad,
                vehicle.yaw_rate_rad_s,
                vehicle.height_m,
                vehicle.vertical_speed_mps,
            )
            self._report_wall = time.monotonic()
            self._answered = False
            if self.tally.service_heard and self.config.lockstep_timeout_s > 0:
                self._lockstep(vehicle_ms)
            deadline = max(deadline + tick_wall, time.monotonic())
            self._receive_until(deadline)
            outcome = world.advance()
            deviation = abs(math.remainder(vehicle.course_rad - vehicle.mission_course_rad, 2 * math.pi))
            self._max_deviation_rad = max(self._max_deviation_rad, deviation)
            if outcome is not None:
                self.log(f"t={world.time_s:6.1f} s {outcome}, min separation {world.min_separation_m:.1f} m")
                return outcome

    def _send_adsb(self, tslc: int) -> None:
        """This second's ADSB_VEHICLE reports: exact, or through the sensor model (errors, dropouts)."""
        world, sensor = self.world, self.config.adsb_sensor
        climb = world.intruder_vertical_speed_mps
        if sensor is None:
            age = self.config.adsb_age_s
            heights = world.intruder_heights_at_age(age)
            for j, position in enumerate(world.intruder_positions_at_age(age)):
                self.link.send_adsb(j, position, world.intruder_velocity[j], tslc, heights[j], climb[j])
            return
        positions = world.intruder_positions_at_age(sensor.latency_s)
        heights = world.intruder_heights_at_age(sensor.latency_s)[:, None]
        reports = sensor.measure(
            self._sensor_rng,
            np.hstack([positions, heights]),
            np.hstack([world.intruder_velocity, climb[:, None]]),
        )
        for j in np.flatnonzero(reports.received):
            position, velocity = reports.position_m[j], reports.velocity_mps[j]
            self.link.send_adsb(
                int(j), position[:2], velocity[:2], int(reports.tslc_s[j]), position[2], velocity[2]
            )

    def _lockstep(self, vehicle_ms: int) -> None:
        """Until the service has handled this tick's reports (its answer to a TIMESYNC sent after them);
        not while it has stopped answering."""
        self.link.send_timesync(vehicle_ms * NS_PER_MS)
        if not self._in_lockstep:
            return
        self._receive_until(time.monotonic() + self.config.lockstep_timeout_s, until_synced_ms=vehicle_ms)
        if self._synced_ms < vehicle_ms:
            self.tally.lockstep_timeouts += 1
            self._in_lockstep = False

    def _receive_until(self, deadline: float, until_synced_ms: int | None = None) -> None:
        while (event := self.link.receive(deadline)) is not None:
            self._handle(event)
            if until_synced_ms is not None and self._synced_ms >= until_synced_ms:
                return

    def _handle(self, event) -> None:
        tally, vehicle, now = self.tally, self.world.vehicle, self.world.time_s
        if isinstance(event, ServiceHeartbeat):
            tally.service_heard = True
            return
        if isinstance(event, TimeSyncAnswer):
            self._synced_ms = max(self._synced_ms, event.request_ns // NS_PER_MS)
            self._in_lockstep = True
            return
        if isinstance(event, Alert):
            if event.kind == "collision":
                tally.collision_reports += 1
                tally.max_threat_level = max(tally.max_threat_level, event.threat_level)
            else:
                tally.statustext.append(
                    {"t_s": round(now, 1), "severity": event.severity, "text": event.text}
                )
                self.log(f"t={now:6.1f} s STATUSTEXT {event.severity}: {event.text}")
            return
        if isinstance(event, CourseCommand):
            nose = event.source == "condition_yaw"  # only a copter takes it (the link refuses it on a plane)
            base = vehicle.yaw_rad if nose else vehicle.course_rad
            target = base + event.course_rad if event.relative else event.course_rad
            if nose:  # ArduCopter: CONDITION_YAW turns the nose; the track is the mission's or GUIDED's
                vehicle.point_nose(target, event.rate_rad_s)
            else:
                vehicle.command(target, event.speed_mps, event.rate_rad_s)
            if event.vertical_speed_mps is not None:
                vehicle.climb(event.vertical_speed_mps)
            tally.setpoints[event.source] += 1
        elif isinstance(event, AltitudeCommand):
            vehicle.climb_to(event.altitude_m - self.config.origin[2], event.rate_mps)
            tally.setpoints[event.source] += 1
        elif isinstance(event, CancelOverride):
            vehicle.cancel_override()
            tally.setpoints["cancel"] += 1
        if tally.first_setpoint_s is None:
            self.log(f"t={now:6.1f} s first setpoint ({type(event).__name__})")
            tally.first_setpoint_s = round(now, 1)
        tally.last_setpoint_s = round(now, 1)
        tally.setpoint_log.append(
            {
                "t_s": round(now, 1),
                "kind": type(event).__name__,
                "course_deg": round(math.degrees(vehicle.commanded_course_rad), 2),
            }
        )
        if not self._answered:
            self._answered = True
            tally.latency_ms.append(1000.0 * (time.monotonic() - self._report_wall))

    def _result(self, outcome: str, wall_s: float) -> dict:
        world, tally = self.world, self.tally
        latency = np.array(tally.latency_ms)
        return {
            "outcome": outcome,
            "collision": outcome == "collision",
            "protection": world.protection.name,
            "nmac": world.nmac,
            "violation": world.violation,
            "height_change_m": round(world.vehicle.height_m - world.vehicle.mission_height_m, 2),
            "min_separation_m": round(world.min_separation_m, 3),
            "min_separation_at_steps_m": round(world.min_separation_at_steps_m, 3),
            "path_stretch": round(world.path_stretch, 5),
            "distance_flown_m": round(world.distance_flown_m, 2),
            "max_course_change_deg": round(math.degrees(self._max_deviation_rad), 2),
            "duration_s": round(world.time_s, 1),
            "wall_s": round(wall_s, 3),
            "speedup": self.config.speedup,
            "vehicle": self.config.vehicle,
            "service_heard": tally.service_heard,
            "setpoints": {
                **tally.setpoints,
                "first_s": tally.first_setpoint_s,
                "last_s": tally.last_setpoint_s,
            },
            "alerts": {
                "collision_reports": tally.collision_reports,
                "max_threat_level": tally.max_threat_level,
                "statustext": tally.statustext,
            },
            "decision_latency_ms": {
                "count": int(latency.size),
                "p50": round(float(np.percentile(latency, 50)), 3) if latency.size else None,
                "p95": round(float(np.percentile(latency, 95)), 3) if latency.size else None,
                "max": round(float(latency.max()), 3) if latency.size else None,
            },
            "lockstep_timeouts": tally.lockstep_timeouts,
            "ignored_messages": self.link.ignored if self.link else 0,
        }

    def tracks(self) -> dict:
        """The tracks flown (10 Hz) and the setpoints taken, for plotting."""
        trail = np.stack(self.world.trail)
        return {
            "tick_s": TICK_S,
            "ownship": trail[:, 0].round(3).tolist(),
            "intruders": trail[:, 1:].round(3).tolist(),
            "setpoints": self.tally.setpoint_log,
        }
