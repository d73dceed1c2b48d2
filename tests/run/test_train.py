"""`harness.train`: the network, the loss, the run folder, budgets, early stop, divergence and determinism.

Every run here is tiny (a few episodes, a small replay buffer) so that the file runs in seconds.
"""

from __future__ import annotations

import copy
import csv
import io
import json
import random
import sys
from pathlib import Path
from typing import Any

import gymnasium
import numpy as np
import pandas as pd
import pytest
import stable_baselines3
import torch
import torch.nn.functional as F  # noqa: N812 - the conventional alias
import yaml
from stable_baselines3.common.logger import Logger
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator
from tensorboard.plugins.hparams import plugin_data_pb2
from torch import nn

import harness
from harness.config.errors import ConfigError
from harness.config.loader import apply_overrides, validate
from harness.config.registry import LOSSES
from harness.config.schema import ExperimentConfig
from harness.core.environment import make_env
from harness.core.greedy import GreedyEvaluator
from harness.core.metrics import CONVERGENCE_DEFINITIONS, convergence_episode, convergence_episodes
from harness.core.progress import progress_bar
from harness.core.recorder import EpisodeRecorder, FunctionLearner
from harness.core.schedules import EpisodeSchedule, epsilon_after
from harness.learners.dqn import PaperDQN, build_model, param_count
from harness.run.train import RunResult, train

REQUIRED_COLUMNS = ["episode", "timesteps", "steps", "reward", "success", "collision", "turns", "epsilon",
                    "greedy_success", "greedy_steps"]
TIME_KEYS = {"wall_seconds", "fps", "convergence_wall_seconds", "versions"}
#: A one-row map on which tabular Q-learning converges within a few dozen episodes.
LINE_MAP = "S..G"


def tiny(overrides: dict[str, Any] | None = None) -> ExperimentConfig:
    """A DQN run on M1 of 8 episodes with a small replay buffer; ``overrides`` are dotted keys."""
    data = {"name": "tiny", "budget": {"episodes": 8, "timesteps": 5000},
            "dqn": {"buffer_size": 500, "learning_starts": 16, "batch_size": 8}}
    return validate(apply_overrides(data, overrides or {}), "test")


def line_qlearning(overrides: dict[str, Any] | None = None) -> ExperimentConfig:
    return tiny({"algo": "qlearning", "env.id": "GridNav-v0", "env.kwargs.map": LINE_MAP,
                 "convergence.window": 3, **(overrides or {})})


def without_time(path: Path) -> list[list[str]]:
    """The rows of an episodes.csv, as written, without the wall_seconds column."""
    with path.open(newline="") as handle:
        rows = list(csv.reader(handle))
    drop = rows[0].index("wall_seconds")
    return [row[:drop] + row[drop + 1:] for row in rows]


@pytest.fixture(scope="module")
def dqn_run(tmp_path_factory) -> RunResult:
    return train(tiny(), out=tmp_path_factory.mktemp("dqn") / "run")


@pytest.fixture(scope="module")
def qlearning_run(tmp_path_factory) -> RunResult:
    return train(tiny({"algo": "qlearning"}), out=tmp_path_factory.mktemp("qlearning") / "run")


# --- the network ----------------------------------------------------------------------------------------


def _model(config: ExperimentConfig) -> PaperDQN:
    return build_model(config, make_env(config), EpisodeSchedule(config.exploration))


def test_m2_network_has_32644_trainable_parameters():
    model = _model(tiny({"env.id": "GridNav-M2-v0"}))
    assert param_count(model) == 32644  # paper Table 1
    linear = [m for m in model.q_net.modules() if isinstance(m, nn.Linear)]
    assert [(m.in_features, m.out_features) for m in linear] == [(121, 128), (128, 128), (128, 4)]


def test_m1_network_has_27524_trainable_parameters():
    model = _model(tiny())
    assert param_count(model) == 27524
    # The target network is a copy and is not counted.
    assert sum(p.numel() for p in model.q_net_target.parameters()) == 27524


