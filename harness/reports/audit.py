"""The reproduction audit's report: every convergence definition for every cell of the audit sweeps ->
results/audit.md.

Usage (``make audit-report`` runs it after the sweeps)::

    harness analyze audit runs/audit-m1 runs/audit-m2 [--grid DIR ...] [--tables DIR ...] [--out results/audit.md]

Each DIR is a sweep folder. The convergence episodes are recomputed here from every run's ``episodes.csv`` by
`harness.core.metrics.convergence_episodes`, so each run is judged by all five definitions at once, with the
parameters of `harness.config.schema.ConvergenceConfig` (window, fraction, tolerance) as defaults. ``--grid`` folders
are the second stage (combinations of the factors that moved convergence most); ``--tables`` folders are Tables 3
and 4 re-run under the closest choices, judged row by row against the paper's trend.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from harness.config.schema import ConvergenceConfig
from harness.core.formatting import interval_text, markdown_lines, markdown_table, short
from harness.core.formatting import km_text as format_km
from harness.core.metrics import CONVERGENCE_DEFINITIONS, convergence_episodes
from harness.core.survival import KMMedian, censoring_point, km_median
from harness.sweep import sweep_folder as folder
from harness.sweep.spec import cell_label
from harness.sweep.table import median_interval

DEFINITIONS = tuple(CONVERGENCE_DEFINITIONS)
#: The paper's claims for its final setting (Table 2): convergence episode (abstract, sections 4.3-4.4, 5) and the
#: turns of the final path (section 4.4).
PAPER = {"GridNav-M1-v0": {"map": "M1", "convergence_episode": 640, "turns": 2, "table": 3},
         "GridNav-M2-v0": {"map": "M2", "convergence_episode": 690, "turns": 6, "table": 4}}


@dataclass
class CellResult:
    """One cell of a sweep: its label, env id, and per seed every definition's episode, the episode it is censored
    at (`harness.core.survival.censoring_point`) and the final greedy path."""

    label: str
    values: dict[str, Any]
    env_id: str
    paper: dict[str, Any] | None
    definition: str = "greedy_window"  # the definition the cell's own config names (its trend table's)
    episodes: dict[str, list[int | None]] = field(default_factory=lambda: {d: [] for d in DEFINITIONS})
    greedy_success: list[bool] = field(default_factory=list)
    turns: list[int | None] = field(default_factory=list)
    seconds: list[float] = field(default_factory=list)  # each run's training wall time (summary.json)
    censored_at: list[int] = field(default_factory=list)  # the budget in episodes, or the run's episodes if fewer

    @property
    def seeds(self) -> int:
        return len(self.greedy_success)

    def converged(self, definition: str) -> list[int]:
        return [e for e in self.episodes[definition] if e is not None]

    def majority(self, definition: str) -> bool:
        """The tables' rule: a cell converges when at least half of its seeds do."""
        return self.seeds > 0 and 2 * len(self.converged(definition)) >= self.seeds

    def median(self, definition: str) -> float | None:
        found = self.converged(definition)
        return float(np.median(found)) if found else None

    def interval(self, definition: str) -> tuple[float, float] | None:
        return median_interval(self.converged(definition))

    def km(self, definition: str) -> KMMedian:
        """The Kaplan-Meier median episode by ``definition`` over every seed (those that did not converge
        censored) and its 95% interval."""
        return km_median(self.episodes[definition], self.censored_at)


def read_sweep(sweep_dir: Path, params: ConvergenceConfig) -> tuple[list[CellResult], dict[str, Any]]:
    """Every cell of a sweep folder (`harness.sweep.sweep_folder.read_runs`: every finished run, in seed order)
    with every definition recomputed from its runs' episodes.csv."""
    results = []
    for cell in folder.read_runs(sweep_dir):
        label = cell_label(cell.cell.values, base="literal (Table 2)")
        result = CellResult(label, cell.cell.values, cell.config.env.id, cell.cell.paper,
                            cell.config.convergence.definition)
        for run in cell.runs:
            rows = run.episodes
            columns = {key: rows[key].astype(int if key == "steps" else bool).tolist()
                       for key in ("steps", "success", "greedy_success")}
            for definition, episode in convergence_episodes(columns, params).items():
                result.episodes[definition].append(episode)
            summary = run.summary
            result.censored_at.append(censoring_point(cell.config.budget.episodes,
                                                      summary.get("episodes", len(rows))))
            final = summary["final_greedy"]
            result.seconds.append(float(summary["wall_seconds"]))
            result.greedy_success.append(bool(final["success"]))
            result.turns.append(final["turns"] if final["success"] else None)
        results.append(result)
    return results, {**folder.read_meta(sweep_dir), **folder.read_timing(sweep_dir)}


