"""Gymnasium's vector environments run every registered id: each ``info`` key has one type from ``reset`` on."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode

import envs  # noqa: F401 - registers the GridNav ids

IDS = ["GridNav-M1-v0", "GridNav-M2-v0", "GridNav-Dynamic-M1-v0"]


def _types(info: dict) -> dict[str, type]:
    return {key: type(value) for key, value in info.items()}


@pytest.mark.parametrize("env_id", IDS)
def test_info_keys_keep_their_types_from_reset_on(env_id: str) -> None:
    env = gym.make(env_id)
    _, info = env.reset(seed=0)
    first = _types(info)
    assert first["heading"] is int and info["heading"] == -1
    rng = np.random.default_rng(0)
    for _ in range(300):
        _, _, terminated, truncated, info = env.step(int(rng.integers(4)))
        assert {k: t for k, t in _types(info).items() if k in first} == first
        if terminated or truncated:
            _, info = env.reset()
            assert _types(info) == first


@pytest.mark.parametrize("vectorization_mode", ["sync", "async"])
@pytest.mark.parametrize("autoreset", [AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP, AutoresetMode.DISABLED])
def test_make_vec_runs_in_every_mode(vectorization_mode: str, autoreset: AutoresetMode) -> None:
    vec = gym.make_vec("GridNav-M1-v0", num_envs=3, vectorization_mode=vectorization_mode,
                       vector_kwargs={"autoreset_mode": autoreset})
    try:
        obs, info = vec.reset(seed=[0, 1, 2])
        assert obs.shape == (3, 9, 9)
        assert info["heading"].tolist() == [-1, -1, -1]
        rng = np.random.default_rng(1)
        episodes = 0
        for _ in range(200):
            obs, reward, terminated, truncated, info = vec.step(rng.integers(4, size=3))
            assert obs.shape == (3, 9, 9) and reward.shape == (3,)
            assert info["steps"].dtype.kind == "i" and info["heading"].dtype.kind == "i"
            done = terminated | truncated
            episodes += int(done.sum())
            if autoreset is AutoresetMode.DISABLED and done.any():
                obs, info = vec.reset(options={"reset_mask": done})
        assert episodes > 0  # random moves on M1 collide within a few steps
    finally:
        vec.close()
