"""The cross-check: each of the paper's learners beside an implementation that shares none of its code.

For a learner and a map, the harness runs it as a sweep (``sweeps/crosscheck-<map>-<learner>.yaml``, seeds
0 .. n-1) and the reference script (``tests/reference/<learner>.py``, written from Eq. 1 / Algorithm 1, importing
nothing from ``harness``) runs on the same seeds. Both write ``episodes.csv`` with the same columns, so both are
judged by one set of convergence definitions (`harness.core.metrics`). Convergence within the budget is censored
data: each side gets its Kaplan-Meier median convergence episode with its 95% interval, and a log-rank test of
harness vs reference gives the verdict, "agree" where p >= `ALPHA`, "differ" below.

    harness analyze crosscheck-reference tests/reference/dqn.py --env-id GridNav-M1-v0 --seeds 10 \\
        --out runs/crosscheck-ref/m1-dqn --workers 2
    harness analyze crosscheck m1-dqn=runs/crosscheck-m1-dqn,runs/crosscheck-ref/m1-dqn ... \\
        --out results/crosscheck.md
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import pandas as pd

from harness.config.errors import ConfigError
from harness.config.schema import ConvergenceConfig
from harness.core.formatting import general, interval_text, markdown_lines
from harness.core.metrics import CONVERGENCE_DEFINITIONS, convergence_episodes
from harness.core.survival import converged_fraction_curve, km_median, logrank
from harness.sweep import sweep_folder as folder

#: The definition the figure draws beside the configs' own.
EARLIEST = "first_success"
#: The log-rank p-value below which harness and reference "differ".
ALPHA = 0.05


@dataclass(frozen=True)
class Runs:
    """One side of a comparison: each seed's ``episodes.csv``, the episode budget, the last invocation's wall
    time (``timing.json``) with its workers, and the runs' own training seconds added up (core-seconds)."""

    label: str
    episodes: dict[int, pd.DataFrame]
    budget: int
    wall_seconds: float | None
    workers: int | None
    run_seconds: float
    ran: int | None  # runs the last invocation ran


@dataclass(frozen=True)
class Pair:
    """A learner on a map: the harness's sweep folder and the reference's folder of ``seed-<s>.csv``."""

    name: str
    harness_dir: Path
    reference_dir: Path


# --- running the reference ---------------------------------------------------------------------------------


def run_reference(script: Path, env_id: str, seeds: int, out: Path, workers: int,
                  episodes: int | None = None) -> float:
    """Run ``script`` (a reference learner) once per seed 0 .. seeds-1, ``workers`` at a time, each writing
    ``out/seed-<s>.csv``; a seed whose file exists is kept (a resumed run re-runs only what is missing).
    ``episodes``: the script's episode budget (default: its own, the configs' 1000).
    Writes ``out/timing.json`` and returns the wall seconds."""
    budget = [] if episodes is None else ["--episodes", str(episodes)]
    out.mkdir(parents=True, exist_ok=True)
    started = time.perf_counter()

    def one(seed: int) -> None:
        target = out / f"seed-{seed}.csv"
        partial = out / f".seed-{seed}.csv.part"
        subprocess.run([sys.executable, str(script), "--env-id", env_id, "--seed", str(seed), "--out", str(partial),
                        *budget], check=True)
        partial.replace(target)  # a killed run leaves no complete-looking file

    missing = [seed for seed in range(seeds) if not (out / f"seed-{seed}.csv").exists()]
    with ThreadPoolExecutor(max_workers=workers) as pool:
        list(pool.map(one, missing))
    wall = time.perf_counter() - started
    timing = {"wall_seconds": round(wall, 1), "workers": workers, "runs": seeds, "ran": len(missing),
              "script": str(script)}
    (out / folder.TIMING_FILE).write_text(json.dumps(timing, indent=2) + "\n")
    return wall


# --- reading both sides --------------------------------------------------------------------------------------


