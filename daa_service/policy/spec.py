"""The Q-network's architecture as recorded in the policy file, and its numpy forward pass.

The runtime evaluates policies with :class:`NumpyNetwork` alone (no torch): fully connected
layers as float32 matrix products. Training builds the same architecture in torch
(:class:`daa_service.policy.network.QNetwork`); both name their weights alike (``body.<i>``,
``head``, ``value``), so a safetensors file written by one is read by the other.
"""

from __future__ import annotations

import threading
from collections.abc import Mapping
from typing import Annotated, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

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

    def weight_shapes(self) -> dict[str, tuple[int, ...]]:
        """Every tensor of the network by name, with its shape (``weight`` is (out, in))."""
        shapes: dict[str, tuple[int, ...]] = {}
        width = self.input_size
        for index, units in enumerate(self.hidden_layers):
            shapes[f"body.{2 * index}.weight"] = (units, width)
            shapes[f"body.{2 * index}.bias"] = (units,)
            width = units
        shapes["head.weight"] = (self.output_size, width)
        shapes["head.bias"] = (self.output_size,)
        if self.dueling:
            shapes["value.weight"] = (1, width)
            shapes["value.bias"] = (1,)
        return shapes


class WeightsMismatch(ValueError):
    """Weights whose names or shapes are not those of the network spec."""


class NumpyNetwork:
    """The forward pass of a :class:`NetworkSpec` network in numpy float32; Q = V + A - mean(A) if dueling."""

    def __init__(self, spec: NetworkSpec, weights: Mapping[str, np.ndarray]) -> None:
        expected = spec.weight_shapes()
        missing = sorted(set(expected) - set(weights))
        unexpected = sorted(set(weights) - set(expected))
        if missing or unexpected:
            raise WeightsMismatch(f"missing tensors {missing}, unexpected tensors {unexpected}")
        for name, shape in expected.items():
            if tuple(weights[name].shape) != shape:
                raise WeightsMismatch(
                    f"tensor {name} has shape {tuple(weights[name].shape)}, the network needs {shape}"
                )
        self.spec = spec

        def layer(name: str) -> tuple[np.ndarray, np.ndarray]:
            weight = np.ascontiguousarray(np.asarray(weights[f"{name}.weight"], dtype=np.float32).T)
            return weight, np.asarray(weights[f"{name}.bias"], dtype=np.float32).copy()

        self.layers = [layer(f"body.{2 * i}") for i in range(len(spec.hidden_layers))]
        self.activation = np.tanh if spec.activation == "tanh" else _relu
        self.head = layer("head")
        self.value = layer("value") if spec.dueling else None
        self._local = threading.local()

    def __getstate__(self) -> dict:
        return {name: value for name, value in self.__dict__.items() if name != "_local"}  # per process

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self._local = threading.local()

    def _buffers(self, rows: int) -> list[np.ndarray]:
        """The hidden layers' outputs for ``rows`` observations: rows of arrays kept between calls
        (per thread), as a fresh megabyte per layer and call costs about a fifth of the pass."""
        kept = getattr(self._local, "buffers", None)
        if kept is None or len(kept[0]) < rows:
            kept = [np.empty((rows, units), dtype=np.float32) for units in self.spec.hidden_layers]
            self._local.buffers = kept
        return [buffer[:rows] for buffer in kept]

    def __call__(self, observations: np.ndarray) -> np.ndarray:
        """Q-values (N, actions) for observations (N, size)."""
        features = np.asarray(observations, dtype=np.float32)
        for buffer, (weight, bias) in zip(self._buffers(len(features)), self.layers, strict=True):
            features = np.matmul(features, weight, out=buffer)
            features += bias
            features = self.activation(features, out=features)
        q = features @ self.head[0]
        q += self.head[1]
        if self.value is not None:
            q = (features @ self.value[0] + self.value[1]) + q - q.mean(axis=-1, keepdims=True)
        return q

    def one(self, observation: np.ndarray) -> np.ndarray:
        """Q-values (actions,) for one observation (size,): the same layers as vector-matrix products,
        which cost about two thirds of a batch of one."""
        features = np.asarray(observation, dtype=np.float32)
        for weight, bias in self.layers:
            features = np.dot(features, weight)
            features += bias
            features = self.activation(features, out=features)
        q = np.dot(features, self.head[0])
        q += self.head[1]
        if self.value is not None:
            q = (np.dot(features, self.value[0]) + self.value[1]) + q - q.mean(keepdims=True)
        return q


def _relu(x: np.ndarray, out: np.ndarray) -> np.ndarray:
    return np.maximum(x, 0.0, out=out)
