"""The policy's observation: one definition, used by the simulator to train and by the service to fly.

An observation spec is data (a pydantic model) so that a policy file can record the spec it was
trained with. Both specs build their vector from a :class:`TrafficPicture`, a batch of encounters
in SI units; the service builds a picture of one encounter from its live tracks.

Two specs exist:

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
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from typing import Annotated, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from daa_service.core.geometry import (
    closest_approach,
    nearest_approach_xy,
    velocity_heading_rad,
    wrap_angle_rad,
)

OBSERVATION_CODE_VERSION = 1
"""Bumped whenever the code below changes what a spec computes; policy files record it."""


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
        n, k = self.present.shape
        if self.own_vertical is None:
            object.__setattr__(self, "own_vertical", np.zeros((n, 2)))
        if self.intruder_vertical is None:
            object.__setattr__(self, "intruder_vertical", np.zeros((n, k, 2)))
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


class _SpecBase(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")

    code_version: int = Field(
        default=OBSERVATION_CODE_VERSION,
        description="Version of the observation code the spec was built with.",
    )
    max_intruders: int = Field(default=1, ge=1, le=16, description="Intruder slots in the vector.")
    position_scale_m: float = Field(default=1000.0, gt=0, description="Metres per unit.")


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
        # The candidates: the velocity turned clockwise by each offset (cosines of the fixed ones once).
        cos, sin = np.empty((2, len(picture.own_velocity), self.size))
        fixed_cos, fixed_sin = _cos_sin(self.offsets_deg)
        cos[:, : len(fixed_cos)], sin[:, : len(fixed_sin)] = fixed_cos, fixed_sin
        if self.course:
            heading = velocity_heading_rad(picture.own_velocity)
            to_course = wrap_angle_rad(picture.intended_course_rad - heading)
            cos[:, -1], sin[:, -1] = np.cos(to_course), np.sin(to_course)
        east, north = picture.own_velocity[:, 0:1], picture.own_velocity[:, 1:2]
        v_east, v_north = east * cos + north * sin, north * cos - east * sin  # (N, B)
        rel = picture.intruder_position - picture.own_position[:, None, :]
        velocity = picture.intruder_velocity
        _, nearest = nearest_approach_xy(
            rel[:, None, :, 0],
            rel[:, None, :, 1],
            velocity[:, None, :, 0] - v_east[:, :, None],
            velocity[:, None, :, 1] - v_north[:, :, None],
            horizon_s,
            picture.present[:, None, :],
        )  # the nearest intruder's miss for each of the N × B candidates
        nearest = nearest.reshape(v_east.shape)
        return np.minimum(nearest, self.range_cap_m) / self.range_cap_m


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
        cos, sin = np.cos(-heading)[:, None], np.sin(-heading)[:, None]
        rows = np.arange(n)[:, None]
        pos, vel = rel_pos[rows, chosen], rel_vel[rows, chosen]  # (N, slots, 2)
        values = np.empty((n, slots, 5))
        values[..., 0] = (pos[..., 0] * cos + pos[..., 1] * sin) / self.position_scale_m
        values[..., 1] = (pos[..., 1] * cos - pos[..., 0] * sin) / self.position_scale_m
        values[..., 2] = (vel[..., 0] * cos + vel[..., 1] * sin) / self.velocity_scale_mps
        values[..., 3] = (vel[..., 1] * cos - vel[..., 0] * sin) / self.velocity_scale_mps
        values[..., 4] = present
        values[~present] = 0.0
        observation = np.empty((n, self.size), dtype=np.float32)
        observation[:, : 5 * slots] = values.reshape(n, -1)
        observation[:, 5 * slots] = wrap_angle_rad(heading - picture.intended_course_rad) / np.pi
        column = 5 * slots + 1
        if self.ownship_speed:
            speed = np.hypot(picture.own_velocity[:, 0], picture.own_velocity[:, 1])
            observation[:, column] = speed / self.velocity_scale_mps
            column += 1
        if self.bands is not None:
            observation[:, column:] = self.bands.build(picture, self.horizon_s)
        return observation


ObservationSpec = Annotated[RelativePositionSpec | RelativeStateSpec, Field(discriminator="kind")]


def _slot_indices(key: np.ndarray, slots: int) -> tuple[np.ndarray, np.ndarray]:
    """Indices (N, slots) of the smallest finite keys in order, and which slots they fill.

    Absent intruders carry an infinite key; unfilled slots point at index 0.
    """
    order = np.argsort(key, axis=1, kind="stable")[:, :slots]
    if order.shape[1] < slots:
        order = np.concatenate([order, np.zeros((len(order), slots - order.shape[1]), dtype=order.dtype)], 1)
    filled = np.isfinite(np.take_along_axis(key, order, axis=1))
    filled &= np.arange(slots)[None, :] < key.shape[1]
    return np.where(filled, order, 0), filled


@lru_cache(maxsize=64)
def _cos_sin(degrees: tuple[float, ...]) -> tuple[np.ndarray, np.ndarray]:
    """Cosines and sines of angles in degrees, computed once per tuple (read-only)."""
    radians = np.deg2rad(degrees)
    cos, sin = np.cos(radians), np.sin(radians)
    cos.setflags(write=False)
    sin.setflags(write=False)
    return cos, sin
