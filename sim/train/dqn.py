"""The DQN algorithm, apart from the network: ε schedule, replay memory, TD target, learner.

Everything here is small and testable on its own; :mod:`sim.train.loop`, the DQN's episode loop, wires it
to the simulator.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, fields
from functools import partial
from typing import Literal

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

from daa_service.policy.network import QNetwork
from sim.train.demonstrations import large_margin_loss


def epsilon_at(episode: int, start: float, end: float, decay_episodes: int, step_episodes: int) -> float:
    """ε of ``episode``: linear from ``start`` to ``end`` over ``decay_episodes``, held for ``step_episodes``.

    ε changes only at multiples of ``step_episodes`` (the paper steps it every 5 episodes) and stays
    at ``end`` from episode ``decay_episodes`` on.
    """
    stepped = (episode // step_episodes) * step_episodes
    fraction = min(1.0, stepped / decay_episodes) if decay_episodes > 0 else 1.0
    return start + fraction * (end - start)


@dataclass(frozen=True)
class Batch:
    """A minibatch of transitions as tensors."""

    observation: torch.Tensor  # (B, size) float32
    action: torch.Tensor  # (B,) int64
    reward: torch.Tensor  # (B,) float32
    next_observation: torch.Tensor  # (B, size) float32
    terminal: torch.Tensor  # (B,) float32, 1 where the episode ended (no bootstrap)
    weight: torch.Tensor | None = None  # (B,) float32 importance weights of the TD loss (None: all 1)
    lost: torch.Tensor | None = None  # (B,) bool, True for a transition of an encounter that lost separation


class ReplayBuffer:
    """A ring buffer of the last ``capacity`` transitions, sampled with replacement.

    Uniformly, unless some transitions are marked (:meth:`mark`: those of an encounter that lost
    separation) and ``marked_weight`` > 1: then a marked transition is drawn ``marked_weight`` times
    as often as another, and each sampled transition carries the importance weight
    ``(N·P(i))^-importance_exponent`` divided by the batch's largest (prioritised replay, Schaul et
    al. 2016): 1 undoes the oversampling's bias in the TD loss, 0 keeps it.
    """

    def __init__(
        self,
        capacity: int,
        observation_size: int,
        rng: np.random.Generator,
        marked_weight: float = 1.0,
        importance_exponent: float = 1.0,
    ) -> None:
        self.capacity = capacity
        self.rng = rng
        self.marked_weight = marked_weight
        self.importance_exponent = importance_exponent
        self.encounter = np.full(capacity, -1, dtype=np.int64)
        self.marked = np.zeros(capacity, dtype=bool)
        self.observation = np.zeros((capacity, observation_size), dtype=np.float32)
        self.next_observation = np.zeros((capacity, observation_size), dtype=np.float32)
        self.action = np.zeros(capacity, dtype=np.int64)
        self.reward = np.zeros(capacity, dtype=np.float32)
        self.terminal = np.zeros(capacity, dtype=np.float32)
        self._next = 0
        self._size = 0

    def __len__(self) -> int:
        return self._size

    def add(
        self,
        observation: np.ndarray,
        action: np.ndarray,
        reward: np.ndarray,
        next_observation: np.ndarray,
        terminal: np.ndarray,
        encounter: np.ndarray | None = None,
    ) -> None:
        """Append a batch of transitions (first axis), overwriting the oldest when full.

        ``encounter``: an id per transition of the encounter it was flown in (for :meth:`mark`).
        """
        count = len(action)
        if encounter is None:
            encounter = np.full(count, -1, dtype=np.int64)
        if count > self.capacity:  # only the newest ``capacity`` would survive
            keep = slice(count - self.capacity, count)
            observation, action, reward = observation[keep], action[keep], reward[keep]
            next_observation, terminal, encounter = next_observation[keep], terminal[keep], encounter[keep]
            count = self.capacity
        index = (self._next + np.arange(count)) % self.capacity
        self.encounter[index] = encounter
        self.marked[index] = False
        self.observation[index] = observation
        self.action[index] = action
        self.reward[index] = reward
        self.next_observation[index] = next_observation
        self.terminal[index] = terminal
        self._next = (self._next + count) % self.capacity
        self._size = min(self.capacity, self._size + count)

    def mark(self, encounters: np.ndarray) -> None:
        """Mark every stored transition of these encounter ids."""
        stored = slice(0, self._size)
        self.marked[stored] |= np.isin(self.encounter[stored], encounters) & (self.encounter[stored] >= 0)

    def sample(self, batch_size: int) -> Batch:
        """``batch_size`` transitions drawn (with replacement) from those stored, as the class says."""
        if self._size == 0:
            raise ValueError("cannot sample an empty replay buffer")
        marked = np.flatnonzero(self.marked[: self._size]) if self.marked_weight > 1 else np.zeros(0)
        weight = None
        if len(marked) == 0:
            index = self.rng.integers(0, self._size, size=batch_size)
        else:
            others = np.flatnonzero(~self.marked[: self._size])
            marked_share = self.marked_weight * len(marked)
            total = marked_share + len(others)
            from_marked = self.rng.random(batch_size) * total < marked_share
            pick = self.rng.random(batch_size)
            index = marked[(pick * len(marked)).astype(np.int64)]
            if len(others):
                index = np.where(from_marked, index, others[(pick * len(others)).astype(np.int64)])
            probability = np.where(from_marked, self.marked_weight, 1.0) / total
            importance = (self._size * probability) ** -self.importance_exponent
            weight = torch.from_numpy((importance / importance.max()).astype(np.float32))
        return Batch(
            observation=torch.from_numpy(self.observation[index]),
            action=torch.from_numpy(self.action[index]),
            reward=torch.from_numpy(self.reward[index]),
            next_observation=torch.from_numpy(self.next_observation[index]),
            terminal=torch.from_numpy(self.terminal[index]),
            weight=weight,
            lost=torch.from_numpy(self.marked[index]),
        )


def td_target(
    reward: torch.Tensor,
    terminal: torch.Tensor,
    next_q_target: torch.Tensor,
    gamma: float,
    next_q_online: torch.Tensor | None = None,
) -> torch.Tensor:
    """``r + γ (1 - terminal) Q̂(s', a*)``.

    DQN: ``a* = argmax Q_target(s')``. Double DQN (``next_q_online`` given): ``a*`` is chosen by
    the online network and evaluated by the target network, which curbs overestimation.
    """
    chooser = next_q_target if next_q_online is None else next_q_online
    best = chooser.argmax(dim=1, keepdim=True)
    next_value = next_q_target.gather(1, best).squeeze(1)
    return reward + gamma * (1.0 - terminal) * next_value


@torch.no_grad()
def update_target(target: nn.Module, online: nn.Module, tau: float) -> None:
    """Polyak update ``θ⁻ ← τ θ + (1 - τ) θ⁻``; ``tau = 1`` copies the online weights."""
    for target_param, param in zip(target.parameters(), online.parameters(), strict=True):
        target_param.mul_(1.0 - tau).add_(param, alpha=tau)


class DQNLearner:
    """Online and target Q-networks, Adam, and one gradient step on a minibatch."""

    def __init__(
        self,
        network: QNetwork,
        learning_rate: float,
        gamma: float,
        double_dqn: bool = False,
        loss: Literal["mse", "huber"] = "mse",
        max_grad_norm: float | None = None,
        target_update_period: int = 100,
        tau: float = 1.0,
        start_margin: float = 1.0,
        start_margin_weight: float = 0.0,
        start_margin_where_lost: bool = True,
    ) -> None:
        self.online = network
        self.target = copy.deepcopy(network).requires_grad_(False)
        # With start_margin_weight: a frozen copy of the starting network, whose greedy action every
        # state of a minibatch is pulled towards (the large-margin loss).
        self.start = copy.deepcopy(network).requires_grad_(False) if start_margin_weight else None
        self.start_margin = start_margin
        self.start_margin_weight = start_margin_weight
        self.start_margin_where_lost = start_margin_where_lost
        self.optimizer = torch.optim.Adam(network.parameters(), lr=learning_rate, fused=True)
        self.gamma = gamma
        self.double_dqn = double_dqn
        self.loss_fn = F.smooth_l1_loss if loss == "huber" else F.mse_loss
        self.max_grad_norm = max_grad_norm
        self.target_update_period = target_update_period
        self.tau = tau
        self.updates = 0

    def update(
        self,
        batch: Batch | None,
        demonstrations: Batch | None = None,
        margin: float = 0.0,
        margin_weight: float = 0.0,
    ) -> float:
        """One gradient step on ``batch``; updates the target network every period. Returns the loss.

        ``demonstrations`` join the TD loss and add ``margin_weight`` times the large-margin loss
        (:func:`sim.train.demonstrations.large_margin_loss`) towards their actions; ``batch`` may be
        None then (learning from demonstrations alone). With ``start_margin_weight`` every state adds
        that times the large-margin loss towards the starting network's greedy action (without
        ``start_margin_where_lost``, only the states of encounters that kept separation).
        """
        if batch is None:
            if demonstrations is None:
                raise ValueError("an update needs a batch or demonstrations")
            batch = demonstrations
        elif demonstrations is not None:
            batch = _joined(batch, demonstrations)
        with torch.no_grad():
            next_q_target = self.target(batch.next_observation)
            next_q_online = self.online(batch.next_observation) if self.double_dqn else None
            target = td_target(batch.reward, batch.terminal, next_q_target, self.gamma, next_q_online)
            start_action = None if self.start is None else self.start(batch.observation).argmax(dim=1)
        q_all = self.online(batch.observation)
        q = q_all.gather(1, batch.action[:, None]).squeeze(1)
        if batch.weight is None:
            loss = self.loss_fn(q, target)
        else:
            loss = (batch.weight * self.loss_fn(q, target, reduction="none")).mean()
        if demonstrations is not None:
            expert = q_all[len(batch.action) - len(demonstrations.action) :]
            loss = loss + margin_weight * large_margin_loss(expert, demonstrations.action, margin)
        if start_action is not None:
            held = None
            if not self.start_margin_where_lost and batch.lost is not None:
                held = ~batch.lost
            loss = loss + self.start_margin_weight * large_margin_loss(
                q_all, start_action, self.start_margin, held
            )
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        if self.max_grad_norm is not None:
            nn.utils.clip_grad_norm_(self.online.parameters(), self.max_grad_norm)
        self.optimizer.step()
        self.updates += 1
        if self.updates % self.target_update_period == 0:
            update_target(self.target, self.online, self.tau)
        return float(loss.detach())

    @torch.no_grad()
    def q_values(self, observation: np.ndarray) -> np.ndarray:
        """Online Q-values (N, actions) of observations (N, size)."""
        return self.online(torch.from_numpy(observation)).numpy()


def _joined(first: Batch, second: Batch) -> Batch:
    """The two minibatches as one; where only one has importance weights (or lost marks), the other's
    are 1 (not lost)."""
    joined = {}
    for field in fields(Batch):
        one, other = getattr(first, field.name), getattr(second, field.name)
        if one is None and other is None:
            continue
        if one is None or other is None:
            fill = torch.ones if field.name == "weight" else partial(torch.zeros, dtype=torch.bool)
            one = fill(len(first.action)) if one is None else one
            other = fill(len(second.action)) if other is None else other
        joined[field.name] = torch.cat([one, other])
    return Batch(**joined)
