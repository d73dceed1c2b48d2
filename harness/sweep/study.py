"""A sweep as one Optuna study, behind one small adapter: every (cell, seed) is one trial, run exactly once.

`SweepStudy` is the claim protocol: the only code of ``harness sweep`` that talks to the study (through
`harness.sweep.storage`, which opens the storage and retries its calls). It hands a worker a `Claim` (trial number,
trial id, cell, seed) and owns what keeps the promise "every (cell, seed) runs once, nothing finished is lost"
under faults:

* **Claims.** Trials carry ``cell`` and ``seed`` as user attributes. A worker claims a WAITING trial by moving it to
  RUNNING, which the storage does atomically. A claimed trial is dropped (PRUNED, ``duplicate_of``) if its (cell,
  seed) already has a COMPLETE trial or an earlier RUNNING one (two machines that enqueued the same missing pair).
* **Stale trials.** A RUNNING trial whose worker died is failed and its (cell, seed) enqueued again: on this host,
  when its recorded process is gone or a zombie; on any host, when its heartbeat (RDB storage, every
  `Timing.heartbeat_seconds`) is older than `Timing.grace_seconds` (Optuna's ``fail_stale_trials``).
* **Kept results.** Results that could not be stored (the server stayed away past the retry bound) wait in
  ``pending-results/`` of the sweep folder and are stored by the next start (`SweepStudy.store_pending`). A
  result whose trial was failed meanwhile is stored on a new trial of its pair (``stored_late_for``).
* **One result per pair.** Optuna's storages offer no compare-and-set on "this pair has no COMPLETE trial", only
  state changes that happen once (a finished trial stays as it is). So a result is stored in three steps
  (`SweepStudy._storing`): put it on its RUNNING trial and mark that trial ``completing``; read the pair's trials;
  then complete it, withdraw it (PRUNED, ``duplicate_of``: the pair has a COMPLETE trial, or a lower-numbered
  trial of the pair is completing) or, while a higher-numbered trial of the pair is completing, wait and read
  again. Each store writes its mark before it reads, so of two overlapping stores at least one sees the other:
  the higher-numbered one withdraws, the lower one waits until the higher one has withdrawn or completed. A pair
  ends with one COMPLETE trial in every order of the two stores' steps (``tests/test_exactly_once.py``), whichever
  process stores second (a re-run or a late result) is dropped, and a store never waits on a lower-numbered one,
  so no two stores wait on each other. A reader that finds two COMPLETE trials of a pair (a study written before
  this rule) takes the lowest-numbered one (`SweepStudy.completed`).
"""

from __future__ import annotations

import contextlib
import datetime
import json
import os
import signal
import socket
import sys
import threading
import time
import warnings
from collections.abc import Callable, Generator, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar

import optuna
from optuna.storages import BaseStorage
from optuna.trial import FrozenTrial, TrialState

from harness.errors import ConfigError
from harness.sweep.attrs import trial_summary
from harness.sweep.storage import (
    DiskFullError,
    Timing,
    is_disk_full,
    is_unreachable,
    join_study,
    open_storage,
    storage_call,
    storage_place,
)

PENDING_DIR = "pending-results"

Pair = tuple[int, int]  # (cell index, seed)
T = TypeVar("T")


def pair_of(trial: FrozenTrial) -> Pair | None:
    """The (cell, seed) a trial runs, from its user attributes; None for a trial of no pair."""
    attrs = trial.user_attrs
    return (int(attrs["cell"]), int(attrs["seed"])) if "cell" in attrs and "seed" in attrs else None


def result_matches(trial: FrozenTrial) -> bool:
    """Whether the result stored on a trial is its own pair's: the run's summary names its seed (and, since the
    summary carries it, its cell). A damaged journal record could otherwise hang one run's result on another
    pair's trial."""
    summary, pair = trial_summary(trial.user_attrs), pair_of(trial)
    if not isinstance(summary, dict) or pair is None:
        return summary is None
    return summary.get("seed") == pair[1] and summary.get("cell", pair[0]) == pair[0]


