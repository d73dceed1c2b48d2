"""Every SB3 and sb3-contrib learner through ``harness train``: the same run folder and measures as the paper's
DQN, the library's own ``load``, and config sections checked against the class signature."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import yaml

from harness.cli import main
from harness.config.errors import ConfigError
from harness.config.learner_table import ALGORITHMS, SB3_ALGORITHMS
from harness.config.loader import validate
from harness.config.sections import algorithm_class
from harness.core.greedy import GreedyEvaluator
from harness.core.metrics import CONVERGENCE_DEFINITIONS
from harness.core.recorder import EPISODE_COLUMNS
from harness.run.lifecycle import run_hparams
from harness.run.play import load_run

#: Small rollouts and an early start for the learners whose defaults need thousands of steps before learning.
FAST = {
    "ppo": {"n_steps": 32, "batch_size": 32, "n_epochs": 2},
    "maskable_ppo": {"n_steps": 32, "batch_size": 32, "n_epochs": 2},
    "trpo": {"n_steps": 32, "batch_size": 32},
    "a2c": {"n_steps": 5},
    "dqn_sb3": {"learning_starts": 50, "buffer_size": 5000},
    "qrdqn": {"learning_starts": 50, "buffer_size": 5000},
    "ars": {"n_delta": 2, "n_eval_episodes": 1},
}
#: The learners of the grid's discrete moves (the continuous-only ones: tests/learners/test_continuous_learners.py).
DISCRETE = sorted(name for name in SB3_ALGORITHMS if ALGORITHMS[name].takes(continuous=False))


def write_config(tmp_path: Path, algo: str, **extra: object) -> Path:
    data = {"name": f"{algo}-m2", "env": {"id": "GridNav-M2-v0", "n_envs": 2 if algo != "ars" else 1},
            "algo": algo, algo: FAST[algo], "budget": {"episodes": 40, "timesteps": 400}, **extra}
    path = tmp_path / f"{algo}.yaml"
    path.write_text(yaml.safe_dump(data), encoding="utf-8")
    return path


@pytest.mark.parametrize("algo", DISCRETE)
def test_learner_trains_through_harness_train_and_writes_a_full_run_folder(tmp_path: Path, algo: str) -> None:
    out = tmp_path / "run"
    assert main(["train", str(write_config(tmp_path, algo)), "--out", str(out)]) == 0
    rows = pd.read_csv(out / "episodes.csv")
    summary = json.loads((out / "summary.json").read_text())
    assert list(rows.columns) == list(EPISODE_COLUMNS)
    assert 1 <= len(rows) <= 40 and summary["episodes"] == len(rows)
    # timesteps count the steps of every environment, so they never fall behind the recorded episodes' own steps
    assert (np.diff(rows["timesteps"]) >= 0).all()
    assert (rows["timesteps"] >= rows["steps"].cumsum()).all()
    assert set(rows["greedy_outcome"]) <= {"goal", "collision", "loop"}
    assert rows["greedy_steps"].min() >= 1
    assert summary["algo"] == algo
    assert set(summary["convergence"]["episodes"]) == set(CONVERGENCE_DEFINITIONS)
    assert summary["param_count"] > 0
    assert list((out / "tb").glob("events.out.tfevents.*"))

    # The library's own load reads the model, and its deterministic actions give the recorded final path.
    model = algorithm_class(algo).load(out / "model.zip", device="cpu")
    # PolicyLearner re-evaluates the greedy policy when _n_updates changes: upstream must still count there
    assert model._n_updates > 0
    loaded = load_run(out)
    evaluator = GreedyEvaluator(loaded.env.unwrapped)
    masks = {"action_masks": ~evaluator.blocked} if algo == "maskable_ppo" else {}
    actions, _ = model.predict(evaluator.observations, deterministic=True, **masks)
    path = evaluator.rollout(np.asarray(actions))
    assert [list(c) for c in path.path] == summary["final_greedy"]["path"]
    assert type(loaded.model) is type(model)
    loaded.env.close()


def test_one_environment_counts_exactly_the_recorded_steps(tmp_path: Path) -> None:
    config = write_config(tmp_path, "a2c", env={"id": "GridNav-M2-v0", "n_envs": 1})
    assert main(["train", str(config), "--out", str(tmp_path / "run")]) == 0
    rows = pd.read_csv(tmp_path / "run" / "episodes.csv")
    assert rows["timesteps"].tolist() == rows["steps"].cumsum().tolist()


def test_maskable_ppo_never_moves_into_an_obstacle(tmp_path: Path) -> None:
    assert main(["train", str(write_config(tmp_path, "maskable_ppo")), "--out", str(tmp_path / "run")]) == 0
    rows = pd.read_csv(tmp_path / "run" / "episodes.csv")
    assert not rows["collision"].any()
    assert "collision" not in set(rows["greedy_outcome"])


@pytest.mark.parametrize("algo", DISCRETE)
@pytest.mark.parametrize(("value", "problem"), [({"n_stepz": 5}, "unknown key"),
                                                ({"learning_rate": "fast"}, "must be of type")])
def test_section_rejects_an_unknown_key_and_a_wrong_type_with_exit_2(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], algo: str, value: dict[str, object], problem: str) -> None:
    path = write_config(tmp_path, algo)
    data = yaml.safe_load(path.read_text())
    data[algo] = value
    path.write_text(yaml.safe_dump(data))
    assert main(["train", str(path), "--out", str(tmp_path / "run")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0
    assert f"{algo}.{next(iter(value))}: {problem}" in err
    assert not (tmp_path / "run").exists()


@pytest.mark.parametrize(("overrides", "key"), [
    ({"aids": {"action_masking": True}}, "aids.action_masking"),
    ({"exploration": {"initial": 0.5}}, "exploration"),
    ({"policy": {"init": "glorot_uniform"}}, "policy.init"),
    ({"ppo": {"policy_kwargs": {"net_arch": [8]}}}, "ppo.policy_kwargs.net_arch"),
    ({"ppo": {"policy_kwargs": {"features_extractor_class": "x"}}}, "ppo.policy_kwargs.features_extractor_class"),
    ({"qrdqn": {"policy_kwargs": {"n_quantiles": "ten"}}, "algo": "qrdqn"}, "qrdqn.policy_kwargs.n_quantiles"),
    ({"ppo": {"seed": 3}}, "ppo.seed"),
])
def test_options_the_learner_does_not_have_are_refused(overrides: dict[str, object], key: str) -> None:
    with pytest.raises(ConfigError) as info:
        validate({"name": "x", "algo": "ppo", **overrides}, "c.yaml")  # overrides may name another algo
    assert info.value.key == key


def test_a_value_the_library_refuses_is_exit_2_before_the_run_folder(tmp_path: Path,
                                                                    capsys: pytest.CaptureFixture[str]) -> None:
    path = write_config(tmp_path, "ppo")
    data = yaml.safe_load(path.read_text())
    data["ppo"]["batch_size"] = 1  # PPO asserts batch_size > 1
    path.write_text(yaml.safe_dump(data))
    assert main(["train", str(path), "--out", str(tmp_path / "run")]) == 2
    assert "ppo: PPO refused these keywords" in capsys.readouterr().err
    assert not (tmp_path / "run").exists()


def test_paper_learners_step_one_environment() -> None:
    with pytest.raises(ConfigError) as info:
        validate({"name": "x", "algo": "dqn", "env": {"n_envs": 4}}, "c.yaml")
    assert info.value.key == "env.n_envs"


def test_sections_forward_their_values_and_tuples(tmp_path: Path) -> None:
    config = validate({"name": "x", "algo": "dqn_sb3", "dqn_sb3": {"train_freq": [2, "episode"], "gamma": 0.5}},
                      "c.yaml")
    assert config.gamma == 0.5
    assert validate({"name": "x", "algo": "ars"}, "c.yaml").gamma == 1.0  # ARS does not discount
    assert validate({"name": "x", "algo": "ppo"}, "c.yaml").gamma == 0.99  # PPO's own default
    from harness.core.environment import make_env
    from harness.learners.sb3 import build_model

    model = build_model(config, make_env(config))
    assert (model.train_freq.frequency, model.train_freq.unit.value) == (2, "episode")
    assert model.gamma == 0.5


def test_a_sections_policy_kwargs_reach_the_policy_beside_the_harness_network() -> None:
    from harness.core.environment import make_env
    from harness.learners.sb3 import build_model, param_count

    config = validate({"name": "x", "algo": "qrdqn", "env": {"id": "GridNav-M2-v0"},
                       "qrdqn": {"policy_kwargs": {"n_quantiles": 10}}}, "c.yaml")
    model = build_model(config, make_env(config))
    assert model.policy.n_quantiles == 10
    # Flatten(121) -> 128 -> 128 -> 4 actions x 10 quantiles
    assert param_count(model) == 121 * 128 + 128 + 128 * 128 + 128 + 128 * 40 + 40


def test_hparams_of_a_run_leave_out_the_other_learners_sections() -> None:
    hparams = run_hparams(validate({"name": "x", "algo": "ppo", "ppo": {"n_steps": 64}}, "c.yaml"))
    assert hparams["ppo.n_steps"] == 64
    assert not [k for k in hparams if k.startswith(("dqn.", "qlearning.", "a2c.", "ars."))]


def test_a_sweep_cell_the_library_refuses_fails_before_the_sweep_folder(tmp_path: Path,
                                                                       capsys: pytest.CaptureFixture[str]) -> None:
    base = write_config(tmp_path, "ppo")
    spec = tmp_path / "sweep.yaml"
    spec.write_text(yaml.safe_dump({"name": "s", "base": base.name, "mode": "grid",
                                    "params": {"ppo.batch_size": [32, 1]}, "seeds": 1}))
    assert main(["sweep", str(spec), "--out", str(tmp_path / "sweep")]) == 2
    assert "PPO refused these keywords" in capsys.readouterr().err
    assert not (tmp_path / "sweep").exists()
