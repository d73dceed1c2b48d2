"""Two rules of config keys (part 3): an unknown key names the close known ones, in experiment configs
and sweep specs alike; and the time limit is one key, ``env.max_episode_steps``, however a config writes it,
with run folders written before the fold still read."""

from __future__ import annotations

from pathlib import Path

import pandas as pd
import pytest
import yaml
from conftest import tiny_dqn

from harness.cli import main
from harness.run.lifecycle import foreign_content
from harness.run.run_folder import read_config
from harness.run.train import train


def _write(path: Path, data: dict) -> Path:
    path.write_text(yaml.safe_dump(data, sort_keys=False), encoding="utf-8")
    return path


def _one_error_line(capsys) -> str:
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1, lines
    return lines[0]


@pytest.mark.parametrize(("data", "line"), [
    ({"dqn": {"learnig_rate": 0.1}}, "dqn.learnig_rate: unknown key; did you mean dqn.learning_rate?"),
    ({"explorations": {"initial": 0.5}}, "explorations: unknown key; did you mean exploration?"),
    ({"budget": {"episode": 5}}, "budget.episode: unknown key; did you mean budget.episodes?"),
    ({"dqn": {"zzz": 1}}, "dqn.zzz: unknown key."),  # nothing close: no suggestion
    ({"algo": "ppo", "ppo": {"n_step": 8}}, "did you mean ppo.n_steps?"),
    ({"env": {"kwargs": {"on_colision": "stay"}}}, "env.kwargs.on_colision: GridNav-M1-v0 does not take this option; "
                                                   "did you mean env.kwargs.on_collision?"),
])
def test_unknown_config_key_suggests_the_close_one(tmp_path, capsys, data, line):
    config = _write(tmp_path / "exp.yaml", {"name": "x", **data})
    assert main(["check", str(config)]) == 2
    error = _one_error_line(capsys)
    assert error.startswith(f"error: {config}: ") and error.endswith(line)


@pytest.mark.parametrize(("spec", "line"), [
    ({"seed": 3}, "seed: unknown key; did you mean seeds?"),
    ({"params": {"dqn.learnig_rate": [0.1, 0.01]}},
     "params.dqn.learnig_rate: unknown key; did you mean dqn.learning_rate?"),
    ({"set": {"convergence.windw": 5}}, "set.convergence.windw: unknown key; did you mean convergence.window?"),
])
def test_unknown_sweep_key_suggests_the_close_one(tmp_path, capsys, spec, line):
    _write(tmp_path / "base.yaml", tiny_dqn(2))
    path = _write(tmp_path / "sweep.yaml", {"name": "s", "base": "base.yaml", **spec})
    assert main(["sweep", str(path), "--out", str(tmp_path / "out")]) == 2
    assert _one_error_line(capsys) == f"error: {path}: {line}"
    assert not (tmp_path / "out").exists()


def test_run_folder_config_names_the_time_limit_once(tmp_path):
    data = tiny_dqn(3) | {"env": {"kwargs": {"on_collision": "stay", "max_episode_steps": 12}}}
    result = train(_write(tmp_path / "exp.yaml", data), out=tmp_path / "run")
    saved = yaml.safe_load((tmp_path / "run" / "config.yaml").read_text())
    assert saved["env"]["max_episode_steps"] == 12 and "max_episode_steps" not in saved["env"]["kwargs"]
    steps = pd.read_csv(tmp_path / "run" / "episodes.csv")["steps"]
    assert steps.max() == 12 and result.summary["episodes"] == 3  # "stay": every episode runs to the limit


def test_run_folder_written_with_both_keys_still_reads_and_is_the_same_run(tmp_path):
    """A ``config.yaml`` from before the fold holds ``max_episode_steps: null`` beside ``kwargs.max_episode_steps``:
    it reads as the one key, and ``harness train`` of the same config accepts the folder as its own."""
    data = tiny_dqn(2) | {"env": {"id": "GridNav-M1-v0", "kwargs": {"max_episode_steps": 30}}}
    run = tmp_path / "old"
    run.mkdir()
    old = {**data, "env": {"id": "GridNav-M1-v0", "kwargs": {"max_episode_steps": 30}, "max_episode_steps": None,
                           "n_envs": 1}}
    _write(run / "config.yaml", old)
    config = read_config(run)
    assert config.env.max_episode_steps == 30 and config.env.kwargs == {}
    assert foreign_content(run, config) is None


def test_two_different_time_limits_are_one_error_line(tmp_path, capsys):
    config = _write(tmp_path / "exp.yaml", {"name": "x", "env": {"max_episode_steps": 40,
                                                                 "kwargs": {"max_episode_steps": 50}}})
    assert main(["check", str(config)]) == 2
    assert _one_error_line(capsys) == (f"error: {config}: env.kwargs.max_episode_steps: is 50 but max_episode_steps "
                                       "is 40: both are the time limit; give it once, as env.max_episode_steps.")
