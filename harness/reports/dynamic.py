"""The dynamic report: the comparison's learners with moving obstacles, and on maps never trained
on ->
results/dynamic.md.

Usage (``make dynamic`` runs it after the three sweeps)::

    harness analyze dynamic runs/dynamic-m1 runs/dynamic-m2 --generalise runs/dynamic-generalise
        [--definition greedy_window] [--command "make dynamic"] [--note TEXT] [--out results/dynamic.md]

The dynamic maps' sections take the statistics of ``results/sota.md`` (`harness.reports.sota`: steps to converge
as a share of the budget, their interquartile mean with a 95% stratified bootstrap interval, the Kaplan-Meier
median convergence episode, log-rank tests against the paper's literal learner, the probability of improvement),
with the space-time planner's optimum (`envs.planning.env_optimum`) in place of the static one, and a GIF of the
best learner's final greedy path among the moving obstacles (``dynamic-m1.gif``...): the learner of the lowest
IQM, the shortest of its successful final paths (or, if none reached the goal, its first seed's path).

The generalisation section reads each run's ``evaluation`` (``summary.json``, `harness.run.evaluation`): per learner
and training map size, the success rate on M1, on M2 and on the held-out random maps, each the mean over seeds
with a 95% percentile bootstrap interval over seeds, the mean path length over the optimum (successful
episodes), and the collisions.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from envs.planning import env_optimum
from harness.core.environment import make_env
from harness.core.formatting import MISSING, fixed, interval_text, markdown_lines
from harness.reports import sota
from harness.run.play import canvas_for, draw, write_gif
from harness.sweep import sweep_folder as folder


def _rank(learner: sota.Learner) -> tuple[float, int]:
    return float(sota.iqm(np.array(learner.steps))), -sum(learner.success)


def fmt_iqm(learner: sota.Learner) -> str:
    return sota.fmt(float(sota.iqm(np.array(learner.steps))))


def best_learner(learners: list[sota.Learner]) -> sota.Learner | None:
    """The learner of the lowest IQM steps to converge, ties to more final successes, then to the first in the
    table; None without runs."""
    ran = [lr for lr in learners if lr.steps]
    return min(ran, key=_rank) if ran else None


def best_path_gif(cell: folder.CellRuns, config: Any, out: Path) -> str:
    """Write the GIF of one learner's (``cell``'s) best final greedy path (see the module docstring) among the
    movers; a sentence saying which run it shows."""
    env = make_env(config).unwrapped
    summaries = [(run.seed, run.summary["final_greedy"]) for run in cell.runs]
    good = [(len(g["path"]), seed, g) for seed, g in summaries if g["success"]]
    seed, greedy = (min(good)[1], min(good)[2]) if good else summaries[0]
    schedule = env.mover_schedule
    canvas = canvas_for(env.grid)  # a voxel map's floors side by side
    cells = [tuple(int(i) for i in cell) for cell in greedy["path"]]
    frames = [draw(canvas, cells[: t + 1], [tuple(m) for m in schedule[t % len(schedule)]])
              for t in range(len(cells))]
    write_gif(frames, out)
    env.close()
    ending = "reaches the goal" if greedy["success"] else "does not reach the goal (no seed's did)"
    return f"seed {seed}'s final greedy path, {len(cells) - 1} steps; it {ending}"


def dynamic_section(sweep_dir: Path, definition: str, out: Path) -> tuple[list[str], list[sota.Learner]]:
    """One dynamic map's section: the learner table beside the space-time optimum, the figure and the GIF."""
    cells = folder.read_runs(sweep_dir)
    learners, grid_map, timing = sota.read_sweep(sweep_dir, definition)
    config = cells[0].config
    env = make_env(config).unwrapped
    best_opt = env_optimum(env)
    env.close()
    baseline = next((lr for lr in learners if lr.name == sota.BASELINE), None)
    png = out.with_name(f"{sweep_dir.name}.png")
    sota.figure(learners, grid_map, f"{config.env.id}: {len(learners)} learners, {learners[0].budget} steps each",
                png)
    best = best_learner(learners)
    gif = out.with_name(f"{sweep_dir.name}.gif")
    shown = best_path_gif(cells[learners.index(best)], config, gif) if best else ""
    total = sum(sum(lr.seconds) for lr in learners)
    wall = timing.get("wall_seconds")
    lines = [f"### {sweep_dir.name} ({config.env.id})", "",
             f"{sum(len(lr.steps) for lr in learners)} runs; their training time adds up to {total:.0f} s (each "
             "run's summary.json)" + (f"; the sweep's wall time {wall:.0f} s (timing.json)." if wall else "."),
             f"Planner: the space-time optimum (`envs.planning.space_time_path`, the patrols known) is "
             f"{best_opt['path_length']} steps with {best_opt['turns']} turns; without the movers "
             f"{sota.optimum(grid_map)['path_length']}.", "",
             *sota.learner_table(learners, best_opt, baseline), ""]
    if best is not None:
        tied = [lr.name for lr in learners if lr.steps and _rank(lr) == _rank(best)]
        why = (f"Best learner by IQM: {best.name}" if len(tied) == 1 else
               f"No learner is best: {len(tied)} tie on IQM {fmt_iqm(best)} with {sum(best.success)} final "
               f"successes; here is the first of them, {best.name}")
        lines += [f"{why}. The GIF shows {shown} (the robot blue, its trail light blue, the movers orange).", "",
                  f"![{sweep_dir.name}]({gif.name})", ""]
    return [*lines, f"![{sweep_dir.name} curves]({png.name})", ""], learners