def _num(value: float | None) -> str:
    """An episode or a second count of this report (`harness.core.formatting.short`)."""
    return short(value)


def km_text(cell: CellResult, definition: str) -> str:
    """``KM median [lo, hi]`` over every seed ("-" for a bound not reached), or ``KM not reached``."""
    return format_km(cell.km(definition), _num, not_reached="KM not reached", prefix="KM ")


def cell_text(cell: CellResult, definition: str) -> str:
    """``k/n: median [lo, hi]; KM median [lo, hi]``: the median over the seeds that converged by ``definition``
    and its bootstrap interval, then the Kaplan-Meier median over all the seeds (`km_text`); ``0/n`` when none
    converged."""
    found = cell.converged(definition)
    if not found:
        return f"0/{cell.seeds}"
    interval = cell.interval(definition)
    median = _num(cell.median(definition))
    estimate = interval_text(median, _num(interval[0]), _num(interval[1])) if interval else median
    return f"{len(found)}/{cell.seeds}: {estimate}; {km_text(cell, definition)}"


def definitions_table(cells: list[CellResult]) -> str:
    """One row per cell: every definition's `cell_text`, the final greedy successes and the median turns."""
    header = ["choice", *DEFINITIONS, "final greedy reaches G", "turns (median)"]
    rows = []
    for cell in cells:
        if not cell.seeds:
            rows.append([cell.label, *["not run"] * (len(header) - 1)])
            continue
        ok_turns = [t for t in cell.turns if t is not None]
        rows.append([cell.label, *(cell_text(cell, d) for d in DEFINITIONS), f"{sum(cell.greedy_success)}/{cell.seeds}",
                     _num(float(np.median(ok_turns)) if ok_turns else None)])
    return markdown_table(header, rows) + "\n"


def effects(cells: list[CellResult]) -> list[tuple[str, int]]:
    """How far each choice moved convergence from the literal cell (the first): the change in converged seeds,
    summed over the definitions, largest first."""
    base = cells[0]
    moved = [(cell.label, sum(abs(len(cell.converged(d)) - len(base.converged(d))) for d in DEFINITIONS))
             for cell in cells[1:] if cell.seeds]
    return sorted(moved, key=lambda item: -item[1])


def closest(cells: list[CellResult], claim: dict[str, Any]) -> tuple[CellResult, str] | None:
    """The (choice, definition) that comes closest to the paper's episode: among those where at least half of
    the seeds converge, a reproduced one (the paper's episode in the interval) first, then the nearest median;
    None when no combination has a majority."""
    target = claim["convergence_episode"]
    combos = [(c, d) for c in cells if c.seeds for d in DEFINITIONS if c.majority(d)]
    if not combos:
        return None

    def key(combo: tuple[CellResult, str]) -> tuple[bool, float]:
        cell, definition = combo
        interval = cell.interval(definition)
        inside = interval is not None and interval[0] <= target <= interval[1]
        return not inside, abs(cell.median(definition) - target)

    return min(combos, key=key)


def claim_verdict(cells: list[CellResult], claim: dict[str, Any]) -> list[str]:
    """One line per paper claim: reproduced under which (choice, definition), or the closest combination."""
    target = claim["convergence_episode"]
    cells = [cell for cell in cells if cell.seeds]
    combos = [(cell, d) for cell in cells for d in DEFINITIONS]
    hits = [(c, d) for c, d in combos if c.majority(d) and (iv := c.interval(d)) and iv[0] <= target <= iv[1]]
    lines = []
    if hits:
        where = "; ".join(f"{c.label} and {d} ({cell_text(c, d)})" for c, d in hits)
        lines.append(f"- {claim['map']} converges at episode {target}: **reproduced** (at least half of the seeds "
                     f"converge and {target} lies in the 95% interval of their median) under {where}.")
    else:
        ranked = sorted((c for c in combos if c[0].converged(c[1])),
                        key=lambda c: (not c[0].majority(c[1]), abs(c[0].median(c[1]) - target)))
        closest = (f"closest: {ranked[0][0].label} and {ranked[0][1]} ({cell_text(*ranked[0])} seeds converged)"
                   if ranked else "no run converged by any definition")
        lines.append(f"- {claim['map']} converges at episode {target}: **not reproduced** under any of "
                     f"{len(combos)} combinations tried ({len(cells)} choices x {len(DEFINITIONS)} definitions); "
                     f"{closest}.")
    never = [d for d in DEFINITIONS if not any(c.majority(d) for c in cells)]
    if never:
        lines.append(f"- {claim['map']}: under {', '.join(never)}, no choice converges in at least half of its "
                     "seeds, so the claim stands or falls with the looser definitions above.")
    turns = claim["turns"]
    with_turns = [c for c in cells if c.seeds and 2 * sum(t == turns for t in c.turns) >= c.seeds]
    if with_turns:
        lines.append(f"- {claim['map']}'s final path has {turns} turns: **reproduced** (most seeds' final greedy "
                     f"path) under {'; '.join(c.label for c in with_turns)}.")
    else:
        best = max(cells, key=lambda c: sum(t == turns for t in c.turns))
        lines.append(f"- {claim['map']}'s final path has {turns} turns: **not reproduced** under any of {len(cells)} "
                     f"choices; closest: {best.label} ({sum(t == turns for t in best.turns)}/{best.seeds} seeds).")
    return lines


