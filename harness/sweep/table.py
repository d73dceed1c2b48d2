"""The trend table: one row per sweep cell, our medians over seeds beside the paper's numbers (Tables 3 and 4)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
import pandas as pd
import scipy.stats

from harness.core.formatting import interval_text, markdown_table, missing, p_value, plain, share
from harness.core.formatting import km_text as format_km
from harness.core.metrics import CONVERGENCE_DEFINITIONS, convergence_episodes, describe
from harness.core.survival import KMMedian, censoring_point, km_median, logrank
from harness.sweep.spec import Cell, Sweep

#: Columns after the swept keys; the ``paper_*`` columns hold the paper's row (empty where it has none).
TABLE_COLUMNS = ("seeds", "converged_seeds", "convergence_definition", "convergence_episode",
                 "km_median_episode", "km_ci_low", "km_ci_high", "max_steps", "min_steps",
                 "paper_convergence_episode", "paper_max_steps", "paper_min_steps",
                 "greedy_success_rate", "path_length", "turns", "convergence_wall_seconds")

NO_CONVERGENCE = "No convergence"
#: What the Markdown tables say of their Kaplan-Meier column, once, beside the definition line.
KM_LINE = ("The KM median (Kaplan-Meier, `harness/core/survival.py`) counts the runs that did not converge as censored "
           "at the budget (at a run's own episode count when it has no episode budget or stopped earlier), "
           "with its 95% interval (Brookmeyer-Crowley); \"not reached\" or \"-\" where the curve of seeds not yet "
           "converged does not fall to one half within the budget.\n\n")


def _median(values: Sequence[float | None]) -> float | None:
    present = [v for v in values if v is not None]
    return float(np.median(present)) if present else None


def median_interval(values: Sequence[float]) -> tuple[float, float] | None:
    """The interval the tables give a median of converged episodes: `bootstrap_interval`, or the one value itself
    when there is only one (no bootstrap then); None for none."""
    if len(values) == 1:
        return float(values[0]), float(values[0])
    return bootstrap_interval(values)


def bootstrap_interval(values: Sequence[float], level: float = 0.95, resamples: int = 2000,
                       seed: int = 0) -> tuple[float, float] | None:
    """Percentile bootstrap interval of the median of ``values`` at confidence ``level`` (None for fewer than 2
    values), from ``resamples`` resamples drawn with a generator seeded by ``seed``, so it is reproducible."""
    if len(values) < 2:
        return None
    data = np.asarray(values, dtype=float)
    if np.all(data == data[0]):  # every resample's median is that value; scipy warns on such degenerate data
        return float(data[0]), float(data[0])
    result = scipy.stats.bootstrap((data,), np.median, n_resamples=resamples, confidence_level=level,
                                   method="percentile", vectorized=True, rng=np.random.default_rng(seed))
    return float(result.confidence_interval.low), float(result.confidence_interval.high)


def censored_runs(cell: Cell, runs: list[dict[str, Any]]) -> tuple[list[int | None], list[int]]:
    """The runs of a cell as censored data: each run's ``convergence_episode`` (its summary's, by the cell's
    ``convergence.definition``: the episode the tables' convergence columns count; None for never) and the
    episode it is censored at (`harness.core.survival.censoring_point` of the cell's ``budget.episodes`` and the
    episodes the run recorded)."""
    budget = cell.config.budget.episodes
    return ([s["convergence_episode"] for s in runs],
            [censoring_point(budget, s.get("episodes")) for s in runs])


def _km_columns(cell: Cell, runs: list[dict[str, Any]]) -> dict[str, float | None]:
    """``km_median_episode``, ``km_ci_low``, ``km_ci_high``: `harness.core.survival.km_median` of the cell's runs."""
    km = km_median(*censored_runs(cell, runs)) if runs else KMMedian(None, None, None)
    return {"km_median_episode": km.median, "km_ci_low": km.low, "km_ci_high": km.high}


