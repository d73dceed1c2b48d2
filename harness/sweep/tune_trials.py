"""The trials of a search, counted as ``--trials N`` bounds them: a trial takes one of the N places unless it was
stopped from outside (`holds`, `held`), the study's total is the bound whichever process claims a trial
(`run_share`: a trial claimed past the bound is failed unrun), the workers' shares and sampler seeds
(`shares`, `sampler_seed`), and the trials other processes run on the study (`wait_for_others`,
`fail_dead_trials`)."""

from __future__ import annotations

import os
import socket
import sys
import time
import warnings
import zlib
from collections.abc import Callable

import numpy as np
import optuna
from optuna.storages import BaseStorage
from optuna.trial import FrozenTrial, TrialState

from harness.sweep.storage import Timing
from harness.sweep.study import fail_trial
from harness.sweep.trial_state import claimed_long_ago, process_start

#: Seconds the parent waits for a worker to end before it looks for frozen ones again.
POLL_SECONDS = 0.5


#: The trial's user attribute naming the worker that runs it (``host:pid``), and the one that says why a trial
#: was stopped from outside (an interrupt, its worker's death): such a trial is failed and does not count.
WORKER_ATTR = "worker"


STOPPED_ATTR = "stopped"


def worker_name(pid: int | None = None) -> str:
    """``host:pid`` of this process (or of ``pid`` on this host)."""
    return f"{socket.gethostname()}:{os.getpid() if pid is None else pid}"


def counts(trial: FrozenTrial) -> bool:
    """Whether ``trial`` counts towards ``--trials``: complete, pruned, or failed by its own point (a config the
    library refuses, a diverging run); not running, nor stopped from outside (`STOPPED_ATTR`)."""
    return trial.state.is_finished() and STOPPED_ATTR not in trial.user_attrs


def counted(study: optuna.Study) -> int:
    """How many of the study's trials count towards ``--trials`` (`counts`)."""
    return sum(1 for t in study.get_trials(deepcopy=False) if counts(t))


def holds(trial: FrozenTrial) -> bool:
    """Whether ``trial`` takes one of the ``--trials``: it counts (`counts`) or may yet (running, waiting); only a
    trial stopped from outside (`STOPPED_ATTR`) gives its place back."""
    return STOPPED_ATTR not in trial.user_attrs


def held(study: optuna.Study) -> int:
    """How many of the study's trials take one of the ``--trials`` (`holds`)."""
    return sum(1 for t in study.get_trials(deepcopy=False) if holds(t))


class OverBoundError(Exception):
    """A trial was claimed while the study already held its ``--trials`` (two workers asked at once)."""


def run_share(study: optuna.Study, objective: Callable[[optuna.Trial], float], share: int, bound: int) -> int:
    """Run up to ``share`` trials of ``study`` with ``objective``, none beyond the study's ``bound`` trials; return
    how many ran. Before it asks for a trial it counts what the study holds (`held`) and stops at ``bound``; once
    it has a trial it counts again what is held below that trial's number (the trials claimed before it), and a
    trial that finds ``bound`` there is failed without running, marked `STOPPED_ATTR`, and this worker stops. Of
    two workers that asked at once, the one with the higher-numbered trial gives way: every trial counted sits
    below ``bound`` others, so the study never exceeds the bound."""
    beyond: list[int] = []

    def bounded(trial: optuna.Trial) -> float:
        below = sum(1 for t in study.get_trials(deepcopy=False) if t.number < trial.number and holds(t))
        if below >= bound:
            trial.set_user_attr(STOPPED_ATTR, f"not run: the study held its {bound} trials when it was claimed")
            beyond.append(trial.number)
            raise OverBoundError(f"trial {trial.number} is beyond --trials {bound}")
        return objective(trial)

    ran = 0
    while ran < share and held(study) < bound:
        study.optimize(bounded, n_trials=1, catch=(Exception,))
        if beyond:
            break
        ran += 1
    return ran


def sampler_seed(trials: int, started: int, host: str | None = None, pid: int | None = None) -> int:
    """A worker's TPE seed, from the study's trial count when it starts, how many workers this process started
    before it, this process's id and the host's name: distinct for the workers of one process, for two
    ``harness tune`` processes on one host and for hosts sharing one PostgreSQL study (which seeded alike and
    proposed the same points); a resume, with more trials, seeds afresh."""
    host = socket.gethostname() if host is None else host
    pid = os.getpid() if pid is None else pid
    entropy = [trials, started, zlib.crc32(host.encode("utf-8")), pid]
    return int(np.random.SeedSequence(entropy).generate_state(1)[0])


def fail_dead_trials(study: optuna.Study, storage: BaseStorage) -> int:
    """Fail the RUNNING trials of a search whose worker is dead (a killed ``harness tune``, on this host), or
    that never recorded a worker and started longer ago than the heartbeat grace; return how many. A resume then
    runs them again instead of waiting on them or counting them as running for good."""
    host, grace = socket.gethostname(), Timing.from_env().grace_seconds
    failed = 0
    for trial in study.get_trials(deepcopy=False, states=(TrialState.RUNNING,)):
        owner = trial.user_attrs.get(WORKER_ATTR)
        if owner is not None:
            owner_host, _, pid = str(owner).rpartition(":")
            dead = owner_host == host and pid.isdigit() and process_start(int(pid)) is None
        else:
            dead = claimed_long_ago(trial, grace)
        if dead:
            failed += fail_trial(storage, trial, {STOPPED_ATTR: "stopped: its worker died; failed on resume"})
    return failed


def wait_for_others(study: optuna.Study, storage: BaseStorage) -> None:
    """Until no trial of the study is running: those that other ``harness tune`` processes run within the bound
    (this one's workers are done). A trial whose worker died is failed meanwhile as on a resume
    (`fail_dead_trials`, and Optuna's heartbeat check on an RDB storage), so the wait ends."""
    said = False
    while True:
        running = [t for t in study.get_trials(deepcopy=False, states=(TrialState.RUNNING,)) if holds(t)]
        if not running:
            return
        if not said:
            print(f"waiting for {len(running)} trials that other processes run on this study", file=sys.stderr)
            said = True
        time.sleep(POLL_SECONDS)
        fail_dead_trials(study, storage)
        with warnings.catch_warnings():  # fail_stale_trials is "experimental" in Optuna
            warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
            optuna.storages.fail_stale_trials(study)


def shares(remaining: int, workers: int) -> list[int]:
    """``remaining`` trials split as evenly as possible over at most ``workers`` workers (none gets 0)."""
    return [n for n in (remaining // workers + (i < remaining % workers) for i in range(workers)) if n]