def test_m2_run_reports_32644_parameters(tmp_path):
    result = train(tiny({"env.id": "GridNav-M2-v0", "budget.episodes": 2}), out=tmp_path / "run")
    assert result.summary["param_count"] == 32644
    assert result.summary["optimal"] == {"path_length": 20, "turns": 6}


def test_policy_activation_and_net_arch_come_from_the_config():
    model = _model(tiny({"policy.net_arch": [16, 8, 4], "policy.activation": "tanh"}))
    linear = [m for m in model.q_net.modules() if isinstance(m, nn.Linear)]
    assert [m.out_features for m in linear] == [16, 8, 4, 4]
    assert sum(isinstance(m, nn.Tanh) for m in model.q_net.modules()) == 3
    assert not any(isinstance(m, nn.ReLU) for m in model.q_net.modules())


def test_build_model_passes_the_dqn_keywords():
    config = tiny({"dqn.learning_rate": 0.003, "dqn.gamma": 0.9, "dqn.target_update_interval": 77,
                   "dqn.loss": "huber", "exploration.initial": 0.7})
    model = _model(config)
    assert isinstance(model, PaperDQN)
    assert (model.learning_rate, model.gamma, model.batch_size, model.buffer_size) == (0.003, 0.9, 8, 500)
    assert model.target_update_interval == 77
    assert model.loss == "huber"
    assert model.exploration_rate == 0.7
    assert model.exploration_schedule(0.0) == 0.7  # the per-episode schedule, not SB3's linear one


# --- the loss -------------------------------------------------------------------------------------------


def _loss_after_one_train_step(loss: str, monkeypatch) -> tuple[float, float, float]:
    """One `PaperDQN.train` step on a hand-filled replay buffer.

    Returns the logged loss and the MSE and Huber losses computed by hand from the same batch and the
    networks as they were before the step.
    """
    config = tiny({"dqn.loss": loss, "dqn.gamma": 0.9})
    env = make_env(config)
    model = _model(config)
    model.set_logger(Logger(folder=None, output_formats=[]))
    evaluator = GreedyEvaluator(env.unwrapped)
    rng = np.random.default_rng(0)
    for i in range(16):  # rewards far from the Q-values, so that MSE and Huber differ
        model.replay_buffer.add(evaluator.observations[i][None], evaluator.observations[i + 1][None],
                                np.array([i % 4]), np.array([rng.choice([-3.0, 2.5, 4.0])]),
                                np.array([i % 5 == 0]), [{}])
    sampled = []
    sample = model.replay_buffer.sample

    def spy(*args, **kwargs):
        sampled.append(sample(*args, **kwargs))
        return sampled[-1]

    monkeypatch.setattr(model.replay_buffer, "sample", spy)
    online, target = copy.deepcopy(model.q_net), copy.deepcopy(model.q_net_target)
    model.train(gradient_steps=1, batch_size=8)
    batch = sampled[0]
    with torch.no_grad():
        next_q = target(batch.next_observations).max(dim=1).values.reshape(-1, 1)
        target_q = batch.rewards + (1 - batch.dones) * 0.9 * next_q
        current_q = online(batch.observations).gather(1, batch.actions.long())
    logged = model.logger.name_to_value["train/loss"]
    return logged, F.mse_loss(current_q, target_q).item(), F.smooth_l1_loss(current_q, target_q).item()


def test_mse_loss_is_the_mean_squared_td_error(monkeypatch):
    logged, mse, huber = _loss_after_one_train_step("mse", monkeypatch)
    assert mse > huber + 0.5  # the test can tell them apart
    assert logged == pytest.approx(mse, rel=1e-6)


def test_huber_loss_is_smooth_l1_as_in_sb3(monkeypatch):
    logged, mse, huber = _loss_after_one_train_step("huber", monkeypatch)
    assert mse > huber + 0.5
    assert logged == pytest.approx(huber, rel=1e-6)


