"""Steps per second of the voxel worlds (``GridNav3D-*``) and the coverage task (``GridNav-Coverage-v0``), beside
the flat ``GridNav-M1-v0`` measured in the same run.

The method of ``bench/env_speed.py`` (its functions): random actions pre-drawn from ``--seed``, resets inside
the timed loop, ``raw`` (the env object) and ``make`` (``gymnasium.make`` and its wrappers), repeats interleaved,
the median and the spread; ``x M1`` is a rate over ``GridNav-M1-v0``'s median in the same mode.

Usage::

    python bench/world3d_speed.py [--steps 100000] [--repeats 3] [--seed 0] [--json results.json]
"""

from __future__ import annotations

import statistics
import sys
from collections.abc import Sequence

import gymnasium as gym
from benchlib import add_tail, arg_parser, dump_json
from env_speed import MODES, Case, run

import envs  # noqa: F401 - registers the environments

BASELINE = "GridNav-M1-v0"


def build_cases() -> list[Case]:
    """The flat baseline, the two voxel worlds (without and with their movers, and the cube window), coverage."""
    return [
        Case(BASELINE, BASELINE, lambda: gym.make(BASELINE)),
        Case("GridNav3D-M1-v0", "GridNav3D-M1-v0", lambda: gym.make("GridNav3D-M1-v0")),
        Case("GridNav3D-M2-v0", "GridNav3D-M2-v0", lambda: gym.make("GridNav3D-M2-v0")),
        Case("GridNav3D-M1-v0 2 movers", "GridNav3D-M1-v0", lambda: gym.make("GridNav3D-M1-v0", n_movers=2)),
        Case("GridNav3D-M1-v0 view r=2", "GridNav3D-M1-v0",
             lambda: gym.make("GridNav3D-M1-v0", view={"radius": 2})),
        Case("GridNav-Coverage-v0 (M1)", "GridNav-Coverage-v0", lambda: gym.make("GridNav-Coverage-v0")),
    ]


def table(cases: list[Case]) -> str:
    """A Markdown table: steps/s median (min-max) per mode, and the ratio to the flat M1's median."""
    base = {mode: statistics.median(cases[0].rates[mode]) for mode in MODES}
    lines = ["| environment | raw steps/s | x M1 | make steps/s | x M1 |", "|---|---|---|---|---|"]
    for case in cases:
        cells = []
        for mode in MODES:
            rates = case.rates[mode]
            median = statistics.median(rates)
            cells += [f"{median:,.0f} ({min(rates):,.0f}-{max(rates):,.0f})", f"{median / base[mode]:.2f}x"]
        lines.append(f"| {case.name} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    parser = arg_parser(__doc__)
    parser.add_argument("--steps", type=int, default=100_000, help="steps per measurement (default 100000)")
    parser.add_argument("--repeats", type=int, default=3, help="measurements per environment and mode (default 3)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the random actions and of reset (default 0)")
    add_tail(parser)
    args = parser.parse_args(argv)
    cases = build_cases()
    run(cases, args.steps, args.repeats, args.seed, warmup=1000)
    print(table(cases))
    if args.json:
        dump_json(args.json, {"steps": args.steps, "repeats": args.repeats,
                              "rates": {c.name: c.rates for c in cases}})
    return 0


if __name__ == "__main__":
    sys.exit(main())
