"""Periodic evaluation during training (``eval_callback:``, `harness.config.knobs.EvalCallbackConfig`) by SB3's own
``EvalCallback`` (sb3-contrib's ``MaskableEvalCallback`` for MaskablePPO, which evaluates with the action masks),
for the paper's DQN and every SB3 learner that has a point between two updates; and SB3's console (``verbose``).

SB3 writes what it always writes, into the run folder: ``evaluations.npz`` (``timesteps``, ``results``,
``ep_lengths`` and ``successes``, one row per evaluation, as ``EvalCallback(log_path=...)`` writes it) and
``best_model.zip`` (the model of the best mean reward so far, which the library's ``load`` reads). The evaluation
environment is the run's environment without reward shaping (its rewards are the paper's), in SB3's ``Monitor``,
seeded with the run's seed as rl-zoo seeds its evaluation environments. Each evaluation is handed to the run's
writers that take it (`EvaluationWriter`: the TensorBoard events, ``eval/mean_reward``, ``eval/mean_ep_length``,
``eval/success_rate``, step: the environment timesteps), beside the per-episode greedy rollout, which stays the
paper's measure (``episodes.csv``).

The callback's state (its evaluations, the best model's bytes, the evaluation environment with its generators, its
counters) is part of a checkpoint (`PeriodicEval.state`): a continued run rewrites ``evaluations.npz``,
``best_model.zip`` and the events of the evaluations up to the checkpoint (`PeriodicEval.restore`), then goes on as
a run that never stopped.
"""

from __future__ import annotations

import sys
import time
import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

import numpy as np
from stable_baselines3.common.callbacks import EvalCallback
from stable_baselines3.common.logger import HumanOutputFormat, Logger
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv

from harness.config.learner_table import ALGORITHMS
from harness.config.schema import ExperimentConfig
from harness.core.checkpoint import Snapshot, restore_into
from harness.core.environment import make_env
from harness.core.files import atomic_write_bytes

#: The files SB3's ``EvalCallback`` writes into the run folder (its ``log_path`` and ``best_model_save_path``).
EVALUATIONS, BEST_MODEL = "evaluations.npz", "best_model.zip"


def console_logger(verbose: int) -> Logger:
    """An SB3 logger that prints SB3's console table on stdout for ``verbose`` >= 1 and writes nothing else (the
    run's files are the recorder's writers'); SB3's default would also make an empty /tmp/SB3-<time> folder."""
    return Logger(folder=None, output_formats=[HumanOutputFormat(sys.stdout)] if verbose else [])


@runtime_checkable
class EvaluationWriter(Protocol):
    """A run output that takes each periodic evaluation (`harness.run.writers.TensorBoardEvents`)."""

    def evaluation(self, timesteps: int, values: dict[str, float], wall_time: float) -> None:
        """One evaluation after ``timesteps`` environment steps: ``eval/*`` values, at ``wall_time`` (seconds
        since the epoch)."""
        ...


