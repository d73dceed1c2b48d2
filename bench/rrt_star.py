"""RRT* beside the exact optimum on the continuous M1 and M2: path length over the optimum, planning time and
success rate as a function of the sample budget.

For each map and budget, ``--seeds`` runs of `envs.continuous.rrt_star.rrt_star` (seeds 0 .. n-1) for a disc of
``--radius`` cells; the optimum is `envs.continuous.optimum.shortest_path`. Printed as a Markdown table: success
rate, the median (min-max) of length / optimum over the successful runs, and the median planning seconds.

Usage::

    python bench/rrt_star.py [--seeds 5] [--radius 0.25] [--samples 300 1000 3000 10000] [--json results.json]
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from collections.abc import Sequence

from envs import load_map
from envs.continuous.optimum import shortest_path
from envs.continuous.rrt_star import rrt_star


def measure(maps: Sequence[str], budgets: Sequence[int], seeds: int, radius: float) -> list[dict]:
    """One record per (map, budget): the optimum, each seed's length / optimum (None: no path) and seconds."""
    records = []
    for name in maps:
        grid = load_map(name)
        optimum = shortest_path(grid, radius).length
        for budget in budgets:
            runs = [rrt_star(grid, radius, samples=budget, seed=seed) for seed in range(seeds)]
            records.append({"map": name, "samples": budget, "optimum": optimum,
                            "ratios": [r.length / optimum if r.success else None for r in runs],
                            "seconds": [r.seconds for r in runs]})
    return records


def table(records: list[dict]) -> str:
    lines = ["| map | optimum (cells) | samples | success | length / optimum, median (min-max) | seconds, median |",
             "|---|---|---|---|---|---|"]
    for rec in records:
        found = [r for r in rec["ratios"] if r is not None]
        ratio = f"{statistics.median(found):.3f} ({min(found):.3f}-{max(found):.3f})" if found else "-"
        lines.append(f"| {rec['map']} | {rec['optimum']:.3f} | {rec['samples']:,} | {len(found)}/{len(rec['ratios'])} "
                     f"| {ratio} | {statistics.median(rec['seconds']):.2f} |")
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--radius", type=float, default=0.25)
    parser.add_argument("--samples", type=int, nargs="+", default=[300, 1000, 3000, 10000])
    parser.add_argument("--maps", nargs="+", default=["m1", "m2"])
    parser.add_argument("--json", default=None)
    args = parser.parse_args(argv)
    began = time.perf_counter()
    records = measure(args.maps, args.samples, args.seeds, args.radius)
    print(table(records))
    print(f"\n{args.seeds} seeds, radius {args.radius}; {time.perf_counter() - began:.0f} s in all")
    if args.json:
        with open(args.json, "w", encoding="utf-8") as handle:
            json.dump(records, handle, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