def _mean_interval(values: Sequence[float]) -> str:
    """``mean [low, high]``: the mean over seeds with its 95% percentile bootstrap interval (`sota.stratified_interval`
    with one stratum; the mean alone where the interval is a point, "-" for no value)."""
    if not len(values):
        return MISSING
    mean = float(np.mean(values))
    low, high = sota.stratified_interval([values], sota.pooled_mean)
    return fixed(mean) if low == high else interval_text(fixed(mean), fixed(low), fixed(high))


def generalise_row(name: str, runs: list[dict[str, Any]]) -> list[str]:
    """One learner's held-out results (see the module docstring) from its runs' summaries."""
    evals = [s["evaluation"] for s in runs if s.get("evaluation")]
    by_map = [{m["map"]: m for m in e["maps"]} for e in evals]
    randoms = [float(np.mean([m["success_rate"] for k, m in e.items() if k.startswith("random:")])) for e in by_map]
    ratios = [e["length_ratio"] for e in evals if e["length_ratio"] is not None]
    cells = [name, str(len(evals)),
             _mean_interval([e["m1"]["success_rate"] for e in by_map if "m1" in e]),
             _mean_interval([e["m2"]["success_rate"] for e in by_map if "m2" in e]),
             _mean_interval(randoms),
             f"{np.mean(ratios):.2f}" if ratios else "-",
             f"{np.mean([e['collisions'] for e in evals]):.1f}" if evals else "-",
             f"{np.mean([s['wall_seconds'] for s in runs]):.1f}" if runs else "-"]
    return cells


def generalise_section(sweep_dir: Path) -> list[str]:
    """The held-out maps table: one row per cell (learner x training maps) of the generalisation sweep."""
    rows = [generalise_row(f"{cell.config.name} ({cell.config.env.kwargs.get('map')})",
                           [run.summary for run in cell.runs]) for cell in folder.read_runs(sweep_dir)]
    lines = markdown_lines(["learner (training maps)", "runs", "success on M1", "success on M2",
                            "success on held-out random maps", "path / optimum (mean)", "collisions per run (mean)",
                            "s per run"], rows)
    wall = folder.read_timing(sweep_dir).get("wall_seconds")
    return [f"### {sweep_dir.name}", "", *([f"Sweep wall time {wall:.0f} s (timing.json).", ""] if wall else []),
            *lines, ""]


def write_dynamic(out: Path, sweeps: Sequence[Path], generalise: Path | None, definition: str = "greedy_window",
                  command: str = "make dynamic", note: str = "", wall_seconds: float | None = None) -> Path:
    """Write ``out`` (``harness analyze dynamic``) and its figures and GIFs beside it."""
    maps: list[list[sota.Learner]] = []
    sections: list[str] = []
    for sweep_dir in sweeps:
        lines, learners = dynamic_section(sweep_dir, definition, out)
        sections += lines
        maps.append(learners)
    profile = out.with_name(f"{out.stem}-profiles.png")
    sota.profile_figure(maps, profile)
    wall = f" Wall time {wall_seconds / 60:.0f} min ({wall_seconds:.0f} s)." if wall_seconds else ""
    text = ["# Moving obstacles and unseen maps", "",
            f"Command: `{command}`.{wall}", "", *([note, ""] if note else []),
            "Every learner of a dynamic map trains under the same budget of environment steps; convergence is "
            f"`{definition}` (README, \"The measures, defined once\"), recomputed from each run's episodes.csv, on "
            "the greedy rollout among the movers (the state: the robot's cell x the patrols' phase). Steps to "
            "converge are a share of the budget (1.00: never converged). Statistics as in results/sota.md: "
            "IQM with a 95% percentile bootstrap interval (scipy; stratified by map where maps are pooled), "
            "2000 resamples; the KM median episode (Kaplan-Meier, runs that did not converge censored at their "
            "own episode count) with its 95% Brookmeyer-Crowley interval; log-rank p of each learner's steps "
            f"to converge against {sota.BASELINE}'s on the same map. Tabular Q-learning applies here: the "
            "patrols repeat every episode, so its state (cell x phase) holds them: it knows the movers' phase (a "
            "clock of the step count), which the network learners do not see (their observation shows the movers' "
            "cells, the same at two phases where a patrol passes a cell both ways). A collision with a mover is "
            "the paper's -1 and ends the episode (`on_collision: terminate`). In the figures the dashed line is "
            "the static optimum (without movers); the tables give the space-time optimum.", "",
            "## Both dynamic maps", "", *sota.aggregate_table(maps), "",
            f"![performance profiles]({profile.name})", "", "## Per dynamic map", "", *sections]
    if generalise is not None:
        text += ["## Unseen maps", "",
                 "Each learner trains on a fresh random map (density 0.25) at every reset, of 9x9 or of 11x11, "
                 "seeing its 5x5 egocentric window and the goal's offset (`env.kwargs.view: {radius: 2}`), and its "
                 "final policy then plays one greedy episode on each held-out map (`evaluation:`): M1, M2 and 20 "
                 "random maps of seeds 100000-100009 (9x9 and 11x11), which no training draw uses (a training "
                 "map's seed is a 63-bit draw of the run's generator). Success: the share of those maps whose "
                 "episode reaches the goal, mean over seeds [95% bootstrap interval over seeds]; path / optimum: "
                 "the successful episodes' steps over the BFS optimum; collisions: a run's episodes (one per map) that "
                 "ended on a wall.",
                 "", *generalise_section(generalise)]
    out.write_text("\n".join(text) + "\n", encoding="utf-8")
    return out