def _timing(folder_path: Path) -> tuple[float | None, int | None, int | None]:
    """The last invocation's wall seconds, workers and runs it ran (``timing.json``; Nones where absent)."""
    timing = folder.read_timing(folder_path)
    return timing.get("wall_seconds"), timing.get("workers"), timing.get("ran", timing.get("runs"))


def harness_runs(sweep_dir: Path) -> tuple[Runs, dict]:
    """The finished seeds of a one-cell cross-check sweep folder (`harness.sweep.sweep_folder.read_runs`), and that
    cell's resolved config (as a dict)."""
    cells = folder.read_runs(sweep_dir)
    if len(cells) != 1:
        raise ConfigError(str(sweep_dir / folder.CELLS_FILE), "",
                          f"a cross-check sweep has one cell, not {len(cells)}.")
    cell = cells[0]
    episodes = {run.seed: run.episodes for run in cell.runs}
    wall, workers, ran = _timing(sweep_dir)
    seconds = sum(run.summary["wall_seconds"] for run in cell.runs)
    return Runs("harness", episodes, int(cell.config.budget.episodes), wall, workers, seconds, ran), cell.cell.config


def reference_runs(folder: Path, budget: int) -> Runs:
    episodes = {int(p.stem.removeprefix("seed-")): pd.read_csv(p) for p in sorted(folder.glob("seed-*.csv"))}
    wall, workers, ran = _timing(folder)
    seconds = sum(float(frame["wall_seconds"].iloc[-1]) for frame in episodes.values() if len(frame))
    return Runs("reference", episodes, budget, wall, workers, seconds, ran)


def convergence_by_definition(runs: Runs, params: ConvergenceConfig) -> dict[str, list[int | None]]:
    """Every definition's convergence episode of every seed, in seed order (None: never within the budget)."""
    out: dict[str, list[int | None]] = {name: [] for name in CONVERGENCE_DEFINITIONS}
    for _, frame in sorted(runs.episodes.items()):
        columns = {key: frame[key].tolist() for key in ("steps", "success", "greedy_success")}
        for name, episode in convergence_episodes(columns, params).items():
            out[name].append(episode)
    return out


# --- the comparison ------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Check:
    """One pair, loaded: both sides, the harness config's convergence parameters (applied to both), and each
    side's convergence episodes by every definition (`convergence_by_definition`, computed once)."""

    pair: Pair
    ours: Runs
    theirs: Runs
    params: ConvergenceConfig
    ours_converged: dict[str, list[int | None]]
    theirs_converged: dict[str, list[int | None]]

    @classmethod
    def of(cls, pair: Pair, ours: Runs, theirs: Runs, params: ConvergenceConfig) -> Check:
        return cls(pair, ours, theirs, params, convergence_by_definition(ours, params),
                   convergence_by_definition(theirs, params))

    def sides(self) -> tuple[tuple[Runs, dict[str, list[int | None]]], ...]:
        return (self.ours, self.ours_converged), (self.theirs, self.theirs_converged)


def compare(check: Check) -> pd.DataFrame:
    """One row per convergence definition: each side's converged seeds and KM median [95% interval], the
    log-rank p-value of harness vs reference and the verdict (agree / differ; agree where neither converges)."""
    a, b = check.ours_converged, check.theirs_converged
    rows = []
    for name in CONVERGENCE_DEFINITIONS:
        test = logrank(a[name], check.ours.budget, b[name], check.theirs.budget)
        row = {"definition": name}
        for (runs, converged), side in zip(check.sides(), ("harness", "reference"), strict=True):
            episodes = converged[name]
            km = km_median(episodes, runs.budget)
            row |= {f"{side}_converged": sum(e is not None for e in episodes), f"{side}_seeds": len(episodes),
                    f"{side}_km_median_episode": km.median, f"{side}_km_ci_low": km.low,
                    f"{side}_km_ci_high": km.high}
        row["logrank_p"] = None if test is None else test.pvalue
        row["verdict"] = "agree" if test is None or test.pvalue >= ALPHA else "differ"
        rows.append(row)
    return pd.DataFrame(rows)