def _final_greedy(runs: list[dict[str, Any]]) -> dict[str, Any]:
    """Medians over seeds of the final greedy path (over the seeds where it reaches the goal) and of the wall
    seconds to convergence (over the seeds that converged)."""
    ok = [s["final_greedy"] for s in runs if s["final_greedy"]["success"]]
    return {
        "greedy_success_rate": len(ok) / len(runs) if runs else None,
        "path_length": _median([g["path_length"] for g in ok]),
        "turns": _median([g["turns"] for g in ok]),
        "convergence_wall_seconds": _median([s.get("convergence_wall_seconds") for s in runs]),
        **_held_out(runs),
    }


def episode_budget(config: Any, runs: list[dict[str, Any]]) -> int | None:
    """The episodes a run of ``config`` may train: ``budget.episodes``, or with a budget in timesteps alone
    the most episodes any of its ``runs`` (summaries) trained; None when neither is known."""
    if config.budget.episodes is not None:
        return int(config.budget.episodes)
    return max((int(s["episodes"]) for s in runs), default=None)


def budget_text(sweep: Sweep) -> str:
    """The training budget of a sweep's runs, for a heading: ``budget 1000 episodes or 200000 timesteps``
    (whichever ends first), each cell's when the cells differ."""
    texts = dict.fromkeys(" or ".join(part for part in (
        f"{cell.config.budget.episodes} episodes" if cell.config.budget.episodes is not None else "",
        f"{cell.config.budget.timesteps} timesteps" if cell.config.budget.timesteps is not None else "")
        if part) for cell in sweep.cells)
    return "budget " + ("; ".join(texts) + " by cell" if len(texts) > 1 else next(iter(texts), "-"))


def _held_out(runs: list[dict[str, Any]]) -> dict[str, float]:
    """``held_out_success_rate``: the mean over seeds of the final policy's success rate on the held-out maps of
    ``evaluation:`` (`harness.run.evaluation`); nothing when the runs were not evaluated (the tables of
    other sweeps keep their columns)."""
    rates = [s["evaluation"]["success_rate"] for s in runs if s.get("evaluation")]
    return {"held_out_success_rate": float(np.mean(rates))} if rates else {}


def _engines(runs: list[dict[str, Any]]) -> dict[str, int]:
    """How many of a cell's runs each engine trained (``engine`` beside a stored summary,
    `harness.sweep.trial.store_result`; "not recorded" for runs stored before the engine was)."""
    counts: dict[str, int] = {}
    for summary in runs:
        engine = str(summary.get("engine") or "not recorded")
        counts[engine] = counts.get(engine, 0) + 1
    return counts


def engines_line(table: pd.DataFrame) -> str:
    """The line above a Markdown table whose runs come from more than one engine (none otherwise): which cells
    hold which engines' runs. The SB3 and the batched engine agree in distribution, but not run for run on every
    CPU (`harness.engines.batch_group`, "Floating point"), so a cell whose seeds mix them is neither engine's result."""
    if "_engines" not in table:
        return ""
    cells = [(int(row["_cell"]), row["_engines"]) for _, row in table.iterrows()
             if isinstance(row["_engines"], dict) and row["_engines"]]
    known = {engine for _, counts in cells for engine in counts if engine != "not recorded"}
    if len(known) < 2:
        return ""
    parts = "; ".join(f"cell {index}: " + ", ".join(f"{engine} {n}" for engine, n in sorted(counts.items()))
                      for index, counts in cells)
    return (f"**Engines mixed**: these runs were trained on more than one engine (runs per engine, {parts}). The "
            "SB3 and the batched engine agree in distribution, not run for run on every CPU, so a cell whose seeds "
            "come from both is neither engine's result: a sweep resumed with another `--engine` than it began "
            "with mixes them (README, \"Two engines\").\n\n")


