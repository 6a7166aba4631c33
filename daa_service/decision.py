"""Deciding: the live tracks as a :class:`TrafficPicture`, the policy's observation and action.

The observation is built by the policy's own spec (``daa_service.core.observation``), the same
code the simulator trains with, so the spec chooses and orders the intruders. The ownship sits
at the origin of the picture; its intended course is the course it held when avoidance began.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from torch import nn

from daa_service.core.geometry import wrap_angle_rad
from daa_service.core.observation import TrafficPicture
from daa_service.policy import Policy
from daa_service.policy.network import QNetwork
from daa_service.tracks import OwnshipState


@dataclass(frozen=True)
class Decision:
    observation: np.ndarray  # (size,) float32
    q_values: np.ndarray  # (actions,)
    action: int
    heading_change_rad: float
    climb_mps: float = 0.0  # commanded vertical speed, up positive (0 for a heading-only policy)


def traffic_picture(
    ownship: OwnshipState,
    intruder_position: np.ndarray,
    intruder_velocity: np.ndarray,
    intended_course_rad: float,
) -> TrafficPicture:
    """One encounter: the ownship at the origin, intruders at their relative east/north positions."""
    return TrafficPicture.single(
        own_position=np.zeros(2),
        own_velocity=ownship.velocity,
        intruder_position=intruder_position,
        intruder_velocity=intruder_velocity,
        intended_course_rad=intended_course_rad,
    )


class NumpyForward:
    """The policy's Q-network (:class:`QNetwork`) as numpy float32 matrix products.

    For one observation this costs a fraction of a torch call (whose per-module overhead
    dominates for small MLPs). It computes what torch computes, but sums may round differently
    in the last bits (measured on the shipped policies: within 1.2e-5 of 1 + the largest |Q|), so
    :class:`Decider` hands near-ties to torch: the action is always torch's.
    """

    def __init__(self, network: QNetwork) -> None:
        def weights(layer: nn.Linear) -> tuple[np.ndarray, np.ndarray]:
            weight = layer.weight.detach().cpu().numpy().astype(np.float32).T.copy()
            return weight, layer.bias.detach().cpu().numpy().astype(np.float32).copy()

        self.layers = [weights(m) for m in network.body if isinstance(m, nn.Linear)]
        self.activation = np.tanh if network.spec.activation == "tanh" else _relu
        self.head = weights(network.head)
        self.value = weights(network.value) if network.value is not None else None

    def __call__(self, observations: np.ndarray) -> np.ndarray:
        """Q-values (N, actions) for float32 observations (N, size)."""
        features = observations
        for weight, bias in self.layers:
            features = features @ weight
            features += bias
            features = self.activation(features)
        q = features @ self.head[0]
        q += self.head[1]
        if self.value is not None:
            q = (features @ self.value[0] + self.value[1]) + q - q.mean(axis=-1, keepdims=True)
        return q


NEAR_TIE = 1e-3
"""Best two Q-values closer than this times (1 + largest |Q|): torch decides (~80x the largest numpy
error seen; 0.5 % of the shipped policies' decisions on random encounters)."""


class Decider:
    """Runs the policy on a traffic picture (numpy forward when the network is a QNetwork)."""

    def __init__(self, policy: Policy) -> None:
        self.policy = policy
        self.spec = policy.observation
        self.dt_s = policy.metadata.dt_s
        network = policy.network
        self.forward = NumpyForward(network) if type(network) is QNetwork else None
        self.torch_decisions = 0
        """Decisions taken by torch: no numpy forward, or a near-tie."""

    def decide(self, picture: TrafficPicture) -> Decision:
        observation = self.spec.build(picture)
        q_values = self._q_values(observation)
        action = int(np.argmax(q_values))
        change = float(self.policy.actions.heading_change_rad(action))
        climb = float(np.nan_to_num(self.policy.actions.climb_mps(action)))
        return Decision(observation[0], q_values, action, change, climb)

    def _q_values(self, observation: np.ndarray) -> np.ndarray:
        if self.forward is not None:
            q_values = self.forward(observation)[0]
            second, best = np.partition(q_values, -2)[-2:]
            if best - second >= NEAR_TIE * (1.0 + float(np.abs(q_values).max())):
                return q_values
        self.torch_decisions += 1
        return self.policy.q_values(observation)[0]


def _relu(x: np.ndarray) -> np.ndarray:
    return np.maximum(x, 0.0, out=x)


def turned(heading_rad: float, change_rad: float) -> float:
    """A heading in [0, 2π) after a clockwise change."""
    return float(wrap_angle_rad(heading_rad + change_rad) % (2.0 * np.pi))
