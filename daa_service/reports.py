"""Reporting: COLLISION per threat, STATUSTEXT to the operator, and the JSON-lines decision log."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import IO, Any

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from daa_service.alerting import Alerts, ThreatLevel

MAV_COLLISION_ACTION_MOVE_HORIZONTALLY = 3
MAV_SEVERITY_CRITICAL = 2
MAV_SEVERITY_WARNING = 4
MAV_SEVERITY_INFO = 6
STATUSTEXT_MAX = 50


def statustext(severity: int, text: str) -> Any:
    return mavlink2.MAVLink_statustext_message(severity, text[:STATUSTEXT_MAX].encode("ascii", "replace"))


class CollisionReporter:
    """COLLISION once per ``period_s`` per threat (level above NONE), and for ``linger_s`` after it clears."""

    def __init__(self, period_s: float = 1.0, linger_s: float = 5.0) -> None:
        self.period_s = period_s
        self.linger_s = linger_s
        self._last_sent: dict[tuple[int, int], float] = {}
        self._last_threat: dict[tuple[int, int], float] = {}

    def reset(self) -> None:
        self._last_sent.clear()
        self._last_threat.clear()

    def due(self, now_s: float, alerts: Alerts) -> list[Any]:
        """The reports to send now; tracks that are gone are forgotten."""
        index = {key: i for i, key in enumerate(alerts.keys)}
        for i in np.flatnonzero(alerts.level > ThreatLevel.NONE):
            self._last_threat[alerts.keys[i]] = now_s
        self._last_threat = {
            key: at for key, at in self._last_threat.items() if key in index and now_s - at <= self.linger_s
        }
        messages = []
        for key in self._last_threat:
            if now_s - self._last_sent.get(key, -math.inf) >= self.period_s:
                self._last_sent[key] = now_s
                messages.append(collision(key, alerts, index[key]))
        self._last_sent = {key: at for key, at in self._last_sent.items() if key in self._last_threat}
        return messages


def collision(key: tuple[int, int], alerts: Alerts, i: int) -> Any:
    source, ident = key
    vertical = float(alerts.vertical_m[i])
    return mavlink2.MAVLink_collision_message(
        source,
        ident,
        MAV_COLLISION_ACTION_MOVE_HORIZONTALLY,
        int(alerts.level[i]),
        float(alerts.time_s[i]),
        vertical if math.isfinite(vertical) else 0.0,  # unknown altitude
        float(alerts.distance_m[i]),
    )


class DecisionLog:
    """One JSON object per line per decision; ``path`` None writes nothing."""

    def __init__(self, path: Path | None) -> None:
        self._file: IO[str] | None = None
        if path is not None:
            path.parent.mkdir(parents=True, exist_ok=True)
            self._file = path.open("a", buffering=1)

    @property
    def enabled(self) -> bool:
        return self._file is not None

    def write(self, record: dict[str, Any]) -> None:
        if self._file is not None:
            self._file.write(json.dumps(record, separators=(",", ":")) + "\n")

    def close(self) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None
