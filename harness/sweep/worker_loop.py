"""The one loop of a sweep worker, whatever its engine (`harness.engines.protocol.Engine`): claim trials through
the study while the engine has room, step the engine, store what left it.

Every claim keeps its own heartbeat (`SweepStudy.heartbeat`) for as long as its run is in the engine; a run
whose claim was lost (another process failed its trial) leaves at the end of its episode and stores nothing
(`harness.sweep.trial.drop_lost`). A run that finishes stores its result and its slot is claimed again; a run
that fails is recorded on its trial alone. A full disk, an interrupt (SIGINT, SIGTERM) or a storage that stays
away ends the worker, its in-flight trials failed so that their pairs run again (kill -9 leaves that to the
parent, `harness.sweep.launch`). A batched worker trains the cells its engine cannot batch
(`harness.engines.unbatchable`) on the SB3 engine, one at a time.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import os
import signal
import sys
import time
from typing import Any

from harness.core.environment import make_env
from harness.engines import Engine, RunJob, make_engine, unbatchable
from harness.sweep import study as st
from harness.sweep.spec import Sweep
from harness.sweep.storage import DiskFullError, SweepError, is_disk_full
from harness.sweep.sweep_folder import seed_dir
from harness.sweep.trial import drop_lost, record_failure, store_result
from harness.sweep.trial_state import Claim, ClaimLostError
from harness.sweep.workers import SweepRun, stop_signum

#: Seconds between two looks for trials to claim while the engine holds runs and has room for more, and the
#: wait before looking again when there was nothing to claim (for retries of dead workers' trials).
CLAIM_SECONDS = 0.5


def plan(run: SweepRun, sweep: Sweep, workers: int) -> SweepRun:
    """The `SweepRun` the workers are handed: for the batched engine, ``batch_runs`` the runs each holds at once,
    at most the user's ``--batch-size-runs`` (default: what fits in `harness.engines.trainer.WORKER_BYTES`) and at
    most its share of the batchable runs, so that every worker gets some; one line says which cells run on SB3.
    The SB3 engine holds one run at a time."""
    if run.engine != "batched":
        return run
    from harness.engines.trainer import default_batch_size

    why = {cell.index: unbatchable(cell.config) for cell in sweep.cells}
    batchable = [cell for cell in sweep.cells if why[cell.index] is None]
    others = [f"cell {cell.index} ({why[cell.index]})" for cell in sweep.cells if why[cell.index] is not None]
    if others:
        print(f"engine batched: {len(others)} of {len(sweep.cells)} cells cannot be batched and run on the SB3 "
              f"engine: {'; '.join(others)}", file=sys.stderr)
    if not batchable:
        return dataclasses.replace(run, batch_runs=1)
    fits = min(default_batch_size(c.config, _obs_shape(c.config)) for c in batchable)
    share = math.ceil(len(batchable) * run.seeds / workers)
    return dataclasses.replace(run, batch_runs=max(1, min(run.batch_runs or fits, share)))


def _obs_shape(config: Any) -> tuple[int, ...]:
    env = make_env(config)
    try:
        return tuple(env.observation_space.shape)
    finally:
        env.close()


class WorkerEngines:
    """The engine a worker trains on (``run.engine``) and, in a batched sweep, the SB3 engine for the cells the
    batched engine cannot take; made when first needed. ``capacity``: the runs held at once."""

    def __init__(self, run: SweepRun, sweep: Sweep) -> None:
        self.kind, self.sweep = run.engine, sweep
        self.capacity = (run.batch_runs or 1) if run.engine == "batched" else 1
        self.engines: dict[str, Engine] = {}
        self.sb3_cells: set[int] | None = None  # a batched sweep's cells on the SB3 engine, once first needed

    def __len__(self) -> int:
        return sum(len(e) for e in self.engines.values())

    @property
    def jobs(self) -> list[RunJob]:
        return [job for engine in self.engines.values() for job in engine.jobs]

    def for_cell(self, cell: int) -> Engine:
        """The engine that trains ``cell``'s runs (which cells the batched engine takes is decided once)."""
        if self.kind == "batched" and self.sb3_cells is None:
            self.sb3_cells = {c.index for c in self.sweep.cells if unbatchable(c.config) is not None}
        name = "sb3" if self.kind != "batched" or cell in self.sb3_cells else "batched"
        if name not in self.engines:
            self.engines[name] = make_engine(name)
        return self.engines[name]

    def step(self) -> list[RunJob]:
        return [job for engine in list(self.engines.values()) if len(engine) for job in engine.step()]


