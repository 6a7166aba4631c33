"""The Q-network in torch, for training: the architecture of :class:`NetworkSpec` as a module.

The runtime never imports this module (it evaluates policies with
:class:`daa_service.policy.spec.NumpyNetwork`); training and tests do.
"""

from __future__ import annotations

import torch
from torch import nn

from daa_service.policy.spec import PAPER_HIDDEN_LAYERS, NetworkSpec

__all__ = ["PAPER_HIDDEN_LAYERS", "NetworkSpec", "QNetwork"]

_ACTIVATIONS = {"relu": nn.ReLU, "tanh": nn.Tanh}


class QNetwork(nn.Module):
    """Fully connected layers; with ``dueling``, Q = V + A - mean(A)."""

    def __init__(self, spec: NetworkSpec) -> None:
        super().__init__()
        self.spec = spec
        layers: list[nn.Module] = []
        width = spec.input_size
        for units in spec.hidden_layers:
            layers += [nn.Linear(width, units), _ACTIVATIONS[spec.activation]()]
            width = units
        self.body = nn.Sequential(*layers)
        self.head = nn.Linear(width, spec.output_size)
        self.value = nn.Linear(width, 1) if spec.dueling else None

    def forward(self, observation: torch.Tensor) -> torch.Tensor:
        features = self.body(observation)
        q = self.head(features)
        if self.value is not None:
            q = self.value(features) + q - q.mean(dim=-1, keepdim=True)
        return q
