"""The service loop: link → decode → tracks → alerting → decision → actuation, plus reports.

Time base. Decisions, tracks, alerting and reports run on VEHICLE time, the autopilot's
``GLOBAL_POSITION_INT.time_boot_ms``; everything happens when an ownship fix arrives: tracks are
projected to its time, threat levels updated, COLLISION reports sent, and, while engaged, the
policy decides whenever vehicle time reaches the next multiple of the policy's ``dt_s``
(velocity setpoints are repeated every ``setpoint_period_s`` in between). A simulator running
faster than real time therefore gets the same decisions at the same vehicle times. Liveness runs
on the injectable monotonic WALL clock (:meth:`Service.tick`): our heartbeat at 1 Hz, and the
ownship going stale after ``ownship_stale_s`` without a fix (no setpoints, STATUSTEXT CRITICAL).
Vehicle time jumping back by more than :data:`REBOOT_JUMP_S` means a new vehicle session: the
picture is reset.
"""

from __future__ import annotations

import math
import time
from collections import Counter
from collections.abc import Callable
from typing import Any

import numpy as np
import structlog
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from daa_service.actuation import Actuator, Setpoint, SetpointMode, default_mode
from daa_service.alerting import (
    Alerter,
    Alerts,
    CpaDetector,
    Engagement,
    EngagementEvent,
    ThreatLevel,
    Threshold,
)
from daa_service.decision import Decider, Decision, traffic_picture, turned
from daa_service.decode import (
    Attitude,
    CommandAck,
    Decoder,
    Heartbeat,
    OwnshipFix,
    TrafficReport,
    VfrHud,
)
from daa_service.link import Link
from daa_service.policy import Policy
from daa_service.reports import (
    MAV_SEVERITY_CRITICAL,
    MAV_SEVERITY_INFO,
    MAV_SEVERITY_WARNING,
    CollisionReporter,
    DecisionLog,
    statustext,
)
from daa_service.settings import ServiceSettings
from daa_service.tracks import OwnshipEstimator, OwnshipState, Projection, TrackTable, TrustRules

HEARTBEAT_PERIOD_S = 1.0
REBOOT_JUMP_S = 2.0
REFUSAL_REPORT_PERIOD_S = 5.0
MAV_TYPE_ONBOARD_CONTROLLER = 18
MAV_AUTOPILOT_INVALID = 8
MAV_STATE_ACTIVE = 4
_EPS = 1e-9


