"""`harness tune` under faults: SIGTERM to the search, kill -9 of the search, kill -9 of one worker.

A fault costs at most the trials in flight: they are failed (marked ``stopped``, so they do not count towards
``--trials``), no worker outlives the search, and a resumed search runs what is left."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import optuna
import pytest
import yaml
from conftest import REPO
from optuna.trial import FrozenTrial, TrialState

from harness.sweep.storage import open_storage
from harness.sweep.tune_trials import STOPPED_ATTR, WORKER_ATTR


def write_spec(tmp_path: Path, timesteps: int) -> Path:
    """A search over the paper's DQN on M1 under a budget of ``timesteps`` environment steps (about 400 a
    second on one core)."""
    spec = {"name": "faulty", "base": str(REPO / "experiments" / "m1.yaml"),
            "params": {"dqn.learning_rate": {"low": 0.0001, "high": 0.01, "log": True}},
            "seeds": 1, "set": {"budget.episodes": None, "budget.timesteps": timesteps}}
    path = tmp_path / "faulty.yaml"
    path.write_text(yaml.safe_dump(spec), encoding="utf-8")
    return path


def start(spec: Path, out: Path, trials: int) -> subprocess.Popen[str]:
    def child() -> None:  # a test run from a background shell inherits SIGINT ignored
        signal.signal(signal.SIGINT, signal.SIG_DFL)

    return subprocess.Popen([sys.executable, "-m", "harness", "tune", str(spec), "--trials", str(trials),
                             "--workers", "2", "--out", str(out)], cwd=out.parent, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, preexec_fn=child)


def trials(out: Path) -> list[FrozenTrial]:
    study = optuna.load_study(study_name="faulty-tune", storage=open_storage(None, out))
    return study.get_trials(deepcopy=False)


def running_workers(out: Path, count: int, timeout: float = 90) -> list[int]:
    """The pids of the workers once ``count`` trials run, each with its worker named."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if (out / "study.journal").exists():
            running = [t for t in trials(out) if t.state == TrialState.RUNNING and WORKER_ATTR in t.user_attrs]
            if len(running) >= count:
                return [int(t.user_attrs[WORKER_ATTR].rsplit(":", 1)[1]) for t in running]
        time.sleep(0.3)
    raise AssertionError(f"{count} trials never ran together")


def alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat", encoding="ascii") as handle:
            return handle.read().rsplit(")", 1)[1].split()[0] != "Z"
    except FileNotFoundError:
        return False


def gone(pids: list[int], timeout: float = 30) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if not any(alive(pid) for pid in pids):
            return True
        time.sleep(0.2)
    return False


def test_sigterm_stops_the_workers_fails_their_trials_and_says_how_to_resume(tmp_path: Path) -> None:
    out = tmp_path / "out"
    proc = start(write_spec(tmp_path, 200_000), out, trials=6)
    pids = running_workers(out, 2)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 128 + signal.SIGTERM
    assert "interrupted by SIGTERM: 0 of 6 trials finished" in err
    assert "Traceback" not in err
    assert f"resume with: harness tune {tmp_path / 'faulty.yaml'} --trials 6 --workers 2 --out {out}" in err
    assert gone(pids)
    states = [(t.state, t.user_attrs.get(STOPPED_ATTR)) for t in trials(out)]
    assert states == [(TrialState.FAIL, "stopped by SIGTERM")] * 2


def test_kill_9_of_the_search_takes_its_workers_with_it(tmp_path: Path) -> None:
    out = tmp_path / "out"
    proc = start(write_spec(tmp_path, 200_000), out, trials=6)
    pids = running_workers(out, 2)
    proc.kill()
    proc.communicate(timeout=30)
    assert gone(pids)  # PR_SET_PDEATHSIG: each worker got SIGTERM, failed its trial and exited
    assert {t.state for t in trials(out)} == {TrialState.FAIL}
    assert all(t.user_attrs.get(STOPPED_ATTR) == "stopped by SIGTERM" for t in trials(out))


def test_a_killed_worker_s_trial_is_failed_and_its_share_run_by_a_new_worker(tmp_path: Path) -> None:
    out = tmp_path / "out"
    proc = start(write_spec(tmp_path, 2000), out, trials=4)
    victim = running_workers(out, 2)[0]
    os.kill(victim, signal.SIGKILL)
    _, err = proc.communicate(timeout=240)
    assert proc.returncode == 0, err
    assert f"warning: tuning worker {victim} was killed by SIGKILL; starting a new worker" in err
    stopped = [t for t in trials(out) if STOPPED_ATTR in t.user_attrs]
    assert [(t.state, t.user_attrs[STOPPED_ATTR]) for t in stopped] == [
        (TrialState.FAIL, f"its worker (pid {victim}) was killed by SIGKILL")]
    finished = [t for t in trials(out) if t.state == TrialState.COMPLETE]
    assert len(finished) == 4  # the killed trial does not count towards --trials


