"""Encounter scenarios: validated pydantic models that sample batches of initial states.

Every scenario samples :class:`Encounters`: ownship and intruder states in the paper's layout
``[x, ẋ, y, ẏ]`` (metres, m/s, x east, y north) with the vertical state ``[z, ż]`` beside it
(height above ground, up positive; level flight at 0 unless the scenario says otherwise).
``make_scenario`` builds one by name, ``for_protection`` fits a random scenario's conflicts to a
protected volume, and ``load_encounter_file`` reads the fixed evaluation sets of the ``file``
scenario (``z``, ``vz`` and ``level_off_z`` are optional there: an old file is level flight at 0).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import (
    AfterValidator,
    BaseModel,
    ConfigDict,
    Field,
    TypeAdapter,
    ValidationError,
    model_validator,
)

from daa_service.core.observation import fill_level_flight
from daa_service.core.protection import ProtectedVolume
from daa_service.core.validation import describe_validation_error, read_json_object

X, VX, Y, VY = range(4)
"""Indices of the state vector [x, ẋ, y, ẏ] (equation 2 of the paper)."""


class ScenarioError(ValueError):
    """A scenario that cannot be built; the message names the offending field."""


def _ordered(pair: tuple[float, float]) -> tuple[float, float]:
    if pair[0] > pair[1]:
        raise ValueError(f"lower bound {pair[0]} is above upper bound {pair[1]}")
    return pair


Finite = Annotated[float, Field(allow_inf_nan=False)]
Positive = Annotated[float, Field(gt=0, allow_inf_nan=False)]
Speed = Annotated[float, Field(ge=0, allow_inf_nan=False)]
SpeedRange = Annotated[tuple[Speed, Speed], AfterValidator(_ordered)]
TimeRange = Annotated[tuple[Positive, Positive], AfterValidator(_ordered)]
Point = tuple[Finite, Finite]


@dataclass(frozen=True)
class Encounters:
    """Initial states of ``n`` encounters with up to ``K`` intruders.

    The vertical arrays may be left out: level flight at height 0, no level-off.
    """

    ownship: np.ndarray  # (n, 4)
    intruders: np.ndarray  # (n, K, 4)
    present: np.ndarray  # (n, K) bool
    own_vertical: np.ndarray | None = None  # (n, 2) [z, ż]
    intruder_vertical: np.ndarray | None = None  # (n, K, 2) [z, ż]
    level_off_z: np.ndarray | None = None  # (n, K) where a climbing intruder levels off; NaN never

    def __post_init__(self) -> None:
        fill_level_flight(self)
        if self.level_off_z is None:
            object.__setattr__(self, "level_off_z", np.full(self.present.shape, np.nan))

    def __len__(self) -> int:
        return len(self.ownship)

    def take(self, index: np.ndarray | slice) -> Encounters:
        return Encounters(
            self.ownship[index],
            self.intruders[index],
            self.present[index],
            self.own_vertical[index],
            self.intruder_vertical[index],
            self.level_off_z[index],
        )

    @classmethod
    def concatenate(cls, parts: Sequence[Encounters]) -> Encounters:
        """The encounters of ``parts`` one after the other (same number of intruder slots)."""
        return cls(*(np.concatenate([getattr(part, f.name) for part in parts]) for f in fields(cls)))


def _states(x: np.ndarray, y: np.ndarray, vx: np.ndarray, vy: np.ndarray) -> np.ndarray:
    """Stack broadcastable components into states [x, ẋ, y, ẏ]."""
    x, vx, y, vy = np.broadcast_arrays(x, vx, y, vy)
    return np.stack([x, vx, y, vy], axis=-1).astype(np.float64)


class _Scenario(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")

    collision_distance_m: Positive = Field(
        default=50.0, description="Range below which two aircraft have collided."
    )
    dt_s: Positive = Field(default=1.0, description="Time step T of the dynamics.")
    area_m: tuple[Positive, Positive] = Field(
        default=(1000.0, 1000.0),
        description="Width (east) and height (north) of the area; leaving it truncates.",
    )
    max_steps: int = Field(default=300, ge=1, description="Steps after which an episode truncates.")

    @property
    def max_intruders(self) -> int:
        raise NotImplementedError

    def sample(self, rng: np.random.Generator, n: int) -> Encounters:
        raise NotImplementedError


class HeadOnScenario(_Scenario):
    """The paper's first experiment: an intruder straight ahead, flying the opposite way."""

    name: Literal["head-on"] = "head-on"
    ownship_start_m: Point = (300.0, 500.0)
    ownship_speed_mps: SpeedRange = Field(default=(10.0, 15.0), description="Eastbound, uniform.")
    intruder_start_m: Point = (800.0, 500.0)
    intruder_speed_mps: SpeedRange = Field(default=(10.0, 16.0), description="Westbound, uniform.")

    @property
    def max_intruders(self) -> int:
        return 1

    def sample(self, rng: np.random.Generator, n: int) -> Encounters:
        own_speed = rng.uniform(*self.ownship_speed_mps, size=n)
        intruder_speed = rng.uniform(*self.intruder_speed_mps, size=n)
        ownship = _states(self.ownship_start_m[0], self.ownship_start_m[1], own_speed, 0.0)
        intruder = _states(self.intruder_start_m[0], self.intruder_start_m[1], -intruder_speed, 0.0)
        return Encounters(ownship, intruder[:, None, :], np.ones((n, 1), dtype=bool))


