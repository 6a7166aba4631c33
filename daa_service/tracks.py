"""The traffic picture: the ownship's state and one track per intruder, in a local East-North plane.

Tracks keep the latest report of each aircraft at its time of validity. :meth:`TrackTable.project`
brings every track to the ownship's time under constant velocity and into east/north metres
relative to the ownship (WGS-84, :mod:`daa_service.geodesy`). Tracks older than ``stale_s`` are
dropped. The table holds at most ``max_tracks``; when full, a report of a new aircraft replaces
the least threatening track (largest predicted miss distance, vertically separated ones first)
if the newcomer is more threatening, and is dropped otherwise.
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass

import numpy as np

from daa_service.core.geometry import closest_approach, velocity_heading_rad
from daa_service.decode import Attitude, OwnshipFix, TrafficReport, VfrHud
from daa_service.geodesy import east_north_offset

MIN_COURSE_SPEED_MPS = 0.5
"""Below this ground speed the velocity gives no course; the heading is used instead."""
VERTICAL_PENALTY_M = 1e6
"""Added to the threat score of vertically separated tracks so that they are evicted first."""


@dataclass(frozen=True, slots=True)
class OwnshipState:
    """The ownship at vehicle time ``time_s``: position, velocity (m/s, east/north/up), course."""

    time_s: float
    lat_deg: float
    lon_deg: float
    alt_m: float
    velocity: np.ndarray  # (2,) east, north
    v_up_mps: float
    course_rad: float

    @property
    def ground_speed_mps(self) -> float:
        return float(math.hypot(self.velocity[0], self.velocity[1]))


class OwnshipEstimator:
    """Ownship state from GLOBAL_POSITION_INT, with ATTITUDE and VFR_HUD as fallbacks.

    The course is the direction of the velocity; when the autopilot reports (almost) no
    velocity, the heading (GLOBAL_POSITION_INT ``hdg``, else ATTITUDE yaw, else VFR_HUD) gives
    the direction and VFR_HUD the ground speed.
    """

    def __init__(self) -> None:
        self.state: OwnshipState | None = None
        self._attitude: Attitude | None = None
        self._vfr_hud: VfrHud | None = None

    def attitude(self, attitude: Attitude) -> None:
        self._attitude = attitude

    def vfr_hud(self, vfr_hud: VfrHud) -> None:
        self._vfr_hud = vfr_hud

    def fix(self, fix: OwnshipFix) -> OwnshipState:
        velocity = np.array([fix.v_east_mps, fix.v_north_mps])
        speed = math.hypot(fix.v_east_mps, fix.v_north_mps)
        heading = fix.heading_rad
        if heading is None and self._attitude is not None:
            heading = self._attitude.yaw_rad
        if heading is None and self._vfr_hud is not None:
            heading = self._vfr_hud.heading_rad
        if speed >= MIN_COURSE_SPEED_MPS or heading is None:
            course = float(velocity_heading_rad(velocity))
        else:
            course = heading
            if self._vfr_hud is not None and self._vfr_hud.groundspeed_mps >= MIN_COURSE_SPEED_MPS:
                speed = self._vfr_hud.groundspeed_mps
                velocity = speed * np.array([math.sin(course), math.cos(course)])
        self.state = OwnshipState(
            fix.time_s, fix.lat_deg, fix.lon_deg, fix.alt_m, velocity, fix.v_up_mps, course
        )
        return self.state


@dataclass(frozen=True)
class Projection:
    """Every track at the ownship's time, relative to the ownship (intruder minus ownship)."""

    keys: list[tuple[int, int]]
    position: np.ndarray  # (K, 2) m east, north
    velocity: np.ndarray  # (K, 2) m/s, absolute
    relative_velocity: np.ndarray  # (K, 2) m/s
    altitude_delta_m: np.ndarray  # (K,) intruder above ownship; NaN when unknown
    vertical_rate_delta_mps: np.ndarray  # (K,)
    age_s: np.ndarray  # (K,) ownship time minus report time

    def __len__(self) -> int:
        return len(self.keys)


