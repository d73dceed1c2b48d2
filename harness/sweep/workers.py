"""Worker processes of ``harness sweep`` and ``harness tune``: what a worker is handed, how it starts and stops.

Both commands run their trials in local worker processes started with the ``forkserver`` method (`worker_context`):
each is forked from a server process that was started fresh and imported torch, Stable-Baselines3 and the
harness once (`PRELOAD`), so a worker inherits no threads, locks or torch state from the parent, as with
``spawn``, without paying those imports again (about 4 s of CPU each on this project's 2-core machines). Where
``forkserver`` is not available, ``spawn``. The parent loads and validates the sweep spec once; every worker is
handed the loaded `Sweep` and the `SweepRun` (both pickled), never the spec's path to load again.

A worker dies with its sweep (a kill -9 of the sweep orphans none): Linux ``PR_SET_PDEATHSIG`` ends it with its
parent, and its beat thread sends it SIGTERM within `BEAT_SECONDS` of its sweep's end (`_beating`: the parent of a
worker is the fork server, which outlives the sweep while its workers run). SIGINT or
SIGTERM raise `Interrupted` once, in the parent (`stop_signals`) as in each worker (`worker_process`). The parent
then stops its workers: SIGTERM, and SIGKILL for those still alive `STOP_SECONDS` later (`Workers.stop`); the
workers record the signal that stopped the parent, not that SIGTERM (`stop_signum`).

Every worker beats its liveness to its parent each `BEAT_SECONDS`; one silent for the grace (never less than
`FROZEN_FLOOR_SECONDS`) is frozen and killed (`Workers.kill_frozen`). A worker says when its work is done, before
the interpreter's exit stops its beats, so that a slow exit is not taken for a frozen worker.
"""

from __future__ import annotations

import contextlib
import ctypes
import json
import multiprocessing
import multiprocessing.connection
import multiprocessing.context
import os
import shlex
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from multiprocessing.process import BaseProcess
from pathlib import Path
from typing import Any

from harness.sweep.out_folder import write_file
from harness.sweep.spec import Sweep, load_sweep
from harness.sweep.study import SweepStudy
from harness.sweep.sweep_folder import SWEEP_FILE, read_meta, storage_to_open
from harness.sweep.trial_state import Pair, process_start, set_sweep_process
from harness.sweep.urls import mask_url, url_to_save

#: Seconds the workers get to stop after SIGINT/SIGTERM before they are killed.
STOP_SECONDS = 10
#: The file of a sweep folder that records the invocation (`SweepRun.save`, read back by `SweepRun.from_folder`).


class Interrupted(KeyboardInterrupt):
    """SIGINT or SIGTERM reached the sweep or the search: ``signum``; the process exits with 128 + signum."""

    def __init__(self, signum: int) -> None:
        super().__init__(signal.Signals(signum).name)
        self.signum = signum

    @property
    def exit_code(self) -> int:
        return 128 + self.signum


