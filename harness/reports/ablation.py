"""The ablation report: ``results/ablation.md`` from the ablation and robustness sweeps.

Reads the finished sweeps ``runs/best``, ``runs/ablation-m1``, ``runs/ablation-m2`` and ``runs/robust`` (run
them with ``make ablation``), copies their figures into ``results/figures/`` and writes one Markdown report: the
goal of the learning aids on the -best configs, what each aid contributes per map, then convergence against map size.

Usage: harness analyze ablation [--runs runs] [--out results/ablation.md]
"""

from __future__ import annotations

import platform
import shutil
import subprocess
from pathlib import Path
from typing import Any

import numpy as np

from harness.core.formatting import markdown_table
from harness.sweep import SweepRun, collect
from harness.sweep import sweep_folder as folder
from harness.sweep.spec import Sweep
from harness.sweep.table import comparison_markdown, comparison_table, to_markdown, trend_table


def _load(sweep_dir: Path, storage: str | None = None) -> tuple[SweepRun, Sweep, dict[tuple[int, int], dict[str, Any]]]:
    """A sweep folder's run, sweep and summaries (a study on a server read from ``storage``, ``--storage``:
    `harness.sweep.sweep_folder.storage_to_open`)."""
    run = SweepRun.from_folder(sweep_dir, storage)
    sweep = folder.read_sweep(sweep_dir)
    summaries, _ = collect(run, sweep)
    return run, sweep, summaries


def _figures(sweep_dir: Path, figures: Path, name: str) -> list[str]:
    figures.mkdir(parents=True, exist_ok=True)
    out = []
    for png in ("steps_per_episode.png", "greedy_paths.png"):
        if (sweep_dir / png).exists():
            shutil.copy(sweep_dir / png, figures / f"{name}-{png}")
            out.append(f"![{name} {png[:-4]}](figures/{name}-{png})")
    return out


def ablation_section(sweep_dir: Path, figures: Path, storage: str | None = None) -> str:
    """One map's ablation table, with readable row names, and its figures."""
    run, sweep, summaries = _load(sweep_dir, storage)
    text = to_markdown(trend_table(sweep, summaries), ["setting"])
    timing = folder.read_timing(sweep_dir)
    images = "\n\n".join(_figures(sweep_dir, figures, sweep.spec.name))
    return (f"### {sweep.spec.name} ({len(sweep.cells)} settings x {run.seeds} seeds, "
            f"sweep wall time {timing.get('wall_seconds', '?')} s with {timing.get('workers', '?')} workers)\n\n"
            f"{text}\n{images}\n")


def goal_section(sweep_dir: Path, storage: str | None = None) -> str:
    """The issue's goal on the shipped -best configs at their own settings (the ``best`` sweep's comparison)."""
    run, sweep, summaries = _load(sweep_dir, storage)
    table = comparison_markdown(comparison_table(sweep, summaries))
    return f"`sweeps/best.yaml`: {len(sweep.cells)} configs x {run.seeds} seeds.\n\n{table}"


def robust_section(sweep_dir: Path, storage: str | None = None) -> str:
    """Convergence of the m2-best config against map size."""
    _, sweep, summaries = _load(sweep_dir, storage)
    by_size: dict[str, list[dict[str, Any]]] = {}
    for cell in sweep.cells:
        size = cell.values["env.kwargs.map"].split(":")[1]
        by_size.setdefault(size, []).extend(s for (i, _), s in summaries.items() if i == cell.index)
    rows = []
    for size, runs in by_size.items():
        conv = [s["convergence_episode"] for s in runs if s["convergence_episode"] is not None]
        walls = [s["convergence_wall_seconds"] for s in runs if s["convergence_wall_seconds"] is not None]
        shortest = sum(1 for s in runs if s["final_greedy"]["success"]
                       and s["final_greedy"]["path_length"] == s["optimal"]["path_length"])
        rows.append([size, f"{len(conv)}/{len(runs)}", np.median(conv) if conv else "-",
                     round(float(np.median(walls)), 1) if walls else "-", f"{shortest}/{len(runs)}"])
    return markdown_table(["map size", "maps converged", "median convergence episode", "median s to converge",
                           "final greedy shortest"], rows) + "\n"


def write_ablation(runs: Path, out: Path, storage: str | None = None) -> Path:
    """Write the ablation report to ``out`` (``harness analyze ablation``) from the sweep folders ``best``,
    ``ablation-m1``, ``ablation-m2`` and ``robust`` under ``runs``, their figures copied into ``figures/``
    beside it. ``storage``: the studies' storage, where the sweeps' ``sweep.json`` name a server (`_load`)."""
    figures = out.parent / "figures"
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True).stdout.strip()
    parts = [
        "# Ablation: what makes the paper's DQN converge\n",
        f"Produced by `make ablation` (the sweeps `sweeps/best.yaml`, `sweeps/ablation-m1.yaml`, "
        f"`sweeps/ablation-m2.yaml`, `sweeps/robust.yaml` with `--workers 2`, then `harness analyze ablation`) "
        f"at commit {commit}, on "
        f"{platform.node()} ({platform.processor() or platform.machine()}, 2 cores). Convergence: the first episode "
        "after which the greedy policy reaches the goal 20 times in a row. Wall seconds are measured with both "
        "cores busy (two workers).\n",
        "## The goal, on the -best settings\n",
        "Goal: 10/10 seeds converge, median convergence episode at most 64, the final greedy path a shortest path "
        "with the fewest turns among shortest paths (16 steps and 2 turns on M1, 20 and 6 on M2).\n",
        goal_section(runs / "best", storage),
        "## What each aid contributes\n",
        "Every row runs with early stop at convergence, so its final greedy path is the one at convergence, not "
        "after the full budget.\n",
    ]
    for name in ("ablation-m1", "ablation-m2"):
        parts.append(ablation_section(runs / name, figures, storage))
    parts.append("## Robustness: experiments/m2-best.yaml on procedural maps (density 0.25, 10 maps per size)\n")
    parts.append(robust_section(runs / "robust", storage))
    out.write_text("\n".join(parts), encoding="utf-8")
    return out
