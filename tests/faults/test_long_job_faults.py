"""The long-job faults: sweeps and searches under the faults a long job meets; each test pins one bullet of the
issue."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
from sweep_helpers import REPO, write_spec

from harness.config.errors import ConfigError
from harness.sweep.spec import check_seeds
from harness.sweep.sweep_folder import CELLS_FILE

TUNE_SPEC = REPO / "sweeps" / "tune-m2.yaml"


@pytest.mark.parametrize(("heartbeat", "grace"), [("60", "60"), ("30", "5"), ("4.6", "5"), ("1", "2")])
def test_a_heartbeat_not_shorter_than_its_grace_is_refused_before_the_sweep_starts(tmp_path, heartbeat, grace):
    """With heartbeats every H s and a grace of G <= H s, a healthy trial misses its grace between two beats and
    another worker fails it; with G < 3 H (a 2 s grace for beats each second) one late beat does: refused in one
    line, exit 2, no sweep folder. 4.6 s rounds to Optuna's whole 5 s."""
    spec, out = write_spec(tmp_path, "beat"), tmp_path / "out"
    env = {**os.environ, "GRIDNAV_HEARTBEAT_SECONDS": heartbeat, "GRIDNAV_HEARTBEAT_GRACE_SECONDS": grace}
    done = subprocess.run([sys.executable, "-m", "harness", "sweep", str(spec), "--out", str(out)], env=env,
                          capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert done.returncode == 2, done.stderr
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: GRIDNAV_HEARTBEAT_SECONDS: must be at most "
                                             "GRIDNAV_HEARTBEAT_GRACE_SECONDS / 3 ("), lines
    assert not out.exists()


@pytest.mark.parametrize(("command", "seeds"), [("sweep", "99999999999"), ("sweep", "0"), ("sweep", "-3"),
                                                ("tune", "-1"), ("tune", "0"), ("tune", "99999999999")])
def test_seeds_out_of_bounds_are_refused_in_one_line_before_anything_is_allocated(tmp_path, command, seeds):
    """``--seeds 99999999999`` used to grow to 16 GB in under a minute; ``tune --seeds 0`` silently took the
    spec's seeds and ``-1`` ran no seed. Each is one line and exit 2 now, within seconds, with no folder."""
    spec = TUNE_SPEC if command == "tune" else write_spec(tmp_path, "bounds")
    out = tmp_path / "out"
    extra = ["--trials", "2"] if command == "tune" else []
    done = subprocess.run([sys.executable, "-m", "harness", command, str(spec), "--seeds", seeds, "--out", str(out),
                           *extra], capture_output=True, text=True, timeout=60, cwd=tmp_path)
    assert done.returncode == 2, done.stderr[-2000:]
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: --seeds: must be a whole number from 1 to 10,000"), lines
    assert not out.exists()


def test_a_sweep_whose_cells_times_seeds_exceed_the_run_limit_is_refused():
    check_seeds(10_000, 10)  # 100,000 runs: the limit itself
    with pytest.raises(ConfigError, match=r"11 cells x 10000 seeds is 110,000 runs, more than 100,000"):
        check_seeds(10_000, 11)


def _tune(tmp_path: Path, params: str) -> subprocess.CompletedProcess[str]:
    spec = tmp_path / "search.yaml"
    spec.write_text(f"name: search\nbase: {REPO / 'experiments' / 'm1-qlearning.yaml'}\nparams:\n{params}"
                    "seeds: 1\nset:\n  budget.episodes: 5\n", encoding="utf-8")
    return subprocess.run([sys.executable, "-m", "harness", "tune", str(spec), "--trials", "2", "--out",
                           str(tmp_path / "out")], capture_output=True, text=True, timeout=120, cwd=tmp_path)


def test_a_search_in_which_every_trial_failed_exits_non_zero(tmp_path):
    """Each value is valid alone, together exploration.final > exploration.initial: every trial fails. It used to
    print "2 fail; none complete" and exit 0."""
    done = _tune(tmp_path, "  exploration.initial: {low: 0.1, high: 0.2}\n  exploration.final: {low: 0.3, high: 0.4}\n")
    assert done.returncode == 1, done.stderr[-1500:]
    assert "error: " in done.stderr and "no trial completed (every one failed" in done.stderr
    assert (tmp_path / "out" / "tune.csv").exists()