class Service:
    """One detect-and-avoid service over ``link``; ``clock`` is monotonic wall time in seconds."""

    def __init__(
        self,
        settings: ServiceSettings,
        policy: Policy,
        link: Link,
        clock: Callable[[], float] = time.monotonic,
        log: Any = None,
    ) -> None:
        s = self.settings = settings
        self.link = link
        self.clock = clock
        self.log = log or structlog.get_logger("daa_service")
        self.decoder = Decoder(s.own_icao, s.track_stale_s, s.cooperative_traffic, own_system=s.system_id)
        self.decoder.autopilot_system = s.autopilot_system_id
        self.ownship = OwnshipEstimator()
        trust = TrustRules(
            s.jump_tolerance_m,
            s.distrust_s,
            s.untrusted_tracks == "use",
            s.ownship_echo_distance_m,
            s.ownship_echo_vertical_m,
            s.ownship_echo_speed_mps,
        )
        self.tracks = TrackTable(s.max_tracks, s.track_stale_s, s.horizon_s, s.vertical_threshold_m, trust)
        self.alerter = Alerter(
            CpaDetector(s.horizon_s, s.vertical_threshold_m),
            low=Threshold(s.low_time_s, s.low_distance_m),
            high=Threshold(s.high_time_s, s.high_distance_m),
            hold_s=s.hold_s,
        )
        self.engagement = Engagement(s.hold_s)
        self.decider = Decider(policy)
        self.collisions = CollisionReporter(s.collision_period_s, s.collision_linger_s)
        self.decision_log = DecisionLog(s.decision_log)
        self.counters: Counter[str] = Counter()
        self.heartbeat: Heartbeat | None = None
        self.alerts: Alerts | None = None
        self.vehicle_time_s: float | None = None
        self.stale = False
        self._start_wall = clock()
        self._last_heartbeat_wall = -math.inf
        self._last_fix_wall: float | None = None
        self._intended_course = 0.0
        self._commanded_heading = 0.0
        self._commanded_climb_mps = 0.0
        self._commanded_altitude_m: float | None = None
        self._decision_step: int | None = None
        self._last_setpoint: Setpoint | None = None
        self._last_setpoint_time = -math.inf
        self._last_refusal: tuple[tuple[int, int], float] | None = None
        self._errors_logged: set[str] = set()
        self._actuator_cache: Actuator | None = None

    # ---- input --------------------------------------------------------------------------

    def handle(self, message: Any) -> None:
        """Take one received message; input never raises out of here."""
        self.counters["received"] += 1
        try:
            self._handle(message)
        except Exception as error:  # a running service never dies of its input
            self.counters["handler_error"] += 1
            kind = f"{type(error).__name__}:{getattr(message, 'get_type', lambda: '?')()}"
            if kind not in self._errors_logged:
                self._errors_logged.add(kind)
                self.log.warning("message_handling_failed", error=repr(error), message=kind)

    def _handle(self, message: Any) -> None:
        value = self.decoder.decode(message, self.vehicle_time_s)
        if isinstance(value, TrafficReport):
            self.tracks.update(value)
        elif isinstance(value, OwnshipFix):
            self._on_fix(value)
        elif isinstance(value, Attitude):
            self.ownship.attitude(value)
        elif isinstance(value, VfrHud):
            self.ownship.vfr_hud(value)
        elif isinstance(value, Heartbeat):
            self._on_heartbeat(value)
        elif isinstance(value, CommandAck):
            self._on_ack(value)

    def _on_heartbeat(self, heartbeat: Heartbeat) -> None:
        if not heartbeat.is_vehicle:
            return
        if self.decoder.autopilot_system is None:
            self.decoder.autopilot_system = heartbeat.system_id
            self.log.info(
                "autopilot_found", system_id=heartbeat.system_id, vehicle_type=heartbeat.vehicle_type
            )
        if heartbeat.system_id == self.decoder.autopilot_system:
            self.heartbeat = heartbeat

    def _on_ack(self, ack: CommandAck) -> None:
        if ack.target_system not in (0, self.settings.system_id):
            return
        if not ack.refused:
            self.counters["command_accepted"] += 1
            return
        self.counters["command_refused"] += 1
        now = self.clock()
        what = (ack.command, ack.result)
        last = self._last_refusal
        if last is None or last[0] != what or now - last[1] >= REFUSAL_REPORT_PERIOD_S:
            self._last_refusal = (what, now)
            self.log.warning("command_refused", command=ack.command, result=ack.result)
            self._status(
                MAV_SEVERITY_WARNING, f"DAA: autopilot refused cmd {ack.command} result {ack.result}"
            )

    def _on_fix(self, fix: OwnshipFix) -> None:
        if self.vehicle_time_s is not None:
            if fix.time_s < self.vehicle_time_s - REBOOT_JUMP_S:
                self.log.warning("vehicle_time_reset", was_s=self.vehicle_time_s, now_s=fix.time_s)
                self._reset_picture()
            elif fix.time_s <= self.vehicle_time_s:
                self.counters["GLOBAL_POSITION_INT.out_of_order"] += 1
                return
        self.vehicle_time_s = now = fix.time_s
        self._last_fix_wall = self.clock()
        if self.stale:
            self.stale = False
            self.log.info("ownship_fresh", vehicle_time_s=now)
            self._status(MAV_SEVERITY_INFO, "DAA: ownship state fresh, resuming")
        own = self.ownship.fix(fix)
        projection = self.tracks.project(own)
        if self.tracks.newly_flagged:
            flagged = self.tracks.newly_flagged
            self.log.warning(
                "implausible_tracks", count=len(flagged), ids=[f"{k[1]:06X}" for k in flagged[:5]]
            )
        self.alerts = self.alerter.update(now, projection)
        event = self.engagement.update(now, self.alerts.worst)
        if event is EngagementEvent.ENGAGE:
            self._engage(own)
        elif event is EngagementEvent.RELEASE:
            self._release(own, "clear")
        if self.engagement.engaged:
            self._fly(own, projection)
        for report in self.collisions.due(now, self.alerts):  # after the setpoint: it is the urgent one
            self._send(report, "collision_reports")

    # ---- engagement ---------------------------------------------------------------------

    def _engage(self, own: OwnshipState) -> None:
        self._intended_course = self._commanded_heading = own.course_rad
        self._commanded_climb_mps, self._commanded_altitude_m = 0.0, None
        self._decision_step = None
        alerts = self.alerts
        high = np.flatnonzero(alerts.level == ThreatLevel.HIGH)
        nearest = high[np.argmin(alerts.distance_m[high])]
        distance, cpa_time = float(alerts.distance_m[nearest]), float(alerts.time_s[nearest])
        self.counters["engagements"] += 1
        self.log.warning(
            "engaged",
            vehicle_time_s=own.time_s,
            threats=len(high),
            cpa_time_s=round(cpa_time, 1),
            cpa_distance_m=round(distance, 1),
            course_deg=round(math.degrees(own.course_rad), 1),
            armed=None if self.heartbeat is None else self.heartbeat.armed,
            guided=None if self.heartbeat is None else self.heartbeat.guided,
        )
        self._status(
            MAV_SEVERITY_WARNING,
            f"DAA engaged: {len(high)} threat, CPA {distance:.0f}m in {cpa_time:.0f}s",
        )
        hb = self.heartbeat
        if self.settings.set_guided_mode and hb is not None and not hb.guided and hb.guided_mode is not None:
            self._send(self._actuator().set_mode(hb.guided_mode), "mode_changes")

    def _release(self, own: OwnshipState | None, reason: str) -> None:
        """Hand the heading back: resume the course held before avoidance, or cancel the override."""
        actuator = self._actuator()
        resume = self.settings.release == "resume"
        if resume and own is not None:
            self._send_setpoint(
                Setpoint(actuator.mode, self._intended_course, own.ground_speed_mps), own.time_s
            )
        cancel = actuator.cancel()
        if cancel is not None and (not resume or reason == "shutdown"):
            self._send(cancel, "cancels")
        self.engagement.reset()
        self._last_setpoint = None
        heading = f"resuming {math.degrees(self._intended_course):03.0f}" if resume else "override cancelled"
        self.log.info("released", reason=reason, release=self.settings.release, heading=heading)
        self._status(MAV_SEVERITY_INFO, f"DAA released ({reason}): {heading}")

    def _fly(self, own: OwnshipState, projection: Projection) -> None:
        step = math.floor(own.time_s / self.decider.dt_s + _EPS)
        if self._decision_step is None or step > self._decision_step:
            self._decision_step = step
            self._decide(own, projection)
        elif (
            self._last_setpoint is not None
            and self._last_setpoint.mode is SetpointMode.VELOCITY
            and own.time_s - self._last_setpoint_time >= self.settings.setpoint_period_s - _EPS
        ):
            self._send_setpoint(self._last_setpoint, own.time_s)

    def _decide(self, own: OwnshipState, projection: Projection) -> None:
        """One policy step: fly the policy while a threat is HIGH, else hold the commanded heading."""
        alerts = self.alerts
        decision = None
        if alerts.worst is ThreatLevel.HIGH:
            close = alerts.vertically_close
            picture = traffic_picture(
                own, projection.position[close], projection.velocity[close], self._intended_course
            )
            decision = self.decider.decide(picture)
            self._commanded_heading = turned(self._commanded_heading, decision.heading_change_rad)
            self._climb(own, decision.climb_mps)
            self.counters["decisions"] += 1
        setpoint = Setpoint(
            self._actuator().mode,
            self._commanded_heading,
            own.ground_speed_mps,
            self._commanded_climb_mps,
            self._commanded_altitude_m,
        )
        self._send_setpoint(setpoint, own.time_s)
        if self.decision_log.enabled:
            self.decision_log.write(self._record(own, projection, alerts, decision, setpoint))

    def _climb(self, own: OwnshipState, climb_mps: float) -> None:
        """A vertical resolution: the vertical speed, and the altitude it leads to over one decision."""
        self._commanded_climb_mps = climb_mps
        if climb_mps or self._commanded_altitude_m is not None:
            start = own.alt_m if self._commanded_altitude_m is None else self._commanded_altitude_m
            self._commanded_altitude_m = start + climb_mps * self.decider.dt_s

    # ---- output -------------------------------------------------------------------------

    def _actuator(self) -> Actuator:
        """The actuator for the current setpoint mode and autopilot (they follow the heartbeat)."""
        mode = self.settings.setpoint_mode
        if mode == "auto":
            mode = default_mode(self.heartbeat) if self.heartbeat is not None else SetpointMode.VELOCITY
        target = self.decoder.autopilot_system or 1
        actuator = self._actuator_cache
        if actuator is None or actuator.mode != mode or actuator.target_system != target:
            actuator = self._actuator_cache = Actuator(
                SetpointMode(mode), target, self.settings.yaw_rate_deg_s, self.settings.plane_turn_accel_mps2
            )
        return actuator

    def _send_setpoint(self, setpoint: Setpoint, vehicle_time_s: float) -> None:
        boot_ms = int((self.clock() - self._start_wall) * 1000.0)
        actuator = self._actuator()
        self._send(actuator.command(setpoint, boot_ms), "setpoints")
        previous = self._last_setpoint
        altitude = actuator.altitude(setpoint, setpoint.vertical_speed_mps or 1.0)
        if altitude is not None and (previous is None or previous.altitude_m != setpoint.altitude_m):
            self._send(altitude, "altitude_setpoints")
        self._last_setpoint = setpoint
        self._last_setpoint_time = vehicle_time_s

    def _status(self, severity: int, text: str) -> None:
        self._send(statustext(severity, text), "statustexts")

    def _send(self, message: Any, counter: str) -> None:
        try:
            self.link.send(message)
        except OSError as error:
            self.counters["send_errors"] += 1
            self.log.warning("send_failed", error=str(error), message=message.get_type())
            return
        self.counters[counter] += 1

    # ---- wall clock ---------------------------------------------------------------------

    def tick(self) -> None:
        """Wall-clock duties: our heartbeat, and the ownship going stale."""
        now = self.clock()
        if now - self._last_heartbeat_wall >= HEARTBEAT_PERIOD_S:
            self._last_heartbeat_wall = now
            self._send(
                mavlink2.MAVLink_heartbeat_message(
                    MAV_TYPE_ONBOARD_CONTROLLER, MAV_AUTOPILOT_INVALID, 0, 0, MAV_STATE_ACTIVE, 3
                ),
                "heartbeats",
            )
        fix_wall = self._last_fix_wall
        if not self.stale and fix_wall is not None and now - fix_wall > self.settings.ownship_stale_s:
            self.stale = True
            self.counters["ownship_stale"] += 1
            self.log.error("ownship_stale", seconds=round(now - fix_wall, 2), engaged=self.engagement.engaged)
            self._status(MAV_SEVERITY_CRITICAL, "DAA: ownship state stale, not commanding")

    def run(self, should_stop: Callable[[], bool], poll_s: float = 0.05) -> None:
        """Receive and handle messages, and do the wall-clock duties, until ``should_stop()``."""
        while not should_stop():
            try:
                messages = self.link.recv(poll_s)
            except OSError as error:  # e.g. a serial port unplugged: keep the heartbeat, retry
                self.counters["link_errors"] += 1
                self.log.warning("link_error", error=str(error))
                time.sleep(poll_s)
                messages = []
            for message in messages:
                self.handle(message)
            self.tick()

    def shutdown(self) -> None:
        """Release any override, then close the decision log."""
        if self.engagement.engaged:
            self._release(self.ownship.state, "shutdown")
        self.decision_log.close()
        self.log.info("stopped", **self.stats())

    def stats(self) -> dict[str, Any]:
        signing = getattr(self.link, "signing", None)
        return {
            "counters": dict(self.counters),
            "dropped": dict(self.decoder.dropped + self.tracks.dropped),
            "flagged": dict(self.tracks.flagged),
            "signing_refused": dict(signing.refused) if signing is not None else None,
            "tracks": len(self.tracks),
        }

    # ---- helpers ------------------------------------------------------------------------

    def _reset_picture(self) -> None:
        self.tracks.clear()
        self.alerter.reset()
        self.collisions.reset()
        self.engagement.reset()
        self.alerts = None
        self._last_setpoint = None
        self._decision_step = None

    def _record(
        self,
        own: OwnshipState,
        projection: Projection,
        alerts: Alerts,
        decision: Decision | None,
        setpoint: Setpoint,
    ) -> dict[str, Any]:
        levels = [ThreatLevel(level).name for level in alerts.level.tolist()]
        tracks = [
            {
                "source": key[0],
                "id": key[1],
                "east_m": round(float(projection.position[i, 0]), 2),
                "north_m": round(float(projection.position[i, 1]), 2),
                "v_east_mps": round(float(projection.velocity[i, 0]), 2),
                "v_north_mps": round(float(projection.velocity[i, 1]), 2),
                "level": levels[i],
                "cpa_time_s": round(float(alerts.time_s[i]), 2),
                "cpa_distance_m": round(float(alerts.distance_m[i]), 2),
            }
            for i, key in enumerate(projection.keys)
        ]
        record: dict[str, Any] = {
            "vehicle_time_s": own.time_s,
            "wall_s": round(self.clock() - self._start_wall, 4),
            "ownship": {
                "lat_deg": own.lat_deg,
                "lon_deg": own.lon_deg,
                "alt_m": own.alt_m,
                "v_east_mps": round(float(own.velocity[0]), 3),
                "v_north_mps": round(float(own.velocity[1]), 3),
                "course_deg": round(math.degrees(own.course_rad), 3),
            },
            "intended_course_deg": round(math.degrees(self._intended_course), 3),
            "tracks": tracks,
            "setpoint": setpoint.as_dict(),
        }
        if decision is not None:
            record |= {
                "observation": [round(float(v), 6) for v in decision.observation],
                "q_values": [round(float(v), 6) for v in decision.q_values],
                "action": decision.action,
                "heading_change_deg": round(math.degrees(decision.heading_change_rad), 3),
            }
        return record
