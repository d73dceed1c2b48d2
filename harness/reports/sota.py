"""The state-of-the-art comparison's report: the paper's learner against SB3 and sb3-contrib baselines ->
results/sota.md.

Usage (``make sota`` runs it after the two sweeps)::

    harness analyze sota runs/sota-m1 runs/sota-m2 [--tuned runs/sota-tuned-m1 runs/sota-tuned-m2]
        [--definition greedy_window] [--out results/sota.md]

Each DIR is a sweep folder of ``sweeps/sota-m*.yaml`` (``mode: configs``, one cell per learner, every learner
under the same budget of environment steps); ``--tuned`` gives, map by map in the same order, the sweep folders
of ``sweeps/sota-tuned-m*.yaml``, whose learners (``experiments/sota/tuned/``, from one equal ``harness tune``
search each) join the map's learners as "<learner> (tuned)". Per run:

- steps to converge: the environment steps (``timesteps``, across all of a learner's environments) at the end
  of the convergence episode, by ``--definition`` (`harness.core.metrics`), recomputed from ``episodes.csv``;
  a run that never converged counts as the whole budget. Normalised by the budget, so 0 is best and 1 is never.
- final success: whether the greedy policy at the end reaches the goal; the final path's length and turns
  beside the planner's optimum (`envs.planning.optimum`).
- convergence as censored data (`harness.core.survival`): the Kaplan-Meier median convergence episode with its 95%
  interval, a run that did not converge censored at its own episode count (these sweeps budget steps, not
  episodes), and per map the log-rank test of each learner's steps to converge against the paper's literal
  learner's, every run that did not converge censored at the step budget (the one unit every learner shares:
  an "episode" of a learner with 8 environments is not one of a learner with one).

Aggregates follow Agarwal et al. (NeurIPS 2021) and the definitions of their library, rliable (``rliable.metrics``,
``rliable.library``), computed with scipy: the interquartile mean (``scipy.stats.trim_mean``, 25% cut at each end,
over all runs pooled: rliable's ``aggregate_iqm``) with a 95% stratified bootstrap interval (``scipy.stats.bootstrap``
with one sample per map, each resampled on its own: rliable's ``StratifiedBootstrap``), the probability of
improvement P(X < Y) + P(X = Y) / 2 of each learner over the paper's literal setting (the Mann-Whitney U statistic
over n*m, ``scipy.stats.mannwhitneyu``, averaged over maps: rliable's ``probability_of_improvement`` with lower
steps better), and performance profiles (`performance_profile`: the fraction of runs that converged within a
fraction tau of the budget: rliable's ``create_performance_profile`` of the steps to converge, a run counted at
tau when it converged at or before it). rliable itself is not installed: its last release (1.2.0) needs
``arch >= 5.3.1, < 8``, and arch 7.2.0, the newest below 8, fails to import under pandas 3 (``TypeError:
deprecate_kwarg() missing 1 required positional argument``), the pandas this project installs. Forced beside arch
8 (which pip refuses: ResolutionImpossible), rliable's ``aggregate_iqm`` and ``probability_of_improvement`` equal
the figures here, but its bootstrap and profiles fail (arch 8 takes ``random_state`` for data: TypeError).
"""

from __future__ import annotations

import json
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
import scipy.stats

from envs.planning import optimum
from harness.config.errors import ConfigError
from harness.config.schema import ConvergenceConfig
from harness.core.formatting import MISSING, fixed, interval_text, markdown_lines, p_value
from harness.core.formatting import km_text as format_km
from harness.core.metrics import convergence_episodes
from harness.core.survival import censoring_point, km_median, logrank
from harness.reports.report import plot_paths
from harness.sweep import sweep_folder as folder

#: Resamples of every bootstrap, and its generator's seed (the report is reproducible).
RESAMPLES = 2000
SEED = 0
#: Points of the success-vs-steps curves.
CURVE_POINTS = 60
#: The learner every probability of improvement is taken against.
BASELINE = "paper literal"
#: Display names of the experiment configs' names (``m1-ppo`` -> ``PPO``), in the tables' order.
NAMES = {"paper": "paper literal", "best": "paper best variant", "dqn-sb3": "SB3 DQN (defaults)",
         "qrdqn": "QR-DQN", "ppo": "PPO", "maskable-ppo": "MaskablePPO", "a2c": "A2C", "qlearning": "Q-learning",
         "qlearning-masked": "Q-learning (masked)"}


