"""Learning from demonstrations (DQfD, Hester et al. 2018) for the general policy.

A fraction of each episode's simulations is flown by a demonstrator (``oracle`` by default: it
knows the intruders' futures and avoids nearly every encounter, see :mod:`sim.controllers`)
instead of the ε-greedy network. Their transitions go to a replay memory of their own; every
gradient step then draws part of its minibatch from it and adds, on those transitions, the large-
margin loss

    J_E = mean over demonstrations of  max_a [Q(s, a) + margin · (a ≠ a_E)] - Q(s, a_E),

which makes the demonstrated action the greedy one by ``margin``, next to the usual TD loss (the
demonstrations' TD targets also teach their values). The network still learns from its own
flights, so it is a DQN that was shown the way, not a copy of the demonstrator.
"""

from __future__ import annotations

from typing import Literal

import numpy as np
import torch
from pydantic import BaseModel, ConfigDict, Field

from sim.controllers import make_controller
from sim.simulator import EncounterSimulator


class DemonstrationConfig(BaseModel):
    """Who demonstrates, how much, and how strongly the network is pulled towards it."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    controller: Literal["oracle", "geometric"] = Field(default="oracle", description="The demonstrator.")
    fraction: float = Field(
        default=0.25, gt=0, lt=1, description="Share of each episode's simulations it flies."
    )
    batch_fraction: float = Field(
        default=0.25, gt=0, lt=1, description="Share of each minibatch drawn from its transitions."
    )
    margin: float = Field(default=5.0, gt=0, description="Large-margin l(a_E, a) for a ≠ a_E.")
    loss_weight: float = Field(default=1.0, gt=0, description="Weight of J_E next to the TD loss.")


def large_margin_loss(q: torch.Tensor, expert_action: torch.Tensor, margin: float) -> torch.Tensor:
    """``mean(max_a [Q(s,a) + margin·(a≠a_E)] - Q(s,a_E))`` over a batch (B, A) of Q-values."""
    penalty = torch.full_like(q, margin)
    penalty.scatter_(1, expert_action[:, None], 0.0)
    expert_q = q.gather(1, expert_action[:, None]).squeeze(1)
    return ((q + penalty).max(dim=1).values - expert_q).mean()


class Demonstrator:
    """Flies the first ``fraction`` of a simulator's slots with the demonstrating controller."""

    def __init__(self, config: DemonstrationConfig, slots: int) -> None:
        self.config = config
        self.controller = make_controller(config.controller)
        self.slots = np.arange(slots) < max(1, round(config.fraction * slots))
        self._sim: EncounterSimulator | None = None

    def begin(self, sim: EncounterSimulator) -> None:
        """Plan for the encounters just loaded into ``sim``."""
        self._sim = sim
        self.controller.reset(sim)

    def override(self, action: np.ndarray) -> np.ndarray:
        """``action`` with the demonstrator's choice in its slots."""
        if self._sim is None:
            raise RuntimeError("Demonstrator.begin(sim) must come before override")
        return np.where(self.slots, self.controller.act(self._sim), action)
