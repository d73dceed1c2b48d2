"""A sweep as one Optuna study: every (cell, seed) is one trial, enqueued once and run exactly once.

Trials carry ``cell`` and ``seed`` as user attributes. Workers claim a WAITING trial by moving it to RUNNING,
which the storage does atomically, so no two workers run the same trial. A claimed trial is dropped (PRUNED,
``duplicate_of``) if its (cell, seed) already has a COMPLETE trial or an earlier RUNNING one, which covers two
machines that enqueued the same missing pair at the same moment.

A trial whose worker died is stale: on this machine, its recorded pid is gone; elsewhere, its heartbeat stopped
(PostgreSQL storage). Stale trials are failed and their (cell, seed) enqueued again; so are failed runs when a
sweep is started again (resume).
"""

from __future__ import annotations

import contextlib
import datetime
import os
import socket
import threading
import time
import warnings
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import optuna
from optuna.storages import BaseStorage, JournalStorage, RDBStorage
from optuna.storages.journal import JournalFileBackend, JournalFileOpenLock
from optuna.trial import FrozenTrial, TrialState

from harness.errors import ConfigError, storage_problem

#: Seconds between heartbeats of a running trial, and without one after which it counts as dead (RDB only).
HEARTBEAT_SECONDS = 10
GRACE_SECONDS = 60
JOURNAL_FILE = "study.journal"

Pair = tuple[int, int]  # (cell index, seed)

optuna.logging.set_verbosity(optuna.logging.WARNING)


def open_storage(url: str | None, sweep_dir: Path) -> BaseStorage:
    """The study's storage: a journal file in ``sweep_dir`` by default, or an RDB URL (PostgreSQL)."""
    if url is None:
        path = str(sweep_dir / JOURNAL_FILE)
        return JournalStorage(JournalFileBackend(path, lock_obj=JournalFileOpenLock(path, grace_period=5)))
    if url.startswith("sqlite"):
        raise ConfigError("--storage", url, "SQLite is not safe for parallel workers; use the default journal "
                          "file or a postgresql+psycopg2:// URL.")
    try:
        with warnings.catch_warnings():  # heartbeats are "experimental" in Optuna; we rely on them knowingly
            warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
            return RDBStorage(url, heartbeat_interval=HEARTBEAT_SECONDS, grace_period=GRACE_SECONDS)
    except Exception as exc:  # SQLAlchemy raises many kinds; the user needs one line
        raise ConfigError("--storage", url, storage_problem(exc)) from None


def join_study(storage: BaseStorage, name: str, fingerprint: str) -> optuna.Study:
    """Create the study, or load it if it exists; refuse a study that holds a different sweep."""
    try:
        study = optuna.create_study(study_name=name, storage=storage, direction="minimize")
        study.set_user_attr("fingerprint", fingerprint)
        return study
    except optuna.exceptions.DuplicatedStudyError:
        study = optuna.load_study(study_name=name, storage=storage)
    for _ in range(100):  # the creator sets the fingerprint right after creating
        found = study.user_attrs.get("fingerprint")
        if found is not None:
            break
        time.sleep(0.1)
    if found not in (None, fingerprint):
        raise ConfigError("--storage", name, "the study of this name holds a different sweep (its cells' "
                          "configs differ); rename the sweep or use another storage.")
    return study


def pair_of(trial: FrozenTrial) -> Pair | None:
    attrs = trial.user_attrs
    return (int(attrs["cell"]), int(attrs["seed"])) if "cell" in attrs and "seed" in attrs else None


@dataclass
class Progress:
    """How far a sweep is: pairs per status (complete, pending, failed, missing)."""

    complete: int
    pending: int
    failed: int
    missing: int

    @property
    def finished(self) -> bool:
        return self.pending == 0 and self.missing == 0


def _process_start(pid: int) -> str | None:
    """The kernel's start time of process ``pid`` (Linux ``/proc``), which tells a reused pid apart; None if
    there is no such process or no ``/proc``."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    return stat.rsplit(")", 1)[1].split()[19]


def _is_stale_here(trial: FrozenTrial) -> bool:
    """A RUNNING trial whose worker is known dead: claimed on this host by a process that no longer exists (or
    whose pid now belongs to another process), or claimed so long ago without recording its worker that the
    claimer must have died between the two writes."""
    attrs = trial.user_attrs
    if "pid" not in attrs:
        started = trial.datetime_start
        return started is not None and (datetime.datetime.now() - started).total_seconds() > GRACE_SECONDS
    if attrs.get("host") != socket.gethostname():
        return False
    return _process_start(int(attrs["pid"])) != attrs.get("pid_start")


def statuses(trials: list[FrozenTrial], targets: list[Pair]) -> dict[Pair, str]:
    """Each target pair's status: complete, pending (waiting or running), failed (a run raised), or missing."""
    by_pair: dict[Pair, set[str]] = {pair: set() for pair in targets}
    for trial in trials:
        pair = pair_of(trial)
        if pair not in by_pair:
            continue
        if trial.state == TrialState.COMPLETE:
            by_pair[pair].add("complete")
        elif trial.state in (TrialState.WAITING, TrialState.RUNNING):
            by_pair[pair].add("pending")
        elif trial.state == TrialState.FAIL and "error" in trial.user_attrs:
            by_pair[pair].add("failed")
    order = ("complete", "pending", "failed")
    return {pair: next((s for s in order if s in found), "missing") for pair, found in by_pair.items()}


