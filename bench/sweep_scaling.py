"""Sweep scaling: wall seconds of the same sweep with ``--workers 1`` and ``--workers 2``, and the speed-up t1 / t2.

The sweep is written to a temporary folder: base ``experiments/m1.yaml``, ``mode: zip`` over ``--cells`` learning
rates x ``--seeds`` seeds (default 4 x 2 = 8 runs), every run's budget set by ``--set budget.episodes=E``
(default 300: a few seconds a run). Each measurement is a fresh ``python -m harness sweep SPEC --workers W --out
DIR`` subprocess into a new empty folder (so nothing is resumed), timed from start to exit: it includes starting
the worker processes, Optuna's journal, the polling and the trend table. Repeats alternate the two worker counts,
the order swapped every round. Also reported: the sum of the runs' own ``summary.json`` ``wall_seconds`` (the
training inside the sweep), so that ``wall - runs / workers`` shows what the sweep machinery costs.

Usage::

    python bench/sweep_scaling.py [--episodes 300] [--cells 4] [--seeds 2] [--workers 2] [--repeats 1] [--json PATH]
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from benchlib import REPO, add_tail, arg_parser, finish, fmt_spread, python_command, spread, timed_run

#: Learning rates of the cells, in order; ``--cells N`` takes the first N.
LEARNING_RATES = (0.01, 0.005, 0.002, 0.001, 0.02, 0.05, 0.0005, 0.1)


def write_spec(folder: Path, cells: int, seeds: int, base: Path) -> Path:
    """A zip sweep over ``cells`` learning rates with ``seeds`` seeds, based on ``base``."""
    if not 1 <= cells <= len(LEARNING_RATES):
        raise ValueError(f"--cells must be in 1..{len(LEARNING_RATES)}")
    rates = ", ".join(str(r) for r in LEARNING_RATES[:cells])
    spec = folder / "bench-scaling.yaml"
    spec.write_text(f"name: bench-scaling\nbase: {base}\nmode: zip\nparams:\n  dqn.learning_rate: [{rates}]\n"
                    f"seeds: {seeds}\n", encoding="utf-8")
    return spec


def sweep_command(spec: Path, out: Path, workers: int, overrides: Sequence[str]) -> list[str]:
    sets = [arg for item in overrides for arg in ("--set", item)]
    return python_command("-m", "harness", "sweep", str(spec), "--workers", str(workers), "--out", str(out), *sets)


def runs_seconds(sweep_dir: Path) -> float:
    """Sum of ``wall_seconds`` over the sweep's run folders (``cell-*/seed-*/summary.json``)."""
    return sum(json.loads(p.read_text(encoding="utf-8"))["wall_seconds"]
               for p in sweep_dir.glob("cell-*/seed-*/summary.json"))


def measure_once(spec: Path, out: Path, workers: int, overrides: Sequence[str], timeout: float) -> dict[str, Any]:
    seconds, _ = timed_run(sweep_command(spec, out, workers, overrides), timeout=timeout)
    runs = len(list(out.glob("cell-*/seed-*/summary.json")))
    return {"workers": workers, "wall_seconds": seconds, "runs": runs, "runs_seconds": runs_seconds(out)}


def measure(args: argparse.Namespace, overrides: list[str]) -> list[dict[str, Any]]:
    """Every measurement, in the order taken."""
    records = []
    with tempfile.TemporaryDirectory(prefix="bench-sweep-") as tmp:
        root = Path(tmp)
        spec = write_spec(root, args.cells, args.seeds, args.base)
        for r in range(args.repeats):
            counts = (1, args.workers) if r % 2 == 0 else (args.workers, 1)
            for workers in counts:
                out = root / f"round-{r}-workers-{workers}"
                record = measure_once(spec, out, workers, overrides, args.timeout)
                record["round"] = r
                records.append(record)
                print(f"  round {r + 1}/{args.repeats} --workers {workers}: {record['wall_seconds']:.1f} s wall, "
                      f"{record['runs']} runs, {record['runs_seconds']:.1f} s of training", flush=True)
    return records


