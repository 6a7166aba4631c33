"""Encounter simulator, Gymnasium environments, training and evaluation.

Importing ``sim`` registers the Gymnasium environments ``daa/HeadOn-v0``,
``daa/HeadOnCrossing-v0``, ``daa/Random-v0`` and ``daa/File-v0``, and costs nothing else: the
registration happens when Gymnasium is imported (at once if it already is), and names the
environments by module path, so neither Gymnasium nor the simulator (numba) is loaded by
``import sim`` itself. ``daa-sim``, which imports no Gymnasium, starts without either.
"""

from __future__ import annotations

import sys
from types import ModuleType

ENV_IDS = {
    "daa/HeadOn-v0": "head-on",
    "daa/HeadOnCrossing-v0": "head-on-crossing",
    "daa/Random-v0": "random",
    "daa/File-v0": "file",
}
"""Gymnasium id → scenario name (``file`` takes ``encounters_file=...`` at ``gym.make``)."""


def register_envs() -> None:
    """Register the environments with Gymnasium (idempotent)."""
    import gymnasium as gym

    for env_id, name in ENV_IDS.items():
        if env_id not in gym.registry:
            gym.register(
                id=env_id,
                entry_point="sim.envs:EncounterEnv",
                vector_entry_point="sim.envs:EncounterVectorEnv",
                kwargs={} if name == "file" else {"scenario": name},
            )


class _RegisterWhenGymnasiumLoads:
    """A meta path finder that finds nothing itself: when ``gymnasium`` is first imported, it lets
    the usual finders find it and registers the environments once its module has run."""

    def find_spec(self, name: str, path: object = None, target: ModuleType | None = None):
        if name != "gymnasium":
            return None
        sys.meta_path.remove(self)
        import importlib.util

        spec = importlib.util.find_spec(name)
        if spec is None or spec.loader is None:
            return spec
        loader_exec = spec.loader.exec_module

        def exec_then_register(module: ModuleType) -> None:
            loader_exec(module)
            register_envs()

        spec.loader.exec_module = exec_then_register
        return spec


if "gymnasium" in sys.modules:
    register_envs()
else:
    sys.meta_path.insert(0, _RegisterWhenGymnasiumLoads())
