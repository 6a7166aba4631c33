"""n-step returns for a batch of encounters flown side by side (one window per simulator slot).

Each slot keeps its last ``n`` transitions. Once a window is full its oldest transition leaves
as ``(s_t, a_t, r_t + γ r_{t+1} + … + γ^{n-1} r_{t+n-1}, s_{t+n}, terminal=False)``; when the
slot's episode ends every pending transition leaves with the discounted rewards up to the end
and the episode's terminal flag. The learner then bootstraps with ``γⁿ`` (pass ``gamma ** n``
to it). One approximation: a transition flushed by a *truncation* fewer than ``n`` steps before
the end bootstraps with ``γⁿ`` rather than ``γᵏ``; truncations are rare (the step limit).
"""

from __future__ import annotations

import numpy as np


class NStepReturns:
    """Turns per-step transitions of ``num_slots`` slots into n-step transitions."""

    def __init__(self, n: int, gamma: float, num_slots: int, observation_size: int) -> None:
        if n < 1:
            raise ValueError("n must be at least 1")
        self.n, self.gamma = n, gamma
        self.observation = np.zeros((num_slots, n, observation_size), dtype=np.float32)
        self.action = np.zeros((num_slots, n), dtype=np.int64)
        self.reward = np.zeros((num_slots, n), dtype=np.float64)
        self.length = np.zeros(num_slots, dtype=np.int64)

    def push(
        self,
        live: np.ndarray,
        observation: np.ndarray,
        action: np.ndarray,
        reward: np.ndarray,
        next_observation: np.ndarray,
        ended: np.ndarray,
        terminal: np.ndarray,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Add one step of every ``live`` slot (arrays over all slots); return the transitions that leave.

        ``ended``: the slot's episode ended at this step (terminated or truncated); ``terminal``:
        it terminated (no bootstrap). Returns ``(obs, action, n-step reward, next_obs, terminal,
        slot)``.
        """
        rows = np.nonzero(live)[0]
        at = self.length[rows]
        self.observation[rows, at] = observation[rows]
        self.action[rows, at] = action[rows]
        self.reward[rows, at] = reward[rows]
        self.length[rows] += 1
        out: list[tuple[np.ndarray, ...]] = []

        full = rows[(self.length[rows] == self.n) & ~ended[rows]]
        if len(full):
            out.append(self._leave(full, 0, next_observation, np.zeros(len(full), dtype=np.float32)))
            self.observation[full] = np.roll(self.observation[full], -1, axis=1)
            self.action[full] = np.roll(self.action[full], -1, axis=1)
            self.reward[full] = np.roll(self.reward[full], -1, axis=1)
            self.length[full] -= 1

        finished = rows[ended[rows]]
        for first in range(self.n):
            leaving = finished[self.length[finished] > first]
            if len(leaving):
                flag = np.asarray(terminal[leaving], dtype=np.float32)
                out.append(self._leave(leaving, first, next_observation, flag))
        self.length[finished] = 0

        if not out:
            size = self.observation.shape[2]
            empty = np.zeros((0, size), dtype=np.float32)
            nothing = np.zeros(0, np.int64)
            return empty, nothing, np.zeros(0, np.float32), empty, np.zeros(0, np.float32), nothing
        obs, act, ret, nxt, term, slot = (np.concatenate(parts) for parts in zip(*out, strict=True))
        return obs, act, ret, nxt, term, slot

    def _leave(self, rows: np.ndarray, first: int, next_observation: np.ndarray, terminal: np.ndarray):
        """The transition at window position ``first`` of ``rows``, its return up to the window's end."""
        span = np.arange(self.n) - first
        weight = np.where((span >= 0) & (span[None, :] < (self.length[rows] - first)[:, None]), 1.0, 0.0)
        discount = self.gamma ** np.maximum(span, 0)
        ret = np.sum(self.reward[rows] * weight * discount, axis=1).astype(np.float32)
        return (
            self.observation[rows, first],
            self.action[rows, first],
            ret,
            next_observation[rows].astype(np.float32),
            terminal,
            rows,
        )
