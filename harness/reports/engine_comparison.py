"""The engines report: ``results/engines.md``, the SB3 engine against the batched engine on the same
configs and seeds.

For each pair of sweep folders (the same sweep spec run with ``--engine sb3`` and ``--engine batched``, `make
engines`), the convergence episodes of its runs by ``first_success`` and by ``greedy_window``
(`harness.core.metrics`), each run censored at its censoring point (`harness.core.survival.censoring_point`), are
compared by their Kaplan-Meier medians and the two-sided log-rank test (`harness.core.survival.logrank`, scipy); a
p-value below 0.05 says the engines' convergence curves differ. Each sweep's wall time and worker count come from its
``timing.json``.

Beside the statistics, run by run: a batched run of seed s draws the same random numbers as the SB3 engine's run
of seed s (`harness.engines.run_state`), so the two are the same run until their float32 arithmetic parts them: the
batched matrix products round like ``nn.Linear``'s on some CPUs and not on others (`harness.engines.batch_group`,
"Floating point"), so whole runs are the same bit for bit only where the CPU happens to round both alike, and
equal in distribution everywhere. For each seed finished on both, the report gives the first episode at which
the two ``episodes.csv`` differ (every column but ``wall_seconds``), or says that they are the same throughout;
and for each side the CPU its runs trained on and torch's CPU capability there, from the run folders'
``summary.json`` (`harness.core.recorder.versions`).

Usage: harness analyze engines LABEL=SB3_DIR,BATCHED_DIR ... [--out results/engines.md] [--note TEXT]
"""

from __future__ import annotations

import os
import platform
import statistics
from pathlib import Path
from typing import Any

import optuna

from harness.config.errors import ConfigError
from harness.core.formatting import general, interval_text, markdown_table
from harness.core.survival import censoring_point, km_median, logrank
from harness.run.run_folder import SUMMARY, read_episodes, read_summary
from harness.sweep import SweepRun
from harness.sweep import study as st
from harness.sweep import sweep_folder as folder
from harness.sweep.attrs import trial_summary
from harness.sweep.storage import Timing, open_storage

#: The convergence definitions the report compares.
DEFINITIONS = ("first_success", "greedy_window")
#: Significance level of the verdict column.
ALPHA = 0.05


def parse_pair(text: str) -> tuple[str, Path, Path]:
    """``LABEL=SB3_DIR,BATCHED_DIR`` as (label, SB3 folder, batched folder)."""
    label, sep, dirs = text.partition("=")
    parts = dirs.split(",")
    if not sep or len(parts) != 2 or not label:
        raise ConfigError("harness analyze engines", text, "must be LABEL=SB3_DIR,BATCHED_DIR.")
    for part in parts:
        if not folder.is_sweep_folder(part):
            raise ConfigError("harness analyze engines", text, f"{part} is not a sweep folder (no sweep.json).")
    return label, Path(parts[0]), Path(parts[1])


def _runs(sweep_dir: Path, storage: str | None = None) -> tuple[list[dict[str, Any]], dict[str, Any], int]:
    """The completed runs' summaries of a sweep folder, its timing.json and its target run count (a study on a
    server read from ``storage``, ``--storage``: `harness.sweep.sweep_folder.storage_to_open`).

    The study is read as it is, without the check that its cells' configs are the ones the harness would make
    of the spec today (`SweepStudy.read`): a report of runs made before a config key was added still reads."""
    run = SweepRun.from_folder(sweep_dir, storage)
    sweep = folder.read_sweep(sweep_dir)
    opened = open_storage(run.storage_url, Path(sweep_dir), read_only=True)
    study = st.SweepStudy(optuna.load_study(study_name=sweep.spec.name, storage=opened), run.storage_url,
                          Path(sweep_dir), Timing.from_env())
    summaries = {pair: trial_summary(t.user_attrs) for pair, t in study.completed(run.targets(sweep)).items()}
    budget = sweep.cells[0].config.budget.episodes
    for (cell, _), summary in summaries.items():
        summary["_budget"], summary["_cell"] = budget, cell
    return list(summaries.values()), folder.read_timing(sweep_dir), len(run.targets(sweep))


