"""Storing a run's result on its trial, exactly once per (cell, seed) whatever the interleaving (`ResultStore`,
the half of `harness.sweep.study.SweepStudy` that finishes trials).

Optuna's storages have no compare-and-set on "this pair has no COMPLETE trial"; what they guarantee is that a
finished trial never changes state. So a store marks its trial ``completing`` first, then reads every trial of
its pair and acts on `harness.sweep.trial_state.settle_verdict`: complete, give way (PRUNED, ``duplicate_of``),
or look again while a higher-numbered trial of the pair is completing. Every store writes its mark before it
reads, so of two overlapping stores at least one sees the other; the higher number always gives way, and a store
never waits on a lower number, so two stores cannot wait on each other. Results that could not be stored (the
server stayed away past the retry bound) wait in ``pending-results/`` of the sweep folder (`store_pending`).
"""

from __future__ import annotations

import json
import os
import socket
import sys
import time
from collections.abc import Generator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import optuna
from optuna.trial import TrialState

from harness.core.files import atomic_write
from harness.sweep.storage import (
    DiskFullError,
    is_disk_full,
    is_unreachable,
)
from harness.sweep.trial_state import (
    BLOCKED,
    COMPLETING_ATTR,
    SETTLE_POLL_SECONDS,
    Claim,
    Pair,
    lineage,
    pair_of,
    param_value,
    process_start,
    settle_verdict,
)

PENDING_DIR = "pending-results"


@dataclass(frozen=True)
class Settled:
    """How a store of a result ended: ``stored`` on trial ``number``, or dropped because trial ``number`` holds (or
    is storing) its pair's result."""

    stored: bool
    number: int


def _warn_dropped(number: int, pair: Pair, settled: Settled) -> Settled:
    """Say on stderr that the result of trial ``number`` was dropped (`Settled`), if it was."""
    if not settled.stored:
        print(f"warning: run cell {pair[0]} seed {pair[1]}: trial {settled.number} holds this (cell, seed)'s "
              f"result already; the result of trial {number} is dropped", file=sys.stderr)
    return settled


class ResultStore:
    """The result-storing methods of `harness.sweep.study.SweepStudy`, which it inherits: they use its study,
    storage calls (``_call``, ``_storage``), heartbeat (``_beat``) and stale-trial sweep (``fail_stale``)."""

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
        storage = self.backend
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
                return self.trial_id_of(trial)
        template = optuna.trial.create_trial(
            state=TrialState.RUNNING, params=params, distributions={key: distributions[key] for key in params},
            user_attrs={"cell": pair[0], "seed": pair[1], **attrs, "stored_late_for": number, **mine,
                        **lineage(), COMPLETING_ATTR: True})
        trial_id = self.backend.create_new_trial(self.study_id, template_trial=template)
        self._beat(trial_id)
        return trial_id

    def _settle(self, trial_id: int, value: float) -> Generator[str | None, None, Settled | None]:
        """Complete a trial marked `COMPLETING_ATTR`, or withdraw it, as `settle_verdict` says (a step at a time, as
        `_storing`). Returns how it settled; None when the trial was failed under it."""
        storage = self.backend
        deadline = time.monotonic() + 2 * self.timing.grace_seconds + self.timing.retry_seconds
        while True:
            trials = self.study.get_trials(deepcopy=False)
            own = next((t for t in trials if self.trial_id_of(t) == trial_id), None)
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
            atomic_write(path, json.dumps(record) + "\n", tmp=path.with_suffix(".tmp"))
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
                    r["number"], self.trial_id_of(t), p, r["value"], r["attrs"], r.get("params", {}),
                    distributions or {}),
                    "storing a kept result")
                stored += _warn_dropped(int(record["number"]), pair, settled).stored
            path.unlink()
        return stored
