"""The engines report (issue 18): ``results/engines.md``, the SB3 engine against the batched engine on the same
configs and seeds.

For each pair of sweep folders (the same sweep spec run with ``--engine sb3`` and ``--engine batched``, `make
engines`), the convergence episodes of its runs by ``first_success`` and by ``greedy_window``
(`harness.metrics`), each run censored at its censoring point (`harness.survival.censoring_point`), are compared
by their Kaplan-Meier medians and the two-sided log-rank test (`harness.survival.logrank`, scipy); a p-value
below 0.05 says the engines' convergence curves differ. Each sweep's wall time and worker count come from its
``timing.json``.

Usage: harness analyze engines LABEL=SB3_DIR,BATCHED_DIR ... [--out results/engines.md] [--note TEXT]
"""

from __future__ import annotations

import platform
from pathlib import Path
from typing import Any

import optuna

from harness.errors import ConfigError
from harness.survival import censoring_point, km_median, logrank
from harness.sweep import SweepRun, folder
from harness.sweep import study as st
from harness.sweep.attrs import trial_summary
from harness.sweep.storage import Timing, open_storage

#: The convergence definitions the report compares (issue 18).
DEFINITIONS = ("first_success", "greedy_window")
#: Significance level of the verdict column.
ALPHA = 0.05


def parse_pair(text: str) -> tuple[str, Path, Path]:
    """``LABEL=SB3_DIR,BATCHED_DIR`` as (label, SB3 folder, batched folder)."""
    label, sep, dirs = text.partition("=")
    parts = dirs.split(",")
    if not sep or len(parts) != 2 or not label:
        raise ConfigError("harness analyze engines", text, "must be LABEL=SB3_DIR,BATCHED_DIR.")
    return label, Path(parts[0]), Path(parts[1])


def _runs(sweep_dir: Path) -> tuple[list[dict[str, Any]], dict[str, Any], int]:
    """The completed runs' summaries of a sweep folder, its timing.json and its target run count.

    The study is read as it is, without the check that its cells' configs are the ones the harness would make
    of the spec today (`SweepStudy.read`): a report of runs made before a config key was added still reads."""
    run = SweepRun.from_folder(sweep_dir)
    sweep = folder.read_sweep(sweep_dir)
    storage = open_storage(run.storage_url, Path(sweep_dir), read_only=True)
    study = st.SweepStudy(optuna.load_study(study_name=sweep.spec.name, storage=storage), run.storage_url,
                          Path(sweep_dir), Timing.from_env())
    summaries = {pair: trial_summary(t.user_attrs) for pair, t in study.completed(run.targets(sweep)).items()}
    budget = sweep.cells[0].config.budget.episodes
    for summary in summaries.values():
        summary["_budget"] = budget
    return list(summaries.values()), folder.read_timing(sweep_dir), len(run.targets(sweep))


def _episodes(summaries: list[dict[str, Any]], definition: str) -> tuple[list[int | None], list[int]]:
    episodes = [s["convergence"]["episodes"][definition] for s in summaries]
    points = [censoring_point(s["_budget"], s["episodes"]) for s in summaries]
    return episodes, points


def _fmt(value: float | None) -> str:
    return "-" if value is None else f"{value:g}"


def _km(summaries: list[dict[str, Any]], definition: str) -> str:
    episodes, points = _episodes(summaries, definition)
    km = km_median(episodes, points)
    converged = sum(e is not None and e <= p for e, p in zip(episodes, points, strict=True))
    return f"{converged}/{len(episodes)}, KM median {_fmt(km.median)} [{_fmt(km.low)}, {_fmt(km.high)}]"


def pair_rows(label: str, sb3_dir: Path, batched_dir: Path) -> tuple[list[str], list[str]]:
    """The comparison rows and the timing rows of one pair of sweeps."""
    sb3, sb3_timing, sb3_targets = _runs(sb3_dir)
    batched, batched_timing, batched_targets = _runs(batched_dir)
    common = {s["seed"] for s in sb3} & {s["seed"] for s in batched}
    rows = []
    for which, a, b in (("all finished", sb3, batched),
                        ("seeds finished on both", [s for s in sb3 if s["seed"] in common],
                         [s for s in batched if s["seed"] in common])):
        for definition in DEFINITIONS:
            test = logrank(*_episodes(a, definition), *_episodes(b, definition)) if a and b else None
            p = "-" if test is None else f"{test.pvalue:.3f}"
            z = "-" if test is None else f"{test.statistic:+.2f}"
            verdict = "-" if test is None else ("differ" if test.pvalue < ALPHA else "not told apart")
            rows.append(f"| {label} | {which} | `{definition}` | {_km(a, definition)} | {_km(b, definition)} | {z} "
                        f"| {p} | {verdict} |")
    timing = []
    for engine, where, t, n, target in (("sb3", sb3_dir, sb3_timing, len(sb3), sb3_targets),
                                       ("batched", batched_dir, batched_timing, len(batched), batched_targets)):
        steps = sum(s["timesteps"] for s in (sb3 if engine == "sb3" else batched))
        timing.append(f"| {label} | {engine} | `{where}` | {n}/{target} | {t.get('wall_seconds', '?')} | "
                      f"{t.get('workers', '?')} | {steps} |")
    return rows, timing


def write_engines(out: Path, pairs: list[tuple[str, Path, Path]], note: str = "") -> Path:
    """Write the report comparing every pair of sweeps; return its path."""
    rows, timing = [], []
    for label, sb3_dir, batched_dir in pairs:
        r, t = pair_rows(label, sb3_dir, batched_dir)
        rows += r
        timing += t
    text = "\n".join([
        "# The SB3 engine against the batched engine (issue 18)", "",
        *([note, ""] if note else []),
        "Each config ran on the same seeds once per engine (`harness sweep --engine sb3` / `--engine batched`). "
        "Convergence episodes by each definition (`harness/metrics.py`), runs that never converged censored at "
        "their budget; Kaplan-Meier median with its 95% interval (`harness/survival.py`); log-rank test "
        f"(`scipy.stats.logrank`, two-sided): z > 0 when the SB3 engine's runs converge earlier; p < {ALPHA} "
        "would say the engines' convergence curves differ.", "",
        "Runs compared: every finished run of each engine, and only the seeds that finished on both (the fair "
        "comparison while a sweep is unfinished: a batch finishes first the runs with the fewest steps).", "",
        "| config | runs | definition | SB3 engine: converged, KM median [95% CI] | batched engine | log-rank z | p "
        "| verdict |",
        "|---|---|---|---|---|---|---|---|", *rows, "",
        "## Runs and time", "",
        "Sweep wall time from each sweep folder's `timing.json` (seconds, from start to the last run stored), "
        f"on {platform.node() or 'this machine'} (a 2-core machine shared with other jobs while these ran: compare "
        "`bench/batched.py` for speed).", "",
        "| config | engine | sweep folder | runs complete | wall s | workers | environment steps |",
        "|---|---|---|---|---|---|---|", *timing, "",
    ])
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(text, encoding="utf-8")
    return out
