"""The storage of a sweep's (or a search's) Optuna study, and the folder it lives in.

Everything here is plumbing below the claim protocol (`harness.sweep.study`) and ``harness tune``:

* **URLs.** A PostgreSQL URL's password is masked wherever the harness writes or prints it (`mask_url`,
  `url_to_save`, `scrub`); a masked URL is opened without it (`url_to_open`), never with the mask as the password.
* **Whole journal records.** The journal file is appended in whole records only (`WholeRecordJournal`); a torn
  tail left by a crash is set aside on the next start (`repair_journal`); a damaged record in the middle is an
  error naming its line. Reports read a journal without its lock (`ReadOnlyJournal`). A full disk is
  `DiskFullError`.
* **Retry.** With an RDB storage, a call that fails because the server is unreachable is retried with backoff for
  `Timing.retry_seconds` (tenacity: `retry_unreachable`); then `StorageUnavailableError` (`storage_call`,
  `open_storage`).
* **Studies and trials.** Joining a study that must hold one sweep (`join_study`), naming its objective
  (`name_metric`).
* **The output folder.** Files written whole or not at all (`write_file`); ``--out`` refused unless new, empty or
  the same sweep's or search's (`check_out_folder`).

Timing knobs come from the environment so that tests (and operators) can shorten them; see `Timing`.
"""

from __future__ import annotations

import contextlib
import datetime
import errno
import json
import os
import shutil
import sys
import warnings
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NoReturn, TypeVar

import optuna
import tenacity
from optuna.storages import BaseStorage, JournalStorage, RDBStorage
from optuna.storages.journal import BaseJournalBackend, JournalFileBackend, JournalFileOpenLock

from harness.config.errors import ConfigError, storage_problem
from harness.core.files import atomic_write_bytes
from harness.sweep.urls import mask_url, scrub, url_to_open

JOURNAL_FILE = "study.journal"
#: The journal lock is taken away from a holder that kept it this many seconds (a dead process).
JOURNAL_LOCK_GRACE_SECONDS = 5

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


#: The least number of heartbeats a grace must hold (`Timing`): a grace of G s needs heartbeats every G/3 s or
#: more often, so that one late beat (a loaded machine, a slow query) does not fail a healthy trial.
BEATS_PER_GRACE = 3