def trend_rows(cells: list[CellResult], definition: str) -> list[str]:
    """Tables 3 / 4 row by row: which rows converge, and the ordering of their episodes, ours against the paper's."""
    rows, ours_order, paper_order = [], [], []
    for i, cell in enumerate(cells):
        paper = (cell.paper or {}).get("convergence_episode")
        ours = cell.median(definition) if cell.majority(definition) else None
        rows.append([cell.label, paper if paper is not None else "No convergence",
                     f"{cell_text(cell, definition) if ours is not None else 'No convergence'} "
                     f"({len(cell.converged(definition))}/{cell.seeds})",
                     "yes" if (paper is None) == (ours is None) else "no"])
        if paper is not None and ours is not None:
            paper_order.append((paper, i))
            ours_order.append((ours, i))
    lines = markdown_lines(["row", "paper", "ours", "agrees"], rows)
    same = [i for _, i in sorted(paper_order)] == [i for _, i in sorted(ours_order)]
    agreeing = sum(row[-1] == "yes" for row in rows)
    paper_rows = [i + 1 for i, c in enumerate(cells) if (c.paper or {}).get("convergence_episode") is not None]
    ours_rows = [i + 1 for i, c in enumerate(cells) if c.majority(definition)]
    lines.append("")
    lines.append(f"Rows that agree with the paper on whether they converge: {agreeing}/{len(cells)}. The paper's "
                 f"converging rows: {paper_rows or 'none'}; ours (at least half of the seeds): {ours_rows or 'none'}; "
                 f"the paper's trend {'is' if paper_rows == ours_rows and same else 'is not'} reproduced.")
    lines.append(f"Rows that converge in both: {len(paper_order)}; their order by episode "
                 f"{'is' if same else 'is not'} the paper's." if paper_order else
                 "No row converges in both, so the ordering of episodes cannot be compared.")
    return lines


def section(sweep_dir: Path, cells: list[CellResult], meta: dict[str, Any]) -> list[str]:
    runs = sum(c.seeds for c in cells)
    wall = meta.get("wall_seconds")
    training = sum(sum(c.seconds) for c in cells)
    overrides = "".join(f" --set {key}={value}" for key, value in (meta.get("overrides") or {}).items())
    out = f" --out runs/{sweep_dir.name}" if sweep_dir.name != meta.get("name") else ""
    spec = Path(meta["spec"])
    spec_seeds = yaml.safe_load(spec.read_text(encoding="utf-8")).get("seeds") if spec.exists() else None
    seeds = f" --seeds {meta['seeds']}" if spec_seeds is not None and meta.get("seeds") != spec_seeds else ""
    command = f"harness sweep sweeps/{spec.name} --workers {meta.get('workers', 2)}{seeds}{overrides}{out}"
    return [f"### {sweep_dir.name}", "",
            f"Command: `{command}`; {runs} runs finished; their training time adds up to {training:.0f} s "
            f"({training / 3600:.1f} h of one core, from each run's `summary.json`); the last invocation's wall "
            f"time {_num(wall)} s (`timing.json`, finished {meta.get('finished', '?')}).", "",
            definitions_table(cells)]


def qlearning_tables(sweep_dirs: Sequence[Path], params: ConvergenceConfig) -> list[str]:
    """Tables 3 and 4 read with the paper's "learning rate" as tabular Q-learning's alpha: every definition's
    cells, then the rows judged against the paper's trend under each definition in turn."""
    if not sweep_dirs:
        return []
    out = ["## Tables 3 and 4 under tabular Q-learning", "",
           "The trend tables name a learning rate, a discount and an exploration factor, which fit Eq. 1's "
           "tabular learner as well as the DQN: here each row runs under `algo: qlearning` with the row's "
           "learning rate as alpha (ties between equal Q-values broken at random, the README's choice).", ""]
    for sweep_dir in sweep_dirs:
        cells, meta = read_sweep(sweep_dir, params)
        out += section(sweep_dir, cells, meta)
        for definition in DEFINITIONS:
            out += [f"Row by row under `{definition}`:", "", *trend_rows(cells, definition), ""]
    return out