#: The user attribute of a trial whose run's result is on it and that is about to be COMPLETE (`SweepStudy._storing`).
COMPLETING_ATTR = "completing"
#: What `SweepStudy._storing` yields while a higher-numbered trial of its pair is completing: look again later.
BLOCKED = "blocked"
#: Seconds between two looks of a store that waits on another trial of its pair (`BLOCKED`).
SETTLE_POLL_SECONDS = 0.25


def settle_verdict(own: FrozenTrial, trials: list[FrozenTrial]) -> tuple[str, int | None]:
    """What a RUNNING trial that holds its run's result does, from the trials of its pair (``trials``, read after
    it was marked `COMPLETING_ATTR`): ``("complete", None)``; ``("withdraw", n)`` when trial ``n`` of the pair is
    COMPLETE (the lowest such ``n``) or, lower-numbered than ``own``, completing; ``("wait", n)`` while trial ``n``,
    higher-numbered, is completing (it withdraws once it sees ``own``, or completes if it read before ``own`` was
    marked)."""
    others = [t for t in trials if t.number != own.number and pair_of(t) == pair_of(own)]
    complete = sorted(t.number for t in others if t.state == TrialState.COMPLETE)
    if complete:
        return "withdraw", complete[0]
    completing = sorted(t.number for t in others
                        if t.state == TrialState.RUNNING and t.user_attrs.get(COMPLETING_ATTR))
    lower = [n for n in completing if n < own.number]
    if lower:
        return "withdraw", lower[0]
    if completing:
        return "wait", completing[0]
    return "complete", None


#: The study's objective, by name (``Study.set_metric_names``): a trial's convergence episode, or twice the
#: episode budget for a run that never converged (see ``harness.sweep.run.objective_value``).
METRIC_NAME = "convergence_episode"

Scalar = None | bool | int | float | str


def param_value(value: Any) -> Scalar:
    """A swept value as Optuna can hold it in a categorical parameter: itself if a scalar, else its JSON text
    (``[64, 64]`` for a network)."""
    if value is None or isinstance(value, bool | int | float | str):
        return value
    return json.dumps(value, sort_keys=True)


def search_space(rows: list[dict[str, Any]]) -> dict[str, optuna.distributions.CategoricalDistribution]:
    """One categorical distribution per swept key, over the values the sweep's cells take (in cell order), so that
    Optuna's importances, ``optuna trials`` and optuna-dashboard's plots see the sweep's search space."""
    choices: dict[str, list[Scalar]] = {}
    for row in rows:
        for key, value in row.items():
            seen = choices.setdefault(key, [])
            if param_value(value) not in seen:
                seen.append(param_value(value))
    return {key: optuna.distributions.CategoricalDistribution(values) for key, values in choices.items()}


@dataclass(frozen=True)
class Claim:
    """A trial this process moved to RUNNING and must finish: Optuna's trial ``number`` and storage ``trial_id``,
    and the (``cell``, ``seed``) it runs."""

    number: int
    trial_id: int
    cell: int
    seed: int
    #: Set by the heartbeat once the trial is no longer this process's: another process failed it (its
    #: heartbeats stopped past the grace: this worker was frozen or cut off) and runs its pair again.
    lost: threading.Event = field(default_factory=threading.Event, compare=False)

    @property
    def pair(self) -> Pair:
        return (self.cell, self.seed)


@dataclass(frozen=True)
class Settled:
    """How a store of a result ended: ``stored`` on trial ``number``, or dropped because trial ``number`` holds (or
    is storing) its pair's result."""

    stored: bool
    number: int


class ClaimLostError(RuntimeError):
    """The claim's trial was failed by another process while this one ran it: its work is dropped."""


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

    @property
    def unfinished(self) -> int:
        return self.pending + self.missing


