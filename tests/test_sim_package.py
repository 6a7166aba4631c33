"""``import sim`` loads nothing heavy, yet the Gymnasium ids work whichever is imported first."""

from __future__ import annotations

import subprocess
import sys

import pytest

HEAVY = ("gymnasium", "numba", "torch", "sim.envs", "sim.simulator")


def _python(code: str) -> str:
    done = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=False
    )
    assert done.returncode == 0, done.stderr
    return done.stdout.strip()


def test_import_sim_loads_neither_gymnasium_nor_the_simulator() -> None:
    loaded = _python(f"import sys, sim; print([m for m in {HEAVY!r} if m in sys.modules])")
    assert loaded == "[]"


def test_daa_sim_starts_without_gymnasium_or_numba() -> None:
    loaded = _python(f"import sys, sim.loopback.cli; print([m for m in {HEAVY!r} if m in sys.modules])")
    assert loaded == "[]"


@pytest.mark.parametrize(
    "imports", ["import sim; import gymnasium as gym", "import gymnasium as gym; import sim"]
)
def test_environments_are_registered_in_either_import_order(imports: str) -> None:
    code = f"""{imports}
env = gym.make("daa/HeadOn-v0")
obs, _ = env.reset(seed=0)
vec = gym.make_vec("daa/Random-v0", num_envs=2, vectorization_mode="vector_entry_point")
print(obs.shape, vec.reset(seed=0)[0].shape[0], sorted(i for i in gym.registry if i.startswith("daa/")))
"""
    assert _python(code) == (
        "(2,) 2 ['daa/File-v0', 'daa/HeadOn-v0', 'daa/HeadOnCrossing-v0', 'daa/Random-v0']"
    )
