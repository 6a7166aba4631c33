"""The runtime's numpy network computes the Q-values of the torch network it was trained as."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from daa_service.core.observation import Encounter, RelativePositionSpec, RelativeStateSpec
from daa_service.decision import Decider
from daa_service.policy import Policy, PolicyMetadata, load_policy
from daa_service.policy.network import NetworkSpec, QNetwork
from daa_service.policy.spec import NumpyNetwork, WeightsMismatch

ROOT = Path(__file__).resolve().parents[1]
torch.set_num_threads(1)
SHIPPED = ("head-on", "head-on-crossing", "general", "general-dqfd")


def _networks() -> dict[str, tuple[QNetwork, PolicyMetadata]]:
    """Each shipped policy as a torch network, and two random networks of the other kinds."""
    networks = {}
    for name in SHIPPED:
        policy = load_policy(ROOT / "policies" / name)
        network = QNetwork(policy.metadata.network)
        network.load_state_dict({k: torch.from_numpy(v.copy()) for k, v in policy.weights.items()})
        networks[name] = (network.eval(), policy.metadata)
    torch.manual_seed(0)
    for spec, activation, dueling in (
        (RelativePositionSpec(), "tanh", False),
        (RelativeStateSpec(), "relu", True),
    ):
        network = QNetwork(
            NetworkSpec(input_size=spec.size, output_size=5, activation=activation, dueling=dueling)
        )
        metadata = PolicyMetadata(observation=spec, dt_s=1.0, network=network.spec)
        networks[f"{spec.kind}-{activation}-dueling={dueling}"] = (network.eval(), metadata)
    return networks


NETWORKS = _networks()


def _encounters(rng: np.random.Generator, count: int) -> list[Encounter]:
    """Encounters like the scenarios': intruders within 2 km, closing or passing, 1-3 of them."""
    encounters = []
    for _ in range(count):
        k = int(rng.integers(1, 4))
        encounters.append(
            Encounter(
                own_velocity=rng.uniform(-15, 15, 2),
                intended_course_rad=float(rng.uniform(0, 2 * np.pi)),
                intruder_position=rng.uniform(-2000, 2000, (k, 2)),
                intruder_velocity=rng.uniform(-20, 20, (k, 2)),
            )
        )
    return encounters


@pytest.mark.parametrize("name", list(NETWORKS))
def test_numpy_q_values_match_torch(name):
    network, metadata = NETWORKS[name]
    policy = Policy.from_network(network, metadata)
    rng = np.random.default_rng(1)
    observations = np.concatenate([metadata.observation.build(e.picture()) for e in _encounters(rng, 2000)])
    wide = rng.normal(0.0, 3.0, observations.shape).astype(np.float32)  # beyond the usual ranges too
    for batch in (observations, wide):
        with torch.inference_mode():
            expected = network(torch.from_numpy(batch)).numpy()
        got = policy.scores(batch)
        scale = 1.0 + np.abs(expected).max(axis=1, keepdims=True)
        # float32 sums in another order: a few ulps of the largest |Q| (measured ≤ 1.2e-5)
        assert (np.abs(got - expected) / scale).max() < 5e-5
    decider = Decider(policy)
    for one in _encounters(rng, 100):
        decision = decider.decide(one)
        assert decision.action == int(np.argmax(decision.scores))
        expected = policy.scores(metadata.observation.build(one.picture()))[0]
        np.testing.assert_array_equal(decision.scores, expected)


def test_the_numpy_network_refuses_weights_of_another_shape():
    spec = NetworkSpec(input_size=4, output_size=3, hidden_layers=(8,))
    state = {k: v.detach().numpy() for k, v in QNetwork(spec).state_dict().items()}
    with pytest.raises(WeightsMismatch, match=r"head.weight has shape \(3, 8\), the network needs \(4, 8\)"):
        NumpyNetwork(spec.model_copy(update={"output_size": 4}), state)
    with pytest.raises(WeightsMismatch, match="missing tensors"):
        NumpyNetwork(spec.model_copy(update={"dueling": True}), state)