@dataclass(frozen=True)
class SweepRun:
    """One invocation of ``harness sweep`` or ``harness tune`` on a sweep spec: where its results live and how to
    reach its study. Every worker process is handed it, with the loaded `Sweep`.

    Attributes:
        spec_path: the sweep spec, as given on the command line.
        overrides: the command line's ``--set`` values, by dotted key.
        sweep_dir: the output folder: a sweep's (``runs/<name>/``) or a search's (``runs/<name>-tune/``).
        storage_url: the study's RDB URL (its password in clear), or None for the journal file in ``sweep_dir``.
        seeds: seeds per cell (a sweep) or per trial (a search), from ``first_seed`` on (`seed_range`).
        trials: a search only: it runs until the study counts this many trials (``harness.sweep.tune_trials.counted``);
            None for a sweep.
        first_seed: a search only: the spec's ``first_seed``; a sweep's seeds always start at 0.
        engine: a sweep's training engine (`harness.engines.ENGINES`): ``sb3`` one run at a time per worker,
            ``batched`` up to ``batch_runs`` runs at once per worker (`harness.sweep.worker_loop`).
        batch_runs: the batched engine's runs per worker (None: as many as fit its memory budget).
    """

    spec_path: str
    overrides: dict[str, Any]
    sweep_dir: str
    storage_url: str | None
    seeds: int
    trials: int | None = None
    first_seed: int = 0
    engine: str = "sb3"
    batch_runs: int | None = None

    def seed_range(self) -> range:
        """The seeds every cell (a sweep) or every trial (a search) runs."""
        return range(self.first_seed, self.first_seed + self.seeds)

    def load(self) -> Sweep:
        """The sweep spec, loaded and validated (with the overrides)."""
        return load_sweep(self.spec_path, self.overrides)

    # --- a sweep's ---------------------------------------------------------------------------------------------

    @classmethod
    def from_folder(cls, sweep_dir: str | Path, storage: str | None = None) -> SweepRun:
        """The sweep that ``sweep_dir`` holds, from the ``sweep.json`` its last invocation wrote (`save`), on the
        storage `storage_to_open` allows: its journal, ``storage`` (the user's ``--storage``), or the server
        ``sweep.json`` names once the user confirmed it."""
        meta = read_meta(sweep_dir)
        return cls(meta["spec"], meta["overrides"], str(sweep_dir), storage_to_open(sweep_dir, storage), meta["seeds"],
                   engine=meta.get("engine", "sb3"), batch_runs=meta.get("batch_runs"))

    def save(self, sweep: Sweep) -> None:
        """Write the sweep folder's ``sweep.json``, which `from_folder` reads back (the spec's path resolved, the
        storage URL's password masked) and ``--out`` checks the name of (`check_out_folder`)."""
        meta = {"name": sweep.spec.name, "spec": str(sweep.source.resolve()),
                "storage": url_to_save(self.storage_url), "seeds": self.seeds, "overrides": self.overrides,
                "engine": self.engine, "batch_runs": self.batch_runs,
                "fingerprint": sweep.fingerprint(), "spec_data": sweep.spec.model_dump(mode="json")}
        write_file(Path(self.sweep_dir) / SWEEP_FILE, json.dumps(meta, indent=2) + "\n")

    def targets(self, sweep: Sweep) -> list[Pair]:
        """Every (cell, seed) the sweep runs."""
        return [(cell.index, seed) for cell in sweep.cells for seed in self.seed_range()]

    def open(self, sweep: Sweep, *, wait_for_server: bool = False) -> SweepStudy:
        """The sweep's study (created, or joined)."""
        return SweepStudy.open(self.storage_url, Path(self.sweep_dir), sweep.spec.name, sweep.fingerprint(),
                               wait_for_server=wait_for_server)

    def resume_command(self) -> str:
        """The command that resumes this sweep (the storage URL with its password masked)."""
        words = ["harness", "sweep", self.spec_path, "--out", self.sweep_dir, "--seeds", str(self.seeds)]
        if self.storage_url is not None:
            words += ["--storage", mask_url(self.storage_url)]
        if self.engine != "sb3":
            words += ["--engine", self.engine]
        if self.batch_runs is not None:
            words += ["--batch-size-runs", str(self.batch_runs)]
        for key, value in self.overrides.items():
            words += ["--set", f"{key}={json.dumps(value) if not isinstance(value, str) else value}"]
        return shlex.join(words)


# --- stop signals ---------------------------------------------------------------------------------------------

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


def _install_stop_handlers() -> dict[int, Any]:
    return {sig: signal.signal(sig, _on_stop_signal) for sig in (signal.SIGINT, signal.SIGTERM)}


def stop_signum() -> int | None:
    """The signal (SIGINT or SIGTERM) that asked this process to stop, or None while none came. In a worker that
    its parent stopped (SIGTERM, `Workers.stop`), the signal that stopped the parent: a SIGINT sent to the sweep
    process alone is the worker's SIGINT too."""
    shared = _parent.stopped_by
    if _stop.signum == signal.SIGTERM and shared is not None and shared.value:
        return int(shared.value)
    return _stop.signum


@contextlib.contextmanager
def stop_signals() -> Iterator[None]:
    """While the block runs, SIGINT and SIGTERM raise `Interrupted` (once) in this process."""
    _stop.signum = None
    previous = _install_stop_handlers()
    try:
        yield
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


def die_with_parent() -> None:
    """Ask Linux to send this worker SIGTERM when its parent dies (kill -9 of the sweep), so none is orphaned."""
    with contextlib.suppress(OSError, AttributeError):
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG


@contextlib.contextmanager
def worker_process() -> Iterator[None]:
    """The frame of a worker process's body: it dies with its parent, SIGINT and SIGTERM raise `Interrupted` once,
    torch computes on one thread, and an interrupt ends the process with exit code 128 + the signal."""
    die_with_parent()
    _install_stop_handlers()
    try:
        import torch

        torch.set_num_threads(1)  # the workers share the machine's cores
        yield
    except KeyboardInterrupt:
        sys.exit(128 + (_stop.signum or signal.SIGINT))


