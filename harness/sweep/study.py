"""A sweep as one Optuna study, behind one small adapter: every (cell, seed) is one trial, run exactly once.

`SweepStudy` is the only code that talks to Optuna's storage. It hands a worker a `Claim` (trial number, trial
id, cell, seed) and owns what keeps the promise "every (cell, seed) runs once, nothing finished is lost" under
faults:

* **Claims.** Trials carry ``cell`` and ``seed`` as user attributes. A worker claims a WAITING trial by moving it to
  RUNNING, which the storage does atomically. A claimed trial is dropped (PRUNED, ``duplicate_of``) if its (cell,
  seed) already has a COMPLETE trial or an earlier RUNNING one (two machines that enqueued the same missing pair).
* **Stale trials.** A RUNNING trial whose worker died is failed and its (cell, seed) enqueued again: on this host,
  when its recorded process is gone or a zombie; on any host, when its heartbeat (RDB storage, every
  `heartbeat_seconds`) is older than `grace_seconds` (Optuna's ``fail_stale_trials``).
* **Retry.** With an RDB storage, a call that fails because the server is unreachable is retried with backoff for
  `retry_seconds`; then `StorageUnavailableError`. Results that could not be stored wait in ``pending-results/`` of
  the sweep folder and are stored by the next start (`store_pending`).
* **Whole journal records.** The journal file is appended in whole records only (`WholeRecordJournal`); a torn
  tail left by a crash is set aside on the next start (`repair_journal`). A full disk is `DiskFullError`.

Timing knobs come from the environment so that tests (and operators) can shorten them; see `Timing`.
"""

from __future__ import annotations

import contextlib
import datetime
import errno
import json
import os
import re
import shutil
import socket
import threading
import time
import warnings
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

import optuna
from optuna.storages import BaseStorage, JournalStorage, RDBStorage
from optuna.storages.journal import JournalFileBackend, JournalFileOpenLock
from optuna.trial import FrozenTrial, TrialState

from harness.errors import ConfigError, storage_problem

JOURNAL_FILE = "study.journal"
PENDING_DIR = "pending-results"
#: The journal lock is taken away from a holder that kept it this many seconds (a dead process).
JOURNAL_LOCK_GRACE_SECONDS = 5

Pair = tuple[int, int]  # (cell index, seed)
T = TypeVar("T")

optuna.logging.set_verbosity(optuna.logging.WARNING)
# While the server is away, Optuna's RDB storage logs each failed query (many lines, the SQL included) before it
# raises; the retry here reports the outage in one line instead.
optuna.logging.get_logger("optuna.storages._rdb.storage").setLevel(optuna.logging.ERROR)


class SweepError(RuntimeError):
    """A fault of the sweep's surroundings (storage, disk) that ends it: one line, ``error: WHERE: problem``."""

    def __init__(self, where: str, problem: str) -> None:
        self.where, self.problem = where, problem
        super().__init__(self.line())

    def line(self) -> str:
        return f"error: {self.where}: {self.problem}"


class StorageUnavailableError(SweepError):
    """The study's storage did not answer within the retry bound."""


class DiskFullError(SweepError):
    """A write of the sweep (journal, run folder, table) found no space left on the device."""


def _env_seconds(name: str, default: float) -> float:
    raw = os.environ.get(name)
    if raw is None or raw == "":
        return default
    try:
        value = float(raw)
    except ValueError:
        raise ConfigError(name, "", f"must be a number of seconds, not {raw!r}.") from None
    if not value > 0 or value == float("inf"):
        raise ConfigError(name, "", f"must be a positive number of seconds, not {raw!r}.")
    return value


