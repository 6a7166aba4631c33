"""Everything the service sends to the autopilot, and every answer it gets back.

* streams: on first hearing the autopilot, SET_MESSAGE_INTERVAL for what the service reads
  (retried until accepted, a few times);
* the actuator: velocity, course (plane) or yaw commands, chosen from the heartbeat, with the
  plane's lateral acceleration from the setting or the autopilot's own roll limit;
* the mission: the item the autopilot flies to (MISSION_CURRENT) and, asked for with
  MISSION_REQUEST_INT whenever it changes (retried a few times), its position: where a mission
  resumed after avoidance leads (:attr:`Commander.resume_waypoint`);
* taking control: the mode and mission item held before are remembered; with ``set_guided_mode``
  the vehicle is switched to GUIDED (PX4: OFFBOARD once setpoints have streamed for a second);
* the pilot taking over: once the vehicle has been in GUIDED during an engagement, a HEARTBEAT in
  any other mode is the pilot's (or the GCS's) choice: from then on nothing is commanded until the
  engagement ends, and the hand-back leaves the mode to the pilot (:attr:`Commander.pilot_mode`);
* setpoints, velocity ones repeated every ``setpoint_period_s`` while engaged or handing back;
* the hand-back (:mod:`daa_service.handback`);
* every COMMAND_ACK: counted by command and result, refusals logged and told to the operator.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from daa_service.actuation import (
    Actuator,
    Setpoint,
    SetpointMode,
    default_mode,
    message_interval,
    mission_request,
    param_request,
)
from daa_service.autopilots import Autopilot, Mode, autopilot_for
from daa_service.decode import CommandAck, Heartbeat, MissionWaypoint, ParamValue
from daa_service.handback import HandBack, Outcome
from daa_service.reports import MAV_SEVERITY_CRITICAL, MAV_SEVERITY_INFO, MAV_SEVERITY_WARNING
from daa_service.settings import ServiceSettings

GRAVITY_MPS2 = 9.80665
DEFAULT_PLANE_BANK_DEG = 35.0
"""Bank angle of the default plane lateral acceleration (g·tan 35° = 6.9 m/s²) when neither the
setting nor the autopilot's roll limit says otherwise."""
ROLL_LIMIT_PARAMS = {"ROLL_LIMIT_DEG": 1.0, "LIM_ROLL_CD": 0.01}
"""ArduPlane's roll limit (4.5 and later: degrees; before: centidegrees), and its scale to degrees."""
STREAMS_HZ = {
    "GLOBAL_POSITION_INT": (33, 10.0),
    "ATTITUDE": (30, 4.0),
    "VFR_HUD": (74, 4.0),
    "SCALED_PRESSURE": (29, 2.0),
    "MISSION_CURRENT": (42, 1.0),
    "ADSB_VEHICLE": (246, 10.0),
    "EXTENDED_SYS_STATE": (245, 2.0),
}
"""What the service reads, by MAVLink id and the rate it asks for."""
STREAM_RETRY_S = 3.0
STREAM_ATTEMPTS = 3
MAV_CMD_SET_MESSAGE_INTERVAL = 511
WAYPOINT_RETRY_S = 1.5
WAYPOINT_ATTEMPTS = 3
REFUSAL_REPORT_PERIOD_S = 5.0
RESULT_NAMES = {
    0: "ACCEPTED", 1: "TEMPORARILY_REJECTED", 2: "DENIED", 3: "UNSUPPORTED", 4: "FAILED", 5: "IN_PROGRESS",
    6: "CANCELLED", 7: "COMMAND_LONG_ONLY", 8: "COMMAND_INT_ONLY", 9: "UNSUPPORTED_MAV_FRAME",
}  # fmt: skip


@dataclass
class _WaypointRequest:
    sequence: int
    sent_at: float
    attempts: int = 1
    settled: bool = False


@dataclass
class _StreamRequest:
    message_id: int
    rate_hz: float
    sent_at: float
    attempts: int = 1
    settled: bool = False