@pytest.mark.parametrize("loss", ["mse", "huber"])
def test_train_calls_the_configured_registry_loss(loss, monkeypatch):
    calls = []
    original = LOSSES[loss]

    def spy(current, target):
        calls.append(loss)
        return original(current, target)

    monkeypatch.setitem(LOSSES, loss, spy)
    _loss_after_one_train_step(loss, monkeypatch)
    assert calls == [loss]


# --- what a run writes ----------------------------------------------------------------------------------


def test_dqn_run_folder_holds_config_episodes_summary_model_and_tensorboard(dqn_run):
    names = {p.name for p in dqn_run.run_dir.iterdir()}
    assert names == {"config.yaml", "episodes.csv", "summary.json", "model.zip", "tb"}
    assert list((dqn_run.run_dir / "tb").glob("events.out.tfevents.*"))


def test_qlearning_run_folder_holds_the_q_table(qlearning_run):
    names = {p.name for p in qlearning_run.run_dir.iterdir()}
    assert names == {"config.yaml", "episodes.csv", "summary.json", "qtable.npy", "tb"}
    table = np.load(qlearning_run.run_dir / "qtable.npy")
    free = len(make_env(tiny()).unwrapped.grid.free_cells())
    assert table.shape == (free, 4)
    assert qlearning_run.summary["param_count"] == table.size
    assert np.any(table != 0)  # it learned something


def test_saved_config_is_the_effective_config(tmp_path):
    config = line_qlearning({"budget.episodes": 3})
    result = train(config, seed=5, out=tmp_path / "run", overrides={"qlearning.alpha": 0.5})
    saved = validate(yaml.safe_load((result.run_dir / "config.yaml").read_text()), "config.yaml")
    assert saved == config.model_copy(update={"seed": 5, "qlearning": config.qlearning.model_copy(
        update={"alpha": 0.5})})
    assert result.summary["seed"] == 5


def test_episodes_csv_has_one_row_per_episode_with_the_required_columns(dqn_run):
    frame = pd.read_csv(dqn_run.run_dir / "episodes.csv")
    assert list(frame.columns[: len(REQUIRED_COLUMNS)]) == REQUIRED_COLUMNS
    assert frame["episode"].tolist() == list(range(1, 9))
    assert frame["timesteps"].tolist() == frame["steps"].cumsum().tolist()
    # M1 terminates on collision; every episode ends at the goal, in a collision, or at the time limit.
    for row in frame.itertuples():
        assert row.success + row.collision + (row.steps == 1000) == 1
        assert row.reward == (1.0 if row.success else -1.0 if row.collision else 0.0)
    pd.testing.assert_frame_equal(frame, dqn_run.episodes)


def test_summary_holds_the_paper_measures_and_the_run_facts(dqn_run):
    summary = json.loads((dqn_run.run_dir / "summary.json").read_text())
    assert summary == dqn_run.summary
    frame = dqn_run.episodes
    assert summary["episodes"] == 8
    assert summary["timesteps"] == frame["timesteps"].iloc[-1]
    assert summary["max_steps"] == frame["steps"].max()
    successes = frame.loc[frame["success"], "steps"]
    assert summary["min_steps"] == (int(successes.min()) if len(successes) else None)
    assert summary["convergence_episode"] == convergence_episode(frame["greedy_success"].tolist(), 20)
    last = frame.iloc[-1]
    assert summary["final_greedy"]["success"] == bool(last["greedy_success"])
    assert summary["final_greedy"]["path_length"] == last["greedy_steps"]
    assert summary["final_greedy"]["turns"] == last["greedy_turns"]
    assert summary["optimal"] == {"path_length": 16, "turns": 2}  # M1, from the planner
    assert summary["param_count"] == 27524
    assert summary["wall_seconds"] > 0
    # fps = timesteps / wall time; wall_seconds is rounded to the millisecond, fps to 0.1.
    slack = 0.0005 * summary["fps"] + 0.05 * summary["wall_seconds"]
    assert abs(summary["fps"] * summary["wall_seconds"] - summary["timesteps"]) <= slack
    assert summary["diverged"] is False
    versions = summary["versions"]
    assert versions["torch"] == torch.__version__
    assert versions["stable_baselines3"] == stable_baselines3.__version__
    assert versions["gymnasium"] == gymnasium.__version__
    assert versions["python"].count(".") == 2


