"""The storage retry: its bound and backoff (`harness.sweep.storage.retry_unreachable`), its one-line error, the
storage wrapper ``harness tune`` hands to Optuna (`harness.sweep.retrying.RetryingStorage`) and the wait for a
joined study's fingerprint.

No server here: an outage is a call that raises SQLAlchemy's OperationalError, and a fake clock (``time.monotonic``
and ``time.sleep``) makes a 60 s bound take no time. The fault tests (tests/faults, tests/sweep/
test_sweep_postgres.py) stop a real PostgreSQL server.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from types import SimpleNamespace
from typing import Any

import optuna
import pytest
import sqlalchemy
from optuna.exceptions import UpdateFinishedTrialError
from optuna.trial import TrialState

from harness.config.errors import ConfigError
from harness.sweep.retrying import RetryingStorage
from harness.sweep.storage import StorageUnavailableError, Timing, join_study, retry_unreachable

URL = "postgresql+psycopg2://gridnav:secret@db.example:5432/sweeps"
LINE_START = "error: --storage: postgresql+psycopg2://gridnav:***@db.example:5432/sweeps: the study storage did not "


class FakeClock:
    """``time.monotonic`` and ``time.sleep`` of a test: sleeping advances the clock at once and is recorded."""

    def __init__(self) -> None:
        self.now = 0.0
        self.sleeps: list[float] = []
        self.on_sleep: Callable[[], None] = lambda: None

    def monotonic(self) -> float:
        return self.now

    def sleep(self, seconds: float) -> None:
        self.sleeps.append(seconds)
        self.now += seconds
        self.on_sleep()


@pytest.fixture
def clock(monkeypatch) -> FakeClock:
    fake = FakeClock()
    monkeypatch.setattr(time, "monotonic", fake.monotonic)
    monkeypatch.setattr(time, "sleep", fake.sleep)
    return fake


def outage() -> sqlalchemy.exc.OperationalError:
    """What psycopg2 raises through SQLAlchemy while the server is down."""
    return sqlalchemy.exc.OperationalError("SELECT 1", {}, Exception("connection refused"))


class Calls:
    """A storage call that fails with ``errors`` in turn, then returns ``value``; ``starts`` are the clock's
    readings at each attempt."""

    def __init__(self, clock: FakeClock, errors: list[BaseException], value: Any = None) -> None:
        self.clock, self.errors, self.value = clock, list(errors), value
        self.starts: list[float] = []

    def __call__(self) -> Any:
        self.starts.append(self.clock.now)
        if self.errors:
            raise self.errors.pop(0)
        return self.value


def test_an_unreachable_server_is_retried_with_doubling_backoff_for_the_bound(clock):
    call = Calls(clock, [outage()] * 1000)
    with pytest.raises(StorageUnavailableError) as raised:
        retry_unreachable(call, url=URL, seconds=60, what="reading a trial")
    assert clock.sleeps == [0.25, 0.5, 1.0, 2.0, 4.0] + [5.0] * 10
    assert call.starts[-1] == 57.75  # the next attempt, at 62.75 s, would start past the bound
    assert len(call.starts) == 16
    assert raised.value.line() == LINE_START + "answer for 60 s while reading a trial (OperationalError: " \
        "(builtins.Exception) connection refused)"
    assert raised.value.__suppress_context__


def test_no_attempt_starts_after_the_bound_counting_the_wait_before_it(clock):
    call = Calls(clock, [outage()] * 10)
    with pytest.raises(StorageUnavailableError, match="did not answer for 1 s while opening it"):
        retry_unreachable(call, url=URL, seconds=1.0, what="opening it")
    assert call.starts == [0.0, 0.25, 0.75]  # a wait of 1 s more would end at 1.75 s


def test_a_call_that_answers_after_an_outage_returns_its_value(clock):
    call = Calls(clock, [outage(), outage()], value=42)
    assert retry_unreachable(call, url=URL, seconds=60, what="reading a trial") == 42
    assert clock.sleeps == [0.25, 0.5]


def test_an_error_that_is_no_outage_is_raised_as_it_is_at_once(clock):
    error = sqlalchemy.exc.IntegrityError("INSERT", {}, Exception("duplicate key"))
    call = Calls(clock, [error], value=1)
    with pytest.raises(sqlalchemy.exc.IntegrityError) as raised:
        retry_unreachable(call, url=URL, seconds=60, what="starting a trial")
    assert raised.value is error
    assert (len(call.starts), clock.sleeps) == (1, [])


def test_retry_if_chooses_which_errors_are_retried(clock):
    error = sqlalchemy.exc.ProgrammingError("CREATE TABLE", {}, Exception("relation exists"))
    call = Calls(clock, [error, error], value="storage")
    retried = retry_unreachable(call, url=URL, seconds=60, what="opening it",
                                retry_if=lambda exc: isinstance(exc, sqlalchemy.exc.ProgrammingError))
    assert (retried, clock.sleeps) == ("storage", [0.25, 0.5])


def test_a_keyboard_interrupt_is_never_retried(clock):
    call = Calls(clock, [KeyboardInterrupt()])
    with pytest.raises(KeyboardInterrupt):
        retry_unreachable(call, url=URL, seconds=60, what="reading a trial", retry_if=lambda exc: True)
    assert clock.sleeps == []


# --- the storage harness tune hands to Optuna ---------------------------------------------------------------


class DownStorage:
    """An RDB storage whose server is down: every call is an outage; ``calls`` counts them."""

    def __init__(self) -> None:
        self.calls = 0

    def get_trial(self, trial_id: int) -> Any:
        self.calls += 1
        raise outage()

    def record_heartbeat(self, trial_id: int) -> None:
        self.calls += 1
        raise outage()


TIMING = Timing(heartbeat_seconds=1, grace_seconds=3, retry_seconds=1.0)


def test_once_a_call_gave_up_every_later_call_gives_up_at_once(clock):
    inner = DownStorage()
    storage = RetryingStorage(inner, URL, TIMING)
    with pytest.raises(StorageUnavailableError, match="did not answer for 1 s while reading a trial"):
        storage.get_trial(1)
    assert inner.calls == 3
    with pytest.raises(StorageUnavailableError, match="did not answer for 1 s while reading a trial"):
        storage.get_trial(2)
    assert inner.calls == 3


def test_a_heartbeat_the_server_missed_raises_nothing(clock):
    inner = DownStorage()
    RetryingStorage(inner, URL, TIMING).record_heartbeat(1)
    assert (inner.calls, clock.sleeps) == (3, [0.25, 0.5])


def test_a_finished_trial_whose_reply_was_lost_counts_as_finished(clock):
    class LostReply:
        def __init__(self) -> None:
            self.errors: list[BaseException] = [outage(), UpdateFinishedTrialError("finished")]

        def set_trial_state_values(self, trial_id: int, state: TrialState, values: Any = None) -> bool:
            raise self.errors.pop(0)

        def get_trial(self, trial_id: int) -> Any:
            return SimpleNamespace(state=TrialState.COMPLETE)

    storage = RetryingStorage(LostReply(), URL, TIMING)
    assert storage.set_trial_state_values(1, TrialState.COMPLETE, [0.5]) is True


def test_a_trial_finished_before_the_first_attempt_is_still_an_error(clock):
    class Finished:
        def set_trial_state_values(self, trial_id: int, state: TrialState, values: Any = None) -> bool:
            raise UpdateFinishedTrialError("finished")

    with pytest.raises(UpdateFinishedTrialError):
        RetryingStorage(Finished(), URL, TIMING).set_trial_state_values(1, TrialState.COMPLETE, [0.5])


# --- joining a study whose creator has not set its fingerprint yet -------------------------------------------


def test_a_joined_study_is_checked_once_its_creator_sets_the_fingerprint(clock):
    storage = optuna.storages.InMemoryStorage()
    study = optuna.create_study(study_name="sweep", storage=storage)  # created; its fingerprint comes later
    clock.on_sleep = lambda: len(clock.sleeps) == 3 and study.set_user_attr("fingerprint", "other")
    with pytest.raises(ConfigError, match="holds a different sweep"):
        join_study(storage, "sweep", "mine", "metric")
    assert clock.sleeps == [0.1, 0.1, 0.1]


def test_a_study_without_a_fingerprint_is_read_100_times_then_joined(clock):
    storage = optuna.storages.InMemoryStorage()
    optuna.create_study(study_name="sweep", storage=storage)
    assert join_study(storage, "sweep", "mine", "metric").study_name == "sweep"
    assert clock.sleeps == [0.1] * 99