class _Periodic:
    """What the harness adds to SB3's ``EvalCallback`` (mixed in before it): evaluation every N episodes, the
    evaluations handed to the run's writers, its own console, and its state in a checkpoint.

    Args:
        every_episodes: evaluate after every this many finished episodes; None: SB3's ``eval_freq`` decides.
        writers: the run's outputs; those that are `EvaluationWriter` get every evaluation.
        verbose: SB3's console (`console_logger`).
        **kwargs: every ``EvalCallback`` argument.
    """

    def __init__(self, *args: Any, every_episodes: int | None, writers: Sequence[Any], **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.every_episodes = every_episodes
        self.writers = [w for w in writers if isinstance(w, EvaluationWriter)]
        self.episodes = self.evaluated_at = 0  # finished training episodes, and at the last evaluation
        self.wall_times: list[float] = []
        self.best_model: bytes | None = None  # best_model.zip's content, for a checkpoint
        self._console = console_logger(self.verbose)

    @property
    def logger(self) -> Logger:
        # Its own logger: EvalCallback dumps after each evaluation, which would clear the model's train/* values
        # before the recorder reads them at the next episode's end.
        return self._console

    def _init_callback(self) -> None:
        with warnings.catch_warnings():  # the training VecEnv is wrapped by the harness's episode recorder
            warnings.filterwarnings("ignore", message="Training and eval env are not of the same type")
            super()._init_callback()

    def _on_step(self) -> bool:
        if self.every_episodes is not None:
            self.episodes += int(np.sum(self.locals["dones"]))
            due = self.episodes - self.evaluated_at >= self.every_episodes
            self.evaluated_at = self.episodes if due else self.evaluated_at
            self.eval_freq = 1 if due else 0  # EvalCallback evaluates when n_calls % eval_freq == 0 < eval_freq
        best, count = self.best_mean_reward, len(self.evaluations_timesteps)
        keep_going = super()._on_step()
        if len(self.evaluations_timesteps) > count:
            self.wall_times.append(time.time())
            self._hand_over(count)
            if self.best_mean_reward > best and self.best_model_save_path is not None:
                self.best_model = (Path(self.best_model_save_path) / BEST_MODEL).read_bytes()
        return keep_going

    def values(self, index: int) -> dict[str, float]:
        """The ``eval/*`` values of evaluation ``index``, as ``EvalCallback`` records them."""
        out = {"eval/mean_reward": float(np.mean(self.evaluations_results[index])),
               "eval/mean_ep_length": float(np.mean(self.evaluations_length[index]))}
        if index < len(self.evaluations_successes):
            out["eval/success_rate"] = float(np.mean(self.evaluations_successes[index]))
        return out

    def _hand_over(self, index: int) -> None:
        for writer in self.writers:
            writer.evaluation(self.evaluations_timesteps[index], self.values(index), self.wall_times[index])

    def state(self) -> dict[str, Any]:
        """All that decides what the callback does next and what it wrote, for a checkpoint."""
        return {"env": self.eval_env, "n_calls": self.n_calls, "episodes": self.episodes,
                "evaluated_at": self.evaluated_at, "timesteps": list(self.evaluations_timesteps),
                "results": [list(r) for r in self.evaluations_results],
                "ep_lengths": [list(n) for n in self.evaluations_length],
                "successes": [list(s) for s in self.evaluations_successes], "wall_times": list(self.wall_times),
                "best_mean_reward": float(self.best_mean_reward), "last_mean_reward": float(self.last_mean_reward),
                "best_model": self.best_model}

    def restore(self, snapshot: Snapshot) -> None:
        """Put the callback back where `state` left it, and rewrite what it had written by then: the run folder's
        ``evaluations.npz`` and ``best_model.zip``, and its evaluations to the writers."""
        saved = restore_into(snapshot, {**self.state(), "env": self.eval_env})
        self.eval_env = saved["env"]
        self.n_calls, self.episodes, self.evaluated_at = saved["n_calls"], saved["episodes"], saved["evaluated_at"]
        self.evaluations_timesteps, self.evaluations_results = saved["timesteps"], saved["results"]
        self.evaluations_length, self.evaluations_successes = saved["ep_lengths"], saved["successes"]
        self.wall_times, self.best_model = saved["wall_times"], saved["best_model"]
        self.best_mean_reward, self.last_mean_reward = saved["best_mean_reward"], saved["last_mean_reward"]
        if self.evaluations_timesteps and self.log_path is not None:
            extra = {"successes": self.evaluations_successes} if self.evaluations_successes else {}
            np.savez(self.log_path, timesteps=self.evaluations_timesteps, results=self.evaluations_results,
                     ep_lengths=self.evaluations_length, **extra)  # as EvalCallback._on_step writes it
        if self.best_model is not None and self.best_model_save_path is not None:
            atomic_write_bytes(Path(self.best_model_save_path) / BEST_MODEL, self.best_model)
        for index in range(len(self.evaluations_timesteps)):
            self._hand_over(index)


class PeriodicEval(_Periodic, EvalCallback):
    """SB3's ``EvalCallback`` with the harness's additions (`_Periodic`)."""


def _maskable() -> type[_Periodic]:
    from sb3_contrib.common.maskable.callbacks import MaskableEvalCallback

    class MaskablePeriodicEval(_Periodic, MaskableEvalCallback):
        """sb3-contrib's ``MaskableEvalCallback`` (the action masks in every evaluation step) with the harness's
        additions (`_Periodic`)."""

    return MaskablePeriodicEval


def eval_env(config: ExperimentConfig) -> DummyVecEnv:
    """The evaluation environment: the run's, without reward shaping, in ``Monitor``, seeded with the run's seed
    (applied at its first reset)."""
    plain = config.model_copy(update={"aids": config.aids.model_copy(update={"shaping": False})})
    env = Monitor(make_env(plain))
    venv = DummyVecEnv([lambda: env])
    venv.seed(config.seed)
    return venv


def periodic_eval(config: ExperimentConfig, run_dir: Path, writers: Sequence[Any]) -> _Periodic | None:
    """The configured periodic evaluation writing into ``run_dir`` and to ``writers``, or None without
    ``eval_callback``. ``every_timesteps`` becomes SB3's ``eval_freq`` in steps of the vectorised environment,
    ``max(every_timesteps // n_envs, 1)`` (rl-zoo's conversion)."""
    settings = config.eval_callback
    if settings is None:
        return None
    cls = _maskable() if ALGORITHMS[config.algo].masked else PeriodicEval
    freq = max(settings.every_timesteps // config.env.n_envs, 1) if settings.every_timesteps is not None else 0
    return cls(eval_env(config), n_eval_episodes=settings.n_eval_episodes, eval_freq=freq,
               log_path=str(run_dir), best_model_save_path=str(run_dir), deterministic=settings.deterministic,
               verbose=config.verbose, every_episodes=settings.every_episodes, writers=writers)
