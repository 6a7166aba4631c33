"""Learning from demonstrations (DQfD, Hester et al. 2018) for the general policy.

A demonstrator (``oracle``: it knows the intruders' futures and plans each encounter once for
``clearance_m``; ``oracle-replanning``: the same planner replanning from every state, the DAgger
teacher, far slower; ``oracle-teacher``: its compiled form without the beam search, the teacher
of the 3-D policies; see :mod:`sim.controllers`) flies ``pretrain_encounters`` before training and a
fraction of each episode's simulations instead of the ε-greedy network. Its transitions go to a
replay memory of their own; ``pretrain_updates`` gradient steps learn from it alone before the
first episode (DQfD's pre-training phase), and every later step draws part of its minibatch from
it and adds, on those transitions, the large-margin loss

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

from sim.controllers import OracleController, ReplanningOracle, Situation, TeacherOracle, make_controller
from sim.simulator import EncounterSimulator


class DemonstrationConfig(BaseModel):
    """Who demonstrates, how much, and how strongly the network is pulled towards it."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    controller: Literal["oracle", "oracle-replanning", "oracle-teacher", "geometric"] = Field(
        default="oracle", description="The demonstrator."
    )
    clearance_m: float = Field(
        default=80.0,
        gt=0,
        description="Range the oracles' plans keep from every intruder, metres (the volume scaled alike).",
    )
    fraction: float = Field(
        default=0.25, ge=0, lt=1, description="Share of each episode's simulations it flies."
    )
    batch_fraction: float = Field(
        default=0.25, gt=0, lt=1, description="Share of each minibatch drawn from its transitions."
    )
    margin: float = Field(default=5.0, gt=0, description="Large-margin l(a_E, a) for a ≠ a_E.")
    loss_weight: float = Field(default=1.0, gt=0, description="Weight of J_E next to the TD loss.")
    pretrain_encounters: int = Field(
        default=0, ge=0, description="Encounters it flies into its memory before the first episode."
    )
    pretrain_updates: int = Field(
        default=0, ge=0, description="Gradient steps on its transitions alone before the first episode."
    )


def large_margin_loss(
    q: torch.Tensor, expert_action: torch.Tensor, margin: float, where: torch.Tensor | None = None
) -> torch.Tensor:
    """``mean(max_a [Q(s,a) + margin·(a≠a_E)] - Q(s,a_E))`` over a batch (B, A) of Q-values; with
    ``where`` (B,) bool, the sum over those states divided by B."""
    penalty = torch.full_like(q, margin)
    penalty.scatter_(1, expert_action[:, None], 0.0)
    expert_q = q.gather(1, expert_action[:, None]).squeeze(1)
    excess = (q + penalty).max(dim=1).values - expert_q
    return excess.mean() if where is None else (excess * where).mean()


class Demonstrator:
    """Flies the first ``fraction`` of a simulator's slots (all of them with ``everyone``) with the
    demonstrating controller."""

    def __init__(self, config: DemonstrationConfig, slots: int, everyone: bool = False) -> None:
        self.config = config
        self.controller = make_controller(config.controller)
        shown = slots if everyone else round(config.fraction * slots)
        self.slots = np.arange(slots) < shown
        self._sim: EncounterSimulator | None = None

    def begin(self, sim: EncounterSimulator) -> None:
        """Plan for the encounters just loaded into ``sim``."""
        self._sim = sim
        clearance = self.config.clearance_m / sim.protection.horizontal_m  # in the volume's units
        if isinstance(self.controller, TeacherOracle):
            self.controller = TeacherOracle(clearance)
        elif isinstance(self.controller, ReplanningOracle):
            self.controller = ReplanningOracle(clearance)
        elif isinstance(self.controller, OracleController):
            self.controller = OracleController(clearance=clearance)
        self.controller.reset(sim)

    def override(self, action: np.ndarray) -> np.ndarray:
        """``action`` with the demonstrator's choice in its slots."""
        sim = self._sim
        if sim is None:
            raise RuntimeError("Demonstrator.begin(sim) must come before override")
        if not isinstance(self.controller, ReplanningOracle):
            return np.where(self.slots, self.controller.act(sim), action)
        shown = np.nonzero(self.slots & ~sim.done)[0]  # it plans afresh each step: only where it flies
        chosen = action.copy()
        chosen[shown] = self.controller.actions_for(Situation.of(sim, shown))
        return chosen
