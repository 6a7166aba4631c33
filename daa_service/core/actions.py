"""The discrete action set: a heading change and, optionally, a commanded vertical speed per policy step.

A 2-D set (the paper's) only turns. With ``vertical`` set, every action is a pair (heading
change, vertical speed): the product of ``heading_changes_deg`` and ``vertical.speeds_mps``, heading
major (action ``a`` is heading change ``a // V`` with vertical speed ``a % V``). A vehicle that may
only change altitude flies ``heading_changes_deg = (0,)``; one that may only turn leaves
``vertical`` unset. The vertical speed is commanded (absolute, up positive: climb, descend, 0 to
level off); the ownship never goes below ``floor_m`` nor above ``ceiling_m`` (height above ground).
"""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

PAPER_HEADING_CHANGES_DEG = (-10.0, -5.0, 0.0, 5.0, 10.0)


class VerticalActions(BaseModel):
    """Commanded vertical speeds and the altitude band a resolution keeps to."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    speeds_mps: tuple[float, ...] = Field(
        default=(-2.5, 0.0, 2.5), description="Commanded vertical speeds, m/s, up positive (0: level)."
    )
    floor_m: float = Field(default=10.0, allow_inf_nan=False, description="Lowest height, m above ground.")
    ceiling_m: float = Field(
        default=120.0, allow_inf_nan=False, description="Highest height, m above ground."
    )

    @field_validator("speeds_mps")
    @classmethod
    def _valid_speeds(cls, value: tuple[float, ...]) -> tuple[float, ...]:
        if not value or 0.0 not in value:
            raise ValueError("needs a level (0 m/s) action")
        if not all(math.isfinite(v) and abs(v) <= 50.0 for v in value) or len(set(value)) != len(value):
            raise ValueError("vertical speeds must be distinct and within ±50 m/s")
        return value

    @model_validator(mode="after")
    def _band(self) -> VerticalActions:
        if self.floor_m >= self.ceiling_m:
            raise ValueError(f"floor {self.floor_m} m must lie below ceiling {self.ceiling_m} m")
        return self


class ActionSet(BaseModel):
    """Heading changes in degrees (positive clockwise, to the right seen from above) and vertical speeds."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    heading_changes_deg: tuple[float, ...] = Field(
        default=PAPER_HEADING_CHANGES_DEG,
        description="Heading change of each action, degrees, positive clockwise.",
    )
    vertical: VerticalActions | None = Field(
        default=None, description="Commanded vertical speeds and altitude limits; unset: heading only."
    )

    @field_validator("heading_changes_deg")
    @classmethod
    def _valid(cls, value: tuple[float, ...]) -> tuple[float, ...]:
        if not value:
            raise ValueError("needs at least one heading change")
        if not all(np.isfinite(v) and abs(v) <= 180.0 for v in value):
            raise ValueError("every heading change must be finite and within ±180°")
        if len(set(value)) != len(value):
            raise ValueError("heading changes must be distinct")
        return value

    @model_validator(mode="after")
    def _two_actions(self) -> ActionSet:
        if self.size < 2:
            raise ValueError("needs at least two actions")
        return self

    @property
    def vertical_count(self) -> int:
        return 1 if self.vertical is None else len(self.vertical.speeds_mps)

    @property
    def size(self) -> int:
        return len(self.heading_changes_deg) * self.vertical_count

    @property
    def turns_deg(self) -> np.ndarray:
        """Heading change (deg) of every action index."""
        return np.repeat(np.asarray(self.heading_changes_deg, dtype=np.float64), self.vertical_count)

    @property
    def _turns_rad(self) -> np.ndarray:
        return _turns_rad(self.heading_changes_deg, self.vertical_count)

    @property
    def climbs_mps(self) -> np.ndarray:
        """Commanded vertical speed of every action index; NaN (keep the current one) for a 2-D set."""
        if self.vertical is None:
            return np.full(self.size, np.nan)
        return np.tile(np.asarray(self.vertical.speeds_mps, dtype=np.float64), len(self.heading_changes_deg))

    @property
    def altitude_limits_m(self) -> tuple[float, float]:
        """(floor, ceiling); unlimited for a 2-D set."""
        if self.vertical is None:
            return -math.inf, math.inf
        return self.vertical.floor_m, self.vertical.ceiling_m

    @property
    def no_turn_index(self) -> int:
        """Index of the action closest to flying straight and level."""
        return _no_turn_index(self)

    def heading_change_rad(self, action_index: np.ndarray | int) -> np.ndarray:
        """Heading change (rad) of action indices."""
        return self._turns_rad[np.asarray(action_index)]

    def climb_mps(self, action_index: np.ndarray | int) -> np.ndarray:
        """Commanded vertical speed (m/s; NaN: keep) of action indices."""
        return self.climbs_mps[np.asarray(action_index)]


@lru_cache(maxsize=64)
def _turns_rad(heading_changes_deg: tuple[float, ...], vertical_count: int) -> np.ndarray:
    """Heading change (rad) of every action index, computed once per action set (read-only)."""
    turns = np.deg2rad(np.repeat(np.asarray(heading_changes_deg, dtype=np.float64), vertical_count))
    turns.setflags(write=False)
    return turns


@lru_cache(maxsize=64)
def _no_turn_index(actions: ActionSet) -> int:
    """``ActionSet.no_turn_index``, computed once per action set: the smallest turn, then climb."""
    climb = np.nan_to_num(actions.climbs_mps)
    return int(np.lexsort((np.abs(climb), np.abs(actions.turns_deg)))[0])