def progress(study: optuna.Study, targets: list[Pair]) -> Progress:
    counts = dict.fromkeys(("complete", "pending", "failed", "missing"), 0)
    for status in statuses(study.get_trials(deepcopy=False), targets).values():
        counts[status] += 1
    return Progress(**counts)


def fail_stale(study: optuna.Study) -> None:
    """Fail RUNNING trials whose worker is dead (this host: by pid; any host: by heartbeat, RDB storage)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
        optuna.storages.fail_stale_trials(study)
    storage = study._storage
    for trial in study.get_trials(deepcopy=False, states=(TrialState.RUNNING,)):
        if _is_stale_here(trial):
            with contextlib.suppress(optuna.exceptions.UpdateFinishedTrialError):
                storage.set_trial_state_values(trial._trial_id, state=TrialState.FAIL)


def enqueue_missing(study: optuna.Study, targets: list[Pair], retry_failed: bool) -> int:
    """Enqueue every target pair that has no complete or pending trial (and, if asked, failed ones too)."""
    fail_stale(study)
    todo = {"missing", "failed"} if retry_failed else {"missing"}
    count = 0
    for (cell, seed), status in statuses(study.get_trials(deepcopy=False), targets).items():
        if status in todo:
            study.enqueue_trial({}, user_attrs={"cell": cell, "seed": seed})
            count += 1
    return count


def _duplicate_of(study: optuna.Study, claimed: FrozenTrial) -> int | None:
    pair = pair_of(claimed)
    for other in study.get_trials(deepcopy=False):
        if other.number == claimed.number or pair_of(other) != pair:
            continue
        if other.state == TrialState.COMPLETE or (other.state == TrialState.RUNNING and other.number < claimed.number):
            return other.number
    return None


def claim(study: optuna.Study) -> FrozenTrial | None:
    """Move one WAITING trial of the study to RUNNING for this process; None when none is waiting."""
    storage = study._storage
    for trial in storage.get_all_trials(study._study_id, deepcopy=False, states=(TrialState.WAITING,)):
        try:
            if not storage.set_trial_state_values(trial._trial_id, state=TrialState.RUNNING):
                continue
        except optuna.exceptions.UpdateFinishedTrialError:
            continue
        storage.set_trial_user_attr(trial._trial_id, "host", socket.gethostname())
        storage.set_trial_user_attr(trial._trial_id, "pid_start", _process_start(os.getpid()))
        storage.set_trial_user_attr(trial._trial_id, "pid", os.getpid())
        duplicate = _duplicate_of(study, trial)
        if duplicate is not None:
            storage.set_trial_user_attr(trial._trial_id, "duplicate_of", duplicate)
            storage.set_trial_state_values(trial._trial_id, state=TrialState.PRUNED)
            continue
        return storage.get_trial(trial._trial_id)
    return None


@contextlib.contextmanager
def heartbeat(storage: BaseStorage, trial_id: int) -> Iterator[None]:
    """Record the trial's heartbeat every `HEARTBEAT_SECONDS` while the block runs (RDB storage)."""
    if not isinstance(storage, RDBStorage):
        yield
        return
    stop = threading.Event()

    def beat() -> None:
        while not stop.is_set():
            storage.record_heartbeat(trial_id)
            stop.wait(HEARTBEAT_SECONDS)

    thread = threading.Thread(target=beat, daemon=True)
    thread.start()
    try:
        yield
    finally:
        stop.set()
        thread.join()


def finish(storage: BaseStorage, trial_id: int, value: float, attrs: dict[str, Any]) -> None:
    """Store the run's results on the trial and mark it COMPLETE."""
    for key, val in attrs.items():
        storage.set_trial_user_attr(trial_id, key, val)
    storage.set_trial_state_values(trial_id, state=TrialState.COMPLETE, values=[value])


def fail(storage: BaseStorage, trial_id: int, error: str) -> None:
    storage.set_trial_user_attr(trial_id, "error", error)
    storage.set_trial_state_values(trial_id, state=TrialState.FAIL)


def completed(study: optuna.Study, targets: list[Pair]) -> dict[Pair, FrozenTrial]:
    """The COMPLETE trial of every finished target pair (the first, if a race ever made two)."""
    wanted = set(targets)
    done: dict[Pair, FrozenTrial] = {}
    for trial in study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,)):
        pair = pair_of(trial)
        if pair in wanted and pair not in done:
            done[pair] = trial
    return done
