"""`harness tune`: a TPE search over a sweep spec's ranges, with pruning on the greedy success curve."""

from __future__ import annotations

import json
from pathlib import Path

import optuna
import pandas as pd
import pytest
import yaml
from conftest import REPO

from harness.config.errors import ConfigError
from harness.config.schema import ExperimentConfig
from harness.sweep import run_sweep
from harness.sweep.tune import REPORT_EVERY, REPORT_EVERY_STEPS, pruning_hook, trial_score, tune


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


def test_pruning_hook_under_a_step_budget_reports_at_each_multiple_of_the_step_interval() -> None:
    study = optuna.create_study()
    trial = study.ask()
    hook = pruning_hook(trial, window=2, steps=True)
    hook({"episode": 1, "timesteps": REPORT_EVERY_STEPS - 1, "greedy_success": False})  # no multiple passed yet
    hook({"episode": 2, "timesteps": REPORT_EVERY_STEPS + 3, "greedy_success": True})   # passes 1x: reported
    hook({"episode": 3, "timesteps": REPORT_EVERY_STEPS + 9, "greedy_success": True})   # same multiple: not again
    hook({"episode": 4, "timesteps": 3 * REPORT_EVERY_STEPS, "greedy_success": False})  # a long episode: 3x
    values = trial.storage.get_trial(trial._trial_id).intermediate_values
    assert values == {REPORT_EVERY_STEPS: 0.5, 3 * REPORT_EVERY_STEPS: 0.5}


def test_trial_score_is_in_the_budget_s_unit_with_partial_credit_for_never() -> None:
    summary = {"convergence_episode": 7, "convergence_timesteps": 1234, "episodes": 4, "timesteps": 5000}
    never = {**summary, "convergence_episode": None, "convergence_timesteps": None}
    rows = pd.DataFrame({"steps": [100, 100, 300, 500], "greedy_success": [False, True, True, False]})
    episodes = ExperimentConfig.model_validate({"name": "e", "budget": {"episodes": 40, "timesteps": 9000}})
    steps = ExperimentConfig.model_validate({"name": "s", "budget": {"episodes": None, "timesteps": 5000}})
    assert trial_score(summary, rows, episodes) == 7.0
    assert trial_score(never, rows, episodes) == 40 * (2 - 2 / 4)  # greedy success after 2 of 4 episodes
    assert trial_score(summary, rows, steps) == 1234.0
    assert trial_score(never, rows, steps) == 5000 * (2 - 400 / 1000)  # after 400 of the 1000 steps
    assert trial_score(never, rows.assign(greedy_success=False), steps) == 10000.0


def test_tune_under_a_step_budget_scores_in_steps_on_the_seeds_from_first_seed(tmp_path: Path) -> None:
    spec = {"name": "step-tune", "base": str(REPO / "experiments" / "sota" / "m2-qlearning-masked.yaml"),
            "params": {"qlearning.alpha": {"low": 0.05, "high": 0.5}}, "seeds": 2, "first_seed": 100,
            "set": {"budget.timesteps": 3000}}
    path = tmp_path / "tune.yaml"
    path.write_text(yaml.safe_dump(spec), encoding="utf-8")
    out = tmp_path / "out"
    _, study = tune(path, trials=2, out=out)
    assert study.metric_names == ["median_convergence_timesteps"]
    assert sorted(p.name for p in (out / "trial-0").iterdir()) == ["seed-100", "seed-101"]
    for trial in study.trials:
        scores = []
        for seed in (100, 101):
            run = out / f"trial-{trial.number}" / f"seed-{seed}"
            summary = json.loads((run / "summary.json").read_text())
            rows = pd.read_csv(run / "episodes.csv")
            assert summary["seed"] == seed
            conv = summary["convergence_timesteps"]
            if conv is not None:  # the step at the end of the convergence episode
                assert int(rows["timesteps"].iloc[summary["convergence_episode"] - 1]) == conv
                scores.append(conv)
            else:
                scores.append(3000 * (2 - (rows["steps"] * rows["greedy_success"]).sum() / rows["steps"].sum()))
        assert trial.value == pytest.approx(sum(scores) / 2)