@dataclass(frozen=True)
class Timing:
    """Seconds that govern fault handling, from the environment (defaults in brackets).

    Attributes:
        heartbeat_seconds: between two heartbeats of a running trial, RDB storage
            (``GRIDNAV_HEARTBEAT_SECONDS``, 10).
        grace_seconds: without a heartbeat after which a RUNNING trial counts as dead; on this host also the age
            after which a trial claimed without recording its worker counts as dead
            (``GRIDNAV_HEARTBEAT_GRACE_SECONDS``, 60).
        retry_seconds: how long a storage call that cannot reach the server is retried
            (``GRIDNAV_STORAGE_RETRY_SECONDS``, 60).
    """

    heartbeat_seconds: int
    grace_seconds: int
    retry_seconds: float

    @classmethod
    def from_env(cls) -> Timing:
        # Optuna takes whole seconds for heartbeats; round up so that a 0.5 s setting still beats.
        timing = cls(heartbeat_seconds=max(1, round(_env_seconds("GRIDNAV_HEARTBEAT_SECONDS", 10))),
                     grace_seconds=max(1, round(_env_seconds("GRIDNAV_HEARTBEAT_GRACE_SECONDS", 60))),
                     retry_seconds=_env_seconds("GRIDNAV_STORAGE_RETRY_SECONDS", 60))
        if timing.heartbeat_seconds >= timing.grace_seconds:  # every healthy trial would be declared dead
            raise ConfigError("GRIDNAV_HEARTBEAT_SECONDS", "", f"must be less than GRIDNAV_HEARTBEAT_GRACE_SECONDS "
                              f"({timing.heartbeat_seconds} s >= {timing.grace_seconds} s, whole seconds): a "
                              "healthy trial would miss its grace between two heartbeats and be failed.")
        return timing


# --- URLs and their passwords ---------------------------------------------------------------------------------

def mask_url(url: str | None) -> str:
    """``url`` with its password (if any) replaced by ``***``, as SQLAlchemy renders it with ``hide_password``."""
    if url is None:
        return "journal file"
    try:
        import sqlalchemy

        parsed = sqlalchemy.engine.make_url(url)
    except Exception:  # not a URL SQLAlchemy parses: mask a "user:password@" part by hand
        return re.sub(r"(://[^/:@]*:)[^@/]*@", r"\1***@", url)
    return parsed.render_as_string(hide_password=True) if parsed.password is not None else url


def _password(url: str | None) -> str | None:
    if url is None:
        return None
    try:
        import sqlalchemy

        password = sqlalchemy.engine.make_url(url).password
    except Exception:
        found = re.search(r"://[^/:@]*:([^@/]*)@", url)
        password = found.group(1) if found else None
    return None if password in (None, "", "***") else str(password)


def url_to_save(url: str | None) -> str | None:
    """The form of ``url`` written into ``sweep.json``: the password masked, never stored."""
    return None if url is None else mask_url(url)


def url_to_open(saved: str | None) -> str | None:
    """A URL read back from ``sweep.json``: a masked password is dropped, so that the driver reads it from where
    PostgreSQL users keep it (``PGPASSWORD`` or ``~/.pgpass``)."""
    if saved is None or _password(saved) is not None or ":***@" not in saved:
        return saved
    import sqlalchemy

    return sqlalchemy.engine.make_url(saved).set(password=None).render_as_string(hide_password=False)


def scrub(text: str, url: str | None) -> str:
    """``text`` with the password of ``url`` masked wherever it occurs (driver messages may quote the URL)."""
    password = _password(url)
    if password and password in text:
        text = text.replace(password, "***")
    return text


# --- the journal file -----------------------------------------------------------------------------------------

def _is_disk_full(exc: BaseException) -> bool:
    return isinstance(exc, OSError) and exc.errno in (errno.ENOSPC, errno.EDQUOT)


class WholeRecordJournal(JournalFileBackend):
    """Optuna's journal file, appended in whole records only.

    Optuna writes a batch of records with one ``write`` and no undo: a full disk leaves a torn last line, and the
    next append lands on it, which makes every later record unreadable. Here a failed append (any error, a full
    disk included) cuts the file back to its length before the append, under the same lock.
    """

    def append_logs(self, logs: list[dict[str, Any]]) -> None:
        data = ("\n".join(json.dumps(log, separators=(",", ":")) for log in logs) + "\n").encode("utf-8")
        with _locked(self._lock):
            # Unbuffered, so that nothing is left in a buffer to be flushed (torn) when the file is closed.
            fd = os.open(self._file_path, os.O_WRONLY | os.O_APPEND)
            try:
                size = os.fstat(fd).st_size
                try:
                    view = memoryview(data)
                    while view:
                        view = view[os.write(fd, view):]
                    os.fsync(fd)
                except BaseException:
                    os.ftruncate(fd, size)  # truncating frees space, so it works on a full disk
                    raise
            finally:
                os.close(fd)


