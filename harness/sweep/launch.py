"""Running a sweep: local worker processes around one Optuna study, and resuming one that was interrupted.

The parent process starts the workers and watches them. A worker that dies (killed, crashed) is noticed at once
through its process sentinel: its trial is failed and its (cell, seed) runs again in a new worker, at most
`RESTARTS_PER_WORKER` times per worker slot. SIGINT and SIGTERM stop every worker within
`harness.sweep.workers.STOP_SECONDS`: each marks its trial FAIL (``interrupted``), and the sweep ends with
`harness.sweep.workers.Interrupted`.
"""

from __future__ import annotations

import contextlib
import datetime
import multiprocessing.connection
import signal
import sys
from pathlib import Path
from typing import Any

import yaml
from optuna.trial import FrozenTrial, TrialState

from harness.core.progress import progress_bar
from harness.sweep import study as st
from harness.sweep.attrs import trial_summary
from harness.sweep.out_folder import write_file
from harness.sweep.spec import Sweep
from harness.sweep.storage import DiskFullError, StorageUnavailableError, SweepError
from harness.sweep.sweep_folder import CELLS_FILE
from harness.sweep.trial import objective_value, space_of
from harness.sweep.worker_loop import plan, work
from harness.sweep.workers import SweepRun, Worker, Workers, describe_exit, stop_signum, worker_process

__all__ = ["execute", "objective_value", "prepare", "space_of", "work"]

#: Seconds between two looks of the parent at its workers and the study.
POLL_SECONDS = 0.5
#: New workers started per worker slot after deaths, per invocation; beyond that the sweep ends unfinished.
RESTARTS_PER_WORKER = 2
#: Exit codes by which a worker tells the parent why it ended (besides 0 and 128 + signal).
EXIT_STORAGE = 75  # EX_TEMPFAIL: the storage did not answer within the retry bound
EXIT_DISK_FULL = 74  # EX_IOERR


# --- a worker ---------------------------------------------------------------------------------------------------

def _worker_main(run: SweepRun, sweep: Sweep, report: multiprocessing.connection.Connection) -> None:
    with worker_process():
        try:
            work(run, sweep)
        except SweepError as exc:  # the parent prints the one line
            report.send((type(exc).__name__, exc.where, exc.problem))
            sys.exit(EXIT_DISK_FULL if isinstance(exc, DiskFullError) else EXIT_STORAGE)


# --- the parent -----------------------------------------------------------------------------------------------

def prepare(run: SweepRun, sweep: Sweep) -> st.SweepStudy:
    """Create or join the study, save the sweep's spec and effective cell configs, store the results kept while
    the storage was away, enqueue what is left to run."""
    sweep_dir = Path(run.sweep_dir)
    sweep_dir.mkdir(parents=True, exist_ok=True)
    study = run.open(sweep)
    run.save(sweep)
    cells = [{"cell": c.index, "values": c.values, "paper": c.paper, "label": c.label,
              "config": c.config.model_dump(mode="json")} for c in sweep.cells]
    write_file(sweep_dir / CELLS_FILE, yaml.safe_dump(cells, sort_keys=False))
    targets = run.targets(sweep)
    study.store_pending(targets, space_of(sweep))
    study.enqueue_missing(targets, retry_failed=True)
    return study


def _start_worker(pool: Workers, run: SweepRun, sweep: Sweep) -> None:
    """Start a sweep worker, with a pipe on which it reports the `SweepError` that ends it."""
    receive, send = pool.context.Pipe(duplex=False)
    pool.start(_worker_main, run, sweep, send, report=receive)
    send.close()


def _fault_of(worker: Worker) -> SweepError | None:
    if worker.process.exitcode not in (EXIT_STORAGE, EXIT_DISK_FULL) or worker.report is None:
        return None
    with contextlib.suppress(EOFError, OSError):
        if worker.report.poll():
            kind, where, problem = worker.report.recv()
            error = DiskFullError if kind == "DiskFullError" else StorageUnavailableError
            return error(where, problem)
    return None


