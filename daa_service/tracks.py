"""The traffic picture: the ownship's state and one track per intruder, in a local East-North plane.

Tracks keep the latest report of each aircraft at its time of validity. :meth:`TrackTable.project`
brings every track to the ownship's time under constant velocity and into east/north metres
relative to the ownship (WGS-84, :mod:`daa_service.geodesy`). Tracks older than ``stale_s`` are
dropped. The table holds at most ``max_tracks``; when full, a report of a new aircraft replaces
the least threatening track (largest predicted miss distance, vertically separated ones first)
if the newcomer is more threatening, and is dropped otherwise (decided at the next projection).

Work per report is done when the report arrives, so that a fix costs a fixed number of array
operations over all tracks: each report's point on the ellipsoid (for the projection,
:class:`~daa_service.geodesy.TangentPlane`) and its plausibility.

Trust (:class:`TrustRules`). Plausibility: a track's newest report is compared with its report
held at the previous projection, moved by the mean of the two reported velocities (on each
report's arrival; the newest one counts at the next projection); a miss larger than
``jump_tolerance_m`` plus what timing and manoeuvring can explain (:data:`TIME_SLACK_S` of its
speed, half :data:`MAX_TRAFFIC_ACCEL_MPS2` times the interval squared) flags the track, which
stays untrusted for ``distrust_s`` after its last jump: untrusted tracks are left out of the
projection (unless ``use_untrusted``) and evicted first. Ownship echo: a track within
``echo_distance_m`` horizontally and ``echo_vertical_m`` vertically (unknown altitude does not
contradict) of the ownship, moving within ``echo_speed_mps`` of its velocity, is the ownship's own
ADS-B out heard back (or rebroadcast); it is dropped.
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass

import numpy as np

from daa_service.core.geometry import closest_approach, heading_of
from daa_service.decode import Attitude, OwnshipFix, TrafficReport, VfrHud
from daa_service.geodesy import TangentPlane, metres_per_degree, nearby_offset, surface_ecef, wrap_lon_deg

MIN_COURSE_SPEED_MPS = 0.5
"""Below this ground speed the velocity gives no course; the heading is used instead."""
VERTICAL_PENALTY_M = 1e6
"""Added to the threat score of vertically separated tracks so that they are evicted first."""
UNTRUSTED_PENALTY_M = 2 * VERTICAL_PENALTY_M
"""Added to the threat score of untrusted tracks: they are evicted before any other."""
TIME_SLACK_S = 1.0
"""Timing error a report's position may carry: ``tslc`` is whole seconds."""
MAX_TRAFFIC_ACCEL_MPS2 = 20.0
"""Largest acceleration of traffic (2 g) that plausibility allows between two reports."""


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
    height_m: float | None = None  # above home (taken as above ground); None: not reported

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
            course = float(heading_of(fix.v_east_mps, fix.v_north_mps))
        else:
            course = heading
            if self._vfr_hud is not None and self._vfr_hud.groundspeed_mps >= MIN_COURSE_SPEED_MPS:
                speed = self._vfr_hud.groundspeed_mps
                velocity = speed * np.array([math.sin(course), math.cos(course)])
        self.state = OwnshipState(
            fix.time_s, fix.lat_deg, fix.lon_deg, fix.alt_m, velocity, fix.v_up_mps, course, fix.height_m
        )
        return self.state


@dataclass(frozen=True)
class TrustRules:
    """When a track is not believed (see the module docstring); distances m, speeds m/s, time s."""

    jump_tolerance_m: float = 150.0
    distrust_s: float = 10.0
    use_untrusted: bool = False
    echo_distance_m: float = 50.0
    echo_vertical_m: float = 100.0
    echo_speed_mps: float = 3.0