def _episodes(summaries: list[dict[str, Any]], definition: str) -> tuple[list[int | None], list[int]]:
    episodes = [s["convergence"]["episodes"][definition] for s in summaries]
    points = [censoring_point(s["_budget"], s["episodes"]) for s in summaries]
    return episodes, points


def _km(summaries: list[dict[str, Any]], definition: str) -> str:
    """``k/n, KM median m [low, high]``: the runs converged by ``definition`` and their Kaplan-Meier median ("-"
    for a value not reached)."""
    episodes, points = _episodes(summaries, definition)
    km = km_median(episodes, points)
    converged = sum(e is not None and e <= p for e, p in zip(episodes, points, strict=True))
    median = interval_text(general(km.median), general(km.low), general(km.high))
    return f"{converged}/{len(episodes)}, KM median {median}"


def first_difference(a: Path, b: Path) -> int | None:
    """The first episode (1-based) at which two runs' ``episodes.csv`` differ in any column but
    ``wall_seconds`` (or in length), None when they are the same throughout."""
    x, y = read_episodes(a), read_episodes(b)
    columns = [c for c in x.columns if c != "wall_seconds"]
    n = min(len(x), len(y))
    same = (x[columns].iloc[:n].reset_index(drop=True) == y[columns].iloc[:n].reset_index(drop=True)).all(axis=1)
    if not same.all():
        return int(same.to_numpy().argmin()) + 1
    return None if len(x) == len(y) else n + 1


def cpu_text(sweep_dir: Path, summaries: list[dict[str, Any]]) -> str:
    """The CPUs a sweep's finished runs trained on, as ``model (torch capability)`` from their run folders'
    ``summary.json`` (``versions.cpu``, ``versions.torch_cpu_capability``), distinct ones joined by "; ", with
    the number of runs where there is more than one; "not recorded" for runs written before the harness
    recorded it (or whose folder is not here)."""
    found: dict[str, int] = {}
    for summary in summaries:
        run_dir = folder.seed_dir(sweep_dir, summary["_cell"], summary["seed"])
        versions = read_summary(run_dir).get("versions", {}) if (run_dir / SUMMARY).is_file() else {}
        cpu = versions.get("cpu") if isinstance(versions, dict) else None
        text = f"{cpu} ({versions.get('torch_cpu_capability', '?')})" if cpu else "not recorded"
        found[text] = found.get(text, 0) + 1
    if len(found) <= 1:
        return next(iter(found), "-")
    return "; ".join(f"{text}: {n} run{'s' * (n != 1)}" for text, n in found.items())


def same_run_row(label: str, sb3_dir: Path, batched_dir: Path, sb3: list[dict[str, Any]],
                 batched: list[dict[str, Any]]) -> list[str]:
    """How many seeds finished on both engines ran the same episodes throughout, and where the others parted."""
    on_both = {(s["_cell"], s["seed"]) for s in batched} & {(s["_cell"], s["seed"]) for s in sb3}
    parted, same = [], 0
    for cell, seed in sorted(on_both):
        first = first_difference(folder.seed_dir(sb3_dir, cell, seed), folder.seed_dir(batched_dir, cell, seed))
        if first is None:
            same += 1
        else:
            parted.append(first)
    where = (f"{min(parted)} / {statistics.median(parted):g} / {max(parted)}" if parted else "-")
    return [label, str(same + len(parted)), str(same), str(len(parted)), where]


