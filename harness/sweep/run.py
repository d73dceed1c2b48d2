"""Running a sweep: local worker processes around one Optuna study, and resuming one that was interrupted.

The parent process starts the workers and watches them. A worker that dies (killed, crashed) is noticed at once
through its process sentinel: its trial is failed and its (cell, seed) runs again in a new worker, at most
`RESTARTS_PER_WORKER` times per worker slot. SIGINT and SIGTERM stop every worker within `STOP_SECONDS`: each
marks its trial FAIL (``interrupted``), and the sweep ends with `Interrupted`.
"""

from __future__ import annotations

import contextlib
import ctypes
import datetime
import json
import multiprocessing
import multiprocessing.connection
import os
import shlex
import signal
import sys
import time
import traceback
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml
from optuna.trial import FrozenTrial, TrialState

from harness.errors import ConfigError
from harness.progress import progress_bar
from harness.sweep import study as st
from harness.sweep.folder import CELLS_FILE, SWEEP_FILE, read_meta, seed_dir
from harness.sweep.spec import Sweep, load_sweep

#: Seconds a worker with nothing to claim waits before looking again (for retries of dead workers' trials).
POLL_SECONDS = 0.5
#: Seconds the workers get to stop after SIGINT/SIGTERM before they are killed.
STOP_SECONDS = 10
#: New workers started per worker slot after deaths, per invocation; beyond that the sweep ends unfinished.
RESTARTS_PER_WORKER = 2
#: Exit codes by which a worker tells the parent why it ended (besides 0 and 128 + signal).
EXIT_STORAGE = 75  # EX_TEMPFAIL: the storage did not answer within the retry bound
EXIT_DISK_FULL = 74  # EX_IOERR


class Interrupted(KeyboardInterrupt):
    """SIGINT or SIGTERM reached the sweep: ``signum``; the process exits with 128 + signum."""

    def __init__(self, signum: int) -> None:
        super().__init__(signal.Signals(signum).name)
        self.signum = signum

    @property
    def exit_code(self) -> int:
        return 128 + self.signum


@dataclass(frozen=True)
class SweepRun:
    """Where a sweep lives and how to reach its study: what every worker process needs."""

    spec_path: str
    overrides: dict[str, Any]
    sweep_dir: str
    storage_url: str | None
    seeds: int

    @classmethod
    def from_folder(cls, sweep_dir: str | Path) -> SweepRun:
        """The sweep that ``sweep_dir`` holds, from the ``sweep.json`` its last invocation wrote (a masked
        password there is read by the driver from ``PGPASSWORD`` or ``~/.pgpass``)."""
        meta = read_meta(sweep_dir)
        return cls(meta["spec"], meta["overrides"], str(sweep_dir), st.url_to_open(meta["storage"]), meta["seeds"])

    def load(self) -> Sweep:
        return load_sweep(self.spec_path, self.overrides)

    def targets(self, sweep: Sweep) -> list[st.Pair]:
        return [(cell.index, seed) for cell in sweep.cells for seed in range(self.seeds)]

    def open(self, sweep: Sweep, *, wait_for_server: bool = False) -> st.SweepStudy:
        return st.SweepStudy.open(self.storage_url, Path(self.sweep_dir), sweep.spec.name, sweep.fingerprint(),
                                  wait_for_server=wait_for_server)

    def resume_command(self) -> str:
        """The command that resumes this sweep (the storage URL with its password masked)."""
        words = ["harness", "sweep", self.spec_path, "--out", self.sweep_dir, "--seeds", str(self.seeds)]
        if self.storage_url is not None:
            words += ["--storage", st.mask_url(self.storage_url)]
        for key, value in self.overrides.items():
            words += ["--set", f"{key}={json.dumps(value) if not isinstance(value, str) else value}"]
        return shlex.join(words)


def space_of(sweep: Sweep) -> dict[str, Any]:
    """The sweep's search space as Optuna distributions (one categorical per swept key)."""
    return st.search_space([cell.values for cell in sweep.cells])


