"""Steps per second of the GridNav environments, beside Farama Minigrid's ``MiniGrid-Empty-8x8-v0``.

Every environment is stepped two ways in the same run:

- ``raw``: the environment object itself (``env.unwrapped``), no wrappers. GridNav has no time limit
  there (``TimeLimit`` is a wrapper); Minigrid truncates at its own ``max_steps``.
- ``make``: through ``gymnasium.make`` with its wrappers (``TimeLimit`` where registered,
  ``OrderEnforcing``, ``PassiveEnvChecker``).

Each measurement steps ``--steps`` random actions, pre-drawn from ``numpy.random.default_rng(--seed)``,
and resets on ``terminated`` or ``truncated``; the resets are inside the timed loop. Repeats are
interleaved across environments so that drift in the machine's speed spreads over all of them. The
table gives the median over repeats, the spread (min-max), and each rate divided by Minigrid's median
rate for the same way of stepping. The continuous world's cases (``GridNav-Continuous-M2-v0``, random ``Box``
actions) step `CONTINUOUS_SHARE` of ``--steps``, as they are some 100 times slower.

Usage::

    python bench/env_speed.py [--steps 200000] [--repeats 3] [--seed 0] [--json results.json]
"""

from __future__ import annotations

import argparse
import platform
import statistics
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import gymnasium as gym
import numpy as np
from benchlib import add_tail, arg_parser, dump_json

import envs  # registers the GridNav environments
from envs import random_map

BASELINE = "MiniGrid-Empty-8x8-v0"
MODES = ("raw", "make")
#: Share of ``--steps`` a continuous-world case steps, so that it takes about as long as a grid case.
CONTINUOUS_SHARE = 0.02


@dataclass
class Case:
    """One environment to measure: a display name and a factory of its ``gymnasium.make`` instance."""

    name: str
    env_id: str
    make: Callable[[], gym.Env]
    rates: dict[str, list[float]] = field(default_factory=lambda: {mode: [] for mode in MODES})
    episodes: dict[str, list[int]] = field(default_factory=lambda: {mode: [] for mode in MODES})
    grid: str = ""
    #: Share of ``--steps`` this case steps (the continuous world is some 100x slower than the grid's).
    share: float = 1.0


def build_cases() -> tuple[list[Case], str | None]:
    """The environments to measure, and why Minigrid is missing (None when it is there)."""
    maps = {size: random_map(size, size, 0.2, seed=0) for size in (21, 41)}
    cases = [
        Case("GridNav-M1-v0", "GridNav-M1-v0", lambda: gym.make("GridNav-M1-v0")),
        Case("GridNav-M2-v0", "GridNav-M2-v0", lambda: gym.make("GridNav-M2-v0")),
        # Random actions collide within a few steps; "stay" measures long episodes, mostly steps, no resets.
        Case("GridNav-M2-v0 stay", "GridNav-M2-v0", lambda: gym.make("GridNav-M2-v0", on_collision="stay")),
        Case("GridNav-v0 random 21x21", "GridNav-v0", lambda: gym.make("GridNav-v0", map=maps[21])),
        Case("GridNav-v0 random 41x41", "GridNav-v0", lambda: gym.make("GridNav-v0", map=maps[41])),
        # The continuous-action world (envs.continuous): a disc with exact swept collision tests, both observations.
        Case("GridNav-Continuous-M2-v0 grid", "GridNav-Continuous-M2-v0", lambda: gym.make("GridNav-Continuous-M2-v0"),
             share=CONTINUOUS_SHARE),
        Case("GridNav-Continuous-M2-v0 lidar", "GridNav-Continuous-M2-v0",
             lambda: gym.make("GridNav-Continuous-M2-v0", observation="lidar"), share=CONTINUOUS_SHARE),
        Case("GridNav-Continuous-M2-v0 lidar stay", "GridNav-Continuous-M2-v0",
             lambda: gym.make("GridNav-Continuous-M2-v0", observation="lidar", on_collision="stay"),
             share=CONTINUOUS_SHARE),
    ]
    try:
        import minigrid  # noqa: F401 - registers the MiniGrid environments
    except ImportError as exc:
        return cases, f"minigrid is not installed ({exc}); install the 'bench' extra"
    cases.append(Case(BASELINE, BASELINE, lambda: gym.make(BASELINE)))
    return cases, None


def grid_size(env: gym.Env) -> str:
    inner = env.unwrapped
    if hasattr(inner, "grid") and hasattr(inner.grid, "height"):
        return f"{inner.grid.height}x{inner.grid.width}"
    return "?"


def random_actions(space: gym.Space, steps: int, seed: int) -> list:
    """``steps`` random actions of ``space`` from ``numpy.random.default_rng(seed)``: moves of a ``Discrete``
    space, uniform float32 vectors in a ``Box``."""
    rng = np.random.default_rng(seed)
    if isinstance(space, gym.spaces.Box):
        return list(rng.uniform(space.low, space.high, size=(steps, *space.shape)).astype(np.float32))
    return rng.integers(0, space.n, size=steps).tolist()