def pair_rows(label: str, sb3_dir: Path, batched_dir: Path, storage: str | None = None
              ) -> tuple[list[list[str]], list[list[str]], list[str]]:
    """The comparison rows, the timing rows and the same-run row of one pair of sweeps (``storage``: `_runs`)."""
    sb3, sb3_timing, sb3_targets = _runs(sb3_dir, storage)
    batched, batched_timing, batched_targets = _runs(batched_dir, storage)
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
            rows.append([label, which, f"`{definition}`", _km(a, definition), _km(b, definition), z, p, verdict])
    timing = []
    for engine, where, t, n, target in (("sb3", sb3_dir, sb3_timing, len(sb3), sb3_targets),
                                       ("batched", batched_dir, batched_timing, len(batched), batched_targets)):
        steps = sum(s["timesteps"] for s in (sb3 if engine == "sb3" else batched))
        runs = sb3 if engine == "sb3" else batched
        timing.append([label, engine, f"`{where}`", f"{n}/{target}", t.get("wall_seconds", "?"), t.get("workers", "?"),
                       steps, cpu_text(where, runs)])
    return rows, timing, same_run_row(label, sb3_dir, batched_dir, sb3, batched)


def write_engines(out: Path, pairs: list[tuple[str, Path, Path]], note: str = "", storage: str | None = None
                  ) -> Path:
    """Write the report comparing every pair of sweeps (``storage``: `_runs`); return its path."""
    rows, timing, same = [], [], []
    for label, sb3_dir, batched_dir in pairs:
        r, t, m = pair_rows(label, sb3_dir, batched_dir, storage)
        rows += r
        timing += t
        same.append(m)
    text = "\n".join([
        "# The SB3 engine against the batched engine", "",
        *([note, ""] if note else []),
        "Each config ran on the same seeds once per engine (`harness sweep --engine sb3` / `--engine batched`). "
        "Convergence episodes by each definition (`harness/core/metrics.py`), runs that never converged censored at "
        "their budget; Kaplan-Meier median with its 95% interval (`harness/core/survival.py`); log-rank test "
        f"(`scipy.stats.logrank`, two-sided): z > 0 when the SB3 engine's runs converge earlier; p < {ALPHA} "
        "would say the engines' convergence curves differ.", "",
        "Runs compared: every finished run of each engine, and only the seeds that finished on both (the fair "
        "comparison while a sweep is unfinished: a batch finishes first the runs with the fewest steps).", "",
        markdown_table(["config", "runs", "definition", "SB3 engine: converged, KM median [95% CI]", "batched engine",
                        "log-rank z", "p", "verdict"], rows), "",
        "## Run by run", "",
        "A batched run draws the same random numbers as the SB3 engine's run of its seed, so the two are one run "
        "until float32 rounding (the batched matrix products against `nn.Linear`'s; Adam and the target update are "
        "SB3's to the bit) flips a greedy choice between two nearly equal Q-values. Whether the batched products "
        "round like `nn.Linear`'s depends on the CPU (the kernels torch picks for it): where they do, the runs are "
        "the same throughout; where they do not (an AMD EPYC with AVX-512, from the first update on), the runs "
        "part within a few episodes and agree in distribution only (the log-rank tests above). The CPU of each "
        "side is in the last table. Per seed finished on both engines: the same `episodes.csv` throughout "
        "(every column but `wall_seconds`), or the first episode where they differ.", "",
        markdown_table(["config", "seeds on both", "same throughout", "parted",
                        "first differing episode: min / median / max"], same), "",
        "## Runs and time", "",
        "Sweep wall time from each sweep folder's `timing.json` (seconds, from start to the last run stored), "
        f"on {platform.node() or 'this machine'} ({os.cpu_count()} cores; the note above says what else ran "
        "beside them). `bench/batched.py` measures speed; these are the sweeps' own times. CPU: the model each "
        "side's runs trained on and the vector instructions torch's kernels used there (`versions` in each run's "
        "`summary.json`; \"not recorded\" for runs of a harness that did not record it).", "",
        markdown_table(["config", "engine", "sweep folder", "runs complete", "wall s", "workers", "environment steps",
                        "CPU (torch capability)"], timing), "",
    ])
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(text, encoding="utf-8")
    return out
