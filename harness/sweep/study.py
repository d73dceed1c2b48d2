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
  ends with one COMPLETE trial in every order of the two stores' steps (``tests/sweep/test_exactly_once.py``), whichever
  process stores second (a re-run or a late result) is dropped, and a store never waits on a lower-numbered one,
  so no two stores wait on each other. A reader that finds two COMPLETE trials of a pair (a study written before
  this rule) takes the lowest-numbered one (`SweepStudy.completed`).
"""

from __future__ import annotations

import contextlib
import os
import signal
import socket
import threading
import warnings
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any, TypeVar

import optuna
from optuna.storages import BaseStorage
from optuna.trial import FrozenTrial, TrialState

from harness.config.errors import ConfigError
from harness.sweep.result_store import ResultStore
from harness.sweep.storage import (
    Timing,
    join_study,
    open_storage,
    storage_call,
    storage_place,
)
from harness.sweep.trial_state import (
    COMPLETING_ATTR,
    Claim,
    Pair,
    Progress,
    claimed_long_ago,
    lineage,
    orphaned,
    pair_of,
    process_start,
    progress_of,
    result_matches,
    statuses,
)

T = TypeVar("T")










#: The study's objective, by name (``Study.set_metric_names``): a trial's convergence episode, or twice the
#: episode budget for a run that never converged (see ``harness.sweep.launch.objective_value``).
METRIC_NAME = "convergence_episode"































def fail_trial(storage: BaseStorage, trial: FrozenTrial, attrs: dict[str, Any]) -> bool:
    """Mark ``trial`` FAIL, with the user attributes ``attrs`` saying why; False when it had finished meanwhile
    (it is then left as it is). One call to the storage, not retried: callers that retry wrap it."""
    with contextlib.suppress(optuna.exceptions.UpdateFinishedTrialError):
        for key, value in attrs.items():
            storage.set_trial_user_attr(trial._trial_id, key, value)
        return storage.set_trial_state_values(trial._trial_id, state=TrialState.FAIL)
    return False


def trial_id_of(trial: FrozenTrial) -> int:
    """The storage's id of ``trial`` (Optuna keeps it private; this module is the one that reads it)."""
    return trial._trial_id


class SweepStudy(ResultStore):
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
    def backend(self) -> BaseStorage:
        """The study's storage (Optuna's, behind its cache)."""
        return self.study._storage

    @property
    def study_id(self) -> int:
        """The storage's id of the study."""
        return self.study._study_id

    @staticmethod
    def trial_id_of(trial: FrozenTrial) -> int:
        """`trial_id_of`, for the methods this class inherits."""
        return trial_id_of(trial)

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
        if orphaned(attrs):  # alive, but its sweep died: it would hold its trial for good
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGKILL)
            server = attrs.get("server_pid")
            if server is not None and server != attrs.get("sweep_pid") and \
                    process_start(int(server)) == attrs.get("server_start"):
                with contextlib.suppress(ProcessLookupError):  # the dead sweep's fork server, stopped with it
                    os.kill(int(server), signal.SIGKILL)
            return True
        return False

    def _fail(self, trial: FrozenTrial, attrs: dict[str, Any]) -> bool:
        """`fail_trial`, retried while the server is away."""
        return self._call(lambda: fail_trial(self.backend, trial, attrs), "failing a trial")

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
        storage, trial_id = self.backend, trial._trial_id
        try:
            if not storage.set_trial_state_values(trial_id, state=TrialState.RUNNING):
                return None
        except optuna.exceptions.UpdateFinishedTrialError:
            return None
        self._beat(trial_id)  # at once, so that another host can tell when this worker dies from now on
        storage.set_trial_user_attr(trial_id, "host", socket.gethostname())
        storage.set_trial_user_attr(trial_id, "pid_start", process_start(os.getpid()))
        for key, value in lineage().items():
            storage.set_trial_user_attr(trial_id, key, value)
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
            self.backend.record_heartbeat(trial_id)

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
                    if self.backend.get_trial(claim.trial_id).state != TrialState.RUNNING:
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










    def fail(self, claim: Claim, **attrs: Any) -> None:
        """Mark the claim's trial FAIL with ``attrs`` saying why: ``error`` for a run that raised (it counts as
        failed), ``interrupted`` or ``died`` for a run that was stopped (its pair runs again)."""
        self._fail(self._call(lambda: self.backend.get_trial(claim.trial_id), "reading a trial"), attrs)

