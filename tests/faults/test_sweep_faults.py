"""Sweeps under real faults (journal storage): a worker killed, every worker killed, SIGINT/SIGTERM, a torn journal,
a full disk. Each test runs a real sweep with tiny budgets as a subprocess and provokes the fault for real."""

from __future__ import annotations

import json
import os
import re
import shlex
import signal
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

import pytest
from optuna.trial import TrialState
from sweep_helpers import (
    ENGINES,
    all_pairs,
    complete_pairs,
    engine_args,
    journal_trials,
    run_sweep_cli,
    summary_line,
    sweep_command,
    write_spec,
)

from harness.sweep.attrs import trial_summary
from harness.sweep.storage import JOURNAL_FILE
from harness.sweep.trial_state import pair_of


def _processes() -> dict[int, tuple[int, str, bytes]]:
    """Every live process: its parent, state and command line, by pid."""
    found = {}
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_text()
            cmdline = (entry / "cmdline").read_bytes()
        except OSError:
            continue
        fields = stat.rsplit(")", 1)[1].split()
        found[int(entry.name)] = (int(fields[1]), fields[0], cmdline)
    return found


def worker_pids(parent: int) -> set[int]:
    """The sweep's worker processes: the children of the sweep's fork server (`harness.sweep.workers`, itself
    the sweep's child), or the sweep's own children started by ``spawn`` where there is no fork server."""
    table = _processes()
    servers = {pid for pid, (ppid, _, cmd) in table.items() if ppid == parent and b"multiprocessing.forkserver" in cmd}
    return {pid for pid, (ppid, state, cmd) in table.items() if state != "Z" and (
        ppid in servers or (ppid == parent and b"spawn_main" in cmd))}


def states(out: Path, name: str) -> Counter:
    if not (out / JOURNAL_FILE).exists():
        return Counter()
    try:
        return Counter(t.state for t in journal_trials(out, name))
    except KeyError:  # the study is not created yet
        return Counter()


def wait_until(proc: subprocess.Popen, check, what: str, timeout: float = 120) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        assert proc.poll() is None, f"the sweep ended before {what}"
        if check():
            return
        time.sleep(0.2)
    pytest.fail(f"timed out waiting for {what}")


def start_sweep(spec: Path, out: Path, *args: str) -> subprocess.Popen:
    return subprocess.Popen(sweep_command(spec, out, *args), cwd=out.parent, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True)


def finish(proc: subprocess.Popen, timeout: float = 180) -> tuple[str, str]:
    try:
        return proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        _, err = proc.communicate()
        pytest.fail(f"the sweep hung (killed after {timeout} s); stderr:\n{err[-3000:]}")


@pytest.mark.parametrize("engine", ENGINES)
def test_kill_9_of_one_worker_fails_its_trial_reruns_it_and_the_sweep_completes(tmp_path: Path, engine: str) -> None:
    spec = write_spec(tmp_path, "onedead")
    out = tmp_path / "onedead"
    proc = start_sweep(spec, out, "--workers", "2", "--seeds", "3", "--set", "budget.episodes=60", *engine_args(engine))
    running: list = []

    def one_running() -> bool:
        if states(out, "onedead")[TrialState.RUNNING] >= 1:
            running[:] = [t for t in journal_trials(out, "onedead")
                          if t.state == TrialState.RUNNING and "pid" in t.user_attrs]
        return bool(running)

    wait_until(proc, one_running, "a trial ran")
    victim = running[0]
    os.kill(victim.user_attrs["pid"], signal.SIGKILL)
    stdout, stderr = finish(proc)
    assert proc.returncode == 0, stderr
    assert summary_line(stdout, out).startswith(f"{out}: 6 runs complete, 0 failed;")
    pid = victim.user_attrs["pid"]
    # a batched worker has all its runs in flight: each is failed, and runs again
    warning = re.search(rf"warning: sweep worker {pid} was killed by SIGKILL \((.*) in flight\); starting a new "
                        "worker", stderr)
    assert warning, stderr
    assert f"cell {victim.user_attrs['cell']} seed {victim.user_attrs['seed']}" in warning[1].split(", ")
    trials = {t.number: t for t in journal_trials(out, "onedead")}
    assert trials[victim.number].state == TrialState.FAIL
    assert trials[victim.number].user_attrs["died"] == f"its worker (pid {pid}) was killed by SIGKILL"
    killed = [t for t in trials.values() if t.user_attrs.get("pid") == pid and t.state != TrialState.COMPLETE]
    assert len(killed) == len(warning[1].split(", "))
    assert all(t.user_attrs["died"] == f"its worker (pid {pid}) was killed by SIGKILL" for t in killed)
    assert complete_pairs(list(trials.values())) == all_pairs(cells=2, seeds=3)
    rerun = [t for t in trials.values() if t.state == TrialState.COMPLETE and pair_of(t) == pair_of(victim)]
    assert rerun[0].number > victim.number