def steps_per_second(env: gym.Env, actions: Sequence[int], seed: int) -> tuple[float, int]:
    """Step ``env`` through ``actions``, resetting at each episode end; return (steps/s, episodes)."""
    step, reset = env.step, env.reset
    reset(seed=seed)
    episodes = 0
    start = time.perf_counter()
    for action in actions:
        _, _, terminated, truncated, _ = step(action)
        if terminated or truncated:
            reset()
            episodes += 1
    elapsed = time.perf_counter() - start
    return len(actions) / elapsed, episodes


def run(cases: list[Case], steps: int, repeats: int, seed: int, warmup: int) -> None:
    actions: dict[str, list[int]] = {}
    for case in cases:
        env = case.make()
        case.grid = grid_size(env)
        actions[case.name] = random_actions(env.action_space, max(1, int(steps * case.share)), seed)
        for mode in MODES:
            steps_per_second(env.unwrapped if mode == "raw" else env, actions[case.name][:warmup], seed)
        env.close()
    for _ in range(repeats):
        for case in cases:
            for mode in MODES:
                env = case.make()
                rate, episodes = steps_per_second(env.unwrapped if mode == "raw" else env, actions[case.name], seed)
                env.close()
                case.rates[mode].append(rate)
                case.episodes[mode].append(episodes)


def summarise(cases: list[Case], steps: int) -> list[dict]:
    """One record per (environment, mode): rates, median, min, max and the ratio to Minigrid's median."""
    baseline = {mode: statistics.median(c.rates[mode]) for c in cases if c.env_id == BASELINE for mode in MODES}
    records = []
    for case in cases:
        for mode in MODES:
            median = statistics.median(case.rates[mode])
            records.append({
                "name": case.name,
                "env_id": case.env_id,
                "grid": case.grid,
                "mode": mode,
                "rates": case.rates[mode],
                "median": median,
                "min": min(case.rates[mode]),
                "max": max(case.rates[mode]),
                "episodes": case.episodes[mode][0],
                # the action sequence is the same in every repeat, and so is the episode count;
                # None when no episode ended (no time limit in raw mode)
                "steps": max(1, int(steps * case.share)),
                "mean_episode_steps": max(1, int(steps * case.share)) / case.episodes[mode][0]
                if case.episodes[mode][0] else None,
                "ratio_to_baseline": median / baseline[mode] if mode in baseline else None,
            })
    return records


def format_table(records: list[dict]) -> str:
    by_case: dict[str, dict[str, dict]] = {}
    for record in records:
        by_case.setdefault(record["name"], {})[record["mode"]] = record
    header = f"{'environment':<26}{'grid':>6}{'ep len':>8}"
    for mode in MODES:
        header += f"  {mode + ' steps/s':>14}{'min-max':>22}{'x MG':>7}"
    lines = [header, "-" * len(header)]
    for name, modes in by_case.items():
        make = modes["make"]
        ep_len = "-" if make["mean_episode_steps"] is None else f"{make['mean_episode_steps']:.1f}"
        line = f"{name:<26}{make['grid']:>6}{ep_len:>8}"
        for mode in MODES:
            r = modes[mode]
            ratio = "n/a" if r["ratio_to_baseline"] is None else f"{r['ratio_to_baseline']:.2f}"
            spread = f"{r['min']:,.0f}-{r['max']:,.0f}"
            line += f"  {r['median']:>14,.0f}{spread:>22}{ratio:>7}"
        lines.append(line)
    return "\n".join(lines)


def versions() -> dict[str, str]:
    out = {"python": platform.python_version(), "numpy": np.__version__, "gymnasium": gym.__version__}
    try:
        import minigrid

        out["minigrid"] = minigrid.__version__
    except ImportError:
        pass
    return out


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    parser = arg_parser(__doc__)
    parser.add_argument("--steps", type=int, default=200_000, help="steps per measurement (default 200000)")
    parser.add_argument("--repeats", type=int, default=3, help="measurements per environment and mode (default 3)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the random actions and of reset (default 0)")
    parser.add_argument("--warmup", type=int, default=1000, help="untimed steps per environment first (default 1000)")
    add_tail(parser)
    args = parser.parse_args(argv)
    if args.steps < 1 or args.repeats < 1 or args.warmup < 0:
        parser.error("--steps and --repeats must be >= 1 and --warmup >= 0")
    return args


def main(argv: Sequence[str] | None = None) -> int:
    args = parse_args(argv)
    cases, missing = build_cases()
    if missing:
        print(f"note: {missing}; ratios are n/a", file=sys.stderr)
    run(cases, args.steps, args.repeats, args.seed, args.warmup)
    records = summarise(cases, args.steps)
    print(f"env_speed: {args.steps:,} random steps x {args.repeats} repeats; median steps/s (min-max); "
          f"x MG = median / {BASELINE} median, same mode; "
          "ep len = steps per episode (make)")
    print(format_table(records))
    if args.json is not None:
        # Not `write_json`: this file keeps its own shape (``platform``, no ``machine`` or ``command``).
        dump_json(args.json, {
            "benchmark": "env_speed",
            "unit": "steps/s",
            "baseline": BASELINE if not missing else None,
            "config": {"steps": args.steps, "repeats": args.repeats, "seed": args.seed, "warmup": args.warmup},
            "platform": {"machine": platform.machine(), "processor": platform.processor(),
                         "system": platform.system(), **versions()},
            "gridnav_max_episode_steps": envs.MAX_EPISODE_STEPS,
            "results": records,
        })
    return 0


if __name__ == "__main__":
    sys.exit(main())