def trend_table(sweep: Sweep, summaries: dict[tuple[int, int], dict[str, Any]]) -> pd.DataFrame:
    """One row per cell from the runs' summaries keyed by (cell, seed).

    ``convergence_episode`` (by the cell's ``convergence.definition``, named in ``convergence_definition``) is the
    median over the seeds that converged (empty if none did), ``max_steps`` and
    ``min_steps`` the medians over seeds; ``converged_seeds`` counts the seeds with a convergence episode.
    ``km_median_episode``, ``km_ci_low`` and ``km_ci_high`` are the Kaplan-Meier median of the convergence
    episode over all the seeds, those that did not converge censored at the budget, and its 95% interval
    (`harness.core.survival.km_median`; empty where not reached). ``greedy_success_rate``, ``path_length``, ``turns``
    and ``convergence_wall_seconds`` describe the final greedy path and the time to converge (see `_final_greedy`).
    """
    rows = []
    for cell in sweep.cells:
        runs = [s for (index, _), s in sorted(summaries.items()) if index == cell.index]
        conv = [s["convergence_episode"] for s in runs if s["convergence_episode"] is not None]
        paper = cell.paper or {}
        rows.append({
            **({"setting": cell.label} if cell.label else {}),
            **cell.values,
            "seeds": len(runs),
            "converged_seeds": len(conv),
            "convergence_definition": cell.config.convergence.definition,
            "convergence_episode": _median(conv),
            **_km_columns(cell, runs),
            "max_steps": _median([s["max_steps"] for s in runs]),
            "min_steps": _median([s["min_steps"] for s in runs]),
            "paper_convergence_episode": paper.get("convergence_episode"),
            "paper_max_steps": paper.get("max_steps"),
            "paper_min_steps": paper.get("min_steps"),
            **_final_greedy(runs),
            "_conv_values": conv,
            "_cell": cell.index,
            "_engines": _engines(runs),
            "_budget_episodes": episode_budget(cell.config, runs),
            "_has_paper": cell.paper is not None,
            "_definition_text": describe(cell.config.convergence),
        })
    return pd.DataFrame(rows)


def _fmt(value: Any) -> str:
    """A cell of these tables (`harness.core.formatting.plain`)."""
    return plain(value)


def convergence_text(row: pd.Series) -> str:
    """Our convergence cell: the median (and 95% bootstrap interval), or "No convergence" when fewer than half
    of the seeds converged."""
    if row["seeds"] == 0 or 2 * row["converged_seeds"] < row["seeds"]:
        return NO_CONVERGENCE
    interval = bootstrap_interval(row["_conv_values"])
    text = _fmt(row["convergence_episode"])
    return interval_text(text, _fmt(round(interval[0], 1)), _fmt(round(interval[1], 1))) if interval else text


def km_text(row: pd.Series) -> str:
    """The Kaplan-Meier cell of a Markdown table: ``median [low, high]``, "-" for a bound not reached, and "not
    reached" for a median not reached (or "-" for a row without runs, such as the planner's)."""
    if not _present(row.get("seeds")) or not row["seeds"]:
        return "-"
    km = KMMedian(*(row[k] if _present(row[k]) else None for k in ("km_median_episode", "km_ci_low", "km_ci_high")))
    return format_km(km, _fmt, low_when_not_reached=True)


def _present(value: Any) -> bool:
    return not missing(value)


def verdict(row: pd.Series) -> str:
    """Plain words on how our convergence compares with the paper's."""
    if not row["_has_paper"]:
        return "-"
    ours_converged = convergence_text(row) != NO_CONVERGENCE
    paper = row["paper_convergence_episode"]
    paper_converged = paper is not None and not (isinstance(paper, float) and math.isnan(paper))
    if not ours_converged and not paper_converged:
        return "agrees: neither converges"
    if ours_converged and not paper_converged:
        return "differs: we converge, the paper does not"
    if not ours_converged:
        budget = row.get("_budget_episodes")
        if _present(budget) and paper > budget:  # our runs stopped before the episode the paper reports
            return f"undecided: budget {_fmt(budget)} ends before the paper's {_fmt(paper)}"
        return f"differs: the paper converges at {_fmt(paper)}, we do not"
    interval = median_interval(row["_conv_values"])
    if interval[0] <= paper <= interval[1]:
        return "consistent: the paper's episode lies in our interval"
    faster = "earlier" if row["convergence_episode"] < paper else "later"
    return f"differs: we converge {faster} ({_fmt(row['convergence_episode'])} vs {_fmt(paper)})"


