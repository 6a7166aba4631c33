"""The shipped policies: each is there, loads, and records the configuration its documented command builds.

docs/results.md gives the command that rebuilds each policy (training is deterministic, so the
same command gives the same weights); the configuration a policy records in its policy.json must
therefore be the one that command builds today, key for key, or the documented command no longer
rebuilds it. Keys added to the configuration since a policy was trained (at any depth, such as
the vertical fields of a scenario) are not in its record and are not compared: their defaults
leave the old behaviour as it was.
"""

from __future__ import annotations

import json
import re
import shlex
from pathlib import Path

import pytest

from daa_service.policy import load_policy
from sim.train.cli import config_from_args, parser
from tests.support.policies import SHIPPED, shipped_policy

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "docs" / "results.md"


def documented_commands() -> dict[str, list[str]]:
    """policy directory name → the arguments of the ``daa-train`` command docs/results.md gives for it."""
    text = re.sub(r"\\\n\s*", " ", RESULTS.read_text())  # continuation lines joined
    commands = {}
    for line in re.findall(r"^\s*daa-train (.+)$", text, flags=re.MULTILINE):
        args = shlex.split(line.split("#")[0])
        with_cwd = config_from_args(
            parser().parse_args(args),
        )
        commands[with_cwd.policy_path.name] = args
    return commands


@pytest.fixture(scope="module")
def commands(request) -> dict[str, list[str]]:
    monkeypatch = pytest.MonkeyPatch()
    monkeypatch.chdir(ROOT)  # the commands name configs/ and policies/ relative to the project
    request.addfinalizer(monkeypatch.undo)
    return documented_commands()


@pytest.mark.parametrize("name", SHIPPED)
def test_each_shipped_policy_is_there_and_loads(name):
    policy = load_policy(shipped_policy(name))
    assert policy.metadata.training["config"], "a shipped policy records its training configuration"


@pytest.mark.parametrize("name", SHIPPED)
def test_the_documented_command_builds_the_configuration_the_policy_records(name, commands):
    assert name in commands, f"docs/results.md gives no daa-train command for policies/{name}"
    built = config_from_args(parser().parse_args(commands[name])).model_dump(mode="json")
    recorded = json.loads((shipped_policy(name) / "policy.json").read_text())["training"]["config"]
    differing = dict(_differences(recorded, built))
    assert not differing, f"policies/{name}: recorded vs documented command: {differing}"


def _differences(recorded: object, built: object, path: str = ""):
    """(key path, (recorded, built)) wherever they differ, over the keys the record has (any depth)."""
    if isinstance(recorded, dict) and isinstance(built, dict):
        for key, value in recorded.items():
            yield from _differences(value, built.get(key), f"{path}.{key}" if path else key)
    elif recorded != built:
        yield path, (recorded, built)
