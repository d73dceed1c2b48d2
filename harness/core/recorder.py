"""What a run records: one row per training episode and the greedy rollout after it, handed to one writer per
output (`harness.run.writers`), and the run's summary as a pure function of its rows.

Every algorithm reports its episodes here, so the metrics are computed one way for all. An algorithm talks to
the recorder through a `Learner`, given when the recorder is built.
"""

from __future__ import annotations

import platform
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import pandas as pd

from harness.config.schema import ExperimentConfig
from harness.core.greedy import GreedyEvaluator, GreedyPath
from harness.core.metrics import ConvergenceWatch, convergence_summary, max_steps, min_steps
from harness.core.policy_rollout import Policy, PolicyRollout

#: Columns of ``episodes.csv``; ``wall_seconds`` is the only time column (excluded from determinism checks).
EPISODE_COLUMNS = (
    "episode", "timesteps", "steps", "reward", "success", "collision", "turns", "epsilon",
    "greedy_success", "greedy_steps", "greedy_turns", "greedy_outcome", "wall_seconds",
)

#: One ``episodes.csv`` row, by column name.
Row = dict[str, Any]


class Learner(Protocol):
    """What the recorder reads from an algorithm while it trains."""

    def greedy_actions(self) -> np.ndarray | Policy | None:
        """The greedy (deterministic) action of every state, in `GreedyEvaluator.states` order: the argmax of the
        Q-values for a value-based learner, the policy's deterministic action for a policy-gradient one (on a
        continuous world, the deterministic policy itself, which a `PolicyRollout` rolls out); None when
        the learner's values or weights are no longer finite (the run diverged)."""
        ...

    def epsilon(self) -> float:
        """The exploration rate of the episode that just ended."""
        ...

    def train_stats(self) -> dict[str, float]:
        """Training scalars under SB3's names (``train/loss``, ``train/learning_rate``); those not known yet
        (before the first update) are left out."""
        ...


def argmax_actions(q: np.ndarray, blocked: np.ndarray | None = None,
                   tie_keys: np.ndarray | None = None) -> np.ndarray | None:
    """The greedy action of every row of Q-values ``q`` (states, 4), among the moves not ``blocked`` (action
    masking) when given; None when ``q`` is not finite.

    Ties go to the first of the tied moves, or, with ``tie_keys`` (an array of q's shape), to the tied move of
    the largest key: keys drawn uniformly at random once give each state's ties a uniformly random winner that
    stays the same from one evaluation to the next, so the greedy policy of a table is a function of the table
    and the keys (`harness.learners.qlearning.tie_keys`).
    """
    if not np.all(np.isfinite(q)):
        return None
    values = q if blocked is None else np.where(blocked, -np.inf, q)
    if tie_keys is None:
        return values.argmax(axis=1)
    tied = values == values.max(axis=1, keepdims=True)
    return np.where(tied, tie_keys, -1.0).argmax(axis=1)


@dataclass(frozen=True)
class FunctionLearner:
    """A `Learner` of Q-values given by functions (Q-learning and the tests build theirs this way); with
    ``blocked`` (`GreedyEvaluator.blocked`), the greedy choice is among the moves into free cells; with
    ``tie_keys``, ties between equal Q-values go to the move of the largest key (`argmax_actions`)."""

    q_values: Callable[[], np.ndarray]
    epsilon: Callable[[], float]
    train_stats: Callable[[], dict[str, float]] = dict
    blocked: np.ndarray | None = None
    tie_keys: np.ndarray | None = None

    def greedy_actions(self) -> np.ndarray | None:
        return argmax_actions(self.q_values(), self.blocked, self.tie_keys)


class EpisodeWriter(Protocol):
    """One output of a run (a file, a progress display): sees every row as it is recorded, then the end."""

    def resume(self, rows: Sequence[Row]) -> None:
        """The run continues from a checkpoint after ``rows``, recorded by an earlier process."""
        ...

    def episode(self, row: Row, stats: dict[str, float]) -> None:
        """A finished episode's row and the learner's training scalars at its end."""
        ...

    def flush(self) -> None:
        """Write what is buffered of the episodes so far to disk: the run is about to write a checkpoint, after
        which it may be killed and continued from it."""
        ...

    def close(self, rows: Sequence[Row], summary: dict[str, Any]) -> None:
        """The run is over: every row and the run's summary."""
        ...


