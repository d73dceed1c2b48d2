"""A sweep worker of the batched engine: it claims trials through the study like any worker and trains up to
``batch_runs`` of them at once in one process (`harness.engines.trainer.BatchTrainer`).

Every claim keeps its own heartbeat (`SweepStudy.heartbeat`) for as long as its run is in the batch; a run
whose claim was lost (another process failed its trial) leaves the batch at the end of its episode and stores
nothing (`harness.sweep.trial.drop_lost`). A run that finishes (budget, early stop) leaves and stores its result,
and its slot is claimed again. A run that fails is recorded on its trial alone; a full disk, an interrupt
(SIGINT, SIGTERM) or a storage that stays away ends the worker, its in-flight trials failed so that their pairs
run again (kill -9 leaves that to the parent, `harness.sweep.launch`). Cells the engine cannot batch
(`harness.engines.unbatchable`) are run on the SB3 engine by the same worker, one at a time.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import os
import signal
import sys
import time

from harness.core.environment import make_env
from harness.engines import unbatchable
from harness.engines.run_state import RunState, open_run
from harness.engines.trainer import BatchTrainer, default_batch_size
from harness.sweep import study as st
from harness.sweep.spec import Sweep
from harness.sweep.storage import DiskFullError, SweepError, is_disk_full
from harness.sweep.sweep_folder import seed_dir
from harness.sweep.trial import drop_lost, record_failure, run_trial, store_result
from harness.sweep.trial_state import Claim, ClaimLostError
from harness.sweep.workers import SweepRun, stop_signum

#: Seconds between two looks for trials to claim while the batch has free slots.
CLAIM_SECONDS = 0.5


def plan(run: SweepRun, sweep: Sweep, workers: int) -> SweepRun:
    """The `SweepRun` the batched workers are handed: ``batch_runs`` the runs each holds at once, at most the
    user's ``--batch-size-runs`` (default: what fits in `harness.engines.trainer.WORKER_BYTES`) and at most its
    share of the batchable runs, so that every worker gets some. Says in one line which cells run on SB3."""
    batchable = [cell for cell in sweep.cells if unbatchable(cell.config) is None]
    others = [f"cell {cell.index} ({unbatchable(cell.config)})" for cell in sweep.cells
              if unbatchable(cell.config) is not None]
    if others:
        print(f"engine batched: {len(others)} of {len(sweep.cells)} cells cannot be batched and run on the SB3 "
              f"engine: {'; '.join(others)}", file=sys.stderr)
    if not batchable:
        return dataclasses.replace(run, batch_runs=1)
    fits = min(default_batch_size(c.config, tuple(make_env(c.config).observation_space.shape)) for c in batchable)
    share = math.ceil(len(batchable) * run.seeds / workers)
    return dataclasses.replace(run, batch_runs=max(1, min(run.batch_runs or fits, share)))


def _open(run: SweepRun, sweep: Sweep, study: st.SweepStudy, claim: Claim) -> RunState | None:
    """Open the claim's run folder and model; None when that failed (recorded on its trial)."""
    from harness.run.train import resolve

    cell = sweep.cells[claim.cell]
    out = seed_dir(run.sweep_dir, claim.cell, claim.seed)

    def still_ours(row: dict) -> None:
        if claim.lost.is_set():  # checked after every episode: no file of the run is written after this
            raise ClaimLostError(f"trial {claim.number}")

    try:
        config, _ = resolve(cell.config, claim.seed)
        state = open_run(config, out, on_episode=still_ours, **sweep.outputs(run.sweep_dir, cell, claim.seed))
    except OSError as exc:
        if is_disk_full(exc):
            raise
        record_failure(study, claim, exc)
        return None
    except Exception as exc:
        record_failure(study, claim, exc)
        return None
    state.tag = claim
    return state


def _left(run: SweepRun, sweep: Sweep, study: st.SweepStudy, state: RunState) -> None:
    """Deal with a run that left the batch: store its result, or its failure, or drop it."""
    claim: Claim = state.tag
    if state.error is None:
        store_result(run, sweep, study, claim, state.result, engine="batched")
    elif isinstance(state.error, ClaimLostError):
        drop_lost(claim)
    elif isinstance(state.error, OSError) and is_disk_full(state.error):
        with contextlib.suppress(SweepError, OSError):
            study.fail(claim, died="no space left on the device")
        raise state.error
    else:
        try:
            raise state.error
        except Exception as exc:  # raised here so that a bug's traceback is printed (record_failure)
            record_failure(study, claim, exc)


def work_batched(run: SweepRun, sweep: Sweep) -> None:
    """One batched worker: claim and train trials until every target pair is complete or failed."""
    parent = os.getppid()
    study = run.open(sweep, wait_for_server=True)
    targets = run.targets(sweep)
    trainer = BatchTrainer()
    beats: dict[int, contextlib.ExitStack] = {}
    capacity = run.batch_runs or 1
    looked = 0.0
    try:
        while os.getppid() == parent:  # an orphaned worker stops (where PR_SET_PDEATHSIG is not available)
            if len(trainer) < capacity and time.monotonic() - looked >= (CLAIM_SECONDS if len(trainer) else 0):
                looked = time.monotonic()
                while len(trainer) < capacity and (claim := study.claim()) is not None:
                    if unbatchable(sweep.cells[claim.cell].config) is not None:
                        run_trial(run, sweep, study, claim)
                        continue
                    beats[claim.number] = stack = contextlib.ExitStack()
                    stack.enter_context(study.heartbeat(claim))
                    state = _open(run, sweep, study, claim)
                    if state is None:
                        beats.pop(claim.number).close()
                        continue
                    trainer.add(state)
            if not len(trainer):
                if study.progress(targets).finished:
                    return
                study.enqueue_missing(targets, retry_failed=False)
                time.sleep(CLAIM_SECONDS)
                continue
            for state in trainer.step():
                beats.pop(state.tag.number).close()
                _left(run, sweep, study, state)
    except KeyboardInterrupt:
        _fail_in_flight(study, trainer, interrupted=_stopped_by())
        raise
    except OSError as exc:
        if not is_disk_full(exc):
            raise
        _fail_in_flight(study, trainer, died="no space left on the device")
        raise DiskFullError(str(run.sweep_dir), "no space left on the device while writing a run; free some "
                            "space") from None
    finally:
        for stack in beats.values():
            stack.close()


def _stopped_by() -> str:
    signum = stop_signum()
    return f"stopped by {signal.Signals(signum).name if signum else 'SIGINT'} while training"


def _fail_in_flight(study: st.SweepStudy, trainer: BatchTrainer, **attrs: str) -> None:
    """Fail the trials of every run still in the batch with ``attrs`` (their pairs run again)."""
    for state in trainer.runs:
        with contextlib.suppress(SweepError, OSError):
            study.fail(state.tag, **attrs)