class Commander:
    """Talks to the autopilot for the service; ``send(message, counter)`` puts a message on the link,
    ``status(severity, text)`` tells the operator, ``record(dict)`` writes the decision log."""

    def __init__(
        self,
        settings: ServiceSettings,
        send: Callable[[Any, str], None],
        status: Callable[[int, str], None],
        record: Callable[[dict[str, Any]], None],
        log: Any,
        counters: Counter[str],
    ) -> None:
        self.settings = settings
        self._send, self._status, self._record, self.log, self.counters = send, status, record, log, counters
        self.heartbeat: Heartbeat | None = None
        self.autopilot: Autopilot | None = None
        self.target_system: int = settings.autopilot_system_id or 1
        self.mission_item: int | None = None
        self.waypoint: MissionWaypoint | None = None
        """The autopilot's answer for the current mission item (None: not known yet)."""
        self._waypoint_request: _WaypointRequest | None = None
        self._waypoint_before: MissionWaypoint | None = None
        self.roll_limit_deg: float | None = None
        self.handback: HandBack | None = None
        self.last_setpoint: Setpoint | None = None
        self.last_setpoint_time_s = -math.inf
        self.pilot_mode: Mode | None = None
        """The mode the pilot switched to during this engagement; None: the service has control."""
        self._in_control = False
        self._guided_seen = False
        self._mode_before: Mode | None = None
        self._mission_item_before: int | None = None
        self._guided_due_s: float | None = None
        self._streams: dict[int, _StreamRequest] = {}
        self._actuator: Actuator | None = None
        self._last_refusal: tuple[tuple[int, int], float] | None = None

    # ---- what the autopilot tells ------------------------------------------------------------

    def on_heartbeat(self, heartbeat: Heartbeat, now_wall_s: float) -> None:
        first = self.heartbeat is None
        self.heartbeat = heartbeat
        self.target_system = heartbeat.system_id
        self.autopilot = autopilot_for(heartbeat)
        if self._in_control and self.pilot_mode is None:
            self._watch_for_pilot(heartbeat)
        if first:
            self._request_streams(now_wall_s)
            if heartbeat.is_fixed_wing:
                for name in ROLL_LIMIT_PARAMS:
                    self._send(param_request(self.target_system, name), "param_requests")

    def _watch_for_pilot(self, heartbeat: Heartbeat) -> None:
        """Leaving GUIDED while engaged is the pilot's (or the GCS's) doing: the service does not fight it."""
        autopilot = self.autopilot
        if autopilot is None:  # an autopilot whose modes the service does not know
            return
        if autopilot.is_guided(heartbeat.custom_mode):
            self._guided_seen = True
            return
        if not self._guided_seen:
            return  # not in GUIDED yet: the service's own switch may still be under way
        self.pilot_mode = autopilot.mode(heartbeat.custom_mode)
        self._guided_due_s = None
        self.counters["pilot_override"] += 1
        self.log.warning("pilot_override", mode=self.pilot_mode.name)
        self._record({"event": "pilot_override", "mode": self.pilot_mode.name})
        name = self.pilot_mode.name
        self._status(MAV_SEVERITY_WARNING, f"DAA: pilot took control ({name}), not commanding")

    def on_param(self, param: ParamValue) -> None:
        scale = ROLL_LIMIT_PARAMS.get(param.name)
        if scale is not None and param.value > 0:
            self.roll_limit_deg = param.value * scale
            self.log.info("roll_limit", param=param.name, degrees=round(self.roll_limit_deg, 1))

    def on_mission_item(self, sequence: int, now_wall_s: float) -> None:
        """MISSION_CURRENT: the item flown to; its position is asked for when it is a new one."""
        self.mission_item = sequence
        known = self.waypoint is not None and self.waypoint.sequence == sequence
        request = self._waypoint_request
        if not known and (request is None or request.sequence != sequence):
            self._waypoint_request = _WaypointRequest(sequence, now_wall_s)
            self._send(mission_request(self.target_system, sequence), "mission_requests")

    def on_waypoint(self, waypoint: MissionWaypoint) -> None:
        """MISSION_ITEM_INT: kept when it is the item flown to."""
        request = self._waypoint_request
        if request is not None and request.sequence == waypoint.sequence:
            request.settled = True
        if waypoint.sequence == self.mission_item:
            self.waypoint = waypoint

    @property
    def resume_waypoint(self) -> tuple[float, float] | None:
        """Latitude and longitude (deg) the vehicle flies to once handed back: the waypoint of the
        mission item held when the service took control, when the hand-back resumes the mission;
        None when it does not, or the position is not known."""
        waypoint, before, autopilot = self._waypoint_before, self._mode_before, self.autopilot
        if waypoint is None or waypoint.lat_deg is None or before is None or autopilot is None:
            return None
        if self.pilot_mode is not None or not autopilot.is_mission(before):
            return None
        return waypoint.lat_deg, waypoint.lon_deg

    def on_ack(self, ack: CommandAck, now_wall_s: float) -> None:
        result = RESULT_NAMES.get(ack.result, str(ack.result))
        self.counters[f"ack.{ack.command}.{result}"] += 1
        self.counters["command_refused" if ack.refused else "command_accepted"] += 1
        self._record({"event": "command_ack", "command": ack.command, "result": result})
        if ack.command == MAV_CMD_SET_MESSAGE_INTERVAL:
            for request in self._streams.values():  # the ACK does not say which: settle the oldest
                if not request.settled:
                    request.settled = True
                    if ack.refused:
                        self.log.warning("stream_refused", message_id=request.message_id, result=result)
                    break
        if self.handback is not None:
            for message in self.handback.on_ack(ack, now_wall_s):
                self._send(message, "handback_messages")
            self._after_handback_step()
        if ack.refused:
            self._report_refusal(ack, result, now_wall_s)

    # ---- commanding ----------------------------------------------------------------------

    @property
    def actuator(self) -> Actuator:
        """The actuator for the setpoint mode and autopilot (they follow the heartbeat and parameters)."""
        mode = self.settings.setpoint_mode
        if mode == "auto":
            mode = default_mode(self.heartbeat) if self.heartbeat is not None else SetpointMode.VELOCITY
        accel = self.plane_turn_accel_mps2
        actuator = self._actuator
        if (
            actuator is None
            or actuator.mode != mode
            or actuator.target_system != self.target_system
            or actuator.plane_turn_accel_mps2 != accel
        ):
            actuator = self._actuator = Actuator(
                SetpointMode(mode), self.target_system, self.settings.yaw_rate_deg_s, accel
            )
        return actuator

    @property
    def plane_turn_accel_mps2(self) -> float:
        """The setting, else g·tan(the autopilot's roll limit), else g·tan(35°)."""
        if self.settings.plane_turn_accel_mps2 is not None:
            return self.settings.plane_turn_accel_mps2
        bank = self.roll_limit_deg if self.roll_limit_deg is not None else DEFAULT_PLANE_BANK_DEG
        return GRAVITY_MPS2 * math.tan(math.radians(min(bank, 80.0)))

    @property
    def in_guided(self) -> bool:
        """Does the vehicle accept setpoints (its mode is GUIDED / OFFBOARD)? True when unknown."""
        hb, autopilot = self.heartbeat, self.autopilot
        return hb is None or autopilot is None or autopilot.is_guided(hb.custom_mode)

    @property
    def handing_back(self) -> bool:
        return self.handback is not None

    def take_control(self, vehicle_time_s: float) -> None:
        """Remember the mode and mission item held now; switch to GUIDED when the setting allows."""
        self._abandon_handback()
        hb, autopilot = self.heartbeat, self.autopilot
        self._mode_before = (
            autopilot.mode(hb.custom_mode) if hb is not None and autopilot is not None else None
        )
        self._mission_item_before = self.mission_item
        waypoint = self.waypoint
        known = waypoint is not None and waypoint.sequence == self.mission_item
        self._waypoint_before = waypoint if known else None
        self._guided_due_s = None
        self._in_control, self.pilot_mode = True, None
        self._guided_seen = hb is not None and autopilot is not None and autopilot.is_guided(hb.custom_mode)
        if not self.settings.set_guided_mode or autopilot is None or hb is None:
            return
        if autopilot.is_guided(hb.custom_mode):
            return
        self._guided_due_s = vehicle_time_s + autopilot.setpoints_before_guided_s

    def command(self, setpoint: Setpoint, vehicle_time_s: float, time_boot_ms: int) -> None:
        """Send ``setpoint`` (and, for a plane, its altitude when that changed)."""
        actuator = self.actuator
        guided_first = self._guided_due_s is not None and self.autopilot.setpoints_before_guided_s == 0.0
        if guided_first:  # ArduPilot: in GUIDED before the setpoint (ArduPlane answers FAILED outside it)
            self._switch_to_guided()
        self._send(actuator.command(setpoint, time_boot_ms), "setpoints")
        previous = self.last_setpoint
        altitude = actuator.altitude(setpoint, setpoint.vertical_speed_mps or 1.0)
        if altitude is not None and (previous is None or previous.altitude_m != setpoint.altitude_m):
            self._send(altitude, "altitude_setpoints")
        self.last_setpoint, self.last_setpoint_time_s = setpoint, vehicle_time_s
        if self._guided_due_s is not None and vehicle_time_s >= self._guided_due_s - 1e-9:
            self._switch_to_guided()  # PX4: OFFBOARD once setpoints have streamed

    def _switch_to_guided(self) -> None:
        self._guided_due_s = None
        autopilot = self.autopilot
        assert autopilot is not None
        self._send(autopilot.set_mode(self.target_system, autopilot.named("guided")), "mode_changes")

    def repeat_due(self, vehicle_time_s: float) -> bool:
        """Is a velocity setpoint due again (they time out in the autopilot when they stop)?"""
        return (
            self.last_setpoint is not None
            and self.last_setpoint.mode is SetpointMode.VELOCITY
            and vehicle_time_s - self.last_setpoint_time_s >= self.settings.setpoint_period_s - 1e-9
        )

    def hand_back(self, now_wall_s: float, at_once: bool = False) -> None:
        """Start giving control back (see :mod:`daa_service.handback`); ``at_once``: every step now,
        without waiting for answers (the service is stopping)."""
        self._in_control = False
        self._guided_due_s = None
        if self.pilot_mode is not None:  # the pilot flies: no mode is restored, no mission resumed
            self.counters["handback.pilot"] += 1
            self._record({"event": "handback", "outcome": "left to the pilot", "mode": self.pilot_mode.name})
            self.pilot_mode = None
            return
        fallback = (
            None if self.settings.handback_fallback_mode == "none" else self.settings.handback_fallback_mode
        )
        self.handback = HandBack(
            self.actuator, self.autopilot, self._mode_before, self._mission_item_before, fallback
        )
        messages = self.handback.at_once() if at_once else self.handback.start(now_wall_s)
        for message in messages:
            self._send(message, "handback_messages")
        self._after_handback_step()

    def poll(self, now_wall_s: float) -> None:
        """Wall-clock duties: hand-back timeouts, stream and mission item requests not yet answered."""
        if self.handback is not None:
            for message in self.handback.poll(now_wall_s):
                self._send(message, "handback_messages")
            self._after_handback_step()
        request = self._waypoint_request
        if request is not None and not request.settled and now_wall_s - request.sent_at >= WAYPOINT_RETRY_S:
            if request.attempts >= WAYPOINT_ATTEMPTS:
                request.settled = True
                self.log.warning("mission_item_unanswered", sequence=request.sequence)
            else:
                request.attempts += 1
                request.sent_at = now_wall_s
                self._send(mission_request(self.target_system, request.sequence), "mission_requests")
        for request in self._streams.values():
            if request.settled or now_wall_s - request.sent_at < STREAM_RETRY_S:
                continue
            if request.attempts >= STREAM_ATTEMPTS:
                request.settled = True
                self.log.warning("stream_unanswered", message_id=request.message_id)
                continue
            request.attempts += 1
            request.sent_at = now_wall_s
            self._send(
                message_interval(self.target_system, request.message_id, request.rate_hz), "stream_requests"
            )

    def reset(self) -> None:
        """A new vehicle session: forget the engagement and ask for the streams again."""
        self._abandon_handback()
        self.last_setpoint = None
        self._guided_due_s = None
        self._in_control, self.pilot_mode = False, None
        self._streams.clear()
        self.heartbeat = None
        self.mission_item = self.waypoint = self._waypoint_request = self._waypoint_before = None

    # ---- helpers ------------------------------------------------------------------------

    def _request_streams(self, now_wall_s: float) -> None:
        if not self.settings.request_streams:
            return
        for message_id, rate_hz in STREAMS_HZ.values():
            self._streams[message_id] = _StreamRequest(message_id, rate_hz, now_wall_s)
            self._send(message_interval(self.target_system, message_id, rate_hz), "stream_requests")

    def _after_handback_step(self) -> None:
        handback = self.handback
        if handback is None or not handback.done:
            return
        self.handback = None
        self.last_setpoint = None
        self.counters[f"handback.{handback.outcome.name.lower()}"] += 1
        self._record({"event": "handback", "outcome": str(handback.outcome), "detail": handback.detail})
        if handback.outcome in (Outcome.FAILED, Outcome.LEFT_GUIDED):
            self.log.error("handback", outcome=str(handback.outcome), detail=handback.detail)
            severity = MAV_SEVERITY_CRITICAL if handback.outcome is Outcome.FAILED else MAV_SEVERITY_WARNING
            self._status(severity, f"DAA {handback.detail}")
        else:
            self.log.info("handback", outcome=str(handback.outcome), detail=handback.detail)
            self._status(MAV_SEVERITY_INFO, f"DAA {handback.detail}")

    def _abandon_handback(self) -> None:
        if self.handback is not None:
            self.counters["handback.interrupted"] += 1
            self.handback = None

    def _report_refusal(self, ack: CommandAck, result: str, now_wall_s: float) -> None:
        what = (ack.command, ack.result)
        last = self._last_refusal
        if last is None or last[0] != what or now_wall_s - last[1] >= REFUSAL_REPORT_PERIOD_S:
            self._last_refusal = (what, now_wall_s)
            self.log.warning("command_refused", command=ack.command, result=result)
            if ack.command != MAV_CMD_SET_MESSAGE_INTERVAL:
                self._status(MAV_SEVERITY_WARNING, f"DAA: autopilot refused cmd {ack.command}: {result}")