@contextlib.contextmanager
def _locked(lock: Any) -> Iterator[None]:
    lock.acquire()
    try:
        yield
    finally:
        lock.release()


def _journal_lock(path: Path) -> JournalFileOpenLock:
    return JournalFileOpenLock(str(path), grace_period=JOURNAL_LOCK_GRACE_SECONDS)


def _complete_records(data: bytes) -> tuple[list[bytes], bool]:
    """The journal's whole records (each a line of JSON ending in a newline), and whether anything was dropped.

    A line that does not parse is a torn record; if an older writer appended onto it, the intact record that
    follows the torn bytes on the same line is kept.
    """
    kept: list[bytes] = []
    dropped = False
    for line in data.splitlines(keepends=True):
        record = _parse_record(line)
        if record is None:
            dropped = True
            start = line.rfind(b'{"op_code"')
            record = _parse_record(line[start:]) if start > 0 else None
        if record is not None:
            kept.append(record)
    return kept, dropped


def _parse_record(line: bytes) -> bytes | None:
    if not line.endswith(b"\n"):
        return None
    try:
        json.loads(line)
    except ValueError:
        return None
    return line


def repair_journal(sweep_dir: Path) -> Path | None:
    """Set a torn journal aside: keep a copy as ``study.journal.torn-<UTC time>`` and cut the journal to its whole
    records. Returns the copy's path, or None when the journal was whole. Runs under the journal's lock, so a
    record another process is appending is never mistaken for a torn one."""
    path = sweep_dir / JOURNAL_FILE
    if not path.exists():
        return None
    with _locked(_journal_lock(path)):
        data = path.read_bytes()
        records, dropped = _complete_records(data)
        if not dropped:
            return None
        stamp = datetime.datetime.now(datetime.UTC).strftime("%Y%m%dT%H%M%S%fZ")
        copy = path.with_name(f"{JOURNAL_FILE}.torn-{stamp}")
        tmp = path.with_name(f"{JOURNAL_FILE}.repair")
        try:
            shutil.copyfile(path, copy)
            tmp.write_bytes(b"".join(records))
            os.replace(tmp, path)
        except OSError as exc:
            tmp.unlink(missing_ok=True)
            if _is_disk_full(exc):
                copy.unlink(missing_ok=True)
                raise DiskFullError(str(path), "its last record is torn and there is no space left on the device to "
                                    "set it aside; free some space") from None
            raise
    return copy


# --- opening the storage --------------------------------------------------------------------------------------

def _is_unreachable(exc: BaseException) -> bool:
    """True when ``exc`` (or what caused it) says the database server could not be reached or dropped the
    connection, as opposed to a bad request; Optuna wraps such errors in a StorageInternalError."""
    import sqlalchemy

    seen: set[int] = set()
    while exc is not None and id(exc) not in seen:
        seen.add(id(exc))
        if isinstance(exc, sqlalchemy.exc.OperationalError | sqlalchemy.exc.InterfaceError):
            return True
        if isinstance(exc, sqlalchemy.exc.DBAPIError) and exc.connection_invalidated:
            return True
        exc = exc.__cause__ or exc.__context__
    return False


def _is_creation_race(exc: BaseException) -> bool:
    """Two processes creating Optuna's tables on a fresh database at once: one loses with an IntegrityError
    (PostgreSQL's catalog) or a ProgrammingError (the table exists already)."""
    import sqlalchemy

    return isinstance(exc, sqlalchemy.exc.IntegrityError | sqlalchemy.exc.ProgrammingError)


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return f"{exc.__class__.__name__}: {text[0]}" if text else exc.__class__.__name__


def _cause_line(exc: BaseException) -> str:
    """The first line of what made the server unreachable (Optuna's StorageInternalError wraps it in a message
    about invalid data that would mislead here)."""
    import sqlalchemy

    cause: BaseException | None = exc
    while cause is not None:
        if isinstance(cause, sqlalchemy.exc.DBAPIError):
            return _first_line(cause)
        cause = cause.__cause__ or cause.__context__
    return _first_line(exc)


