"""TensorBoard output read with TensorBoard's own readers: true wall times, SB3/rl-zoo's timestep-indexed curves,
the HPARAMS tab, and a sweep's runs named by cell."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml
from sweep_helpers import REPO
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator
from tensorboard.backend.event_processing.plugin_event_multiplexer import EventMultiplexer
from tensorboard.plugins.hparams import plugin_data_pb2

from harness.config.learner_table import ALGORITHMS
from harness.config.loader import apply_overrides, flat_config, validate
from harness.run.lifecycle import run_hparams
from harness.run.train import RunResult, train
from harness.sweep import run_sweep

SB3_TAGS = ("rollout/ep_len_mean", "rollout/ep_rew_mean", "rollout/success_rate", "rollout/exploration_rate",
            "train/loss", "train/learning_rate")


def tiny_dqn(**overrides: object) -> dict:
    data = {"name": "tb", "budget": {"episodes": 12, "timesteps": 5000},
            "dqn": {"buffer_size": 500, "learning_starts": 16, "batch_size": 8}}
    return apply_overrides(data, dict(overrides))


@pytest.fixture(scope="module")
def dqn_run(tmp_path_factory: pytest.TempPathFactory) -> RunResult:
    return train(validate(tiny_dqn(), "test"), out=tmp_path_factory.mktemp("tb") / "run", progress=False)


def accumulator(folder: Path) -> EventAccumulator:
    events = EventAccumulator(str(folder))
    events.Reload()
    return events


def hparams_of(events: EventAccumulator) -> dict[str, object]:
    content = events.PluginTagToContent("hparams")["_hparams_/session_start_info"]
    start = plugin_data_pb2.HParamsPluginData.FromString(content).session_start_info
    return {k: v.string_value if v.HasField("string_value") else v.number_value for k, v in start.hparams.items()}


def test_every_event_carries_the_wall_time_of_its_episode(tmp_path: Path) -> None:
    # Episodes of 25 steps each (collisions keep the robot in place), so the run spans a measurable time.
    config = tiny_dqn(**{"env.kwargs.on_collision": "stay", "env.max_episode_steps": 25})
    dqn_run = train(validate(config, "test"), out=tmp_path / "run", progress=False)
    scalars = accumulator(dqn_run.run_dir / "tb").Scalars("episode/length")
    wall = np.array([s.wall_time for s in scalars])
    assert np.all(np.diff(wall) > 0), "wall times are not strictly increasing"
    # Spread over the run as the episodes were: the same gaps as episodes.csv's wall_seconds, to 20 ms.
    seconds = dqn_run.episodes["wall_seconds"].to_numpy()
    assert seconds[-1] - seconds[0] > 0.05  # the run lasts long enough for the test to tell
    np.testing.assert_allclose(wall - wall[0], seconds - seconds[0], atol=0.02)


def test_sb3_curves_are_indexed_by_timesteps_with_means_over_100_episodes(dqn_run: RunResult) -> None:
    events = accumulator(dqn_run.run_dir / "tb")
    assert set(SB3_TAGS) <= set(events.Tags()["scalars"])
    frame = dqn_run.episodes
    timesteps = frame["timesteps"].tolist()
    for tag, expected in (("rollout/ep_len_mean", frame["steps"].expanding().mean()),
                          ("rollout/ep_rew_mean", frame["reward"].expanding().mean()),
                          ("rollout/success_rate", frame["success"].astype(float).expanding().mean()),
                          ("rollout/exploration_rate", frame["epsilon"])):
        scalars = events.Scalars(tag)
        assert [s.step for s in scalars] == timesteps, tag
        assert [s.value for s in scalars] == pytest.approx(expected.tolist(), rel=1e-6), tag
    # train/* from SB3's logger, once training has started (learning_starts 16 steps).
    loss = events.Scalars("train/loss")
    assert loss and all(s.step in timesteps and s.step > 16 for s in loss)
    assert all(np.isfinite(s.value) and s.value >= 0 for s in loss)
    rates = [s.value for s in events.Scalars("train/learning_rate")]
    assert rates and rates == pytest.approx([0.01] * len(rates))


def test_rollout_means_use_the_last_100_episodes(tmp_path: Path) -> None:
    config = validate({"name": "q", "algo": "qlearning", "env": {"id": "GridNav-v0", "kwargs": {"map": "S..G"}},
                       "budget": {"episodes": 130}}, "test")
    result = train(config, out=tmp_path / "run", progress=False)
    events = accumulator(result.run_dir / "tb")
    steps = result.episodes["steps"]
    means = [s.value for s in events.Scalars("rollout/ep_len_mean")]
    assert means[-1] == pytest.approx(steps.iloc[-100:].mean(), rel=1e-6)
    assert means[99] == pytest.approx(steps.iloc[:100].mean(), rel=1e-6)
    assert means[-1] != pytest.approx(steps.mean(), rel=1e-6)  # not the mean over all episodes
    rates = [s.value for s in events.Scalars("train/learning_rate")]
    assert rates == pytest.approx([0.1] * 130)  # alpha
    assert all(s.value >= 0 for s in events.Scalars("train/loss"))


def test_single_run_hparams_hold_every_scalar_key_of_its_config(dqn_run: RunResult) -> None:
    config = validate(yaml.safe_load((dqn_run.run_dir / "config.yaml").read_text()), "config.yaml")
    shown = hparams_of(accumulator(dqn_run.run_dir / "tb"))
    flat = flat_config(config)
    others = set(ALGORITHMS) - {"dqn"}  # qlearning's section and the (empty) SB3 learners' sections
    assert set(shown) == {k for k in flat if k.split(".")[0] not in others} == set(run_hparams(config))
    assert shown["dqn.target_update_interval"] == 200
    assert shown["aids.action_masking"] == "false"
    assert shown["policy.net_arch"] == "[128, 128]"
    assert shown["dqn.max_grad_norm"] == 10.0
    assert shown["budget.episodes"] == 12


def test_a_null_hparam_is_nan_so_an_optional_number_keeps_one_type(tmp_path: Path) -> None:
    config = validate(tiny_dqn(**{"dqn.max_grad_norm": None, "budget.episodes": 1}), "test")
    result = train(config, out=tmp_path / "run", progress=False)
    shown = hparams_of(accumulator(result.run_dir / "tb"))
    assert np.isnan(shown["dqn.max_grad_norm"])


def test_sweep_runs_are_named_by_cell_label_and_hold_the_keys_that_differ(tmp_path: Path) -> None:
    spec = tmp_path / "tb-sweep.yaml"
    spec.write_text(f"""\