def work(run: SweepRun, sweep: Sweep) -> None:
    """One worker: claim and train trials until every target pair is complete or failed."""
    parent = os.getppid()
    study = run.open(sweep, wait_for_server=True)
    targets = run.targets(sweep)
    engines = WorkerEngines(run, sweep)
    beats: dict[int, contextlib.ExitStack] = {}
    looked = -math.inf
    try:
        while os.getppid() == parent:  # an orphaned worker stops (its beat thread also ends it: harness.sweep.workers)
            if len(engines) < engines.capacity and time.monotonic() - looked >= (CLAIM_SECONDS if len(engines)
                                                                                 else 0):
                looked = time.monotonic()
                while len(engines) < engines.capacity and (claim := study.claim()) is not None:
                    _add(run, sweep, study, engines, claim, beats)
            if not len(engines):
                if study.progress(targets).finished:
                    return
                study.enqueue_missing(targets, retry_failed=False)
                time.sleep(CLAIM_SECONDS)
                continue
            for job in engines.step():
                beats.pop(job.tag.number).close()
                _left(run, sweep, study, job)
    except KeyboardInterrupt:
        _fail_in_flight(study, engines.jobs, interrupted=_stopped_by())
        raise
    except OSError as exc:
        if not is_disk_full(exc):
            raise
        _fail_in_flight(study, engines.jobs, died="no space left on the device")
        raise DiskFullError(str(run.sweep_dir), "no space left on the device while writing a run; free some "
                            "space") from None
    finally:
        for stack in beats.values():
            stack.close()


def _job(run: SweepRun, sweep: Sweep, claim: Claim) -> RunJob:
    """The claim's run: its cell's config (checked once, when the spec was loaded) with the claim's seed."""
    cell = sweep.cells[claim.cell]

    def still_ours(row: dict[str, Any]) -> None:
        if claim.lost.is_set():  # checked after every episode: no file of the run is written after this
            raise ClaimLostError(f"trial {claim.number}")

    return RunJob(cell.config.with_seed(claim.seed), seed_dir(run.sweep_dir, claim.cell, claim.seed), tag=claim,
                  on_episode=still_ours, **sweep.outputs(run.sweep_dir, cell, claim.seed))


def _add(run: SweepRun, sweep: Sweep, study: st.SweepStudy, engines: WorkerEngines, claim: Claim,
         beats: dict[int, contextlib.ExitStack]) -> None:
    """Hand the claim's run to its engine, its heartbeat beating; a run that cannot start is recorded on its
    trial (a full disk ends the worker)."""
    beats[claim.number] = stack = contextlib.ExitStack()
    stack.enter_context(study.heartbeat(claim))
    try:
        engines.for_cell(claim.cell).add(_job(run, sweep, claim))
    except Exception as exc:
        beats.pop(claim.number).close()
        if isinstance(exc, OSError) and is_disk_full(exc):
            with contextlib.suppress(SweepError, OSError):
                study.fail(claim, died="no space left on the device")
            raise
        record_failure(study, claim, exc)


def _left(run: SweepRun, sweep: Sweep, study: st.SweepStudy, job: RunJob) -> None:
    """Deal with a run that left its engine: store its result, or its failure, or drop it."""
    claim: Claim = job.tag
    if job.error is None:
        store_result(run, sweep, study, claim, job.result, engine=job.engine)
    elif isinstance(job.error, ClaimLostError):
        drop_lost(claim)
    elif isinstance(job.error, OSError) and is_disk_full(job.error):
        with contextlib.suppress(SweepError, OSError):
            study.fail(claim, died="no space left on the device")
        raise job.error
    else:
        try:
            raise job.error
        except Exception as exc:  # raised here so that a bug's traceback is printed (record_failure)
            record_failure(study, claim, exc)


def _stopped_by() -> str:
    signum = stop_signum()
    return f"stopped by {signal.Signals(signum).name if signum else 'SIGINT'} while training"


def _fail_in_flight(study: st.SweepStudy, jobs: list[RunJob], **attrs: str) -> None:
    """Fail the trials of every run still in the engines with ``attrs`` (their pairs run again)."""
    for job in jobs:
        with contextlib.suppress(SweepError, OSError):
            study.fail(job.tag, **attrs)
