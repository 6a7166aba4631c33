"""Policy files: a directory holding ``policy.json`` (metadata) and ``weights.safetensors``.

Weights are plain tensors in safetensors format, so loading never executes code from the file.
The metadata records what the policy needs (observation spec, action set, time step, network)
and the SHA-256 of the weights file; loading refuses a tampered, truncated or mismatched policy
with a :class:`PolicyError` whose message says what is wrong.
"""

from __future__ import annotations

import hashlib
from pathlib import Path
from typing import Any

import numpy as np
import torch
from pydantic import BaseModel, ConfigDict, Field, ValidationError
from safetensors import SafetensorError
from safetensors.torch import load_file, save_file

from daa_service.core.actions import ActionSet
from daa_service.core.observation import OBSERVATION_CODE_VERSION, ObservationSpec
from daa_service.core.protection import PAPER, ProtectedVolume
from daa_service.core.validation import describe_validation_error, read_json_object
from daa_service.policy.network import NetworkSpec, QNetwork

FORMAT_VERSION = 1
METADATA_FILE = "policy.json"
WEIGHTS_FILE = "weights.safetensors"


class PolicyError(Exception):
    """A policy that cannot be used; the message is meant for the user."""


class PolicyMetadata(BaseModel):
    """Everything a consumer needs to use the weights correctly."""

    model_config = ConfigDict(extra="forbid")

    format_version: int = FORMAT_VERSION
    observation: ObservationSpec
    actions: ActionSet = ActionSet()
    dt_s: float = Field(gt=0, description="Policy time step: one decision per dt_s seconds.")
    protection: ProtectedVolume = Field(
        default=PAPER, description="The protected volume the policy was trained to keep clear of."
    )
    network: NetworkSpec
    scenario: dict[str, Any] = Field(default_factory=dict, description="Training scenario.")
    training: dict[str, Any] = Field(default_factory=dict, description="Training configuration.")
    evaluation: dict[str, Any] = Field(default_factory=dict, description="Figures at save time.")
    weights_sha256: str = ""


class Policy:
    """A loaded Q-network with its metadata; picks greedy actions for batches of observations."""

    def __init__(self, network: QNetwork, metadata: PolicyMetadata) -> None:
        self.network = network.eval()
        self.metadata = metadata

    @property
    def observation(self) -> ObservationSpec:
        return self.metadata.observation

    @property
    def actions(self) -> ActionSet:
        return self.metadata.actions

    @torch.inference_mode()
    def q_values(self, observations: np.ndarray) -> np.ndarray:
        """Q-values (N, actions) for observations (N, size)."""
        tensor = torch.from_numpy(np.ascontiguousarray(observations, dtype=np.float32))
        return self.network(tensor).numpy()

    def act(self, observations: np.ndarray) -> np.ndarray:
        """Greedy action indices (N,)."""
        return np.argmax(self.q_values(observations), axis=1)


def save_policy(path: str | Path, network: QNetwork, metadata: PolicyMetadata) -> Path:
    """Write ``network`` and ``metadata`` into the directory ``path`` (created if needed)."""
    directory = Path(path)
    directory.mkdir(parents=True, exist_ok=True)
    weights = directory / WEIGHTS_FILE
    state = {name: tensor.detach().cpu().contiguous() for name, tensor in network.state_dict().items()}
    save_file(state, str(weights))
    metadata = metadata.model_copy(update={"weights_sha256": _sha256(weights)})
    (directory / METADATA_FILE).write_text(metadata.model_dump_json(indent=2) + "\n")
    return directory


def load_policy(path: str | Path) -> Policy:
    """Load and check a policy directory; raise :class:`PolicyError` on any problem."""
    directory = Path(path)
    if not directory.is_dir():
        raise PolicyError(
            f"policy {directory}: not a directory (a policy is a directory holding "
            f"{METADATA_FILE} and {WEIGHTS_FILE})"
        )
    metadata = _read_metadata(directory)
    weights = directory / WEIGHTS_FILE
    if not weights.is_file():
        raise PolicyError(f"policy {directory}: {WEIGHTS_FILE} is missing")
    if _sha256(weights) != metadata.weights_sha256:
        raise PolicyError(
            f"policy {directory}: {WEIGHTS_FILE} does not match the SHA-256 recorded "
            "in its metadata (tampered or truncated)"
        )
    network = QNetwork(metadata.network)
    try:
        state = load_file(str(weights))
        network.load_state_dict(state, strict=True)
    except (SafetensorError, RuntimeError, OSError) as error:
        problem = " ".join(str(error).split())  # torch lists each mismatch on a line of its own
        raise PolicyError(f"policy {directory}: weights do not fit the recorded network: {problem}") from None
    return Policy(network, metadata)


def _read_metadata(directory: Path) -> PolicyMetadata:
    try:
        raw = read_json_object(directory / METADATA_FILE)
    except ValueError as error:
        raise PolicyError(f"policy {directory}: {METADATA_FILE}: {error}") from None
    if raw.get("format_version") != FORMAT_VERSION:
        raise PolicyError(
            f"policy {directory}: format version {raw.get('format_version')!r} is not "
            f"supported (this program reads version {FORMAT_VERSION})"
        )
    try:
        metadata = PolicyMetadata.model_validate(raw)
    except ValidationError as error:
        problem = describe_validation_error(error)
        raise PolicyError(f"policy {directory}: invalid metadata: {problem}") from None
    spec = metadata.observation
    if spec.code_version != OBSERVATION_CODE_VERSION:
        raise PolicyError(
            f"policy {directory}: trained with observation code version "
            f"{spec.code_version}, this program builds version {OBSERVATION_CODE_VERSION}"
        )
    if metadata.network.input_size != spec.size:
        raise PolicyError(
            f"policy {directory}: network takes {metadata.network.input_size} inputs "
            f"but its observation spec ({spec.kind}, {spec.max_intruders} intruders) "
            f"builds {spec.size}"
        )
    if metadata.network.output_size != metadata.actions.size:
        raise PolicyError(
            f"policy {directory}: network has {metadata.network.output_size} outputs "
            f"for {metadata.actions.size} actions"
        )
    return metadata


def _sha256(file: Path) -> str:
    return hashlib.sha256(file.read_bytes()).hexdigest()