def _greedy_reached(runs: Runs) -> tuple[int, int]:
    """(seeds whose greedy policy ever reached G, greedy rollouts that reached G over all episodes)."""
    return (sum(bool(f["greedy_success"].any()) for f in runs.episodes.values()),
            int(sum(f["greedy_success"].sum() for f in runs.episodes.values())))


def identical_training(ours: Runs, theirs: Runs) -> int:
    """Seeds whose training episodes (steps, success, collision of every episode) are the same on both sides:
    the two consumed their random streams alike, so the check of those seeds is exact, not statistical."""
    keys = ["steps", "success", "collision"]
    return sum(seed in theirs.episodes and ours.episodes[seed][keys].equals(theirs.episodes[seed][keys])
               for seed in ours.episodes)


def _km_text(row: pd.Series, side: str) -> str:
    """``k/n, median [low, high]``: one side's converged seeds and Kaplan-Meier median ("-": not reached)."""
    median = interval_text(general(row[f"{side}_km_median_episode"]), general(row[f"{side}_km_ci_low"]),
                           general(row[f"{side}_km_ci_high"]))
    return f"{row[f'{side}_converged']}/{row[f'{side}_seeds']}, {median}"


def pair_markdown(pair: Pair, table: pd.DataFrame, ours: Runs, theirs: Runs, headline: str) -> str:
    """One pair's section: the cost of each side, the `compare` table (``headline``'s row in bold) and how often
    each side's greedy policy reached G."""
    rows = []
    for _, row in table.iterrows():
        bold = "**" if row["definition"] == headline else ""
        p = row["logrank_p"]
        rows.append([f"{bold}{row['definition']}{bold}", _km_text(row, "harness"), _km_text(row, "reference"),
                     general(p if p is None else round(p, 3)), f"{bold}{row['verdict']}{bold}"])
    lines = [f"### {pair.name}", "",
             f"Harness: `{pair.harness_dir}`, {_cost(ours)}; reference: `{pair.reference_dir}`, {_cost(theirs)}.", "",
             *markdown_lines(["definition", "harness: converged, KM median [95% CI]",
                              "reference: converged, KM median [95% CI]", "log-rank p", "verdict"], rows)]
    (hs, hr), (rs, rr) = _greedy_reached(ours), _greedy_reached(theirs)
    lines += ["", f"Seeds whose greedy policy ever reached G: harness {hs}/{len(ours.episodes)}, reference "
              f"{rs}/{len(theirs.episodes)}; greedy rollouts that reached G, over all episodes of all seeds: "
              f"harness {hr}, reference {rr}. Seeds whose training episodes are identical on both sides (the same "
              f"steps, successes and collisions in every episode): {identical_training(ours, theirs)}/"
              f"{len(ours.episodes)}.", ""]
    return "\n".join(lines)


