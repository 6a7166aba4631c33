"""The service loop: link → decode → tracks → alerting → decision → actuation, plus reports.

The pieces: :mod:`~daa_service.decode` (messages → values), :mod:`~daa_service.tracks` (the
picture), :mod:`~daa_service.alerting` (threat levels), :mod:`~daa_service.engagement` (when to
command), :mod:`~daa_service.decision` (the policy), :mod:`~daa_service.guidance` (the commanded
heading and speed, the check of the way back), :mod:`~daa_service.commanding` (everything sent to
the autopilot, the hand-back, every ACK) and :mod:`~daa_service.reports`. This module wires them.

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

import structlog
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from daa_service.actuation import Setpoint, SetpointMode
from daa_service.alerting import Alerter, Alerts, CpaDetector, ThreatLevel, Threshold
from daa_service.commanding import Commander
from daa_service.core.geometry import wrap_angle
from daa_service.decision import Decider, encounter
from daa_service.decode import (
    Attitude,
    AutopilotText,
    CommandAck,
    Decoder,
    Heartbeat,
    LandedState,
    MissionCurrent,
    MissionWaypoint,
    OwnshipFix,
    ParamValue,
    Pressure,
    TimeSyncRequest,
    TrafficReport,
    VfrHud,
)
from daa_service.engagement import Engagement, EngagementEvent, Phase
from daa_service.geodesy import east_north_offset
from daa_service.guidance import Clearance, heading_command, return_turn, turn_is_clear
from daa_service.link import Link
from daa_service.monitor import EnvelopeMonitor, FallbackReason, HeadingBandsResolver
from daa_service.policy import Policy
from daa_service.reports import (
    MAV_SEVERITY_CRITICAL,
    MAV_SEVERITY_INFO,
    MAV_SEVERITY_WARNING,
    CollisionReporter,
    DecisionLog,
    decision_record,
    statustext,
)
from daa_service.settings import ServiceSettings
from daa_service.tracks import OwnshipEstimator, OwnshipState, Projection, TrackTable, TrustRules

HEARTBEAT_PERIOD_S = 1.0
REBOOT_JUMP_S = 2.0
CANNOT_COMMAND_PERIOD_S = 1.0
NOT_GUIDED_GRACE_S = 2.0
"""Engaged this long (wall) and the vehicle still not in GUIDED: the commands are being ignored."""
MAV_TYPE_ONBOARD_CONTROLLER = 18
MAV_AUTOPILOT_INVALID = 8
MAV_STATE_ACTIVE = 4
_EPS = 1e-9
TWO_PI = 2.0 * math.pi
WAYPOINT_REACHED_M = 1.0
"""Nearer its waypoint than this, the vehicle's resume course is the one held before avoidance."""
NO_POLICY_DT_S = 1.0
PRESSURE_STALE_S = 5.0
"""The ownship's pressure altitude is used this long (wall time) after its last SCALED_PRESSURE."""


class HeldLog:
    """A logger whose calls are held until :meth:`release`: the log lines a fix raises are written
    after its setpoint (rendering and writing one costs 40-100 µs)."""

    def __init__(self, log: Any) -> None:
        self.log = log
        self._held: list[tuple[str, str, dict[str, Any]]] = []

    def __getattr__(self, level: str) -> Callable[..., None]:
        return lambda event, **fields: self._held.append((level, event, fields))

    def release(self) -> None:
        held, self._held = self._held, []
        for level, event, fields in held:
            getattr(self.log, level)(event, **fields)


