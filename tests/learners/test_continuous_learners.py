"""The continuous-action learners (SAC, TD3, DDPG, PPO and A2C on Box actions, TQC, CrossQ) through
``harness train`` on the continuous world: the usual run folder, a greedy rollout after every episode, the disc's
optimum in the summary, and a ``model.zip`` that the library's own ``load`` reads."""

from __future__ import annotations

import json
from pathlib import Path

import pandas as pd
import pytest
import yaml

from harness.cli import main
from harness.config.learner_table import ALGORITHMS, SB3_ALGORITHMS
from harness.config.sections import algorithm_class
from harness.core.policy_rollout import PolicyRollout
from harness.run.play import load_run, play
from harness.run.train import train

CONTINUOUS = ["a2c", "crossq", "ddpg", "ppo", "sac", "td3", "tqc"]
#: Small rollouts, buffers and early starts: a few hundred steps in all.
FAST = {"sac": {"learning_starts": 10, "buffer_size": 2000}, "td3": {"learning_starts": 10, "buffer_size": 2000},
        "ddpg": {"learning_starts": 10, "buffer_size": 2000}, "tqc": {"learning_starts": 10, "buffer_size": 2000},
        "crossq": {"learning_starts": 10, "buffer_size": 2000}, "ppo": {"n_steps": 16, "batch_size": 16,
                                                                         "n_epochs": 2}, "a2c": {"n_steps": 8}}
ENV = {"id": "GridNav-Continuous-M1-v0", "kwargs": {"observation": "lidar", "max_episode_steps": 40}}


def write_config(tmp_path: Path, algo: str, **extra: object) -> Path:
    data = {"name": f"{algo}-continuous", "env": ENV, "algo": algo, algo: FAST.get(algo, {}),
            "policy": {"net_arch": [32, 32]}, "budget": {"episodes": 6, "timesteps": 2000}, **extra}
    path = tmp_path / f"{algo}.yaml"
    path.write_text(yaml.safe_dump(data), encoding="utf-8")
    return path


def test_the_table_s_continuous_learners_are_these() -> None:
    assert sorted(n for n in SB3_ALGORITHMS if ALGORITHMS[n].takes(continuous=True)) == sorted(
        [*CONTINUOUS, "ars", "trpo"])


@pytest.mark.parametrize("algo", CONTINUOUS)
def test_learner_trains_on_continuous_actions_and_plain_sb3_loads_its_model(tmp_path: Path, algo: str) -> None:
    out = tmp_path / "run"
    result = train(write_config(tmp_path, algo), out=out, progress=False)
    rows = pd.read_csv(out / "episodes.csv")
    summary = json.loads((out / "summary.json").read_text())
    # Training ends with the step that ends episode 6, so the saved model is the one the last rollout followed.
    assert len(rows) == 6 and summary["timesteps"] == rows["timesteps"].iloc[-1] and result.summary["algo"] == algo
    assert set(rows["greedy_outcome"]) <= {"goal", "collision", "timeout"}
    assert summary["optimal"]["path_length"] == pytest.approx(14.2779, abs=1e-4)  # the disc's, radius 0.25
    assert list((out / "tb").glob("events.out.tfevents.*"))
    model = algorithm_class(algo).load(out / "model.zip", device="cpu")
    assert model.num_timesteps == summary["timesteps"] and model._n_updates > 0
    # The library's deterministic actions from the start give the recorded final greedy path.
    loaded = load_run(out)
    rollout = PolicyRollout(loaded.env.unwrapped, loaded.env.spec.max_episode_steps)
    path = rollout.rollout(lambda observation: model.predict(observation, deterministic=True)[0])
    final = summary["final_greedy"]
    assert [list(p) for p in path.path] == final["path"]
    assert path.path_length == pytest.approx(final["path_length"]) and path.turns == final["turns"]
    loaded.env.close()
    if algo == "sac":  # harness play: the same rollout, animated with the disc, its heading and its trajectory
        (episode,), optimum = play(out, gif=tmp_path / "play.gif")
        assert episode.steps == len(path.path) - 1 and episode.outcome.startswith(path.outcome[:4])
        assert len(episode.frames) == episode.steps + 1 and optimum["turns"] >= 1
        assert (tmp_path / "play.gif").stat().st_size > 0


@pytest.mark.parametrize(("algo", "env_id", "named"), [("sac", "GridNav-M1-v0", "sac cannot learn GridNav-M1-v0's "
                                                                                  "discrete actions"),
                                                       ("dqn", "GridNav-Continuous-M1-v0", "dqn cannot learn")])
def test_a_learner_of_the_other_action_space_is_one_line_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                                                algo: str, env_id: str, named: str) -> None:
    path = write_config(tmp_path, algo, env={"id": env_id})
    assert main(["check", str(path)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and f"algo: {named}" in err


def test_an_out_of_bounds_env_option_is_one_line_naming_it(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = write_config(tmp_path, "sac", env={"id": "GridNav-Continuous-M2-v0", "kwargs": {"radius": 0.7}})
    assert main(["train", str(path), "--out", str(tmp_path / "run")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "env.kwargs.radius: radius must be > 0 and <= 0.49, got 0.7" in err
    assert not (tmp_path / "run").exists()


def test_the_experiment_config_checks() -> None:
    assert main(["check", str(Path(__file__).parents[2] / "experiments" / "continuous" / "m1-sac.yaml")]) == 0
