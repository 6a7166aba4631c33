"""Potential-based reward shaping for the general policy: credit for widening the predicted miss.

The episode rewards are sparse: -200 at a collision, +1 at the end. The shaping term adds, to
every transition ``s → s'``, ``γ Φ(s') - Φ(s)`` (``Φ(s') = 0`` when ``s'`` ends the episode) with

    Φ(s) = -weight · Σ_intruders max(0, 1 - d_cpa / distance_m),

``d_cpa`` the closest approach of each present intruder if both aircraft hold their velocities
for ``horizon_s`` (:func:`~daa_service.core.geometry.closest_approach`). A turn that widens the
predicted miss is paid for at once instead of 30 s later. A potential-based term telescopes
over an episode, so it leaves the optimal policy unchanged (Ng, Harada & Russell, 1999): it
speeds learning without redefining the task.

Φ reads only the observation vector (relative positions and velocities of the ``relative_state``
spec), so the shaping is a function of the state the network sees.
"""

from __future__ import annotations

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from daa_service.core.geometry import closest_approach
from daa_service.core.observation import ObservationSpec, RelativeStateSpec


class ShapingConfig(BaseModel):
    """The threat potential Φ; see the module docstring."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    weight: float = Field(default=20.0, gt=0, description="Φ of one intruder on a collision course.")
    distance_m: float = Field(
        default=150.0, gt=0, description="Predicted miss distance from which an intruder costs nothing."
    )
    horizon_s: float = Field(default=60.0, gt=0, description="Look-ahead of the predicted miss.")


def threat_potential(config: ShapingConfig, spec: ObservationSpec, observation: np.ndarray) -> np.ndarray:
    """Φ (N,) of observations (N, spec.size) of a ``relative_state`` spec."""
    if not isinstance(spec, RelativeStateSpec):
        raise ValueError("reward shaping needs the relative_state observation (it reads velocities)")
    k = spec.max_intruders
    slots = np.asarray(observation, dtype=np.float64)[:, : 5 * k].reshape(len(observation), k, 5)
    position = slots[..., 0:2] * spec.position_scale_m
    velocity = slots[..., 2:4] * spec.velocity_scale_mps
    _, miss = closest_approach(position, velocity, horizon_s=config.horizon_s)
    threat = np.clip(1.0 - miss / config.distance_m, 0.0, 1.0) * (slots[..., 4] > 0.5)
    return -config.weight * threat.sum(axis=1)


def shaping_term(
    config: ShapingConfig,
    spec: ObservationSpec,
    observation: np.ndarray,
    next_observation: np.ndarray,
    terminal: np.ndarray,
    gamma: float,
) -> np.ndarray:
    """``γ Φ(s') (1 - terminal) - Φ(s)`` (N,) for transitions ``s → s'``."""
    after = threat_potential(config, spec, next_observation) * (1.0 - np.asarray(terminal, dtype=np.float64))
    return gamma * after - threat_potential(config, spec, observation)