class HeadOnCrossingScenario(_Scenario):
    """The paper's second experiment: the head-on intruder plus a second one crossing northbound."""

    name: Literal["head-on-crossing"] = "head-on-crossing"
    ownship_start_m: Point = (200.0, 600.0)
    ownship_speed_mps: SpeedRange = Field(default=(10.0, 15.0), description="Eastbound, uniform.")
    intruder_start_m: Point = (500.0, 600.0)
    intruder_speed_mps: SpeedRange = Field(default=(10.0, 16.0), description="Westbound, uniform.")
    crossing_start_m: Point = (500.0, 100.0)
    crossing_speed_mps: SpeedRange = Field(default=(9.0, 15.0), description="Northbound, uniform.")

    @property
    def max_intruders(self) -> int:
        return 2

    def sample(self, rng: np.random.Generator, n: int) -> Encounters:
        own_speed = rng.uniform(*self.ownship_speed_mps, size=n)
        head_on_speed = rng.uniform(*self.intruder_speed_mps, size=n)
        crossing_speed = rng.uniform(*self.crossing_speed_mps, size=n)
        ownship = _states(self.ownship_start_m[0], self.ownship_start_m[1], own_speed, 0.0)
        head_on = _states(self.intruder_start_m[0], self.intruder_start_m[1], -head_on_speed, 0.0)
        crossing = _states(self.crossing_start_m[0], self.crossing_start_m[1], 0.0, crossing_speed)
        intruders = np.stack([head_on, crossing], axis=1)
        return Encounters(ownship, intruders, np.ones((n, 2), dtype=bool))