def objective_value(summary: dict[str, Any], episode_budget: int | None) -> float:
    """The trial's value: the convergence episode, or twice the episodes budget when the run never converged."""
    if summary["convergence_episode"] is not None:
        return float(summary["convergence_episode"])
    return 2.0 * float(episode_budget or summary["episodes"])


# --- a worker -------------------------------------------------------------------------------------------------

@dataclass
class _Stop:
    """The signal that asked this process to stop (None while none came)."""

    signum: int | None = None


_stop = _Stop()


def _on_stop_signal(signum: int, _frame: Any) -> None:
    # The first SIGINT/SIGTERM stops the process where it is (training stops at the end of its step); a second
    # one (Ctrl-C reaches the workers directly and through the parent) must not break the clean-up.
    if _stop.signum is None:
        _stop.signum = signum
        raise Interrupted(signum)


def install_stop_handlers() -> dict[int, Any]:
    return {sig: signal.signal(sig, _on_stop_signal) for sig in (signal.SIGINT, signal.SIGTERM)}


def die_with_parent() -> None:
    """Ask Linux to send this worker SIGTERM when its parent dies (kill -9 of the sweep), so none is orphaned."""
    with contextlib.suppress(OSError, AttributeError):
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG


def run_trial(run: SweepRun, sweep: Sweep, study: st.SweepStudy, claim: st.Claim) -> None:
    """Train the claim's (cell, seed) into ``cell-<i>/seed-<s>/`` and store its results on the trial."""
    from harness.train import train

    cell = sweep.cells[claim.cell]
    out = seed_dir(run.sweep_dir, claim.cell, claim.seed)
    with study.heartbeat(claim):
        try:
            result = train(cell.config, seed=claim.seed, out=out, progress=False,
                           **sweep.outputs(run.sweep_dir, cell, claim.seed))
        except KeyboardInterrupt:  # harness.train.TrainingInterrupted included: the run folder holds what ran
            name = signal.Signals(_stop.signum).name if _stop.signum else "SIGINT"
            study.fail(claim, interrupted=f"stopped by {name} while training")
            raise
        except OSError as exc:
            if st._is_disk_full(exc):
                with contextlib.suppress(st.SweepError, OSError):
                    study.fail(claim, died="no space left on the device")
                raise st.DiskFullError(str(out), "no space left on the device while writing the run; free some "
                                       "space") from None
            _record_failure(study, claim, exc)
            return
        except Exception as exc:  # a crash of one run is recorded on its trial, not the end of the sweep
            _record_failure(study, claim, exc)
            return
    summary = dict(result.summary)
    summary.pop("versions", None)
    curves = {"steps": result.episodes["steps"].astype(int).tolist(),
              "success": result.episodes["success"].astype(int).tolist(),
              "greedy_success": result.episodes["greedy_success"].astype(int).tolist()}
    value = objective_value(summary, cell.config.budget.episodes)
    study.finish(claim, value, {"summary": summary, "curves": curves, "run_dir": str(out), "values": cell.values},
                 params=cell.values, distributions=space_of(sweep))


def _record_failure(study: st.SweepStudy, claim: st.Claim, exc: Exception) -> None:
    study.fail(claim, error=f"{exc.__class__.__name__}: {exc}")
    traceback.print_exc()


def work(run: SweepRun) -> None:
    """One worker: claim and run trials until every target pair is complete or failed."""
    import torch

    torch.set_num_threads(1)
    parent = os.getppid()
    sweep = run.load()
    study = run.open(sweep, wait_for_server=True)
    targets = run.targets(sweep)
    while os.getppid() == parent:  # an orphaned worker stops (where PR_SET_PDEATHSIG is not available)
        claim = study.claim()
        if claim is not None:
            run_trial(run, sweep, study, claim)
            continue
        if study.progress(targets).finished:
            return
        study.enqueue_missing(targets, retry_failed=False)
        time.sleep(POLL_SECONDS)


