"""The runtime installs and flies without training or simulation packages.

``pip install .`` into a fresh virtual environment gives ``daa-service`` with numpy inference and
its default policy; torch, Gymnasium, numba, matplotlib and tqdm are absent, and the installed
service flies the head-on over real UDP. In the test environment itself (where torch is present),
the service's modules import none of them.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from tests.support.head_on import fly_head_on

ROOT = Path(__file__).resolve().parents[1]
HEAVY = ("torch", "gymnasium", "numba", "matplotlib", "tqdm", "sim")
SOURCES = ("pyproject.toml", "README.md", "daa_service", "sim", "policies")


def test_the_service_modules_import_no_training_or_simulation_package():
    probe = (
        "import sys, json\n"
        "import daa_service.cli, daa_service.service, daa_service.link, daa_service.policy\n"
        "from daa_service.policy import load_policy\n"
        f"policy = load_policy({str(ROOT / 'policies' / 'general')!r})\n"
        "from daa_service.decision import Decider\n"
        f"print(json.dumps(sorted(m for m in sys.modules if m.split('.')[0] in {HEAVY!r})))\n"
    )
    result = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    assert json.loads(result.stdout) == []


@pytest.fixture(scope="module")
def lean_venv(tmp_path_factory) -> Path:
    """A virtual environment holding ``pip install .`` of a copy of this checkout, nothing more."""
    work = tmp_path_factory.mktemp("lean")
    source = work / "src"
    for name in SOURCES:
        if (ROOT / name).is_dir():
            shutil.copytree(ROOT / name, source / name, ignore=shutil.ignore_patterns("__pycache__"))
        else:
            source.mkdir(exist_ok=True)
            shutil.copy2(ROOT / name, source / name)
    venv = work / "venv"
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True, timeout=120)
    install = subprocess.run(
        [str(venv / "bin" / "pip"), "install", "--quiet", "--disable-pip-version-check", str(source)],
        capture_output=True,
        text=True,
        timeout=900,
    )
    assert install.returncode == 0, install.stderr[-3000:]
    return venv


@pytest.mark.timeout(1200)
def test_pip_install_gives_the_runtime_without_torch(lean_venv):
    listed = subprocess.run(
        [str(lean_venv / "bin" / "pip"), "list", "--format", "json"],
        capture_output=True, text=True, check=True, timeout=120,
    )  # fmt: skip
    installed = {row["name"].lower() for row in json.loads(listed.stdout)}
    assert {"numpy", "pymavlink", "fastcrc", "pydantic", "pyproj", "safetensors", "structlog"} <= installed
    assert not installed & {"torch", "gymnasium", "numba", "matplotlib", "tqdm"}, installed
    probe = subprocess.run(
        [str(lean_venv / "bin" / "python"), "-c", "import torch"], capture_output=True, text=True, timeout=60
    )
    assert probe.returncode != 0 and "No module named 'torch'" in probe.stderr


@pytest.mark.timeout(1200)
def test_the_lean_service_flies_a_head_on_over_udp_with_its_installed_default_policy(
    lean_venv, tmp_path, spawn, udp_port
):
    stderr = fly_head_on([str(lean_venv / "bin" / "daa-service")], tmp_path, spawn, udp_port())
    started = next(json.loads(line) for line in stderr.splitlines() if '"event": "started"' in line)
    assert Path(started["policy"]) == lean_venv / "share" / "daa-service" / "policies" / "general"
