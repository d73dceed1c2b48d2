"""`harness tune`: a TPE search over a sweep spec's ranges, with pruning on the greedy success curve."""

from __future__ import annotations

import json
from pathlib import Path

import optuna
import pytest
import yaml

from harness.config import ExperimentConfig
from harness.errors import ConfigError
from harness.sweep.tune import REPORT_EVERY, pruning_hook, tune

REPO = Path(__file__).resolve().parents[1]


def write_spec(tmp_path: Path) -> Path:
    spec = {"name": "tiny-tune", "base": str(REPO / "experiments" / "m1.yaml"),
            "params": {"dqn.learning_rate": {"low": 0.001, "high": 0.1, "log": True},
                       "dqn.gamma": [0.9, 0.95]},
            "seeds": 1, "set": {"budget.episodes": 4}}
    path = tmp_path / "tune.yaml"
    path.write_text(yaml.safe_dump(spec), encoding="utf-8")
    return path


def test_tune_runs_the_asked_trials_and_writes_the_best_config(tmp_path: Path) -> None:
    out = tmp_path / "out"
    tune_dir, study = tune(write_spec(tmp_path), trials=3, workers=1, out=out)
    assert tune_dir == out
    assert study.metric_names == ["median_convergence_episode"]  # what optuna-dashboard calls the objective
    finished = [t for t in study.trials if t.state.is_finished()]
    assert len(finished) == 3
    for trial in finished:
        assert 0.001 <= trial.params["dqn.learning_rate"] <= 0.1
        assert trial.params["dqn.gamma"] in (0.9, 0.95)
    best = json.loads((out / "best.json").read_text())
    config = ExperimentConfig.model_validate(yaml.safe_load((out / "best.yaml").read_text()))
    assert config.dqn.learning_rate == best["params"]["dqn.learning_rate"]
    assert config.dqn.gamma == best["params"]["dqn.gamma"]
    assert config.budget.episodes == 4
    assert best["value"] == study.best_value
    assert (out / "tune.csv").read_text().count("\n") == 4  # header + 3 trials
    assert (out / "trial-0" / "seed-0" / "summary.json").exists()


def test_pruning_hook_reports_the_recent_greedy_failure_rate_and_prunes() -> None:
    study = optuna.create_study(pruner=optuna.pruners.ThresholdPruner(upper=0.5))
    trial = study.ask()
    hook = pruning_hook(trial, window=4)
    for episode in range(1, REPORT_EVERY):
        hook({"episode": episode, "greedy_success": episode % 2 == 0})
    with pytest.raises(optuna.TrialPruned):
        hook({"episode": REPORT_EVERY, "greedy_success": False})  # last 4: T F T F -> F T F F: 3/4 failures
    assert trial.storage.get_trial(trial._trial_id).intermediate_values == {REPORT_EVERY: 0.75}


def test_tune_without_params_is_a_config_error(tmp_path: Path) -> None:
    path = tmp_path / "empty.yaml"
    path.write_text(yaml.safe_dump({"name": "e", "base": str(REPO / "experiments" / "m1.yaml")}))
    with pytest.raises(ConfigError, match="params"):
        tune(path, trials=1)
