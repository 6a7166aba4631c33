"""Giving control back after avoidance: cancel the override, restore the mode held before, resume the mission.

Steps, each sent once and followed by the autopilot's COMMAND_ACK (or a timeout):

1. Course commands (planes): MAV_CMD_GUIDED_CHANGE_HEADING with HEADING_TYPE_DEFAULT. If the
   vehicle was in GUIDED before, its answer decides: accepted, control is back; refused
   (ArduPlane 4.5.7 answers DENIED) or unanswered, the fallback below. If the vehicle was in
   another mode before, the mode change of step 2 is sent with the cancel, without waiting for
   its answer: leaving GUIDED frees the override whatever the cancel's answer, and waiting would
   add a round trip (or the whole timeout, when that answer is lost) to the hand-back. (Its
   answer cannot be told from that of a course command sent just before: COMMAND_ACK names the
   command, not the message.)
2. The mode held before engaging is restored (MAV_CMD_DO_SET_MODE); when that is the mission
   mode (AUTO), MISSION_SET_CURRENT first names the item the vehicle was flying to, so the
   mission resumes there (ICAROUS's pattern). A vehicle that was already in GUIDED, whose
   override cannot be cancelled, is put in ``fallback`` (LOITER by default), a stated safe state,
   rather than left on the last setpoint (a copter brakes to a hover when setpoints stop).
3. A refused or unanswered mode change is retried up to ``attempts`` times; then the hand-back
   fails, loudly.

Velocity setpoints keep streaming (the service does it) until the hand-back is done, so a
copter never brakes because they stopped.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import StrEnum
from typing import Any

from daa_service.actuation import MAV_CMD_GUIDED_CHANGE_HEADING, Actuator
from daa_service.autopilots import Autopilot, Mode
from daa_service.autopilots.base import MAV_CMD_DO_SET_MODE
from daa_service.decode import CommandAck

ACK_TIMEOUT_S = 1.5
MODE_ATTEMPTS = 3


class Outcome(StrEnum):
    CANCELLED = "override cancelled"
    MODE_RESTORED = "mode restored"
    FALLBACK = "fallback mode"
    LEFT_GUIDED = "left in guided"
    FAILED = "hand-back failed"


@dataclass
class HandBack:
    """One hand-back; ``start``, then ``on_ack`` and ``poll`` return the messages to send."""

    actuator: Actuator
    autopilot: Autopilot | None
    mode_before: Mode | None
    mission_item: int | None
    fallback: str | None = "loiter"
    outcome: Outcome | None = None
    detail: str = ""
    _waiting_for: int | None = None
    _sent_at: float = 0.0
    _target: Mode | None = None
    _attempts: int = 0
    _log: list[str] = field(default_factory=list)

    @property
    def done(self) -> bool:
        return self.outcome is not None

    def start(self, now_s: float) -> list[Any]:
        cancel = self.actuator.cancel()
        if cancel is None:
            return self._restore_mode(now_s)
        if self._mode_to_restore() is not None:
            return [cancel, *self._restore_mode(now_s)]
        self._waiting_for, self._sent_at = MAV_CMD_GUIDED_CHANGE_HEADING, now_s
        return [cancel]

    def at_once(self) -> list[Any]:
        """Every step without waiting for answers (the service is stopping): cancel, then the mode before."""
        messages = [cancel] if (cancel := self.actuator.cancel()) is not None else []
        target = self._mode_to_restore()
        if target is not None:
            self._target = target
            messages += self._send_mode(0.0)
        self._finish(Outcome.MODE_RESTORED if target is not None else Outcome.CANCELLED)
        return messages

    def on_ack(self, ack: CommandAck, now_s: float) -> list[Any]:
        if self.done or ack.command != self._waiting_for:
            return []
        if ack.result == 5:  # IN_PROGRESS: a final answer follows
            return []
        accepted = not ack.refused
        self._waiting_for = None
        if ack.command == MAV_CMD_GUIDED_CHANGE_HEADING:
            self._log.append(f"cancel {'accepted' if accepted else f'refused ({ack.result})'}")
            if accepted:
                self._finish(Outcome.CANCELLED)
                return []
            return self._restore_mode(now_s)
        if accepted:
            self._finish(Outcome.MODE_RESTORED if self._target == self.mode_before else Outcome.FALLBACK)
            return []
        self._log.append(f"{self._target.name if self._target else 'mode'} refused ({ack.result})")
        return self._retry(now_s)

    def poll(self, now_s: float) -> list[Any]:
        """Timeouts: an unanswered cancel counts as refused; an unanswered mode change is retried."""
        if self.done or self._waiting_for is None or now_s - self._sent_at < ACK_TIMEOUT_S:
            return []
        waited, self._waiting_for = self._waiting_for, None
        self._log.append(f"no answer to command {waited}")
        if waited == MAV_CMD_GUIDED_CHANGE_HEADING:
            return self._restore_mode(now_s)
        return self._retry(now_s)

    def _mode_to_restore(self) -> Mode | None:
        if self.autopilot is None:
            return None
        before = self.mode_before
        if before is not None and not self.autopilot.is_guided(before.custom_mode):
            return before
        return None

    def _restore_mode(self, now_s: float) -> list[Any]:
        target = self._mode_to_restore()
        if target is None and self.autopilot is not None and self.fallback is not None:
            target = self.autopilot.named(self.fallback)
        if target is None:
            self._finish(Outcome.LEFT_GUIDED)
            return []
        self._target = target
        return self._send_mode(now_s)

    def _send_mode(self, now_s: float) -> list[Any]:
        assert self.autopilot is not None and self._target is not None
        self._attempts += 1
        self._waiting_for, self._sent_at = MAV_CMD_DO_SET_MODE, now_s
        target_system = self.actuator.target_system
        messages = []
        if self.autopilot.is_mission(self._target) and self.mission_item is not None:
            messages.append(self.autopilot.mission_set_current(target_system, self.mission_item))
        messages.append(self.autopilot.set_mode(target_system, self._target))
        return messages

    def _retry(self, now_s: float) -> list[Any]:
        if self._attempts >= MODE_ATTEMPTS:
            self._finish(Outcome.FAILED)
            return []
        return self._send_mode(now_s)

    def _finish(self, outcome: Outcome) -> None:
        self.outcome = outcome
        target = f" {self._target.name}" if self._target is not None and outcome != Outcome.CANCELLED else ""
        steps = "; ".join(self._log)
        self.detail = f"{outcome}{target}" + (f" ({steps})" if steps else "")
