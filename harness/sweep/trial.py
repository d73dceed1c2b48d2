"""What a sweep does with a run that left its engine (`harness.sweep.worker_loop`): store its result on its trial
(`store_result`), record its failure (`record_failure`), drop a run whose claim was lost (`drop_lost`); and a
trial's value and search space."""

from __future__ import annotations

import sys
import traceback
from typing import Any

from harness.config.errors import ConfigError, os_error_line
from harness.sweep import study as st
from harness.sweep.attrs import trial_attrs
from harness.sweep.spec import Sweep
from harness.sweep.sweep_folder import seed_dir
from harness.sweep.trial_state import Claim, search_space
from harness.sweep.workers import SweepRun


def space_of(sweep: Sweep) -> dict[str, Any]:
    """The sweep's search space as Optuna distributions (one categorical per swept key)."""
    return search_space([cell.values for cell in sweep.cells])


def objective_value(summary: dict[str, Any], episode_budget: int | None) -> float:
    """The trial's value: the convergence episode, or twice the episodes budget when the run never converged."""
    if summary["convergence_episode"] is not None:
        return float(summary["convergence_episode"])
    return 2.0 * float(episode_budget or summary["episodes"])


def store_result(run: SweepRun, sweep: Sweep, study: st.SweepStudy, claim: Claim, result: Any, *,
                 engine: str) -> None:
    """Store a finished run's `harness.run.train.RunResult` on the claim's trial (unless the claim was lost), with
    the cell and the ``engine`` that trained it (`harness.engines.ENGINES`: a batched sweep trains the cells it
    cannot batch on SB3) beside its summary: ``summary.cell``, ``summary.engine``. The engines' runs agree in
    distribution, not run for run on every CPU, so a table says when its runs come from both
    (`harness.sweep.table.engines_line`)."""
    cell = sweep.cells[claim.cell]
    out = seed_dir(run.sweep_dir, claim.cell, claim.seed)
    # with its seed: checked against the trial's pair
    summary = {**result.summary, "cell": claim.cell, "engine": engine}
    summary.pop("versions", None)
    value = objective_value(summary, cell.config.budget.episodes)
    if claim.lost.is_set():
        drop_lost(claim)
        return
    # Scalars only (harness.sweep.attrs): the curves stay in the run folder's episodes.csv.
    study.finish(claim, value, trial_attrs(summary, out, cell.values),
                 params=cell.values, distributions=space_of(sweep))


def drop_lost(claim: Claim) -> None:
    print(f"warning: run cell {claim.cell} seed {claim.seed}: its trial {claim.number} was failed by another "
          "process (its heartbeats stopped past the grace) and runs again there; this worker drops its work",
          file=sys.stderr)


def record_failure(study: st.SweepStudy, claim: Claim, exc: Exception) -> None:
    """Fail the claim's trial with ``exc`` as its ``error``, and say why on stderr: one line for what a user or
    the system can cause (a folder in the way, a bad value, a file the system refused), a traceback for a bug."""
    from harness.run.lifecycle import RunFolderRefusedError

    study.fail(claim, error=f"{exc.__class__.__name__}: {exc}")
    where = f"run cell {claim.cell} seed {claim.seed} failed"
    if isinstance(exc, RunFolderRefusedError):
        print(f"error: {where}: {exc.run_dir} {exc.reason} Move it away, then resume.", file=sys.stderr)
    elif isinstance(exc, ConfigError):
        print(f"error: {where}: {exc.line().removeprefix('error: ')}", file=sys.stderr)
    elif isinstance(exc, OSError):
        print(f"error: {where}: {os_error_line(exc, 'sweep')}", file=sys.stderr)
    else:
        traceback.print_exc()
