"""The Q-network: a plain MLP from observation to one Q-value per action."""

from __future__ import annotations

from typing import Annotated, Literal

import torch
from pydantic import BaseModel, ConfigDict, Field
from torch import nn

PAPER_HIDDEN_LAYERS = (200, 400, 400, 100, 10)


class NetworkSpec(BaseModel):
    """Architecture of a Q-network, recorded in the policy file."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    input_size: int = Field(ge=1, description="Length of the observation vector.")
    output_size: int = Field(ge=2, description="Number of actions.")
    hidden_layers: tuple[Annotated[int, Field(ge=1)], ...] = Field(
        default=PAPER_HIDDEN_LAYERS, description="Units of each fully connected hidden layer."
    )
    activation: Literal["relu", "tanh"] = "relu"
    dueling: bool = Field(default=False, description="Split the last layer into value and advantage.")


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