def test_a_search_range_outside_its_keys_bounds_is_refused_before_any_trial(tmp_path):
    """qlearning.alpha must be in (0, 1]: a range up to 2 used to fail every trial it sampled there, each with a
    traceback, and exit 0."""
    done = _tune(tmp_path, "  qlearning.alpha: {low: 0.5, high: 2.0}\n")
    assert done.returncode == 2
    assert done.stderr.strip() == (f"error: {tmp_path / 'search.yaml'}: params.qlearning.alpha: Input should be "
                                   "less than or equal to 1")
    assert not (tmp_path / "out").exists()


# --- output folders -------------------------------------------------------------------------------------------


def _sweep(spec: Path, out: Path, *args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "harness", "sweep", str(spec), "--out", str(out), *args],
                          capture_output=True, text=True, timeout=120, cwd=out.parent)


@pytest.mark.parametrize("command", ["sweep", "tune"])
def test_a_non_empty_out_folder_that_holds_no_sweep_is_refused_and_left_alone(tmp_path, command):
    """``--out`` pointing at a user's folder (or a symlink into /etc) used to be written into, its report.md,
    cells.yaml, best.yaml or tune.csv overwritten. Now: one line, exit 2, the folder as it was."""
    out = tmp_path / "mine"
    out.mkdir()
    (out / "report.md").write_text("my notes\n", encoding="utf-8")
    if command == "sweep":
        done = _sweep(write_spec(tmp_path, "folder"), out)
    else:
        done = subprocess.run([sys.executable, "-m", "harness", "tune", str(TUNE_SPEC), "--trials", "1", "--out",
                               str(out)], capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert done.returncode == 2, done.stderr[-1500:]
    marker = "sweep.json" if command == "sweep" else "tune.json"
    assert done.stderr.strip() == (f"error: --out: {out} is not empty and holds no {marker}: choose a new or "
                                   "empty folder (nothing was written into it).")
    assert sorted(p.name for p in out.iterdir()) == ["report.md"]
    assert (out / "report.md").read_text(encoding="utf-8") == "my notes\n"


def test_a_second_spec_on_a_sweep_folder_is_refused_naming_the_spec_the_folder_holds(tmp_path):
    out = tmp_path / "out"
    first = write_spec(tmp_path, "first")
    done = _sweep(first, out, "--seeds", "1", "--set", "budget.episodes=2")
    assert done.returncode == 0, done.stderr[-1500:]
    before = (out / CELLS_FILE).read_bytes()
    second = _sweep(write_spec(tmp_path, "second"), out, "--seeds", "1", "--set", "budget.episodes=2")
    assert second.returncode == 2
    assert second.stderr.strip() == (f"error: --out: {out} holds the results of 'first' (sweep.json), not of "
                                     "'second': choose another folder.")
    assert (out / CELLS_FILE).read_bytes() == before
    again = _sweep(first, out, "--seeds", "1", "--set", "budget.episodes=2")  # the same sweep resumes
    assert again.returncode == 0, again.stderr[-1500:]


def _fill(disk: Path) -> Path:
    """Fill a filesystem to its last byte with one file; return that file (delete it to free the space)."""
    filler = disk / "filler"
    handle = filler.open("wb", buffering=0)
    try:
        while handle.write(b"\0" * 4096):
            pass
    except OSError:
        pass
    finally:
        handle.close()
    return filler


def test_a_full_disk_while_writing_config_yaml_leaves_no_empty_file_and_the_rerun_succeeds(small_disk: Path):
    """ENOSPC on a run's config.yaml used to leave it at 0 bytes, and every later resume refused the folder
    ("holds run files without a valid config.yaml"). Every run file is written whole or not at all now, and a
    folder that a run left incomplete (no summary.json) is re-run."""
    from harness.run.train import train

    out = small_disk / "run"
    out.mkdir()
    filler = _fill(small_disk)
    config = REPO / "experiments" / "m1-qlearning.yaml"
    with pytest.raises(OSError, match="No space left"):
        train(config, out=out, overrides={"budget.episodes": 3}, progress=False)
    assert sorted(p.name for p in out.iterdir()) in ([], ["tb"])  # no config.yaml of 0 bytes, no .tmp
    filler.unlink()
    result = train(config, out=out, overrides={"budget.episodes": 3}, progress=False)
    assert result.summary["episodes"] == 3
    assert (out / "config.yaml").stat().st_size > 0 and (out / "summary.json").is_file()


def test_an_incomplete_run_folder_is_re_run_but_a_finished_run_with_a_damaged_config_is_refused(tmp_path: Path):
    from harness.run.train import train

    config, out = REPO / "experiments" / "m1-qlearning.yaml", tmp_path / "run"
    train(config, out=out, overrides={"budget.episodes": 2}, progress=False)
    (out / "config.yaml").write_text("", encoding="utf-8")  # a finished run's config, damaged afterwards
    with pytest.raises(ConfigError, match=r"holds run files without a valid config\.yaml"):
        train(config, out=out, overrides={"budget.episodes": 2}, progress=False)
    (out / "summary.json").unlink()  # the run never finished: its folder is the resume's to re-run
    (out / "config.yaml.tmp").write_text("name: half", encoding="utf-8")
    assert train(config, out=out, overrides={"budget.episodes": 2}, progress=False).summary["episodes"] == 2
    assert not (out / "config.yaml.tmp").exists()


@pytest.mark.parametrize(("name", "damage", "problem"), [
    ("summary.json", '{"episodes": 2, "final_gre', "is damaged: not valid JSON at line 1"),
    ("summary.json", "[1, 2]", "is damaged: not a JSON object"),
    ("config.yaml", "name: [unclosed", ""),
    ("config.yaml", "\udcff", ""),
])
def test_harness_report_on_a_run_with_a_damaged_file_is_one_line_naming_it(tmp_path, capsys, name, damage, problem):
    from harness.cli import main
    from harness.run.train import train

    out = tmp_path / "run"
    train(REPO / "experiments" / "m1-qlearning.yaml", out=out, overrides={"budget.episodes": 2}, progress=False)
    (out / name).write_bytes(damage.encode("utf-8", "surrogateescape"))
    assert main(["report", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"error: {out / name}:") and problem in err[0], err
    assert not (out / "report.md").exists()


def _one_error_line(done: subprocess.CompletedProcess[str]) -> str:
    assert done.returncode == 1, done.stderr[-2000:]
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in done.stderr, done.stderr[-2000:]
    return lines[0]


@pytest.mark.parametrize("command", ["train", "sweep", "tune"])
def test_an_out_folder_on_a_read_only_filesystem_is_one_line_naming_it(tmp_path, read_only_disk, command):
    source = {"train": REPO / "experiments" / "m1-qlearning.yaml", "sweep": write_spec(tmp_path, "ro"),
              "tune": TUNE_SPEC}[command]
    extra = ["--trials", "1"] if command == "tune" else []
    out = read_only_disk / "out"
    done = subprocess.run([sys.executable, "-m", "harness", command, str(source), "--out", str(out), *extra],
                          capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert _one_error_line(done) == f"error: {out}: Read-only file system (the filesystem is read-only; choose " \
        "another --out)."


def test_an_out_path_over_the_name_limit_is_one_line_naming_it(tmp_path):
    out = tmp_path / ("x" * 300)
    done = subprocess.run([sys.executable, "-m", "harness", "train", str(REPO / "experiments" / "m1-qlearning.yaml"),
                           "--out", str(out)], capture_output=True, text=True, timeout=120, cwd=tmp_path)
    line = _one_error_line(done)
    assert line.startswith(f"error: {out}: File name too long (a name in the path is longer than"), line


def test_two_tune_processes_on_one_study_seed_their_samplers_apart():
    """Two ``harness tune`` processes on one PostgreSQL study used the same TPE seed (the study's trial count
    and the worker's index): 7 trials at 4 distinct points. The host and the process id seed it too now."""
    from harness.sweep.tune_trials import sampler_seed

    seeds = {sampler_seed(0, 0, host, pid) for host in ("node-a", "node-b") for pid in (4242, 4243)}
    assert len(seeds) == 4  # two processes on a host, two hosts: four samplers
    assert sampler_seed(0, 0, "node-a", 4242) == sampler_seed(0, 0, "node-a", 4242)  # a function of its inputs
    assert len({sampler_seed(0, started, "node-a", 4242) for started in range(8)}) == 8  # one process's workers
    assert sampler_seed(0, 0) != sampler_seed(0, 0, pid=os.getpid() + 1)  # defaults: this host and process


# --- damaged journals, reports of a sweep as it ran ------------------------------------------------------------


@pytest.fixture(scope="module")
def finished_sweep(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A finished tiny Q-learning sweep (3 cells x 3 seeds on ``S..G``); tests copy it before changing it."""
    from sweep_helpers import run_sweep_cli, write_converging_spec

    folder = tmp_path_factory.mktemp("finished")
    out = folder / "sweep"
    done = run_sweep_cli(write_converging_spec(folder, "done"), out, "--workers", "2")
    assert done.returncode == 0, done.stderr[-2000:]
    return out


def _copy(sweep: Path, tmp_path: Path) -> Path:
    import shutil

    copy = tmp_path / "copy"
    shutil.copytree(sweep, copy)
    return copy


def _journal(sweep: Path) -> list[bytes]:
    return (sweep / "study.journal").read_bytes().splitlines(keepends=True)


def _report(*args: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "harness", "report", *args], capture_output=True, text=True,
                          timeout=180, cwd=cwd)


def test_a_damaged_record_in_the_middle_of_the_journal_is_an_error_naming_its_line(finished_sweep, tmp_path):
    """Only a torn tail is set aside; a record that does not parse in the middle used to be dropped too, which
    shifts every later trial id (results on the wrong (cell, seed), exit 0)."""
    from sweep_helpers import run_sweep_cli

    sweep = _copy(finished_sweep, tmp_path)
    lines = _journal(sweep)
    lines[4] = lines[4][: len(lines[4]) // 2] + b"\n"  # line 5 cut in half, whole lines after it
    (sweep / "study.journal").write_bytes(b"".join(lines))
    before = (sweep / "study.journal").read_bytes()
    spec = Path(__import__("json").loads((sweep / "sweep.json").read_text())["spec"])
    for done in (run_sweep_cli(spec, sweep, "--workers", "1"), _report(str(sweep), cwd=tmp_path)):
        assert done.returncode == 2, done.stderr[-2000:]
        lines_out = done.stderr.strip().splitlines()
        assert len(lines_out) == 1, done.stderr[-2000:]
        assert lines_out[0].startswith(f"error: {sweep / 'study.journal'}: line 5: is damaged"), lines_out
    assert (sweep / "study.journal").read_bytes() == before  # left as it was, for the user to restore


def test_a_result_hung_on_another_pairs_trial_does_not_count(finished_sweep, tmp_path):
    """A damaged record that still parses (one digit of a trial's seed changed) hung the run of (0, 0) on the
    pair (0, 1), ahead of (0, 1)'s own run, with exit 0. Every result is checked against its trial's (cell, seed)
    now: the damaged trial does not count, (0, 1) has its own run and (0, 0) counts as not run."""
    from harness.sweep import SweepRun, collect
    from harness.sweep.sweep_folder import read_sweep

    sweep = _copy(finished_sweep, tmp_path)
    text = (sweep / "study.journal").read_text(encoding="utf-8")
    assert text.count('"user_attrs":{"cell":0,"seed":0}') == 1
    (sweep / "study.journal").write_text(text.replace('"user_attrs":{"cell":0,"seed":0}',
                                                      '"user_attrs":{"cell":0,"seed":1}'), encoding="utf-8")
    summaries, _ = collect(SweepRun.from_folder(sweep), read_sweep(sweep), read_only=True)
    assert sorted(summaries) == [(cell, seed) for cell in range(3) for seed in range(3)][1:]
    assert all(summary["seed"] == seed for (_, seed), summary in summaries.items())
    done = _report(str(sweep), cwd=tmp_path)
    assert done.returncode == 0, done.stderr[-2000:]
    assert "(8/9 runs complete)" in (sweep / "report.md").read_text(encoding="utf-8")


def test_report_reads_the_sweep_as_it_ran_after_its_spec_was_edited_or_moved(finished_sweep, tmp_path):
    import json

    sweep = _copy(finished_sweep, tmp_path)
    spec = Path(json.loads((sweep / "sweep.json").read_text())["spec"])
    expected = (finished_sweep / "trend_table.csv").read_text(encoding="utf-8")
    text = spec.read_text(encoding="utf-8")
    try:
        spec.write_text(text.replace("[40, 20, 2]", "[7, 8]"), encoding="utf-8")  # edited: other cells
        done = _report(str(sweep), cwd=tmp_path)
        assert done.returncode == 0, done.stderr[-2000:]
        assert (sweep / "trend_table.csv").read_text(encoding="utf-8") == expected
        spec.unlink()  # moved away
        assert _report(str(sweep), cwd=tmp_path).returncode == 0
        assert (sweep / "trend_table.csv").read_text(encoding="utf-8") == expected
    finally:
        spec.write_text(text, encoding="utf-8")


def test_report_of_a_sweep_folder_on_a_read_only_disk_writes_into_out(finished_sweep, tmp_path, read_only_disk):
    """``harness report`` took the journal's lock to read (a lock file on a read-only disk): it only reads now,
    and ``--out`` puts the report, tables and figures elsewhere."""
    import shutil

    subprocess.run(["mount", "-o", "remount,rw,size=16m", str(read_only_disk)], check=True)
    shutil.copytree(finished_sweep, read_only_disk / "sweep")
    subprocess.run(["mount", "-o", "remount,ro", str(read_only_disk)], check=True)
    out = tmp_path / "report"
    done = _report(str(read_only_disk / "sweep"), "--out", str(out), cwd=tmp_path)
    assert done.returncode == 0, done.stderr[-2000:]
    assert done.stdout.strip() == f"report: {out / 'report.md'}"
    assert (out / "trend_table.csv").read_text() == (finished_sweep / "trend_table.csv").read_text()
    assert {p.name for p in out.iterdir()} >= {"report.md", "trend_table.md", "convergence_km.png"}


def test_resuming_with_an_edited_spec_names_the_journal_not_storage(finished_sweep, tmp_path):
    """The refusal of an edited spec on resume said ``--storage`` when no storage was given."""
    from sweep_helpers import run_sweep_cli

    sweep = _copy(finished_sweep, tmp_path)
    spec = tmp_path / "done.yaml"
    spec.write_text(Path(__import__("json").loads((sweep / "sweep.json").read_text())["spec"]).read_text()
                    .replace("[40, 20, 2]", "[40, 20, 3]"), encoding="utf-8")
    done = run_sweep_cli(spec, sweep, "--workers", "1")
    assert done.returncode == 2, done.stderr[-2000:]
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and "--storage" not in lines[0], lines
    assert lines[0].startswith(f"error: {sweep / 'study.journal'}: done: the study of this name holds a different "
                               "sweep"), lines
    assert "run it into a new --out, or restore the spec" in lines[0]


def test_a_sweep_whose_every_run_fails_says_why_in_one_line_each_and_exits_non_zero(finished_sweep, tmp_path):
    """Every run of this invocation fails (a file where its run folder goes): each failure was a traceback (and
    told to pass --overwrite, which harness sweep does not have); one line each now, naming the folder."""
    import json

    from sweep_helpers import run_sweep_cli

    sweep = _copy(finished_sweep, tmp_path)
    for cell in range(3):
        (sweep / f"cell-{cell}" / "seed-3").write_text("in the way", encoding="utf-8")
    spec = Path(json.loads((sweep / "sweep.json").read_text())["spec"])
    done = run_sweep_cli(spec, sweep, "--workers", "1", "--seeds", "4")
    assert done.returncode == 1, done.stderr[-2000:]
    assert "Traceback" not in done.stderr and "--overwrite" not in done.stderr, done.stderr[-2000:]
    assert done.stderr.strip().splitlines() == [
        f"error: run cell {cell} seed 3 failed: {sweep / f'cell-{cell}' / 'seed-3'} is not a folder. Move it away, "
        "then resume." for cell in range(3)]
    assert f"{sweep}: 9 runs complete, 3 failed;" in done.stdout


# --- workers that stop without dying --------------------------------------------------------------------------


def _running_pid(out: Path, name: str, timeout: float = 120) -> int:
    """The pid of the worker of the first RUNNING trial that recorded it."""
    import time

    from optuna.trial import TrialState
    from sweep_helpers import journal_trials

    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if (out / "study.journal").exists():
            for trial in journal_trials(out, name):
                if trial.state == TrialState.RUNNING and "pid" in trial.user_attrs:
                    return int(trial.user_attrs["pid"])
        time.sleep(0.2)
    raise AssertionError("no trial ran")


@pytest.mark.parametrize("engine", ["sb3", "batched"])
def test_a_worker_frozen_by_sigstop_is_killed_after_the_grace_and_its_run_done_again(tmp_path, engine):
    """A worker stopped by SIGSTOP hung the sweep forever with no message: it is not dead, so no exit came. Its
    parent sees it stop beating, kills it after the grace, fails its trial(s: a batched worker's runs in flight)
    and runs the (cell, seed) pairs again."""
    import signal

    from optuna.trial import TrialState
    from sweep_helpers import all_pairs, complete_pairs, engine_args, journal_trials, summary_line, sweep_command

    spec, out = write_spec(tmp_path, "frozen"), tmp_path / "out"
    env = {**os.environ, "GRIDNAV_HEARTBEAT_SECONDS": "1", "GRIDNAV_HEARTBEAT_GRACE_SECONDS": "4"}
    args = ("--workers", "1", "--set", "budget.episodes=6", *engine_args(engine))
    proc = subprocess.Popen(sweep_command(spec, out, *args), env=env,
                            cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    victim = _running_pid(out, "frozen")
    os.kill(victim, signal.SIGSTOP)
    try:
        stdout, stderr = proc.communicate(timeout=300)
    finally:
        with __import__("contextlib").suppress(ProcessLookupError):
            os.kill(victim, signal.SIGKILL)
    assert proc.returncode == 0, stderr[-2000:]
    assert f"warning: sweep worker {victim} made no progress for 4 s (stopped?); killing it" in stderr
    assert f"warning: sweep worker {victim} was killed by SIGKILL" in stderr
    assert summary_line(stdout, out).startswith(f"{out}: 4 runs complete, 0 failed;")
    trials = journal_trials(out, "frozen")
    assert complete_pairs(trials) == all_pairs(cells=2, seeds=2)
    died = [t for t in trials if "died" in t.user_attrs]
    in_flight = [t for t in trials if t.user_attrs.get("pid") == victim and t.state != TrialState.COMPLETE]
    assert died and len(died) == len(in_flight) == (1 if engine == "sb3" else len(died))
    assert {t.user_attrs["died"] for t in died} == {f"its worker (pid {victim}) was killed by SIGKILL"}


def test_a_stopped_process_group_whose_parent_is_killed_leaves_no_worker_holding_its_trial(tmp_path):
    """Ctrl-Z stops the whole process group; killing the sweep then leaves its stopped workers as orphans (the
    SIGTERM of PR_SET_PDEATHSIG waits for SIGCONT), holding their trials RUNNING: the resume hung. The resume
    now tells an orphan from a worker (its parent is not the sweep that claimed the trial), kills it and runs
    its (cell, seed) again."""
    import signal
    import time

    from optuna.trial import TrialState
    from sweep_helpers import all_pairs, complete_pairs, journal_trials, run_sweep_cli, sweep_command

    spec, out = write_spec(tmp_path, "ctrlz"), tmp_path / "out"
    args = ("--workers", "2", "--set", "budget.episodes=6")
    proc = subprocess.Popen(sweep_command(spec, out, *args), cwd=tmp_path, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL, start_new_session=True)
    deadline, workers = time.monotonic() + 120, []
    while time.monotonic() < deadline and len(workers) < 2:
        if (out / "study.journal").exists():
            workers = [int(t.user_attrs["pid"]) for t in journal_trials(out, "ctrlz")
                       if t.state == TrialState.RUNNING and "pid" in t.user_attrs]
        time.sleep(0.2)
    assert len(workers) == 2, "two runs never ran together"
    os.killpg(proc.pid, signal.SIGSTOP)  # Ctrl-Z
    proc.kill()
    proc.wait(timeout=30)
    try:
        resumed = run_sweep_cli(spec, out, *args, timeout=300)
        assert resumed.returncode == 0, resumed.stderr[-2000:]
        assert complete_pairs(journal_trials(out, "ctrlz")) == all_pairs(cells=2, seeds=2)
        for pid in workers:  # killed by the resume, not left stopped: gone, or a zombie waiting for its reaper
            assert process_state(pid) in (None, "Z"), (pid, process_state(pid))
    finally:
        for pid in workers:
            with __import__("contextlib").suppress(ProcessLookupError):
                os.kill(pid, signal.SIGKILL)


def test_too_few_file_descriptors_is_one_line_naming_the_limit(tmp_path: Path) -> None:
    """``ulimit -n 11``: the sweep cannot open its worker pipes and journal; one line says which limit to raise
    (at 16 a two-cell sweep runs: 16 is enough)."""
    import resource

    def few_files() -> None:
        resource.setrlimit(resource.RLIMIT_NOFILE, (11, 11))

    spec = write_spec(tmp_path, "fds")
    done = subprocess.run([sys.executable, "-m", "harness", "sweep", str(spec), "--out", str(tmp_path / "out"),
                           "--seeds", "1", "--set", "budget.episodes=3"], cwd=tmp_path, capture_output=True,
                          text=True, timeout=120, preexec_fn=few_files)
    assert done.returncode == 1, done.stderr
    assert "Traceback" not in done.stderr
    assert done.stderr.strip().splitlines() == [
        "error: harness sweep: Too many open files (too many open files; raise the limit (ulimit -n) and run the "
        "same command again)."], done.stderr


def process_state(pid: int) -> str | None:
    """The state letter of process ``pid`` from ``/proc`` (``T`` stopped, ``Z`` zombie ...), or None when no such
    process is left."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (FileNotFoundError, ProcessLookupError):
        return None
