"""``harness report DIR``: the paper's figures and tables for a sweep folder or a single run folder.

Figures (PNG, matplotlib's Agg backend):

- ``steps_per_episode.png``: training-episode length over episodes (paper Figs. 7 and 9), the median over
  seeds with the band between the lowest and highest seed, smoothed over a few episodes;
- ``greedy_paths.png``: the final greedy path of every seed drawn on the map beside the planner's optimum
  (paper Figs. 8 and 10);
- ``convergence_km.png`` (a sweep): per cell, the fraction of seeds converged by episode e (one minus the
  Kaplan-Meier survival curve, `harness.core.survival.converged_fraction_curve`; runs that did not converge censored
  at the budget), with its pointwise 95% band.

Animations (GIF, `harness.run.play`): the robot along the final greedy path, ``greedy_path.gif`` for a run and
``greedy_cell-<i>.gif`` per cell of a sweep (from the cell's first finished seed).
"""

from __future__ import annotations

import textwrap
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import pandas as pd

from envs.gridmap import GridMap
from envs.planning import fewest_turn_shortest_path
from harness.config.errors import ConfigError
from harness.core.formatting import markdown_table
from harness.core.metrics import CONVERGENCE_DEFINITIONS, convergence_episodes
from harness.core.survival import StepCurve, converged_fraction_curve
from harness.run.run_folder import SUMMARY, read_config, read_episodes, read_summary
from harness.sweep.sweep_folder import SWEEP_FILE, is_sweep_folder, map_of, read_sweep

SMOOTH_EPISODES = 10
#: What the run report says of a convergence episode that never came.
NO_CONVERGENCE = "No convergence"


def _smooth(values: np.ndarray, window: int = SMOOTH_EPISODES) -> np.ndarray:
    return pd.Series(values).rolling(window, min_periods=1).mean().to_numpy()


def _stack(curves: list[list[float]]) -> np.ndarray:
    """Curves of unequal length as one (seeds, episodes) array padded with NaN."""
    length = max(len(c) for c in curves)
    out = np.full((len(curves), length), np.nan)
    for i, curve in enumerate(curves):
        out[i, : len(curve)] = _smooth(np.asarray(curve, dtype=float))
    return out


def plot_steps(ax: Any, curves: list[list[float]], title: str) -> None:
    """Median episode length over seeds, with the min-max band across seeds."""
    if not curves:
        ax.set_title(f"{title}\n(no finished runs)")
        return
    data = _stack(curves)
    episodes = np.arange(1, data.shape[1] + 1)
    ax.fill_between(episodes, np.nanmin(data, axis=0), np.nanmax(data, axis=0), alpha=0.25, label="seed range")
    ax.plot(episodes, np.nanmedian(data, axis=0), lw=1.2, label=f"median of {len(curves)} seeds")
    ax.set_title(title, fontsize=8)
    ax.set_xlabel("episode")
    ax.set_ylabel(f"steps (mean of {SMOOTH_EPISODES})")
    ax.legend(fontsize=7)


def plot_converged_fraction(ax: Any, curves: list[tuple[str, StepCurve]], title: str) -> None:
    """One step line per labelled `StepCurve` (fraction of seeds converged by episode e), each with its band."""
    for label, curve in curves:
        (line,) = ax.step(curve.episodes, curve.fraction, where="post", lw=1.4, label=label)
        ax.fill_between(curve.episodes, curve.low, curve.high, step="post", alpha=0.12, color=line.get_color())
    ax.set_ylim(-0.02, 1.02)
    ax.set_xlabel("episode")
    ax.set_ylabel("fraction of seeds converged (Kaplan-Meier)")
    ax.set_title(title, fontsize=8)
    if curves:
        ax.legend(fontsize=7)


