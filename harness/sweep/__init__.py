"""Sweeps: many runs of one experiment over cells and seeds, as one Optuna study, and their trend table."""

from __future__ import annotations

import datetime
import json
import shutil
import time
from pathlib import Path
from typing import Any

from harness.errors import ConfigError
from harness.sweep import study as st
from harness.sweep.run import SweepRun, execute
from harness.sweep.spec import Sweep, load_sweep
from harness.sweep.table import comparison_markdown, comparison_table, to_csv_frame, to_markdown, trend_table

__all__ = ["Sweep", "SweepRun", "load_sweep", "run_sweep", "write_tables"]


def collect(run: SweepRun, sweep: Sweep) -> tuple[dict[st.Pair, dict[str, Any]], dict[st.Pair, dict[str, Any]]]:
    """Summaries and episode curves of every completed (cell, seed), read from the study."""
    study = run.open(sweep)
    done = st.completed(study, run.targets(sweep))
    return ({pair: t.user_attrs["summary"] for pair, t in done.items()},
            {pair: t.user_attrs.get("curves", {}) for pair, t in done.items()})


def write_tables(run: SweepRun, sweep: Sweep, summaries: dict[st.Pair, dict[str, Any]] | None = None) -> Path:
    """Write ``trend_table.csv`` and ``trend_table.md`` into the sweep folder (from ``summaries``, read from the
    study when not given); return the Markdown path."""
    if summaries is None:
        summaries, _ = collect(run, sweep)
    sweep_dir = Path(run.sweep_dir)
    if sweep.spec.mode == "configs":
        table = comparison_table(sweep, summaries)
        to_csv_frame(table).to_csv(sweep_dir / "trend_table.csv", index=False)
        markdown = comparison_markdown(table)
    else:
        table = trend_table(sweep, summaries)
        to_csv_frame(table).to_csv(sweep_dir / "trend_table.csv", index=False)
        markdown = to_markdown(table, sweep.swept_keys)
    path = sweep_dir / "trend_table.md"
    path.write_text(f"# {sweep.spec.name}\n\n{markdown}", encoding="utf-8")
    return path


def run_sweep(spec_path: str | Path, *, seeds: int | None = None, workers: int = 1, storage: str | None = None,
              overrides: dict[str, Any] | None = None, out: str | Path | None = None,
              progress: bool | None = None) -> tuple[SweepRun, st.Progress]:
    """Run (or resume, or join) a sweep and write its trend table; return where it is and how it ended."""
    if workers < 1:
        raise ConfigError("--workers", str(workers), "must be at least 1.")
    if seeds is not None and seeds < 1:
        raise ConfigError("--seeds", str(seeds), "must be at least 1.")
    sweep = load_sweep(spec_path, overrides)
    ranges = [key for key, value in sweep.spec.params.items() if not isinstance(value, list)]
    if ranges:
        raise ConfigError(str(spec_path), f"params.{ranges[0]}", "is a range {low, high}, which only a tuning "
                          "search takes; a sweep needs a list of values.")
    sweep_dir = Path(out) if out is not None else Path("runs") / sweep.spec.name
    run = SweepRun(str(spec_path), dict(overrides or {}), str(sweep_dir), storage,
                   seeds if seeds is not None else sweep.spec.seeds)
    started = datetime.datetime.now(datetime.UTC)
    clock = time.perf_counter()
    created = not sweep_dir.exists()
    sweep_dir.mkdir(parents=True, exist_ok=True)
    try:
        before = len(st.completed(run.open(sweep), run.targets(sweep)))
    except ConfigError:  # a storage that cannot be used: leave nothing behind
        if created:
            shutil.rmtree(sweep_dir, ignore_errors=True)
        raise
    final = execute(run, workers, progress)
    write_tables(run, sweep)
    timing = {"started": started.isoformat(timespec="seconds"),
              "finished": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
              "wall_seconds": round(time.perf_counter() - clock, 1), "workers": workers,
              "runs": len(run.targets(sweep)), "ran": final.complete - before, "complete": final.complete,
              "failed": final.failed}
    (sweep_dir / "timing.json").write_text(json.dumps(timing, indent=2) + "\n", encoding="utf-8")
    return run, final
