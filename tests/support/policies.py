"""The shipped policies as tests need them, and small policies made for a test."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from daa_service.core.actions import ActionSet
from daa_service.core.observation import RelativePositionSpec
from daa_service.core.protection import PAPER
from daa_service.policy import Policy, PolicyMetadata, load_policy, save_policy
from daa_service.policy.network import NetworkSpec, QNetwork
from daa_service.policy.policy_file import PolicyOutputs

POLICIES = Path(__file__).resolve().parents[2] / "policies"
SHIPPED = ("general", "general-dqfd", "general-f3442", "general-nmac", "head-on", "head-on-crossing")
RIGHT_TURN = 4  # +10° in the paper's action set


def shipped_policy(name: str) -> Path:
    """The directory of a shipped policy; a missing one fails the test (it is part of the product)."""
    path = POLICIES / name
    if not (path / "policy.json").is_file() or not (path / "weights.safetensors").is_file():
        pytest.fail(f"policies/{name} is shipped but missing: rebuild it with its command in docs/results.md")
    return path


def fixed_action_policy(
    directory: Path,
    action: int = RIGHT_TURN,
    spec=None,
    actions: ActionSet | None = None,
    protection=PAPER,
    outputs: PolicyOutputs = "q_values",
) -> Policy:
    """A policy whose outputs (``outputs`` says what they are) always prefer ``action``: every
    weight zero, the bias decides."""
    spec, actions = spec or RelativePositionSpec(), actions or ActionSet()
    network = QNetwork(NetworkSpec(input_size=spec.size, output_size=actions.size, hidden_layers=(8,)))
    with torch.no_grad():
        for parameter in network.parameters():
            parameter.zero_()
        network.head.bias[action] = 1.0
    metadata = PolicyMetadata(
        observation=spec,
        actions=actions,
        dt_s=1.0,
        protection=protection,
        network=network.spec,
        outputs=outputs,
    )
    save_policy(directory, network, metadata)
    return load_policy(directory)
