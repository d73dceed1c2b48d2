"""Running a sweep: local worker processes around one Optuna study, and resuming one that was interrupted."""

from __future__ import annotations

import json
import multiprocessing
import multiprocessing.connection
import sys
import time
import traceback
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import optuna
import yaml

from harness.progress import progress_bar
from harness.sweep import study as st
from harness.sweep.spec import Sweep, load_sweep

#: Seconds a worker with nothing to claim waits before looking again (for retries of dead workers' trials).
POLL_SECONDS = 0.5


@dataclass(frozen=True)
class SweepRun:
    """Where a sweep lives and how to reach its study: what every worker process needs."""

    spec_path: str
    overrides: dict[str, Any]
    sweep_dir: str
    storage_url: str | None
    seeds: int

    @classmethod
    def from_folder(cls, sweep_dir: str | Path) -> SweepRun:
        """The sweep that ``sweep_dir`` holds, from the ``sweep.json`` its last invocation wrote."""
        meta = json.loads((Path(sweep_dir) / "sweep.json").read_text(encoding="utf-8"))
        return cls(meta["spec"], meta["overrides"], str(sweep_dir), meta["storage"], meta["seeds"])

    def load(self) -> Sweep:
        return load_sweep(self.spec_path, self.overrides)

    def targets(self, sweep: Sweep) -> list[st.Pair]:
        return [(cell.index, seed) for cell in sweep.cells for seed in range(self.seeds)]

    def open(self, sweep: Sweep) -> optuna.Study:
        storage = st.open_storage(self.storage_url, Path(self.sweep_dir))
        return st.join_study(storage, sweep.spec.name, sweep.fingerprint())


def objective_value(summary: dict[str, Any], episode_budget: int | None) -> float:
    """The trial's value: the convergence episode, or twice the episodes budget when the run never converged."""
    if summary["convergence_episode"] is not None:
        return float(summary["convergence_episode"])
    return 2.0 * float(episode_budget or summary["episodes"])


def run_trial(run: SweepRun, sweep: Sweep, study: optuna.Study, trial: optuna.trial.FrozenTrial) -> None:
    """Train the trial's (cell, seed) into ``cell-<i>/seed-<s>/`` and store its results on the trial."""
    from harness.train import train

    cell_index, seed = st.pair_of(trial)
    cell = sweep.cells[cell_index]
    out = Path(run.sweep_dir) / f"cell-{cell_index}" / f"seed-{seed}"
    storage = study._storage
    with st.heartbeat(storage, trial._trial_id):
        try:
            result = train(cell.config, seed=seed, out=out, progress=False, **sweep.outputs(run.sweep_dir, cell, seed))
        except Exception as exc:  # a crash of one run is recorded on its trial, not the end of the sweep
            st.fail(storage, trial._trial_id, f"{exc.__class__.__name__}: {exc}")
            traceback.print_exc()
            return
    summary = dict(result.summary)
    summary.pop("versions", None)
    curves = {"steps": result.episodes["steps"].astype(int).tolist(),
              "success": result.episodes["success"].astype(int).tolist(),
              "greedy_success": result.episodes["greedy_success"].astype(int).tolist()}
    value = objective_value(summary, cell.config.budget.episodes)
    st.finish(storage, trial._trial_id, value, {"summary": summary, "curves": curves, "run_dir": str(out),
                                                  "values": cell.values})


def work(run: SweepRun) -> None:
    """One worker: claim and run trials until every target pair is complete or failed."""
    import torch

    torch.set_num_threads(1)
    sweep = run.load()
    study = run.open(sweep)
    targets = run.targets(sweep)
    while True:
        trial = st.claim(study)
        if trial is not None:
            run_trial(run, sweep, study, trial)
            continue
        if st.progress(study, targets).finished:
            return
        st.enqueue_missing(study, targets, retry_failed=False)
        time.sleep(POLL_SECONDS)


def _worker_main(run: SweepRun) -> None:
    try:
        work(run)
    except KeyboardInterrupt:
        sys.exit(130)


def prepare(run: SweepRun, sweep: Sweep) -> optuna.Study:
    """Create or join the study, save the sweep's spec and effective cell configs, enqueue what is left to run."""
    sweep_dir = Path(run.sweep_dir)
    sweep_dir.mkdir(parents=True, exist_ok=True)
    study = run.open(sweep)
    meta = {"name": sweep.spec.name, "spec": str(Path(run.spec_path).resolve()), "storage": run.storage_url,
            "seeds": run.seeds, "overrides": run.overrides, "fingerprint": sweep.fingerprint()}
    (sweep_dir / "sweep.json").write_text(json.dumps(meta, indent=2) + "\n", encoding="utf-8")
    cells = [{"cell": c.index, "values": c.values, "paper": c.paper, "config": c.config.model_dump(mode="json")}
             for c in sweep.cells]
    (sweep_dir / "cells.yaml").write_text(yaml.safe_dump(cells, sort_keys=False), encoding="utf-8")
    st.enqueue_missing(study, run.targets(sweep), retry_failed=True)
    return study


def execute(run: SweepRun, workers: int, show_progress: bool | None = None) -> st.Progress:
    """Run the sweep with ``workers`` local worker processes until every (cell, seed) is complete or failed."""
    sweep = run.load()
    study = prepare(run, sweep)
    targets = run.targets(sweep)
    bar = progress_bar(show_progress, total=len(targets), desc="sweep", unit="run")
    context = multiprocessing.get_context("spawn")
    procs = [context.Process(target=_worker_main, args=(run,), daemon=False) for _ in range(workers)]
    for proc in procs:
        proc.start()
    try:
        alive = [proc.sentinel for proc in procs]
        while alive:
            _update(bar, st.progress(study, targets))
            ended = multiprocessing.connection.wait(alive, timeout=POLL_SECONDS)
            alive = [s for s in alive if s not in ended]
    finally:
        for proc in procs:
            proc.join()
        if bar is not None:
            _update(bar, st.progress(study, targets))
            bar.close()
    return st.progress(study, targets)


def _update(bar: Any, now: st.Progress) -> None:
    if bar is not None:
        bar.n = now.complete + now.failed
        bar.set_postfix(failed=now.failed, refresh=False)
        bar.refresh()
