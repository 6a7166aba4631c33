"""The discrete action set: heading changes applied once per policy time step."""

from __future__ import annotations

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, field_validator

PAPER_HEADING_CHANGES_DEG = (-10.0, -5.0, 0.0, 5.0, 10.0)


class ActionSet(BaseModel):
    """Heading changes in degrees; positive turns clockwise (to the right, seen from above)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    heading_changes_deg: tuple[float, ...] = Field(
        default=PAPER_HEADING_CHANGES_DEG,
        description="Heading change of each action, degrees, positive clockwise.",
    )

    @field_validator("heading_changes_deg")
    @classmethod
    def _valid(cls, value: tuple[float, ...]) -> tuple[float, ...]:
        if len(value) < 2:
            raise ValueError("needs at least two actions")
        if not all(np.isfinite(v) and abs(v) <= 180.0 for v in value):
            raise ValueError("every heading change must be finite and within ±180°")
        if len(set(value)) != len(value):
            raise ValueError("heading changes must be distinct")
        return value

    @property
    def size(self) -> int:
        return len(self.heading_changes_deg)

    @property
    def no_turn_index(self) -> int:
        """Index of the action closest to flying straight."""
        return int(np.argmin(np.abs(self.heading_changes_deg)))

    def heading_change_rad(self, action_index: np.ndarray | int) -> np.ndarray:
        """Heading change (rad) of action indices."""
        return np.deg2rad(np.asarray(self.heading_changes_deg))[np.asarray(action_index)]