def to_csv_frame(table: pd.DataFrame) -> pd.DataFrame:
    """The table as ``trend_table.csv`` holds it (no helper columns)."""
    return table.drop(columns=[c for c in table.columns if c.startswith("_")])


def definition_line(table: pd.DataFrame) -> str:
    """The line above a Markdown table naming the convergence definition its convergence column uses."""
    rows = table.dropna(subset=["convergence_definition"]) if len(table) else table  # not the planner's row
    if not len(rows):
        return ""
    named = dict.fromkeys(zip(rows["convergence_definition"], rows["_definition_text"], strict=True))
    text = "; ".join(f"`{name}`, {words}" for name, words in named)
    return f"Convergence episode by `convergence.definition`: {text}.\n\n"


def _paper_convergence_text(row: pd.Series) -> str:
    value = row["paper_convergence_episode"]
    if not row["_has_paper"]:
        return "-"
    return NO_CONVERGENCE if value is None or (isinstance(value, float) and math.isnan(value)) else _fmt(value)


def to_markdown(table: pd.DataFrame, keys: list[str]) -> str:
    """The table as Markdown: ours beside the paper's, with a verdict column (the paper's columns only when the
    sweep has paper rows)."""
    with_paper = bool(table["_has_paper"].any()) if len(table) else False
    header = [*keys, "seeds", "converged", "convergence episode (95% CI)", "KM median (95% CI)"]
    header += ["paper", "max steps", "paper", "min steps", "paper", "verdict"] if with_paper else \
        ["max steps", "min steps"]
    header += ["final greedy reaches G", "path / turns", "s to converge"]
    held_out = "held_out_success_rate" in table and table["held_out_success_rate"].notna().any()
    header += ["held-out success"] if held_out else []
    rows = []
    for _, row in table.iterrows():
        cells = [*(_fmt(row[k]) for k in keys), _fmt(row["seeds"]), f"{row['converged_seeds']}/{row['seeds']}",
                 convergence_text(row), km_text(row)]
        if with_paper:
            cells += [_paper_convergence_text(row), _fmt(row["max_steps"]), _fmt(row["paper_max_steps"]),
                      _fmt(row["min_steps"]), _fmt(row["paper_min_steps"]), verdict(row)]
        else:
            cells += [_fmt(row["max_steps"]), _fmt(row["min_steps"])]
        wall = row["convergence_wall_seconds"]
        cells += [share(row["greedy_success_rate"]) if row["seeds"] else "-",
                  f"{_fmt(row['path_length'])} / {_fmt(row['turns'])}", _fmt(_round(wall))]
        if held_out:
            cells.append(share(row["held_out_success_rate"]))
        rows.append(cells)
    return definition_line(table) + engines_line(table) + KM_LINE + markdown_table(header, rows) + "\n"


