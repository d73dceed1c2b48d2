"""The run-by-run lines a sweep prints for logs (`harness.sweep.launch.RunLog`): "runs left" never rises."""

from __future__ import annotations

import re
from pathlib import Path

import optuna
import pytest
from optuna.trial import TrialState
from sweep_helpers import write_spec

from harness.sweep.launch import RunLog
from harness.sweep.spec import load_sweep

PAIRS = [(cell, seed) for cell in range(2) for seed in range(4)]


def trial(study: optuna.Study, pair: tuple[int, int], state: TrialState, **attrs: str) -> None:
    study.add_trial(optuna.trial.create_trial(state=state, value=1.0 if state == TrialState.COMPLETE else None,
                                              user_attrs={"cell": pair[0], "seed": pair[1], **attrs}))


def runs_left(text: str) -> list[int]:
    return [int(n) for n in re.findall(r"; (\d+) runs left$", text, flags=re.MULTILINE)]


def test_runs_stopped_by_a_full_disk_do_not_raise_the_runs_left(tmp_path: Path,
                                                               capsys: pytest.CaptureFixture[str]) -> None:
    """Four runs finished (7, 6, 5, 4 left), then the disk filled and the four in flight were stopped: their
    lines said 7, 6, 5, 4 runs left again, as if the stopped runs had finished."""
    sweep = load_sweep(write_spec(tmp_path, "log"))
    study = optuna.create_study()
    log = RunLog(sweep, PAIRS, study.get_trials())
    for pair in PAIRS[:4]:
        trial(study, pair, TrialState.COMPLETE)
    log.report(study.get_trials())
    assert runs_left(capsys.readouterr().out) == [7, 6, 5, 4]
    for pair in PAIRS[4:]:
        trial(study, pair, TrialState.FAIL, died="no space left on the device")
    log.report(study.get_trials())
    out = capsys.readouterr().out
    assert out.count("stopped (no space left on the device)") == 4
    assert runs_left(out) == [4, 4, 4, 4]


def test_a_stopped_run_and_its_rerun_in_one_batch_count_the_rerun_once(tmp_path: Path,
                                                                      capsys: pytest.CaptureFixture[str]) -> None:
    sweep = load_sweep(write_spec(tmp_path, "log"))
    study = optuna.create_study()
    log = RunLog(sweep, PAIRS, study.get_trials())
    trial(study, PAIRS[0], TrialState.FAIL, died="its worker (pid 1) was killed by SIGKILL")
    trial(study, PAIRS[1], TrialState.FAIL, error="ValueError: diverged")  # failed: finished, not run again
    trial(study, PAIRS[0], TrialState.COMPLETE)
    log.report(study.get_trials())
    assert runs_left(capsys.readouterr().out) == [8, 7, 6]