def preamble(params: ConvergenceConfig, audit: bool, note: str | None) -> list[str]:
    """The title and the paragraphs on how every cell is judged; ``audit``: the report has stage-1 folders."""
    why = ("Why do our convergence episodes differ from the paper's? Every choice the paper leaves open (README, "
           "\"The paper's unstated choices\") is varied one at a time from the literal setting (Table 2), and every "
           "run is judged" if audit else "Every run is judged")
    out = ["# Reproduction audit" if audit else "# Tables 3 and 4 under tabular Q-learning",
           "", why + " by every convergence definition the paper's text allows (README, \"The measures, defined "
           "once\"): `first_success`, `first_greedy_success`, `greedy_window` (W = "
           f"{params.window}), `training_window` (W = {params.window}, p = {params.fraction}), `stable_steps` "
           f"(W = {params.window}, p = {params.fraction}, tolerance {params.tolerance}).", "",
           "Each cell reads `k/n: median [95% bootstrap interval]; KM median [95% interval]`: k of n seeds "
           "converged by that definition; the first median and interval are over those k seeds; the KM median "
           "(Kaplan-Meier, `harness/core/survival.py`) is over all n, the runs that did not converge censored at the "
           "budget, with its Brookmeyer-Crowley interval (\"-\": a bound not reached within the budget; \"KM not "
           "reached\": fewer than half converged). A claim counts as reproduced where at least half of the "
           "seeds converge and the paper's episode lies in the bootstrap interval.", ""]
    return out + ([note, ""] if note else [])


def stages(audits: Sequence[Path], grid: Sequence[Path], params: ConvergenceConfig) -> list[str]:
    """Each stage-1 and stage-2 folder's section, then the verdicts on the paper's claims, both stages of a map
    pooled."""
    out: list[str] = []
    by_map: dict[str, list[CellResult]] = {}  # both stages of a map, pooled for its verdict
    for sweep_dir in [*audits, *grid]:
        cells, meta = read_sweep(sweep_dir, params)
        out += section(sweep_dir, cells, meta)
        if sweep_dir in audits:
            ranked = effects(cells)
            out += ["Choices that moved convergence most (change in converged seeds, summed over the five "
                    "definitions): " + ", ".join(f"{label} ({moved})" for label, moved in ranked[:4]) + ".", ""]
        by_map.setdefault(cells[0].env_id, []).extend(cells)
    verdicts: list[str] = []
    for env_id, cells in by_map.items():
        claim = PAPER.get(env_id)
        if claim:
            verdicts += claim_verdict(cells, claim)
            best = closest(cells, claim)
            if best:
                verdicts.append(f"- {claim['map']}: closest to the paper's {claim['convergence_episode']}: "
                                f"{best[0].label} under {best[1]} ({cell_text(*best)}); Table {claim['table']} "
                                "below is re-run under it.")
    return out + (["## Verdicts", "", *verdicts, ""] if verdicts else [])


def closest_tables(tables: Sequence[Path], definition: str | None, params: ConvergenceConfig) -> list[str]:
    """Tables 3 and 4 re-run under the closest choices, row by row under ``definition`` (default: the one each
    re-run's config names)."""
    out = ["## Tables 3 and 4 under the closest choices", ""] if tables else []
    for sweep_dir in tables:
        cells, meta = read_sweep(sweep_dir, params)
        judged_by = definition or cells[0].definition
        out += section(sweep_dir, cells, meta)
        out += [f"Row by row under `{judged_by}` (the definition this re-run's config names):", "",
                *trend_rows(cells, judged_by), ""]
    return out


def write_audit(out: Path, audits: Sequence[Path] = (), grid: Sequence[Path] = (), tables: Sequence[Path] = (),
                qlearning: Sequence[Path] = (), definition: str | None = None, note: str | None = None) -> Path:
    """Write the audit report to ``out`` (``harness analyze audit``): ``audits`` are the stage-1 sweep folders
    (one per map), ``grid`` the stage-2 ones, ``tables`` Tables 3/4 re-run under the closest choices (judged by
    ``definition``), ``qlearning`` Tables 3/4 under tabular Q-learning; ``note`` goes under the title."""
    params = ConvergenceConfig()
    text = [*preamble(params, bool(audits), note), *stages(audits, grid, params),
            *closest_tables(tables, definition, params), *qlearning_tables(qlearning, params)]
    out.write_text("\n".join(text), encoding="utf-8")
    return out