def comparison_table(sweep: Sweep, summaries: dict[tuple[int, int], dict[str, Any]]) -> pd.DataFrame:
    """The section 4.4 comparison: one row per experiment config, plus the planner's optimum.

    ``success_rate`` is the fraction of seeds whose final greedy path reaches the goal; ``path_length`` and
    ``turns`` are medians over those seeds; ``optimal_paths`` counts the seeds whose final greedy path has the
    planner's length and turns; ``wall_seconds`` and ``convergence_wall_seconds`` are median seconds per run and to
    convergence. ``km_median_episode``, ``km_ci_low``, ``km_ci_high`` are as in `trend_table`; ``logrank_p`` is
    the p-value of the log-rank test (`harness.core.survival.logrank`) of the row's convergence episodes against the
    first row's (the first cell: in ``sweeps/compare-m*.yaml`` the paper's method), empty for the first row, the
    planner's and where the test is undefined (no convergence in either).
    """
    rows = []
    first: tuple[list[int | None], list[int]] | None = None  # the first cell's runs as censored data
    optima: dict[str, dict[str, int]] = {}  # env id -> the planner's optimum
    for cell in sweep.cells:
        runs = [s for (index, _), s in sorted(summaries.items()) if index == cell.index]
        ok = [s for s in runs if s["final_greedy"]["success"]]
        conv = [s["convergence_episode"] for s in runs if s["convergence_episode"] is not None]
        if runs:
            optima.setdefault(cell.config.env.id, runs[0]["optimal"])
        paper = cell.paper or {}
        censored = censored_runs(cell, runs)
        test = logrank(*censored, *first) if first is not None else None
        first = first if first is not None else censored
        rows.append({
            "config": cell.config.name, "algo": cell.config.algo, "seeds": len(runs),
            "converged_seeds": len(conv), "convergence_definition": cell.config.convergence.definition,
            "convergence_episode": _median(conv),
            **_km_columns(cell, runs),
            "logrank_p": test.pvalue if test is not None else None,
            "success_rate": len(ok) / len(runs) if runs else None,
            "path_length": _median([s["final_greedy"]["path_length"] for s in ok]),
            "turns": _median([s["final_greedy"]["turns"] for s in ok]),
            "wall_seconds": _median([s["wall_seconds"] for s in runs]),
            "convergence_wall_seconds": _median([s.get("convergence_wall_seconds") for s in runs]),
            **_held_out(runs),
            "optimal_paths": sum(1 for s in ok if s["final_greedy"]["path_length"] == s["optimal"]["path_length"]
                                 and s["final_greedy"]["turns"] == s["optimal"]["turns"]),
            "paper_convergence_episode": paper.get("convergence_episode"), "paper_turns": paper.get("turns"),
            "_definition_text": describe(cell.config.convergence),
            "_cell": cell.index, "_engines": _engines(runs),
        })
    for env_id, optimal in optima.items():
        name = "planner optimum (BFS)" if len(optima) == 1 else f"planner optimum (BFS), {env_id}"
        rows.append({"config": name, "algo": "planner", "path_length": optimal["path_length"],
                     "turns": optimal["turns"]})
    return pd.DataFrame(rows)


def _round(value: Any, digits: int = 1) -> Any:
    return None if value is None or (isinstance(value, float) and math.isnan(value)) else round(value, digits)


def comparison_markdown(table: pd.DataFrame) -> str:
    """The comparison as Markdown, ours beside the paper's claims, with the log-rank p-value of each row against
    the first."""
    header = ["config", "algo", "converged", "convergence episode", "KM median (95% CI)", "log-rank p vs first",
              "paper", "greedy success", "path length", "turns", "paper turns", "optimal paths", "s to converge",
              "wall s"]
    held_out = "held_out_success_rate" in table and table["held_out_success_rate"].notna().any()
    header += ["held-out success"] if held_out else []
    rows = []
    for _, row in table.iterrows():
        planner = row["algo"] == "planner"
        conv = "-" if planner else (NO_CONVERGENCE if 2 * row["converged_seeds"] < row["seeds"]
                                    else _fmt(row["convergence_episode"]))
        cells = [row["config"], row["algo"], "-" if planner else f"{int(row['converged_seeds'])}/{int(row['seeds'])}",
                 conv, km_text(row), _p_text(row.get("logrank_p")), _fmt(row.get("paper_convergence_episode")),
                 "-" if planner else share(row["success_rate"]), _fmt(row["path_length"]), _fmt(row["turns"]),
                 _fmt(row.get("paper_turns")),
                 "-" if planner else f"{int(row['optimal_paths'])}/{int(row['seeds'])}",
                 _fmt(_round(row.get("convergence_wall_seconds"))), _fmt(_round(row.get("wall_seconds")))]
        if held_out:
            cells.append(share(row.get("held_out_success_rate")))
        rows.append(cells)
    first = table["config"].iloc[0] if len(table) else ""
    logrank_line = (f"log-rank p: the log-rank test of each row's convergence episodes (censored as for the KM "
                    f"median) against the first row's, {first}; \"-\" where it is undefined (neither converges).\n\n")
    return definition_line(table) + engines_line(table) + KM_LINE + logrank_line + markdown_table(header, rows) + "\n"


