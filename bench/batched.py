"""Throughput of the batched engine against the SB3 engine: run-steps per second per core.

Each variant trains runs of ``--config`` (default ``experiments/m1.yaml``, the paper's literal M1 setting) for
``--timesteps`` environment steps each (``budget.timesteps``, no episode budget: a run stops at the end of the
episode that reaches it), in a fresh Python process with ``torch.set_num_threads(1)``:

- ``sb3``: ``--sb3-runs`` runs one after the other with ``harness.train`` (the SB3 engine, as a sweep worker
  trains them);
- ``batched B``: B runs (seeds 0 .. B-1) in one batch, `harness.engines.trainer.train_batched`, for each B of
  ``--batch-sizes`` (default 1, 5, 25, 100).

A run-step is one environment step of one run with its TD update. Rates are steady-state: run-steps done in a
window that leaves out start-up and the final writes (SB3 engine: from each run's first episode end past
``learning_starts`` to its last; batched: from the step at which every run of the batch is past
``learning_starts`` to the first run's end), divided by the process's CPU seconds (``time.process_time``) in that
window, i.e. per core (the process computes on one thread); the wall-clock rate is beside it (on a shared
machine the CPU rate is the one to compare). ``env share``: the fraction of the batched
process's training time spent inside ``env.step`` (the environment stepping that is not batched). Peak memory:
the child process's peak resident set (``ru_maxrss``), MiB. Speed-up: batched rate / sb3 rate.

Usage::

    python bench/batched.py [--timesteps 1000] [--batch-sizes 1 5 25 100] [--sb3-runs 6] [--json PATH]
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from typing import Any

from benchlib import REPO, add_tail, arg_parser, finish, md_table, python_command, timed_run

CHILD = r"""
import json, resource, sys, tempfile, time
from pathlib import Path
import torch
torch.set_num_threads(1)
sys.path.insert(0, {repo!r})
from harness.config.loader import load_config
from harness.engines.run_state import open_run
from harness.engines.trainer import BatchTrainer
from harness.run.train import train
variant, runs, steps, config = {variant!r}, {runs}, {steps}, {config!r}
base = load_config(config, {{"budget.episodes": None, "budget.timesteps": steps}})
starts = base.dqn.learning_starts
tmp = Path(tempfile.mkdtemp())
clock = lambda: (time.process_time(), time.perf_counter())
env_seconds = [0.0]
if variant == "sb3":
    marks = []
    for s in range(runs):
        rows = []
        train(base, seed=s, out=tmp / f"s{{s}}", progress=False,
              on_episode=lambda row: rows.append((row["timesteps"], *clock())))
        steady = [r for r in rows if r[0] > starts]
        marks.append((steady[-1][0] - steady[0][0], steady[-1][1] - steady[0][1], steady[-1][2] - steady[0][2]))
    done, cpu, wall = (sum(m[i] for m in marks) for i in range(3))
else:
    trainer = BatchTrainer()
    states = [open_run(base.with_seed(s), tmp / f"b{{s}}") for s in range(runs)]
    for state in states:
        step = state.env.step
        def timed_step(action, step=step):
            t = time.perf_counter(); out = step(action); env_seconds[0] += time.perf_counter() - t; return out
        state.env.step = timed_step
        trainer.add(state)
    begin = None
    while len(trainer) == runs:  # the steady window: every run past learning_starts, none finished yet
        if begin is None and min(s.timesteps for s in states) > starts:
            begin, first, env_seconds[0] = clock(), sum(s.timesteps for s in states), 0.0
        left = trainer.step()
        assert not any(s.error for s in left), [s.error for s in left]
    end = clock()
    done = sum(s.timesteps for s in states) - first
    cpu, wall = end[0] - begin[0], end[1] - begin[1]
print(json.dumps({{"run_steps": done, "cpu_seconds": cpu, "wall_seconds": wall, "env_seconds": env_seconds[0],
                  "peak_rss_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}}))
"""


def measure(variant: str, runs: int, steps: int, config: str, timeout: float) -> dict[str, Any]:
    """One child process's figures (see the module docstring)."""
    code = CHILD.format(repo=str(REPO), variant=variant, runs=runs, steps=steps, config=config)
    _, proc = timed_run(python_command("-c", code), timeout=timeout)
    data = json.loads(proc.stdout.strip().splitlines()[-1])
    data["rate_cpu"] = data["run_steps"] / data["cpu_seconds"]
    data["rate_wall"] = data["run_steps"] / data["wall_seconds"]
    data["env_share"] = data["env_seconds"] / data["wall_seconds"] if variant == "batched" else None
    return {"variant": variant, "runs": runs, **data}


def parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    parser = arg_parser(__doc__)
    parser.add_argument("--config", default="experiments/m1.yaml")
    parser.add_argument("--timesteps", type=int, default=1000, help="environment steps per run")
    parser.add_argument("--batch-sizes", type=int, nargs="+", default=[1, 5, 25, 100])
    # six: one 1,000-step run's rate varied from 212 to 293 run-steps/s over three invocations (2026-12-15)
    parser.add_argument("--sb3-runs", type=int, default=6, help="runs the SB3 engine trains one after the other")
    add_tail(parser, timeout=(1800.0, "one variant"))
    return parser.parse_args(argv)


def table(results: list[dict[str, Any]]) -> str:
    """The figures as a Markdown table."""
    sb3 = next(r for r in results if r["variant"] == "sb3")["rate_cpu"]
    rows = [[r["variant"] if r["variant"] == "sb3" else f"batched B={r['runs']}", str(r["runs"]),
             f"{r['run_steps']:,}", f"{r['rate_cpu']:,.0f}", f"{r['rate_wall']:,.0f}", f"{r['rate_cpu'] / sb3:.1f}x",
             "-" if r["env_share"] is None else f"{r['env_share']:.0%}", f"{r['peak_rss_mib']:,.0f}"]
            for r in results]
    return "\n".join(md_table(["engine", "runs", "run-steps", "run-steps/s per core (CPU)", "run-steps/s (wall)",
                     "vs sb3 per core", "env share", "peak RSS MiB"], rows))


def main(argv: Sequence[str] | None = None) -> int:
    args = parse_args(argv)
    results = [measure("sb3", args.sb3_runs, args.timesteps, args.config, args.timeout)]
    print(f"sb3: {results[0]['rate_cpu']:,.0f} run-steps/s per core", flush=True)
    for b in args.batch_sizes:
        results.append(measure("batched", b, args.timesteps, args.config, args.timeout))
        print(f"batched B={b}: {results[-1]['rate_cpu']:,.0f} run-steps/s per core", flush=True)
    print(table(results))
    config = {"config": args.config, "timesteps": args.timesteps, "batch_sizes": args.batch_sizes,
              "sb3_runs": args.sb3_runs}
    return finish(args, argv, "batched", "run-steps/s per core", config, results)


if __name__ == "__main__":
    sys.exit(main())
