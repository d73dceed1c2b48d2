"""An Optuna storage that outlasts a database restart: every call of an RDB storage retried while the server
is unreachable, as `harness.sweep.storage.storage_call` does for the sweep's own calls.

`harness tune` hands its storage to Optuna's ``study.optimize``, which makes the storage calls itself (ask,
parameters, intermediate values, user attributes, heartbeats, tell); wrapping the storage is the one place where
all of them can be retried. Definitions:

* A call is retried by `retry_unreachable` (tenacity; 0.25 s doubling to 5 s) while it raises an error
  `is_unreachable` accepts (a dropped connection, a server that refuses connections), for at most
  ``Timing.retry_seconds`` seconds; then `StorageUnavailableError`.
* Once one call has given up, every later call of the same process raises `StorageUnavailableError` at once:
  the outage has outlasted the bound, and Optuna's bookkeeping after a failed objective (tell, then
  ``get_trial``) would otherwise wait one bound per call before the worker can say so.
* Heartbeats (Optuna's thread) are retried the same way but never raise: a heartbeat the server missed is the
  grace period's business, and a traceback from that thread is no help to the user.
* A state change whose first attempt reached the server but whose reply was lost finds its trial finished on
  the retry (`UpdateFinishedTrialError`); when the trial holds exactly the state asked for, the call succeeded.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Container, Sequence
from typing import Any, TypeVar

from optuna.distributions import BaseDistribution
from optuna.exceptions import UpdateFinishedTrialError
from optuna.storages import BaseStorage
from optuna.storages._heartbeat import BaseHeartbeat
from optuna.study._frozen import FrozenStudy
from optuna.study._study_direction import StudyDirection
from optuna.trial import FrozenTrial, TrialState

from harness.sweep.storage import StorageUnavailableError, Timing, retry_unreachable
from harness.sweep.urls import mask_url

T = TypeVar("T")


class RetryingStorage(BaseStorage, BaseHeartbeat):
    """``inner`` (an `optuna.storages.RDBStorage`) with every call retried while its server is unreachable.

    Args:
        inner: the storage to wrap.
        url: its URL, for the error line (the password is masked).
        timing: the retry bound (`Timing.retry_seconds`, seconds).
    """

    def __init__(self, inner: BaseStorage, url: str, timing: Timing | None = None) -> None:
        self.inner = inner
        self.url = url
        self.seconds = (timing or Timing.from_env()).retry_seconds
        self.gave_up: StorageUnavailableError | None = None

    def _call(self, what: str, call: Callable[[], T]) -> T:
        if self.gave_up is not None:
            raise StorageUnavailableError(self.gave_up.where, self.gave_up.problem)
        try:
            return retry_unreachable(call, url=self.url, seconds=self.seconds, what=what)
        except StorageUnavailableError as exc:
            self.gave_up = exc
            raise

    # --- studies ------------------------------------------------------------------------------------------

    def create_new_study(self, directions: Sequence[StudyDirection], study_name: str | None = None) -> int:
        return self._call("creating the study", lambda: self.inner.create_new_study(directions, study_name))

    def delete_study(self, study_id: int) -> None:
        self._call("deleting the study", lambda: self.inner.delete_study(study_id))

    def set_study_user_attr(self, study_id: int, key: str, value: Any) -> None:
        self._call("writing the study", lambda: self.inner.set_study_user_attr(study_id, key, value))

    def set_study_system_attr(self, study_id: int, key: str, value: Any) -> None:
        self._call("writing the study", lambda: self.inner.set_study_system_attr(study_id, key, value))

    def get_study_id_from_name(self, study_name: str) -> int:
        return self._call("reading the study", lambda: self.inner.get_study_id_from_name(study_name))

    def get_study_name_from_id(self, study_id: int) -> str:
        return self._call("reading the study", lambda: self.inner.get_study_name_from_id(study_id))

    def get_study_directions(self, study_id: int) -> list[StudyDirection]:
        return self._call("reading the study", lambda: self.inner.get_study_directions(study_id))

    def get_study_user_attrs(self, study_id: int) -> dict[str, Any]:
        return self._call("reading the study", lambda: self.inner.get_study_user_attrs(study_id))

    def get_study_system_attrs(self, study_id: int) -> dict[str, Any]:
        return self._call("reading the study", lambda: self.inner.get_study_system_attrs(study_id))

    def get_all_studies(self) -> list[FrozenStudy]:
        return self._call("listing the studies", self.inner.get_all_studies)

    # --- trials -------------------------------------------------------------------------------------------

    def create_new_trial(self, study_id: int, template_trial: FrozenTrial | None = None) -> int:
        return self._call("starting a trial", lambda: self.inner.create_new_trial(study_id, template_trial))

    def set_trial_param(self, trial_id: int, param_name: str, param_value_internal: float,
                        distribution: BaseDistribution) -> None:
        self._call("writing a trial", lambda: self.inner.set_trial_param(
            trial_id, param_name, param_value_internal, distribution))

    def get_trial_id_from_study_id_trial_number(self, study_id: int, trial_number: int) -> int:
        return self._call("reading a trial", lambda: self.inner.get_trial_id_from_study_id_trial_number(
            study_id, trial_number))

    def set_trial_state_values(self, trial_id: int, state: TrialState,
                               values: Sequence[float] | None = None) -> bool:
        attempts = 0

        def call() -> bool:
            nonlocal attempts
            attempts += 1
            try:
                return self.inner.set_trial_state_values(trial_id, state, values)
            except UpdateFinishedTrialError:
                if attempts > 1 and self.inner.get_trial(trial_id).state == state:
                    return True  # the first attempt was stored; only its reply was lost
                raise

        return self._call("finishing a trial", call)

    def set_trial_intermediate_value(self, trial_id: int, step: int, intermediate_value: float) -> None:
        self._call("reporting a trial's progress", lambda: self.inner.set_trial_intermediate_value(
            trial_id, step, intermediate_value))

    def set_trial_user_attr(self, trial_id: int, key: str, value: Any) -> None:
        self._call("writing a trial", lambda: self.inner.set_trial_user_attr(trial_id, key, value))

    def set_trial_system_attr(self, trial_id: int, key: str, value: Any) -> None:
        self._call("writing a trial", lambda: self.inner.set_trial_system_attr(trial_id, key, value))

    def get_trial(self, trial_id: int) -> FrozenTrial:
        return self._call("reading a trial", lambda: self.inner.get_trial(trial_id))

    def get_all_trials(self, study_id: int, deepcopy: bool = True,
                       states: Container[TrialState] | None = None) -> list[FrozenTrial]:
        return self._call("reading the trials", lambda: self.inner.get_all_trials(study_id, deepcopy, states))

    def remove_session(self) -> None:
        self.inner.remove_session()

    # --- heartbeats (`optuna.storages._heartbeat.BaseHeartbeat`) --------------------------------------------

    def record_heartbeat(self, trial_id: int) -> None:
        with contextlib.suppress(StorageUnavailableError):  # the main thread's next call says so
            self._call("recording a heartbeat", lambda: self.inner.record_heartbeat(trial_id))

    def _get_stale_trial_ids(self, study_id: int) -> list[int]:
        return self._call("reading the trials", lambda: self.inner._get_stale_trial_ids(study_id))

    def get_heartbeat_interval(self) -> int | None:
        return self.inner.get_heartbeat_interval() if isinstance(self.inner, BaseHeartbeat) else None

    def get_heartbeat_stale_trial_callback(self) -> Callable[[Any, FrozenTrial], None] | None:
        inner = self.inner
        return inner.get_heartbeat_stale_trial_callback() if isinstance(inner, BaseHeartbeat) else None

    def __repr__(self) -> str:
        return f"RetryingStorage({mask_url(self.url)})"


def unavailable_in(exc: BaseException) -> StorageUnavailableError | None:
    """The `StorageUnavailableError` behind ``exc``, if any: Optuna's bookkeeping after a failed storage call
    can raise another error (an unbound local in its ``finally``) with the outage as its context."""
    seen: set[int] = set()
    current: BaseException | None = exc
    while current is not None and id(current) not in seen:
        if isinstance(current, StorageUnavailableError):
            return current
        seen.add(id(current))
        current = current.__cause__ or current.__context__
    return None
