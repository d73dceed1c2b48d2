"""Periodic evaluation (``eval_callback:``) by SB3's own EvalCallback: ``evaluations.npz`` in SB3's format,
``best_model.zip`` that SB3's ``load`` reads, TensorBoard's ``eval/*``, evaluation every N timesteps or episodes,
training left as it is, and the learners that refuse it."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import yaml
from conftest import tiny_dqn
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

from harness.cli import main
from harness.config.loader import validate
from harness.learners.periodic_eval import PeriodicEval, periodic_eval
from harness.run.train import train

#: The paper's DQN on M1, 40 episodes of at most 30 steps, evaluated every 25 steps over 3 episodes.
DQN = {**tiny_dqn(40), "env": {"max_episode_steps": 30},
       "eval_callback": {"every_timesteps": 25, "n_eval_episodes": 3}}


def write(path: Path, data: dict) -> Path:
    path.write_text(yaml.safe_dump(data), encoding="utf-8")
    return path


def scalars(log_dir: Path, tag: str) -> list[tuple[int, float]]:
    events = EventAccumulator(str(log_dir), size_guidance={"scalars": 0})
    events.Reload()
    return [(e.step, e.value) for e in events.Scalars(tag)] if tag in events.Tags()["scalars"] else []


def test_dqn_writes_sb3s_evaluations_npz_best_model_and_eval_events(tmp_path: Path) -> None:
    from stable_baselines3 import DQN as SB3DQN

    result = train(write(tmp_path / "dqn.yaml", DQN), out=tmp_path / "run", progress=False)
    npz = np.load(tmp_path / "run" / "evaluations.npz")
    assert sorted(npz.files) == ["ep_lengths", "results", "successes", "timesteps"]
    steps = npz["timesteps"].tolist()
    assert steps == list(range(25, result.summary["timesteps"] + 1, 25)) and len(steps) >= 3
    assert npz["results"].shape == npz["ep_lengths"].shape == npz["successes"].shape == (len(steps), 3)
    assert ((npz["ep_lengths"] >= 1) & (npz["ep_lengths"] <= 30)).all()
    # The paper's rewards: -1 for a collision, 1 at the goal, small step costs between
    assert ((npz["results"] >= -31) & (npz["results"] <= 1)).all()
    SB3DQN.load(tmp_path / "run" / "best_model.zip")  # SB3's own load reads it
    mean_reward = scalars(tmp_path / "run" / "tb", "eval/mean_reward")
    assert [s for s, _ in mean_reward] == steps
    assert np.allclose([v for _, v in mean_reward], npz["results"].mean(axis=1))
    assert [s for s, _ in scalars(tmp_path / "run" / "tb", "eval/success_rate")] == steps
    # the per-episode greedy rollout keeps its own series (the paper's measure), no longer under eval/*
    assert len(scalars(tmp_path / "run" / "tb", "greedy/success")) == 40


def test_evaluation_every_n_episodes_follows_the_recorded_episodes(tmp_path: Path) -> None:
    data = {**DQN, "eval_callback": {"every_episodes": 4, "n_eval_episodes": 1}}
    result = train(write(tmp_path / "dqn.yaml", data), out=tmp_path / "run", progress=False)
    npz = np.load(tmp_path / "run" / "evaluations.npz")
    assert npz["timesteps"].tolist() == result.episodes["timesteps"].iloc[3::4].tolist()


def test_evaluation_leaves_training_as_it_is(tmp_path: Path) -> None:
    # A deterministic evaluation draws from no generator training uses: the same episodes as without it.
    evaluated = train(write(tmp_path / "dqn.yaml", DQN), out=tmp_path / "with", progress=False)
    plain = train(write(tmp_path / "plain.yaml", {**DQN, "eval_callback": None}), out=tmp_path / "without",
                  progress=False)
    pd.testing.assert_frame_equal(evaluated.episodes.drop(columns="wall_seconds"),
                                  plain.episodes.drop(columns="wall_seconds"))
    assert not (tmp_path / "without" / "evaluations.npz").exists()


def test_sb3_learner_evaluates_in_steps_of_all_its_environments(tmp_path: Path) -> None:
    # every_timesteps 40 with 2 environments: SB3's eval_freq 20 steps of the vectorised environment
    data = {"name": "ppo", "algo": "ppo", "env": {"id": "GridNav-M2-v0", "n_envs": 2},
            "ppo": {"n_steps": 16, "batch_size": 16, "n_epochs": 1}, "budget": {"episodes": None, "timesteps": 128},
            "eval_callback": {"every_timesteps": 40, "n_eval_episodes": 2}}
    train(write(tmp_path / "ppo.yaml", data), out=tmp_path / "run", progress=False)
    npz = np.load(tmp_path / "run" / "evaluations.npz")
    assert npz["timesteps"].tolist() == [40, 80, 120]
    assert npz["results"].shape == (3, 2)


def test_maskable_ppo_evaluates_with_its_masks() -> None:
    from sb3_contrib.common.maskable.callbacks import MaskableEvalCallback

    masked = validate({"name": "m", "algo": "maskable_ppo", "eval_callback": {"every_episodes": 5}}, "c")
    plain = validate({"name": "p", "algo": "ppo", "eval_callback": {"every_episodes": 5}}, "c")
    assert isinstance(periodic_eval(masked, Path("unused"), []), MaskableEvalCallback)
    callback = periodic_eval(plain, Path("unused"), [])
    assert isinstance(callback, PeriodicEval) and not isinstance(callback, MaskableEvalCallback)
    assert periodic_eval(validate({"name": "n"}, "c"), Path("unused"), []) is None


@pytest.mark.parametrize(("data", "key", "words"), [
    ({"name": "q", "algo": "qlearning", "eval_callback": {"every_episodes": 5}}, "eval_callback",
     "qlearning is not an SB3 model"),
    ({"name": "a", "algo": "ars", "budget": {"timesteps": 100}, "eval_callback": {"every_episodes": 5}},
     "eval_callback", "ars evaluates candidate weights inside one update"),
    ({**tiny_dqn(5), "eval_callback": {"n_eval_episodes": 5}}, "eval_callback",
     "set exactly one of every_timesteps and every_episodes"),
    ({**tiny_dqn(5), "eval_callback": {"every_timesteps": 5, "every_episodes": 5}}, "eval_callback",
     "set exactly one of every_timesteps and every_episodes"),
    ({**tiny_dqn(5), "eval_callback": {"every_episodes": 0}}, "eval_callback.every_episodes",
     "greater than or equal to 1"),
])
def test_a_bad_eval_callback_is_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str], data: dict, key: str,
                                         words: str) -> None:
    path = write(tmp_path / "c.yaml", data)
    assert main(["check", str(path)]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"error: {path}: {key}: ") and words in err and err.count("\n") == 1, err
