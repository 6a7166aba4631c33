"""Reporting: COLLISION per threat, STATUSTEXT to the operator, and the JSON-lines decision log."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import IO, Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from daa_service.actuation import Setpoint
from daa_service.alerting import Alerts, ThreatLevel
from daa_service.decision import Decision
from daa_service.tracks import OwnshipState, Projection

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
        keys = alerts.keys
        for i in (alerts.level > ThreatLevel.NONE).nonzero()[0].tolist():
            self._last_threat[keys[i]] = now_s
        if not self._last_threat:
            self._last_sent.clear()
            return []
        index = {key: i for i, key in enumerate(keys)}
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


def decision_record(
    own: OwnshipState,
    projection: Projection,
    alerts: Alerts,
    decision: Decision | None,
    setpoint: Setpoint,
    intended_course_rad: float,
) -> dict[str, Any]:
    """The decision log's record of one decision step: ownship, tracks, the policy's choice, the setpoint."""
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
        "event": "decision",
        "vehicle_time_s": own.time_s,
        "ownship": {
            "lat_deg": own.lat_deg,
            "lon_deg": own.lon_deg,
            "alt_m": own.alt_m,
            "v_east_mps": round(float(own.velocity[0]), 3),
            "v_north_mps": round(float(own.velocity[1]), 3),
            "course_deg": round(math.degrees(own.course_rad), 3),
        },
        "intended_course_deg": round(math.degrees(intended_course_rad), 3),
        "tracks": tracks,
        "setpoint": setpoint.as_dict(),
    }
    if decision is not None:
        record |= {
            "observation": [round(float(v), 6) for v in decision.observation],
            decision.outputs: [round(float(v), 6) for v in decision.scores],
            "action": decision.action,
            "heading_change_deg": round(math.degrees(decision.heading_change_rad), 3),
        }
    return record