def test_a_sweep_refuses_first_seed(tmp_path: Path) -> None:
    path = tmp_path / "sweep.yaml"
    path.write_text(yaml.safe_dump({"name": "s", "base": str(REPO / "experiments" / "m1.yaml"),
                                    "params": {"dqn.gamma": [0.9]}, "first_seed": 3}))
    with pytest.raises(ConfigError, match="first_seed"):
        run_sweep(path, out=tmp_path / "out")


@pytest.mark.parametrize("spec", sorted(p.name for p in (REPO / "sweeps" / "tune-sota").glob("*.yaml")))
def test_every_shipped_tuning_spec_builds_at_both_ends_of_its_space(spec: str) -> None:
    """Each learner's search is 4 keys on the comparison's step budget, on seeds away from it; the
    config at the low end and at the high end of every key (a list's first and last value) validates and builds
    its model."""
    from harness.run.preflight import check_env_config
    from harness.sweep.spec import Range, cell_config, load_sweep

    path = REPO / "sweeps" / "tune-sota" / spec
    sweep = load_sweep(path)
    assert sweep.spec.tuning and len(sweep.spec.params) == 4
    assert sweep.spec.first_seed >= 10 and sweep.spec.seeds == 2
    for end in (0, -1):
        values = {key: (space.low, space.high)[end] if isinstance(space, Range) else space[end]
                  for key, space in sweep.spec.params.items()}
        config = cell_config(sweep.base, values, "end", str(path))
        assert (config.budget.episodes, config.budget.timesteps) == (None, 15000)
        check_env_config(config, str(path))


def test_a_tuning_spec_s_lists_are_categories_of_any_length(tmp_path: Path) -> None:
    path = tmp_path / "tune.yaml"
    path.write_text(yaml.safe_dump({"name": "t", "base": str(REPO / "experiments" / "m1.yaml"),
                                    "params": {"dqn.learning_rate": {"low": 0.001, "high": 0.1},
                                               "dqn.gamma": [0.9, 0.95], "dqn.batch_size": [16, 32, 64]}}))
    from harness.sweep.spec import load_sweep

    assert len(load_sweep(path).cells) == 1  # the base: the search samples the rest
    with pytest.raises(ConfigError, match="range"):
        run_sweep(path, out=tmp_path / "out")  # a sweep needs lists of values


def quick_spec(tmp_path: Path, timesteps: int = 600) -> Path:
    """A search over tabular Q-learning on M1 (fractions of a second per run): 3 continuous keys."""
    spec = {"name": "quick", "base": str(REPO / "experiments" / "m1-qlearning.yaml"),
            "params": {"qlearning.alpha": {"low": 0.01, "high": 1.0, "log": True},
                       "qlearning.gamma": {"low": 0.8, "high": 0.999},
                       "exploration.decay": {"low": 0.9, "high": 0.999}},
            "seeds": 1, "set": {"budget.episodes": None, "budget.timesteps": timesteps}}
    path = tmp_path / "quick.yaml"
    path.write_text(yaml.safe_dump(spec), encoding="utf-8")
    return path


def test_two_workers_run_exactly_the_asked_trials_at_distinct_points(tmp_path: Path) -> None:
    """Each worker used to seed its sampler alike (TPESampler(seed=0)), so two workers tried every point twice;
    and both finished a trial past the budget. Two rounds: the resumed search samples new points too."""
    spec = quick_spec(tmp_path)
    _, study = tune(spec, trials=6, workers=2, out=tmp_path / "out")
    assert [t.state for t in study.trials].count(optuna.trial.TrialState.COMPLETE) == len(study.trials) == 6
    _, study = tune(spec, trials=10, workers=2, out=tmp_path / "out")  # resume: 4 more
    assert len(study.trials) == 10
    points = {tuple(sorted(t.params.items())) for t in study.trials}
    assert len(points) == 10