class RandomScenario(_Scenario):
    """1 to ``max_intruders_k`` intruders from any bearing, each in a real conflict.

    The ownship starts at the centre of the area on a uniform random heading. Each intruder gets a
    conflict time ``t`` and a miss vector drawn uniformly inside the collision disc; it is placed so
    that, if nobody manoeuvres, it is at that miss vector from the ownship at time ``t``. Draws that
    would start closer than ``min_start_range_m`` are drawn again.

    Vertically (drawn after everything horizontal, so a seed gives the same horizontal encounters
    whatever the vertical settings): the ownship flies level at a height drawn from
    ``ownship_altitude_m``; each intruder's vertical miss at ``t`` is uniform in
    ``±vertical_miss_m``; a fraction ``climbing_fraction`` of the intruders climb or descend (half
    each) at a speed from ``intruder_vertical_speed_mps`` and level off ``level_off_s`` after ``t``
    (a negative value: before it, so the intruder meets the ownship level).
    """

    name: Literal["random"] = "random"
    area_m: tuple[Positive, Positive] = (8000.0, 8000.0)
    max_steps: int = Field(default=200, ge=1)
    max_intruders_k: int = Field(default=3, ge=1, le=16, description="Most intruders per encounter.")
    ownship_speed_mps: SpeedRange = (10.0, 20.0)
    intruder_speed_mps: SpeedRange = (5.0, 40.0)
    conflict_time_s: TimeRange = Field(default=(10.0, 60.0), description="Time of the unmitigated CPA.")
    min_start_range_m: Positive = Field(default=200.0, description="Closest allowed starting range.")
    ownship_altitude_m: tuple[Finite, Finite] = Field(
        default=(0.0, 0.0), description="Height of the ownship above ground, uniform."
    )
    vertical_miss_m: float = Field(
        default=0.0, ge=0, allow_inf_nan=False, description="Largest |vertical miss|."
    )
    climbing_fraction: float = Field(
        default=0.0, ge=0, le=1, description="Share of climbing/descending intruders."
    )
    intruder_vertical_speed_mps: SpeedRange = Field(
        default=(2.5, 10.0), description="|Vertical speed|, uniform."
    )
    level_off_s: tuple[Finite, Finite] = Field(
        default=(-10.0, 30.0),
        description="When a climbing intruder levels off, relative to the conflict time.",
    )

    @property
    def max_intruders(self) -> int:
        return self.max_intruders_k

    def sample(self, rng: np.random.Generator, n: int) -> Encounters:
        k = self.max_intruders_k
        heading = rng.uniform(0.0, 2.0 * math.pi, size=n)
        speed = rng.uniform(*self.ownship_speed_mps, size=n)
        own_vel = np.stack([speed * np.sin(heading), speed * np.cos(heading)], axis=-1)
        own_pos = np.tile(np.array(self.area_m) / 2.0, (n, 1))
        count = rng.integers(1, k + 1, size=n)
        present = np.arange(k)[None, :] < count[:, None]

        intr_pos = np.empty((n, k, 2))
        intr_vel = np.empty((n, k, 2))
        conflict_time = np.empty((n, k))
        redraw = np.ones((n, k), dtype=bool)
        while redraw.any():
            m = int(redraw.sum())
            t = rng.uniform(*self.conflict_time_s, size=m)
            miss_angle = rng.uniform(0.0, 2.0 * math.pi, size=m)
            miss = self.collision_distance_m * np.sqrt(rng.uniform(0.0, 1.0, size=m))
            bearing = rng.uniform(0.0, 2.0 * math.pi, size=m)
            v = rng.uniform(*self.intruder_speed_mps, size=m)
            rows = np.nonzero(redraw)[0]
            vel = np.stack([v * np.sin(bearing), v * np.cos(bearing)], axis=-1)
            meet = own_pos[rows] + own_vel[rows] * t[:, None]
            meet += miss[:, None] * np.stack([np.sin(miss_angle), np.cos(miss_angle)], axis=-1)
            intr_vel[redraw] = vel
            intr_pos[redraw] = meet - vel * t[:, None]
            conflict_time[redraw] = t
            start_range = np.linalg.norm(intr_pos - own_pos[:, None, :], axis=-1)
            redraw = start_range < self.min_start_range_m
        ownship = _states(own_pos[:, 0], own_pos[:, 1], own_vel[:, 0], own_vel[:, 1])
        intruders = _states(intr_pos[..., 0], intr_pos[..., 1], intr_vel[..., 0], intr_vel[..., 1])
        return Encounters(ownship, intruders, present, *self._vertical(rng, conflict_time))

    def _vertical(self, rng: np.random.Generator, conflict_time: np.ndarray) -> tuple[np.ndarray, ...]:
        """Ownship [z, ż], intruders' [z, ż] and level-off heights for conflicts at ``conflict_time``."""
        n, k = conflict_time.shape
        own_z = np.full(n, self.ownship_altitude_m[0])
        if self.ownship_altitude_m[1] > self.ownship_altitude_m[0]:
            own_z = rng.uniform(*self.ownship_altitude_m, size=n)
        meet_z = own_z[:, None] + np.zeros((n, k))
        if self.vertical_miss_m > 0:
            meet_z += rng.uniform(-self.vertical_miss_m, self.vertical_miss_m, size=(n, k))
        vz = np.zeros((n, k))
        level_z = np.full((n, k), np.nan)
        if self.climbing_fraction > 0:
            climbing = rng.uniform(size=(n, k)) < self.climbing_fraction
            sign = np.where(rng.uniform(size=(n, k)) < 0.5, -1.0, 1.0)
            speed = rng.uniform(*self.intruder_vertical_speed_mps, size=(n, k))
            level_t = np.maximum(conflict_time + rng.uniform(*self.level_off_s, size=(n, k)), 1.0)
            vz = np.where(climbing, sign * speed, 0.0)
            start_z = meet_z - vz * np.minimum(conflict_time, level_t)
            level_z = np.where(climbing, start_z + vz * level_t, np.nan)
            meet_z = start_z
        own = np.stack([own_z, np.zeros(n)], axis=-1)
        return own, np.stack([meet_z, vz], axis=-1), level_z