def _worker_main(run: SweepRun, report: multiprocessing.connection.Connection) -> None:
    die_with_parent()
    install_stop_handlers()
    try:
        work(run)
    except KeyboardInterrupt:
        sys.exit(128 + (_stop.signum or signal.SIGINT))
    except st.SweepError as exc:  # the parent prints the one line
        report.send((type(exc).__name__, exc.where, exc.problem))
        sys.exit(EXIT_DISK_FULL if isinstance(exc, st.DiskFullError) else EXIT_STORAGE)


# --- the parent -----------------------------------------------------------------------------------------------

def prepare(run: SweepRun, sweep: Sweep) -> st.SweepStudy:
    """Create or join the study, save the sweep's spec and effective cell configs, store the results kept while
    the storage was away, enqueue what is left to run."""
    sweep_dir = Path(run.sweep_dir)
    sweep_dir.mkdir(parents=True, exist_ok=True)
    study = run.open(sweep)
    meta = {"name": sweep.spec.name, "spec": str(Path(run.spec_path).resolve()), "storage": st.url_to_save(
        run.storage_url), "seeds": run.seeds, "overrides": run.overrides, "fingerprint": sweep.fingerprint()}
    write_file(sweep_dir / SWEEP_FILE, json.dumps(meta, indent=2) + "\n")
    cells = [{"cell": c.index, "values": c.values, "paper": c.paper, "config": c.config.model_dump(mode="json")}
             for c in sweep.cells]
    write_file(sweep_dir / CELLS_FILE, yaml.safe_dump(cells, sort_keys=False))
    targets = run.targets(sweep)
    study.store_pending(targets, space_of(sweep))
    study.enqueue_missing(targets, retry_failed=True)
    return study


def check_out_folder(folder: Path, marker: str, name: str, *, legacy: tuple[str, ...] = ()) -> None:
    """Refuse an output folder that is neither new, nor empty, nor this same sweep's or search's: a folder whose
    ``marker`` file (JSON) names ``name``. A folder without the marker but holding one of ``legacy`` (files that
    an older version wrote before it had markers) counts as the same. Anything else, a user's folder or one
    holding another spec's results, is a `ConfigError` before anything is written into it."""
    if not folder.exists():
        return
    if not folder.is_dir():
        raise ConfigError("--out", "", f"{folder} exists and is not a folder.")
    if not any(folder.iterdir()):
        return
    path = folder / marker
    if not path.exists():
        if any((folder / old).exists() for old in legacy):
            return
        raise ConfigError("--out", "", f"{folder} is not empty and holds no {marker}: choose a new or empty folder "
                          "(nothing was written into it).")
    try:
        held = json.loads(path.read_text(encoding="utf-8")).get("name")
    except (OSError, ValueError, AttributeError):
        raise ConfigError(str(path), "", "cannot be read as the JSON this harness writes; choose another "
                          "--out.") from None
    if held != name:
        raise ConfigError("--out", "", f"{folder} holds the results of {held!r} ({marker}), not of {name!r}: "
                          "choose another folder.")


