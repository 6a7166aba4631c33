"""When to act: conflict detection (a small strategy) and alerting composed on top of it.

As in DAIDALUS, detection answers one question for relative states — time and distance of the
closest approach under constant velocity, and whether the aircraft are vertically close enough
to matter to a 2-D policy — and alerting turns detections into NONE / LOW / HIGH with
thresholds and hysteresis: a level rises at once and falls only after the lower level has held
for ``hold_s``; a level already held is supported within its threshold's keep limit, which may
be wider than the limit that raises it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import IntEnum

import numpy as np

from daa_service.tracks import Projection


class ThreatLevel(IntEnum):
    """Values are MAV_COLLISION_THREAT_LEVEL."""

    NONE = 0
    LOW = 1
    HIGH = 2


_LEVELS = tuple(ThreatLevel)  # by value: a tuple lookup costs a tenth of the enum's call


@dataclass(frozen=True)
class Detection:
    """Per track: closest approach within the horizon, vertical separation at it, relevance."""

    time_s: np.ndarray  # (K,) time to closest approach, 0 when the range is opening
    distance_m: np.ndarray  # (K,) horizontal miss distance
    range_m: np.ndarray  # (K,) horizontal range now
    vertical_m: np.ndarray  # (K,) |altitude difference| at closest approach; NaN unknown
    vertically_close: np.ndarray  # (K,) bool; unknown altitude counts as close


@dataclass(frozen=True)
class CpaDetector:
    """Closest point of approach under constant velocity, with a vertical filter."""

    horizon_s: float = 60.0
    vertical_threshold_m: float = 300.0

    def detect(self, projection: Projection) -> Detection:
        t, d = projection.closest_approach(self.horizon_s)
        vertical_now = projection.altitude_delta_m
        vertical_cpa = vertical_now + projection.vertical_rate_delta_mps * t
        at_cpa = np.abs(vertical_cpa)
        closest = np.minimum(np.abs(vertical_now), at_cpa)
        close = ~(closest > self.vertical_threshold_m)  # NaN (unknown) counts as close
        return Detection(t, d, projection.horizontal_range_m(), at_cpa, close)


@dataclass(frozen=True)
class Threshold:
    """The limits of a level (see :meth:`StackedThresholds.levels`)."""

    time_s: float
    distance_m: float  # horizontal miss distance at the closest approach
    vertical_m: float = math.inf  # altitude difference at the closest approach
    range_m: float | None = None  # range now that counts as soon (the distance modifier); default distance_m
    keep_vertical_m: float | None = None  # vertical limit once the level is held; default vertical_m

    @property
    def modifier_m(self) -> float:
        return self.distance_m if self.range_m is None else self.range_m

    @property
    def kept_vertical_m(self) -> float:
        return self.vertical_m if self.keep_vertical_m is None else self.keep_vertical_m


@dataclass(frozen=True)
class Alerts:
    """Threat level and closest approach of every track, in the projection's order."""

    keys: list[tuple[int, int]]
    level: np.ndarray  # (K,) ThreatLevel values
    time_s: np.ndarray  # (K,)
    distance_m: np.ndarray  # (K,)
    vertical_m: np.ndarray  # (K,) at closest approach; NaN when unknown
    vertically_close: np.ndarray  # (K,) bool
    worst: ThreatLevel  # the highest level, NONE without tracks

    def __len__(self) -> int:
        return len(self.keys)