@dataclass
class EpisodeRecorder:
    """Collects training episodes and judges each by the greedy rollout that follows it.

    Attributes:
        config: the run's config.
        evaluator: greedy rollouts on the run's map.
        learner: the algorithm's greedy actions, epsilon and training scalars.
        writers: the run's outputs, each handed every row as it is recorded (`harness.run.writers`).
        on_episode: called with every ``episodes.csv`` row as it is recorded (``harness tune`` prunes from it;
            an exception it raises ends the run).
        save_checkpoint: writes a checkpoint of the run from the recorder and the learner's state (`checkpoint`);
            None: the run takes none.
        resumed_state: the learner's state from the checkpoint the run continues from (`resume`), which its
            runner restores before training; None for a run from the start.
        start_from: a finished run's model file (``model.zip``, ``qtable.npy``) whose weights the runner loads
            before training (``harness train --from``); None: the learner's own initial weights.
        timesteps_run: the environment steps the learner took in training, those of episodes unfinished at the
            end included (SB3's ``num_timesteps``), which its runner sets when training ends; None: those of the
            recorded episodes. The summary's ``timesteps``.
        checkpointed_timesteps: the environment steps at the last checkpoint (or the start).
    """

    config: ExperimentConfig
    evaluator: GreedyEvaluator | PolicyRollout
    learner: Learner
    writers: Sequence[EpisodeWriter] = ()
    on_episode: Callable[[Row], None] | None = None
    rows: list[Row] = field(default_factory=list)
    diverged: bool = False
    last_greedy: GreedyPath | None = None
    _started: float = field(default_factory=time.perf_counter)
    _watch: ConvergenceWatch | None = None  # early stop's convergence test, made on the first episode
    save_checkpoint: Callable[[EpisodeRecorder, dict[str, Any]], None] | None = None
    resumed_state: dict[str, Any] | None = None
    start_from: Path | None = None
    _checkpointed_at: int = 0  # episodes recorded at the last checkpoint
    timesteps_run: int | None = None
    checkpointed_timesteps: int = 0

    def resume(self, rows: Sequence[Row], last_greedy: GreedyPath | None, wall_seconds: float,
               learner_state: dict[str, Any], timesteps: int | None = None) -> None:
        """Continue a run from a checkpoint: its rows, last greedy rollout, training time (seconds), the
        learner's state (`resumed_state`) and the environment steps at the checkpoint (default: the rows')."""
        self.rows = list(rows)
        self.checkpointed_timesteps = self.timesteps if timesteps is None else timesteps
        self.last_greedy = last_greedy
        self._started = time.perf_counter() - wall_seconds
        self._checkpointed_at = len(self.rows)
        self.resumed_state = learner_state
        if self.config.early_stop:
            self._watch = ConvergenceWatch(self.config.convergence)
            for row in self.rows:
                self._watch.update(row)

    @property
    def wall_seconds(self) -> float:
        """Training time so far, seconds (a continued run's includes the time before its checkpoint)."""
        return time.perf_counter() - self._started

    def checkpoint_due(self, timesteps: int | None = None) -> bool:
        """Whether ``checkpoint_every`` episodes were recorded, or ``checkpoint_every_timesteps`` environment
        steps taken, since the last checkpoint (or the start): whichever comes first. ``timesteps``: the steps
        taken so far (default: those of the recorded episodes)."""
        if self.save_checkpoint is None:
            return False
        episodes, steps = self.config.checkpoint_every, self.config.checkpoint_every_timesteps
        taken = (self.timesteps if timesteps is None else timesteps) - self.checkpointed_timesteps
        return (episodes is not None and self.episodes - self._checkpointed_at >= episodes) or \
            (steps is not None and taken >= steps)

    def checkpoint(self, learner_state: dict[str, Any], timesteps: int | None = None) -> None:
        """Write a checkpoint now, after ``timesteps`` environment steps (default: the recorded episodes'): the
        learner's runner calls it between two updates when `checkpoint_due`."""
        assert self.save_checkpoint is not None
        self.checkpointed_timesteps = self.timesteps if timesteps is None else timesteps
        self.save_checkpoint(self, learner_state)
        self._checkpointed_at = self.episodes

    @property
    def episodes(self) -> int:
        return len(self.rows)

    @property
    def timesteps(self) -> int:
        """Environment steps of the recorded episodes."""
        return int(self.rows[-1]["timesteps"]) if self.rows else 0

    @property
    def converged(self) -> bool:
        return self._watch is not None and self._watch.converged

    def greedy(self) -> GreedyPath | None:
        """The greedy rollout of the learner's current policy; None (and `diverged` set) if it is not finite."""
        actions = self.learner.greedy_actions()
        if actions is None:
            self.diverged = True
            return None
        return self.evaluator.rollout(actions)

    def end_episode(self, *, timesteps: int, steps: int, reward: float, success: bool, collision: bool,
                    turns: int) -> bool:
        """Record one finished training episode; return True when training should stop."""
        greedy = self.greedy()
        self.last_greedy = greedy or self.last_greedy
        ok = bool(greedy and greedy.success)
        row = {
            "episode": self.episodes + 1, "timesteps": timesteps, "steps": steps, "reward": reward,
            "success": bool(success), "collision": bool(collision), "turns": turns,
            "epsilon": self.learner.epsilon(),
            "greedy_success": ok, "greedy_steps": greedy.steps if greedy else -1,
            "greedy_turns": greedy.turns if greedy else -1, "greedy_outcome": greedy.outcome if greedy else "diverged",
            "wall_seconds": round(time.perf_counter() - self._started, 4),
        }
        self.rows.append(row)
        if self.config.early_stop:  # the config refuses early stop on a definition decided at the end
            self._watch = self._watch or ConvergenceWatch(self.config.convergence)
            self._watch.update(row)
        stats = self.learner.train_stats()
        for writer in self.writers:
            writer.episode(row, stats)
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

    # --- results -----------------------------------------------------------------------------------------

    def summary(self, optimal: dict[str, int], param_count: int) -> dict[str, Any]:
        """The run's ``summary.json`` content (see `run_summary`)."""
        return run_summary(self.rows, self.config, final_greedy=self.last_greedy, optimal=optimal,
                           param_count=param_count, wall_seconds=self.wall_seconds,
                           diverged=self.diverged, timesteps=self.timesteps_run)

    def close(self, summary: dict[str, Any]) -> None:
        """Hand the rows and the summary to every writer (each writes its file)."""
        for writer in self.writers:
            writer.close(self.rows, summary)

    def frame(self) -> pd.DataFrame:
        """The rows as ``episodes.csv`` holds them."""
        return episodes_frame(self.rows)


