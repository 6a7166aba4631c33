"""When the service commands: the engagement state machine.

IDLE → AVOIDING at the first HIGH threat. AVOIDING → IDLE (RELEASE) once no threat has been HIGH
for ``hold_s`` *and* the way back is clear (the resume course and the turn onto it, over the whole
look-ahead; :mod:`daa_service.guidance`); while no threat is HIGH but the way back is not clear,
the machine is HOLDING (the service steers towards the way back through clear courses) and says
so once (RESUME_BLOCKED). A HIGH threat during HOLDING returns to AVOIDING. HOLDING ends, at the
latest, ``hold_limit_s`` after it began: HOLD_LIMIT, a release with the way back still not clear
(the service says so; a threat that then becomes HIGH engages it again), so that traffic which
never clears the way back cannot keep the vehicle off its mission indefinitely.

The release is symmetric with the engagement (HIGH), as a resolution advisory ends once the
conflict is resolved: LOW traffic does not keep the vehicle off its mission, and the resume check
keeps it from being handed back onto a course that would make a threat HIGH again. (Waiting for
every threat to be NONE held a copter in SITL's own traffic, ten aircraft within 1 km, on an
avoidance heading for over 200 s.)
"""

from __future__ import annotations

import math
from collections.abc import Callable
from enum import IntEnum, StrEnum

from daa_service.alerting import ThreatLevel


class Phase(StrEnum):
    IDLE = "idle"
    AVOIDING = "avoiding"
    HOLDING = "holding"


class EngagementEvent(IntEnum):
    ENGAGE = 1
    RELEASE = 2
    RESUME_BLOCKED = 3
    HOLD_LIMIT = 4


class Engagement:
    """Engaged from the first HIGH until no threat is HIGH for ``hold_s`` and the way back is clear
    (or ``hold_limit_s`` of holding have passed)."""

    def __init__(self, hold_s: float, hold_limit_s: float = math.inf) -> None:
        self.hold_s = hold_s
        self.hold_limit_s = hold_limit_s
        self.phase = Phase.IDLE
        self._clear_since: float | None = None
        self._holding_since: float | None = None

    @property
    def engaged(self) -> bool:
        return self.phase is not Phase.IDLE

    def reset(self) -> None:
        self.phase = Phase.IDLE
        self._clear_since = self._holding_since = None

    def update(
        self, now_s: float, worst: ThreatLevel, resume_clear: Callable[[], bool] = lambda: True
    ) -> EngagementEvent | None:
        """``worst``: the highest threat level now; ``resume_clear()``: is the resume course free of
        conflict over the look-ahead (asked only when the level alone would release)."""
        if self.phase is Phase.IDLE:
            if worst == ThreatLevel.HIGH:
                self.phase = Phase.AVOIDING
                self._clear_since = None
                return EngagementEvent.ENGAGE
            return None
        if worst == ThreatLevel.HIGH:
            self._clear_since = None
            self.phase = Phase.AVOIDING
            return None
        if self._clear_since is None:
            self._clear_since = now_s
        if now_s - self._clear_since < self.hold_s:
            return None
        if resume_clear():
            self.reset()
            return EngagementEvent.RELEASE
        if self.phase is Phase.AVOIDING:
            self.phase = Phase.HOLDING
            self._holding_since = now_s
            return EngagementEvent.RESUME_BLOCKED
        if now_s - self._holding_since >= self.hold_limit_s:
            self.reset()
            return EngagementEvent.HOLD_LIMIT
        return None
