"""What a sweep's trials say, read off their states and user attributes: which (cell, seed) a trial runs
(`pair_of`) and whether its result is its own (`result_matches`), each pair's status and the sweep's progress
(`statuses`, `progress_of`), whether a trial's worker is gone (`process_start`, `claimed_long_ago`), which of two
trials storing one pair's result gives way (`settle_verdict`), and the trial's params as Optuna's search space."""

from __future__ import annotations

import datetime
import json
import os
import threading
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import optuna
from optuna.trial import FrozenTrial, TrialState

from harness.sweep.attrs import trial_summary

Pair = tuple[int, int]  # (cell index, seed)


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


#: The sweep (or search) process this worker works for and its fork server (`harness.sweep.workers`), with
#: their kernel start times: set by the worker at its start (`set_sweep_process`); a trial records them
#: (`lineage`) so that a later sweep tells an orphan (its sweep died) from a worker.
_lineage: dict[str, Any] = {}


def set_sweep_process(sweep_pid: int) -> None:
    """Record, in a worker, the pid of the sweep that started it (its parent is that sweep's fork server, or the
    sweep itself without one)."""
    server = os.getppid()
    _lineage.update(sweep_pid=sweep_pid, sweep_start=process_start(sweep_pid), server_pid=server,
                    server_start=process_start(server))


def lineage() -> dict[str, Any]:
    """The trial attributes naming this worker's sweep process and fork server (`set_sweep_process`; outside a
    worker, the parent process as both)."""
    if not _lineage:
        parent = os.getppid()
        return {"sweep_pid": parent, "sweep_start": process_start(parent), "server_pid": parent,
                "server_start": process_start(parent)}
    return dict(_lineage)


def orphaned(attrs: dict[str, Any]) -> bool:
    """Whether the worker that ``attrs`` (a RUNNING trial's) name, alive on this host, works for a sweep that
    died: an orphan that PR_SET_PDEATHSIG could not end because it was stopped (Ctrl-Z of the process group, then
    the sweep killed). Trials of older harnesses name only their worker's parent (``ppid``)."""
    if "sweep_pid" in attrs:
        return process_start(int(attrs["sweep_pid"])) != attrs.get("sweep_start")
    return "ppid" in attrs and parent_of(int(attrs["pid"])) != attrs["ppid"]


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


class ClaimLostError(RuntimeError):
    """The claim's trial was failed by another process while this one ran it: its work is dropped."""
