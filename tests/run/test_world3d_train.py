"""``harness train`` on the voxel worlds: every discrete learner trains on the 3-D ids from a config and writes
the usual run folder, its optimum the 3-D planners'."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
import yaml
from conftest import EXPERIMENTS

from harness.run.train import train


@pytest.mark.parametrize(("algo", "extra"), [
    ("dqn", {"dqn": {"buffer_size": 300, "learning_starts": 16, "batch_size": 8},
             "aids": {"action_masking": True, "mask_target": True, "shaping": True}}),
    ("qlearning", {"qlearning": {"tie_break": "random"}}),
    ("maskable_ppo", {"maskable_ppo": {"n_steps": 32, "batch_size": 32, "n_epochs": 1}}),
])
def test_learners_train_on_the_voxel_worlds(tmp_path: Path, algo: str, extra: dict) -> None:
    config = {"name": f"w3-{algo}", "seed": 0, "algo": algo, "budget": {"episodes": 3, "timesteps": 400},
              "env": {"id": "GridNav3D-M1-v0", "kwargs": {"n_movers": 2, "max_episode_steps": 50}}, **extra}
    train(config, out=tmp_path / "run")
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["optimal"] == {"path_length": 22, "turns": 8, "lower_bound": False, "reachable": True}
    assert (tmp_path / "run" / "episodes.csv").read_text().count("\n") >= 2
    assert (tmp_path / "run" / "config.yaml").is_file()


def test_the_world3d_experiment_configs_name_the_3d_ids() -> None:
    files = sorted((EXPERIMENTS / "world3d").glob("*.yaml"))
    assert len(files) == 12
    for path in files:
        config = yaml.safe_load(path.read_text(encoding="utf-8"))
        assert config["env"]["id"] in ("GridNav3D-M1-v0", "GridNav3D-M2-v0"), path.name


def test_play_rolls_a_voxel_run_out_and_draws_its_floors(tmp_path: Path) -> None:
    from harness.run.play import play

    config = yaml.safe_load((EXPERIMENTS / "world3d" / "m2-3d-qlearning.yaml").read_text(encoding="utf-8"))
    train(config, out=tmp_path / "run")
    episodes, best = play(tmp_path / "run", gif=tmp_path / "run.gif")
    assert best == {"path_length": 24, "turns": 9}
    episode = episodes[0]
    assert (episode.outcome, episode.steps, episode.turns) == ("goal", 24, 9)
    assert episode.path[0] == (0, 0, 0) and episode.path[-1] == (2, 4, 4)
    assert episode.frames[0].shape == (5 * 16, (3 * 5 + 2) * 16, 3) and len(episode.frames) == 25
    assert (tmp_path / "run.gif").stat().st_size > 0


def test_a_bad_voxel_map_is_one_line_and_exit_2(tmp_path: Path) -> None:
    (tmp_path / "bad.txt").write_text("S.#\n#..\n---\n#.G\n", encoding="utf-8")
    config = tmp_path / "bad.yaml"
    config.write_text(yaml.safe_dump({"name": "bad", "algo": "qlearning",
                                      "env": {"id": "GridNav3D-v0", "kwargs": {"map": "bad.txt"}}}), encoding="utf-8")
    done = subprocess.run([sys.executable, "-m", "harness", "train", str(config), "--out", str(tmp_path / "run")],
                          capture_output=True, text=True, cwd=tmp_path, timeout=120)
    assert done.returncode == 2 and done.stdout == ""
    expected = "bad.txt: line 3: floor 1 has 1 rows but floor 0 has 2; every floor has the same size."
    assert done.stderr.count("\n") == 1 and expected in done.stderr and done.stderr.startswith("error: ")
    assert not (tmp_path / "run").exists()


def test_the_batched_engine_leaves_the_voxel_worlds_to_the_sb3_engine() -> None:
    from harness.config.loader import load_config
    from harness.engines import unbatchable

    config = load_config(EXPERIMENTS / "world3d" / "m1-3d-best.yaml")
    assert unbatchable(config) == "a voxel world (its masks hold six moves; the batched engine reads four)"
    assert unbatchable(load_config(EXPERIMENTS / "m1-best.yaml")) is None
