"""The service's numpy forward of the Q-network computes torch's Q-values and never takes another action."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from daa_service.core.observation import RelativePositionSpec, RelativeStateSpec, TrafficPicture
from daa_service.decision import Decider, NumpyForward
from daa_service.policy import Policy, PolicyMetadata, load_policy
from daa_service.policy.network import NetworkSpec, QNetwork

ROOT = Path(__file__).resolve().parents[1]
torch.set_num_threads(1)


def _policies() -> dict[str, Policy]:
    policies = {}
    for name in ("head-on", "head-on-crossing", "general"):
        if (ROOT / "policies" / name / "policy.json").is_file():
            policies[name] = load_policy(ROOT / "policies" / name)
    torch.manual_seed(0)
    for spec, activation, dueling in (
        (RelativePositionSpec(), "tanh", False),
        (RelativeStateSpec(), "relu", True),
    ):
        network = QNetwork(
            NetworkSpec(input_size=spec.size, output_size=5, activation=activation, dueling=dueling)
        )
        policies[f"{spec.kind}-{activation}-dueling={dueling}"] = Policy(
            network, PolicyMetadata(observation=spec, dt_s=1.0, network=network.spec)
        )
    return policies


POLICIES = _policies()


def _pictures(rng: np.random.Generator, count: int) -> list[TrafficPicture]:
    """Encounters like the scenarios': intruders within 2 km, closing or passing, 1-3 of them."""
    pictures = []
    for _ in range(count):
        k = int(rng.integers(1, 4))
        pictures.append(
            TrafficPicture.single(
                own_position=np.zeros(2),
                own_velocity=rng.uniform(-15, 15, 2),
                intruder_position=rng.uniform(-2000, 2000, (k, 2)),
                intruder_velocity=rng.uniform(-20, 20, (k, 2)),
                intended_course_rad=float(rng.uniform(0, 2 * np.pi)),
            )
        )
    return pictures


@pytest.mark.parametrize("name", list(POLICIES))
def test_numpy_q_values_match_torch_and_every_action_is_torchs(name):
    policy = POLICIES[name]
    decider = Decider(policy)
    assert decider.forward is not None
    rng = np.random.default_rng(1)
    observations = np.concatenate([policy.observation.build(p) for p in _pictures(rng, 2000)])
    wide = rng.normal(0.0, 3.0, observations.shape).astype(np.float32)  # beyond the usual ranges too
    for batch in (observations, wide):
        expected = policy.q_values(batch)
        got = NumpyForward(policy.network)(batch)
        scale = 1.0 + np.abs(expected).max(axis=1, keepdims=True)
        assert (np.abs(got - expected) / scale).max() < 5e-5  # NEAR_TIE is 20 times this
    for picture in _pictures(rng, 300):
        decision = decider.decide(picture)
        torch_q = policy.q_values(policy.observation.build(picture))[0]
        assert decision.action == int(np.argmax(torch_q))
        np.testing.assert_allclose(decision.q_values, torch_q, rtol=5e-5, atol=5e-5 * np.abs(torch_q).max())


def test_a_near_tie_is_decided_by_torch():
    spec = RelativePositionSpec()
    network = QNetwork(NetworkSpec(input_size=spec.size, output_size=5, hidden_layers=(8,)))
    with torch.no_grad():  # actions 1 and 3 have the same weights: their Q-values tie exactly
        network.head.weight[3] = network.head.weight[1]
        network.head.bias[3] = network.head.bias[1] + 1e-6
        network.head.bias[1] += 10.0  # and lead the others
        network.head.bias[3] += 10.0
    policy = Policy(network, PolicyMetadata(observation=spec, dt_s=1.0, network=network.spec))
    decider = Decider(policy)
    picture = _pictures(np.random.default_rng(2), 1)[0]
    decision = decider.decide(picture)
    assert decider.torch_decisions == 1
    assert decision.action == int(np.argmax(policy.q_values(spec.build(picture))[0]))