def write_file(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` whole or not at all (through a temporary file and a rename); a full disk is
    `DiskFullError`."""
    tmp = path.with_name(f".{path.name}.tmp")
    try:
        tmp.write_text(text, encoding="utf-8")
        os.replace(tmp, path)
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        if st._is_disk_full(exc):
            raise st.DiskFullError(str(path), "no space left on the device; free some space") from None
        raise


@contextlib.contextmanager
def stop_signals() -> Iterator[None]:
    """While the block runs, SIGINT and SIGTERM raise `Interrupted` (once) in this process."""
    _stop.signum = None
    previous = install_stop_handlers()
    try:
        yield
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


@dataclass
class _Worker:
    process: Any
    start: str | None
    report: multiprocessing.connection.Connection


@dataclass
class _Pool:
    """The sweep's local worker processes."""

    run: SweepRun
    context: Any = field(default_factory=lambda: multiprocessing.get_context("spawn"))
    workers: dict[int, _Worker] = field(default_factory=dict)  # by sentinel

    def start(self) -> None:
        receive, send = self.context.Pipe(duplex=False)
        proc = self.context.Process(target=_worker_main, args=(self.run, send), daemon=False)
        proc.start()
        send.close()
        self.workers[proc.sentinel] = _Worker(proc, st.process_start(proc.pid), receive)

    def wait(self, timeout: float) -> list[_Worker]:
        """The workers that ended within ``timeout`` seconds, reaped."""
        ended = multiprocessing.connection.wait(list(self.workers), timeout=timeout)
        done = [self.workers.pop(sentinel) for sentinel in ended]
        for worker in done:
            worker.process.join()
        return done

    def stop(self) -> dict[int, str | None]:
        """SIGTERM every worker, SIGKILL those still alive after `STOP_SECONDS`; return the pids that ran
        (pid -> start time)."""
        pids = {w.process.pid: w.start for w in self.workers.values()}
        for worker in self.workers.values():
            with contextlib.suppress(ProcessLookupError):
                os.kill(worker.process.pid, signal.SIGTERM)
        deadline = time.monotonic() + STOP_SECONDS
        while self.workers and time.monotonic() < deadline:
            for worker in self.wait(min(0.2, max(0.0, deadline - time.monotonic()))):
                worker.report.close()
        for worker in self.workers.values():
            worker.process.kill()
            worker.process.join()
            worker.report.close()
        self.workers.clear()
        return pids


def describe_exit(code: int | None) -> str:
    if code is not None and code < 0:
        return f"was killed by {signal.Signals(-code).name}"
    return f"exited with code {code}"


def _fault_of(worker: _Worker) -> st.SweepError | None:
    if worker.process.exitcode not in (EXIT_STORAGE, EXIT_DISK_FULL):
        return None
    with contextlib.suppress(EOFError, OSError):
        if worker.report.poll():
            kind, where, problem = worker.report.recv()
            return (st.DiskFullError if kind == "DiskFullError" else st.StorageUnavailableError)(where, problem)
    return None


def execute(run: SweepRun, workers: int, show_progress: bool | None = None,
            sweep: Sweep | None = None) -> st.Progress:
    """Run the sweep with ``workers`` local worker processes until every (cell, seed) is complete or failed, or
    the workers died more often than `RESTARTS_PER_WORKER` allows."""
    sweep = sweep or run.load()
    study = prepare(run, sweep)
    targets = run.targets(sweep)
    bar = progress_bar(show_progress, total=len(targets), desc="sweep", unit="run")
    log = RunLog(sweep, targets, study.trials()) if not sys.stdout.isatty() else None
    pool = _Pool(run)
    restarts = RESTARTS_PER_WORKER * workers
    try:
        for _ in range(workers):
            pool.start()
        while pool.workers:
            trials = study.trials()
            _update(bar, st.progress_of(trials, targets))
            if log is not None:
                log.report(trials)
            for worker in pool.wait(POLL_SECONDS):
                try:
                    restarts -= _handle_exit(study, pool, worker, targets, restarts)
                finally:
                    worker.report.close()
        if log is not None:
            log.report(study.trials())
    except BaseException:
        pids = pool.stop()
        if _stop.signum is not None:
            name = signal.Signals(_stop.signum).name
            with contextlib.suppress(st.SweepError):
                study.fail_workers(pids, {"interrupted": f"stopped by {name}"})
        raise
    finally:
        if bar is not None:
            bar.close()
    return study.progress(targets)


def _handle_exit(study: st.SweepStudy, pool: _Pool, worker: _Worker, targets: list[st.Pair],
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
    study.enqueue_missing(targets, retry_failed=False)
    pool.start()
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
            episode = attrs.get("summary", {}).get("convergence_episode")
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
            # Runs left after this one, counting those reported after it in this batch as not yet finished.
            print(f"run cell {cell.index} ({cell.title}) seed {seed}: {self._outcome(trial)}, {seconds:.1f} s; "
                  f"{unfinished + len(fresh) - 1 - i} runs left", flush=True)


def _update(bar: Any, now: st.Progress) -> None:
    if bar is not None:
        bar.n = now.complete + now.failed
        bar.set_postfix(failed=now.failed, refresh=False)
        bar.refresh()