class Random3DScenario(RandomScenario):
    """The random scenario in three dimensions, sized for manned traffic and a small UAS.

    Ownship 5-30 m/s at 30-100 m above ground, intruders 5-90 m/s, a third of them climbing or
    descending, conflicts inside the NMAC cylinder (152.4 m / ±30.5 m) unless ``for_protection``
    fits them to another volume.
    """

    name: Literal["random-3d"] = "random-3d"  # type: ignore[assignment]
    collision_distance_m: Positive = 152.4
    area_m: tuple[Positive, Positive] = (20000.0, 20000.0)
    ownship_speed_mps: SpeedRange = (5.0, 30.0)
    intruder_speed_mps: SpeedRange = (5.0, 90.0)
    min_start_range_m: Positive = 400.0
    ownship_altitude_m: tuple[Finite, Finite] = (30.0, 100.0)
    vertical_miss_m: float = Field(default=30.5, ge=0, allow_inf_nan=False)
    climbing_fraction: float = Field(default=1.0 / 3.0, ge=0, le=1)


class Trajectory(BaseModel):
    """Time-stamped positions an aircraft flies through (straight between them), from ``t_s[0] = 0``.

    States every second are the special case ``t_s = [0, 1, 2, …]``. Past the last point the
    aircraft flies on at its last segment's velocity.
    """

    model_config = ConfigDict(frozen=True, extra="forbid")

    t_s: list[Finite] = Field(min_length=2)
    x: list[Finite]
    y: list[Finite]
    z: list[Finite]

    @model_validator(mode="after")
    def _consistent(self) -> Trajectory:
        if not len(self.t_s) == len(self.x) == len(self.y) == len(self.z):
            raise ValueError("t_s, x, y and z must have the same length")
        if self.t_s[0] != 0 or any(b <= a for a, b in zip(self.t_s, self.t_s[1:], strict=False)):
            raise ValueError("t_s must start at 0 and increase")
        return self


class AircraftState(BaseModel):
    """Position (m) and velocity (m/s) of one aircraft, x east, y north, z up; optionally a trajectory."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    x: Finite
    y: Finite
    vx: Finite
    vy: Finite
    z: Finite = Field(default=0.0, description="Altitude above ground, m (default: level with the rest).")
    vz: Finite = Field(default=0.0, description="Vertical speed, m/s, up positive.")
    level_off_z: Finite | None = Field(
        default=None, description="An intruder climbing or descending levels off at this height."
    )
    trajectory: Trajectory | None = Field(
        default=None, description="If given, the aircraft flies it instead of a constant velocity."
    )

    def as_state(self) -> list[float]:
        return [self.x, self.vx, self.y, self.vy]


class EncounterSpec(BaseModel):
    """One encounter of an encounter file."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    name: str = ""
    ownship: AircraftState
    intruders: list[AircraftState] = Field(min_length=1)
    weight: Annotated[float, Field(gt=0, allow_inf_nan=False)] = Field(
        default=1.0, description="Importance weight of the encounter (encounter-model samples)."
    )
    tca_s: Finite | None = Field(default=None, description="Time of the unmitigated closest approach, s.")


