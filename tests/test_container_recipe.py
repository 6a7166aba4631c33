"""The Docker image's recipe, checked without a Docker engine: it installs through the same script
CI uses, ships the policies, runs the service as a non-root user, and its health check works."""

from __future__ import annotations

import json
import os
import re
import socket
import stat
import subprocess
import sys
import tomllib
from pathlib import Path

from daa_service.cli import default_policy
from daa_service.settings import load_settings
from tests.support.policies import shipped_policy

ROOT = Path(__file__).resolve().parents[1]


def _instructions() -> list[tuple[str, str]]:
    """(INSTRUCTION, arguments) of the Dockerfile, continuation lines joined, comments dropped."""
    text = re.sub(r"\\\n", " ", (ROOT / "Dockerfile").read_text())
    lines = [line.strip() for line in text.splitlines() if line.strip() and not line.lstrip().startswith("#")]
    return [(line.split(None, 1)[0].upper(), line.split(None, 1)[1]) for line in lines]


def _all(name: str) -> list[str]:
    return [args for instruction, args in _instructions() if instruction == name]


def test_dockerfile_installs_with_the_ci_script_and_ships_the_policies():
    assert _all("ARG") == ["BASE_IMAGE=python:3.11-slim", "PIP_CERT"] and _all("FROM") == ["${BASE_IMAGE}"]
    runs = " ".join(_all("RUN"))
    assert "sh scripts/install.sh" in runs and "pip install" not in runs  # one install path for CI and image
    assert "EXTRAS" not in runs and "TORCH" not in runs  # the runtime alone: no torch in the image
    copies = [args.split() for args in _all("COPY")]
    assert ["scripts/install.sh", "scripts/install.sh"] in copies
    assert [parts[-1] for parts in copies if parts[:-1] == ["policies"]] == ["policies", "/opt/daa/policies"]
    env = " ".join(_all("ENV"))
    assert "DAA_POLICIES_DIR=/opt/daa/policies" in env
    ignored = {line.strip() for line in (ROOT / ".dockerignore").read_text().splitlines()}
    for source in (source for parts in copies for source in parts[:-1]):
        assert (ROOT / source).exists() and source.split("/")[0] not in ignored, source


def test_dockerfile_runs_the_service_unprivileged_on_udp_14550():
    users = _all("USER")
    assert users and users[-1] not in ("root", "0")
    assert json.loads(_all("ENTRYPOINT")[0]) == ["daa-service"]
    assert json.loads(_all("CMD")[0]) == ["--mavlink", "udp:0.0.0.0:14550"]
    assert _all("EXPOSE") == ["14550/udp"]
    scripts = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["scripts"]
    assert "daa-service" in scripts


def _health_command() -> list[str]:
    (healthcheck,) = _all("HEALTHCHECK")
    command = json.loads(healthcheck.split("CMD", 1)[1])
    assert command[0] == "python"
    return [sys.executable, *command[1:]]


def test_health_check_passes_only_while_the_mavlink_port_is_bound():
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
        env = {**os.environ, "DAA_HEALTH_PORT": str(port)}
        assert subprocess.run(_health_command(), env=env, timeout=30).returncode == 0
    assert subprocess.run(_health_command(), env=env, timeout=30).returncode == 1


def test_install_script_installs_torch_only_for_the_extras_that_need_it(tmp_path):
    """scripts/install.sh with a recording stand-in for pip: torch first (from TORCH_INDEX_URL) for the
    test and train extras, then the package; the runtime alone gets no torch."""
    pip = tmp_path / "venv" / "bin" / "pip"
    pip.parent.mkdir(parents=True)
    pip.write_text(f'#!/bin/sh\necho "$*" >> {tmp_path / "calls"}\n')
    pip.chmod(pip.stat().st_mode | stat.S_IEXEC)
    base = {**os.environ, "VENV": str(tmp_path / "venv")}
    for extra in (
        {"EXTRAS": "test", "TORCH_INDEX_URL": "https://example.invalid/cpu"},
        {"EXTRAS": "sim,train"},
        {"EXTRAS": "sim"},
        {},
    ):
        subprocess.run(["sh", "scripts/install.sh"], cwd=ROOT, env=base | extra, check=True, timeout=30)
    calls = (tmp_path / "calls").read_text().splitlines()
    assert calls == [
        "install --quiet --index-url https://example.invalid/cpu torch==2.13.0",
        "install --quiet -e .[test]",
        "install --quiet torch==2.13.0",
        "install --quiet -e .[sim,train]",
        "install --quiet -e .[sim]",
        "install --quiet .",
    ]


def test_policies_dir_environment_finds_a_shipped_policy(monkeypatch):
    shipped_policy("general")
    monkeypatch.setenv("DAA_POLICIES_DIR", str(ROOT / "policies"))
    path = default_policy(load_settings([]))
    assert path.parent == ROOT / "policies" and (path / "weights.safetensors").is_file()