name: tb-sweep
base: {REPO / 'experiments' / 'm1.yaml'}
mode: zip
labels: ["paper / literal", "stay on collision"]
params:
  env.kwargs.on_collision: [terminate, stay]
  env.kwargs.turn_penalty: [0.0, 0.1]
  aids.action_masking: [false, true]
seeds: 2
""", encoding="utf-8")
    run, final = run_sweep(spec, seeds=2, workers=1, overrides={"budget.episodes": 3}, out=tmp_path / "sweep",
                           progress=False)
    assert final.complete == 4
    # What `tensorboard --logdir <sweep>` lists: one run per (cell, seed), named by the cell's label.
    multiplexer = EventMultiplexer()
    multiplexer.AddRunsFromDirectory(str(run.sweep_dir))
    multiplexer.Reload()
    assert sorted(multiplexer.Runs()) == ["tb/paper _ literal/seed-0", "tb/paper _ literal/seed-1",
                                          "tb/stay on collision/seed-0", "tb/stay on collision/seed-1"]
    shown = hparams_of(multiplexer.GetAccumulator("tb/stay on collision/seed-1"))
    assert shown == {"seed": 1, "env.kwargs.on_collision": "stay", "env.kwargs.turn_penalty": 0.1,
                     "aids.action_masking": "true"}
    literal = hparams_of(multiplexer.GetAccumulator("tb/paper _ literal/seed-0"))
    assert literal == {"seed": 0, "env.kwargs.on_collision": "terminate", "env.kwargs.turn_penalty": 0.0,
                       "aids.action_masking": "false"}
    # The run folders stay where report and resume read them.
    assert sorted(p.name for p in (Path(run.sweep_dir) / "cell-1" / "seed-1").iterdir()) == [
        "config.yaml", "episodes.csv", "model.zip", "summary.json"]


def test_a_learner_without_epsilon_writes_no_exploration_series(tmp_path: Path, dqn_run: RunResult) -> None:
    data = {"name": "tb-ppo", "algo": "ppo", "ppo": {"n_steps": 32, "batch_size": 32, "n_epochs": 2},
            "budget": {"episodes": 6, "timesteps": 5000}}
    result = train(validate(data, "test"), out=tmp_path / "run", progress=False)
    assert result.episodes["epsilon"].isna().all()  # PPO does not explore by epsilon
    tags = set(accumulator(result.run_dir / "tb").Tags()["scalars"])
    assert {"rollout/ep_len_mean", "rollout/success_rate", "episode/length"} <= tags
    assert not tags & {"rollout/exploration_rate", "episode/epsilon"}
    # A DQN run keeps both, epsilon by epsilon.
    dqn = accumulator(dqn_run.run_dir / "tb")
    assert [s.value for s in dqn.Scalars("episode/epsilon")] == pytest.approx(dqn_run.episodes["epsilon"].tolist())
    assert "rollout/exploration_rate" in dqn.Tags()["scalars"]
