"""Bad files and settings given to the real commands: one clear line on stderr, exit 2, no traceback.

Fills the gaps the commands' own tests leave (they cover, per command: daa-service bad flags, an
unparsable policy.json, a missing policy and a code version mismatch; daa-eval a policy.json that
is no object and its usage errors in process; daa-sim an invalid encounter file; daa-train its
config errors in process). Every case here is a separate process of the installed console
script (they all start at once, in a module fixture), or, where the code path is the same as a
process case's and only the file differs, the command's ``main`` called in this process.
"""

from __future__ import annotations

import hashlib
import importlib
import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from daa_service.core.observation import RelativePositionSpec, RelativeStateSpec
from daa_service.policy import PolicyMetadata, save_policy
from daa_service.policy.network import NetworkSpec, QNetwork

pytestmark = pytest.mark.timeout(120)
BIN = Path(sys.executable).parent


def _policy(root: Path) -> Path:
    spec = RelativePositionSpec(max_intruders=1)
    network = NetworkSpec(input_size=spec.size, output_size=5, hidden_layers=(4,))
    torch.manual_seed(0)
    return save_policy(
        root / "good", QNetwork(network), PolicyMetadata(observation=spec, dt_s=1.0, network=network)
    )


def _variant(good: Path, name: str, metadata=None, weights=None) -> str:
    """A copy of ``good`` with its metadata and/or weights bytes edited."""
    path = good.parent / name
    shutil.copytree(good, path)
    if weights is not None:
        file = path / "weights.safetensors"
        file.write_bytes(weights(file.read_bytes()))
    if metadata is not None:
        meta = json.loads((path / "policy.json").read_text())
        metadata(meta, path)
        (path / "policy.json").write_text(json.dumps(meta))
    return str(path)


def _edit(**changes):
    def apply(meta: dict, _path: Path) -> None:
        for dotted, value in changes.items():
            *parents, key = dotted.split("__")
            table = meta
            for parent in parents:
                table = table[parent]
            table[key] = value

    return apply


def _rehash(meta: dict, path: Path) -> None:
    meta["weights_sha256"] = hashlib.sha256((path / "weights.safetensors").read_bytes()).hexdigest()