def episodes_frame(rows: Sequence[Row]) -> pd.DataFrame:
    """Rows as a DataFrame with the ``episodes.csv`` columns and dtypes (what ``pandas.read_csv`` gives)."""
    return pd.DataFrame(list(rows), columns=list(EPISODE_COLUMNS))


def run_summary(rows: Sequence[Row], config: ExperimentConfig, *, final_greedy: GreedyPath | None,
                optimal: dict[str, int], param_count: int, wall_seconds: float, diverged: bool,
                timesteps: int | None = None) -> dict[str, Any]:
    """The run's ``summary.json`` content from its rows (see the README for each key's definition).

    ``final_greedy`` is the last finite greedy rollout, ``wall_seconds`` the run's training time in seconds,
    ``timesteps`` the environment steps taken in training (SB3's ``num_timesteps``; default: the recorded
    episodes', which leave out an episode unfinished at the end).
    """
    steps = [r["steps"] for r in rows]
    if timesteps is None:
        timesteps = int(rows[-1]["timesteps"]) if rows else 0
    convergence = convergence_summary(rows, config.convergence)
    conv = convergence["episodes"][convergence["definition"]]
    return {
        "name": config.name,
        "seed": config.seed,
        "algo": config.algo,
        "env_id": config.env.id,
        "convergence_definition": convergence["definition"],
        "convergence_episode": conv,
        "convergence_timesteps": int(rows[conv - 1]["timesteps"]) if conv else None,
        "convergence_wall_seconds": rows[conv - 1]["wall_seconds"] if conv else None,
        "convergence": convergence,
        "max_steps": max_steps(steps),
        "min_steps": min_steps(steps, [r["success"] for r in rows]),
        "episodes": len(rows),
        "timesteps": timesteps,
        "success_rate": float(np.mean([r["success"] for r in rows])) if rows else 0.0,
        "final_greedy": {
            "success": bool(final_greedy and final_greedy.success),
            # In cells on a continuous world (`harness.core.policy_rollout.RolloutPath`), in steps on a grid.
            "path_length": getattr(final_greedy, "path_length", final_greedy.steps) if final_greedy else None,
            "turns": final_greedy.turns if final_greedy else None,
            "path": [list(c) for c in final_greedy.path] if final_greedy else None,
        },
        "optimal": optimal,
        "param_count": param_count,
        "wall_seconds": round(wall_seconds, 3),
        "fps": round(timesteps / wall_seconds, 1) if wall_seconds > 0 else None,
        "diverged": diverged,
        "versions": versions(),
    }


def versions() -> dict[str, str]:
    """Versions of the pieces that decide a run's numbers, and the CPU: ``cpu`` its model name (`cpu_model`) and
    ``torch_cpu_capability`` the vector instructions torch's kernels use on it (``DEFAULT``, ``AVX2``,
    ``AVX512``...; ``torch.backends.cpu.get_cpu_capability``). Which float32 kernels run, and so how a matrix
    product rounds in its last bits, depends on both (the two engines' runs are the same bit for bit on some
    CPUs, in distribution on all)."""
    import gymnasium
    import stable_baselines3
    import torch

    return {"python": platform.python_version(), "torch": torch.__version__,
            "stable_baselines3": stable_baselines3.__version__, "gymnasium": gymnasium.__version__,
            "numpy": np.__version__, "platform": sys.platform, "cpu": cpu_model(),
            "torch_cpu_capability": torch.backends.cpu.get_cpu_capability()}


def cpu_model(cpuinfo: Path = Path("/proc/cpuinfo")) -> str:
    """The CPU's model name: the first ``model name`` of ``cpuinfo`` (Linux, as ``lscpu`` prints it, e.g. "AMD
    EPYC" or "Intel(R) Xeon(R) CPU @ 2.20GHz"), else ``platform.processor()``, else the architecture."""
    try:
        with cpuinfo.open(encoding="utf-8", errors="replace") as lines:
            for line in lines:
                key, sep, value = line.partition(":")
                if sep and key.strip() == "model name" and value.strip():
                    return value.strip()
    except OSError:
        pass
    return platform.processor() or platform.machine() or "unknown"