def _stat(pid: int) -> list[str] | None:
    """The fields of ``/proc/<pid>/stat`` after the command name (state first), of a process that lives (not a
    zombie); None if there is none, or no ``/proc``."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    fields = stat.rsplit(")", 1)[1].split()
    return None if fields[0] in ("Z", "X", "x") else fields


def process_start(pid: int) -> str | None:
    """The kernel's start time of a living process ``pid`` (Linux ``/proc``), which tells a reused pid apart;
    None if there is no such process, or it is a zombie (dead, not yet reaped by its parent), or no ``/proc``."""
    fields = _stat(pid)
    return fields[19] if fields is not None else None


def parent_of(pid: int) -> int | None:
    """The parent pid of a living process ``pid`` (Linux ``/proc``); None if there is none."""
    fields = _stat(pid)
    return int(fields[1]) if fields is not None else None


def claimed_long_ago(trial: FrozenTrial, grace: float) -> bool:
    """A RUNNING trial that never recorded its worker although it started more than ``grace`` seconds ago: its
    claimer died between moving it to RUNNING and naming itself."""
    started = trial.datetime_start
    return started is not None and (datetime.datetime.now() - started).total_seconds() > grace


def statuses(trials: list[FrozenTrial], targets: list[Pair]) -> dict[Pair, str]:
    """Each target pair's status: complete, pending (waiting or running), failed (its run raised, ``error``), or
    missing (never run, or stopped before it finished: a dead worker or an interrupt)."""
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


def progress_of(trials: list[FrozenTrial], targets: list[Pair]) -> Progress:
    """How far the sweep of ``targets`` is, given the study's trials."""
    counts = dict.fromkeys(("complete", "pending", "failed", "missing"), 0)
    for status in statuses(trials, targets).values():
        counts[status] += 1
    return Progress(**counts)


def fail_trial(storage: BaseStorage, trial: FrozenTrial, attrs: dict[str, Any]) -> bool:
    """Mark ``trial`` FAIL, with the user attributes ``attrs`` saying why; False when it had finished meanwhile
    (it is then left as it is). One call to the storage, not retried: callers that retry wrap it."""
    with contextlib.suppress(optuna.exceptions.UpdateFinishedTrialError):
        for key, value in attrs.items():
            storage.set_trial_user_attr(trial._trial_id, key, value)
        return storage.set_trial_state_values(trial._trial_id, state=TrialState.FAIL)
    return False


def _warn_dropped(number: int, pair: Pair, settled: Settled) -> Settled:
    """Say on stderr that the result of trial ``number`` was dropped (`Settled`), if it was."""
    if not settled.stored:
        print(f"warning: run cell {pair[0]} seed {pair[1]}: trial {settled.number} holds this (cell, seed)'s "
              f"result already; the result of trial {number} is dropped", file=sys.stderr)
    return settled