#: Seconds between two beats of a worker's liveness to its parent (`Worker.beat`).
BEAT_SECONDS = 1.0
#: The least silence after which a worker counts as frozen, whatever the grace: three beats, so that one late beat
#: (a loaded machine) is not taken for a stopped process.
FROZEN_FLOOR_SECONDS = 3 * BEAT_SECONDS
#: Seconds a worker may take to start (start the fork server, import torch and SB3, unpickle the sweep) before its
#: first beat.
STARTUP_SECONDS = 120.0
#: Seconds a worker that has finished its work (`Worker.finished`) may take to exit (the interpreter's clean-up:
#: its threads, torch, the storage's connections) before it counts as frozen; it beats no more meanwhile.
EXIT_SECONDS = 60.0


def _beating(beat: Any, sweep_pid: int) -> None:
    """Write the monotonic clock into ``beat`` every `BEAT_SECONDS`, from a daemon thread: a worker frozen by
    SIGSTOP (or Ctrl-Z) stops beating with it, which its parent sees (`Workers.frozen`). The same thread sends
    the worker SIGTERM once when its sweep process ``sweep_pid`` is gone (killed with -9): PR_SET_PDEATHSIG
    watches the worker's parent, the fork server, and the fork server ends only when every process that holds
    its pipe has (each worker holds one), so the worker watches its sweep itself."""
    started = process_start(sweep_pid)

    def loop() -> None:
        while True:
            beat.value = time.monotonic()
            if process_start(sweep_pid) != started:
                os.kill(os.getpid(), signal.SIGTERM)
                return
            time.sleep(BEAT_SECONDS)

    threading.Thread(target=loop, name="liveness-beat", daemon=True).start()


@dataclass
class _Parent:
    """What a worker process shares with its parent besides its beat: the signal that stopped the parent
    (`Workers.stop`), 0 while none did; None in a process that is no worker."""

    stopped_by: Any = None


_parent = _Parent()


def _run_worker(sweep_pid: int, beat: Any, finished: Any, stopped_by: Any, target: Callable[..., None],
                *args: Any) -> None:
    """A worker process's entry point: record its sweep process ``sweep_pid`` (`set_sweep_process`), beat to
    the parent, run ``target(*args)``, and say it finished (the monotonic clock into ``finished``) before the
    process exits, however ``target`` ended: from then on its beats stop (the interpreter's exit ends their
    thread) and the parent must not take it for a frozen one."""
    set_sweep_process(sweep_pid)
    _parent.stopped_by = stopped_by
    _beating(beat, sweep_pid)
    try:
        target(*args)
    finally:
        finished.value = time.monotonic()


# --- the parent's workers -------------------------------------------------------------------------------------

def describe_exit(code: int | None) -> str:
    """How a worker process ended, from its exit code (negative: the signal that killed it)."""
    if code is not None and code < 0:
        return f"was killed by {signal.Signals(-code).name}"
    return f"exited with code {code}"


@dataclass
class Worker:
    """One worker process.

    Attributes:
        process: the process.
        start: its kernel start time (`harness.sweep.trial_state.process_start`), which tells a reused pid apart.
        report: a sweep's: the parent's end of the pipe the worker reports a `SweepError` on; None for a search.
        share: a search's: how many trials the worker was given; 0 for a sweep.
        beat: the shared value the worker writes its monotonic clock into every `BEAT_SECONDS` (0 before its
            first beat); None once it was killed for not beating.
        started: the parent's monotonic clock when it started the worker.
        finished: the shared value the worker writes its monotonic clock into once its work is done, just before
            it exits (0 until then).
    """

    process: BaseProcess
    start: str | None
    report: multiprocessing.connection.Connection | None = None
    share: int = 0
    beat: Any = None
    started: float = 0.0
    finished: Any = None


#: What the fork server imports once, before it forks any worker: the heavy libraries and the workers' code.
PRELOAD = ("torch", "stable_baselines3", "optuna", "pandas", "harness.sweep.launch", "harness.sweep.tune",
           "harness.run.train")


def worker_context() -> multiprocessing.context.BaseContext:
    """The multiprocessing context of the workers: ``forkserver`` preloading `PRELOAD` (``spawn`` where the
    platform has no fork server)."""
    if "forkserver" not in multiprocessing.get_all_start_methods():
        return multiprocessing.get_context("spawn")
    context = multiprocessing.get_context("forkserver")
    context.set_forkserver_preload(list(PRELOAD))
    return context