def _files(root: Path) -> dict[str, str]:
    good = _policy(root)
    files = {
        "truncated": _variant(good, "truncated", weights=lambda data: data[: len(data) // 2]),
        "garbage": _variant(good, "garbage", metadata=_rehash, weights=lambda data: b"\0" * len(data)),
        "other_spec": _variant(
            good, "other_spec", metadata=_edit(observation=RelativeStateSpec().model_dump())
        ),
        "code_version": _variant(good, "code_version", metadata=_edit(observation__code_version=999)),
        "negative_layer": _variant(good, "negative_layer", metadata=_edit(network__hidden_layers=[-5])),
        "wrong_layers": _variant(good, "wrong_layers", metadata=_edit(network__hidden_layers=[5])),
    }
    texts = {
        "truncated.json": '{"encounters": [{"ownship": {"x": 1,',
        "types.json": json.dumps({"encounters": [{"ownship": {"x": "east", "y": 0, "vx": 1, "vy": 0},
                                                  "intruders": [{"x": 5, "y": 0, "vx": 1, "vy": 0}]}]}),
        "service_types.toml": 'max_tracks = "many"\n',
        "service_values.toml": "ownship_stale_s = -1\n",
        "truncated.toml": "high_time_s = 3\nlow_time_s = [1,\n",
        "train_types.toml": 'episodes = "many"\n',
        "train_values.toml": "gamma = 2.0\n",
        "train_encounters.toml": '[scenario]\nname = "file"\n[[scenario.encounters]]\n'
        'ownship = {x = 1, y = "north", vx = 0, vy = 0}\nintruders = [{x = 5, y = 0, vx = 1, vy = 0}]\n',
    }  # fmt: skip
    for name, text in texts.items():
        (root / name).write_text(text)
        files[name] = str(root / name)
    return files


# fmt: off
CASES = {
    # daa-service: policies (checked before any link is opened) and the TOML settings file
    "service truncated weights": ("process", "daa-service", ["--policy", "truncated"], "match the SHA-256"),
    "service garbage weights": ("main", "daa-service", ["--policy", "garbage"], "weights do not fit the"),
    "service other spec": ("main", "daa-service", ["--policy", "other_spec"], "3 intruders) builds 16"),
    "service wrong layers": (
        "main",
        "daa-service",
        ["--policy", "wrong_layers"],
        "tensor body.0.weight has shape",
    ),
    "service negative layer": ("main", "daa-service", ["--policy", "negative_layer"], "hidden_layers.0"),
    "service config types": ("process", "daa-service", ["--config", "service_types.toml"], "max_tracks:"),
    "service config values": ("main", "daa-service", ["--config", "service_values.toml"], "ownship_stale"),
    "service config truncated": ("main", "daa-service", ["--config", "truncated.toml"], "is not valid TOML"),
    # daa-sim: the encounter file and the in-process reference policy
    "sim truncated encounters": ("process", "daa-sim", ["--encounters-file", "truncated.json"], "valid JSON"),
    "sim truncated policy": ("main", "daa-sim", ["--reference-policy", "truncated"], "match the SHA-256"),
    "sim code version": ("main", "daa-sim", ["--reference-policy", "code_version"], "code version 999"),
    "sim other spec": ("main", "daa-sim", ["--reference-policy", "other_spec"], "builds 16"),
    # daa-eval
    "eval truncated weights": ("process", "daa-eval", ["--policy", "truncated"], "match the SHA-256"),
    "eval other spec": ("main", "daa-eval", ["--policy", "other_spec"], "builds 16"),
    "eval code version": ("main", "daa-eval", ["--policy", "code_version"], "observation code version 999"),
    "eval negative layer": ("main", "daa-eval", ["--policy", "negative_layer"], "hidden_layers.0: Input"),
    "eval truncated encounters": ("main", "daa-eval", ["--encounters-file", "truncated.json"], "valid JSON"),
    "eval encounter types": ("main", "daa-eval", ["--encounters-file", "types.json"], "ownship.x: Input"),
    # daa-train: the TOML config, and encounters given in it
    "train config types": ("process", "daa-train", ["--config", "train_types.toml"], "episodes: Input"),
    "train config values": ("main", "daa-train", ["--config", "train_values.toml"], "gamma: Input should be"),
    "train config truncated": ("main", "daa-train", ["--config", "truncated.toml"], "not valid TOML"),
    "train encounters": ("main", "daa-train", ["--config", "train_encounters.toml"], "0.ownship.y: Input"),
}
# fmt: on
"""name → (how: a real ``process`` or ``main`` in this one, command, arguments (names stand for the files
made), message)."""
EXTRA = {
    "daa-service": ["--mavlink", "udp:127.0.0.1:9"],
    "daa-sim": ["--wait-for-service", "0", "--mavlink", "udpout:127.0.0.1:9", "--speedup", "100"],
    "daa-eval": ["--controller", "straight", "--encounters", "5"],
    "daa-train": ["--no-progress"],
}
MAINS = {
    "daa-service": "daa_service.cli",
    "daa-sim": "sim.loopback.cli",
    "daa-eval": "sim.eval_cli",
    "daa-train": "sim.train.cli",
}


def _argv(args: list[str], files: dict[str, str], command: str) -> list[str]:
    argv = [files.get(arg, arg) for arg in args]
    extra = EXTRA[command]
    if "--encounters-file" in argv:  # daa-eval: a file or a sample
        extra = extra[:2]
    if "--policy" in argv:  # daa-eval: the policy flies
        extra = extra[2:]
    return argv + extra


@pytest.fixture(scope="module")
def bad_files(tmp_path_factory) -> dict[str, str]:
    return _files(tmp_path_factory.mktemp("bad"))


@pytest.fixture(scope="module")
def finished(module_spawn, bad_files):
    """Each process case's (exit code, stdout, stderr); the processes run side by side."""
    running = {
        name: module_spawn([str(BIN / command), *_argv(args, bad_files, command)])
        for name, (how, command, args, _) in CASES.items()
        if how == "process"
    }
    results = {}
    for name, process in running.items():
        try:
            out, err = process.communicate(timeout=60)
        except subprocess.TimeoutExpired:
            out, err = "", "still running after 60 s"
        results[name] = (process.returncode, out, err)
    return results


def _in_process(command: str, argv: list[str], capsys) -> tuple[int, str, str]:
    main = importlib.import_module(MAINS[command]).main
    try:
        code = main(argv)
    except SystemExit as leaving:  # argparse's own usage errors
        code = leaving.code
    captured = capsys.readouterr()
    return code, captured.out, captured.err


@pytest.mark.parametrize("case", CASES)
def test_one_clear_line_and_exit_2(case, bad_files, request, capsys):
    how, command, args, message = CASES[case]
    if how == "process":
        code, out, err = request.getfixturevalue("finished")[case]
    else:
        code, out, err = _in_process(command, _argv(args, bad_files, command), capsys)
    assert code == 2, (case, err)
    assert "Traceback" not in err and out == ""
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"{command}: ") and message in lines[0], err