def draw(checks: Sequence[Check], path: Path) -> None:
    """One panel per pair: the fraction of seeds converged by episode e (1 - KM survival), harness and
    reference, by the configs' definition (solid, with its pointwise 95% band) and by `EARLIEST` (dashed: the
    first training episode to reach the goal, which the DQN reaches where its greedy policy rarely holds)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    columns = min(2, len(checks))
    rows = -(-len(checks) // columns)
    fig, axes = plt.subplots(rows, columns, figsize=(4.6 * columns, 3.4 * rows), squeeze=False)
    for ax in axes.flat[len(checks):]:
        ax.set_visible(False)
    for ax, check in zip(axes.flat, checks, strict=False):
        params = check.params
        for (runs, by_definition), colour in zip(check.sides(), ("tab:blue", "tab:orange"), strict=True):
            for definition, style in ((params.definition, "-"), (EARLIEST, "--")):
                episodes = by_definition[definition]
                curve = converged_fraction_curve(episodes, runs.budget)
                ax.step(curve.episodes, curve.fraction, where="post", color=colour, linestyle=style,
                        label=f"{runs.label}, {definition} ({sum(e is not None for e in episodes)}/{len(episodes)})")
                if definition == params.definition:
                    ax.fill_between(curve.episodes, curve.low, curve.high, step="post", color=colour, alpha=0.15)
        ax.set(title=check.pair.name, xlabel="episode", ylim=(-0.02, 1.02), xlim=(0, check.ours.budget))
        ax.set_ylabel("fraction of seeds converged (Kaplan-Meier)")
        ax.legend(loc="upper left", fontsize=7)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _cost(runs: Runs) -> str:
    last = (f"the last invocation ran {general(runs.ran)} of them in {general(runs.wall_seconds)} s of wall time on "
            f"{general(runs.workers)} workers (`timing.json`)")
    return f"{len(runs.episodes)} seeds, {runs.run_seconds:,.0f} s of training added up over its runs; {last}"


def _total_seconds(checks: Sequence[Check]) -> str:
    return f"{sum(c.ours.run_seconds + c.theirs.run_seconds for c in checks):,.0f}"


def verdict_lines(checks: Sequence[Check], tables: Sequence[pd.DataFrame]) -> list[str]:
    """One line per pair: its verdict by the configs' definition, and the definitions under which it differs."""
    lines = []
    for check, table in zip(checks, tables, strict=True):
        pair, params = check.pair, check.params
        by = table.set_index("definition")
        differ = [d for d in by.index if by.loc[d, "verdict"] == "differ"]
        p = by.loc[params.definition, "logrank_p"]
        p_text = "no test: neither converges" if p is None or pd.isna(p) else f"log-rank p = {p:.3g}"
        lines.append(f"- {pair.name}: **{by.loc[params.definition, 'verdict']}** by `{params.definition}` "
                     f"({p_text}); " + (f"differ by {', '.join(f'`{d}`' for d in differ)}." if differ else
                                       "agree by every definition."))
    return lines


def report(pairs: Sequence[Pair], out: Path, figure: Path, command: str, note: str = "") -> str:
    """``results/crosscheck.md``: the verdicts, ``note`` (what was found), then per pair its comparison table,
    and the figure; returns the text."""
    checks = []
    for pair in pairs:
        ours, config = harness_runs(pair.harness_dir)
        theirs = reference_runs(pair.reference_dir, ours.budget)
        if sorted(ours.episodes) != sorted(theirs.episodes):
            raise ConfigError(str(pair.reference_dir), "", f"holds seeds {sorted(theirs.episodes)}, the harness's "
                              f"sweep {sorted(ours.episodes)}: run both on the same seeds.")
        checks.append(Check.of(pair, ours, theirs, ConvergenceConfig.model_validate(config["convergence"])))
    tables = [compare(check) for check in checks]
    sections = [pair_markdown(c.pair, table, c.ours, c.theirs, c.params.definition)
                for c, table in zip(checks, tables, strict=True)]
    draw(checks, figure)
    text = "\n".join([
        "# Cross-check: the harness's learners against independent references", "",
        f"Command: `{command}`.", "",
        "Each learner runs in the harness (a sweep) and in a reference implementation that imports nothing from "
        "`harness` (`tests/reference/`), on the same seeds. Both are judged by the same convergence definitions. "
        "A seed that never converges within the budget is censored there, not dropped: \"KM median\" is the "
        "Kaplan-Meier median convergence episode with its 95% interval (`-`: not reached, fewer than half of the "
        "seeds converged). The log-rank test (`scipy.stats.logrank`) of harness vs reference gives the verdict: "
        f"\"differ\" where p < {ALPHA}, else \"agree\". A definition under which neither side converges has no "
        "test (p `-`): it agrees. The configs' definition, `greedy_window`, is in bold. Five definitions make five "
        "tests per pair (strongly correlated ones): one \"differ\" near p = 0.05 is weak evidence on its own.", "",
        f"Cost: {_total_seconds(checks)} s of training in all (every run's own wall time, added up: on 2 cores "
        "with 2 workers, about half of it in wall time).",
        "",
        "## Verdicts", "", *verdict_lines(checks, tables), "",
        *(["## What was found", "", note, ""] if note else []),
        "## Per learner and map", "", *sections,
        f"![converged fraction]({os.path.relpath(figure, out.parent)})", ""])
    out.write_text(text, encoding="utf-8")
    return text
