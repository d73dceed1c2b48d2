"""``harness train`` on the coverage task: SB3's learners train on it and the run is judged by a greedy rollout
against the coverage planner's tour; the harness's own table-based learners are refused in one line."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import yaml
from conftest import EXPERIMENTS

from harness.config.errors import ConfigError
from harness.run.train import train


def test_maskable_ppo_trains_on_coverage_and_reports_the_planners_tour(tmp_path: Path) -> None:
    config = {"name": "cov", "seed": 0, "algo": "maskable_ppo", "budget": {"episodes": None, "timesteps": 128},
              "maskable_ppo": {"n_steps": 64, "batch_size": 32, "n_epochs": 1},
              "env": {"id": "GridNav-Coverage-v0", "kwargs": {"map": "m2"}, "max_episode_steps": 40}}
    train(config, out=tmp_path / "run")
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["optimal"] == {"path_length": 74, "turns": 23, "lower_bound_steps": 47, "cells": 48}
    assert summary["final_greedy"]["success"] is False  # 40 steps cannot cover 48 cells
    assert summary["episodes"] >= 3


def test_maskable_ppos_greedy_rollout_on_coverage_takes_only_free_moves(tmp_path: Path) -> None:
    config = {"name": "cov", "seed": 0, "algo": "maskable_ppo", "budget": {"episodes": None, "timesteps": 256},
              "maskable_ppo": {"n_steps": 64, "batch_size": 32, "n_epochs": 1},
              "env": {"id": "GridNav-Coverage-v0", "kwargs": {"map": "m1", "on_collision": "terminate"},
                      "max_episode_steps": 30}}
    train(config, out=tmp_path / "run")
    outcomes = (tmp_path / "run" / "episodes.csv").read_text().splitlines()
    column = outcomes[0].split(",").index("greedy_outcome")
    assert {row.split(",")[column] for row in outcomes[1:]} == {"timeout"}  # masked: never into a wall


@pytest.mark.parametrize("algo", ["dqn", "qlearning"])
def test_the_table_based_learners_are_refused_on_coverage(tmp_path: Path, algo: str) -> None:
    config = {"name": "cov", "algo": algo, "env": {"id": "GridNav-Coverage-v0"}}
    with pytest.raises(ConfigError, match="a coverage state also holds the covered cells") as caught:
        train(config, out=tmp_path / "run")
    assert "\n" not in str(caught.value) and not (tmp_path / "run").exists()


def test_the_coverage_configs_name_the_coverage_id() -> None:
    files = sorted((EXPERIMENTS / "coverage").glob("*.yaml"))
    assert len(files) == 4
    for path in files:
        config = yaml.safe_load(path.read_text(encoding="utf-8"))
        assert config["env"]["id"] == "GridNav-Coverage-v0" and config["algo"] in ("ppo", "maskable_ppo")
