"""The SB3 knobs of a config: ``env.vec`` (SB3's DummyVecEnv or SubprocVecEnv), ``device`` and ``verbose`` passed
to SB3, and ``summary.timesteps`` as SB3's ``num_timesteps``."""

from __future__ import annotations

from pathlib import Path

import pandas as pd
import pytest
import torch
import yaml
from conftest import tiny_dqn

from harness.cli import main
from harness.config.loader import validate
from harness.run.train import train

#: A2C on M2 with four environments and 5-step rollouts: 20 steps per update.
A2C = {"name": "a2c4", "algo": "a2c", "env": {"id": "GridNav-M2-v0", "n_envs": 4}, "a2c": {"n_steps": 5},
       "budget": {"episodes": None, "timesteps": 400}}


def write(path: Path, data: dict) -> Path:
    path.write_text(yaml.safe_dump(data), encoding="utf-8")
    return path


def test_summary_timesteps_are_the_saved_models_num_timesteps(tmp_path: Path) -> None:
    from stable_baselines3 import A2C as SB3A2C

    result = train(write(tmp_path / "a2c.yaml", A2C), out=tmp_path / "run", progress=False)
    loaded = SB3A2C.load(tmp_path / "run" / "model.zip")
    # 400 steps in all; the last recorded episode ended before the last step (episodes still in progress then)
    assert result.summary["timesteps"] == loaded.num_timesteps == 400
    assert result.episodes["timesteps"].iloc[-1] < 400


def test_summary_timesteps_count_the_step_that_ended_training(tmp_path: Path) -> None:
    # The episode budget ends training in the middle of a rollout: the step it ended in counts, once, in both.
    from stable_baselines3 import A2C as SB3A2C

    data = {**A2C, "budget": {"episodes": 7, "timesteps": 400}}
    result = train(write(tmp_path / "a2c.yaml", data), out=tmp_path / "run", progress=False)
    loaded = SB3A2C.load(tmp_path / "run" / "model.zip")
    assert len(result.episodes) == 7
    assert result.summary["timesteps"] == loaded.num_timesteps
    assert loaded.num_timesteps % 4 == 0  # whole steps of the four environments
    assert 0 <= loaded.num_timesteps - result.episodes["timesteps"].iloc[-1] < 4


def test_subproc_vec_env_runs_the_same_episodes_as_dummy(tmp_path: Path) -> None:
    data = {**A2C, "env": {**A2C["env"], "n_envs": 2}, "budget": {"episodes": None, "timesteps": 200}}
    dummy = train(write(tmp_path / "dummy.yaml", data), out=tmp_path / "dummy", progress=False)
    sub = train(write(tmp_path / "sub.yaml", {**data, "env": {**data["env"], "vec": "subproc"}}),
                out=tmp_path / "sub", progress=False)
    assert len(dummy.episodes) > 5
    pd.testing.assert_frame_equal(sub.episodes.drop(columns="wall_seconds"),
                                  dummy.episodes.drop(columns="wall_seconds"))
    assert sub.summary["timesteps"] == dummy.summary["timesteps"] == 200


@pytest.mark.parametrize(("data", "key", "words"), [
    ({**tiny_dqn(5), "env": {"vec": "subproc"}}, "env.vec", "dqn steps one environment in this process"),
    ({**A2C, "env": {**A2C["env"], "vec": "subproc"}, "checkpoint_every": 5}, "checkpoint_every",
     "which env.vec: subproc runs in other processes"),
    ({"name": "q", "algo": "qlearning", "device": "cuda"}, "device", "qlearning's Q-table"),
    ({"name": "q", "algo": "qlearning", "verbose": 1}, "verbose", "prints no console table"),
    ({**A2C, "device": "gpu"}, "device", "'auto', 'cpu' or 'cuda'"),
    ({**A2C, "a2c": {"device": "cpu"}}, "a2c.device", "top-level device:"),
])
def test_a_knob_the_learner_does_not_take_is_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                                      data: dict, key: str, words: str) -> None:
    path = write(tmp_path / "c.yaml", data)
    assert main(["check", str(path)]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"error: {path}: {key}: ") and words in err and err.count("\n") == 1, err


@pytest.mark.skipif(torch.cuda.is_available(), reason="this machine has a CUDA device")
def test_cuda_without_a_cuda_device_is_refused_at_check_time(tmp_path: Path, capsys) -> None:
    path = write(tmp_path / "c.yaml", {**tiny_dqn(5), "device": "cuda"})
    assert main(["check", str(path)]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"error: {path}: device: is cuda but torch ") and "sees no CUDA device" in err
    assert err.count("\n") == 1


@pytest.mark.parametrize("algo", ["a2c", "dqn"])
def test_device_and_verbose_reach_the_sb3_constructor(monkeypatch: pytest.MonkeyPatch, algo: str) -> None:
    from harness.core.environment import make_env
    from harness.learners import dqn, sb3
    from harness.learners.dqn import PaperDQN
    from harness.learners.sb3 import algorithm_class

    seen: dict[str, object] = {}
    base = algorithm_class("a2c") if algo == "a2c" else PaperDQN

    class Spy(base):  # type: ignore[misc, valid-type]
        def __init__(self, *args: object, **kwargs: object) -> None:
            seen.update(device=kwargs["device"], verbose=kwargs["verbose"])
            super().__init__(*args, **{**kwargs, "device": "cpu"})

    config = validate({**(A2C if algo == "a2c" else tiny_dqn(5)), "device": "auto", "verbose": 2}, "c")
    if algo == "a2c":
        monkeypatch.setattr(sb3, "algorithm_class", lambda name: Spy)
        sb3.build_model(config, make_env(config))
    else:
        monkeypatch.setattr(dqn, "PaperDQN", Spy)
        dqn.build_model(config, make_env(config), dqn.EpisodeSchedule(config.exploration))
    assert seen == {"device": "auto", "verbose": 2}


def test_verbose_prints_sb3s_console_table(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    # PPO dumps its logs after every rollout (log_interval 1): 16 steps x 2 environments.
    data = {"name": "ppo", "algo": "ppo", "env": {"id": "GridNav-M2-v0", "n_envs": 2},
            "ppo": {"n_steps": 16, "batch_size": 16, "n_epochs": 1}, "budget": {"episodes": None, "timesteps": 128}}
    train(write(tmp_path / "quiet.yaml", data), out=tmp_path / "quiet", progress=False)
    assert "total_timesteps" not in capsys.readouterr().out
    train(write(tmp_path / "loud.yaml", {**data, "verbose": 1}), out=tmp_path / "loud", progress=False)
    out = capsys.readouterr().out
    # SB3's table, with its rollout statistics from Monitor and its train/* values
    assert out.count("total_timesteps") >= 2 and "ep_rew_mean" in out and "| train/" in out, out
    assert "Using cpu device" in out
