"""Gymnasium environments: checker, seeding, vector parity, rendering."""

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import sim  # noqa: F401  (registers the environments)
from sim import ENV_IDS
from sim.envs import EncounterVectorEnv

PAPER_IDS = ["daa/HeadOn-v0", "daa/HeadOnCrossing-v0", "daa/Random-v0"]


@pytest.mark.parametrize("env_id", PAPER_IDS)
def test_check_env_passes(env_id):
    check_env(gym.make(env_id, render_mode="rgb_array").unwrapped)


def test_file_env(tmp_path):
    path = tmp_path / "e.json"
    path.write_text(
        '{"encounters": [{"ownship": {"x": 300, "y": 500, "vx": 12, "vy": 0},'
        ' "intruders": [{"x": 800, "y": 500, "vx": -13, "vy": 0}]}]}'
    )
    env = gym.make("daa/File-v0", encounters_file=str(path))
    check_env(env.unwrapped)
    obs, _ = env.reset(seed=0)
    np.testing.assert_allclose(obs, [0.5, 0.0])
    assert set(ENV_IDS) == {*PAPER_IDS, "daa/File-v0"}


@pytest.mark.parametrize("env_id", PAPER_IDS)
def test_reset_with_a_seed_is_deterministic(env_id):
    env = gym.make(env_id)
    first, _ = env.reset(seed=42)
    env.reset(seed=1)
    again, _ = env.reset(seed=42)
    np.testing.assert_array_equal(first, again)


def rollout_single(env_id, seeds, actions):
    out = []
    for i, seed in enumerate(seeds):
        env = gym.make(env_id).unwrapped
        obs, _ = env.reset(seed=seed)
        trace = [obs]
        for step_actions in actions:
            obs, reward, terminated, truncated, _ = env.step(step_actions[i])
            trace.append((obs.copy(), reward, terminated, truncated))
            if terminated or truncated:
                obs, _ = env.reset()
                trace.append(obs)
        out.append(trace)
    return out


@pytest.mark.parametrize("env_id", ["daa/HeadOn-v0", "daa/Random-v0"])
def test_vector_env_equals_single_envs(env_id):
    n, seed, steps = 4, 10, 120
    vec = gym.make_vec(env_id, num_envs=n, vectorization_mode="vector_entry_point")
    assert isinstance(vec, EncounterVectorEnv)
    rng = np.random.default_rng(3)
    actions = rng.integers(0, 5, size=(steps, n))
    obs, _ = vec.reset(seed=seed)
    traces = [[obs[i]] for i in range(n)]
    pending_reset = np.zeros(n, dtype=bool)
    for t in range(steps):
        obs, reward, terminated, truncated, _ = vec.step(actions[t])
        for i in range(n):
            if pending_reset[i]:  # NEXT_STEP autoreset: this step only reset sub-env i
                traces[i].append(obs[i])
            else:
                traces[i].append((obs[i], reward[i], terminated[i], truncated[i]))
        pending_reset = terminated | truncated
    # The single envs take the actions the vector env applied (none on reset steps).
    applied = [
        [a for a, entry in zip(actions[:, i], traces[i][1:], strict=True) if isinstance(entry, tuple)]
        for i in range(n)
    ]
    for i in range(n):
        single = rollout_single(env_id, [seed + i], [[a] for a in applied[i]])[0]
        assert len(single) >= len(traces[i]) - 1
        for a, b in zip(traces[i], single, strict=False):
            if isinstance(a, tuple):
                np.testing.assert_allclose(a[0], b[0], rtol=1e-6)
                assert (a[1], a[2], a[3]) == (b[1], b[2], b[3])
            else:
                np.testing.assert_allclose(a, b, rtol=1e-6)
    assert sum(isinstance(e, np.ndarray) for t in traces for e in t[1:]) > 0  # some autoresets happened


def test_render_draws_the_tracks():
    env = gym.make("daa/HeadOnCrossing-v0", render_mode="rgb_array")
    env.reset(seed=0)
    first = env.render()
    for _ in range(10):
        env.step(0)
    later = env.render()
    assert first.shape == later.shape and first.shape[2] == 3 and first.dtype == np.uint8
    assert np.abs(first.astype(int) - later.astype(int)).sum() > 0