def _recomputed(result: RunResult) -> dict[str, int | None]:
    """Every definition's episode recomputed from the run's episodes.csv on disk."""
    frame = pd.read_csv(result.run_dir / "episodes.csv")
    config = ExperimentConfig.model_validate(yaml.safe_load((result.run_dir / "config.yaml").read_text()))
    return convergence_episodes({c: frame[c].tolist() for c in frame.columns}, config.convergence)


@pytest.mark.parametrize("fixture", ["dqn_run", "qlearning_run"])
def test_summary_holds_every_convergence_definition_with_its_parameters(fixture, request):
    result = request.getfixturevalue(fixture)
    summary = json.loads((result.run_dir / "summary.json").read_text())
    assert summary["convergence"] == {"definition": "greedy_window", "window": 20, "fraction": 0.9,
                                      "tolerance": 0.1, "episodes": _recomputed(result)}
    assert list(summary["convergence"]["episodes"]) == list(CONVERGENCE_DEFINITIONS)
    assert summary["convergence_definition"] == "greedy_window"
    assert summary["convergence_episode"] == summary["convergence"]["episodes"]["greedy_window"]


@pytest.mark.parametrize("definition", list(CONVERGENCE_DEFINITIONS))
def test_convergence_episode_and_its_seconds_follow_the_chosen_definition(definition, tmp_path):
    # Q-learning on a one-row map: within 200 episodes (a tenth of a second) every definition is reached.
    config = line_qlearning({"budget.episodes": 200, "convergence.definition": definition,
                             "convergence.fraction": 0.6, "convergence.tolerance": 0.5})
    result = train(config, out=tmp_path / "run")
    episodes = result.summary["convergence"]["episodes"]
    assert episodes == _recomputed(result)
    assert None not in episodes.values()
    assert result.summary["convergence_definition"] == definition
    assert result.summary["convergence_episode"] == episodes[definition]
    assert result.summary["convergence_wall_seconds"] == result.episodes["wall_seconds"][episodes[definition] - 1]


def test_min_steps_and_convergence_are_null_when_nothing_succeeds(tmp_path):
    # One episode of 8 with epsilon 0.9 on M1 never reaches the goal 16 steps away.
    result = train(tiny({"budget.episodes": 1}), out=tmp_path / "run")
    assert result.episodes["success"].tolist() == [False]
    assert result.summary["min_steps"] is None
    assert result.summary["convergence_episode"] is None


def test_tensorboard_holds_per_episode_scalars_and_hparams(dqn_run):
    events = EventAccumulator(str(dqn_run.run_dir / "tb"))
    events.Reload()
    frame = dqn_run.episodes
    for tag, column in (("episode/length", "steps"), ("episode/reward", "reward"), ("episode/success", "success"),
                        ("episode/turns", "turns"), ("episode/epsilon", "epsilon"),
                        ("greedy/success", "greedy_success"), ("greedy/length", "greedy_steps")):
        scalars = events.Scalars(tag)
        assert [s.step for s in scalars] == list(range(1, 9)), tag
        assert [s.value for s in scalars] == pytest.approx(frame[column].astype(float).tolist(), rel=1e-6), tag
    content = events.PluginTagToContent("hparams")
    assert {"_hparams_/experiment", "_hparams_/session_start_info"} <= set(content)
    start = plugin_data_pb2.HParamsPluginData.FromString(content["_hparams_/session_start_info"])
    hparams = start.session_start_info.hparams
    assert hparams["algo"].string_value == "dqn"
    assert hparams["env.id"].string_value == "GridNav-M1-v0"
    assert hparams["dqn.learning_rate"].number_value == pytest.approx(0.01)
    assert hparams["dqn.loss"].string_value == "mse"
    assert hparams["exploration.initial"].number_value == pytest.approx(0.9)
    experiment = plugin_data_pb2.HParamsPluginData.FromString(content["_hparams_/experiment"]).experiment
    assert "hparam/convergence_episode" in {m.name.tag for m in experiment.metric_infos}