@dataclass(frozen=True)
class Projection:
    """Every track at the ownship's time, relative to the ownship (intruder minus ownship).

    ``cpa_time_s`` and ``cpa_distance_m``: the closest approach within ``cpa_horizon_s`` under
    constant velocity (:func:`~daa_service.core.geometry.closest_approach`), computed once by the
    track table for the ranking, the alerting and the decision; None when not computed."""

    keys: list[tuple[int, int]]
    position: np.ndarray  # (K, 2) m east, north
    velocity: np.ndarray  # (K, 2) m/s, absolute
    relative_velocity: np.ndarray  # (K, 2) m/s
    altitude_delta_m: np.ndarray  # (K,) intruder above ownship; NaN when unknown
    vertical_rate_delta_mps: np.ndarray  # (K,)
    age_s: np.ndarray  # (K,) ownship time minus report time
    cpa_time_s: np.ndarray | None = None  # (K,)
    cpa_distance_m: np.ndarray | None = None  # (K,)
    cpa_horizon_s: float | None = None
    range_m: np.ndarray | None = None  # (K,) horizontal range; None when not computed
    speed_mps: np.ndarray | None = None  # (K,) the intruders' ground speed; None when not computed

    def __len__(self) -> int:
        return len(self.keys)

    def horizontal_range_m(self) -> np.ndarray:
        """(K,) horizontal range now (computed once by the track table); any leading shape."""
        if self.range_m is not None:
            return self.range_m
        return np.hypot(self.position[..., 0], self.position[..., 1])

    def closest_approach(self, horizon_s: float) -> tuple[np.ndarray, np.ndarray]:
        """Time and distance of closest approach within ``horizon_s`` (computed once per horizon)."""
        if self.cpa_horizon_s == horizon_s:
            return self.cpa_time_s, self.cpa_distance_m
        return closest_approach(self.position, self.relative_velocity, horizon_s)

    def take(self, index: np.ndarray | slice) -> Projection:
        """The tracks at ``index``, in that order (a slice: views of these arrays)."""
        cpa = self.cpa_horizon_s is not None
        return Projection(
            keys=self.keys[index] if isinstance(index, slice) else [self.keys[i] for i in index.tolist()],
            position=self.position[index],
            velocity=self.velocity[index],
            relative_velocity=self.relative_velocity[index],
            altitude_delta_m=self.altitude_delta_m[index],
            vertical_rate_delta_mps=self.vertical_rate_delta_mps[index],
            age_s=self.age_s[index],
            cpa_time_s=self.cpa_time_s[index] if cpa else None,
            cpa_distance_m=self.cpa_distance_m[index] if cpa else None,
            cpa_horizon_s=self.cpa_horizon_s,
            range_m=None if self.range_m is None else self.range_m[index],
            speed_mps=None if self.speed_mps is None else self.speed_mps[index],
        )


