"""Policy files: a directory holding ``policy.json`` (metadata) and ``weights.safetensors``.

Weights are plain tensors in safetensors format, so loading never executes code from the file.
The metadata records what the policy needs (observation spec, action set, time step, network)
and the SHA-256 of the weights file; loading refuses a tampered, truncated or mismatched policy
with a :class:`PolicyError` whose message says what is wrong. Nothing here needs torch: weights
are read and written as numpy arrays, and a loaded policy runs :class:`NumpyNetwork`.
"""

from __future__ import annotations

import hashlib
from collections.abc import Mapping
from pathlib import Path
from typing import Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator
from safetensors import SafetensorError
from safetensors.numpy import load_file, save_file

from daa_service.core.actions import ActionSet
from daa_service.core.observation import OBSERVATION_CODE_VERSION, ObservationSpec
from daa_service.core.protection import PAPER, ProtectedVolume
from daa_service.core.validation import describe_validation_error, read_json_object
from daa_service.policy.spec import NetworkSpec, NumpyNetwork, WeightsMismatch

FORMAT_VERSION = 1
PolicyOutputs = Literal["q_values", "logits"]
"""What a network outputs: Q-values (a DQN's) or action logits (an imitation's); both flown greedily."""
METADATA_FILE = "policy.json"
WEIGHTS_FILE = "weights.safetensors"
INTRUDER_SPEED_KEYS = ("intruder_speed_mps", "crossing_speed_mps")
"""The fields of a training scenario that hold an intruder speed range (m/s)."""


class PolicyError(Exception):
    """A policy that cannot be used; the message is meant for the user."""


class Envelope(BaseModel):
    """The traffic a policy was trained for; outside it the service's monitor does not trust it."""

    model_config = ConfigDict(extra="forbid")

    ownship_speed_mps: tuple[float, float] = Field(description="Ownship ground speeds trained for.")
    intruder_speed_mps: tuple[float, float] = Field(description="Intruder ground speeds trained for.")
    max_intruders: int = Field(ge=1, description="Most intruders in one encounter.")
    protected_radius_m: float = Field(gt=0, description="Horizontal radius of the protected volume.")
    vertical_limit_m: float | None = Field(
        default=None, description="Half-height of the protected volume; None: the policy is horizontal only."
    )
    dt_s: float = Field(gt=0, description="Decision period.")

    @classmethod
    def from_scenario(
        cls, scenario: dict[str, Any], observed_intruders: int, protection: ProtectedVolume, dt_s: float
    ) -> Envelope | None:
        """The envelope of a training scenario as ``sim`` records it; None if it does not say.

        Intruder speeds span every intruder speed range the scenario draws from (the paper's
        crossing intruder has its own); the intruder count is the random scenario's
        ``max_intruders_k``, else the ``observed_intruders`` the network sees (a fixed geometry
        fills every slot)."""
        try:
            ranges = [scenario[key] for key in INTRUDER_SPEED_KEYS if key in scenario]
            return cls(
                ownship_speed_mps=tuple(scenario["ownship_speed_mps"]),
                intruder_speed_mps=(min(r[0] for r in ranges), max(r[1] for r in ranges)),
                max_intruders=int(scenario.get("max_intruders_k", observed_intruders)),
                protected_radius_m=protection.horizontal_m,
                vertical_limit_m=protection.vertical_m,
                dt_s=dt_s,
            )
        except (KeyError, TypeError, ValueError, IndexError):
            return None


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
    outputs: PolicyOutputs = Field(
        default="q_values", description="What the network outputs: q_values (DQN) or logits (imitation)."
    )
    scenario: dict[str, Any] = Field(default_factory=dict, description="Training scenario.")
    training: dict[str, Any] = Field(
        default_factory=dict, description="How it was trained: algorithm, configuration, data, seeds."
    )
    evaluation: dict[str, Any] = Field(default_factory=dict, description="Figures at save time.")
    envelope: Envelope | None = Field(
        default=None, description="What the policy was trained for; default: from the training scenario."
    )
    weights_sha256: str = ""

    @model_validator(mode="after")
    def _declare_envelope(self) -> PolicyMetadata:
        if self.envelope is None:
            self.envelope = Envelope.from_scenario(
                self.scenario, self.observation.max_intruders, self.protection, self.dt_s
            )
        return self


class Policy:
    """A network's weights with their metadata; its outputs and greedy actions for batches of observations."""

    def __init__(self, weights: Mapping[str, np.ndarray], metadata: PolicyMetadata) -> None:
        self.metadata = metadata
        self.weights = {name: np.asarray(value, dtype=np.float32) for name, value in weights.items()}
        self.forward = NumpyNetwork(metadata.network, self.weights)

    @classmethod
    def from_network(cls, network: Any, metadata: PolicyMetadata) -> Policy:
        """The policy of a trained torch module (anything with ``state_dict()`` of tensors)."""
        return cls(_numpy_state(network), metadata)

    @property
    def observation(self) -> ObservationSpec:
        return self.metadata.observation

    @property
    def actions(self) -> ActionSet:
        return self.metadata.actions

    def scores(self, observations: np.ndarray) -> np.ndarray:
        """The network's outputs (N, actions) for observations (N, size): ``metadata.outputs`` says what."""
        return self.forward(observations)

    def scores_one(self, observation: np.ndarray) -> np.ndarray:
        """The network's outputs (actions,) for one observation (size,), as :meth:`scores` of a batch."""
        return self.forward.one(observation)

    def act(self, observations: np.ndarray) -> np.ndarray:
        """Greedy action indices (N,)."""
        return np.argmax(self.scores(observations), axis=1)


def save_policy(path: str | Path, network: Any, metadata: PolicyMetadata) -> Path:
    """Write ``network`` (a torch module or a :class:`Policy`) and ``metadata`` into directory ``path``."""
    directory = Path(path)
    directory.mkdir(parents=True, exist_ok=True)
    weights = directory / WEIGHTS_FILE
    state = network.weights if isinstance(network, Policy) else _numpy_state(network)
    save_file({name: np.ascontiguousarray(value) for name, value in state.items()}, str(weights))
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
    try:
        return Policy(load_file(str(weights)), metadata)
    except (SafetensorError, WeightsMismatch, OSError) as error:
        raise PolicyError(f"policy {directory}: weights do not fit the recorded network: {error}") from None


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


def _numpy_state(network: Any) -> dict[str, np.ndarray]:
    return {name: tensor.detach().cpu().numpy() for name, tensor in network.state_dict().items()}