class SweepStudy:
    """The sweep's Optuna study and every access to its storage (see the module docstring)."""

    def __init__(self, study: optuna.Study, url: str | None, sweep_dir: Path, timing: Timing) -> None:
        self.study, self.url, self.sweep_dir, self.timing = study, url, sweep_dir, timing

    @classmethod
    def open(cls, url: str | None, sweep_dir: Path, name: str, fingerprint: str, *,
             wait_for_server: bool = False) -> SweepStudy:
        """Create the study, or join it if it exists; refuse a study that holds a different sweep."""
        timing = Timing.from_env()
        storage = open_storage(url, sweep_dir, timing=timing, wait_for_server=wait_for_server)
        study = storage_call(lambda: join_study(storage, name, fingerprint, METRIC_NAME, url, sweep_dir), url=url,
                             sweep_dir=sweep_dir, timing=timing, what="joining the study")
        return cls(study, url, sweep_dir, timing)

    @classmethod
    def read(cls, url: str | None, sweep_dir: Path, name: str, fingerprint: str) -> SweepStudy:
        """The existing study, to read only (a report): a journal is read without its lock, nothing is created,
        and a study that holds a different sweep is refused."""
        timing = Timing.from_env()
        storage = open_storage(url, sweep_dir, timing=timing, read_only=True)

        def load() -> optuna.Study:
            try:
                return optuna.load_study(study_name=name, storage=storage)
            except KeyError:
                raise ConfigError(storage_place(url, sweep_dir), name, "holds no study of this sweep.") from None

        study = storage_call(load, url=url, sweep_dir=sweep_dir, timing=timing, what="reading the study")
        if study.user_attrs.get("fingerprint") not in (None, fingerprint):
            raise ConfigError(storage_place(url, sweep_dir), name, "the study of this name holds a different "
                              "sweep (its cells' configs differ).")
        return cls(study, url, sweep_dir, timing)

    def _call(self, call: Callable[[], T], what: str) -> T:
        return storage_call(call, url=self.url, sweep_dir=self.sweep_dir, timing=self.timing, what=what)

    @property
    def _storage(self) -> BaseStorage:
        return self.study._storage

    def trials(self, states: tuple[TrialState, ...] | None = None) -> list[FrozenTrial]:
        return self._call(lambda: self.study.get_trials(deepcopy=False, states=states), "reading the trials")

    def progress(self, targets: list[Pair]) -> Progress:
        return progress_of(self.trials(), targets)

    def completed(self, targets: list[Pair]) -> dict[Pair, FrozenTrial]:
        """The COMPLETE trial of every finished target pair, when its result is that pair's (`result_matches`). A
        pair has one (the module docstring, "One result per pair"); of two in a study written before that rule,
        the lowest-numbered one, so that every report and table picks the same."""
        wanted = set(targets)
        done: dict[Pair, FrozenTrial] = {}
        for trial in sorted(self.trials(states=(TrialState.COMPLETE,)), key=lambda t: t.number):
            pair = pair_of(trial)
            if pair in wanted and pair not in done and result_matches(trial):
                done[pair] = trial
        return done

    # --- stale trials and re-runs ----------------------------------------------------------------------------

    def _is_stale_here(self, trial: FrozenTrial) -> bool:
        """A RUNNING trial whose worker is known dead: claimed on this host by a process that no longer lives (or
        whose pid now belongs to another process), or claimed so long ago without recording its worker that the
        claimer must have died between the two writes."""
        attrs = trial.user_attrs
        if "pid" not in attrs:
            return claimed_long_ago(trial, self.timing.grace_seconds)
        if attrs.get("host") != socket.gethostname():
            return False
        pid = int(attrs["pid"])
        if process_start(pid) != attrs.get("pid_start"):
            return True
        if "ppid" in attrs and parent_of(pid) != attrs["ppid"]:
            # Alive, but its sweep died: an orphan that PR_SET_PDEATHSIG could not end because it was stopped
            # (Ctrl-Z of the process group, then the parent killed). It would hold its trial for good.
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGKILL)
            return True
        return False

    def _fail(self, trial: FrozenTrial, attrs: dict[str, Any]) -> bool:
        """`fail_trial`, retried while the server is away."""
        return self._call(lambda: fail_trial(self._storage, trial, attrs), "failing a trial")

    def fail_stale(self) -> None:
        """Fail RUNNING trials whose worker is dead (this host: by pid; any host: by heartbeat, RDB storage)."""
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
            self._call(lambda: optuna.storages.fail_stale_trials(self.study), "failing stale trials")
        for trial in self.trials(states=(TrialState.RUNNING,)):
            if self._is_stale_here(trial):
                self._fail(trial, {})

    def fail_workers(self, pids: dict[int, str], attrs: dict[str, Any]) -> list[Pair]:
        """Fail the RUNNING trials that worker processes of this host claimed (``pids``: pid -> its start time),
        with ``attrs`` saying why (not ``error``: their pairs count as missing and run again). Returns their
        pairs."""
        host = socket.gethostname()
        failed = []
        for trial in self.trials(states=(TrialState.RUNNING,)):
            a = trial.user_attrs
            if a.get("host") == host and a.get("pid") in pids and a.get("pid_start") == pids[a["pid"]]:
                self._fail(trial, attrs)
                failed.append(pair_of(trial))
        return [pair for pair in failed if pair is not None]

    def enqueue_missing(self, targets: list[Pair], retry_failed: bool) -> int:
        """Enqueue every target pair that has no complete or pending trial (and, if asked, failed ones too)."""
        self.fail_stale()
        todo = {"missing", "failed"} if retry_failed else {"missing"}
        count = 0
        for (cell, seed), status in statuses(self.trials(), targets).items():
            if status in todo:
                self._call(lambda c=cell, s=seed: self.study.enqueue_trial({}, user_attrs={"cell": c, "seed": s}),
                           "enqueueing a trial")
                count += 1
        return count

    # --- one worker's trial ----------------------------------------------------------------------------------

    def _duplicate_of(self, claimed: FrozenTrial) -> int | None:
        """The trial that makes a claimed one redundant: a COMPLETE trial of its pair, one that is storing its
        result (`COMPLETING_ATTR`), or an earlier RUNNING one."""
        pair = pair_of(claimed)
        for other in self.trials():
            if other.number == claimed.number or pair_of(other) != pair:
                continue
            if other.state == TrialState.COMPLETE or (other.state == TrialState.RUNNING and (
                    other.number < claimed.number or other.user_attrs.get(COMPLETING_ATTR))):
                return other.number
        return None

    def claim(self) -> Claim | None:
        """Move one WAITING trial of the study to RUNNING for this process; None when none is waiting."""
        for trial in self.trials(states=(TrialState.WAITING,)):
            claim = self._call(lambda t=trial: self._try_claim(t), "claiming a trial")
            if claim is not None:
                return claim
        return None

    def _try_claim(self, trial: FrozenTrial) -> Claim | None:
        storage, trial_id = self._storage, trial._trial_id
        try:
            if not storage.set_trial_state_values(trial_id, state=TrialState.RUNNING):
                return None
        except optuna.exceptions.UpdateFinishedTrialError:
            return None
        self._beat(trial_id)  # at once, so that another host can tell when this worker dies from now on
        storage.set_trial_user_attr(trial_id, "host", socket.gethostname())
        storage.set_trial_user_attr(trial_id, "pid_start", process_start(os.getpid()))
        storage.set_trial_user_attr(trial_id, "ppid", os.getppid())
        storage.set_trial_user_attr(trial_id, "pid", os.getpid())
        duplicate = self._duplicate_of(trial)
        if duplicate is not None:
            storage.set_trial_user_attr(trial_id, "duplicate_of", duplicate)
            storage.set_trial_state_values(trial_id, state=TrialState.PRUNED)
            return None
        cell, seed = pair_of(trial)
        return Claim(trial.number, trial_id, cell, seed)

    def _beat(self, trial_id: int) -> None:
        # Only RDB storages keep heartbeats. ``study._storage`` is Optuna's caching wrapper around the RDBStorage,
        # not the RDBStorage itself, so ask by the URL rather than by the storage's class.
        if self.url is not None:
            self._storage.record_heartbeat(trial_id)

    @contextlib.contextmanager
    def heartbeat(self, claim: Claim) -> Iterator[None]:
        """Record the claim's heartbeat every `Timing.heartbeat_seconds` while the block runs (RDB storage). A
        heartbeat that fails (the server is away) is tried again at the next beat; the retry bound is the
        business of the calls that need an answer."""
        if self.url is None:
            yield
            return
        stop = threading.Event()

        def beat() -> None:
            while not stop.wait(self.timing.heartbeat_seconds):
                with contextlib.suppress(Exception):
                    if self._storage.get_trial(claim.trial_id).state != TrialState.RUNNING:
                        claim.lost.set()  # failed by another process: no beat for a trial not ours
                        return
                    self._beat(claim.trial_id)

        thread = threading.Thread(target=beat, name=f"heartbeat-{claim.number}", daemon=True)
        thread.start()
        try:
            yield
        finally:
            stop.set()
            thread.join()

    def finish(self, claim: Claim, value: float, attrs: dict[str, Any],
               params: dict[str, Any] | None = None,
               distributions: dict[str, optuna.distributions.BaseDistribution] | None = None) -> Settled:
        """Store the run's results on its trial (``attrs`` as user attributes, the cell's swept ``params`` with
        their ``distributions``) and mark it COMPLETE; or drop them, with a warning line, when another trial of
        its pair holds the pair's result (the module docstring, "One result per pair").

        If the server does not answer, the results are first kept in ``pending-results/`` of the sweep folder and
        removed once stored, so that a storage that stays away past the retry bound loses nothing: the next
        start stores them (`store_pending`).
        """
        params, distributions = params or {}, distributions or {}

        def store() -> Settled:
            return self._store(claim.number, claim.trial_id, claim.pair, value, attrs, params, distributions)

        if self.url is None:
            return _warn_dropped(claim.number, claim.pair, self._call(store, "storing a result"))
        try:
            return _warn_dropped(claim.number, claim.pair, store())
        except Exception as exc:
            if not is_unreachable(exc):
                raise
        pending = self._pending_path(claim)
        record = {"number": claim.number, "cell": claim.cell, "seed": claim.seed, "value": value,
                  "attrs": attrs, "params": params}
        self._write_pending(pending, record)
        settled = self._call(store, "storing a result")
        pending.unlink(missing_ok=True)
        return _warn_dropped(claim.number, claim.pair, settled)

    def _store(self, number: int, trial_id: int, pair: Pair, value: float, attrs: dict[str, Any],
               params: dict[str, Any], distributions: dict[str, optuna.distributions.BaseDistribution]) -> Settled:
        """`_storing`, run to its end; while it is blocked it looks again every `SETTLE_POLL_SECONDS`, failing the
        stale trials of the study (a store it waits on whose process died) once per heartbeat interval."""
        steps, looked = self._storing(number, trial_id, pair, value, attrs, params, distributions), 0.0
        while True:
            try:
                step = next(steps)
            except StopIteration as end:
                return end.value
            if step == BLOCKED:
                time.sleep(SETTLE_POLL_SECONDS)
                if time.monotonic() - looked >= self.timing.heartbeat_seconds:
                    looked = time.monotonic()
                    self.fail_stale()

    def _storing(self, number: int, trial_id: int, pair: Pair, value: float, attrs: dict[str, Any],
                 params: dict[str, Any], distributions: dict[str, optuna.distributions.BaseDistribution],
                 ) -> Generator[str | None, None, Settled]:
        """Store the result of trial ``number`` (``trial_id``) of ``pair`` so that the pair ends with one COMPLETE
        trial (the module docstring, "One result per pair"); returns how it settled. A generator, one storage step
        at a time: it yields None between two steps, where another process may act, and `BLOCKED` while it waits
        on another store of its pair, so that tests can run two stores in every order of their steps; `_store`
        runs it to its end."""
        params = {key: param_value(val) for key, val in params.items() if key in distributions}
        if self._mark_completing(trial_id, attrs, params, distributions):
            yield None
            settled = yield from self._settle(trial_id, value)
            if settled is not None:
                return settled
        # The trial was failed meanwhile (its heartbeat stopped during an outage): keep the result on a new trial of
        # its pair, unless the pair was run again and stored already (then the result is dropped).
        while True:
            yield None
            stored = sorted(t.number for t in self.study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,))
                            if pair_of(t) == pair)
            if stored:
                return Settled(False, stored[0])
            yield None
            late = self._add_late(number, pair, attrs, params, distributions)
            yield None
            settled = yield from self._settle(late, value)
            if settled is not None:
                return settled

    def _mark_completing(self, trial_id: int, attrs: dict[str, Any], params: dict[str, Any],
                         distributions: dict[str, optuna.distributions.BaseDistribution]) -> bool:
        """Put a result on its RUNNING trial, then mark it `COMPLETING_ATTR`; False when the trial is finished."""
        storage = self._storage
        try:
            for key, val in attrs.items():
                storage.set_trial_user_attr(trial_id, key, val)
            for key, val in params.items():
                storage.set_trial_param(trial_id, key, distributions[key].to_internal_repr(val), distributions[key])
            storage.set_trial_user_attr(trial_id, COMPLETING_ATTR, True)
        except optuna.exceptions.UpdateFinishedTrialError:
            return False
        return True

    def _add_late(self, number: int, pair: Pair, attrs: dict[str, Any], params: dict[str, Any],
                  distributions: dict[str, optuna.distributions.BaseDistribution]) -> int:
        """The id of a new RUNNING trial of ``pair`` that holds the result of failed trial ``number``, marked
        `COMPLETING_ATTR` and claimed by this process (so that its death is seen as any worker's); one that this
        process added before (a retried store whose answer was lost) is taken again."""
        mine = {"host": socket.gethostname(), "pid": os.getpid(), "pid_start": process_start(os.getpid())}
        for trial in self.study.get_trials(deepcopy=False, states=(TrialState.RUNNING,)):
            a = trial.user_attrs
            if a.get("stored_late_for") == number and all(a.get(k) == v for k, v in mine.items()):
                return trial._trial_id
        template = optuna.trial.create_trial(
            state=TrialState.RUNNING, params=params, distributions={key: distributions[key] for key in params},
            user_attrs={"cell": pair[0], "seed": pair[1], **attrs, "stored_late_for": number, **mine,
                        "ppid": os.getppid(), COMPLETING_ATTR: True})
        trial_id = self._storage.create_new_trial(self.study._study_id, template_trial=template)
        self._beat(trial_id)
        return trial_id

    def _settle(self, trial_id: int, value: float) -> Generator[str | None, None, Settled | None]:
        """Complete a trial marked `COMPLETING_ATTR`, or withdraw it, as `settle_verdict` says (a step at a time, as
        `_storing`). Returns how it settled; None when the trial was failed under it."""
        storage = self._storage
        deadline = time.monotonic() + 2 * self.timing.grace_seconds + self.timing.retry_seconds
        while True:
            trials = self.study.get_trials(deepcopy=False)
            own = next((t for t in trials if t._trial_id == trial_id), None)
            if own is None or own.state != TrialState.RUNNING:
                return Settled(True, own.number) if own is not None and own.state == TrialState.COMPLETE else None
            verdict, other = settle_verdict(own, trials)
            # Past the deadline the store it waits on hangs (its process frozen, not dead): this one withdraws,
            # which keeps the pair at most one COMPLETE trial (if that store never completes, the pair counts as
            # missing and runs again).
            if verdict == "wait" and time.monotonic() < deadline:
                self._beat(trial_id)  # a store that waits is alive: another process must not fail its trial
                yield BLOCKED
                continue
            yield None
            try:
                if verdict == "complete":
                    storage.set_trial_state_values(trial_id, state=TrialState.COMPLETE, values=[value])
                else:
                    storage.set_trial_user_attr(trial_id, "duplicate_of", other)
                    storage.set_trial_state_values(trial_id, state=TrialState.PRUNED)
            except optuna.exceptions.UpdateFinishedTrialError:  # failed under it
                return None if verdict == "complete" else Settled(False, other)
            return Settled(True, own.number) if verdict == "complete" else Settled(False, other)

    def _pending_path(self, claim: Claim) -> Path:
        return self.sweep_dir / PENDING_DIR / f"trial-{claim.number}.json"

    def _write_pending(self, path: Path, record: dict[str, Any]) -> None:
        try:
            path.parent.mkdir(exist_ok=True)
            tmp = path.with_suffix(".tmp")
            tmp.write_text(json.dumps(record) + "\n", encoding="utf-8")
            os.replace(tmp, path)
        except OSError as exc:
            if is_disk_full(exc):
                raise DiskFullError(str(path.parent), "no space left on the device while keeping a finished result; "
                               "free some space") from None
            raise

    def store_pending(self, targets: list[Pair],
                      distributions: dict[str, optuna.distributions.BaseDistribution] | None = None) -> int:
        """Store the results that earlier workers of this sweep folder kept in ``pending-results/`` because the
        storage was away; returns how many."""
        folder = self.sweep_dir / PENDING_DIR
        stored = 0
        wanted = set(targets)
        by_number = {t.number: t for t in self.trials()}
        for path in sorted(folder.glob("trial-*.json")) if folder.is_dir() else []:
            try:
                record = json.loads(path.read_text(encoding="utf-8"))
            except ValueError:  # torn by a crash while it was written: the run is simply run again
                path.unlink()
                continue
            pair = (int(record["cell"]), int(record["seed"]))
            trial = by_number.get(int(record["number"]))
            if pair in wanted and trial is not None and pair_of(trial) == pair:
                settled = self._call(lambda r=record, t=trial, p=pair: self._store(
                    r["number"], t._trial_id, p, r["value"], r["attrs"], r.get("params", {}), distributions or {}),
                    "storing a kept result")
                stored += _warn_dropped(int(record["number"]), pair, settled).stored
            path.unlink()
        return stored

    def fail(self, claim: Claim, **attrs: Any) -> None:
        """Mark the claim's trial FAIL with ``attrs`` saying why: ``error`` for a run that raised (it counts as
        failed), ``interrupted`` or ``died`` for a run that was stopped (its pair runs again)."""
        self._fail(self._call(lambda: self._storage.get_trial(claim.trial_id), "reading a trial"), attrs)