@pytest.mark.parametrize("engine", ENGINES)
def test_a_sweep_whose_workers_keep_dying_exits_nonzero_says_what_is_missing_and_how_to_resume(
        tmp_path: Path, engine: str) -> None:
    spec = write_spec(tmp_path, "alldead")
    out = tmp_path / "alldead"
    args = ("--workers", "1", "--set", "budget.episodes=3", *engine_args(engine))
    proc = start_sweep(spec, out, *args)
    killed: set[int] = set()
    deadline = time.monotonic() + 120
    # One worker slot may be restarted twice; the third death leaves the sweep without workers.
    while proc.poll() is None and time.monotonic() < deadline:
        for pid in worker_pids(proc.pid) - killed:
            os.kill(pid, signal.SIGKILL)
            killed.add(pid)
        time.sleep(0.05)
    stdout, stderr = finish(proc)
    assert len(killed) == 3
    assert proc.returncode == 1
    error = [line for line in stderr.splitlines() if line.startswith("error:")]
    assert len(error) == 1, stderr
    found = re.fullmatch(rf"error: {re.escape(str(out))}: (\d) of 4 runs did not finish \((\d) pending, (\d) "
                         r"missing: their workers died\); resume with: (.*)", error[0])
    assert found, error[0]
    assert int(found[1]) == 4 - len(complete_pairs(journal_trials(out, "alldead")))
    assert "Traceback" not in stderr
    # A table is never written from no data without saying so.
    if int(found[1]) == 4:
        assert summary_line(stdout, out) == f"{out}: 0 runs complete, 0 failed, 4 did not finish; no run " \
                                            "finished, so no table was written"
        assert not (out / "trend_table.csv").exists()

    # The command it names resumes the sweep.
    command = shlex.split(found[4])
    assert command[:2] == ["harness", "sweep"]
    assert ("--engine" in command) == (engine != "sb3")
    resumed = subprocess.run([sys.executable, "-m", "harness", *command[1:]], cwd=tmp_path, capture_output=True,
                             text=True, timeout=240)
    assert resumed.returncode == 0, resumed.stderr
    assert summary_line(resumed.stdout, out).startswith(f"{out}: 4 runs complete, 0 failed;")
    assert complete_pairs(journal_trials(out, "alldead")) == all_pairs(cells=2, seeds=2)


@pytest.mark.parametrize(("sig", "code", "to_group"), [(signal.SIGTERM, 143, False), (signal.SIGINT, 130, True)],
                         ids=["SIGTERM-to-the-sweep", "SIGINT-to-the-terminal-group"])
@pytest.mark.parametrize("engine", ENGINES)
def test_a_signal_stops_every_worker_fails_their_trials_and_says_how_to_resume(
        tmp_path: Path, sig: signal.Signals, code: int, to_group: bool, engine: str) -> None:
    spec = write_spec(tmp_path, "stopped")
    out = tmp_path / "stopped"
    proc = start_sweep(spec, out, "--workers", "2", "--seeds", "3", "--set", "budget.episodes=400",
                       *engine_args(engine))
    # a batched worker holds its share of the runs (3 of 6) at once
    in_flight = 2 if engine == "sb3" else 6
    wait_until(proc, lambda: states(out, "stopped")[TrialState.RUNNING] >= in_flight, "the trials ran")
    workers = worker_pids(proc.pid)
    assert len(workers) == 2
    time.sleep(1.0)  # well inside training
    sent = time.monotonic()
    # `timeout`, schedulers and systemd signal the sweep process; Ctrl-C signals the terminal's process group.
    if to_group:
        os.killpg(proc.pid, sig)
    else:
        os.kill(proc.pid, sig)
    _, stderr = finish(proc, timeout=60)
    took = time.monotonic() - sent
    assert proc.returncode == code, stderr
    assert took < 10, took
    assert "Traceback" not in stderr, stderr
    lines = stderr.strip().splitlines()
    assert len(lines) == 1, stderr
    assert re.fullmatch(rf"interrupted by {sig.name}: \d of 6 runs complete, 0 failed, \d left; the stopped runs' "
                        rf"trials are marked failed; resume with: harness sweep \S+ --out {re.escape(str(out))} "
                        rf"--seeds 3{' --engine batched' if engine != 'sb3' else ''} --set budget.episodes=400",
                        lines[0]), lines[0]
    for pid in workers:  # no orphan: every worker is gone, not merely reparented
        assert not Path(f"/proc/{pid}").exists(), f"worker {pid} outlived the sweep"
    trials = journal_trials(out, "stopped")
    assert not [t for t in trials if t.state == TrialState.RUNNING]
    stopped = [t for t in trials if t.state == TrialState.FAIL]
    assert len(stopped) == in_flight
    for trial in stopped:
        assert trial.user_attrs["interrupted"] == f"stopped by {sig.name} while training"
        assert "error" not in trial.user_attrs  # not a failed run: its pair runs again on resume