def _map_image(grid: GridMap) -> tuple[np.ndarray, Callable[[Sequence[int]], tuple[int, int]]]:
    """The map as one grey image, a voxel map's floors side by side (floor 0 on the left, a column of gap between
    two), and the (row, column) in that image of a cell."""
    if grid.obstacles.ndim == 2:
        return np.where(grid.obstacles, 0.15, 1.0), lambda cell: (cell[0], cell[1])
    floors, _, width = grid.shape
    gap = np.ones((grid.height, 1))
    image = np.hstack([part for f in range(floors) for part in (np.where(grid.obstacles[f], 0.15, 1.0), gap)][:-1])
    return image, lambda cell: (cell[1], cell[0] * (width + 1) + cell[2])


def plot_paths(ax: Any, grid: GridMap, paths: list[list[list[int]] | None], title: str) -> None:
    """The map, the planner's fewest-turn shortest path (dashed) and the learned greedy paths (on a voxel map
    its floors side by side, a change of floor a jump between them)."""
    image, place = _map_image(grid)
    ax.imshow(image, cmap="gray", vmin=0, vmax=1)
    optimum = fewest_turn_shortest_path(grid) or []
    if optimum:
        rows, cols = zip(*map(place, optimum), strict=True)
        ax.plot(cols, rows, "--", color="tab:green", lw=2.5, label="planner optimum")
    for i, path in enumerate(p for p in paths if p):
        rows, cols = zip(*map(place, path), strict=True)
        jitter = (i - len(paths) / 2) * 0.04
        ax.plot(np.array(cols) + jitter, np.array(rows) + jitter, "-", color="tab:blue", lw=1.2, alpha=0.7,
                label="greedy (per seed)" if i == 0 else None)
    ax.plot(*place(grid.start)[::-1], "o", color="tab:orange")
    ax.plot(*place(grid.goal)[::-1], "*", color="tab:red", ms=12)
    ax.set_title(title, fontsize=8)
    ax.set_xticks([])
    ax.set_yticks([])
    ax.legend(fontsize=7, loc="lower left")


