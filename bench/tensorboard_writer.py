"""Per episode written, the harness's TensorBoard writer against SB3's logger writing the same scalars, beside what
a training episode costs.

The same ``--episodes`` rows (made up, shaped as ``episodes.csv``'s) go to two writers, each in a fresh folder:

* ``harness``: `harness.run.writers.TensorBoardEvents`, as ``harness train`` uses it: one event per episode with
  its `TB_SCALARS` (step: the episode) and one with the SB3/zoo series (step: timesteps), handed to the event
  file writer in batches;
* ``sb3 logger``: ``stable_baselines3.common.logger.configure(folder, ["tensorboard"])``, the values computed
  the same way, then ``record`` for each and ``dump(step)`` once per step index (twice an episode), as SB3's
  own loop dumps its logger; its ``TensorBoardOutputFormat`` writes one event per scalar and flushes the file
  at every dump.

Both end as a run does (the HPARAMS tab, the file closed). Timed: the episodes and the close, wall seconds and
CPU seconds of the process (the event writer's thread included), repeats interleaved. The training episode: a
``harness train`` of ``--config`` (default the paper's M2 setting, the shortest episodes: the worst case for a
per-episode cost) for ``--train-timesteps`` steps; its cost is the mean wall time (``episodes.csv``'s
``wall_seconds``) and CPU time (the process's, at each episode's end) per episode after the first ``--skip``
episodes.

Usage::

    python bench/tensorboard_writer.py [--episodes 2000] [--repeats 3] [--config experiments/m2.yaml]
                                       [--train-timesteps 3000] [--json PATH]
"""

from __future__ import annotations

import random
import sys
import tempfile
import time
from collections import deque
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import torch
from benchlib import add_tail, arg_parser, finish, fmt_spread, md_table, spread

from harness.core.recorder import Row
from harness.run.writers import (
    SB3_WINDOW,
    TB_FINITE_ONLY,
    TB_SCALARS,
    TensorBoardEvents,
    greedy_episode_length,
    hparam_value,
)

#: The run's hyper-parameters in the HPARAMS tab (a typical handful).
HPARAMS = {"dqn.learning_rate": 0.01, "dqn.gamma": 0.9, "dqn.batch_size": 64, "policy.net_arch": [128, 128],
           "dqn.max_grad_norm": None}


def made_up_rows(episodes: int, seed: int = 0) -> list[Row]:
    """``episodes`` rows as the recorder hands them to a writer: M2-like episodes of 1 to 30 steps."""
    draw = random.Random(seed)
    rows, timesteps, epsilon = [], 0, 0.9
    for episode in range(1, episodes + 1):
        steps = draw.randint(1, 30)
        timesteps += steps
        success, greedy = draw.random() < 0.5, draw.random() < 0.5
        rows.append({"episode": episode, "timesteps": timesteps, "steps": steps, "reward": draw.uniform(-3, 1),
                     "success": success, "collision": not success, "turns": draw.randint(0, 8), "epsilon": epsilon,
                     "greedy_success": greedy, "greedy_steps": 20 if greedy else draw.randint(1, 20),
                     "greedy_turns": draw.randint(0, 8), "greedy_outcome": "goal" if greedy else "loop",
                     "wall_seconds": episode * 0.01})
        epsilon *= 0.99
    return rows


def summary_of(rows: Sequence[Row]) -> dict[str, Any]:
    """What `TensorBoardEvents.close` reads of a run's summary."""
    return {"convergence_episode": None, "final_greedy": {"success": bool(rows[-1]["greedy_success"])},
            "max_steps": max(row["steps"] for row in rows), "episodes": len(rows)}


class Sb3LoggerEvents:
    """The values `TensorBoardEvents.episode` writes, written through SB3's logger with its tensorboard format."""

    def __init__(self, log_dir: Path, time_limit: int | None = 50) -> None:
        from stable_baselines3.common.logger import configure

        self.logger = configure(str(log_dir), ["tensorboard"])
        self.time_limit = time_limit
        self._windows: dict[str, deque[float]] = {key: deque(maxlen=SB3_WINDOW) for key in ("len", "rew", "succ")}
        self._started = time.monotonic()

    def _record(self, values: dict[str, Any], step: int) -> None:
        for tag, value in values.items():
            number = float(value)
            if tag in TB_FINITE_ONLY and number != number:
                continue
            self.logger.record(tag, number)
        self.logger.dump(step=step)

    def episode(self, row: Row, stats: dict[str, float]) -> None:
        for window, key in zip(self._windows.values(), ("steps", "reward", "success"), strict=True):
            window.append(float(row[key]))
        self._record({tag: row[key] for tag, key in TB_SCALARS}, row["episode"])
        lengths, rewards, successes = (sum(w) / len(w) for w in self._windows.values())
        elapsed = max(time.monotonic() - self._started, 1e-9)
        self._record({"rollout/ep_len_mean": lengths, "rollout/ep_rew_mean": rewards,
                      "rollout/success_rate": successes, "rollout/exploration_rate": row["epsilon"],
                      "time/fps": int(row["timesteps"] / elapsed), "time/episodes": row["episode"], **stats,
                      "eval/success_rate": float(row["greedy_success"]),
                      "eval/mean_ep_length": greedy_episode_length(row, self.time_limit, True)}, row["timesteps"])

    def close(self, rows: Sequence[Row], summary: dict[str, Any]) -> None:
        from stable_baselines3.common.logger import HParam

        metrics = {"hparam/final_greedy_success": float(summary["final_greedy"]["success"]),
                   "hparam/max_steps": float(summary["max_steps"])}
        self.logger.record("hparams", HParam({k: hparam_value(v) for k, v in HPARAMS.items()}, metrics))
        self.logger.dump(step=summary["episodes"])
        self.logger.close()