def _resume(spec: Path, out: Path, trials: int) -> subprocess.CompletedProcess[str]:
    """The same search again, its budget cut to 300 steps so that the resumed trials take a second each."""
    return subprocess.run([sys.executable, "-m", "harness", "tune", str(spec), "--trials", str(trials), "--out",
                           str(out), "--set", "budget.timesteps=300"], cwd=out.parent, capture_output=True,
                          text=True, timeout=240)


def test_a_search_killed_whole_has_its_running_trials_failed_on_resume(tmp_path: Path) -> None:
    """kill -9 of the search and of its workers at once (an OOM kill, a host power cut) left their trials
    RUNNING for good; the resume waited on nothing but ended "2 running", exit 0. They are failed on resume now,
    do not count, and the resume runs the trials asked for."""
    out, spec = tmp_path / "out", write_spec(tmp_path, 200_000)
    proc = start(spec, out, trials=6)
    pids = running_workers(out, 2)
    for pid in pids:
        os.kill(pid, signal.SIGKILL)
    proc.kill()
    proc.communicate(timeout=30)
    assert gone(pids)
    assert [t.state for t in trials(out)] == [TrialState.RUNNING] * 2
    done = _resume(spec, out, trials=2)
    assert done.returncode == 0, done.stderr[-2000:]
    assert "running" not in done.stdout.splitlines()[-1], done.stdout
    stopped = [(t.state, t.user_attrs.get(STOPPED_ATTR)) for t in trials(out)[:2]]
    assert stopped == [(TrialState.FAIL, "stopped: its worker died; failed on resume")] * 2
    assert sum(t.state == TrialState.COMPLETE for t in trials(out)) == 2


def test_a_torn_journal_tail_is_set_aside_when_a_search_starts(tmp_path: Path) -> None:
    """A torn last record made every later ``harness tune`` fail with a JSONDecodeError traceback."""
    out, spec = tmp_path / "out", write_spec(tmp_path, 300)
    assert _resume(spec, out, trials=1).returncode == 0
    with (out / "study.journal").open("ab") as journal:
        journal.write(b'{"op_code":4,"worker_id":"torn')
    done = _resume(spec, out, trials=2)
    assert done.returncode == 0, done.stderr[-2000:]
    assert "Traceback" not in done.stderr
    assert f"warning: {out / 'study.journal'}: its last record was torn" in done.stderr
    assert sum(t.state == TrialState.COMPLETE for t in trials(out)) == 2
    assert len(list(out.glob("study.journal.torn-*"))) == 1


def test_a_finished_trial_whose_reply_was_lost_counts_as_finished_on_the_retry() -> None:
    """The first attempt reached the server, the connection dropped before its reply: the retry finds the
    trial finished as asked, which is success, not `UpdateFinishedTrialError`."""
    import sqlalchemy

    from harness.sweep.retrying import RetryingStorage
    from harness.sweep.storage import StorageUnavailableError, Timing

    class DropsTheReply(optuna.storages.InMemoryStorage):
        drops = 1

        def set_trial_state_values(self, trial_id, state, values=None):  # type: ignore[no-untyped-def]
            stored = super().set_trial_state_values(trial_id, state, values)
            if self.drops:
                self.drops -= 1
                raise sqlalchemy.exc.OperationalError("COMMIT", {}, Exception("server closed the connection"))
            return stored

    timing = Timing(heartbeat_seconds=1, grace_seconds=10, retry_seconds=5)
    storage = RetryingStorage(DropsTheReply(), "postgresql+psycopg2://u:secret@db/x", timing)
    study = optuna.create_study(storage=storage)
    study.optimize(lambda trial: trial.suggest_float("x", 0, 1), n_trials=1)
    assert [t.state for t in study.trials] == [TrialState.COMPLETE]

    class Away(optuna.storages.InMemoryStorage):
        def get_all_trials(self, *args, **kwargs):  # type: ignore[no-untyped-def]
            raise sqlalchemy.exc.OperationalError("SELECT", {}, Exception("connection refused"))

    storage = RetryingStorage(Away(), "postgresql+psycopg2://u:secret@db/x",
                              Timing(heartbeat_seconds=1, grace_seconds=10, retry_seconds=1))
    study = optuna.create_study(storage=storage)
    started = time.monotonic()
    for _ in range(2):  # the second call gives up at once: the outage already outlasted the bound
        with pytest.raises(StorageUnavailableError) as caught:
            study.get_trials()
        line = caught.value.line()
        assert "secret" not in line and "did not answer for 1 s while reading the trials" in line, line
    assert time.monotonic() - started < 2.5
