"""The paper's constant-velocity dynamics, batched over any number of encounters.

A state is ``[x, ẋ, y, ẏ]`` (equation 2) and advances as ``x_k = F_cv x_{k-1}`` (equation 1)
with ``F_cv`` of equation 3. The ownship's only control is a heading change applied to its
velocity before it moves; intruders fly straight.
"""

from __future__ import annotations

import numpy as np

from sim.scenarios import VX, VY


def transition_matrix(dt_s: float) -> np.ndarray:
    """``F_cv`` for the time step ``dt_s`` (equation 3)."""
    return np.array(
        [[1.0, dt_s, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, dt_s], [0.0, 0.0, 0.0, 1.0]]
    )


def propagate(states: np.ndarray, dt_s: float) -> np.ndarray:
    """Advance states (..., 4) by one step: ``F_cv @ x`` for every state."""
    return states @ transition_matrix(dt_s).T


def turn(states: np.ndarray, heading_change_rad: np.ndarray) -> np.ndarray:
    """Rotate the velocity of states (N, 4) clockwise by ``heading_change_rad`` (N,), speed kept."""
    cos, sin = np.cos(heading_change_rad), np.sin(heading_change_rad)
    turned = states.copy()
    turned[:, VX] = states[:, VX] * cos + states[:, VY] * sin
    turned[:, VY] = states[:, VY] * cos - states[:, VX] * sin
    return turned
