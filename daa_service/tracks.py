"""The traffic picture: the ownship's state and one track per intruder, in a local East-North plane.

Tracks keep the latest report of each aircraft at its time of validity. :meth:`TrackTable.project`
brings every track to the ownship's time under constant velocity and into east/north metres
relative to the ownship (WGS-84, :mod:`daa_service.geodesy`). Tracks older than ``stale_s`` are
dropped. The table holds at most ``max_tracks``; when full, a report of a new aircraft replaces
the least threatening track (largest predicted miss distance, vertically separated ones first)
if the newcomer is more threatening, and is dropped otherwise (decided at the next projection).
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

    def take(self, index: np.ndarray) -> Projection:
        """The tracks at ``index``, in that order."""
        return Projection(
            keys=[self.keys[i] for i in index.tolist()],
            position=self.position[index],
            velocity=self.velocity[index],
            relative_velocity=self.relative_velocity[index],
            altitude_delta_m=self.altitude_delta_m[index],
            vertical_rate_delta_mps=self.vertical_rate_delta_mps[index],
            age_s=self.age_s[index],
        )


class TrackTable:
    """At most ``max_tracks`` tracks, one per (source, id), dropped when older than ``stale_s``.

    While the table is full, reports of new aircraft wait (at most ``max_tracks`` of them, the
    latest report of each) for the next :meth:`project`, which ranks tracks and newcomers
    together in one pass and keeps the ``max_tracks`` most threatening.
    """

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
        self._newcomers: dict[tuple[int, int], TrafficReport] = {}

    def __len__(self) -> int:
        return len(self.tracks)

    def clear(self) -> None:
        self.tracks.clear()
        self._newcomers.clear()

    def update(self, report: TrafficReport) -> bool:
        """Take a report; False if it was dropped (older than what is held, or no room to wait)."""
        key = report.key
        held = self.tracks if key in self.tracks or len(self.tracks) < self.max_tracks else self._newcomers
        current = held.get(key)
        if current is not None and report.time_s < current.time_s:
            self.dropped["out_of_order"] += 1
            return False
        if current is None and held is self._newcomers and len(held) >= self.max_tracks:
            self.dropped["table_full"] += 1
            return False
        held[key] = report
        return True

    def project(self, ownship: OwnshipState) -> Projection:
        """Drop stale tracks, admit newcomers by threat, project every track to the ownship."""
        now = ownship.time_s
        for table in (self.tracks, self._newcomers):
            stale = [key for key, r in table.items() if now - r.time_s > self.stale_s]
            for key in stale:
                del table[key]
            if table is self.tracks and stale:
                self.dropped["stale"] += len(stale)
        if not self._newcomers:
            return _project(list(self.tracks.values()), ownship)
        reports = [*self.tracks.values(), *self._newcomers.values()]
        projection = _project(reports, ownship)
        keep = np.sort(np.argsort(self._threat_scores(projection), kind="stable")[: self.max_tracks])
        kept = np.zeros(len(reports), dtype=bool)
        kept[keep] = True
        old = len(self.tracks)
        self.dropped["evicted"] += int((~kept[:old]).sum())
        self.dropped["table_full"] += int((~kept[old:]).sum())
        self.tracks = {reports[i].key: reports[i] for i in keep.tolist()}
        self._newcomers.clear()
        return projection.take(keep)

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