WRITERS: dict[str, Callable[[Path], Any]] = {
    "harness": lambda folder: TensorBoardEvents(folder, HPARAMS, time_limit=50),
    "sb3 logger": Sb3LoggerEvents,
}


def time_writer(name: str, rows: Sequence[Row]) -> dict[str, float]:
    """Write ``rows`` with the writer ``name`` into a fresh folder; wall and CPU seconds, and the events' bytes."""
    stats = {"train/loss": 0.01, "train/learning_rate": 0.01}
    summary = summary_of(rows)
    with tempfile.TemporaryDirectory(prefix="bench-tb-") as folder:
        writer = WRITERS[name](Path(folder))
        wall, cpu = time.perf_counter(), time.process_time()
        for row in rows:
            writer.episode(row, stats)
        writer.close(rows, summary)
        wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
        size = sum(p.stat().st_size for p in Path(folder).rglob("events.out.tfevents.*"))
    return {"wall": wall, "cpu": cpu, "bytes": size}


def training_episode_seconds(config: str, timesteps: int, skip: int) -> dict[str, float]:
    """Mean wall and CPU seconds and steps of a training episode of ``config`` after its first ``skip`` episodes
    (the CPU seconds of the process, read at each episode's end)."""
    import harness

    cpu: list[float] = []
    with tempfile.TemporaryDirectory(prefix="bench-tb-train-") as out:
        result = harness.train(config, out=Path(out) / "run", progress=False,
                               on_episode=lambda row: cpu.append(time.process_time()),
                               overrides={"budget.episodes": None, "budget.timesteps": timesteps})
    frame = result.episodes.iloc[skip:]
    episodes = len(frame) - 1
    return {"seconds": float((frame.wall_seconds.iloc[-1] - frame.wall_seconds.iloc[0]) / episodes),
            "cpu_seconds": (cpu[-1] - cpu[skip]) / episodes,
            "steps": float((frame.timesteps.iloc[-1] - frame.timesteps.iloc[0]) / episodes), "episodes": episodes}


def table(results: dict[str, Any]) -> str:
    """The Markdown table of the results (also `bench/run_all.py`'s section)."""
    train = results["training_episode"]
    rows = []
    for name, data in results["writers"].items():
        rows.append([name, fmt_spread(data["wall_us"], 1), fmt_spread(data["cpu_us"], 1),
                     f"{data['wall_us']['median'] / 1e4 / train['seconds']:.2f}%",
                     f"{data['cpu_us']['median'] / 1e4 / train['cpu_seconds']:.2f}%",
                     f"{data['bytes'] / results['episodes']:.0f}"])
    return "\n".join(md_table(["writer", "us / episode, wall", "us / episode, CPU", "of a training episode, wall",
                               "of a training episode, CPU", "event bytes / episode"], rows))


def main(argv: Sequence[str] | None = None) -> int:
    parser = arg_parser(__doc__)
    parser.add_argument("--episodes", type=int, default=2000, help="episodes written per writer and repeat")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--config", default="experiments/m2.yaml", help="the training run to compare with")
    parser.add_argument("--train-timesteps", type=int, default=3000)
    parser.add_argument("--skip", type=int, default=20, help="training episodes left out at the start")
    add_tail(parser)
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    rows = made_up_rows(args.episodes)
    times: dict[str, list[dict[str, float]]] = {name: [] for name in WRITERS}
    time_writer("harness", rows[:50])  # imports and first-use costs out of the figures
    time_writer("sb3 logger", rows[:50])
    for _ in range(args.repeats):
        for name in WRITERS:
            times[name].append(time_writer(name, rows))
    train = training_episode_seconds(args.config, args.train_timesteps, args.skip)
    results = {"episodes": args.episodes, "training_episode": train, "writers": {
        name: {"wall_us": spread([t["wall"] / args.episodes * 1e6 for t in runs]),
               "cpu_us": spread([t["cpu"] / args.episodes * 1e6 for t in runs]), "bytes": runs[-1]["bytes"]}
        for name, runs in times.items()}}
    print(f"training episode of {args.config}: {train['seconds'] * 1e3:.2f} ms wall, {train['cpu_seconds'] * 1e3:.2f}"
          f" ms CPU ({train['steps']:.1f} steps, mean of {train['episodes']} episodes)")
    print(table(results))
    config = {"episodes": args.episodes, "repeats": args.repeats, "config": args.config,
              "train_timesteps": args.train_timesteps, "skip": args.skip}
    return finish(args, argv, "tensorboard_writer", "microseconds per episode", config, results)


if __name__ == "__main__":
    sys.exit(main())
