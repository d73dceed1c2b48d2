"""What a run records: one row per training episode, the greedy rollout after it, TensorBoard scalars, and the
run's summary. Every algorithm reports its episodes here, so the metrics are computed one way for all."""

from __future__ import annotations

import csv
import json
import os
import platform
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from tensorboard.compat.proto.summary_pb2 import Summary

from harness.config import ExperimentConfig
from harness.greedy import GreedyEvaluator, GreedyPath
from harness.metrics import ConvergenceWatch, convergence_summary, max_steps, min_steps

#: Columns of ``episodes.csv``; ``wall_seconds`` is the only time column (excluded from determinism checks).
EPISODE_COLUMNS = (
    "episode", "timesteps", "steps", "reward", "success", "collision", "turns", "epsilon",
    "greedy_success", "greedy_steps", "greedy_turns", "greedy_outcome", "wall_seconds",
)

#: TensorBoard tag of each per-episode scalar, and its ``episodes.csv`` column.
TB_SCALARS = (("episode/length", "steps"), ("episode/reward", "reward"), ("episode/success", "success"),
              ("episode/turns", "turns"), ("episode/epsilon", "epsilon"), ("greedy/success", "greedy_success"),
              ("greedy/length", "greedy_steps"), ("greedy/turns", "greedy_turns"))

#: Episodes whose TensorBoard events are buffered before they are written (TensorBoard shows them in batches).
TB_BATCH_EPISODES = 50

#: (states, 4) Q-values of every state in `GreedyEvaluator.states` order.
QTable = Callable[[], np.ndarray]