class TrackTable:
    """At most ``max_tracks`` tracks, one per (source, id), dropped when older than ``stale_s``.

    Each track is a row of one preallocated numpy array, written when its report arrives (with its
    point on the ellipsoid and its plausibility), so projecting the whole table at every ownship
    fix is a fixed number of array operations, whatever the number of tracks. While the table is
    full, reports of new aircraft wait (at most ``max_tracks`` of them, the latest report of each)
    for the next :meth:`project`, which ranks tracks and newcomers together in one pass and keeps
    the ``max_tracks`` most threatening. When the waiting room is full too, a newcomer takes the
    place of the least threatening one waiting if it is more threatening by a rough estimate (flat
    earth from the last ownship state, :func:`_rough_score`), so that no aircraft is starved by
    others that happen to report before it.
    """

    def __init__(
        self,
        max_tracks: int = 50,
        stale_s: float = 5.0,
        horizon_s: float = 60.0,
        vertical_threshold_m: float = 300.0,
        trust: TrustRules = TrustRules(),
    ) -> None:
        self.max_tracks = max_tracks
        self.stale_s = stale_s
        self.horizon_s = horizon_s
        self.vertical_threshold_m = vertical_threshold_m
        self.trust = trust
        self.dropped: Counter[str] = Counter()
        self.flagged: Counter[str] = Counter()
        """Tracks flagged, by reason (``implausible_jump``); they stay in the table, untrusted."""
        self.newly_flagged: list[tuple[int, int]] = []
        """Keys flagged by the latest :meth:`project`."""
        self._rows = np.empty((max_tracks, _WIDTH))
        self._updated: set[tuple[int, int]] = set()  # tracks with a report since the last projection
        self._jumps: dict[tuple[int, int], float] = {}  # newest report implausible: its time
        self._latest_jump_s = -math.inf  # no held track jumped later than this
        self._keys: list[tuple[int, int]] = []
        self._row_of: dict[tuple[int, int], int] = {}
        self._waiting_rows = np.empty((max_tracks, _WIDTH))  # the newcomers' latest reports
        self._newcomers: dict[tuple[int, int], int] = {}  # newcomer -> its row of _waiting_rows
        self._rough: dict[tuple[int, int], float] = {}  # rough threat score of each newcomer
        self._least: tuple[tuple[int, int], float] | None = None  # the least threatening waiting
        self._own: OwnshipState | None = None
        self._own_scale: tuple[float, float] | None = None  # metres per degree of lon, lat there

    def __len__(self) -> int:
        return len(self._keys)

    def __contains__(self, key: tuple[int, int]) -> bool:
        return key in self._row_of

    @property
    def keys(self) -> list[tuple[int, int]]:
        return list(self._keys)

    @property
    def waiting(self) -> int:
        """Reports of new aircraft waiting for the next projection (at most ``max_tracks``)."""
        return len(self._newcomers)

    def untrusted(self, now_s: float) -> list[tuple[int, int]]:
        """Keys of the tracks not trusted at vehicle time ``now_s``."""
        jumped = now_s - self._rows[: len(self._keys), _JUMP_AT] < self.trust.distrust_s
        return [key for key, bad in zip(self._keys, jumped.tolist(), strict=True) if bad]

    def clear(self) -> None:
        self._keys.clear()
        self._row_of.clear()
        self._updated.clear()
        self._jumps.clear()
        self._latest_jump_s = -math.inf
        self._clear_newcomers()
        self._own = None

    def _clear_newcomers(self) -> None:
        self._newcomers.clear()
        self._rough.clear()
        self._least = None

    def update(self, report: TrafficReport) -> bool:
        """Take a report; False if it was dropped (older than what is held, or no room to wait)."""
        key = report.key
        row = self._row_of.get(key)
        if row is None and len(self._keys) < self.max_tracks:
            self._rows[len(self._keys), :_REPORT] = _row(report)
            _start(self._rows[len(self._keys) : len(self._keys) + 1])
            self._row_of[key] = len(self._keys)
            self._keys.append(key)
            return True
        if row is None:
            return self._wait(key, report)
        track = self._rows[row]
        if report.time_s < track[0]:
            self.dropped["out_of_order"] += 1
            return False
        if key not in self._updated:  # first since the last projection: checks start from the held one
            track[_CHECKED] = track[_CHECKED_FROM]
            self._updated.add(key)
        track[:_REPORT] = _row(report)
        if _implausible(track[_CHECKED].tolist(), report, self.trust.jump_tolerance_m):
            self._jumps[key] = report.time_s
        else:
            self._jumps.pop(key, None)
        return True

    def _wait(self, key: tuple[int, int], report: TrafficReport) -> bool:
        """A report of a new aircraft while the table is full: wait for the next projection."""
        waiting = self._newcomers.get(key)
        if waiting is not None and report.time_s < self._waiting_rows[waiting, 0]:
            self.dropped["out_of_order"] += 1
            return False
        if self._own_scale is None and self._own is not None:  # once per projection, when one waits
            self._own_scale = metres_per_degree(self._own.lat_deg)
        score = _rough_score(report, self._own, self._own_scale, self.horizon_s, self.vertical_threshold_m)
        if waiting is None and len(self._newcomers) >= self.max_tracks:
            if self._least is None:
                least = max(self._rough, key=self._rough.__getitem__)
                self._least = (least, self._rough[least])
            least, least_score = self._least
            self.dropped["table_full"] += 1  # the newcomer's report, or the one it displaces
            if score >= least_score:
                return False
            waiting = self._newcomers.pop(least)  # its row takes the newcomer's report
            del self._rough[least]
            self._least = None
        elif waiting is None:
            waiting = len(self._newcomers)
        self._newcomers[key] = waiting
        self._waiting_rows[waiting, :_REPORT] = _row(report)
        self._rough[key] = score
        if self._least is not None and (key == self._least[0] or score > self._least[1]):
            self._least = None
        return True

    def project(self, ownship: OwnshipState) -> Projection:
        """Drop stale tracks, admit newcomers by threat, project every track to the ownship."""
        now = ownship.time_s
        self._own, self._own_scale = ownship, None
        held = len(self._keys)
        rows = self._rows[:held]
        if held and now - rows[:, 0].min() > self.stale_s:  # some track is stale
            fresh = now - rows[:, 0] <= self.stale_s
            self.dropped["stale"] += int((~fresh).sum())
            self._keep(rows[fresh], [key for key, ok in zip(self._keys, fresh.tolist(), strict=True) if ok])
        self._flag_jumps()
        newcomers, arrived = self._take_newcomers(now)
        if not newcomers:
            projection = _project(list(self._keys), self._rows[: len(self._keys)], ownship, self.horizon_s)
            return self._screen(projection, ownship)
        keys = [*self._keys, *newcomers]
        rows = np.concatenate([self._rows[: len(self._keys)], arrived])
        projection = _project(keys, rows, ownship, self.horizon_s)
        scores = self._threat_scores(projection, now - rows[:, _JUMP_AT] < self.trust.distrust_s)
        keep = scores.argsort(kind="stable")[: self.max_tracks]
        keep.sort()  # the array methods: numpy's function forms add a dispatch of a microsecond each
        held = len(self._keys)
        held_kept = int(np.count_nonzero(keep < held))
        self.dropped["evicted"] += held - held_kept
        self.dropped["table_full"] += len(newcomers) - (len(keep) - held_kept)
        if held_kept == len(keep) == held:  # no newcomer admitted: the table stays, first in the projection
            return self._screen(projection.take(slice(0, held)), ownship)
        self._keep(rows[keep], [keys[i] for i in keep.tolist()])
        return self._screen(projection.take(keep), ownship)

    def _take_newcomers(self, now_s: float) -> tuple[list[tuple[int, int]], np.ndarray]:
        """The newcomers whose report is not stale and their rows, made rows of new tracks; the
        waiting room emptied."""
        if not self._newcomers:
            self._clear_newcomers()
            return [], self._waiting_rows[:0]
        waiting = self._waiting_rows[list(self._newcomers.values())]
        fresh = now_s - waiting[:, 0] <= self.stale_s
        if fresh.all():
            keys = list(self._newcomers)
        else:
            keys = [key for key, ok in zip(self._newcomers, fresh.tolist(), strict=True) if ok]
            waiting = waiting[fresh]
        self._clear_newcomers()
        return keys, _start(waiting)

    def _flag_jumps(self) -> None:
        """Flag the tracks whose newest report was implausible (:func:`_implausible`, on arrival)."""
        self._updated.clear()
        jumps, self._jumps = self._jumps, {}
        rows = [(self._row_of[key], at) for key, at in jumps.items() if key in self._row_of]
        self.newly_flagged = [self._keys[row] for row, _ in sorted(rows)]
        if not rows:
            return
        for row, at in rows:
            self._rows[row, _JUMP_AT] = at
        self._latest_jump_s = max(self._latest_jump_s, *(at for _, at in rows))
        self.flagged["implausible_jump"] += len(rows)

    def _screen(self, projection: Projection, ownship: OwnshipState) -> Projection:
        """Drop ownship echoes from the table; leave untrusted tracks out (rows align with keys)."""
        rule = self.trust
        rows = self._rows[: len(self._keys)]
        near = projection.horizontal_range_m() <= rule.echo_distance_m
        if near.any():  # the rest of the test only for tracks that near
            echo = (
                near
                & (np.hypot(*projection.relative_velocity.T) <= rule.echo_speed_mps)
                & ~(np.abs(projection.altitude_delta_m) > rule.echo_vertical_m)
            )
            if echo.any():
                self.dropped["ownship_echo"] += int(echo.sum())
                kept = np.flatnonzero(~echo)
                self._keep(rows[kept], [self._keys[i] for i in kept.tolist()])
                projection, rows = projection.take(kept), self._rows[: len(self._keys)]
        if rule.use_untrusted or not ownship.time_s - self._latest_jump_s < rule.distrust_s:
            return projection  # no track jumped within distrust_s
        trusted = ~(ownship.time_s - rows[:, _JUMP_AT] < rule.distrust_s)
        if trusted.all():
            return projection
        return projection.take(np.flatnonzero(trusted))

    def _keep(self, rows: np.ndarray, keys: list[tuple[int, int]]) -> None:
        self._rows[: len(keys)] = rows
        self._keys = keys
        self._row_of = {key: i for i, key in enumerate(keys)}

    def _threat_scores(self, projection: Projection, untrusted: np.ndarray) -> np.ndarray:
        """Predicted miss distance within the horizon; vertically separated, then untrusted, score higher."""
        _, miss = projection.closest_approach(self.horizon_s)
        apart = np.abs(projection.altitude_delta_m) > self.vertical_threshold_m  # NaN (unknown): not apart
        return miss + VERTICAL_PENALTY_M * apart + UNTRUSTED_PENALTY_M * untrusted