class FileScenario(_Scenario):
    """A fixed list of encounters, from an encounter file; sampling draws from the list."""

    name: Literal["file"] = "file"
    encounters: list[EncounterSpec] = Field(min_length=1)

    @property
    def max_intruders(self) -> int:
        return max(len(e.intruders) for e in self.encounters)

    def all_encounters(self) -> Encounters:
        """Every encounter of the file, in order."""
        k = self.max_intruders
        n = len(self.encounters)
        ownship = np.array([e.ownship.as_state() for e in self.encounters], dtype=np.float64)
        intruders = np.zeros((n, k, 4))
        present = np.zeros((n, k), dtype=bool)
        own_vertical = np.array([[e.ownship.z, e.ownship.vz] for e in self.encounters], dtype=np.float64)
        intruder_vertical = np.zeros((n, k, 2))
        level_off_z = np.full((n, k), np.nan)
        for i, encounter in enumerate(self.encounters):
            for j, intruder in enumerate(encounter.intruders):
                intruders[i, j] = intruder.as_state()
                intruder_vertical[i, j] = intruder.z, intruder.vz
                if intruder.level_off_z is not None:
                    level_off_z[i, j] = intruder.level_off_z
                present[i, j] = True
        return Encounters(ownship, intruders, present, own_vertical, intruder_vertical, level_off_z)

    def sample(self, rng: np.random.Generator, n: int) -> Encounters:
        return self.all_encounters().take(rng.integers(0, len(self.encounters), size=n))


Scenario = Annotated[
    HeadOnScenario | HeadOnCrossingScenario | RandomScenario | Random3DScenario | FileScenario,
    Field(discriminator="name"),
]
SCENARIO_NAMES = ("head-on", "head-on-crossing", "random", "random-3d", "file")
_ADAPTER: TypeAdapter[Any] = TypeAdapter(Scenario)


def make_scenario(name: str, **parameters: Any) -> Scenario:
    """Build and validate a scenario by name; raise :class:`ScenarioError` with a clear message."""
    if name not in SCENARIO_NAMES:
        raise ScenarioError(f"unknown scenario {name!r} (choose from {', '.join(SCENARIO_NAMES)})")
    try:
        return _ADAPTER.validate_python({"name": name, **parameters})
    except ValidationError as error:
        raise ScenarioError(f"scenario {name}: {describe_validation_error(error)}") from None


def default_protection(scenario: Scenario) -> ProtectedVolume:
    """The volume a scenario is judged on when none is given: its collision distance, and its
    vertical miss limit if it draws one (none: no vertical limit, the paper's rule)."""
    vertical = getattr(scenario, "vertical_miss_m", 0.0)
    return ProtectedVolume(
        name="scenario", horizontal_m=scenario.collision_distance_m, vertical_m=vertical or None
    )


def for_protection(scenario: Scenario, volume: ProtectedVolume) -> Scenario:
    """``scenario`` with a random scenario's conflicts drawn inside ``volume``; others unchanged.

    The horizontal miss is drawn inside the volume's radius and the vertical one inside its
    half-height (none for an unlimited one), and no intruder starts within the radius.
    """
    if not isinstance(scenario, RandomScenario):
        return scenario
    return scenario.model_copy(
        update={
            "collision_distance_m": volume.horizontal_m,
            "vertical_miss_m": 0.0 if volume.vertical_m is None else volume.vertical_m,
            "min_start_range_m": max(scenario.min_start_range_m, 1.25 * volume.horizontal_m),
        }
    )


def load_encounter_file(path: str | Path) -> FileScenario:
    """Read an encounter file (JSON); raise :class:`ScenarioError` naming what is wrong."""
    path = Path(path)
    try:
        raw = read_json_object(path)
    except ValueError as error:
        raise ScenarioError(f"encounter file {path}: {error}") from None
    try:
        return FileScenario.model_validate({**raw, "name": "file"})
    except ValidationError as error:
        raise ScenarioError(f"encounter file {path}: {describe_validation_error(error)}") from None