def execute(run: SweepRun, workers: int, show_progress: bool | None = None,
            sweep: Sweep | None = None) -> st.Progress:
    """Run the sweep with ``workers`` local worker processes until every (cell, seed) is complete or failed, or
    the workers died more often than `RESTARTS_PER_WORKER` allows."""
    sweep = sweep or run.load()  # loaded once, here: the workers are handed it
    study = prepare(run, sweep)
    run = plan(run, sweep, workers)  # the workers' runs at once; the parent's run keeps the user's choice
    targets = run.targets(sweep)
    bar = progress_bar(show_progress, total=len(targets), desc="sweep", unit="run")
    log = RunLog(sweep, targets, study.trials()) if not sys.stdout.isatty() else None
    pool = Workers()
    restarts = RESTARTS_PER_WORKER * workers
    try:
        for _ in range(workers):
            _start_worker(pool, run, sweep)
        while pool.running:
            trials = study.trials()
            _update(bar, st.progress_of(trials, targets))
            if log is not None:
                log.report(trials)
            pool.kill_frozen(study.timing.grace_seconds, "sweep worker")  # its exit comes through wait()
            for worker in pool.wait(POLL_SECONDS):
                try:
                    restarts -= _handle_exit(study, pool, worker, run, sweep, restarts)
                finally:
                    worker.report.close()
        if log is not None:
            log.report(study.trials())
    except BaseException:
        pids = pool.stop()
        signum = stop_signum()
        if signum is not None:
            name = signal.Signals(signum).name
            with contextlib.suppress(SweepError):
                study.fail_workers(pids, {"interrupted": f"stopped by {name}"})
        raise
    finally:
        if bar is not None:
            bar.close()
    return study.progress(targets)


def _handle_exit(study: st.SweepStudy, pool: Workers, worker: Worker, run: SweepRun, sweep: Sweep,
                 restarts: int) -> int:
    """Deal with a worker that ended; return 1 if a new worker was started in its place."""
    code = worker.process.exitcode
    if code == 0:
        return 0
    fault = _fault_of(worker)
    if fault is not None:
        raise fault
    pid = worker.process.pid
    pairs = study.fail_workers({pid: worker.start}, {"died": f"its worker (pid {pid}) {describe_exit(code)}"})
    runs = ", ".join(f"cell {c} seed {s}" for c, s in pairs) or "no run"
    if restarts <= 0:
        print(f"warning: sweep worker {pid} {describe_exit(code)} ({runs} in flight); no restarts left",
              file=sys.stderr)
        return 0
    print(f"warning: sweep worker {pid} {describe_exit(code)} ({runs} in flight); starting a new worker",
          file=sys.stderr)
    study.enqueue_missing(run.targets(sweep), retry_failed=False)
    _start_worker(pool, run, sweep)
    return 1


class RunLog:
    """One line on stdout per run that finishes, for logs (stdout not a terminal): cell, seed, outcome, seconds,
    runs left. Trials that had finished before this invocation are not repeated."""

    def __init__(self, sweep: Sweep, targets: list[st.Pair], trials: list[FrozenTrial]) -> None:
        self.sweep, self.targets = sweep, targets
        self.seen = {t.number for t in trials if self._outcome(t) is not None}

    @staticmethod
    def _outcome(trial: FrozenTrial) -> str | None:
        attrs = trial.user_attrs
        if trial.state == TrialState.COMPLETE:
            episode = (trial_summary(attrs) or {}).get("convergence_episode")
            return f"converged at episode {episode}" if episode is not None else "no convergence"
        if trial.state == TrialState.FAIL:
            if "error" in attrs:
                return f"failed ({attrs['error'].splitlines()[0][:200]})"
            why = attrs.get("died") or attrs.get("interrupted")
            if why:
                return f"stopped ({why})"
        return None

    def report(self, trials: list[FrozenTrial]) -> None:
        wanted = set(self.targets)
        fresh = sorted((t for t in trials if t.number not in self.seen and st.pair_of(t) in wanted
                        and self._outcome(t) is not None),
                       key=lambda t: (t.datetime_complete or datetime.datetime.max, t.number))
        unfinished = st.progress_of(trials, self.targets).unfinished
        for i, trial in enumerate(fresh):
            self.seen.add(trial.number)
            cell_index, seed = st.pair_of(trial)
            cell = self.sweep.cells[cell_index]
            seconds = (trial.datetime_complete - trial.datetime_start).total_seconds() if (
                trial.datetime_complete and trial.datetime_start) else float("nan")
            # Runs left after this one: those unfinished now, and the pairs that runs reported after it in this
            # batch finish (a run stopped by a fault, a full disk or a dead worker, finishes none: its pair runs
            # again), so that the count never rises.
            after = {t.number for t in fresh[i + 1:]}
            later = {st.pair_of(t) for t in fresh[i + 1:] if self._finishes(t)} - {
                st.pair_of(t) for t in trials if t.number not in after and self._finishes(t)}
            print(f"run cell {cell.index} ({cell.title}) seed {seed}: {self._outcome(trial)}, {seconds:.1f} s; "
                  f"{unfinished + len(later)} runs left", flush=True)

    @staticmethod
    def _finishes(trial: FrozenTrial) -> bool:
        """Whether ``trial`` finished its pair (`harness.sweep.trial_state.statuses`): COMPLETE, or failed by its own
        run (``error``)."""
        return trial.state == TrialState.COMPLETE or (trial.state == TrialState.FAIL and "error" in trial.user_attrs)


def _update(bar: Any, now: st.Progress) -> None:
    if bar is not None:
        bar.n = now.complete + now.failed
        bar.set_postfix(failed=now.failed, refresh=False)
        bar.refresh()
