"""Gymnasium environments over the batched encounter simulator.

``EncounterEnv`` is one encounter (the simulator with N = 1); ``EncounterVectorEnv`` is the
native vector env over N encounters with ``AutoresetMode.NEXT_STEP``. Sub-env ``i`` of a vector
env reset with ``seed=s`` draws exactly what an ``EncounterEnv`` reset with ``seed=s + i`` draws.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from daa_service.core.actions import ActionSet
from daa_service.core.observation import ObservationSpec, RelativePositionSpec, RelativeStateSpec
from sim.scenarios import Scenario, load_encounter_file, make_scenario
from sim.simulator import EncounterSimulator, RewardConfig, StepResult


def resolve_scenario(
    scenario: Scenario | str, encounters_file: str | Path | None = None, **parameters: Any
) -> Scenario:
    """A scenario object from a scenario, a name with parameters, or an encounter file."""
    if encounters_file is not None:
        return load_encounter_file(encounters_file)
    if isinstance(scenario, str):
        return make_scenario(scenario, **parameters)
    return scenario


def default_observation(scenario: Scenario) -> ObservationSpec:
    """The general relative state for ``random``; the paper's relative positions otherwise."""
    if scenario.name == "random":
        return RelativeStateSpec(max_intruders=scenario.max_intruders)
    return RelativePositionSpec(max_intruders=scenario.max_intruders)


OBSERVATION_BOUND = 1.0e4
"""Bound of every observation element: 10,000 scale units (10,000 km at the paper's scale)."""


def _spaces(observation: ObservationSpec, actions: ActionSet) -> tuple[spaces.Box, spaces.Discrete]:
    box = spaces.Box(-OBSERVATION_BOUND, OBSERVATION_BOUND, shape=(observation.size,), dtype=np.float32)
    return box, spaces.Discrete(actions.size)


def _info(sim: EncounterSimulator, result: StepResult | None = None) -> dict[str, np.ndarray]:
    info = {"min_separation_m": sim.min_separation_m.copy(), "steps": sim.steps.copy()}
    if result is not None:
        info["collision"] = result.collision.copy()
        info["is_success"] = result.success.copy()
    return info


class EncounterEnv(gym.Env[np.ndarray, np.int64]):
    """One encounter: observation from the spec, one of the heading changes as action."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(
        self,
        scenario: Scenario | str = "head-on",
        observation: ObservationSpec | None = None,
        actions: ActionSet | None = None,
        reward: RewardConfig | None = None,
        render_mode: str | None = None,
        encounters_file: str | Path | None = None,
        **scenario_parameters: Any,
    ) -> None:
        self.scenario = resolve_scenario(scenario, encounters_file, **scenario_parameters)
        self.observation_spec = observation or default_observation(self.scenario)
        self.actions = actions or ActionSet()
        self.sim = EncounterSimulator(self.scenario, 1, self.actions, reward)
        self.observation_space, self.action_space = _spaces(self.observation_spec, self.actions)
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode {render_mode!r} is not supported (use 'rgb_array')")
        self.render_mode = render_mode
        self._trail: list[np.ndarray] = []

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        self.sim.load(self.scenario.sample(self.np_random, 1))
        self._trail = [self._positions()]
        return self._observation(), {k: v[0] for k, v in _info(self.sim).items()}

    def step(self, action):
        result = self.sim.step(np.array([int(action)]))
        self._trail.append(self._positions())
        info = {k: v[0] for k, v in _info(self.sim, result).items()}
        return (
            self._observation(),
            float(result.reward[0]),
            bool(result.terminated[0]),
            bool(result.truncated[0]),
            info,
        )

    def render(self) -> np.ndarray | None:
        if self.render_mode != "rgb_array":
            return None
        from sim.plots import render_encounter  # matplotlib only when drawing

        trail = np.stack(self._trail)  # (T, 1 + K, 2)
        present = self.sim.present[0]
        return render_encounter(self.scenario, trail[:, 0], trail[:, 1:][:, present])

    def _observation(self) -> np.ndarray:
        return self.observation_spec.build(self.sim.picture())[0]

    def _positions(self) -> np.ndarray:
        picture = self.sim.picture()
        return np.concatenate([picture.own_position[:1], picture.intruder_position[0]], axis=0)


class EncounterVectorEnv(VectorEnv):
    """N encounters in one simulator; finished sub-envs reset on the next step (NEXT_STEP)."""

    metadata = {"render_modes": [], "autoreset_mode": AutoresetMode.NEXT_STEP}

    def __init__(
        self,
        num_envs: int = 1,
        scenario: Scenario | str = "head-on",
        observation: ObservationSpec | None = None,
        actions: ActionSet | None = None,
        reward: RewardConfig | None = None,
        encounters_file: str | Path | None = None,
        render_mode: str | None = None,
        **scenario_parameters: Any,
    ) -> None:
        self.scenario = resolve_scenario(scenario, encounters_file, **scenario_parameters)
        self.observation_spec = observation or default_observation(self.scenario)
        self.actions = actions or ActionSet()
        self.num_envs = num_envs
        self.render_mode = render_mode
        self.sim = EncounterSimulator(self.scenario, num_envs, self.actions, reward)
        self.single_observation_space, self.single_action_space = _spaces(self.observation_spec, self.actions)
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self.action_space = batch_space(self.single_action_space, num_envs)
        self._rngs: list[np.random.Generator] = []
        self._prev_done = np.zeros(num_envs, dtype=bool)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        seeds = [None] * self.num_envs if seed is None else [seed + i for i in range(self.num_envs)]
        self._rngs = [seeding.np_random(s)[0] for s in seeds]
        for i in range(self.num_envs):
            self.sim.load(self.scenario.sample(self._rngs[i], 1), slice(i, i + 1))
        self._prev_done[:] = False
        return self.observation_spec.build(self.sim.picture()), _info(self.sim)

    def step(self, actions):
        actions = np.asarray(actions, dtype=np.int64)
        result = self.sim.step(actions)
        for i in np.nonzero(self._prev_done)[0]:
            self.sim.load(self.scenario.sample(self._rngs[i], 1), slice(i, i + 1))
        reset = self._prev_done
        reward, terminated, truncated = result.reward, result.terminated, result.truncated
        reward[reset], terminated[reset], truncated[reset] = 0.0, False, False
        self._prev_done = terminated | truncated
        obs = self.observation_spec.build(self.sim.picture())
        return obs, reward.astype(np.float32), terminated, truncated, _info(self.sim, result)
