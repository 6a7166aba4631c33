"""Policy files: round trip, and refusal of tampered, truncated and mismatched files."""

import hashlib
import json

import numpy as np
import pytest
import torch

from daa_service.core.actions import ActionSet
from daa_service.core.observation import RelativePositionSpec, RelativeStateSpec
from daa_service.policy import PolicyError, PolicyMetadata, load_policy, save_policy
from daa_service.policy.network import NetworkSpec, QNetwork


def make_policy(path, spec=None, dueling=False):
    spec = spec or RelativePositionSpec(max_intruders=2)
    torch.manual_seed(0)
    network = QNetwork(NetworkSpec(input_size=spec.size, output_size=5, dueling=dueling))
    metadata = PolicyMetadata(observation=spec, dt_s=1.0, network=network.spec, scenario={"name": "x"})
    return network, save_policy(path, network, metadata)


@pytest.mark.parametrize("dueling", [False, True])
def test_round_trip_gives_the_same_q_values(tmp_path, dueling):
    network, path = make_policy(tmp_path / "p", RelativeStateSpec(), dueling)
    policy = load_policy(path)
    obs = np.random.default_rng(0).normal(size=(7, RelativeStateSpec().size)).astype(np.float32)
    with torch.no_grad():
        expected = network(torch.from_numpy(obs)).numpy()
    np.testing.assert_allclose(policy.scores(obs), expected, rtol=1e-5, atol=1e-7)  # numpy vs torch sums
    assert policy.act(obs).tolist() == expected.argmax(axis=1).tolist()
    assert policy.metadata.weights_sha256 and policy.observation == RelativeStateSpec()


def test_layer_sizes_are_the_papers(tmp_path):
    network, _ = make_policy(tmp_path / "p")
    widths = [m.out_features for m in network.modules() if isinstance(m, torch.nn.Linear)]
    assert widths == [200, 400, 400, 100, 10, 5]


def test_tampered_weights_are_refused(tmp_path):
    _, path = make_policy(tmp_path / "p")
    weights = path / "weights.safetensors"
    data = bytearray(weights.read_bytes())
    data[-3] ^= 0xFF
    weights.write_bytes(bytes(data))
    with pytest.raises(PolicyError, match="SHA-256"):
        load_policy(path)


def test_truncated_weights_are_refused_even_with_a_matching_hash(tmp_path):
    _, path = make_policy(tmp_path / "p")
    weights = path / "weights.safetensors"
    weights.write_bytes(weights.read_bytes()[:1000])
    meta = json.loads((path / "policy.json").read_text())

    meta["weights_sha256"] = hashlib.sha256(weights.read_bytes()).hexdigest()
    (path / "policy.json").write_text(json.dumps(meta))
    with pytest.raises(PolicyError, match="weights"):
        load_policy(path)


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (lambda m: m.update(format_version=99), "format version 99"),
        (lambda m: m["observation"].update(code_version=0), "observation code version"),
        (lambda m: m["observation"].update(kind="polar"), "observation"),
        (lambda m: m["observation"].update(max_intruders=3), "builds 6"),
        (lambda m: m.update(actions={"heading_changes_deg": [-5, 0, 5]}), "3 actions"),
        (lambda m: m.update(dt_s=-1), "dt_s"),
        (lambda m: m.update(surprise=True), "surprise"),
    ],
)
def test_mismatched_metadata_is_refused(tmp_path, edit, message):
    _, path = make_policy(tmp_path / "p")
    meta = json.loads((path / "policy.json").read_text())
    edit(meta)
    (path / "policy.json").write_text(json.dumps(meta))
    with pytest.raises(PolicyError, match=message):
        load_policy(path)


def test_missing_or_garbage_files_are_refused(tmp_path):
    with pytest.raises(PolicyError, match="not a directory"):
        load_policy(tmp_path / "nowhere")
    _, path = make_policy(tmp_path / "p")
    (path / "policy.json").write_text("{garbage")
    with pytest.raises(PolicyError, match="not valid JSON"):
        load_policy(path)
    (path / "policy.json").unlink()
    with pytest.raises(PolicyError, match=r"policy\.json: no such file"):
        load_policy(path)


def test_actions_default_to_the_papers():
    assert ActionSet().heading_changes_deg == (-10.0, -5.0, 0.0, 5.0, 10.0)
    assert ActionSet().no_turn_index == 2