_FIELDS = ("time_s", "lat_deg", "lon_deg", "alt_m", "v_east_mps", "v_north_mps", "v_up_mps")
# After the report's fields, each row holds the report's point on the ellipsoid (ECEF x, y, z), the
# report the next plausibility check starts from (time, lat, lon, v_east, v_north) and the time of
# the last jump.
_ECEF = slice(len(_FIELDS), len(_FIELDS) + 3)
_REPORT = _ECEF.stop  # the columns written from a report
_CHECKED_FROM = [0, 1, 2, 4, 5]
_CHECKED = slice(_REPORT, _REPORT + len(_CHECKED_FROM))
_JUMP_AT = _CHECKED.stop
_WIDTH = _JUMP_AT + 1


def _row(r: TrafficReport) -> tuple[float, ...]:
    alt = np.nan if r.alt_m is None else r.alt_m
    return (r.time_s, r.lat_deg, r.lon_deg, alt, r.v_east_mps, r.v_north_mps, r.v_up_mps,
            *surface_ecef(r.lat_deg, r.lon_deg))  # fmt: skip


def _start(rows: np.ndarray) -> np.ndarray:
    """``rows`` (holding their first report's columns) made rows of new tracks, in place: the first
    report is where plausibility checks start; never jumped."""
    rows[:, _CHECKED] = rows[:, _CHECKED_FROM]
    rows[:, _JUMP_AT] = -np.inf
    return rows