def _figure(panels: int) -> tuple[Any, list[Any]]:
    cols = min(panels, 3)
    rows = -(-panels // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 3.6 * rows), squeeze=False)
    flat = list(axes.ravel())
    for ax in flat[panels:]:
        ax.set_visible(False)
    return fig, flat[:panels]


def write_path_gif(grid: GridMap, path: list[list[int]] | None, out: Path) -> bool:
    """The robot along a recorded greedy path, as a GIF at ``out``; False (nothing written) without a path."""
    from harness.run.play import path_frames, write_gif

    if not path:
        return False
    write_gif(path_frames(grid, path), out)
    return True


def _save(fig: Any, path: Path) -> None:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


# --- a single run --------------------------------------------------------------------------------------------


def run_report(run_dir: Path) -> Path:
    """Figures and ``report.md`` for one run folder."""
    summary = read_summary(run_dir)
    config = read_config(run_dir)
    episodes = read_episodes(run_dir)
    fig, (ax,) = _figure(1)
    plot_steps(ax, [episodes["steps"].tolist()], f"{config.name} seed {config.seed}")
    _save(fig, run_dir / "steps_per_episode.png")
    fig, (ax,) = _figure(1)
    grid = map_of(config)
    plot_paths(ax, grid, [summary["final_greedy"]["path"]], f"{config.name}: final greedy path")
    _save(fig, run_dir / "greedy_paths.png")
    animated = write_path_gif(grid, summary["final_greedy"]["path"], run_dir / "greedy_path.gif")
    greedy, optimal = summary["final_greedy"], summary["optimal"]
    # A summary written before the convergence block: every definition recomputed from the run's episodes.csv.
    by_definition = summary["convergence"]["episodes"] if "convergence" in summary else \
        convergence_episodes({c: episodes[c].tolist() for c in episodes.columns}, config.convergence)
    c = config.convergence
    params = f"W {c.window}, p {c.fraction}, t {c.tolerance}"
    rows = [[f"convergence episode (`{c.definition}`, {params})", summary["convergence_episode"] or NO_CONVERGENCE,
             "-"],
            *([f"convergence episode: `{name}`", by_definition.get(name) or NO_CONVERGENCE, "-"]
              for name in CONVERGENCE_DEFINITIONS),
            ["maximum steps", summary["max_steps"], "-"],
            ["minimum steps", summary["min_steps"] if summary["min_steps"] is not None else "-", "-"],
            ["final greedy path reaches the goal", greedy["success"], True],
            ["final greedy path length", greedy["path_length"], optimal["path_length"]],
            ["final greedy turns", greedy["turns"], optimal["turns"]],
            ["episodes / timesteps", f"{summary['episodes']} / {summary['timesteps']}", "-"],
            ["wall seconds / fps", f"{summary['wall_seconds']} / {summary['fps']}", "-"]]
    text = f"""# Run report: {config.name}, seed {config.seed}

{markdown_table(["measure", "ours", "planner optimum"], rows)}

![steps per episode](steps_per_episode.png)

![greedy path](greedy_paths.png)
"""
    if animated:
        text += "\n![the robot along the final greedy path](greedy_path.gif)\n"
    path = run_dir / "report.md"
    path.write_text(text, encoding="utf-8")
    return path


# --- a sweep -------------------------------------------------------------------------------------------------


def _cell_figure(sweep: Any, path: Path, draw: Any) -> None:
    """One panel per cell, titled by the cell, drawn by ``draw(cell, ax, title)``, saved to ``path``."""
    fig, axes = _figure(len(sweep.cells))
    for cell, ax in zip(sweep.cells, axes, strict=True):
        draw(cell, ax, textwrap.fill(cell.title, 48))
    _save(fig, path)


def km_figure(sweep: Any, summaries: dict[tuple[int, int], dict[str, Any]], path: Path) -> None:
    """``convergence_km.png``: one curve per cell of the fraction of its seeds converged by episode e, by the
    cell's convergence definition, the runs censored as the tables' KM median censors them. When no run of any
    cell converged, the curves would all be the flat line at 0, drawn over one another: the figure says so in
    words instead (`plot_no_convergence`)."""
    from harness.sweep.table import censored_runs

    curves, converged, runs_in_all = [], 0, 0
    for cell in sweep.cells:
        runs = [summary for (index, _), summary in sorted(summaries.items()) if index == cell.index]
        episodes, budgets = censored_runs(cell, runs)
        converged += sum(e is not None for e in episodes)
        runs_in_all += len(runs)
        curves.append((textwrap.shorten(cell.title, 60), converged_fraction_curve(episodes, budgets)))
    names = ", ".join(dict.fromkeys(cell.config.convergence.definition for cell in sweep.cells))
    fig, ax = plt.subplots(figsize=(7.5, 4.5))
    title = f"{sweep.spec.name}: seeds converged by episode e ({names}; not converged: censored at the budget)"
    if converged:
        plot_converged_fraction(ax, curves, title)
    else:
        plot_no_convergence(ax, runs_in_all, title)
    _save(fig, path)


def plot_no_convergence(ax: Any, runs: int, title: str) -> None:
    """The converged-fraction panel of a sweep of which no run converged: its axes and title, and in their
    middle the sentence "no run converged within the budget (N runs)"."""
    ax.set_ylim(-0.02, 1.02)
    ax.set_xlabel("episode")
    ax.set_ylabel("fraction of seeds converged (Kaplan-Meier)")
    ax.set_title(title, fontsize=8)
    ax.text(0.5, 0.5, f"no run converged within the budget ({runs} run{'s' if runs != 1 else ''})",
            transform=ax.transAxes, ha="center", va="center", fontsize=11)


def sweep_report(sweep_dir: Path, out: Path | None = None, storage: str | None = None) -> Path:
    """Trend table, figures and ``report.md`` for a sweep folder, written into ``out`` (default: the folder).

    The sweep is read as it ran (`harness.sweep.sweep_folder.read_sweep`) and its study only read (a journal without
    its lock), so that a sweep folder on a read-only disk reports into another ``out``. A study on a server is
    read from ``storage`` (``--storage``) or a server the user confirmed (`harness.sweep.sweep_folder.storage_to_open`).
    """
    from harness.sweep import SweepRun, collect, write_tables
    from harness.sweep.table import budget_text, definitions_markdown, definitions_table

    run = SweepRun.from_folder(sweep_dir, storage)
    sweep = read_sweep(sweep_dir)
    summaries, curves = collect(run, sweep, read_only=True)
    out = sweep_dir if out is None else out
    out.mkdir(parents=True, exist_ok=True)
    table_path = write_tables(run, sweep, summaries, out)

    def of_cell(data: dict[tuple[int, int], Any], cell: Any) -> list[Any]:
        return [value for (index, _), value in sorted(data.items()) if index == cell.index]

    _cell_figure(sweep, out / "steps_per_episode.png", lambda cell, ax, title: plot_steps(
        ax, [c["steps"] for c in of_cell(curves, cell) if c.get("steps")], title))
    _cell_figure(sweep, out / "greedy_paths.png", lambda cell, ax, title: plot_paths(
        ax, map_of(cell.config), [s["final_greedy"]["path"] for s in of_cell(summaries, cell)], title))
    definitions = ", ".join(dict.fromkeys(f"`{cell.config.convergence.definition}`" for cell in sweep.cells))
    km_figure(sweep, summaries, out / "convergence_km.png")
    animations = []
    for cell in sweep.cells:
        first = of_cell(summaries, cell)[:1]
        name = f"greedy_cell-{cell.index}.gif"
        if first and write_path_gif(map_of(cell.config), first[0]["final_greedy"]["path"], out / name):
            animations.append(f"**{cell.title}**\n\n![{cell.title}]({name})\n")
    done = len(summaries)
    total = len(run.targets(sweep))
    text = f"""# Sweep report: {sweep.spec.name} ({budget_text(sweep)})

Spec `{run.spec_path}`, {len(sweep.cells)} cells x {run.seeds} seeds ({done}/{total} runs complete),
overrides {run.overrides or 'none'}. Ours are medians over seeds; the paper's numbers come from one run each.

{table_path.read_text(encoding='utf-8').split(chr(10), 2)[2]}
## Every convergence definition

Per definition (README, "The measures, defined once"): converged seeds / seeds, and the median episode over the
converged seeds.

{definitions_markdown(definitions_table(sweep, summaries, curves), sweep.swept_keys)}
## Seeds converged by episode (Kaplan-Meier)

Per cell, the fraction of its seeds converged by episode e by the cell's convergence definition ({definitions}):
one minus the Kaplan-Meier survival curve, which counts a run that did not converge as censored at the budget;
the band is the pointwise 95% interval. The KM median of the tables is where a curve crosses one half.

![seeds converged by episode](convergence_km.png)

## Steps per episode (paper Figs. 7 and 9)

![steps per episode](steps_per_episode.png)

## Final greedy paths beside the planner's optimum (paper Figs. 8 and 10)

![greedy paths](greedy_paths.png)
"""
    if animations:
        text += "\n## The robot along each cell's final greedy path (first seed)\n\n" + "\n".join(animations)
    path = out / "report.md"
    path.write_text(text, encoding="utf-8")
    return path


def write_report(directory: str | Path, out: str | Path | None = None, storage: str | None = None) -> Path:
    """Write ``report.md`` and the figures of a sweep folder or a run folder, into ``out`` (a sweep's; default:
    the folder itself); return the report's path. ``storage``: a sweep's study storage (`sweep_report`)."""
    directory = Path(directory)
    if is_sweep_folder(directory):
        return sweep_report(directory, Path(out) if out is not None else None, storage)
    if out is not None:
        raise ConfigError("--out", str(out), "is for a sweep folder's report; a run folder's report is written into "
                          "the run folder.")
    if (directory / SUMMARY).exists():
        return run_report(directory)
    raise ConfigError(str(directory), "", f"neither a sweep folder (no {SWEEP_FILE}) nor a run folder (no "
                      f"{SUMMARY}).")
