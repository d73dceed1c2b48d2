"""The rough-edges round: rough edges: the trend table's verdict when the budget ends before the paper's episode, one
error
line for an animation that cannot be written, TensorBoard's address, and the zoo's series in TensorBoard."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
from conftest import REPO, tiny_dqn
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

from harness.cli import main
from harness.config.loader import validate
from harness.run.train import train
from harness.sweep import load_sweep
from harness.sweep.table import budget_text, trend_table, verdict


def failing(seed: int) -> dict:
    """A run summary that never converged."""
    return {"seed": seed, "episodes": 100, "convergence_episode": None, "max_steps": 90, "min_steps": None,
            "convergence_wall_seconds": None,
            "final_greedy": {"success": False, "path_length": 3, "turns": 0}}


@pytest.mark.parametrize(("budget", "words"), [
    (100, "undecided: budget 100 ends before the paper's 640"),
    (1000, "differs: the paper converges at 640, we do not"),
])
def test_verdict_is_undecided_when_the_budget_ends_before_the_papers_episode(budget, words):
    sweep = load_sweep(REPO / "sweeps" / "m1.yaml", {"budget.episodes": budget})
    row = trend_table(sweep, {(0, seed): failing(seed) for seed in range(3)}).iloc[0]
    assert row["paper_convergence_episode"] == 640
    assert verdict(row) == words
    assert budget_text(sweep) == f"budget {budget} episodes or 200000 timesteps"


# --- harness play: an animation that cannot be written ------------------------------------------------------


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory) -> Path:
    return train(validate(tiny_dqn(2), "test"), out=tmp_path_factory.mktemp("play") / "run", progress=False).run_dir


@pytest.mark.parametrize("flag", ["--gif", "--mp4"])
def test_play_to_a_missing_folder_is_one_error_line_and_exit_2(run_dir, capsys, flag):
    target = f"/no/such/dir/x.{flag[2:]}"
    assert main(["play", str(run_dir), flag, target]) == 2
    out, err = capsys.readouterr()
    assert err.splitlines() == [f"error: {flag}: {target}: its folder /no/such/dir does not exist; create it or "
                                "choose another path."]
    assert out == ""  # refused before the rollout


def test_play_to_a_folder_is_one_error_line(run_dir, capsys, tmp_path):
    assert main(["play", str(run_dir), "--gif", str(tmp_path)]) == 2
    assert capsys.readouterr().err.splitlines() == [f"error: --gif: {tmp_path}: is a folder; give the animation's "
                                                    "file name."]


# --- make tensorboard: the address it listens on ------------------------------------------------------------


def listening(port: int) -> set[str]:
    """The local addresses with a TCP socket listening on ``port``, as ``ss`` lists them."""
    shown = subprocess.run(["ss", "-Htln", f"sport = :{port}"], capture_output=True, text=True, check=True).stdout
    return {line.split()[3].rsplit(":", 1)[0] for line in shown.splitlines() if line.strip()}


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.parametrize(("host", "address"), [(None, "127.0.0.1"), ("0.0.0.0", "0.0.0.0")])
def test_make_tensorboard_listens_on_loopback_unless_host_is_given(tmp_path, host, address):
    if subprocess.run(["which", "ss", "make"], capture_output=True).returncode:
        pytest.skip("needs ss and make")
    venv = Path(sys.executable).parent.parent
    port = free_port()
    # -o: the venv counts as installed (this test runs in it), so make never reinstalls it.
    command = ["make", "-s", "-f", str(REPO / "Makefile"), "-o", str(venv / ".installed"), "tensorboard",
               f"VENV={venv}", f"PORT={port}", *([f"HOST={host}"] if host else [])]
    (tmp_path / "runs").mkdir()
    proc = subprocess.Popen(command, cwd=tmp_path, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            start_new_session=True, env={**os.environ, "HOST": "0.0.0.0"})  # the environment's
    try:                                                                                  # HOST is not taken
        deadline = time.monotonic() + 90
        while not listening(port) and proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.2)
        assert listening(port) == {address}, proc.stderr.read1().decode() if proc.poll() is not None else ""
        with socket.create_connection(("127.0.0.1", port), timeout=5):
            pass  # and it answers there
    finally:
        os.killpg(proc.pid, signal.SIGTERM)  # make and the tensorboard it started: one session, ours
        proc.wait(timeout=30)
        proc.stderr.close()


# --- TensorBoard: the zoo's time/ and eval/ series ----------------------------------------------------------


def test_tensorboard_has_sb3s_time_series_and_the_zoos_eval_series(tmp_path):
    config = validate({**tiny_dqn(15), "env": {"max_episode_steps": 40, "kwargs": {"on_collision": "stay"}}}, "t")
    result = train(config, out=tmp_path / "run", progress=False)
    events = EventAccumulator(str(result.run_dir / "tb"))
    events.Reload()
    rows = result.episodes
    timesteps = rows["timesteps"].tolist()
    assert [(s.step, s.value) for s in events.Scalars("time/episodes")] == list(zip(timesteps, rows["episode"],
                                                                                       strict=True))
    assert all(s.value > 0 for s in events.Scalars("time/fps"))
    assert [s.value for s in events.Scalars("eval/success_rate")] == rows["greedy_success"].astype(float).tolist()
    # With on_collision: stay, a greedy policy that does not reach G runs until the 40-step time limit.
    lengths = [float(r.greedy_steps) if r.greedy_success else 40.0 for r in rows.itertuples()]
    assert [s.value for s in events.Scalars("eval/mean_ep_length")] == lengths
    assert [s.step for s in events.Scalars("eval/mean_ep_length")] == timesteps


# --- Optuna user attributes: scalars only; old studies with curves still read ----------------------------------


def as_old_study(sweep_dir: Path, name: str) -> None:
    """Rewrite a sweep's journal as a study written before scalar trial attributes stores it: each complete trial's
    summary as
    one mapping under ``summary``, its curves under ``curves`` and its values under ``values``."""
    import optuna

    from harness.run.run_folder import read_episodes
    from harness.sweep.attrs import trial_summary, trial_values
    from harness.sweep.storage import JOURNAL_FILE, open_storage

    old = optuna.load_study(study_name=name, storage=open_storage(None, sweep_dir))
    trials, attrs, directions = old.get_trials(), old.user_attrs, old.directions
    system = old._storage.get_study_system_attrs(old._study_id)  # the metric names
    (sweep_dir / JOURNAL_FILE).unlink()
    new = optuna.create_study(study_name=name, storage=open_storage(None, sweep_dir), directions=directions)
    for key, value in attrs.items():
        new.set_user_attr(key, value)
    for key, value in system.items():
        new._storage.set_study_system_attr(new._study_id, key, value)
    for trial in trials:
        keep = {k: v for k, v in trial.user_attrs.items() if not k.startswith(("summary.", "value."))}
        if trial.state.name == "COMPLETE":
            rows = read_episodes(Path(trial.user_attrs["run_dir"]))
            keep |= {"summary": trial_summary(trial.user_attrs), "values": trial_values(trial.user_attrs),
                     "curves": {c: rows[c].astype(int).tolist() for c in ("steps", "success", "greedy_success")}}
        new.add_trial(optuna.trial.create_trial(state=trial.state, value=trial.value, params=trial.params,
                                                distributions=trial.distributions, user_attrs=keep))


def test_trials_hold_scalars_and_a_study_that_holds_curves_still_reports(tmp_path):
    from sweep_helpers import journal_trials, write_spec

    from harness.reports.report import write_report
    from harness.sweep import SweepRun, collect, run_sweep
    from harness.sweep.sweep_folder import read_sweep

    out = tmp_path / "sweep"
    run_sweep(write_spec(tmp_path, "attrs"), seeds=1, workers=1, overrides={"budget.episodes": 4}, out=out,
              progress=False)
    for trial in journal_trials(out, "attrs"):
        assert all(v is None or isinstance(v, bool | int | float | str) for v in trial.user_attrs.values())
        assert max(len(str(v)) for v in trial.user_attrs.values()) < 200  # no whole curve in a column
    new = collect(SweepRun.from_folder(out), read_sweep(out), read_only=True)
    assert [len(c["steps"]) for c in new[1].values()] == [4, 4]  # read from the run folders
    write_report(out)
    table = (out / "trend_table.md").read_text(encoding="utf-8")

    as_old_study(out, "attrs")
    for episodes in out.glob("cell-*/seed-*/episodes.csv"):
        episodes.unlink()  # so the curves can come only from the old study
    assert collect(SweepRun.from_folder(out), read_sweep(out), read_only=True) == new
    assert "## Steps per episode" in write_report(out).read_text(encoding="utf-8")
    assert (out / "trend_table.md").read_text(encoding="utf-8") == table