def test_default_run_folder_is_runs_name_seed(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    result = train(line_qlearning({"budget.episodes": 2}), seed=3)
    assert result.run_dir == Path("runs") / "tiny" / "seed-3"
    assert (tmp_path / "runs" / "tiny" / "seed-3" / "summary.json").exists()


def test_overwrite_into_a_folder_removes_the_earlier_runs_files(tmp_path):
    out = tmp_path / "run"
    train(tiny({"budget.episodes": 2}), out=out)
    train(line_qlearning({"budget.episodes": 2}), out=out, overwrite=True)
    names = {p.name for p in out.iterdir()}
    assert "model.zip" not in names
    assert "qtable.npy" in names
    assert len(list((out / "tb").iterdir())) == 1


def test_public_api_is_harness_train(tmp_path):
    result = harness.train(line_qlearning({"budget.episodes": 2}), out=tmp_path / "run")
    assert isinstance(result, harness.RunResult)
    assert result.summary["episodes"] == 2


def test_harness_train_takes_a_config_mapping(tmp_path):
    data = {"name": "mapping", "algo": "qlearning", "env": {"id": "GridNav-v0", "kwargs": {"map": LINE_MAP}},
            "budget": {"episodes": 2, "timesteps": 5000}, "convergence": {"window": 3}}
    result = harness.train(data, seed=3, out=tmp_path / "run")
    assert result.summary["episodes"] == 2
    written = yaml.safe_load((tmp_path / "run" / "config.yaml").read_text())
    assert (written["name"], written["seed"], written["env"]["kwargs"]["map"]) == ("mapping", 3, LINE_MAP)


def test_a_bad_config_mapping_is_one_config_error_naming_the_key(tmp_path):
    with pytest.raises(ConfigError) as info:
        harness.train({"name": "mapping", "algo": "qlearning", "budget": {"episodes": 0}}, out=tmp_path / "run")
    assert info.value.source == "config"
    assert info.value.key == "budget.episodes"
    assert not (tmp_path / "run").exists()


def test_torch_runs_on_one_thread_unless_configured(tmp_path):
    torch.set_num_threads(2)
    train(line_qlearning({"budget.episodes": 1}), out=tmp_path / "one")
    assert torch.get_num_threads() == 1
    train(line_qlearning({"budget.episodes": 1, "torch_threads": 2}), out=tmp_path / "two")
    assert torch.get_num_threads() == 2
    torch.set_num_threads(1)


def test_progress_bar_only_on_a_terminal_outside_ci(monkeypatch):
    class Terminal(io.StringIO):
        def isatty(self) -> bool:
            return True

    monkeypatch.setattr(sys, "stderr", Terminal())
    monkeypatch.delenv("CI", raising=False)
    bar = progress_bar(None, total=tiny().budget.episodes)
    assert bar is not None and bar.total == 8
    bar.close()
    monkeypatch.setenv("CI", "true")
    assert progress_bar(None, total=8) is None
    assert progress_bar(False, total=8) is None


def test_dqn_run_leaves_no_sb3_log_folder(tmp_path, monkeypatch):
    # Without its own logger SB3 makes an empty folder (SB3_LOGDIR, else /tmp/SB3-<time>) for every run.
    monkeypatch.setenv("SB3_LOGDIR", str(tmp_path / "sb3"))
    train(tiny({"budget.episodes": 1}), out=tmp_path / "run")
    assert not (tmp_path / "sb3").exists()


# --- exploration ----------------------------------------------------------------------------------------


@pytest.mark.parametrize("fixture", ["dqn_run", "qlearning_run"])
def test_epsilon_column_follows_the_exponential_schedule_per_episode(fixture, request):
    result = request.getfixturevalue(fixture)
    exploration = tiny().exploration
    expected = [epsilon_after(exploration, e - 1) for e in result.episodes["episode"]]
    assert result.episodes["epsilon"].tolist() == pytest.approx(expected, rel=1e-12)
    assert expected[:3] == pytest.approx([0.9, 0.891, 0.88209])


@pytest.mark.parametrize("algo", ["dqn", "qlearning"])
def test_epsilon_column_follows_the_linear_schedule_per_episode(algo, tmp_path):
    config = tiny({"algo": algo, "budget.episodes": 6, "exploration.schedule": "linear", "exploration.initial": 1.0,
                   "exploration.final": 0.5, "exploration.decay_episodes": 4})
    result = train(config, out=tmp_path / "run")
    assert result.episodes["epsilon"].tolist() == pytest.approx([1.0, 0.875, 0.75, 0.625, 0.5, 0.5])


def test_dqn_acts_with_the_epsilon_of_the_current_episode(tmp_path, monkeypatch):
    rates = []
    original = PaperDQN._sample_action

    def spy(self, *args, **kwargs):
        rates.append(self.exploration_rate)
        return original(self, *args, **kwargs)

    monkeypatch.setattr(PaperDQN, "_sample_action", spy)
    config = tiny({"exploration.decay": 0.5, "exploration.final": 0.0})
    result = train(config, out=tmp_path / "run")
    expected = [0.9 * 0.5 ** (row.episode - 1) for row in result.episodes.itertuples() for _ in range(row.steps)]
    assert rates == pytest.approx(expected, rel=1e-12)


# --- budget and early stop ------------------------------------------------------------------------------


@pytest.mark.parametrize("fixture", ["dqn_run", "qlearning_run"])
def test_run_stops_at_the_episode_budget(fixture, request):
    result = request.getfixturevalue(fixture)
    assert len(result.episodes) == result.summary["episodes"] == 8
    assert result.summary["timesteps"] < 5000


@pytest.mark.parametrize("algo", ["dqn", "qlearning"])
def test_run_stops_after_the_episode_that_reaches_the_timestep_budget(algo, tmp_path):
    result = train(tiny({"algo": algo, "budget.episodes": 1000, "budget.timesteps": 40}), out=tmp_path / "run")
    timesteps = result.episodes["timesteps"].tolist()
    assert timesteps[-2] < 40 <= timesteps[-1]
    assert result.summary["timesteps"] == timesteps[-1] == result.episodes["steps"].sum()
    assert result.summary["episodes"] == len(timesteps) < 1000
    if algo == "dqn":  # every environment step the model took is in episodes.csv
        assert PaperDQN.load(result.run_dir / "model.zip").num_timesteps == timesteps[-1]


def test_episodes_budget_alone_needs_no_timestep_budget(tmp_path):
    result = train(line_qlearning({"budget.episodes": 4, "budget.timesteps": None}), out=tmp_path / "run")
    assert result.summary["episodes"] == 4


def test_early_stop_ends_the_run_once_converged(tmp_path):
    full = train(line_qlearning({"budget.episodes": 200}), out=tmp_path / "full")
    stopped = train(line_qlearning({"budget.episodes": 200, "early_stop": True}), out=tmp_path / "early")
    conv = full.summary["convergence_episode"]
    assert conv is not None
    assert stopped.summary["convergence_episode"] == conv
    assert stopped.summary["episodes"] == conv + 3 - 1 < 200  # window 3
    assert full.summary["episodes"] == 200
    # The early-stopped run is the same run, cut short.
    assert without_time(stopped.run_dir / "episodes.csv") == without_time(full.run_dir / "episodes.csv")[: conv + 3]
    assert stopped.summary["final_greedy"] == {"success": True, "path_length": 3, "turns": 0,
                                               "path": [[0, 0], [0, 1], [0, 2], [0, 3]]}
    assert stopped.summary["optimal"] == {"path_length": 3, "turns": 0}


@pytest.mark.parametrize(("definition", "last"), [("first_success", lambda e: e), ("first_greedy_success",
                                                  lambda e: e), ("training_window", lambda e: e + 3 - 1)])
def test_early_stop_uses_the_chosen_definition(definition, last, tmp_path):
    overrides = {"budget.episodes": 200, "convergence.definition": definition, "convergence.fraction": 0.6}
    full = train(line_qlearning(overrides), out=tmp_path / "full")
    stopped = train(line_qlearning({**overrides, "early_stop": True}), out=tmp_path / "early")
    conv = full.summary["convergence_episode"]
    assert conv is not None
    assert stopped.summary["convergence_episode"] == conv
    assert stopped.summary["episodes"] == last(conv) < 200  # window 3 for training_window
    assert without_time(stopped.run_dir / "episodes.csv") == \
        without_time(full.run_dir / "episodes.csv")[: last(conv) + 1]


# --- divergence -----------------------------------------------------------------------------------------


def test_diverging_dqn_stops_marks_diverged_and_writes_its_files(tmp_path):
    config = tiny({"budget.episodes": 50, "dqn.learning_rate": 1e30, "dqn.max_grad_norm": 1e30,
                   "dqn.learning_starts": 1, "dqn.batch_size": 4})
    result = train(config, out=tmp_path / "run")
    assert result.summary["diverged"] is True
    assert result.summary["episodes"] < 50
    last = result.episodes.iloc[-1]
    assert (last["greedy_outcome"], bool(last["greedy_success"]), last["greedy_steps"]) == ("diverged", False, -1)
    assert not result.episodes["greedy_outcome"].iloc[:-1].eq("diverged").any()  # it stops at the first
    names = {p.name for p in result.run_dir.iterdir()}
    assert {"config.yaml", "episodes.csv", "summary.json", "model.zip", "tb"} <= names

    def no_constants(name: str) -> None:
        raise AssertionError(f"summary.json holds {name}")

    on_disk = json.loads((result.run_dir / "summary.json").read_text(), parse_constant=no_constants)
    assert on_disk["diverged"] is True


def test_recorder_marks_non_finite_q_values_as_diverged_and_stops():
    config = tiny()
    evaluator = GreedyEvaluator(make_env(config).unwrapped)
    q = np.zeros((len(evaluator.cells), 4))
    recorder = EpisodeRecorder(config, evaluator, FunctionLearner(q_values=lambda: q, epsilon=lambda: 0.5))
    episode = {"steps": 1, "reward": -1.0, "success": False, "collision": True, "turns": 0}
    assert recorder.end_episode(timesteps=1, **episode) is False
    q[3, 1] = np.nan
    assert recorder.end_episode(timesteps=2, **episode) is True
    assert recorder.diverged
    assert recorder.rows[-1]["greedy_outcome"] == "diverged"


def test_run_summary_is_a_pure_function_of_the_rows():
    from harness.core.recorder import run_summary

    config = tiny({"convergence.window": 2})
    flags = [False, True, True, True]
    rows = [{"episode": i + 1, "timesteps": 10 * (i + 1), "steps": 10, "reward": 1.0 if ok else -1.0, "success": ok,
             "collision": not ok, "turns": 1, "epsilon": 0.5, "greedy_success": ok, "greedy_steps": 16,
             "greedy_turns": 2, "greedy_outcome": "goal" if ok else "loop", "wall_seconds": 0.5 * (i + 1)}
            for i, ok in enumerate(flags)]
    rows[2]["steps"], rows[3]["steps"] = 7, 30
    summary = run_summary(rows, config, final_greedy=None, optimal={"path_length": 16, "turns": 2}, param_count=9,
                          wall_seconds=4.0, diverged=False)
    assert (summary["convergence_episode"], summary["convergence_wall_seconds"]) == (2, 1.0)
    assert (summary["max_steps"], summary["min_steps"], summary["episodes"], summary["timesteps"]) == (30, 7, 4, 40)
    assert summary["success_rate"] == 0.75
    assert summary["fps"] == 10.0
    assert summary["final_greedy"] == {"success": False, "path_length": None, "turns": None, "path": None}


def test_run_result_episodes_come_from_the_rows_not_from_rereading_the_csv(tmp_path, monkeypatch):
    def no_reading(*args, **kwargs):
        raise AssertionError("train() read a CSV file")

    monkeypatch.setattr(pd, "read_csv", no_reading)
    result = train(line_qlearning({"budget.episodes": 4}), out=tmp_path / "run")
    monkeypatch.undo()
    pd.testing.assert_frame_equal(result.episodes, pd.read_csv(result.run_dir / "episodes.csv"))


# --- determinism ----------------------------------------------------------------------------------------


def scramble_global_generators() -> None:
    """Leave Python's, NumPy's and torch's global generators where no run starts them: a run seeds them itself."""
    random.seed(12345)
    np.random.seed(12345)
    torch.manual_seed(12345)


def test_dqn_same_config_and_seed_give_the_same_episodes(dqn_run, tmp_path):
    scramble_global_generators()
    again = train(tiny(), out=tmp_path / "again")
    assert without_time(again.run_dir / "episodes.csv") == without_time(dqn_run.run_dir / "episodes.csv")
    strip = lambda s: {k: v for k, v in s.items() if k not in TIME_KEYS}  # noqa: E731
    assert strip(again.summary) == strip(dqn_run.summary)


def test_qlearning_same_config_and_seed_give_the_same_episodes(qlearning_run, tmp_path):
    scramble_global_generators()
    again = train(tiny({"algo": "qlearning"}), out=tmp_path / "again")
    assert without_time(again.run_dir / "episodes.csv") == without_time(qlearning_run.run_dir / "episodes.csv")
    assert np.array_equal(np.load(again.run_dir / "qtable.npy"), np.load(qlearning_run.run_dir / "qtable.npy"))


@pytest.mark.parametrize("fixture", ["dqn_run", "qlearning_run"])
def test_a_different_seed_gives_different_episodes(fixture, request, tmp_path):
    result = request.getfixturevalue(fixture)
    config = validate(yaml.safe_load((result.run_dir / "config.yaml").read_text()), "config.yaml")
    other = train(config, seed=1, out=tmp_path / "other")
    assert without_time(other.run_dir / "episodes.csv") != without_time(result.run_dir / "episodes.csv")


# --- bad input through the API --------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("overrides", "key"),
    [
        ({"env.kwargs.colour": "red"}, "env.kwargs.colour"),
        ({"env.id": "GridNav-M9-v0"}, "env.id"),
        ({"env.id": "GridNav-v0", "env.kwargs.map": "no/such/map.txt"}, "env.kwargs.map"),
    ],
)
def test_bad_config_raises_before_any_run_folder_exists(overrides, key, tmp_path):
    with pytest.raises(ConfigError) as info:
        train(tiny(), out=tmp_path / "run", overrides=overrides)
    assert info.value.key == key
    assert not (tmp_path / "run").exists()


def test_bad_seed_raises_before_any_run_folder_exists(tmp_path):
    with pytest.raises(ConfigError) as info:
        train(tiny(), seed=-1, out=tmp_path / "run")
    assert (info.value.source, info.value.key) == ("--seed", "seed")
    assert not (tmp_path / "run").exists()
