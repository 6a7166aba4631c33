"""The policy's observation: one definition, used by the simulator to train and by the service to fly.

An observation spec is data (a pydantic model) so that a policy file can record the spec it was
trained with. Both specs build their vector from a :class:`TrafficPicture`, a batch of encounters
in SI units; the service builds a picture of one encounter from its live tracks.

Three specs exist:

``relative_position`` (the paper's)
    For each of ``max_intruders`` slots: ``(x_rel, y_rel) / position_scale_m``, intruder minus
    ownship, x east and y north. Slots take the present intruders nearest first; when fewer are
    present than slots, the remaining slots repeat the last (farthest) intruder chosen, so the
    policy sees the same aircraft twice rather than an invented one. With no intruder at all every
    slot holds ``(1, 1)``: an aircraft ``position_scale_m`` east and north (a picture without
    traffic is never flown by the service, which only engages on a threat).

``relative_state`` (the general policy's)
    For each of ``max_intruders`` slots, in the ownship's heading frame (``right``, ``forward``):
    relative position / ``position_scale_m``, relative velocity / ``velocity_scale_mps``, and a
    presence flag (1 present, 0 padding; padding slots are all zeros). Slots take the most
    threatening intruders first: smallest predicted range within ``horizon_s`` under constant
    velocity, then nearest. A final element gives the ownship's heading offset from its intended
    course, wrapped to [-180°, 180°) and divided by 180°; with ``ownship_speed`` set, one more:
    the ownship's ground speed / ``velocity_scale_mps`` (how far a turn swings the relative
    velocity depends on it). With ``bands`` set (:class:`HeadingBands`), then one element per
    candidate heading, as DAIDALUS draws its heading bands: the smallest predicted range to any
    present intruder within ``horizon_s`` if the ownship flew that heading at its speed, capped at
    ``bands.range_cap_m`` and divided by it. The candidates are the current heading plus each of
    ``bands.offsets_deg``, then (``bands.course``) the intended course.

``volume_state`` (the 3-D policies')
    The relative state with heights and vertical speeds, in units of the protected volume, with
    bands over headings and vertical speeds (:class:`VolumeStateSpec`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property, lru_cache
from typing import Annotated, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from daa_service.core.geometry import (
    MANY_INTRUDERS,
    beyond_reach,
    closest_approach,
    heading_of,
    nearest_approach_xy,
    nearest_miss_xy,
    rotate_clockwise,
    velocity_heading_rad,
    wrap_angle,
    wrap_angle_rad,
)
from daa_service.core.separation import min_normalised_separation

OBSERVATION_CODE_VERSION = 1
"""Bumped whenever the code below changes what a spec computes; policy files record it."""


def fill_level_flight(states) -> None:
    """Give a frozen dataclass of encounter states (``present`` (N, K), ``own_vertical`` (N, 2),
    ``intruder_vertical`` (N, K, 2), [z, ż]) level flight at height 0 where it left them out."""
    n, k = states.present.shape
    if states.own_vertical is None:
        object.__setattr__(states, "own_vertical", np.zeros((n, 2)))
    if states.intruder_vertical is None:
        object.__setattr__(states, "intruder_vertical", np.zeros((n, k, 2)))


@dataclass(frozen=True)
class TrafficPicture:
    """A batch of ``N`` encounters with up to ``K`` intruders each, SI units, x east, y north, z up.

    The vertical arrays may be left out: everyone level at one height.
    """

    own_position: np.ndarray  # (N, 2) m
    own_velocity: np.ndarray  # (N, 2) m/s
    intended_course_rad: np.ndarray  # (N,) clockwise from north
    intruder_position: np.ndarray  # (N, K, 2) m
    intruder_velocity: np.ndarray  # (N, K, 2) m/s
    present: np.ndarray  # (N, K) bool
    own_vertical: np.ndarray | None = None  # (N, 2) [z m, ż m/s]
    intruder_vertical: np.ndarray | None = None  # (N, K, 2) [z m, ż m/s]
    intended_z: np.ndarray | None = None  # (N,) the ownship's intended height, m

    def __post_init__(self) -> None:
        n = len(self.present)
        if self.present.shape[1] == 0:  # no intruders: one absent one, so every spec sees K >= 1
            object.__setattr__(self, "intruder_position", np.zeros((n, 1, 2)))
            object.__setattr__(self, "intruder_velocity", np.zeros((n, 1, 2)))
            object.__setattr__(self, "present", np.zeros((n, 1), dtype=bool))
        if self.intruder_vertical is not None and self.intruder_vertical.shape[1] == 0:
            object.__setattr__(self, "intruder_vertical", np.zeros((n, 1, 2)))
        fill_level_flight(self)
        if self.intended_z is None:
            object.__setattr__(self, "intended_z", self.own_vertical[:, 0].copy())

    def take(self, rows: np.ndarray | slice) -> TrafficPicture:
        """The encounters ``rows`` of this picture."""
        return TrafficPicture(
            self.own_position[rows],
            self.own_velocity[rows],
            self.intended_course_rad[rows],
            self.intruder_position[rows],
            self.intruder_velocity[rows],
            self.present[rows],
            self.own_vertical[rows],
            self.intruder_vertical[rows],
            self.intended_z[rows],
        )

    @classmethod
    def single(
        cls,
        own_position: np.ndarray,
        own_velocity: np.ndarray,
        intruder_position: np.ndarray,
        intruder_velocity: np.ndarray,
        intended_course_rad: float | None = None,
    ) -> TrafficPicture:
        """One encounter (N = 1) with every given intruder present."""
        own_velocity = np.asarray(own_velocity, dtype=np.float64).reshape(1, 2)
        positions = np.asarray(intruder_position, dtype=np.float64).reshape(1, -1, 2)
        if intended_course_rad is None:
            intended_course_rad = float(velocity_heading_rad(own_velocity)[0])
        return cls(
            own_position=np.asarray(own_position, dtype=np.float64).reshape(1, 2),
            own_velocity=own_velocity,
            intended_course_rad=np.array([intended_course_rad], dtype=np.float64),
            intruder_position=positions,
            intruder_velocity=np.asarray(intruder_velocity, dtype=np.float64).reshape(1, -1, 2),
            present=np.ones(positions.shape[:2], dtype=bool),
        )


@dataclass(frozen=True, slots=True)
class Encounter:
    """One encounter seen from the ownship (the service's picture): intruder positions relative to
    it, everyone's velocity absolute; the vertical arrays as in :class:`TrafficPicture`, or left out.
    Every spec builds its vector of it (``build_encounter``) exactly as of the batch of one,
    :meth:`picture`."""

    own_velocity: np.ndarray  # (2,) m/s
    intended_course_rad: float
    intruder_position: np.ndarray  # (K, 2) m, intruder minus ownship
    intruder_velocity: np.ndarray  # (K, 2) m/s
    own_vertical: np.ndarray | None = None  # (2,) [z m, ż m/s]
    intruder_vertical: np.ndarray | None = None  # (K, 2) [z m, ż m/s]
    intended_z: float | None = None  # m
    cpa_distance_m: np.ndarray | None = None
    """(K,) when known: :func:`~daa_service.core.geometry.closest_approach` distances of the
    intruders relative to the ownship within ``cpa_horizon_s`` (the track table's, computed once)."""
    cpa_horizon_s: float | None = None
    range_m: np.ndarray | None = None
    """(K,) when known: the intruders' horizontal range, ``hypot`` of their positions."""
    intruder_speed_mps: np.ndarray | None = None
    """(K,) when known: the intruders' ground speed, ``hypot`` of their velocities."""

    def picture(self) -> TrafficPicture:
        """The encounter as a batch of one (N = 1), every intruder present, the ownship at the origin."""
        k = len(self.intruder_position)
        vertical = self.intruder_vertical
        return TrafficPicture(
            own_position=np.zeros((1, 2)),
            own_velocity=self.own_velocity.reshape(1, 2),
            intended_course_rad=np.array([self.intended_course_rad], dtype=np.float64),
            intruder_position=self.intruder_position.reshape(1, k, 2),
            intruder_velocity=self.intruder_velocity.reshape(1, k, 2),
            present=np.ones((1, k), dtype=bool),
            own_vertical=None if self.own_vertical is None else self.own_vertical.reshape(1, 2),
            intruder_vertical=None if vertical is None else vertical.reshape(1, k, 2),
            intended_z=None if self.intended_z is None else np.array([self.intended_z], dtype=np.float64),
        )

    def closest_approach_m(self, horizon_s: float) -> np.ndarray:
        """(K,) distance of each intruder's closest approach within ``horizon_s`` (the given one when
        it is for that horizon)."""
        if self.cpa_horizon_s == horizon_s:
            return self.cpa_distance_m
        rel_vel = self.intruder_velocity - self.own_velocity
        return closest_approach(self.intruder_position, rel_vel, horizon_s=horizon_s)[1]

    def within_reach(self, distance_m: float, own_speed_mps: float, horizon_s: float) -> np.ndarray:
        """(K,) the intruders that some heading flown at ``own_speed_mps`` may bring within
        ``distance_m`` over ``horizon_s`` (the others are :func:`beyond_reach`)."""
        position, velocity = self.intruder_position, self.intruder_velocity
        range_m = np.hypot(position[:, 0], position[:, 1]) if self.range_m is None else self.range_m
        speed = self.intruder_speed_mps
        if speed is None:
            speed = np.hypot(velocity[:, 0], velocity[:, 1])
        return ~beyond_reach(range_m, speed, own_speed_mps, horizon_s, distance_m)


class _SpecBase(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")

    code_version: int = Field(
        default=OBSERVATION_CODE_VERSION,
        description="Version of the observation code the spec was built with.",
    )
    max_intruders: int = Field(default=1, ge=1, le=16, description="Intruder slots in the vector.")
    position_scale_m: float = Field(default=1000.0, gt=0, description="Metres per unit.")

    def build_encounter(self, encounter: Encounter) -> np.ndarray:
        """The (size,) vector of one encounter: ``build`` of it as a batch of one."""
        return self.build(encounter.picture())[0]


class RelativePositionSpec(_SpecBase):
    """The paper's observation: relative positions, nearest intruder first."""

    kind: Literal["relative_position"] = "relative_position"

    @property
    def size(self) -> int:
        return 2 * self.max_intruders

    def build(self, picture: TrafficPicture) -> np.ndarray:
        relative = picture.intruder_position - picture.own_position[:, None, :]
        key = np.where(picture.present, np.hypot(relative[..., 0], relative[..., 1]), np.inf)
        chosen, filled = _slot_indices(key, self.max_intruders)
        count = filled.sum(axis=1)
        # Slots past the last present intruder repeat it.
        slot = np.minimum(np.arange(self.max_intruders)[None, :], np.maximum(count - 1, 0)[:, None])
        picked = np.take_along_axis(chosen, slot, axis=1)
        values = np.take_along_axis(relative, picked[..., None], axis=1) / self.position_scale_m
        values[count == 0] = 1.0
        return values.reshape(len(values), -1).astype(np.float32)


class HeadingBands(BaseModel):
    """Predicted-miss features of candidate headings (see ``relative_state`` above)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    offsets_deg: tuple[float, ...] = Field(
        default=tuple(float(d) for d in range(-90, 91, 5)),
        min_length=1,
        description="Candidate headings relative to the current one, degrees clockwise.",
    )
    course: bool = Field(default=True, description="Also the intended course as a candidate.")
    range_cap_m: float = Field(default=500.0, gt=0, description="Predicted ranges are capped here, metres.")

    @property
    def size(self) -> int:
        return len(self.offsets_deg) + int(self.course)

    def build(self, picture: TrafficPicture, horizon_s: float) -> np.ndarray:
        """The (N, size) band values of ``picture``."""
        heading = velocity_heading_rad(picture.own_velocity)
        v_east, v_north = self._candidates(picture.own_velocity, picture.intended_course_rad, heading)
        rel = picture.intruder_position - picture.own_position[:, None, :]
        velocity, present = picture.intruder_velocity, picture.present
        if present.shape[1] >= MANY_INTRUDERS:  # leave out those that no candidate brings within the cap
            own_speed = np.hypot(picture.own_velocity[:, 0:1], picture.own_velocity[:, 1:2])
            range_m, speed = np.hypot(rel[..., 0], rel[..., 1]), np.hypot(velocity[..., 0], velocity[..., 1])
            present = present & ~beyond_reach(range_m, speed, own_speed, horizon_s, self.range_cap_m)
            kept = present.any(axis=0).nonzero()[0]
            rel, velocity, present = rel[:, kept], velocity[:, kept], present[:, kept]
        _, nearest = nearest_approach_xy(
            rel[:, :, None, 0],
            rel[:, :, None, 1],
            velocity[:, :, None, 0] - v_east[:, None, :],
            velocity[:, :, None, 1] - v_north[:, None, :],
            horizon_s,
            present[:, :, None],
            axis=1,
        )  # (N, K, B) pairs, candidates last: the nearest intruder's miss for each of the N × B
        nearest = nearest.reshape(v_east.shape)
        return np.minimum(nearest, self.range_cap_m) / self.range_cap_m

    def build_encounter(
        self, encounter: Encounter, horizon_s: float, heading_rad: float, own_speed_mps: float
    ) -> np.ndarray:
        """The (size,) band values of one encounter (the ownship's heading and speed given): those of
        :meth:`build`, candidates × intruders, the candidates' velocities from the turns' cosines
        computed once (:attr:`_turns`) and the intended course's in Python floats."""
        east, north = encounter.own_velocity.tolist()
        cos, sin = self._turns
        v_east, v_north = east * cos + north * sin, north * cos - east * sin
        if self.course:  # the last candidate: the same operations on the turn to the intended course
            to_course = wrap_angle(encounter.intended_course_rad - heading_rad)
            cos_c, sin_c = float(np.cos(to_course)), float(np.sin(to_course))
            v_east[-1], v_north[-1] = east * cos_c + north * sin_c, north * cos_c - east * sin_c
        rel, velocity = encounter.intruder_position, encounter.intruder_velocity
        if len(rel) >= MANY_INTRUDERS:
            near = encounter.within_reach(self.range_cap_m, own_speed_mps, horizon_s)
            rel, velocity = rel[near], velocity[near]
        nearest = nearest_miss_xy(
            rel[:, 0], rel[:, 1], velocity[:, 0] - v_east[:, None], velocity[:, 1] - v_north[:, None],
            horizon_s,
        )  # (B, K) pairs, intruders last  # fmt: skip
        return np.minimum(nearest, self.range_cap_m) / self.range_cap_m

    @cached_property
    def _turns(self) -> tuple[np.ndarray, np.ndarray]:
        """Cosines and sines (size,) of the fixed turns, then (``course``) a slot filled per encounter."""
        cos, sin = np.zeros((2, self.size))
        cos[: len(self.offsets_deg)], sin[: len(self.offsets_deg)] = _cos_sin(self.offsets_deg)
        cos.setflags(write=False)
        sin.setflags(write=False)
        return cos, sin

    def _candidates(self, own_velocity: np.ndarray, intended_course_rad, heading_rad: np.ndarray):
        """East and north velocities (..., B) of the candidates: ``own_velocity`` (..., 2), of heading
        ``heading_rad``, turned clockwise by each offset (:attr:`_turns`), then towards the
        intended course."""
        shape = (*own_velocity.shape[:-1], self.size)
        cos, sin = (np.broadcast_to(turns, shape).copy() for turns in self._turns)
        if self.course:
            to_course = wrap_angle_rad(intended_course_rad - heading_rad)
            cos[..., -1], sin[..., -1] = np.cos(to_course), np.sin(to_course)
        east, north = own_velocity[..., 0:1], own_velocity[..., 1:2]
        return east * cos + north * sin, north * cos - east * sin


class RelativeStateSpec(_SpecBase):
    """The general observation: relative state in the heading frame, most threatening first."""

    kind: Literal["relative_state"] = "relative_state"
    max_intruders: int = Field(default=3, ge=1, le=16, description="Intruder slots in the vector.")
    position_scale_m: float = Field(default=2000.0, gt=0, description="Metres per unit.")
    velocity_scale_mps: float = Field(default=50.0, gt=0, description="m/s per unit.")
    horizon_s: float = Field(default=60.0, gt=0, description="Look-ahead of the threat ordering.")
    ownship_speed: bool = Field(default=False, description="Append the ownship's ground speed.")
    bands: HeadingBands | None = Field(default=None, description="Append heading-band features.")

    @property
    def size(self) -> int:
        bands = 0 if self.bands is None else self.bands.size
        return 5 * self.max_intruders + 1 + int(self.ownship_speed) + bands

    def build(self, picture: TrafficPicture) -> np.ndarray:
        n, slots = len(picture.present), self.max_intruders
        rel_pos = picture.intruder_position - picture.own_position[:, None, :]
        rel_vel = picture.intruder_velocity - picture.own_velocity[:, None, :]
        _, min_range = closest_approach(rel_pos, rel_vel, horizon_s=self.horizon_s)
        chosen, present = _slot_indices(np.where(picture.present, min_range, np.inf), slots)

        heading = velocity_heading_rad(picture.own_velocity)
        # Rotating clockwise by -heading puts the ownship's velocity on +north: (right, forward).
        cos, sin = np.cos(-heading)[:, None, None], np.sin(-heading)[:, None, None]
        rows = np.arange(n)[:, None]
        # (N, slots, [position, velocity], [east, north]) of the chosen intruders
        state = np.concatenate([rel_pos, rel_vel], axis=-1)[rows, chosen].reshape(n, slots, 2, 2)
        east, north = state[..., 0], state[..., 1]
        scale = np.array([self.position_scale_m, self.velocity_scale_mps])
        values = np.empty((n, slots, 5))
        values[..., 0:4:2] = (east * cos + north * sin) / scale  # right: position, velocity
        values[..., 1:4:2] = (north * cos - east * sin) / scale  # forward
        values[..., 4] = present
        values[~present] = 0.0
        observation = np.empty((n, self.size), dtype=np.float32)
        observation[:, : 5 * slots] = values.reshape(n, -1)
        observation[:, 5 * slots] = wrap_angle_rad(heading - picture.intended_course_rad) / np.pi
        if self.ownship_speed:
            speed = np.hypot(picture.own_velocity[:, 0], picture.own_velocity[:, 1])
            observation[:, 5 * slots + 1] = speed / self.velocity_scale_mps
        if self.bands is not None:
            observation[:, self.size - self.bands.size :] = self.bands.build(picture, self.horizon_s)
        return observation

    def build_encounter(self, encounter: Encounter) -> np.ndarray:
        """:meth:`build` of one encounter, the same arithmetic on its intruders alone: the slots in
        Python floats (a handful of values, where each numpy operation would cost more than its
        arithmetic; the same IEEE operations in the same order), the transcendental functions and
        the bands in numpy."""
        slots, own_velocity = self.max_intruders, encounter.own_velocity
        min_range = encounter.closest_approach_m(self.horizon_s)
        chosen = min_range.argsort(kind="stable")[:slots]
        chosen = chosen[np.isfinite(min_range[chosen])]
        own_east, own_north = own_velocity.tolist()  # the ownship's scalars: numpy's ufuncs on floats
        heading = float(heading_of(own_east, own_north))
        cos, sin = float(np.cos(-heading)), float(np.sin(-heading))
        position_scale, velocity_scale = self.position_scale_m, self.velocity_scale_mps
        values = []
        for (east, north), (v_east, v_north) in zip(
            encounter.intruder_position[chosen].tolist(),
            encounter.intruder_velocity[chosen].tolist(),
            strict=True,
        ):
            v_east, v_north = v_east - own_east, v_north - own_north
            values += (
                (east * cos + north * sin) / position_scale,
                (north * cos - east * sin) / position_scale,
                (v_east * cos + v_north * sin) / velocity_scale,
                (v_north * cos - v_east * sin) / velocity_scale,
                1.0,
            )
        values += (0.0,) * (5 * (slots - len(chosen)))
        values.append(wrap_angle(heading - encounter.intended_course_rad) / math.pi)
        speed = float(np.hypot(own_east, own_north))
        if self.ownship_speed:
            values.append(speed / velocity_scale)
        observation = np.empty(self.size, dtype=np.float32)
        observation[: len(values)] = values
        if self.bands is not None:
            bands = self.bands.build_encounter(encounter, self.horizon_s, heading, speed)
            observation[self.size - self.bands.size :] = bands
        return observation


class VolumeBands(BaseModel):
    """Predicted-separation features of candidate headings and vertical speeds (``volume_state``)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    offsets_deg: tuple[float, ...] = Field(
        default=tuple(float(d) for d in range(-90, 91, 10)),
        min_length=1,
        description="Candidate headings relative to the current one, degrees clockwise.",
    )
    course: bool = Field(default=True, description="Also the intended course as a candidate.")
    climbs_mps: tuple[float, ...] = Field(
        default=(-2.5, 0.0, 2.5), min_length=1, description="Candidate vertical speeds, m/s, up positive."
    )
    cap: float = Field(default=3.0, gt=0, description="Predicted separations are capped here, volumes.")

    @property
    def size(self) -> int:
        return (len(self.offsets_deg) + int(self.course)) * len(self.climbs_mps)


class VolumeStateSpec(_SpecBase):
    """The 3-D observation in units of the protected volume (radius ``R``, half-height ``H``).

    For each of ``max_intruders`` slots, most threatening first (smallest predicted normalised
    separation within ``horizon_s`` under constant velocities, then nearest), in the ownship's
    heading frame: relative position / (``range_scale`` R), relative velocity /
    ``velocity_scale_mps``, relative height / H (clipped to ±``range_scale``), relative vertical
    speed / ``climb_scale_mps``, the predicted normalised separation (capped at ``bands.cap``,
    divided by it) and a presence flag (padding slots are all zeros). Then the ownship: heading
    offset from the intended course / 180°, ground speed / ``velocity_scale_mps``, vertical speed
    / ``climb_scale_mps``, height above the intended one / H, and its height above the floor and
    below the ceiling / H (each clipped to [0, ``range_scale``]). Then the bands: for every
    candidate heading (the current one plus each offset, then the intended course) and every
    candidate vertical speed, heading major, the predicted normalised separation to the nearest
    intruder within ``horizon_s`` if the ownship flew that way at its speed (stopping at the floor
    and ceiling), capped and divided by the cap. ``horizontal_unit_m``, ``vertical_unit_m``,
    ``floor_m`` and ``ceiling_m`` are the volume and the altitude band the policy was trained for
    (``daa-train`` fills them from its configuration).
    """

    kind: Literal["volume_state"] = "volume_state"
    max_intruders: int = Field(default=3, ge=1, le=16, description="Intruder slots in the vector.")
    horizontal_unit_m: float | None = Field(default=None, gt=0, description="R: the volume's radius, m.")
    vertical_unit_m: float | None = Field(default=None, gt=0, description="H: the volume's half-height, m.")
    floor_m: float | None = Field(default=None, description="Altitude floor, m above ground.")
    ceiling_m: float | None = Field(default=None, description="Altitude ceiling, m above ground.")
    range_scale: float = Field(default=20.0, gt=0, description="Volumes per unit of relative position.")
    velocity_scale_mps: float = Field(default=50.0, gt=0, description="m/s per unit of horizontal speed.")
    climb_scale_mps: float = Field(default=10.0, gt=0, description="m/s per unit of vertical speed.")
    horizon_s: float = Field(default=60.0, gt=0, description="Look-ahead of the predictions.")
    bands: VolumeBands = Field(default_factory=VolumeBands, description="The band features.")

    @property
    def size(self) -> int:
        return 8 * self.max_intruders + 6 + self.bands.size

    def fitted(self, volume, actions) -> VolumeStateSpec:
        """This spec with its unset units and altitude band taken from ``volume`` and ``actions``."""
        if volume.vertical_m is None or actions.vertical is None:
            raise ValueError("volume_state needs a volume with a vertical limit and vertical actions")
        given = {
            "horizontal_unit_m": volume.horizontal_m,
            "vertical_unit_m": volume.vertical_m,
            "floor_m": actions.vertical.floor_m,
            "ceiling_m": actions.vertical.ceiling_m,
        }
        return self.model_copy(update={k: v for k, v in given.items() if getattr(self, k) is None})

    def _units(self) -> tuple[float, float, tuple[float, float]]:
        if None in (self.horizontal_unit_m, self.vertical_unit_m, self.floor_m, self.ceiling_m):
            raise ValueError("volume_state needs its volume and altitude band (horizontal_unit_m, ...)")
        return self.horizontal_unit_m, self.vertical_unit_m, (self.floor_m, self.ceiling_m)

    def build(self, picture: TrafficPicture, separation=min_normalised_separation) -> np.ndarray:
        """The observation of ``picture``; ``separation`` computes the predicted separations (the
        numpy definition; the simulator passes its compiled twin, :mod:`sim.separation`)."""
        radius, half_height, limits = self._units()
        own_z, own_vz = picture.own_vertical[:, 0], picture.own_vertical[:, 1]
        rel_pos = picture.intruder_position - picture.own_position[:, None, :]
        rel_vel = picture.intruder_velocity - picture.own_velocity[:, None, :]
        rel_z = picture.intruder_vertical[..., 0] - own_z[:, None]
        intr_vz = picture.intruder_vertical[..., 1]
        cap = self.bands.cap

        def predicted(own_velocity: np.ndarray, own_climb: np.ndarray) -> np.ndarray:
            """(N, ..., K) predicted separation, own velocity (N, ..., 2) and climb (N, ...)."""
            extra = own_climb.ndim - 1
            at = (slice(None),) + (None,) * extra
            sep = separation(
                rel_pos[at], picture.intruder_velocity[at] - own_velocity[..., None, :],
                rel_z[at], intr_vz[at], own_z[at][..., None], own_climb[..., None],
                self.horizon_s, radius, half_height, limits,
            )  # fmt: skip
            return np.where(picture.present[at], np.minimum(sep, cap), np.inf)

        now = predicted(picture.own_velocity, own_vz)  # (N, K)
        key = now + 1e-9 * np.hypot(rel_pos[..., 0], rel_pos[..., 1])
        chosen, present = _slot_indices(np.where(picture.present, key, np.inf), self.max_intruders)
        heading = velocity_heading_rad(picture.own_velocity)[:, None]

        def slot(values: np.ndarray) -> np.ndarray:
            return np.take_along_axis(values, chosen[..., None] if values.ndim == 3 else chosen, axis=1)

        frame_pos = rotate_clockwise(slot(rel_pos), -heading) / (self.range_scale * radius)
        frame_vel = rotate_clockwise(slot(rel_vel), -heading) / self.velocity_scale_mps
        height = np.clip(slot(rel_z) / half_height, -self.range_scale, self.range_scale)
        climb = slot(intr_vz - own_vz[:, None]) / self.climb_scale_mps
        slots = np.concatenate(
            [frame_pos, frame_vel, height[..., None], climb[..., None], slot(now)[..., None] / cap,
             present[..., None]], axis=-1,
        )  # fmt: skip
        slots[~present] = 0.0
        own = np.stack(
            [
                wrap_angle_rad(heading[:, 0] - picture.intended_course_rad) / np.pi,
                np.hypot(picture.own_velocity[:, 0], picture.own_velocity[:, 1]) / self.velocity_scale_mps,
                own_vz / self.climb_scale_mps,
                (own_z - picture.intended_z) / half_height,
                np.clip((own_z - limits[0]) / half_height, 0.0, self.range_scale),
                np.clip((limits[1] - own_z) / half_height, 0.0, self.range_scale),
            ],
            axis=1,
        )
        offsets = np.broadcast_to(
            np.deg2rad(self.bands.offsets_deg), (len(heading), len(self.bands.offsets_deg))
        )
        if self.bands.course:
            offsets = np.concatenate(
                [offsets, wrap_angle_rad(picture.intended_course_rad[:, None] - heading)], 1
            )
        velocity = rotate_clockwise(picture.own_velocity[:, None, :], offsets)  # (N, B, 2)
        climbs = np.asarray(self.bands.climbs_mps, dtype=np.float64)
        velocity = np.repeat(velocity[:, :, None], len(climbs), axis=2)  # (N, B, V, 2)
        bands = predicted(velocity, np.broadcast_to(climbs, velocity.shape[:3])).min(axis=-1, initial=cap)
        parts = [slots.reshape(len(slots), -1), own, bands.reshape(len(bands), -1) / cap]
        return np.concatenate(parts, axis=1).astype(np.float32)


ObservationSpec = Annotated[
    RelativePositionSpec | RelativeStateSpec | VolumeStateSpec, Field(discriminator="kind")
]


def _slot_indices(key: np.ndarray, slots: int) -> tuple[np.ndarray, np.ndarray]:
    """Indices (N, slots) of the smallest finite keys in order, and which slots they fill.

    Absent intruders carry an infinite key; unfilled slots point at index 0.
    """
    order = key.argsort(axis=1, kind="stable")[:, :slots]
    if order.shape[1] < slots:
        order = np.concatenate([order, np.zeros((len(order), slots - order.shape[1]), dtype=order.dtype)], 1)
    filled = np.isfinite(key[np.arange(len(key))[:, None], order])
    filled[:, key.shape[1] :] = False
    order[~filled] = 0
    return order, filled


@lru_cache(maxsize=64)
def _cos_sin(degrees: tuple[float, ...]) -> tuple[np.ndarray, np.ndarray]:
    """Cosines and sines of angles in degrees, computed once per tuple (read-only)."""
    radians = np.deg2rad(degrees)
    cos, sin = np.cos(radians), np.sin(radians)
    cos.setflags(write=False)
    sin.setflags(write=False)
    return cos, sin
