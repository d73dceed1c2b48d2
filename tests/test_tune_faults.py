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
import yaml
from conftest import REPO
from optuna.trial import FrozenTrial, TrialState

from harness.sweep.storage import open_storage
from harness.sweep.tune import STOPPED_ATTR, WORKER_ATTR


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