def _p_text(value: Any) -> str:
    return p_value(value)


# --- every convergence definition ------------------------------------------------------------------------------


def run_episodes(summary: dict[str, Any], curves: dict[str, Any], cell: Cell) -> dict[str, int | None]:
    """One run's episode by every convergence definition: its summary's ``convergence`` block, or, for a summary
    written before there was one, recomputed from the run's stored curves (a definition the curves cannot give,
    such as ``first_success`` without a ``success`` curve, is left out: unknown, not "never")."""
    if "convergence" in summary:
        return summary["convergence"]["episodes"]
    return convergence_episodes(curves or {}, cell.config.convergence)


def _row_keys(sweep: Sweep, cell: Cell) -> dict[str, Any]:
    if sweep.spec.mode == "configs":
        return {"config": cell.config.name}
    return {**({"setting": cell.label} if cell.label else {}), **cell.values}


def definitions_table(sweep: Sweep, summaries: dict[tuple[int, int], dict[str, Any]],
                      curves: dict[tuple[int, int], dict[str, Any]] | None = None) -> pd.DataFrame:
    """One row per cell: for every convergence definition (`harness.core.metrics.CONVERGENCE_DEFINITIONS`) the seeds it
    is known for (``<name>_seeds``), those that converged by it (``<name>_converged``) and their median episode
    (``<name>_episode``), beside the paper's convergence episode."""
    rows = []
    for cell in sweep.cells:
        pairs = [pair for pair in sorted(summaries) if pair[0] == cell.index]
        episodes = [run_episodes(summaries[pair], (curves or {}).get(pair, {}), cell) for pair in pairs]
        row: dict[str, Any] = {**_row_keys(sweep, cell), "seeds": len(pairs)}
        for name in CONVERGENCE_DEFINITIONS:
            known = [runs[name] for runs in episodes if name in runs]
            converged = [episode for episode in known if episode is not None]
            row |= {f"{name}_seeds": len(known), f"{name}_converged": len(converged),
                    f"{name}_episode": _median(converged)}
        row |= {"paper_convergence_episode": (cell.paper or {}).get("convergence_episode"),
                "_has_paper": cell.paper is not None}
        rows.append(row)
    return pd.DataFrame(rows)


def definitions_markdown(table: pd.DataFrame, keys: list[str]) -> str:
    """The definitions table as Markdown: per definition "converged/known: median" ("-" where no seed's episode
    is known), and the paper's column when the sweep has paper rows."""
    with_paper = bool(table["_has_paper"].any()) if len(table) else False
    header = [*keys, "seeds", *CONVERGENCE_DEFINITIONS, *(["paper"] if with_paper else [])]
    rows = []
    for _, row in table.iterrows():
        cells = [*(_fmt(row[k]) for k in keys), _fmt(row["seeds"])]
        for name in CONVERGENCE_DEFINITIONS:
            known = int(row[f"{name}_seeds"])
            cells.append(f"{int(row[f'{name}_converged'])}/{known}: {_fmt(row[f'{name}_episode'])}" if known else "-")
        if with_paper:
            cells.append(_paper_convergence_text(row))
        rows.append(cells)
    return markdown_table(header, rows) + "\n"