@dataclass(frozen=True)
class Timing:
    """Seconds that govern fault handling, from the environment (defaults in brackets). A grace shorter than
    `BEATS_PER_GRACE` heartbeats is refused (`ConfigError`, exit 2), so that the smallest grace is 3 s.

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
        if timing.grace_seconds < BEATS_PER_GRACE * timing.heartbeat_seconds:
            raise ConfigError("GRIDNAV_HEARTBEAT_SECONDS", "", f"must be at most GRIDNAV_HEARTBEAT_GRACE_SECONDS "
                              f"/ {BEATS_PER_GRACE} ({timing.heartbeat_seconds} s against "
                              f"{timing.grace_seconds} s, whole seconds): with fewer than {BEATS_PER_GRACE} "
                              "heartbeats in its grace, one late beat of a healthy trial would have it failed.")
        return timing


# --- the journal file -----------------------------------------------------------------------------------------

def is_disk_full(exc: BaseException) -> bool:
    """Whether ``exc`` says the device (or the user's quota) has no space left."""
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


class ReadOnlyJournal(BaseJournalBackend):
    """A journal file read without its lock and never written: what reports read (a read-only folder, a copy).

    Records are read as `repair_journal` would keep them: a torn last record is left out; damage in the middle
    is a `ConfigError` naming the line.
    """

    def __init__(self, path: Path) -> None:
        self._path = path

    def read_logs(self, log_number_from: int) -> Iterator[dict[str, Any]]:
        try:
            data = self._path.read_bytes()
        except FileNotFoundError:
            raise ConfigError(str(self._path), "", "not found: the sweep folder holds no journal.") from None
        records, _ = _complete_records(data, self._path)
        for record in records[log_number_from:]:
            yield json.loads(record)

    def append_logs(self, logs: list[dict[str, Any]]) -> None:
        raise ConfigError(str(self._path), "", "is opened read-only here; nothing may be written to it.")


@contextlib.contextmanager
def _locked(lock: Any) -> Iterator[None]:
    lock.acquire()
    try:
        yield
    finally:
        lock.release()


def _journal_lock(path: Path) -> JournalFileOpenLock:
    return JournalFileOpenLock(str(path), grace_period=JOURNAL_LOCK_GRACE_SECONDS)


def _complete_records(data: bytes, path: Path) -> tuple[list[bytes], bool]:
    """The journal's whole records (each a line of JSON ending in a newline), and whether a torn one was dropped.

    Only a torn record may be dropped: the last line cut short by a crash, or the torn bytes that an older writer
    appended a whole record onto (that record is kept). A line in the middle that does not parse is damage, not a
    tear: dropping it would shift every later trial id, and results would land on other (cell, seed) pairs. It is
    a `ConfigError` naming the line.
    """
    kept: list[bytes] = []
    dropped = False
    lines = data.splitlines(keepends=True)
    for number, line in enumerate(lines, start=1):
        record = _parse_record(line)
        if record is None:
            start = line.rfind(b'{"op_code"')
            record = _parse_record(line[start:]) if start > 0 else None
            if record is None and number < len(lines):
                raise ConfigError(str(path), f"line {number}", "is damaged (not a whole JSON record) in the middle "
                                  "of the journal, so the trials after it cannot be trusted; restore the file from "
                                  "a copy or run the sweep into a new --out.")
            dropped = True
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
        records, dropped = _complete_records(data, path)
        if not dropped:
            return None
        stamp = datetime.datetime.now(datetime.UTC).strftime("%Y%m%dT%H%M%S%fZ")
        copy = path.with_name(f"{JOURNAL_FILE}.torn-{stamp}")
        tmp = path.with_name(f"{JOURNAL_FILE}.repair")
        try:
            shutil.copyfile(path, copy)
            atomic_write_bytes(path, b"".join(records), tmp=tmp)
        except OSError as exc:
            if is_disk_full(exc):
                copy.unlink(missing_ok=True)
                raise DiskFullError(str(path), "its last record is torn and there is no space left on the device to "
                                    "set it aside; free some space") from None
            raise
    return copy


def repair_and_warn(folder: Path) -> None:
    """`repair_journal` of a sweep's or a search's folder, saying on stderr what it set aside."""
    torn = repair_journal(folder)
    if torn is not None:
        print(f"warning: {folder / JOURNAL_FILE}: its last record was torn (a crash or a full disk); the whole "
              f"records are kept, the original is saved as {torn.name}", file=sys.stderr)


# --- opening the storage --------------------------------------------------------------------------------------

def is_unreachable(exc: BaseException) -> bool:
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


#: The backoff between two attempts of a storage call that cannot reach its server: 0.25 s, doubling up to 5 s.
RETRY_BACKOFF = tenacity.wait_exponential(multiplier=0.25, max=5.0)


def retry_unreachable(call: Callable[[], T], *, url: str | None, seconds: float, what: str,
                      retry_if: Callable[[BaseException], bool] = is_unreachable) -> T:
    """``call()``, again after `RETRY_BACKOFF` while it raises an error (an `Exception`) that ``retry_if``
    accepts; no attempt starts after ``seconds`` from the first one, counting the wait before it: then
    `StorageUnavailableError`. An error ``retry_if`` refuses is raised as it is."""

    def give_up(state: tenacity.RetryCallState) -> NoReturn:
        assert state.outcome is not None  # tenacity gives up after a failed attempt, whose error this is
        raise StorageUnavailableError("--storage: " + mask_url(url), scrub(
            f"the study storage did not answer for {seconds:g} s while {what} "
            f"({_cause_line(state.outcome.exception())})", url)) from None

    retrying = tenacity.Retrying(
        retry=tenacity.retry_if_exception(lambda exc: isinstance(exc, Exception) and retry_if(exc)),
        wait=RETRY_BACKOFF, stop=tenacity.stop_before_delay(seconds), retry_error_callback=give_up)
    return retrying(call)


def open_storage(url: str | None, sweep_dir: Path, *, timing: Timing | None = None,
                 wait_for_server: bool = False, read_only: bool = False) -> BaseStorage:
    """The study's storage: a journal file in ``sweep_dir`` by default, or an RDB URL (PostgreSQL).

    ``read_only``: a journal is read without taking its lock or creating anything (`ReadOnlyJournal`), so that a
    report reads a sweep folder on a read-only disk.

    An unreachable server is a `ConfigError` at once (a wrong URL is the likely cause) unless ``wait_for_server``
    (a worker joining a sweep whose server answered a moment ago), which retries for ``timing.retry_seconds``.
    A fresh database that another process is initialising at the same moment is always retried.
    """
    timing = timing or Timing.from_env()
    url = url_to_open(url)  # a masked password (a resume line's URL) is never sent as the password
    if url is None and read_only:
        return JournalStorage(ReadOnlyJournal(sweep_dir / JOURNAL_FILE))
    if url is None:
        path = str(sweep_dir / JOURNAL_FILE)
        try:
            return JournalStorage(WholeRecordJournal(path, lock_obj=_journal_lock(Path(path))))
        except OSError as exc:
            if is_disk_full(exc):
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
        return _is_creation_race(exc) or (wait_for_server and is_unreachable(exc))

    try:
        return retry_unreachable(connect, url=url, seconds=timing.retry_seconds, what="opening it", retry_if=retry_if)
    except StorageUnavailableError:
        raise
    except Exception as exc:  # SQLAlchemy raises many kinds; the user needs one line
        raise ConfigError("--storage", mask_url(url), scrub(storage_problem(exc), url)) from None




def storage_place(url: str | None, sweep_dir: Path) -> str:
    """Where a study lives, as an error line names it: the masked URL, or the journal file."""
    return "--storage: " + mask_url(url) if url else str(sweep_dir / JOURNAL_FILE)


def storage_call(call: Callable[[], T], *, url: str | None, sweep_dir: Path, timing: Timing, what: str) -> T:
    """One storage call: retried while an RDB server is unreachable; a full disk becomes `DiskFullError`."""
    try:
        if url is None:
            return call()
        return retry_unreachable(call, url=url, seconds=timing.retry_seconds, what=what)
    except OSError as exc:
        if is_disk_full(exc):
            raise DiskFullError(storage_place(url, sweep_dir),
                                f"no space left on the device while {what}; free some space") from None
        raise


# --- studies and trials ---------------------------------------------------------------------------------------

def join_study(storage: BaseStorage, name: str, fingerprint: str, metric: str, url: str | None = None,
               sweep_dir: Path | None = None) -> optuna.Study:
    """Create the study ``name`` (objective ``metric``, minimised) holding the sweep of ``fingerprint``, or join it
    if it exists; a study of that name that holds a different sweep is a `ConfigError` naming where it lives
    (``url``, else the journal in ``sweep_dir``)."""
    try:
        study = optuna.create_study(study_name=name, storage=storage, direction="minimize")
        study.set_user_attr("fingerprint", fingerprint)
        name_metric(study, metric)
        return study
    except optuna.exceptions.DuplicatedStudyError:
        study = optuna.load_study(study_name=name, storage=storage)
    found = _fingerprint_of(study)
    if found not in (None, fingerprint):
        where = storage_place(url, sweep_dir) if url is not None or sweep_dir is not None else "--storage"
        fix = "rename the sweep or use another --storage" if url is not None else \
            "the spec was edited since this folder ran it: run it into a new --out, or restore the spec"
        raise ConfigError(where, name, f"the study of this name holds a different sweep (its cells' configs "
                          f"differ); {fix}.")
    if study.metric_names is None:  # a study made before the objective had a name
        name_metric(study, metric)
    return study


def _fingerprint_of(study: optuna.Study) -> str | None:
    """The fingerprint of the sweep ``study`` holds: read up to 100 times, 0.1 s apart, while it is unset (its
    creator sets it right after creating the study); None if it is still unset then (a study made without one)."""
    reading = tenacity.Retrying(retry=tenacity.retry_if_result(lambda found: found is None),
                                wait=tenacity.wait_fixed(0.1), stop=tenacity.stop_after_attempt(100),
                                retry_error_callback=lambda state: None)
    return reading(lambda: study.user_attrs.get("fingerprint"))


def name_metric(study: optuna.Study, name: str) -> None:
    """Name the study's objective ``name`` (optuna-dashboard and ``trials_dataframe`` show it)."""
    with warnings.catch_warnings():  # set_metric_names is "experimental" in Optuna
        warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
        study.set_metric_names([name])