def _retrying(call: Callable[[], T], *, url: str | None, seconds: float, what: str,
              retry_if: Callable[[BaseException], bool] = _is_unreachable) -> T:
    """``call()``, again with backoff (0.25 s doubling to 5 s) while it raises an error ``retry_if`` accepts, for
    at most ``seconds``; then `StorageUnavailableError`."""
    deadline = time.monotonic() + seconds
    wait = 0.25
    while True:
        try:
            return call()
        except Exception as exc:
            if not retry_if(exc):
                raise
            if time.monotonic() + wait > deadline:
                raise StorageUnavailableError("--storage: " + mask_url(url), scrub(
                    f"the study storage did not answer for {seconds:g} s while {what} ({_cause_line(exc)})",
                    url)) from None
            time.sleep(wait)
            wait = min(2 * wait, 5.0)


def open_storage(url: str | None, sweep_dir: Path, *, timing: Timing | None = None,
                 wait_for_server: bool = False) -> BaseStorage:
    """The study's storage: a journal file in ``sweep_dir`` by default, or an RDB URL (PostgreSQL).

    An unreachable server is a `ConfigError` at once (a wrong URL is the likely cause) unless ``wait_for_server``
    (a worker joining a sweep whose server answered a moment ago), which retries for ``timing.retry_seconds``.
    A fresh database that another process is initialising at the same moment is always retried.
    """
    timing = timing or Timing.from_env()
    if url is None:
        path = str(sweep_dir / JOURNAL_FILE)
        try:
            return JournalStorage(WholeRecordJournal(path, lock_obj=_journal_lock(Path(path))))
        except OSError as exc:
            if _is_disk_full(exc):
                raise DiskFullError(path, "no space left on the device; free some space") from None
            raise
    if url.startswith("sqlite"):
        raise ConfigError("--storage", mask_url(url), "SQLite is not safe for parallel workers; use the default "
                          "journal file or a postgresql+psycopg2:// URL.")

    def connect() -> RDBStorage:
        with warnings.catch_warnings():  # heartbeats are "experimental" in Optuna; we rely on them knowingly
            warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
            return RDBStorage(url, heartbeat_interval=timing.heartbeat_seconds, grace_period=timing.grace_seconds,
                              engine_kwargs={"pool_pre_ping": True})

    def retry_if(exc: BaseException) -> bool:
        return _is_creation_race(exc) or (wait_for_server and _is_unreachable(exc))

    try:
        return _retrying(connect, url=url, seconds=timing.retry_seconds, what="opening it", retry_if=retry_if)
    except StorageUnavailableError:
        raise
    except Exception as exc:  # SQLAlchemy raises many kinds; the user needs one line
        raise ConfigError("--storage", mask_url(url), scrub(storage_problem(exc), url)) from None


# --- the trials -----------------------------------------------------------------------------------------------

def pair_of(trial: FrozenTrial) -> Pair | None:
    attrs = trial.user_attrs
    return (int(attrs["cell"]), int(attrs["seed"])) if "cell" in attrs and "seed" in attrs else None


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

    @property
    def pair(self) -> Pair:
        return (self.cell, self.seed)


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