class StackedThresholds:
    """Levels and their thresholds as arrays along a leading axis, so that each test is one
    operation for every level at once."""

    def __init__(self, thresholds: tuple[tuple[ThreatLevel, Threshold], ...]) -> None:
        limits = [limit for _, limit in thresholds]
        self._level = np.array([int(level) for level, _ in thresholds], dtype=np.int64)
        self._limits = np.array(
            [
                [limit.time_s, limit.modifier_m, limit.distance_m, limit.vertical_m, limit.kept_vertical_m]
                for limit in limits
            ]
        ).T.copy()  # (5, L): rows time, modifier, distance, vertical, kept vertical
        self._vertical = any(limit.vertical_m < math.inf for limit in limits)  # else every altitude is within
        self._keeps = any(limit.kept_vertical_m > limit.vertical_m for limit in limits)
        self._shaped: dict[int, tuple[np.ndarray, ...]] = {}

    def levels(self, detection: Detection, held: np.ndarray | None = None) -> np.ndarray:
        """The highest level whose threshold each detection (any shape) is within, vertically close only.

        Within a threshold: the closest approach within its distance and its vertical limit (an
        unknown altitude is within), and either within its time or the intruder already within its
        range (``modifier_m``: a slow overtaking intruder comes close long before the time limit;
        DO-365's modified tau has the same distance modifier). A level ``held`` already (the
        detections' shape) is within its threshold up to the keep limit, a hysteresis band: for
        ``nmac`` a threat raised when it will pass within 45.7 m vertically stays while within 61 m.
        """
        ndim = np.ndim(detection.time_s)
        if not len(self._level):
            return np.zeros(np.shape(detection.time_s), dtype=np.int64)  # NONE
        shaped = self._shaped.get(ndim)
        if shaped is None:  # (L, 1, ...): broadcast against the detections
            shape = (-1,) + (1,) * ndim
            shaped = tuple(row.reshape(shape) for row in (self._level, *self._limits))
            self._shaped[ndim] = shaped
        level, time_s, modifier_m, distance_m, vertical_m, kept_vertical_m = shaped
        hit = (detection.time_s <= time_s) | (detection.range_m <= modifier_m)
        hit &= detection.distance_m <= distance_m
        hit &= detection.vertically_close
        if held is not None and self._keeps:
            vertical_m = np.where(held >= level, kept_vertical_m, vertical_m)
        if self._vertical:
            hit &= ~(detection.vertical_m > vertical_m)
        return (hit * level).max(axis=0)


class Alerter:
    """Threat level per track with hysteresis; ``update`` once per ownship state."""

    def __init__(self, detector: CpaDetector, low: Threshold, high: Threshold, hold_s: float) -> None:
        self.detector = detector
        self.thresholds = ((ThreatLevel.LOW, low), (ThreatLevel.HIGH, high))
        self._stacked = StackedThresholds(self.thresholds)
        self.hold_s = hold_s
        self._keys: list[tuple[int, int]] = []
        self._level = np.zeros(0, dtype=np.int64)
        self._since = np.zeros(0)  # last time each track's current level was supported

    def reset(self) -> None:
        self._keys = []
        self._level = np.zeros(0, dtype=np.int64)
        self._since = np.zeros(0)

    def raw_levels(self, detection: Detection) -> np.ndarray:
        """Levels (K,) without hysteresis."""
        return self._stacked.levels(detection)

    def update(self, now_s: float, projection: Projection) -> Alerts:
        """A level rises at once; it is kept within its keep limit, and falls once the lower level
        has held for ``hold_s``."""
        detection = self.detector.detect(projection)
        keys = projection.keys
        held, since = self._previous(keys, now_s)
        raw = self._stacked.levels(detection, held)
        change = (raw >= held) | (now_s - since >= self.hold_s)
        level = np.where(change, raw, held)
        self._keys, self._level, self._since = keys, level, np.where(change, now_s, since)
        return Alerts(
            keys,
            level,
            detection.time_s,
            detection.distance_m,
            detection.vertical_m,
            detection.vertically_close,
            _LEVELS[level.max()] if len(keys) else ThreatLevel.NONE,
        )

    def _previous(self, keys: list[tuple[int, int]], now_s: float) -> tuple[np.ndarray, np.ndarray]:
        """Held level and its time for each key (NONE, now for tracks not seen before)."""
        if keys == self._keys:
            return self._level, self._since
        row_of = {key: i for i, key in enumerate(self._keys)}
        rows = np.array([row_of.get(key, -1) for key in keys], dtype=np.int64)
        known = rows >= 0
        if not len(self._keys):
            return np.zeros(len(keys), dtype=np.int64), np.full(len(keys), now_s)
        held = np.where(known, self._level[rows], 0)
        since = np.where(known, self._since[rows], now_s)
        return held, since
