"""`harness train`'s run folder: it never deletes what is not its own run, and Ctrl-C leaves a readable run.

The input limits, items 5 and 8.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd
import pytest
import yaml
from conftest import REPO
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

from harness.cli import main
from harness.run.train import train

#: Tabular Q-learning on a one-row map: a run of a few episodes takes milliseconds.
LINE = {"name": "line", "algo": "qlearning", "env": {"id": "GridNav-v0", "kwargs": {"map": "S..G"}},
        "budget": {"episodes": 3}}


def _write(path: Path, data: dict) -> Path:
    path.write_text(yaml.safe_dump(data), encoding="utf-8")
    return path


def _one_error_line(err: str) -> str:
    lines = err.splitlines()
    assert len(lines) == 1, err
    assert "Traceback" not in err
    return lines[0]


# --- item 8: --out onto a folder that is not this run's ------------------------------------------------------


def test_train_refuses_a_folder_holding_files_no_run_writes_and_touches_nothing(tmp_path, capsys):
    config = _write(tmp_path / "exp.yaml", LINE)
    out = tmp_path / "thesis"
    (out / "tb").mkdir(parents=True)
    (out / "tb" / "keep.txt").write_text("mine", encoding="utf-8")
    (out / "notes.txt").write_text("chapter 3", encoding="utf-8")
    assert main(["train", str(config), "--out", str(out)]) == 2
    line = _one_error_line(capsys.readouterr().err)
    assert line.startswith(f"error: --out: {out}: holds 1 file(s) that no run writes (such as 'notes.txt').")
    assert "--overwrite" in line
    assert sorted(p.name for p in out.rglob("*")) == ["keep.txt", "notes.txt", "tb"]
    assert (out / "tb" / "keep.txt").read_text(encoding="utf-8") == "mine"


def test_train_refuses_to_overwrite_a_finished_run_of_another_seed(tmp_path, capsys):
    config = _write(tmp_path / "exp.yaml", LINE)
    out = tmp_path / "run"
    assert main(["train", str(config), "--out", str(out), "--seed", "0"]) == 0
    before = (out / "summary.json").read_text(encoding="utf-8")
    capsys.readouterr()
    assert main(["train", str(config), "--out", str(out), "--seed", "1"]) == 2
    line = _one_error_line(capsys.readouterr().err)
    assert line == (f"error: --out: {out}: holds the run of seed 0, not of seed 1. "
                    "Pass --overwrite to replace its run files.")
    assert (out / "summary.json").read_text(encoding="utf-8") == before


def test_train_refuses_a_run_of_a_different_config(tmp_path, capsys):
    config = _write(tmp_path / "exp.yaml", LINE)
    out = tmp_path / "run"
    assert main(["train", str(config), "--out", str(out)]) == 0
    capsys.readouterr()
    assert main(["train", str(config), "--out", str(out), "--set", "qlearning.alpha=0.5"]) == 2
    assert "holds the run of a different config" in _one_error_line(capsys.readouterr().err)


def test_train_refuses_a_file_as_its_run_folder(tmp_path, capsys):
    config = _write(tmp_path / "exp.yaml", LINE)
    out = tmp_path / "results.csv"
    out.write_text("a,b\n", encoding="utf-8")
    assert main(["train", str(config), "--out", str(out)]) == 2
    assert _one_error_line(capsys.readouterr().err) == f"error: --out: {out}: is not a folder."
    assert out.read_text(encoding="utf-8") == "a,b\n"


def test_overwrite_replaces_the_run_files_and_keeps_files_no_run_writes(tmp_path, capsys):
    config = _write(tmp_path / "exp.yaml", LINE)
    out = tmp_path / "run"
    assert main(["train", str(config), "--out", str(out), "--seed", "0"]) == 0
    (out / "notes.txt").write_text("mine", encoding="utf-8")
    assert main(["train", str(config), "--out", str(out), "--seed", "1", "--overwrite"]) == 0
    assert json.loads((out / "summary.json").read_text(encoding="utf-8"))["seed"] == 1
    assert (out / "notes.txt").read_text(encoding="utf-8") == "mine"


def test_same_config_and_seed_retrains_into_its_own_folder(tmp_path):
    # What a sweep's resume does with a failed trial's cell-i/seed-s/ folder (and `harness report` files in it).
    config = _write(tmp_path / "exp.yaml", LINE)
    out = tmp_path / "run"
    first = train(config, seed=2, out=out)
    assert main(["report", str(out)]) == 0
    again = train(config, seed=2, out=out)
    assert again.episodes.drop(columns="wall_seconds").equals(first.episodes.drop(columns="wall_seconds"))
    assert not (out / "report.md").exists()  # the earlier run's report went with its files


def test_python_api_overwrite_defaults_to_false(tmp_path):
    from harness.config.errors import ConfigError

    out = tmp_path / "run"
    train(_write(tmp_path / "exp.yaml", LINE), seed=0, out=out)
    with pytest.raises(ConfigError, match="holds the run of seed 0, not of seed 4"):
        train(tmp_path / "exp.yaml", seed=4, out=out)
    assert train(tmp_path / "exp.yaml", seed=4, out=out, overwrite=True).summary["seed"] == 4


# --- item 5: SIGINT to harness train -------------------------------------------------------------------------


def _tb_bytes(folder: Path) -> int:
    return sum(p.stat().st_size for p in folder.glob("events.*")) if folder.exists() else 0


def test_a_finished_run_says_it_was_not_interrupted(tmp_path):
    result = train(_write(tmp_path / "exp.yaml", LINE), out=tmp_path / "run")
    assert result.summary["interrupted"] is False
    assert json.loads((tmp_path / "run" / "summary.json").read_text(encoding="utf-8"))["interrupted"] is False


def test_sigint_stops_train_at_a_step_writes_the_run_and_exits_130(tmp_path):
    # A DQN run on M1 far longer than the test: SIGINT arrives mid-training, inside SB3 and Adam.
    config = _write(tmp_path / "exp.yaml", {
        "name": "long", "budget": {"episodes": 1_000_000, "timesteps": None},
        "dqn": {"buffer_size": 500, "learning_starts": 16, "batch_size": 8}})
    out = tmp_path / "run"
    env = {k: v for k, v in os.environ.items() if k != "CI"}
    # The child gets SIGINT's default disposition, as from a terminal: a test suite started in the background of a
    # non-interactive shell inherits SIGINT ignored, which `harness train` rightly leaves ignored.
    process = subprocess.Popen([sys.executable, "-m", "harness", "train", str(config), "--out", str(out)],
                               cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
                               preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    try:
        # Episode events reach the event file in batches, through an 8 KiB file buffer: once 4 KiB are on disk,
        # dozens of episodes have finished, however loaded the machine is.
        deadline = time.monotonic() + 120
        while _tb_bytes(out / "tb") < 4096 and time.monotonic() < deadline:
            assert process.poll() is None, process.communicate()
            time.sleep(0.05)
        process.send_signal(signal.SIGINT)
        stdout, stderr = process.communicate(timeout=60)
    finally:
        process.kill()
    assert process.returncode == 130, stderr
    assert "Traceback" not in stderr
    summary = json.loads((out / "summary.json").read_text(encoding="utf-8"))
    assert summary["interrupted"] is True
    assert stderr.splitlines() == [f"{out}: interrupted after {summary['episodes']} episodes "
                                   f"({summary['timesteps']} timesteps); its episodes, summary, model and "
                                   "TensorBoard events so far are written"]
    # stdout (a pipe here) holds only the every-N-episodes progress lines, never the finished run's summary line
    assert all(" episode " in line and "convergence_episode=" not in line for line in stdout.splitlines())
    episodes = pd.read_csv(out / "episodes.csv")
    assert 1 <= len(episodes) == summary["episodes"] < 1_000_000
    # every step taken, the unfinished episode's too, as the saved model counts them (SB3's num_timesteps)
    assert episodes["timesteps"].iloc[-1] <= summary["timesteps"] < episodes["timesteps"].iloc[-1] + 10_000
    from stable_baselines3 import DQN

    assert DQN.load(out / "model.zip").num_timesteps == summary["timesteps"]
    events = EventAccumulator(str(out / "tb"))
    events.Reload()
    assert len(events.Scalars("episode/length")) == len(episodes)
    assert main(["report", str(out)]) == 0
    assert "| episodes / timesteps |" in (out / "report.md").read_text(encoding="utf-8")