def process_start(pid: int) -> str | None:
    """The kernel's start time of a living process ``pid`` (Linux ``/proc``), which tells a reused pid apart;
    None if there is no such process, or it is a zombie (dead, not yet reaped by its parent), or no ``/proc``."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    fields = stat.rsplit(")", 1)[1].split()
    return None if fields[0] in ("Z", "X", "x") else fields[19]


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
        study = _storage_call(lambda: _join_study(storage, name, fingerprint), url=url, sweep_dir=sweep_dir,
                              timing=timing, what="joining the study")
        return cls(study, url, sweep_dir, timing)

    def _call(self, call: Callable[[], T], what: str) -> T:
        return _storage_call(call, url=self.url, sweep_dir=self.sweep_dir, timing=self.timing, what=what)

    @property
    def _storage(self) -> BaseStorage:
        return self.study._storage

    def trials(self, states: tuple[TrialState, ...] | None = None) -> list[FrozenTrial]:
        return self._call(lambda: self.study.get_trials(deepcopy=False, states=states), "reading the trials")

    def progress(self, targets: list[Pair]) -> Progress:
        return progress_of(self.trials(), targets)

    def completed(self, targets: list[Pair]) -> dict[Pair, FrozenTrial]:
        """The COMPLETE trial of every finished target pair (the first, if a race ever made two)."""
        wanted = set(targets)
        done: dict[Pair, FrozenTrial] = {}
        for trial in self.trials(states=(TrialState.COMPLETE,)):
            pair = pair_of(trial)
            if pair in wanted and pair not in done:
                done[pair] = trial
        return done

    # --- stale trials and re-runs ----------------------------------------------------------------------------

    def _is_stale_here(self, trial: FrozenTrial) -> bool:
        """A RUNNING trial whose worker is known dead: claimed on this host by a process that no longer lives (or
        whose pid now belongs to another process), or claimed so long ago without recording its worker that the
        claimer must have died between the two writes."""
        attrs = trial.user_attrs
        if "pid" not in attrs:
            started = trial.datetime_start
            return started is not None and (datetime.datetime.now() - started).total_seconds() > \
                self.timing.grace_seconds
        if attrs.get("host") != socket.gethostname():
            return False
        return process_start(int(attrs["pid"])) != attrs.get("pid_start")

    def _set_failed(self, trial: FrozenTrial, attrs: dict[str, Any]) -> bool:
        def call() -> bool:
            with contextlib.suppress(optuna.exceptions.UpdateFinishedTrialError):
                for key, value in attrs.items():
                    self._storage.set_trial_user_attr(trial._trial_id, key, value)
                return self._storage.set_trial_state_values(trial._trial_id, state=TrialState.FAIL)
            return False

        return self._call(call, "failing a trial")

    def fail_stale(self) -> None:
        """Fail RUNNING trials whose worker is dead (this host: by pid; any host: by heartbeat, RDB storage)."""
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
            self._call(lambda: optuna.storages.fail_stale_trials(self.study), "failing stale trials")
        for trial in self.trials(states=(TrialState.RUNNING,)):
            if self._is_stale_here(trial):
                self._set_failed(trial, {})

    def fail_workers(self, pids: dict[int, str], attrs: dict[str, Any]) -> list[Pair]:
        """Fail the RUNNING trials that worker processes of this host claimed (``pids``: pid -> its start time),
        with ``attrs`` saying why (not ``error``: their pairs count as missing and run again). Returns their
        pairs."""
        host = socket.gethostname()
        failed = []
        for trial in self.trials(states=(TrialState.RUNNING,)):
            a = trial.user_attrs
            if a.get("host") == host and a.get("pid") in pids and a.get("pid_start") == pids[a["pid"]]:
                self._set_failed(trial, attrs)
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
        pair = pair_of(claimed)
        for other in self.trials():
            if other.number == claimed.number or pair_of(other) != pair:
                continue
            if other.state == TrialState.COMPLETE or (
                    other.state == TrialState.RUNNING and other.number < claimed.number):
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
               distributions: dict[str, optuna.distributions.BaseDistribution] | None = None) -> None:
        """Store the run's results on its trial (``attrs`` as user attributes, the cell's swept ``params`` with
        their ``distributions``) and mark it COMPLETE.

        If the server does not answer, the results are first kept in ``pending-results/`` of the sweep folder and
        removed once stored, so that a storage that stays away past the retry bound loses nothing: the next
        start stores them (`store_pending`).
        """
        params, distributions = params or {}, distributions or {}

        def store() -> None:
            self._store(claim.number, claim.trial_id, claim.pair, value, attrs, params, distributions)

        if self.url is not None:
            try:
                return store()
            except Exception as exc:
                if not _is_unreachable(exc):
                    raise
            pending = self._pending_path(claim)
            record = {"number": claim.number, "cell": claim.cell, "seed": claim.seed, "value": value,
                      "attrs": attrs, "params": params}
            self._write_pending(pending, record)
            self._call(store, "storing a result")
            pending.unlink(missing_ok=True)
            return None
        return self._call(store, "storing a result")

    def _store(self, number: int, trial_id: int, pair: Pair, value: float, attrs: dict[str, Any],
               params: dict[str, Any], distributions: dict[str, optuna.distributions.BaseDistribution]) -> None:
        storage = self._storage
        params = {key: param_value(val) for key, val in params.items() if key in distributions}
        try:
            if storage.get_trial(trial_id).state == TrialState.RUNNING:
                for key, val in attrs.items():
                    storage.set_trial_user_attr(trial_id, key, val)
                for key, val in params.items():
                    storage.set_trial_param(trial_id, key, distributions[key].to_internal_repr(val),
                                            distributions[key])
                storage.set_trial_state_values(trial_id, state=TrialState.COMPLETE, values=[value])
                return
        except optuna.exceptions.UpdateFinishedTrialError:
            pass
        # The trial was failed meanwhile (its heartbeat stopped during an outage): keep the result as a new
        # COMPLETE trial of its pair, unless the pair was run again and finished already.
        if any(pair_of(t) == pair for t in self.study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,))):
            return
        self.study.add_trial(optuna.trial.create_trial(
            value=value, params=params, distributions={key: distributions[key] for key in params},
            user_attrs={"cell": pair[0], "seed": pair[1], **attrs, "stored_late_for": number}))

    def _pending_path(self, claim: Claim) -> Path:
        return self.sweep_dir / PENDING_DIR / f"trial-{claim.number}.json"

    def _write_pending(self, path: Path, record: dict[str, Any]) -> None:
        try:
            path.parent.mkdir(exist_ok=True)
            tmp = path.with_suffix(".tmp")
            tmp.write_text(json.dumps(record) + "\n", encoding="utf-8")
            os.replace(tmp, path)
        except OSError as exc:
            if _is_disk_full(exc):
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
                self._call(lambda r=record, t=trial, p=pair: self._store(
                    r["number"], t._trial_id, p, r["value"], r["attrs"], r.get("params", {}), distributions or {}),
                    "storing a kept result")
                stored += 1
            path.unlink()
        return stored

    def fail(self, claim: Claim, **attrs: Any) -> None:
        """Mark the claim's trial FAIL with ``attrs`` saying why: ``error`` for a run that raised (it counts as
        failed), ``interrupted`` or ``died`` for a run that was stopped (its pair runs again)."""
        self._set_failed(self._call(lambda: self._storage.get_trial(claim.trial_id), "reading a trial"), attrs)


def _where(url: str | None, sweep_dir: Path) -> str:
    return "--storage: " + mask_url(url) if url else str(sweep_dir / JOURNAL_FILE)


def _storage_call(call: Callable[[], T], *, url: str | None, sweep_dir: Path, timing: Timing, what: str) -> T:
    """One storage call: retried while an RDB server is unreachable; a full disk becomes `DiskFullError`."""
    try:
        if url is None:
            return call()
        return _retrying(call, url=url, seconds=timing.retry_seconds, what=what)
    except OSError as exc:
        if _is_disk_full(exc):
            raise DiskFullError(_where(url, sweep_dir),
                                f"no space left on the device while {what}; free some space") from None
        raise


def _join_study(storage: BaseStorage, name: str, fingerprint: str) -> optuna.Study:
    try:
        study = optuna.create_study(study_name=name, storage=storage, direction="minimize")
        study.set_user_attr("fingerprint", fingerprint)
        name_metric(study, METRIC_NAME)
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
    if study.metric_names is None:  # a study made before the objective had a name
        name_metric(study, METRIC_NAME)
    return study


def fail_running(study: optuna.Study, attr: str, value: str, attrs: dict[str, Any]) -> int:
    """Fail the RUNNING trials of ``study`` whose user attribute ``attr`` is ``value`` (``harness tune``'s worker
    name), with the user attributes ``attrs`` saying why; return how many. A trial that finished meanwhile is
    left as it is."""
    failed = 0
    for trial in study.get_trials(deepcopy=False, states=(TrialState.RUNNING,)):
        if trial.user_attrs.get(attr) != value:
            continue
        with contextlib.suppress(optuna.exceptions.UpdateFinishedTrialError):
            for key, item in attrs.items():
                study._storage.set_trial_user_attr(trial._trial_id, key, item)
            failed += study._storage.set_trial_state_values(trial._trial_id, state=TrialState.FAIL)
    return failed


def name_metric(study: optuna.Study, name: str) -> None:
    """Name the study's objective ``name`` (optuna-dashboard and ``trials_dataframe`` show it)."""
    with warnings.catch_warnings():  # set_metric_names is "experimental" in Optuna
        warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
        study.set_metric_names([name])