def _implausible(start: list[float], report: TrafficReport, tolerance_m: float) -> bool:
    """Is ``report`` farther from where the report ``start`` (time, lat, lon, v_east, v_north) and
    the mean of their velocities put it than ``tolerance_m`` and what timing and manoeuvring explain?"""
    time_s, lat_deg, lon_deg, v_east, v_north = start
    interval = report.time_s - time_s
    east, north = nearby_offset(lat_deg, lon_deg, report.lat_deg, report.lon_deg)
    miss = math.hypot(
        east - 0.5 * (v_east + report.v_east_mps) * interval,
        north - 0.5 * (v_north + report.v_north_mps) * interval,
    )
    speed = max(math.hypot(v_east, v_north), math.hypot(report.v_east_mps, report.v_north_mps))
    return miss > tolerance_m + TIME_SLACK_S * speed + 0.5 * MAX_TRAFFIC_ACCEL_MPS2 * interval**2


def _rough_score(
    report: TrafficReport,
    own: OwnshipState | None,
    own_scale: tuple[float, float],
    horizon_s: float,
    vertical_threshold_m: float,
) -> float:
    """The threat score of ``_threat_scores`` on the plane tangent at the ownship (``own_scale``:
    :func:`~daa_service.geodesy.metres_per_degree` there), for ranking aircraft waiting for a
    place; 0 (first come) before any ownship state."""
    if own is None:
        return 0.0
    east = wrap_lon_deg(report.lon_deg - own.lon_deg) * own_scale[0]
    north = (report.lat_deg - own.lat_deg) * own_scale[1]
    v_east, v_north = report.v_east_mps - own.velocity[0], report.v_north_mps - own.velocity[1]
    speed2 = v_east * v_east + v_north * v_north
    t = min(max(-(east * v_east + north * v_north) / speed2, 0.0), horizon_s) if speed2 > 0 else 0.0
    miss = math.hypot(east + v_east * t, north + v_north * t)
    apart = report.alt_m is not None and abs(report.alt_m - own.alt_m) > vertical_threshold_m
    return miss + VERTICAL_PENALTY_M * apart


def _project(
    keys: list[tuple[int, int]], rows: np.ndarray, ownship: OwnshipState, horizon_s: float
) -> Projection:
    """Tracks (rows of ``_FIELDS``) at the ownship's time, relative to the ownship, with their
    closest approach within ``horizon_s``; the projection shares no memory with ``rows``."""
    age = ownship.time_s - rows[:, 0]
    position = TangentPlane(ownship.lat_deg, ownship.lon_deg).offsets(rows[:, _ECEF])
    velocity = rows[:, 4:6].copy()
    position += velocity * age[:, None]
    relative_velocity = velocity - ownship.velocity
    v_up = rows[:, 6]
    cpa_time, cpa_distance = closest_approach(position, relative_velocity, horizon_s)
    return Projection(
        keys=keys,
        position=position,
        velocity=velocity,
        relative_velocity=relative_velocity,
        altitude_delta_m=rows[:, 3] + v_up * age - ownship.alt_m,
        vertical_rate_delta_mps=v_up - ownship.v_up_mps,
        age_s=age,
        cpa_time_s=cpa_time,
        cpa_distance_m=cpa_distance,
        cpa_horizon_s=horizon_s,
        range_m=np.hypot(position[:, 0], position[:, 1]),
        speed_mps=np.hypot(velocity[:, 0], velocity[:, 1]),
    )