@dataclass
class EpisodeRecorder:
    """Collects training episodes and judges each by the greedy rollout that follows it.

    Attributes:
        config: the run's config.
        evaluator: greedy rollouts on the run's map.
        q_table: current Q-values of every free cell (set by the algorithm before training).
        epsilon: current exploration rate (set by the algorithm).
        mask_blocked: greedy choice ignores moves into sensed obstacles (action masking).
        on_episode: called with every ``episodes.csv`` row as it is recorded (``harness tune`` prunes from it;
            an exception it raises ends the run).
    """

    config: ExperimentConfig
    evaluator: GreedyEvaluator
    writer: Any = None
    progress: Any = None
    on_episode: Callable[[dict[str, Any]], None] | None = None
    q_table: QTable | None = None
    epsilon: Callable[[], float] = lambda: float("nan")
    mask_blocked: bool = False
    rows: list[dict[str, Any]] = field(default_factory=list)
    diverged: bool = False
    last_greedy: GreedyPath | None = None
    _started: float = field(default_factory=time.perf_counter)
    _tb_pending: list[tuple[Summary, int]] = field(default_factory=list)
    _watch: ConvergenceWatch | None = None  # early stop's convergence test, made on the first episode

    @property
    def episodes(self) -> int:
        return len(self.rows)

    @property
    def converged(self) -> bool:
        return self._watch is not None and self._watch.converged

    def greedy(self) -> GreedyPath | None:
        """The greedy rollout of the current Q-values; None (and `diverged` set) if they are not finite."""
        assert self.q_table is not None, "the algorithm must set q_table before training"
        q = self.q_table()
        if not np.all(np.isfinite(q)):
            self.diverged = True
            return None
        if self.mask_blocked:
            q = np.where(self.evaluator.blocked, -np.inf, q)
        return self.evaluator.rollout(q.argmax(axis=1))

    def end_episode(self, *, timesteps: int, steps: int, reward: float, success: bool, collision: bool,
                    turns: int) -> bool:
        """Record one finished training episode; return True when training should stop."""
        greedy = self.greedy()
        self.last_greedy = greedy or self.last_greedy
        ok = bool(greedy and greedy.success)
        row = {
            "episode": self.episodes + 1, "timesteps": timesteps, "steps": steps, "reward": reward,
            "success": bool(success), "collision": bool(collision), "turns": turns, "epsilon": self.epsilon(),
            "greedy_success": ok, "greedy_steps": greedy.steps if greedy else -1,
            "greedy_turns": greedy.turns if greedy else -1, "greedy_outcome": greedy.outcome if greedy else "diverged",
            "wall_seconds": round(time.perf_counter() - self._started, 4),
        }
        self.rows.append(row)
        if self.config.early_stop:  # the config refuses early stop on a definition decided at the end
            self._watch = self._watch or ConvergenceWatch(self.config.convergence)
            self._watch.update(row)
        self._log(row)
        if self.on_episode is not None:
            self.on_episode(row)
        return self.should_stop(timesteps)

    def should_stop(self, timesteps: int) -> bool:
        budget = self.config.budget
        return (
            self.diverged
            or (budget.episodes is not None and self.episodes >= budget.episodes)
            or (budget.timesteps is not None and timesteps >= budget.timesteps)
            or (self.config.early_stop and self.converged)
        )

    def _log(self, row: dict[str, Any]) -> None:
        if self.writer is not None:
            # One event per episode, handed to the writer in batches: its background thread, woken for every
            # event, cost 8% of training on M2's ten-step episodes.
            values = [Summary.Value(tag=tag, simple_value=float(row[key])) for tag, key in TB_SCALARS]
            self._tb_pending.append((Summary(value=values), row["episode"]))
            if len(self._tb_pending) >= TB_BATCH_EPISODES:
                self.flush_tensorboard()
        if self.progress is not None:
            self.progress.update(1)
            self.progress.set_postfix(eps=f"{row['epsilon']:.3f}", greedy="ok" if row["greedy_success"] else "-")

    def flush_tensorboard(self) -> None:
        """Hand the buffered per-episode events to the TensorBoard writer."""
        for summary, step in self._tb_pending:
            self.writer.file_writer.add_summary(summary, step)
        self._tb_pending.clear()

    # --- results -----------------------------------------------------------------------------------------

    def summary(self, optimal: dict[str, int], param_count: int, timesteps: int) -> dict[str, Any]:
        """The run's ``summary.json`` content (see the README for each key's definition)."""
        steps = [r["steps"] for r in self.rows]
        wall = time.perf_counter() - self._started
        greedy = self.last_greedy
        convergence = convergence_summary(self.rows, self.config.convergence)
        conv = convergence["episodes"][convergence["definition"]]
        return {
            "name": self.config.name,
            "seed": self.config.seed,
            "algo": self.config.algo,
            "env_id": self.config.env.id,
            "convergence_definition": convergence["definition"],
            "convergence_episode": conv,
            "convergence_wall_seconds": self.rows[conv - 1]["wall_seconds"] if conv else None,
            "convergence": convergence,
            "max_steps": max_steps(steps),
            "min_steps": min_steps(steps, [r["success"] for r in self.rows]),
            "episodes": self.episodes,
            "timesteps": timesteps,
            "success_rate": float(np.mean([r["success"] for r in self.rows])) if self.rows else 0.0,
            "final_greedy": {
                "success": bool(greedy and greedy.success),
                "path_length": greedy.steps if greedy else None,
                "turns": greedy.turns if greedy else None,
                "path": [list(c) for c in greedy.path] if greedy else None,
            },
            "optimal": optimal,
            "param_count": param_count,
            "wall_seconds": round(wall, 3),
            "fps": round(timesteps / wall, 1) if wall > 0 else None,
            "diverged": self.diverged,
            "versions": versions(),
        }

    def write(self, run_dir: Path, summary: dict[str, Any]) -> None:
        """Write ``episodes.csv`` and ``summary.json`` into ``run_dir`` (each via a temporary file)."""
        _atomic_write(run_dir / "episodes.csv", _csv_text(self.rows))
        _atomic_write(run_dir / "summary.json", json.dumps(summary, indent=2) + "\n")


def versions() -> dict[str, str]:
    """Versions of the pieces that decide a run's numbers."""
    import gymnasium
    import stable_baselines3
    import torch

    return {"python": platform.python_version(), "torch": torch.__version__,
            "stable_baselines3": stable_baselines3.__version__, "gymnasium": gymnasium.__version__,
            "numpy": np.__version__, "platform": sys.platform}


def _csv_text(rows: list[dict[str, Any]]) -> str:
    import io

    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=EPISODE_COLUMNS, lineterminator="\n")
    writer.writeheader()
    writer.writerows(rows)
    return buffer.getvalue()


def _atomic_write(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text, encoding="utf-8")
    os.replace(tmp, path)