@dataclass
class Learner:
    """One learner on one map: per seed the normalised steps to converge, the convergence episode and the episode
    it is censored at, the final path, the greedy curve."""

    name: str
    env_id: str
    budget: int
    episode_budget: int | None = None  # budget.episodes (null in the sota sweeps)
    steps: list[float] = field(default_factory=list)  # steps to converge / budget; 1.0 = never
    converged_at: list[int | None] = field(default_factory=list)  # steps to converge; None = never
    episodes: list[int | None] = field(default_factory=list)  # convergence episode; None = never
    censored_at: list[int] = field(default_factory=list)  # `harness.core.survival.censoring_point` of each run
    converged: list[bool] = field(default_factory=list)
    success: list[bool] = field(default_factory=list)
    path_length: list[int | None] = field(default_factory=list)
    turns: list[int | None] = field(default_factory=list)
    paths: list[list[list[int]] | None] = field(default_factory=list)
    curves: list[tuple[np.ndarray, np.ndarray]] = field(default_factory=list)  # (timesteps, greedy_success)
    seconds: list[float] = field(default_factory=list)
    timesteps: list[int] = field(default_factory=list)


#: What the tuning table's section says before the table.
TUNING_TEXT = ("Each \"(tuned)\" learner comes from one `harness tune` search of the same size: 4 of its own "
               "keys (sweeps/tune-sota/m2-<learner>.yaml), 16 trials of 2 seeds (100 and 101, apart from the "
               "comparison's 0-9) on M2, under the comparison's budget of 15,000 steps, TPE with median pruning "
               "(`make tune-sota`). A trial's score is the median over its seeds of the step at which the run "
               "converged; a run that never converged scores 15,000 x (2 - s), s its greedy success share. "
               "A best score of 30000 means no trial's greedy policy ever reached the goal: the search had "
               "nothing to go on, and the \"tuned\" values are its first trial's. The values found on M2 also "
               "run on M1, untuned there.")

#: Display names of the tuned learners where "<name> (tuned)" reads wrong.
TUNED_NAMES = {"paper": "paper's DQN (tuned)", "dqn-sb3": "SB3 DQN (tuned)"}


def display_name(config_name: str, tuned: bool = False) -> str:
    """``m2-maskable-ppo`` -> ``MaskablePPO``; with ``tuned`` (a config of experiments/sota/tuned/, named
    ``m2-maskable-ppo-tuned``) ``MaskablePPO (tuned)``."""
    key = config_name.split("-", 1)[1] if "-" in config_name else config_name
    if tuned:
        key = key.removesuffix("-tuned")
        return TUNED_NAMES.get(key, f"{NAMES.get(key, key)} (tuned)")
    return NAMES.get(key, config_name)


def read_sweep(sweep_dir: Path, definition: str, tuned: bool = False) -> tuple[list[Learner], Any, dict[str, Any]]:
    """Every learner (cell) of a sweep folder (`harness.sweep.sweep_folder.read_runs`), the map, and the sweep's
    timing."""
    learners, grid = [], None
    for cell in folder.read_runs(sweep_dir):
        config = cell.config
        grid = grid or folder.map_of(config)
        params = config.convergence.model_copy(update={"definition": definition})
        source = cell.cell.values.get("config")  # configs mode: the experiment file of the cell
        name = display_name(Path(source).stem if source else config.name, tuned)
        learner = Learner(name, config.env.id, int(config.budget.timesteps), config.budget.episodes)
        # By folder name (seed-10 before seed-2): the order this report's bootstrap draws have always resampled.
        for run in sorted(cell.runs, key=lambda run: run.path):
            read_run(run, learner, params)
        learners.append(learner)
    return learners, grid, folder.read_timing(sweep_dir)