class Workers:
    """The local worker processes of one sweep or search (`worker_context`), by sentinel."""

    def __init__(self) -> None:
        self.context = worker_context()
        self.running: dict[int, Worker] = {}
        #: The signal that stopped this process, shared with every worker (`stop`, `stop_signum`).
        self.stopped_by = self.context.Value("i", 0, lock=False)

    def start(self, target: Callable[..., None], *args: Any,
              report: multiprocessing.connection.Connection | None = None, share: int = 0) -> Worker:
        """Start a worker process that runs ``target(*args)``, beating its liveness to this process."""
        beat = self.context.Value("d", 0.0, lock=False)  # 0: no beat yet
        finished = self.context.Value("d", 0.0, lock=False)  # 0: still working
        proc = self.context.Process(target=_run_worker, daemon=False,
                                    args=(os.getpid(), beat, finished, self.stopped_by, target, *args))
        proc.start()
        worker = Worker(proc, process_start(proc.pid), report, share, beat, time.monotonic(), finished)
        self.running[proc.sentinel] = worker
        return worker

    @staticmethod
    def patience(grace: float) -> float:
        """Seconds of silence after which a working worker counts as frozen: ``grace``, at least
        `FROZEN_FLOOR_SECONDS` (a grace shorter than three beats would take a late beat for a stopped process)."""
        return max(grace, FROZEN_FLOOR_SECONDS)

    def frozen(self, grace: float) -> list[Worker]:
        """The running workers that have not beaten for `patience` seconds: alive but making no progress (stopped
        by SIGSTOP or Ctrl-Z), which no exit would ever report. A worker that has said it finished is exiting,
        not frozen, for `EXIT_SECONDS`; one that has not beaten yet is starting, for `STARTUP_SECONDS`."""
        now, patience = time.monotonic(), self.patience(grace)

        def silent(worker: Worker) -> bool:
            if worker.beat is None:
                return False
            done = worker.finished.value if worker.finished is not None else 0.0
            if done:
                return now - done > max(patience, EXIT_SECONDS)
            last = worker.beat.value
            return now - last > patience if last else now - worker.started > max(patience, STARTUP_SECONDS)

        return [worker for worker in self.running.values() if silent(worker)]

    def kill_frozen(self, grace: float, what: str) -> list[Worker]:
        """SIGKILL the `frozen` workers (a stopped process dies of SIGKILL too), each with a warning line naming
        ``what`` it is; their exits then come through `wait` as any killed worker's."""
        frozen = self.frozen(grace)
        for worker in frozen:
            print(f"warning: {what} {worker.process.pid} made no progress for {self.patience(grace):g} s "
                  "(stopped?); killing it", file=sys.stderr)
            with contextlib.suppress(ProcessLookupError):
                os.kill(worker.process.pid, signal.SIGKILL)
            worker.beat = None  # killed: not reported again
        return frozen

    def wait(self, timeout: float | None) -> list[Worker]:
        """The workers that ended within ``timeout`` seconds (None: until one does), reaped."""
        ended = multiprocessing.connection.wait(list(self.running), timeout=timeout)
        done = [self.running.pop(sentinel) for sentinel in ended]
        for worker in done:
            worker.process.join()
        return done

    def stop(self) -> dict[int, str | None]:
        """SIGTERM every worker, SIGKILL those still alive `STOP_SECONDS` later; return the pids that ran
        (pid -> start time). The workers are told first which signal stopped this process (`stop_signum`), so
        that the trials they fail say what the user sent (a SIGINT to this process alone), not the SIGTERM
        with which this process stops them."""
        workers = list(self.running.values())
        pids = {w.process.pid: w.start for w in workers}
        self.stopped_by.value = stop_signum() or 0
        for worker in workers:
            with contextlib.suppress(ProcessLookupError):
                os.kill(worker.process.pid, signal.SIGTERM)
        deadline = time.monotonic() + STOP_SECONDS
        while self.running and time.monotonic() < deadline:
            self.wait(min(0.2, max(0.0, deadline - time.monotonic())))
        for worker in self.running.values():
            worker.process.kill()
            worker.process.join()
        for worker in workers:
            if worker.report is not None:
                worker.report.close()
        self.running.clear()
        return pids
