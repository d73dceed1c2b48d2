"""Sweeps: many runs of one experiment over cells and seeds, as one Optuna study, and their trend table."""

from __future__ import annotations

import datetime
import json
import shutil
import time
from pathlib import Path
from typing import Any

from harness.config.errors import ConfigError
from harness.sweep import study as st
from harness.sweep.attrs import trial_curves, trial_summary
from harness.sweep.launch import execute
from harness.sweep.out_folder import check_out_folder, write_file
from harness.sweep.spec import Sweep, check_seeds, load_sweep
from harness.sweep.storage import SweepError, repair_and_warn
from harness.sweep.sweep_folder import SWEEP_FILE, TIMING_FILE, seed_dir
from harness.sweep.table import (
    budget_text,
    comparison_markdown,
    comparison_table,
    to_csv_frame,
    to_markdown,
    trend_table,
)
from harness.sweep.workers import Interrupted, SweepRun, stop_signals

__all__ = ["Interrupted", "Sweep", "SweepRun", "load_sweep", "run_sweep", "write_tables"]


def collect(run: SweepRun, sweep: Sweep, *, read_only: bool = False
            ) -> tuple[dict[st.Pair, dict[str, Any]], dict[st.Pair, dict[str, Any]]]:
    """Summaries and episode curves of every completed (cell, seed): the summaries read from the study
    (``read_only``: the study is only read, `SweepStudy.read`, as a report does), the curves from the run folders
    (`harness.sweep.attrs.trial_curves`; an older study's stored ones)."""
    study = st.SweepStudy.read(run.storage_url, Path(run.sweep_dir), sweep.spec.name, sweep.fingerprint()) \
        if read_only else run.open(sweep)
    done = study.completed(run.targets(sweep))
    return ({pair: trial_summary(t.user_attrs) for pair, t in done.items()},  # type: ignore[misc]
            {pair: trial_curves(t.user_attrs, seed_dir(run.sweep_dir, *pair)) for pair, t in done.items()})


def write_tables(run: SweepRun, sweep: Sweep, summaries: dict[st.Pair, dict[str, Any]] | None = None,
                 out: Path | None = None) -> Path:
    """Write ``trend_table.csv`` and ``trend_table.md`` into ``out`` (default: the sweep folder), from
    ``summaries`` (read from the study when not given), each whole or not at all; return the Markdown path."""
    if summaries is None:
        summaries, _ = collect(run, sweep)
    sweep_dir = Path(run.sweep_dir) if out is None else out
    if sweep.spec.mode == "configs":
        table = comparison_table(sweep, summaries)
        csv = to_csv_frame(table).to_csv(index=False)
        markdown = comparison_markdown(table)
    else:
        table = trend_table(sweep, summaries)
        csv = to_csv_frame(table).to_csv(index=False)
        markdown = to_markdown(table, sweep.swept_keys)
    write_file(sweep_dir / "trend_table.csv", csv)
    path = sweep_dir / "trend_table.md"
    write_file(path, f"# {sweep.spec.name} ({budget_text(sweep)})\n\n{markdown}")
    return path


def run_sweep(spec_path: str | Path, *, seeds: int | None = None, workers: int = 1, storage: str | None = None,
              overrides: dict[str, Any] | None = None, out: str | Path | None = None,
              progress: bool | None = None, engine: str | None = None,
              batch_runs: int | None = None) -> tuple[SweepRun, st.Progress]:
    """Run (or resume, or join) a sweep and write its trend table; return where it is and how it ended. No table
    is written when no run is complete. ``engine`` (default: the spec's ``engine``) and ``batch_runs``: see
    `SweepRun`.

    Raises:
        ConfigError: a bad spec or option, before the sweep folder is created.
        Interrupted: SIGINT or SIGTERM; the workers are stopped and their trials failed.
        SweepError: the storage stayed away past the retry bound, or the disk is full.
    """
    if workers < 1:
        raise ConfigError("--workers", str(workers), "must be at least 1.")
    if batch_runs is not None and batch_runs < 1:
        raise ConfigError("--batch-size-runs", str(batch_runs), "must be at least 1.")
    loaded = load_sweep(spec_path, overrides)
    if batch_runs is not None and (engine or loaded.spec.engine) != "batched":
        raise ConfigError("--batch-size-runs", str(batch_runs), f"applies to --engine batched only; this sweep "
                          f"runs on the {engine or loaded.spec.engine} engine.")
    check_seeds(seeds, len(loaded.cells))
    ranges = [key for key, value in loaded.spec.params.items() if not isinstance(value, list)]
    if ranges:
        raise ConfigError(str(spec_path), f"params.{ranges[0]}", "is a range {low, high}, which only a tuning "
                          "search takes; a sweep needs a list of values.")
    if loaded.spec.first_seed:
        raise ConfigError(str(spec_path), "first_seed", "only moves harness tune's seeds; a sweep runs seeds "
                          "0 .. seeds-1.")
    sweep_dir = Path(out) if out is not None else Path("runs") / loaded.spec.name
    check_out_folder(sweep_dir, SWEEP_FILE, loaded.spec.name, legacy=("study.journal",))
    run = SweepRun(str(spec_path), dict(overrides or {}), str(sweep_dir), storage,
                   seeds if seeds is not None else loaded.spec.seeds, engine=engine or loaded.spec.engine,
                   batch_runs=batch_runs)
    with stop_signals():
        try:
            return _run(run, loaded, workers, progress)
        except (Interrupted, SweepError) as exc:
            exc.run = run  # type: ignore[attr-defined]  # for the one line that says how to resume
            exc.progress = _progress_or_none(run, loaded)  # type: ignore[attr-defined]
            raise


def _progress_or_none(run: SweepRun, loaded: Sweep) -> st.Progress | None:
    """The sweep's progress, or None when the storage cannot tell (it is the fault being reported)."""
    try:
        return run.open(loaded).progress(run.targets(loaded))
    except Exception:
        return None


def _run(run: SweepRun, loaded: Sweep, workers: int, progress: bool | None) -> tuple[SweepRun, st.Progress]:
    sweep_dir = Path(run.sweep_dir)
    started = datetime.datetime.now(datetime.UTC)
    clock = time.perf_counter()
    created = not sweep_dir.exists()
    sweep_dir.mkdir(parents=True, exist_ok=True)
    if run.storage_url is None:
        repair_and_warn(sweep_dir)
    try:
        before = len(run.open(loaded).completed(run.targets(loaded)))
    except ConfigError:  # a storage that cannot be used: leave nothing behind
        if created:
            shutil.rmtree(sweep_dir, ignore_errors=True)
        raise
    final = execute(run, workers, progress, loaded)
    if final.complete:
        write_tables(run, loaded)
    timing = {"started": started.isoformat(timespec="seconds"),
              "finished": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
              "wall_seconds": round(time.perf_counter() - clock, 1), "workers": workers,
              "runs": len(run.targets(loaded)), "ran": final.complete - before, "complete": final.complete,
              "failed": final.failed, "unfinished": final.unfinished}
    write_file(sweep_dir / TIMING_FILE, json.dumps(timing, indent=2) + "\n")
    return run, final
