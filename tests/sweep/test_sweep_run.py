"""Running sweeps for real (tiny budgets): exactly-once trials with 2 workers, resume, kill -9, failed runs."""

from __future__ import annotations

import json
import os
import pickle
import shutil
import signal
import subprocess
import time
from collections import Counter
from pathlib import Path

import pandas as pd
import pytest
import yaml
from optuna.trial import TrialState
from sweep_helpers import (
    all_pairs,
    complete_pairs,
    journal_trials,
    run_sweep_cli,
    summary_line,
    sweep_command,
    write_spec,
)

from harness.sweep.attrs import trial_curves, trial_summary, trial_values
from harness.sweep.spec import load_sweep
from harness.sweep.storage import JOURNAL_FILE
from harness.sweep.table import TABLE_COLUMNS
from harness.sweep.trial_state import pair_of

TINY = ("--workers", "2", "--set", "budget.episodes=3")


@pytest.fixture(scope="module")
def three_seeds(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """A finished sweep of 2 cells x 3 seeds with 2 workers: (spec, sweep folder)."""
    folder = tmp_path_factory.mktemp("once")
    spec = write_spec(folder, "once")
    out = folder / "out"
    result = run_sweep_cli(spec, out, *TINY, "--seeds", "3")
    assert result.returncode == 0, result.stderr
    assert summary_line(result.stdout, out).startswith(f"{out}: 6 runs complete, 0 failed;")
    return spec, out


def test_the_loaded_sweep_survives_the_pickling_that_hands_it_to_a_spawned_worker(tmp_path: Path) -> None:
    sweep = load_sweep(write_spec(tmp_path, "pickled"), {"budget.episodes": 3})
    handed = pickle.loads(pickle.dumps(sweep))
    assert handed == sweep
    assert handed.fingerprint() == sweep.fingerprint()
    assert [cell.config.budget.episodes for cell in handed.cells] == [3, 3]


def test_two_workers_run_every_pair_exactly_once(three_seeds: tuple[Path, Path]) -> None:
    _, out = three_seeds
    trials = journal_trials(out, "once")
    assert complete_pairs(trials) == all_pairs(cells=2, seeds=3)
    # Nothing else was ever enqueued: no duplicate trial, not even a pruned one.
    assert len(trials) == 6
    assert all(t.state == TrialState.COMPLETE for t in trials)


def test_each_trial_stores_its_runs_summary_and_folder(three_seeds: tuple[Path, Path]) -> None:
    _, out = three_seeds
    for trial in journal_trials(out, "once"):
        cell, seed = pair_of(trial)
        run_dir = out / f"cell-{cell}" / f"seed-{seed}"
        assert trial.user_attrs["run_dir"] == str(run_dir)
        assert trial_values(trial.user_attrs) == {"dqn.learning_rate": [0.01, 0.001][cell]}
        summary = json.loads((run_dir / "summary.json").read_text(encoding="utf-8"))
        summary.pop("versions")
        # the cell, to check it is its trial's, and the engine that trained it
        assert trial_summary(trial.user_attrs) == {**summary, "cell": cell, "engine": "sb3"}
        assert summary["seed"] == seed
        assert summary["episodes"] == 3
        # Scalars only: the curves stay in the run folder, read from there.
        assert all(v is None or isinstance(v, bool | int | float | str) for v in trial.user_attrs.values())
        assert trial.user_attrs["summary.final_greedy.success"] is summary["final_greedy"]["success"]
        assert "curves" not in trial.user_attrs
        assert trial_curves(trial.user_attrs, run_dir)["steps"] == pd.read_csv(run_dir / "episodes.csv")[
            "steps"].tolist()
        # The value Optuna minimises: the convergence episode, or twice the budget for a run that never converged.
        expected = summary["convergence_episode"] if summary["convergence_episode"] is not None else 6.0
        assert trial.value == expected


def test_set_reaches_every_runs_config(three_seeds: tuple[Path, Path]) -> None:
    _, out = three_seeds
    for cell, lr in enumerate([0.01, 0.001]):
        for seed in range(3):
            config = yaml.safe_load((out / f"cell-{cell}" / f"seed-{seed}" / "config.yaml").read_text("utf-8"))
            assert config["budget"]["episodes"] == 3
            assert config["dqn"]["learning_rate"] == lr
            assert config["seed"] == seed
            assert config["name"] == f"once-cell{cell}"
    meta = json.loads((out / "sweep.json").read_text(encoding="utf-8"))
    assert (meta["name"], meta["seeds"], meta["overrides"]) == ("once", 3, {"budget.episodes": 3})


def test_trend_table_files_have_one_row_per_cell(three_seeds: tuple[Path, Path]) -> None:
    _, out = three_seeds
    table = pd.read_csv(out / "trend_table.csv")
    assert list(table.columns) == ["dqn.learning_rate", *TABLE_COLUMNS]
    assert table["dqn.learning_rate"].tolist() == [0.01, 0.001]
    assert table["seeds"].tolist() == [3, 3]
    assert table["paper_convergence_episode"].tolist()[0] == 640
    assert table["paper_max_steps"].tolist() == [108, 315]
    markdown = (out / "trend_table.md").read_text(encoding="utf-8").splitlines()
    assert markdown[0] == "# once (budget 3 episodes or 200000 timesteps)"
    assert [line.split("|")[1].strip() for line in markdown if line.startswith("| 0.0")] == ["0.01", "0.001"]


def test_rerun_reuses_every_trial_and_more_seeds_run_only_the_new_pairs(three_seeds: tuple[Path, Path],
                                                                        tmp_path: Path) -> None:
    spec, first = three_seeds
    out = tmp_path / "out"
    shutil.copytree(first, out)
    before = [(t.number, t.state, pair_of(t)) for t in journal_trials(out, "once")]
    table = (out / "trend_table.csv").read_text(encoding="utf-8")

    again = run_sweep_cli(spec, out, *TINY, "--seeds", "3")
    assert again.returncode == 0, again.stderr
    assert [(t.number, t.state, pair_of(t)) for t in journal_trials(out, "once")] == before
    assert (out / "trend_table.csv").read_text(encoding="utf-8") == table

    old_runs = {path: path.stat().st_mtime_ns for path in out.glob("cell-*/seed-*/summary.json")}
    assert len(old_runs) == 6
    more = run_sweep_cli(spec, out, *TINY, "--seeds", "4")
    assert more.returncode == 0, more.stderr
    trials = journal_trials(out, "once")
    assert [(t.number, t.state, pair_of(t)) for t in trials[:6]] == before
    assert sorted(pair_of(t) for t in trials[6:]) == [(0, 3), (1, 3)]
    assert complete_pairs(trials) == all_pairs(cells=2, seeds=4)
    assert {path: path.stat().st_mtime_ns for path in old_runs} == old_runs
    assert pd.read_csv(out / "trend_table.csv")["seeds"].tolist() == [4, 4]


def wait_for_complete_and_running(proc: subprocess.Popen, out: Path, name: str, timeout: float = 120) -> None:
    """Poll the journal until the sweep has a finished trial and one in flight."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        assert proc.poll() is None, "the sweep ended before it could be killed; give its runs a larger budget"
        if (out / JOURNAL_FILE).exists():
            try:
                states = Counter(t.state for t in journal_trials(out, name))
            except KeyError:  # the study is not created yet
                states = Counter()
            if states[TrialState.COMPLETE] >= 1 and states[TrialState.RUNNING] >= 1:
                return
        time.sleep(0.2)
    pytest.fail("no trial completed in time")


def test_resume_after_kill_9_reruns_only_the_runs_in_flight(tmp_path: Path) -> None:
    spec = write_spec(tmp_path, "killed")
    # 8 runs of 60 episodes: about 8 s with 2 workers, so the kill lands in the middle.
    args = ("--workers", "2", "--seeds", "4", "--set", "budget.episodes=60")
    out = tmp_path / "killed"
    with (tmp_path / "killed.log").open("w") as log:
        proc = subprocess.Popen(sweep_command(spec, out, *args), cwd=tmp_path, stdout=log,
                                stderr=subprocess.STDOUT, start_new_session=True)
        try:
            wait_for_complete_and_running(proc, out, "killed")
        finally:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    at_kill = {t.number: t for t in journal_trials(out, "killed")}
    done = {n: pair_of(t) for n, t in at_kill.items() if t.state == TrialState.COMPLETE}
    in_flight = {n: pair_of(t) for n, t in at_kill.items() if t.state == TrialState.RUNNING}
    assert done and in_flight
    assert len(done) < 8

    resumed = run_sweep_cli(spec, out, *args)
    assert resumed.returncode == 0, resumed.stderr
    assert summary_line(resumed.stdout, out).startswith(f"{out}: 8 runs complete, 0 failed;")
    after = {t.number: t for t in journal_trials(out, "killed")}
    assert complete_pairs(list(after.values())) == all_pairs(cells=2, seeds=4)
    complete_number = {pair_of(t): n for n, t in after.items() if t.state == TrialState.COMPLETE}
    # Runs finished before the kill are kept as they were, not run again.
    for number, pair in done.items():
        assert complete_number[pair] == number
        assert trial_summary(after[number].user_attrs) == trial_summary(at_kill[number].user_attrs)
    # Runs in flight are failed, and their pairs run again in a new trial.
    for number, pair in in_flight.items():
        assert after[number].state == TrialState.FAIL
        assert "error" not in after[number].user_attrs
        assert complete_number[pair] > number
    for cell, seed in all_pairs(cells=2, seeds=4):
        assert (out / f"cell-{cell}" / f"seed-{seed}" / "summary.json").exists()

    reference = tmp_path / "uninterrupted"
    straight = run_sweep_cli(spec, reference, *args)
    assert straight.returncode == 0, straight.stderr
    assert (out / "trend_table.csv").read_text(encoding="utf-8") == (
        reference / "trend_table.csv").read_text(encoding="utf-8")
    assert (out / "trend_table.md").read_text(encoding="utf-8") == (
        reference / "trend_table.md").read_text(encoding="utf-8")


def test_a_failing_run_fails_its_trial_and_the_sweep_finishes_the_rest(tmp_path: Path) -> None:
    spec = write_spec(tmp_path, "failing")
    out = tmp_path / "out"
    out.mkdir()
    # A file where cell 1's run folders go makes every run of cell 1 raise inside train(). The folder is marked as
    # this sweep's (sweep.json names it), as after an earlier invocation: a sweep writes into no other non-empty one.
    (out / "sweep.json").write_text('{"name": "failing"}\n', encoding="utf-8")
    (out / "cell-1").write_text("not a folder", encoding="utf-8")
    result = run_sweep_cli(spec, out, *TINY)
    assert result.returncode == 1
    assert summary_line(result.stdout, out).startswith(f"{out}: 2 runs complete, 2 failed;")
    trials = journal_trials(out, "failing")
    assert complete_pairs(trials) == Counter({(0, 0): 1, (0, 1): 1})
    failed = sorted((pair_of(t), t.number) for t in trials if t.state == TrialState.FAIL)
    assert [pair for pair, _ in failed] == [(1, 0), (1, 1)]
    for trial in trials:
        if trial.state == TrialState.FAIL:
            assert trial.user_attrs["error"].startswith(("NotADirectoryError", "FileExistsError"))
    assert len(trials) == 4
    assert pd.read_csv(out / "trend_table.csv")["seeds"].tolist() == [2, 0]

    # Resume re-runs the failed pairs, and only them.
    (out / "cell-1").unlink()
    kept = {t.number: pair_of(t) for t in trials if t.state == TrialState.COMPLETE}
    resumed = run_sweep_cli(spec, out, *TINY)
    assert resumed.returncode == 0, resumed.stderr
    trials = journal_trials(out, "failing")
    assert complete_pairs(trials) == all_pairs(cells=2, seeds=2)
    assert {t.number: pair_of(t) for t in trials if t.state == TrialState.COMPLETE and pair_of(t)[0] == 0} == kept
    assert len(trials) == 6
    assert pd.read_csv(out / "trend_table.csv")["seeds"].tolist() == [2, 2]