@pytest.mark.parametrize("engine", ENGINES)
def test_a_torn_journal_tail_is_set_aside_and_the_resume_reruns_only_the_lost_run(tmp_path: Path,
                                                                                 engine: str) -> None:
    spec = write_spec(tmp_path, "torn")
    out = tmp_path / "torn"
    args = ("--workers", "1", "--set", "budget.episodes=3", *engine_args(engine))
    first = run_sweep_cli(spec, out, *args)
    assert first.returncode == 0, first.stderr
    before = {t.number: t for t in journal_trials(out, "torn")}
    journal = out / JOURNAL_FILE
    data = journal.read_bytes()
    lines = data.splitlines(keepends=True)
    # The record that completes the last trial; a crash (or, before this fix, a full disk) cut it in the middle,
    # and nothing after it reached the disk.
    cut = max(i for i, line in enumerate(lines) if json.loads(line).get("state") == TrialState.COMPLETE.value)
    kept = b"".join(lines[:cut])
    torn = kept + lines[cut][:len(lines[cut]) // 2]
    journal.write_bytes(torn)

    resumed = run_sweep_cli(spec, out, *args)
    assert resumed.returncode == 0, resumed.stderr
    assert summary_line(resumed.stdout, out).startswith(f"{out}: 4 runs complete, 0 failed;")
    copies = list(out.glob(f"{JOURNAL_FILE}.torn-*"))
    assert len(copies) == 1
    assert copies[0].read_bytes() == torn
    assert f"warning: {journal}: its last record was torn" in resumed.stderr
    for line in journal.read_bytes().splitlines(keepends=True):
        assert line.endswith(b"\n")
        json.loads(line)
    assert journal.read_bytes().startswith(kept)  # every complete record kept, in order
    after = {t.number: t for t in journal_trials(out, "torn")}
    # the trial whose completion was cut (the last to finish: a batched worker's runs finish in any order)
    lost = next(n for n, t in before.items() if t._trial_id == json.loads(lines[cut])["trial_id"])
    for number, trial in before.items():
        if number != lost:
            assert after[number].state == TrialState.COMPLETE
            assert trial_summary(after[number].user_attrs) == trial_summary(trial.user_attrs) is not None
    # Only the trial whose completion was torn off runs again, in one new trial.
    assert after[lost].state == TrialState.FAIL
    assert sorted(set(after) - set(before)) == [max(before) + 1]
    assert pair_of(after[max(before) + 1]) == pair_of(before[lost])
    assert complete_pairs(list(after.values())) == all_pairs(cells=2, seeds=2)


@pytest.mark.parametrize("engine", ENGINES)
def test_a_full_disk_ends_the_sweep_with_one_error_line_and_whole_records(small_disk: Path, engine: str) -> None:
    spec = write_spec(small_disk.parent, "full")
    out = small_disk / "full"
    args = ("--workers", "1", "--set", "budget.episodes=3", *engine_args(engine))
    result = run_sweep_cli(spec, out, *args)
    # Each run writes about 0.5 MB (model.zip), so the second or third run finds the disk full.
    assert result.returncode == 1, result.stdout + result.stderr
    assert "Traceback" not in result.stderr, result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, result.stderr
    assert lines[0].startswith("error: ") and "no space left on the device" in lines[0], lines[0]
    assert "resume with: harness sweep" in lines[0]
    assert not (out / "trend_table.csv").exists()
    assert not list(out.glob(".*.tmp"))
    for line in (out / JOURNAL_FILE).read_bytes().splitlines(keepends=True):
        assert line.endswith(b"\n")
        json.loads(line)
    done = complete_pairs(journal_trials(out, "full"))
    assert sum(done.values()) < 4

    # Space freed (the tmpfs grown), the same command resumes and runs only what is missing.
    subprocess.run(["mount", "-o", "remount,size=16m", str(small_disk)], check=True)
    resumed = run_sweep_cli(spec, out, *args)
    assert resumed.returncode == 0, resumed.stderr
    assert summary_line(resumed.stdout, out).startswith(f"{out}: 4 runs complete, 0 failed;")
    trials = journal_trials(out, "full")
    assert complete_pairs(trials) == all_pairs(cells=2, seeds=2)