class Service:
    """One detect-and-avoid service over ``link``; ``clock`` is monotonic wall time in seconds.

    ``policy`` None (it could not be loaded): every decision is the fallback resolver's."""

    def __init__(
        self,
        settings: ServiceSettings,
        policy: Policy | None,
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
            high=Threshold(
                s.high_time_s, s.high_distance_m, s.high_vertical_m, s.high_range_m, s.high_keep_vertical_m
            ),
            hold_s=s.hold_s,
        )
        self.engagement = Engagement(s.hold_s, s.hold_limit_s)
        self.decider = Decider(policy) if policy is not None else None
        self.dt_s = policy.metadata.dt_s if policy is not None else NO_POLICY_DT_S
        envelope = policy.metadata.envelope if policy is not None else None
        self.resolver = HeadingBandsResolver(s.horizon_s, s.volume.horizontal_m)
        self.monitor = EnvelopeMonitor(envelope, self.resolver, s.monitor_late_s)
        self.collisions = CollisionReporter(s.collision_period_s, s.collision_linger_s)
        self.decision_log = DecisionLog(s.decision_log)
        self.counters: Counter[str] = Counter()
        self.commander = Commander(s, self._send, self._status, self._log_event, self.log, self.counters)
        self.alerts: Alerts | None = None
        self.vehicle_time_s: float | None = None
        self.stale = False
        self._start_wall = clock()
        self._last_heartbeat_wall = -math.inf
        self._last_fix_wall: float | None = None
        self._last_cannot_command_wall = -math.inf
        self._engaged_wall = -math.inf
        self._intended_course = 0.0
        self._intended_speed = 0.0
        self._intended_height_m: float | None = None
        self._commanded_heading = 0.0
        self._commanded_climb_mps = 0.0
        self._commanded_altitude_m: float | None = None
        self._decision_step: int | None = None
        self._fallback: FallbackReason | None = None
        self._pressure: tuple[float, float] | None = None  # ownship pressure altitude, wall time
        self._landed: LandedState | None = None  # None: the autopilot does not say
        self._takeoff_told = False
        self._errors_logged: set[str] = set()
        self._notices: list[tuple[int, str]] | None = None  # held while a fix is handled

    @property
    def heartbeat(self) -> Heartbeat | None:
        return self.commander.heartbeat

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
            self._notices = []  # the notices and log lines a fix raises come after its setpoint
            self.log = HeldLog(self.log)
            try:
                self._on_fix(value)
            finally:
                self._tell_notices()
        elif isinstance(value, Attitude):
            self.ownship.attitude(value)
        elif isinstance(value, VfrHud):
            self.ownship.vfr_hud(value)
        elif isinstance(value, Heartbeat):
            self._on_heartbeat(value)
        elif isinstance(value, CommandAck):
            if value.target_system in (0, self.settings.system_id):
                self.commander.on_ack(value, self.clock())
        elif isinstance(value, AutopilotText):
            self._log_event({"event": "autopilot_statustext", "severity": value.severity, "text": value.text})
        elif isinstance(value, MissionCurrent):
            self.commander.on_mission_item(value.sequence, self.clock())
        elif isinstance(value, MissionWaypoint):
            self.commander.on_waypoint(value)
        elif isinstance(value, ParamValue):
            self.commander.on_param(value)
        elif isinstance(value, Pressure):
            self._pressure = (value.pressure_altitude_m, self.clock())
        elif isinstance(value, LandedState):
            self._landed = value
        elif isinstance(value, TimeSyncRequest):  # answered after all that came before it is handled
            now_ns = max(1, round(self.clock() * 1e9))  # tc1 0 would be a request
            self._send(mavlink2.MAVLink_timesync_message(now_ns, value.request_ns), "timesync_answers")

    def _on_heartbeat(self, heartbeat: Heartbeat) -> None:
        if not heartbeat.is_vehicle:
            return
        if self.decoder.autopilot_system is None:
            self.decoder.autopilot_system = heartbeat.system_id
            self.log.info(
                "autopilot_found", system_id=heartbeat.system_id, vehicle_type=heartbeat.vehicle_type
            )
        if heartbeat.system_id == self.decoder.autopilot_system:
            self.commander.on_heartbeat(heartbeat, self.clock())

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
        self._choose_altitude_reference(fix)
        projection = self.tracks.project(own)
        if self.tracks.newly_flagged:
            flagged = self.tracks.newly_flagged
            self.log.warning(
                "implausible_tracks", count=len(flagged), ids=[f"{k[1]:06X}" for k in flagged[:5]]
            )
        self.alerts = self.alerter.update(now, projection)
        flying = self.heartbeat is None or self.heartbeat.armed  # a disarmed vehicle is not commanded
        if flying and self._taking_off():  # alerts only: the take-off is the pilot's
            flying = False
            self._tell_takeoff(now)
        elif self._takeoff_told and not self._taking_off():
            self._takeoff_told = False
        level = self.alerts.worst if flying else ThreatLevel.NONE
        event = self.engagement.update(now, level, lambda: not flying or self._resume_clear(own, projection))
        if event is EngagementEvent.ENGAGE:
            self._engage(own)
        elif event is EngagementEvent.RELEASE:
            self._release(own, "clear")
        elif event is EngagementEvent.HOLD_LIMIT:
            self.counters["hold_limit_releases"] += 1
            self.log.warning("hold_limit", vehicle_time_s=now, hold_limit_s=self.settings.hold_limit_s)
            self._status(MAV_SEVERITY_WARNING, "DAA: hold limit reached, way back not clear")
            self._release(own, "hold limit")
        elif event is EngagementEvent.RESUME_BLOCKED:
            self.counters["release_held"] += 1
            self.log.info("release_held", vehicle_time_s=now, reason="resume course in conflict")
            self._status(MAV_SEVERITY_INFO, "DAA: holding, resume course not clear")
        if self.engagement.engaged:
            self._fly(own, projection)
        elif self.commander.handing_back and self.commander.repeat_due(own.time_s):
            self._send_setpoint(self.commander.last_setpoint, own.time_s)
        self._tell_notices()
        for report in self.collisions.due(now, self.alerts):  # after the setpoint: it is the urgent one
            self._send(report, "collision_reports")

    def _taking_off(self) -> bool:
        """On the ground or climbing out (EXTENDED_SYS_STATE), or in a take-off mode: not engaged
        then, as TCAS gives no resolution near the ground, so that the take-off is not cut short."""
        if self.settings.engage_during_takeoff or self.engagement.engaged:
            return False
        if self._landed is not None and self._landed.taking_off:
            return True
        hb, autopilot = self.heartbeat, self.commander.autopilot
        return hb is not None and autopilot is not None and autopilot.is_takeoff(hb.custom_mode)

    def _tell_takeoff(self, now_s: float) -> None:
        """Once per take-off, when a threat is HIGH: alerts only, no avoidance."""
        if self._takeoff_told or self.alerts.worst is not ThreatLevel.HIGH:
            return
        self._takeoff_told = True
        self.counters["engagement_inhibited"] += 1
        self.log.warning("engagement_inhibited", vehicle_time_s=now_s, reason="take-off")
        self._log_event({"event": "engagement_inhibited", "reason": "take-off"})
        self._status(MAV_SEVERITY_WARNING, "DAA: threat during take-off, alerting only")

    def _choose_altitude_reference(self, fix: OwnshipFix) -> None:
        """ADS-B pressure altitudes are compared with the ownship's own pressure altitude when the
        autopilot reports it (SCALED_PRESSURE, fresh); else with its GNSS altitude, as they are."""
        pressure = self._pressure
        fresh = (
            self.settings.altitude_reference == "auto"
            and pressure is not None
            and self.clock() - pressure[1] <= PRESSURE_STALE_S
        )
        self.decoder.pressure_to_ownship_m = fix.alt_m - pressure[0] if fresh else None

    @property
    def altitude_reference(self) -> str:
        """How ADS-B pressure altitudes are compared now (the decision log says it)."""
        if self.decoder.pressure_to_ownship_m is None:
            return "gnss"
        return "pressure"

    # ---- engagement ---------------------------------------------------------------------

    def _engage(self, own: OwnshipState) -> None:
        self._intended_course = self._commanded_heading = own.course_rad
        self._intended_speed = max(own.ground_speed_mps, self._slowest_avoidance_mps())
        self._intended_height_m = own.height_m
        self._commanded_climb_mps, self._commanded_altitude_m = 0.0, None
        self._decision_step = None
        self._fallback = None
        alerts = self.alerts
        (high,) = (alerts.level == ThreatLevel.HIGH).nonzero()
        nearest = high[alerts.distance_m[high].argmin()]
        distance, cpa_time = float(alerts.distance_m[nearest]), float(alerts.time_s[nearest])
        self.counters["engagements"] += 1
        hb = self.heartbeat
        self.log.warning(
            "engaged",
            vehicle_time_s=own.time_s,
            threats=len(high),
            cpa_time_s=round(cpa_time, 1),
            cpa_distance_m=round(distance, 1),
            course_deg=round(math.degrees(own.course_rad), 1),
            speed_mps=round(self._intended_speed, 2),
            armed=None if hb is None else hb.armed,
            mode=None if hb is None else hb.custom_mode,
        )
        self._status(
            MAV_SEVERITY_WARNING,
            f"DAA engaged: {len(high)} threat, CPA {distance:.0f}m in {cpa_time:.0f}s",
        )
        self.commander.take_control(own.time_s)
        self._engaged_wall = self.clock()
        self._intended_course = self._resume_course(own)  # the mission's way, when it is resumed

    def _slowest_avoidance_mps(self) -> float:
        """Velocity setpoints (a copter) are flown at least this fast: a copter engaged while hovering
        or just after its take-off would otherwise be told to avoid at its current ~0 m/s. The
        setting, else the lowest ownship speed of the policy's envelope; planes keep their speed."""
        if self.commander.actuator.mode is not SetpointMode.VELOCITY:
            return 0.0
        if self.settings.min_avoidance_speed_mps is not None:
            return self.settings.min_avoidance_speed_mps
        envelope = self.monitor.envelope
        return envelope.ownship_speed_mps[0] if envelope is not None else 0.0

    def _resume_course(self, own: OwnshipState) -> float:
        """The course flown once handed back: to the mission's waypoint when the hand-back resumes
        the mission and the waypoint is known (as AUTO flies from where the vehicle is), else the
        course held before avoidance."""
        waypoint = self.commander.resume_waypoint
        if waypoint is None:
            return self._intended_course
        east, north = east_north_offset(own.lat_deg, own.lon_deg, *waypoint)
        if math.hypot(east, north) < WAYPOINT_REACHED_M:
            return self._intended_course
        return math.atan2(float(east), float(north)) % TWO_PI

    def _way_back(self, own: OwnshipState, projection: Projection) -> tuple[float, Clearance]:
        """The resume course and what a course is checked against: the intended speed, the vertically
        close tracks, the horizon and the HIGH distance (a course clear of it raises no HIGH again)."""
        close = self.alerts.vertically_close
        clearance = Clearance(
            self._intended_speed,
            projection.position[close],
            projection.velocity[close],
            self.settings.horizon_s,
            self.settings.high_distance_m,
        )
        return self._resume_course(own), clearance

    def _resume_clear(self, own: OwnshipState, projection: Projection) -> bool:
        """Are the resume course and the turn onto it clear of every vertically close track?"""
        return turn_is_clear(own.course_rad, *self._way_back(own, projection))

    def _return_heading(self, own: OwnshipState, projection: Projection) -> float:
        """While holding: towards the resume course through clear courses (the heading held when no
        course is clear), leading the observed course by at most ``max_heading_lead_deg``."""
        turn = return_turn(own.course_rad, *self._way_back(own, projection))
        if turn is None:
            return self._commanded_heading
        lead = math.radians(self.settings.max_heading_lead_deg)
        return (own.course_rad + max(-lead, min(lead, turn))) % TWO_PI

    def _release(self, own: OwnshipState | None, reason: str) -> None:
        """Command the resume course (``release = resume``), then hand control back."""
        self.engagement.reset()
        pilot = self.commander.pilot_mode
        if pilot is not None:
            self.log.info("released", reason=reason, release="pilot", mode=pilot.name)
            self._status(MAV_SEVERITY_INFO, f"DAA released ({reason}): pilot has control ({pilot.name})")
            self.commander.hand_back(self.clock())
            return
        resume = self.settings.release == "resume"
        course = self._intended_course if own is None else self._resume_course(own)
        if resume and own is not None:
            setpoint = Setpoint(self.commander.actuator.mode, course, self._intended_speed)
            self._send_setpoint(setpoint, own.time_s)
        heading = f"resuming {math.degrees(course):03.0f}" if resume else "override cancelled"
        self.log.info("released", reason=reason, release=self.settings.release, heading=heading)
        self._status(MAV_SEVERITY_INFO, f"DAA released ({reason}): {heading}")
        self.commander.hand_back(self.clock(), at_once=reason == "shutdown")

    def _fly(self, own: OwnshipState, projection: Projection) -> None:
        if self.commander.pilot_mode is not None:
            return  # the pilot has taken over: nothing is commanded until the engagement ends
        step = math.floor(own.time_s / self.dt_s + _EPS)
        if self._decision_step is None or step > self._decision_step:
            self._decision_step = step
            self._decide(own, projection)
        elif self.commander.repeat_due(own.time_s):
            self._send_setpoint(self.commander.last_setpoint, own.time_s)

    def _decide(self, own: OwnshipState, projection: Projection) -> None:
        """One decision step: while a threat is HIGH the policy (or the fallback resolver) turns;
        otherwise the commanded heading is held."""
        alerts = self.alerts
        decision = reason = None
        if alerts.worst is ThreatLevel.HIGH:
            close = alerts.vertically_close
            if close.all():  # every track: views rather than copies
                close = slice(None)
            position, velocity = projection.position[close], projection.velocity[close]
            reach = {"range_m": projection.range_m[close], "intruder_speed_mps": projection.speed_mps[close]}
            lead = math.radians(self.settings.max_heading_lead_deg)
            high = alerts.level[close] == ThreatLevel.HIGH
            reason = self.monitor.outside(own.ground_speed_mps, reach["intruder_speed_mps"][high])
            if reason is None and self.decider is None:
                reason = FallbackReason.NO_POLICY
            if reason is None:
                try:
                    vertical = (
                        (projection.altitude_delta_m[close], projection.vertical_rate_delta_mps[close],
                         self._intended_height_m) if self.decider.vertical else ()
                    )  # fmt: skip
                    seen = encounter(
                        own, position, velocity, self._intended_course, *vertical,
                        cpa_distance_m=alerts.distance_m[close], cpa_horizon_s=self.settings.horizon_s,
                        **reach,
                    )  # fmt: skip
                    decision = self.decider.decide(seen)
                except Exception as error:  # a policy that raises is replaced, never fatal
                    self._log_once("policy_failed", error)
                    reason = FallbackReason.POLICY_ERROR
            bands = None
            if decision is not None:
                heading = heading_command(
                    own.course_rad, self._commanded_heading, decision.heading_change_rad, lead
                )
                if self.monitor.late(heading, self._intended_speed, position, velocity, **reach):
                    bands = self.resolver.bands(self._intended_speed, position, velocity, **reach)
                    if self.monitor.unsafe(bands):
                        reason = FallbackReason.UNSAFE
            if reason is not None:
                if bands is None:
                    bands = self.resolver.bands(self._intended_speed, position, velocity, **reach)
                side = wrap_angle(self._commanded_heading - self._intended_course)
                if not side and decision is not None:
                    side = wrap_angle(heading - self._intended_course)  # the policy's proposal
                target, _ = self.resolver.resolve(bands, self._intended_course, own.course_rad, side)
                step = wrap_angle(target - self._commanded_heading)
                heading = heading_command(own.course_rad, self._commanded_heading, step, lead)
            self._commanded_heading = heading
            self._climb(own, decision.climb_mps if reason is None else 0.0)
            self.counters["decisions"] += 1
            self._report_fallback(reason)
        elif self.engagement.phase is Phase.HOLDING:
            self._commanded_heading = self._return_heading(own, projection)
        setpoint = Setpoint(
            self.commander.actuator.mode,
            self._commanded_heading,
            self._intended_speed,
            self._commanded_climb_mps,
            self._commanded_altitude_m,
        )
        self._send_setpoint(setpoint, own.time_s)
        if self.decision_log.enabled:
            record = decision_record(own, projection, alerts, decision, setpoint, self._intended_course)
            record["wall_s"] = round(self.clock() - self._start_wall, 4)
            record["phase"] = str(self.engagement.phase)
            record["altitude_reference"] = self.altitude_reference
            if self.decoder.pressure_to_ownship_m is not None:
                record["pressure_to_ownship_m"] = round(self.decoder.pressure_to_ownship_m, 2)
            if alerts.worst is ThreatLevel.HIGH:
                record["decided_by"] = "policy" if reason is None else "resolver"
                if reason is not None:
                    record["fallback_reason"] = str(reason)
            self.decision_log.write(record)

    def _report_fallback(self, reason: FallbackReason | None) -> None:
        """Counted at every fallback decision; told to the operator whenever the reason changes."""
        if reason is not None:
            self.counters["fallback_decisions"] += 1
            self.counters[f"fallback.{reason.name.lower()}"] += 1
        if reason == self._fallback:
            return
        self._fallback = reason
        if reason is None:
            self.log.info("policy_resumed")
            self._status(MAV_SEVERITY_INFO, "DAA: policy deciding again")
        else:
            self.log.warning("fallback", reason=str(reason))
            self._status(MAV_SEVERITY_WARNING, f"DAA fallback: {reason}")

    def _log_once(self, event: str, error: Exception) -> None:
        kind = f"{event}:{type(error).__name__}"
        if kind not in self._errors_logged:
            self._errors_logged.add(kind)
            self.log.error(event, error=repr(error))

    def _climb(self, own: OwnshipState, climb_mps: float) -> None:
        """A vertical resolution: the vertical speed, and the altitude it leads to over one decision."""
        self._commanded_climb_mps = climb_mps
        if climb_mps or self._commanded_altitude_m is not None:
            start = own.alt_m if self._commanded_altitude_m is None else self._commanded_altitude_m
            self._commanded_altitude_m = start + climb_mps * self.dt_s

    # ---- output -------------------------------------------------------------------------

    def _send_setpoint(self, setpoint: Setpoint, vehicle_time_s: float) -> None:
        boot_ms = int((self.clock() - self._start_wall) * 1000.0)
        self.commander.command(setpoint, vehicle_time_s, boot_ms)

    def _status(self, severity: int, text: str) -> None:
        if self._notices is not None:
            self._notices.append((severity, text))
            return
        self._send(statustext(severity, text), "statustexts")

    def _tell_notices(self) -> None:
        """Send the STATUSTEXTs and write the log lines held while a fix was handled; from now on
        they go at once."""
        notices, self._notices = self._notices, None
        for severity, text in notices or ():
            self._send(statustext(severity, text), "statustexts")
        if isinstance(self.log, HeldLog):
            held, self.log = self.log, self.log.log
            held.release()

    def _log_event(self, record: dict[str, Any]) -> None:
        if self.decision_log.enabled:
            self.decision_log.write({"vehicle_time_s": self.vehicle_time_s, **record})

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
        """Wall-clock duties: our heartbeat, the ownship going stale, the autopilot's answers overdue."""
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
            self._last_cannot_command_wall = now
        elif (
            self.stale
            and self.engagement.engaged
            and now - self._last_cannot_command_wall >= CANNOT_COMMAND_PERIOD_S
        ):  # never silent: an engaged service that cannot command says so every second
            self._last_cannot_command_wall = now
            self.counters["cannot_command"] += 1
            self._status(MAV_SEVERITY_CRITICAL, "DAA engaged, ownship stale: NOT commanding")
        elif (
            self.engagement.engaged
            and self.commander.pilot_mode is None
            and not self.commander.in_guided
            and now - self._engaged_wall >= NOT_GUIDED_GRACE_S
            and now - self._last_cannot_command_wall >= CANNOT_COMMAND_PERIOD_S
        ):  # the vehicle ignores setpoints outside GUIDED: say so every second
            self._last_cannot_command_wall = now
            self.counters["not_guided"] += 1
            self._status(MAV_SEVERITY_CRITICAL, "DAA engaged, vehicle not in GUIDED: commands ignored")
        self.commander.poll(now)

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

    def _reset_picture(self) -> None:
        self.tracks.clear()
        self.alerter.reset()
        self.collisions.reset()
        self.engagement.reset()
        self.commander.reset()
        self.alerts = None
        self._decision_step = None