def read_run(run: folder.FinishedRun, learner: Learner, params: ConvergenceConfig) -> None:
    """Add one finished run of ``learner``, judged by ``params``."""
    summary, rows = run.summary, run.episodes
    episode = convergence_episodes(rows, params)[params.definition] if len(rows) else None
    at = int(rows["timesteps"].iloc[episode - 1]) if episode else None
    if at is not None and at > learner.budget:  # dqn and qlearning finish the episode that crosses the budget
        at = None
    learner.converged.append(at is not None)
    learner.steps.append(at / learner.budget if at is not None else 1.0)
    learner.converged_at.append(at)
    learner.episodes.append(episode if at is not None else None)
    learner.censored_at.append(censoring_point(learner.episode_budget, int(summary["episodes"])))
    final = summary["final_greedy"]
    learner.success.append(bool(final["success"]))
    learner.path_length.append(final["path_length"] if final["success"] else None)
    learner.turns.append(final["turns"] if final["success"] else None)
    learner.paths.append(final["path"] if final["success"] else None)
    learner.curves.append((rows["timesteps"].to_numpy(), rows["greedy_success"].to_numpy(dtype=float)))
    learner.seconds.append(float(summary["wall_seconds"]))
    learner.timesteps.append(int(summary["timesteps"]))


# --- statistics (scipy) --------------------------------------------------------------------------------------


def iqm(values: np.ndarray, axis: int = -1) -> np.ndarray:
    """Interquartile mean: the mean of the middle 50% of the values (25% trimmed from each end)."""
    return scipy.stats.trim_mean(values, 0.25, axis=axis)


def stratified_interval(samples: Sequence[Sequence[float]], statistic: Callable[..., Any]) -> tuple[float, float]:
    """95% percentile interval of ``statistic`` over the pooled runs, resampling the runs of each map (stratum)
    on their own: scipy's multi-sample bootstrap is the stratified bootstrap."""
    data = tuple(np.asarray(s, dtype=float) for s in samples)
    if sum(len(s) for s in data) < 2 or all(np.ptp(s) == 0 for s in data if len(s)):
        value = float(statistic(*data, axis=-1))
        return value, value

    def pooled(*groups: np.ndarray, axis: int = -1) -> np.ndarray:
        return statistic(*groups, axis=axis)

    result = scipy.stats.bootstrap(data, pooled, n_resamples=RESAMPLES, confidence_level=0.95,
                                   method="percentile", vectorized=True, rng=np.random.default_rng(SEED))
    return float(result.confidence_interval.low), float(result.confidence_interval.high)


def pooled_iqm(*groups: np.ndarray, axis: int = -1) -> np.ndarray:
    return iqm(np.concatenate(groups, axis=axis), axis=axis)


def pooled_mean(*groups: np.ndarray, axis: int = -1) -> np.ndarray:
    return np.mean(np.concatenate(groups, axis=axis), axis=axis)


def improvement(x: Sequence[float], y: Sequence[float]) -> float:
    """P(X < Y) + P(X = Y) / 2 for steps to converge (lower is better): U / (n m) of the Mann-Whitney test."""
    if not len(x) or not len(y):
        return float("nan")
    result = scipy.stats.mannwhitneyu(np.asarray(y, dtype=float), np.asarray(x, dtype=float))
    return float(result.statistic / (len(x) * len(y)))