def summarise(records: list[dict[str, Any]], workers: int) -> dict[str, Any]:
    by_workers = {w: [r for r in records if r["workers"] == w] for w in (1, workers)}
    rounds = sorted({r["round"] for r in records})
    speedups = []
    for r in rounds:
        t1 = next(x["wall_seconds"] for x in by_workers[1] if x["round"] == r)
        tn = next(x["wall_seconds"] for x in by_workers[workers] if x["round"] == r)
        speedups.append(t1 / tn)
    wall = {w: spread([x["wall_seconds"] for x in rs]) for w, rs in by_workers.items()}
    training = {w: statistics.median(x["runs_seconds"] for x in rs) for w, rs in by_workers.items()}
    return {
        "workers": workers,
        "wall_seconds": {str(w): s for w, s in wall.items()},
        "runs_seconds": {str(w): s for w, s in training.items()},
        "speedup": spread(speedups),
        "speedup_of_medians": wall[1]["median"] / wall[workers]["median"],
        "efficiency": wall[1]["median"] / wall[workers]["median"] / workers,
        "measurements": records,
    }


def format_table(summary: dict[str, Any]) -> str:
    lines = [f"{'workers':>8}{'wall s median (min-max)':>28}{'training s (sum of runs)':>26}"
             f"{'machinery s = wall - training/W':>34}"]
    for w, stats in summary["wall_seconds"].items():
        training = summary["runs_seconds"][w]
        lines.append(f"{w:>8}{fmt_spread(stats):>28}{training:>26.1f}{stats['median'] - training / int(w):>34.1f}")
    lines.append(f"speed-up t1/t{summary['workers']}: {fmt_spread(summary['speedup'], 2)} "
                 f"(of the medians: {summary['speedup_of_medians']:.2f}x; "
                 f"efficiency {summary['efficiency'] * 100:.0f}%)")
    return "\n".join(lines)


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    parser = arg_parser(__doc__)
    parser.add_argument("--episodes", type=int, default=300, help="budget.episodes of every run (default 300)")
    parser.add_argument("--cells", type=int, default=4, help="cells of the sweep (default 4)")
    parser.add_argument("--seeds", type=int, default=2, help="seeds per cell (default 2)")
    parser.add_argument("--workers", type=int, default=2, help="the worker count compared with 1 (default 2)")
    parser.add_argument("--repeats", type=int, default=1, help="rounds of (1 worker, W workers) (default 1)")
    parser.add_argument("--base", type=Path, default=REPO / "experiments" / "m1.yaml",
                        help="base experiment config (default experiments/m1.yaml)")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="further override of every run's config (repeatable)")
    add_tail(parser, timeout=(1200, "one sweep"))
    args = parser.parse_args(argv)
    if min(args.episodes, args.cells, args.seeds, args.repeats) < 1 or args.workers < 2:
        parser.error("--episodes, --cells, --seeds and --repeats must be >= 1 and --workers >= 2")
    args.base = args.base.resolve()
    return args


def main(argv: Sequence[str] | None = None) -> int:
    args = parse_args(argv)
    overrides = [f"budget.episodes={args.episodes}", *args.set]
    runs = args.cells * args.seeds
    print(f"sweep_scaling: {runs} runs ({args.cells} cells x {args.seeds} seeds) of {args.base.name} with "
          f"{' '.join(overrides)}, --workers 1 vs {args.workers}, {args.repeats} round(s)", flush=True)
    summary = summarise(measure(args, overrides), args.workers)
    print(format_table(summary))
    config = {"episodes": args.episodes, "cells": args.cells, "seeds": args.seeds, "runs": runs,
              "workers": args.workers, "repeats": args.repeats, "base": str(args.base), "overrides": overrides}
    return finish(args, argv, "sweep_scaling", "seconds (wall); speed-up t1/tW", config, summary)


if __name__ == "__main__":
    sys.exit(main())
