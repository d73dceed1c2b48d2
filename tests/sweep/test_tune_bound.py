"""``harness tune --trials N`` bounds the study's total, however many searches share the study: trials are counted
when they are claimed (`harness.sweep.tune_trials.run_share`). Two ``harness tune --trials 4`` on one study ended with 5
COMPLETE trials, one of them printing "4 complete, 1 running"."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from pathlib import Path

import optuna
import pytest
from optuna.trial import TrialState

from harness.sweep import tune_trials
from harness.sweep.storage import open_storage
from harness.sweep.tune_trials import STOPPED_ATTR, WORKER_ATTR, counted, held, run_share, wait_for_others

NAME = "bound-tune"


def search(folder: Path) -> optuna.Study:
    """The study as one ``harness tune`` process opens it: its own storage object on the journal file."""
    return optuna.create_study(study_name=NAME, storage=open_storage(None, folder), direction="minimize",
                               load_if_exists=True)


def sleeper(seconds: float) -> Callable[[optuna.Trial], float]:
    def objective(trial: optuna.Trial) -> float:
        time.sleep(seconds)
        return trial.suggest_float("x", 0.0, 1.0)

    return objective


def test_two_searches_on_one_study_end_with_the_bound_of_trials(tmp_path: Path) -> None:
    """A slow search holds a trial while a fast one runs three: the fast one asked for a fourth, since only three
    were finished, and the study ended with five."""
    search(tmp_path)  # created once, as the parent does before its workers
    ran: dict[str, int] = {}
    slow_started = threading.Event()

    def slow() -> None:
        study = search(tmp_path)

        def objective(trial: optuna.Trial) -> float:
            slow_started.set()
            time.sleep(1.5)
            return 0.5

        ran["slow"] = run_share(study, objective, share=4, bound=4)

    def fast() -> None:
        study = search(tmp_path)
        assert slow_started.wait(30)
        ran["fast"] = run_share(study, sleeper(0.05), share=4, bound=4)

    threads = [threading.Thread(target=slow), threading.Thread(target=fast)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join(60)
    study = search(tmp_path)
    states = [t.state for t in study.get_trials(deepcopy=False)]
    assert states.count(TrialState.COMPLETE) == counted(study) == 4, states
    assert ran == {"slow": 1, "fast": 3}
    assert TrialState.RUNNING not in states


def test_a_trial_claimed_beyond_the_bound_is_failed_without_running(tmp_path: Path,
                                                                      monkeypatch: pytest.MonkeyPatch) -> None:
    """Two workers that count at once both see room for one more: the one that asked second finds the other's
    trial below its own and gives way, unrun, and its trial does not count."""
    other, mine = search(tmp_path), search(tmp_path)
    for _ in range(3):
        other.optimize(sleeper(0), n_trials=1)
    looked = held(mine)  # 3: room for a fourth
    theirs = other.ask()  # the other worker claims the fourth
    monkeypatch.setattr(tune_trials, "held", lambda study: looked)  # this worker counted before that claim
    calls: list[int] = []

    def objective(trial: optuna.Trial) -> float:
        calls.append(trial.number)
        return 0.0

    assert run_share(mine, objective, share=2, bound=4) == 0
    assert calls == []
    other.tell(theirs, 0.25)
    trials = search(tmp_path).get_trials(deepcopy=False)
    assert [(t.number, t.state) for t in trials] == [(0, TrialState.COMPLETE), (1, TrialState.COMPLETE),
                                                     (2, TrialState.COMPLETE), (3, TrialState.COMPLETE),
                                                     (4, TrialState.FAIL)]
    assert trials[4].user_attrs[STOPPED_ATTR] == "not run: the study held its 4 trials when it was claimed"
    assert counted(search(tmp_path)) == 4


def test_a_search_whose_workers_are_done_waits_for_the_trials_others_run(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    other, mine = search(tmp_path), search(tmp_path)
    theirs = other.ask()
    theirs.set_user_attr(WORKER_ATTR, f"another-host:{12345}")  # alive, as far as this host can tell
    timer = threading.Timer(1.0, lambda: other.tell(theirs, 0.5))
    timer.start()
    started = time.monotonic()
    wait_for_others(mine, mine._storage)
    assert time.monotonic() - started >= 0.9
    assert [t.state for t in mine.get_trials(deepcopy=False)] == [TrialState.COMPLETE]
    assert capsys.readouterr().err == "waiting for 1 trials that other processes run on this study\n"


def test_the_wait_ends_when_the_other_search_on_this_host_died(tmp_path: Path) -> None:
    import socket
    import subprocess
    import sys

    gone = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    other, mine = search(tmp_path), search(tmp_path)
    theirs = other.ask()
    theirs.set_user_attr(WORKER_ATTR, f"{socket.gethostname()}:{int(gone.stdout)}")
    wait_for_others(mine, mine._storage)
    trial = mine.get_trials(deepcopy=False)[0]
    assert trial.state == TrialState.FAIL and STOPPED_ATTR in trial.user_attrs