def improvement_interval(pairs: Sequence[tuple[Sequence[float], Sequence[float]]]) -> tuple[float, float, float]:
    """The probability of improvement averaged over maps, with a 95% stratified bootstrap interval (each map's
    runs of each learner resampled on their own)."""
    rng = np.random.default_rng(SEED)
    point = float(np.mean([improvement(x, y) for x, y in pairs]))
    draws = []
    for _ in range(RESAMPLES // 4):  # U statistics do not vectorise over resamples; 500 draws suffice here
        draws.append(np.mean([improvement(rng.choice(x, len(x)), rng.choice(y, len(y))) for x, y in pairs]))
    low, high = np.percentile(draws, [2.5, 97.5])
    return point, float(low), float(high)


def success_curve(curves: Sequence[tuple[np.ndarray, np.ndarray]], grid: np.ndarray) -> np.ndarray:
    """(seeds, points): whether each seed's greedy policy reaches the goal at each step of ``grid`` (the last
    recorded episode at or before that step; 0 before the first)."""
    out = np.zeros((len(curves), len(grid)))
    for i, (steps, success) in enumerate(curves):
        if not len(steps):  # no episode finished within the budget
            continue
        index = np.searchsorted(steps, grid, side="right") - 1
        out[i] = np.where(index >= 0, success[np.clip(index, 0, None)], 0.0)
    return out


# --- output --------------------------------------------------------------------------------------------------


def fmt(value: float | None, digits: int = 2) -> str:
    """A statistic of this report: ``digits`` decimals, "-" for none (`harness.core.formatting.fixed`)."""
    return fixed(value, digits)


def km_text(learner: Learner) -> str:
    """The Kaplan-Meier median convergence episode ``median [low, high]`` ("-": a bound not reached), or "not
    reached"."""
    return format_km(km_median(learner.episodes, learner.censored_at), lambda value: fmt(value, 0))


def logrank_text(learner: Learner, baseline: Learner | None) -> str:
    """The log-rank p-value of ``learner``'s steps to converge against ``baseline``'s, both censored at their step
    budget; "-" for the baseline itself, without one, or where the test is undefined (neither converged)."""
    if baseline is None or learner is baseline:
        return MISSING
    test = logrank(learner.converged_at, learner.budget, baseline.converged_at, baseline.budget)
    return p_value(test.pvalue) if test is not None else MISSING


#: The columns of a map's learner table.
LEARNER_COLUMNS = ("learner", "seeds converged", "IQM steps to converge (share of budget) [95% CI]",
                   "median steps to converge", "KM median episode [95% CI]", "log-rank p vs paper literal (steps)",
                   "final greedy reaches G", "final path length (median)", "turns (median)", "s per run")


def _median_text(values: Sequence[float], none: str = MISSING) -> str:
    return fmt(float(np.median(values)), 0) if values else none


def learner_row(learner: Learner, baseline: Learner | None) -> list[str]:
    """One learner's row of `learner_table`."""
    if not learner.steps:
        return [learner.name, "0 runs", *[MISSING] * (len(LEARNER_COLUMNS) - 2)]
    low, high = stratified_interval([learner.steps], pooled_iqm)
    reached = [s * learner.budget for s, c in zip(learner.steps, learner.converged, strict=True) if c]
    return [learner.name, f"{sum(learner.converged)}/{len(learner.steps)}",
            interval_text(fmt(float(iqm(np.array(learner.steps)))), fmt(low), fmt(high)),
            _median_text(reached, "never"), km_text(learner), logrank_text(learner, baseline),
            f"{sum(learner.success)}/{len(learner.success)}",
            _median_text([v for v in learner.path_length if v is not None]),
            _median_text([v for v in learner.turns if v is not None]), fmt(float(np.mean(learner.seconds)), 1)]


def learner_table(learners: list[Learner], optimum: dict[str, int], baseline: Learner | None = None) -> list[str]:
    """One row per learner of a map, then the planner's optimum; ``baseline`` (the map's paper literal learner)
    is what the log-rank column tests each learner against."""
    planner = ["planner optimum", *[MISSING] * 5, "yes", optimum["path_length"], optimum["turns"], MISSING]
    return markdown_lines(LEARNER_COLUMNS, [*(learner_row(lr, baseline) for lr in learners), planner])


def aggregate_row(name: str, by_name: list[dict[str, Learner]], baseline: list[list[float]]) -> list[str] | None:
    """One learner's row of `aggregate_table`, both maps pooled; None for a learner with no runs."""
    steps = [m[name].steps for m in by_name if name in m and m[name].steps]
    success = [np.asarray(m[name].success, dtype=float) for m in by_name if name in m and m[name].success]
    if not steps:
        return None
    s_low, s_high = stratified_interval(steps, pooled_iqm)
    f_low, f_high = stratified_interval(success, pooled_mean)
    point = float(pooled_iqm(*[np.asarray(s) for s in steps]))
    rate = float(pooled_mean(*success))
    if name == BASELINE or len(baseline) != len(steps):
        poi = MISSING
    else:
        p, p_low, p_high = improvement_interval(list(zip(steps, baseline, strict=True)))
        poi = interval_text(fmt(p), fmt(p_low), fmt(p_high))
    return [name, interval_text(fmt(point), fmt(s_low), fmt(s_high)),
            interval_text(fmt(rate), fmt(f_low), fmt(f_high)), poi]


def aggregate_table(maps: list[list[Learner]]) -> list[str]:
    """One row per learner of the first map, its runs on every map pooled: IQM steps to converge and final
    success with their stratified intervals, and the probability of improvement over the paper literal learner."""
    by_name = [{learner.name: learner for learner in learners} for learners in maps]
    baseline = [m[BASELINE].steps for m in by_name if BASELINE in m]
    rows = [aggregate_row(learner.name, by_name, baseline) for learner in maps[0]]
    return markdown_lines(["learner", "IQM steps to converge [95% CI]", "final success [95% CI]",
                           "P(improvement over paper literal) [95% CI]"], [row for row in rows if row is not None])


def figure(learners: list[Learner], grid_map: Any, title: str, out: Path) -> None:
    """Greedy success vs environment steps (fraction of seeds, with a 95% bootstrap band), and each learner's
    final greedy paths over the map beside the planner's."""
    panels = len(learners)
    cols = 5
    rows = 1 + -(-panels // cols)
    fig = plt.figure(figsize=(3.3 * cols, 3.2 * rows))
    spec = fig.add_gridspec(rows, cols)
    ax = fig.add_subplot(spec[0, :])
    budget = max(learner.budget for learner in learners)
    steps = np.linspace(0, budget, CURVE_POINTS)
    for learner in learners:
        if not learner.curves:
            continue
        data = success_curve(learner.curves, steps)
        mean = data.mean(axis=0)
        if len(data) > 1:
            result = scipy.stats.bootstrap((data,), np.mean, axis=0, n_resamples=RESAMPLES // 4,
                                           method="percentile", rng=np.random.default_rng(SEED))
            low, high = result.confidence_interval
            ax.fill_between(steps, np.nan_to_num(low, nan=mean), np.nan_to_num(high, nan=mean), alpha=0.12)
        ax.plot(steps, mean, lw=1.4, label=learner.name)
    ax.set_xlabel("environment steps")
    ax.set_ylabel("greedy policy reaches G (fraction of seeds)")
    ax.set_title(title, fontsize=9)
    ax.legend(fontsize=7, ncol=3)
    for i, learner in enumerate(learners):
        plot_paths(fig.add_subplot(spec[1 + i // cols, i % cols]), grid_map, learner.paths,
                   f"{learner.name}: {sum(learner.success)}/{len(learner.success)} reach G")
    fig.tight_layout()
    fig.savefig(out, dpi=100)
    plt.close(fig)


def performance_profile(steps: np.ndarray, converged: np.ndarray, taus: np.ndarray) -> np.ndarray:
    """The performance profile of some runs: for each tau of ``taus`` the fraction of the runs that converged
    within tau of the budget (``converged`` and ``steps <= tau``, steps a share of the budget)."""
    return np.array([(converged & (steps <= tau)).mean() for tau in taus])


def profile_figure(maps: list[list[Learner]], out: Path) -> None:
    """Performance profiles (`performance_profile`): the fraction of all runs (every map) that converged within
    tau of the budget."""
    taus = np.linspace(0, 1, 101)
    fig, ax = plt.subplots(figsize=(8, 5))
    for name in [learner.name for learner in maps[0]]:
        firsts = (next((lr for lr in m if lr.name == name), None) for m in maps)  # each map's learner of that name
        ran = [lr for lr in firsts if lr is not None and lr.steps]
        if ran:
            steps = np.concatenate([np.asarray(lr.steps, dtype=float) for lr in ran])
            converged = np.concatenate([np.asarray(lr.converged) for lr in ran])
            ax.plot(taus, performance_profile(steps, converged, taus), label=name,
                    ls="--" if "tuned" in name else "-")
    ax.set_xlabel("tau (share of the step budget)")
    ax.set_ylabel("fraction of runs converged within tau")
    ax.legend(fontsize=6, ncol=2)
    fig.tight_layout()
    fig.savefig(out, dpi=100)
    plt.close(fig)


def tuning_table(tune_dirs: Sequence[Path]) -> list[str]:
    """One row per ``harness tune`` folder (``runs/tune-sota-m2-<learner>-tune``): its trials by state, the best
    trial's score and values, and the search's wall time (first trial's start to last trial's end, tune.csv)."""
    rows = []
    for tune_dir in tune_dirs:
        trials = pd.read_csv(tune_dir / "tune.csv")
        best = json.loads((tune_dir / "best.json").read_text(encoding="utf-8"))
        states = trials["state"].value_counts()
        counts = " / ".join(str(int(states.get(s, 0))) for s in ("COMPLETE", "PRUNED", "FAIL"))
        wall = (pd.to_datetime(trials["datetime_complete"]).max()
                - pd.to_datetime(trials["datetime_start"]).min()).total_seconds()
        values = ", ".join(f"{k.split('.', 1)[1]} {v:.3g}" if isinstance(v, float) else f"{k.split('.', 1)[1]} {v}"
                           for k, v in best["params"].items())
        learner = tune_dir.name.removeprefix("tune-sota-").removesuffix("-tune")
        rows.append([display_name(learner, tuned=True), counts, f"{best['value']:.0f}", values, f"{wall:.0f} s"])
    return markdown_lines(["learner", "trials (complete / pruned / failed)", "best median score (steps)",
                           "best values", "search wall time"], rows)


def map_section(sweep_dir: Path, learners: list[Learner], grid_map: Any, timing: dict[str, Any],
                baseline: Learner | None, out: Path) -> list[str]:
    """One sweep folder's section of the report, and its figure beside ``out`` (``<folder name>.png``)."""
    env_id = learners[0].env_id
    png = out.with_name(f"{sweep_dir.name}.png")
    figure(learners, grid_map, f"{env_id}: {len(learners)} learners, {learners[0].budget} steps each", png)
    total = sum(sum(learner.seconds) for learner in learners)
    wall = timing.get("wall_seconds")
    return [f"### {sweep_dir.name} ({env_id})", "",
            f"Command: `harness sweep sweeps/{sweep_dir.name}.yaml --workers 2`; "
            f"{sum(len(lr.steps) for lr in learners)} runs; their training time adds up to {total:.0f} s "
            f"(from each run's summary.json)" + (f"; the sweep's wall time {wall:.0f} s (timing.json)."
                                                   if wall else "."), "",
            *learner_table(learners, optimum(grid_map), baseline), "", f"![{sweep_dir.name}]({png.name})", ""]


def write_sota(out: Path, sweeps: Sequence[Path], tuned: Sequence[Path] = (), tuning: Sequence[Path] = (),
               definition: str = "greedy_window", note: str = "") -> Path:
    """Write the comparison report to ``out`` and its figures beside it (``harness analyze sota``): ``sweeps`` are
    the sweep folders of ``sweeps/sota-m*.yaml``, ``tuned`` those of ``sweeps/sota-tuned-m*.yaml`` (one per map,
    in the same order), ``tuning`` the ``harness tune`` folders for the table of how each was tuned.

    Raises:
        ConfigError: ``tuned`` does not give one folder per map, a folder is not a sweep folder, or a tuned
            folder runs on another map than its map's first.
    """
    if tuned and len(tuned) != len(sweeps):
        raise ConfigError("--tuned", "", f"{len(tuned)} folders for {len(sweeps)} maps; give one per map.")
    maps: list[list[Learner]] = [[] for _ in sweeps]
    sections: list[str] = []
    folders = [(i, d, False) for i, d in enumerate(sweeps)] + [(i, d, True) for i, d in enumerate(tuned)]
    for index, sweep_dir, is_tuned in folders:
        learners, grid_map, timing = read_sweep(sweep_dir, definition, is_tuned)
        if maps[index] and maps[index][0].env_id != learners[0].env_id:
            raise ConfigError(str(sweep_dir), "", f"runs on {learners[0].env_id}, but its map's first folder on "
                              f"{maps[index][0].env_id}; give --tuned in the maps' order.")
        maps[index] += learners
        baseline = next((learner for learner in maps[index] if learner.name == BASELINE), None)
        sections += map_section(sweep_dir, learners, grid_map, timing, baseline, out)
    profile = out.with_name(f"{out.stem}-profiles.png")
    profile_figure(maps, profile)
    text = ["# The paper's learner against the state of the art", "",
            f"Every learner trains under the same budget of environment steps; convergence is `{definition}` "
            "(README, \"The measures, defined once\"), recomputed from each run's episodes.csv. Steps to converge "
            "are a share of the budget (1.00: never converged). Intervals: 95% percentile bootstrap (scipy; "
            "stratified by map where maps are pooled), 2000 resamples. The KM median episode (Kaplan-Meier, "
            "`harness/core/survival.py`) counts every run, those that did not converge censored at the budget (here "
            "at their own episode count: the budget is in steps), with its 95% Brookmeyer-Crowley interval "
            "(\"-\": a bound not reached); the log-rank p-value tests each learner's steps to converge against "
            f"{BASELINE}'s on the same map, runs that did not converge censored at the step budget.", "",
            *([note, ""] if note else []),
            "## Both maps", "", *aggregate_table(maps), "",
            *(["## How each learner was tuned", "", TUNING_TEXT, "", *tuning_table(tuning), ""]
              if tuning else []),
            f"![performance profiles]({profile.name})", "", "## Per map", "", *sections]
    out.write_text("\n".join(text) + "\n", encoding="utf-8")
    return out
