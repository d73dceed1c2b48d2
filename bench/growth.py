"""Growth with the map: seconds per 1k training timesteps and milliseconds per greedy evaluation, 9x9 to 41x41.

For each side n (default 9 11 21 31 41) the map is ``envs.random_map(n, n, 0.2, seed=0)``, given as text to
``GridNav-v0`` (``env.kwargs.map``) in the paper's M2 config (``experiments/m2.yaml``: DQN, 128-128 ReLU), trained by
``harness.train`` with ``budget.episodes=null, budget.timesteps=--timesteps`` in this process (after one short
untimed warm-up run). The network's input grows with the map (n*n cells), so does its first layer.

- ``s/1k steps (steady)``: the slope of ``episodes.csv``'s ``wall_seconds`` over its ``timesteps``, from the first
  episode that ends after ``learning_starts`` to the last, times 1000: training as the harness does it (SB3 step,
  gradient step, per-episode greedy rollout and logging), without the start-up and the final writes.
- ``s/1k steps (call)``: the whole ``train()`` call divided by the timesteps done, times 1000.
- ``greedy ms``: one ``EpisodeRecorder.greedy()`` on the trained network (``model.zip``): a batched Q forward pass
  over every free cell, the finiteness check, the argmax and the rollout from S, timed ``--evals`` times
  (median and min-max); ``forward ms`` is the forward pass alone.

A table is printed and a PNG plot written (``--png``, default ``bench/growth.png``).

Usage::

    python bench/growth.py [--sizes 9 11 21 31 41] [--timesteps 2000] [--evals 200] [--png PATH] [--json PATH]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from benchlib import REPO, add_tail, arg_parser, finish, fmt_spread, spread, steady_rate

DENSITY = 0.2
MAP_SEED = 0


def overrides_for(side: int, timesteps: int) -> dict[str, Any]:
    from envs import random_map

    text = random_map(side, side, DENSITY, seed=MAP_SEED).to_text()
    return {"env.id": "GridNav-v0", "env.kwargs.map": text, "budget.episodes": None, "budget.timesteps": timesteps}


def train_once(config_path: Path, side: int, timesteps: int, out: Path) -> dict[str, Any]:
    import harness

    start = time.perf_counter()
    result = harness.train(config_path, out=out, overrides=overrides_for(side, timesteps), progress=False)
    seconds = time.perf_counter() - start
    config = harness.load_config(out / "config.yaml")
    rate = steady_rate(result.episodes["timesteps"].tolist(), result.episodes["wall_seconds"].tolist(),
                       config.dqn.learning_starts)
    steady = 1000.0 / rate if rate else None
    return {"seconds": seconds, "timesteps": result.summary["timesteps"], "episodes": result.summary["episodes"],
            "call_s_per_1k": seconds / result.summary["timesteps"] * 1000.0, "steady_s_per_1k": steady,
            "param_count": result.summary["param_count"]}


def time_greedy(run_dir: Path, evals: int) -> dict[str, Any]:
    """Time the recorder's greedy evaluation of the run's trained network ``evals`` times (milliseconds)."""
    import torch

    from harness.config.loader import load_config
    from harness.core.environment import make_env
    from harness.core.greedy import GreedyEvaluator
    from harness.core.recorder import EpisodeRecorder, FunctionLearner
    from harness.learners.dqn import PaperDQN

    config = load_config(run_dir / "config.yaml")
    env = make_env(config)
    evaluator = GreedyEvaluator(env.unwrapped)
    model = PaperDQN.load(run_dir / "model.zip", device="cpu")
    observations = torch.as_tensor(evaluator.observations)

    def q_table() -> Any:
        with torch.no_grad():
            return model.q_net(observations).numpy()

    recorder = EpisodeRecorder(config, evaluator, FunctionLearner(q_values=q_table, epsilon=lambda: 0.0))
    greedy_ms, forward_ms = [], []
    path = None
    for _ in range(evals):
        start = time.perf_counter()
        path = recorder.greedy()
        greedy_ms.append((time.perf_counter() - start) * 1000.0)
        start = time.perf_counter()
        q_table()
        forward_ms.append((time.perf_counter() - start) * 1000.0)
    env.close()
    return {"greedy_ms": spread(greedy_ms), "forward_ms": spread(forward_ms), "states": len(observations),
            "outcome": path.outcome if path else "diverged", "path_steps": path.steps if path else None}


def measure(args: argparse.Namespace) -> list[dict[str, Any]]:
    import torch

    torch.set_num_threads(1)
    results = []
    with tempfile.TemporaryDirectory(prefix="bench-growth-") as tmp:
        root = Path(tmp)
        train_once(args.config, min(args.sizes), 200, root / "warmup")
        for side in args.sizes:
            runs = [train_once(args.config, side, args.timesteps, root / f"n{side}-r{r}") for r in range(args.repeats)]
            greedy = time_greedy(root / f"n{side}-r0", args.evals)
            record = {"side": side, "grid": f"{side}x{side}", "param_count": runs[0]["param_count"],
                      "timesteps": runs[0]["timesteps"], "episodes": runs[0]["episodes"],
                      "steady_s_per_1k": spread([r["steady_s_per_1k"] for r in runs if r["steady_s_per_1k"]] or
                                                [float("nan")]),
                      "call_s_per_1k": spread([r["call_s_per_1k"] for r in runs]), **greedy}
            results.append(record)
            print(f"  {record['grid']:>6}: {record['steady_s_per_1k']['median']:.2f} s/1k steps (steady), "
                  f"greedy {record['greedy_ms']['median']:.3f} ms", flush=True)
    return results


def format_table(results: list[dict[str, Any]]) -> str:
    header = (f"{'grid':>6}{'states':>8}{'params':>9}{'episodes':>9}{'s/1k steps (steady)':>24}"
              f"{'s/1k steps (call)':>22}{'greedy ms':>24}{'forward ms':>22}{'greedy outcome':>16}")
    lines = [header, "-" * len(header)]
    for r in results:
        lines.append(f"{r['grid']:>6}{r['states']:>8}{r['param_count']:>9,}{r['episodes']:>9}"
                     f"{fmt_spread(r['steady_s_per_1k'], 2):>24}{fmt_spread(r['call_s_per_1k'], 2):>22}"
                     f"{fmt_spread(r['greedy_ms'], 3):>24}{fmt_spread(r['forward_ms'], 3):>22}{r['outcome']:>16}")
    return "\n".join(lines)


def plot(results: list[dict[str, Any]], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    sides = [r["side"] for r in results]
    fig, (left, right) = plt.subplots(1, 2, figsize=(10, 4))
    for key, label in (("steady_s_per_1k", "steady (episodes.csv slope)"), ("call_s_per_1k", "whole train() call")):
        left.plot(sides, [r[key]["median"] for r in results], marker="o", label=label)
    left.set(xlabel="map side n (n x n)", ylabel="seconds per 1k training timesteps", title="DQN training")
    left.legend()
    for key, label in (("greedy_ms", "greedy evaluation"), ("forward_ms", "Q forward pass alone")):
        med = [r[key]["median"] for r in results]
        low = [m - r[key]["min"] for m, r in zip(med, results, strict=True)]
        high = [r[key]["max"] - m for m, r in zip(med, results, strict=True)]
        right.errorbar(sides, med, yerr=[low, high], marker="o", capsize=3, label=label)
    right.set(xlabel="map side n (n x n)", ylabel="milliseconds", title="one greedy evaluation (median, min-max)")
    right.legend()
    for axis in (left, right):
        axis.set_xticks(sides)
        axis.grid(alpha=0.3)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    print(f"wrote {path}")


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    parser = arg_parser(__doc__)
    parser.add_argument("--sizes", type=int, nargs="+", default=[9, 11, 21, 31, 41], help="map sides n")
    parser.add_argument("--timesteps", type=int, default=2000, help="training timesteps per size (default 2000)")
    parser.add_argument("--repeats", type=int, default=1, help="training runs per size (default 1)")
    parser.add_argument("--evals", type=int, default=200, help="greedy evaluations timed per size (default 200)")
    parser.add_argument("--config", type=Path, default=REPO / "experiments" / "m2.yaml",
                        help="experiment config whose env is replaced (default experiments/m2.yaml)")
    parser.add_argument("--png", type=Path, default=REPO / "bench" / "growth.png", help="plot path")
    add_tail(parser)
    args = parser.parse_args(argv)
    if min(args.sizes) < 2 or min(args.timesteps, args.repeats, args.evals) < 1:
        parser.error("--sizes must be >= 2 and --timesteps, --repeats, --evals >= 1")
    args.config = args.config.resolve()
    return args


def main(argv: Sequence[str] | None = None) -> int:
    args = parse_args(argv)
    print(f"growth: random_map(n, n, {DENSITY}, seed={MAP_SEED}) in {args.config.name}, {args.timesteps:,} "
          f"timesteps x {args.repeats} per size, {args.evals} greedy evaluations per size, torch threads 1",
          flush=True)
    results = measure(args)
    print(format_table(results))
    plot(results, args.png)
    config = {"sizes": args.sizes, "timesteps": args.timesteps, "repeats": args.repeats, "evals": args.evals,
              "density": DENSITY, "map_seed": MAP_SEED, "config": str(args.config), "png": str(args.png)}
    return finish(args, argv, "growth", "seconds per 1k timesteps; milliseconds per greedy evaluation", config,
                  results)


if __name__ == "__main__":
    sys.exit(main())