class TrackTable:
    """At most ``max_tracks`` tracks, one per (source, id), dropped when older than ``stale_s``."""

    def __init__(
        self,
        max_tracks: int = 50,
        stale_s: float = 5.0,
        horizon_s: float = 60.0,
        vertical_threshold_m: float = 300.0,
    ) -> None:
        self.max_tracks = max_tracks
        self.stale_s = stale_s
        self.horizon_s = horizon_s
        self.vertical_threshold_m = vertical_threshold_m
        self.tracks: dict[tuple[int, int], TrafficReport] = {}
        self.dropped: Counter[str] = Counter()
        self._scores: dict[tuple[int, int], float] | None = None
        self._projection: Projection | None = None
        self._ownship: OwnshipState | None = None

    def __len__(self) -> int:
        return len(self.tracks)

    def clear(self) -> None:
        self.tracks.clear()
        self._scores = self._projection = self._ownship = None

    def update(self, report: TrafficReport) -> bool:
        """Take a report; False if it was dropped (older than the track, or the table is full)."""
        key = report.key
        current = self.tracks.get(key)
        if current is not None:
            if report.time_s < current.time_s:
                self.dropped["out_of_order"] += 1
                return False
            self.tracks[key] = report
            return True
        if len(self.tracks) >= self.max_tracks and not self._make_room(report):
            self.dropped["table_full"] += 1
            return False
        self.tracks[key] = report
        return True

    def project(self, ownship: OwnshipState) -> Projection:
        """Drop stale tracks, then every track at the ownship's time relative to the ownship."""
        now = ownship.time_s
        stale = [key for key, r in self.tracks.items() if now - r.time_s > self.stale_s]
        for key in stale:
            del self.tracks[key]
        if stale:
            self.dropped["stale"] += len(stale)
        self._ownship = ownship
        self._projection = _project(list(self.tracks.values()), ownship)
        self._scores = None
        return self._projection

    def _make_room(self, report: TrafficReport) -> bool:
        """Evict the least threatening track if ``report`` is more threatening than it.

        Scores come from the latest projection (computed when first needed after it).
        """
        if self._ownship is None or self._projection is None:
            return False
        if self._scores is None:
            scores = self._threat_scores(self._projection).tolist()
            self._scores = dict(zip(self._projection.keys, scores, strict=True))
        candidates = {key: score for key, score in self._scores.items() if key in self.tracks}
        if not candidates:
            return False
        worst = max(candidates, key=candidates.__getitem__)
        newcomer = float(self._threat_scores(_project([report], self._ownship))[0])
        if newcomer >= candidates[worst]:
            return False
        del self.tracks[worst]
        del self._scores[worst]
        self._scores[report.key] = newcomer
        self.dropped["evicted"] += 1
        return True

    def _threat_scores(self, projection: Projection) -> np.ndarray:
        """Predicted miss distance within the horizon; vertically separated tracks score higher."""
        _, miss = closest_approach(projection.position, projection.relative_velocity, self.horizon_s)
        apart = np.abs(np.nan_to_num(projection.altitude_delta_m)) > self.vertical_threshold_m
        return miss + VERTICAL_PENALTY_M * apart


def _project(reports: list[TrafficReport], ownship: OwnshipState) -> Projection:
    count = len(reports)
    fields = np.array(
        [
            (r.time_s, r.lat_deg, r.lon_deg, _or_nan(r.alt_m), r.v_east_mps, r.v_north_mps, r.v_up_mps)
            for r in reports
        ],
        dtype=np.float64,
    ).reshape(count, 7)
    time_s, lat, lon, alt, v_east, v_north, v_up = fields.T
    age = ownship.time_s - time_s
    east, north = east_north_offset(ownship.lat_deg, ownship.lon_deg, lat, lon)
    velocity = np.stack([v_east, v_north], axis=-1)
    position = np.stack([east, north], axis=-1) + velocity * age[:, None]
    return Projection(
        keys=[r.key for r in reports],
        position=position,
        velocity=velocity,
        relative_velocity=velocity - ownship.velocity,
        altitude_delta_m=alt + v_up * age - ownship.alt_m,
        vertical_rate_delta_mps=v_up - ownship.v_up_mps,
        age_s=age,
    )


def _or_nan(value: float | None) -> float:
    return np.nan if value is None else value
