"""Every Stable-Baselines3 and sb3-contrib learner (`harness.config.learner_table.SB3_ALGORITHMS`), trained as the
library trains it and measured as the paper's DQN is.

The model is the library's own class, built from the config's section (its constructor keywords, as they are)
and ``policy:`` (net_arch, activation). Each of its ``env.n_envs`` environments is wrapped in `RecordEpisodes`,
which counts environment steps across all of them and hands every finished episode to the run's
`EpisodeRecorder`; the recorder evaluates the greedy policy after each (`PolicyLearner`: the library's
deterministic action of every state, one batched ``predict``; with the environment's masks for MaskablePPO).
When the recorder says stop (the budget, early stop, divergence) or SIGINT arrives, the wrapper ends training
by raising `StopTraining` out of ``learn``: SB3's on-policy learners honour a callback's False, but ARS ignores
it, and one way serves all of them. The model is saved with the library's ``save``, so ``PPO.load`` (or
``MaskablePPO.load`` ...) reads ``model.zip`` without the harness.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np
import torch
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.logger import Logger
from stable_baselines3.common.vec_env import DummyVecEnv

from harness.config.errors import ConfigError
from harness.config.learner_table import ALGORITHMS
from harness.config.registry import ACTIVATIONS
from harness.config.schema import ExperimentConfig
from harness.config.sections import algorithm_class, checked_section
from harness.core.checkpoint import restore_rng, restore_sb3, sb3_state
from harness.core.environment import make_env
from harness.core.greedy import GreedyEvaluator
from harness.core.interrupt import stop_requested
from harness.core.recorder import EpisodeRecorder


class StopTraining(Exception):  # noqa: N818 - a signal, not an error
    """Raised from an environment step to end ``learn``: the recorder said stop, or SIGINT arrived."""


class EpisodeFeed:
    """Shared by a run's environments: environment steps counted across all of them (``timesteps``), and each
    finished episode handed to the recorder (attached once the learner exists, before training starts)."""

    def __init__(self) -> None:
        self.timesteps = 0
        self.recorder: EpisodeRecorder | None = None
        self.stop = False

    def end_episode(self, info: dict[str, Any], reward: float) -> None:
        assert self.recorder is not None, "attach the recorder before training"
        self.stop = self.recorder.end_episode(
            timesteps=self.timesteps, steps=info["steps"], reward=reward, success=info["is_success"],
            collision=info["collision"], turns=info["turns"])


class RecordEpisodes(gym.Wrapper):
    """Reports every finished episode of the wrapped environment to an `EpisodeFeed`, with the paper's reward
    (``info["paper_reward"]`` under shaping), and raises `StopTraining` when training should end."""

    def __init__(self, env: gym.Env, feed: EpisodeFeed | None) -> None:
        super().__init__(env)
        self.feed = feed
        self._reward = 0.0

    def __getstate__(self) -> dict[str, Any]:
        # A checkpoint keeps the environments (`harness.core.checkpoint`), not the run's recorder and writers.
        return {**self.__dict__, "feed": None}

    def reset(self, **kwargs: Any) -> tuple[Any, dict[str, Any]]:
        self._reward = 0.0
        return self.env.reset(**kwargs)

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        observation, reward, terminated, truncated, info = self.env.step(action)
        self.feed.timesteps += 1
        self._reward += float(info.get("paper_reward", reward))
        if terminated or truncated:
            self.feed.end_episode(info, self._reward)
        if self.feed.stop or stop_requested():  # SIGINT: an unfinished episode is not recorded
            raise StopTraining
        return observation, reward, terminated, truncated, info


class CheckpointCallback(BaseCallback):
    """Takes the recorder's checkpoints at the start of a rollout, the point between two updates of every
    learner but ARS (`harness.core.checkpoint`): the model and the steps counted across the environments."""

    def __init__(self, feed: EpisodeFeed) -> None:
        super().__init__()
        self.feed = feed

    def _on_rollout_start(self) -> None:
        recorder = self.feed.recorder
        if recorder is not None and recorder.checkpoint_due():
            recorder.checkpoint({"model": sb3_state(self.model), "timesteps": self.feed.timesteps})

    def _on_step(self) -> bool:
        return True


def resume(model: BaseAlgorithm, feed: EpisodeFeed, state: dict[str, Any]) -> None:
    """Put ``model`` and ``feed`` back where a checkpoint left them (the environments' episodes in progress
    included), the generators last."""
    restore_sb3(model, state["model"])
    for wrapper in model.env.envs:  # the restored environments report to this run's feed
        wrapper.feed = feed
    feed.timesteps = state["timesteps"]
    restore_rng(state["rng"])


class PolicyLearner:
    """The recorder's view of an SB3 model (`harness.core.recorder.Learner`).

    ``greedy_actions``: ``model.predict(observations, deterministic=True)`` over every state of the evaluator,
    chunk by chunk (with ``action_masks``, the moves into free cells, when ``masked``); None once a weight is not
    finite. The weights change only in the library's ``train``, which counts its updates in ``_n_updates``
    (every SB3 and sb3-contrib learner), so the actions are evaluated again only after an update: an on-policy
    learner updates once per rollout, and its early episodes last a few steps each. ``epsilon``: the model's
    ``exploration_rate`` for the value-based learners, NaN for the others (they
    do not explore by epsilon). ``train_stats``: every ``train/*`` value SB3 logged since its last dump.
    """

    def __init__(self, model: BaseAlgorithm, evaluator: GreedyEvaluator, masked: bool) -> None:
        self.model = model
        self.evaluator = evaluator
        self.masked = masked
        self._evaluated: tuple[int, np.ndarray | None] | None = None  # (_n_updates, actions) of the last call

    def greedy_actions(self) -> np.ndarray | None:
        updates = self.model._n_updates
        if self._evaluated is None or self._evaluated[0] != updates:
            self._evaluated = updates, self._evaluate()
        return self._evaluated[1]

    def _evaluate(self) -> np.ndarray | None:
        if not all(bool(torch.isfinite(p).all()) for p in self.model.policy.parameters()):
            return None
        actions, start = [], 0
        for observations in self.evaluator.observation_chunks():
            blocked = self.evaluator.blocked[start:start + len(observations)]
            masks = {"action_masks": ~blocked} if self.masked else {}
            actions.append(np.asarray(self.model.predict(observations, deterministic=True, **masks)[0]))
            start += len(observations)
        return np.concatenate(actions).astype(np.int64)

    def epsilon(self) -> float:
        return float(getattr(self.model, "exploration_rate", np.nan))

    def train_stats(self) -> dict[str, float]:
        return {key: float(value) for key, value in self.model.logger.name_to_value.items()
                if key.startswith("train/") and np.isscalar(value)}


def build_model(config: ExperimentConfig, env: gym.Env | DummyVecEnv) -> BaseAlgorithm:
    """The configured algorithm's class, built on ``env`` from its section and ``policy:``; a constructor that
    refuses the section's values is a `ConfigError` naming the section."""
    cls = algorithm_class(config.algo)
    kwargs = checked_section(config.algo, config.section)
    policy_kwargs = {**kwargs.pop("policy_kwargs", {}), "net_arch": list(config.policy.net_arch),
                     "activation_fn": ACTIVATIONS[config.policy.activation]}
    try:
        return cls("MlpPolicy", env, policy_kwargs=policy_kwargs, seed=config.seed, device="cpu", verbose=0,
                   **kwargs)
    except (AssertionError, ValueError, TypeError) as exc:  # SB3 checks its arguments with asserts
        raise ConfigError("config", config.algo, f"{cls.__name__} refused these keywords ({exc}).") from None


def check_build(config: ExperimentConfig, env: gym.Env, source: str) -> None:
    """Build the model once on ``env`` (then drop it), so that values the class refuses fail before any run
    folder exists."""
    extra = [make_env(config, source) for _ in range(config.env.n_envs - 1)]
    try:
        build_model(config, DummyVecEnv([(lambda e=e: e) for e in (env, *extra)]))
    except ConfigError as exc:
        raise ConfigError(source, exc.key, exc.problem) from None
    finally:
        for e in extra:
            e.close()


def param_count(model: BaseAlgorithm) -> int:
    """Trainable parameters of the policy, less a target network's copy (``q_net_target``, ``quantile_net_target``)."""
    return sum(p.numel() for name, p in model.policy.named_parameters()
               if p.requires_grad and not name.split(".")[0].endswith("_target"))


def run(config: ExperimentConfig, env: gym.Env, evaluator: GreedyEvaluator,
        record: Callable[[PolicyLearner], EpisodeRecorder], run_dir: Path) -> int:
    """Train the configured SB3 learner until the recorder stops it or ``budget.timesteps`` environment steps
    have run; save ``model.zip``; return the parameter count."""
    assert ALGORITHMS[config.algo].sb3
    feed = EpisodeFeed()
    extra = [make_env(config) for _ in range(config.env.n_envs - 1)]
    envs = DummyVecEnv([(lambda e=e: RecordEpisodes(e, feed)) for e in (env, *extra)])
    model = build_model(config, envs)
    masked = ALGORITHMS[config.algo].masked
    feed.recorder = record(PolicyLearner(model, evaluator, masked))
    model.set_logger(Logger(folder=None, output_formats=[]))  # the recorder does the logging
    resumed = feed.recorder.resumed_state
    if resumed is not None:
        resume(model, feed, resumed)
    elif feed.recorder.start_from is not None:  # harness train --from: a finished run's network and optimizer
        model.set_parameters(str(feed.recorder.start_from), exact_match=True, device="cpu")
    callback = CheckpointCallback(feed) if ALGORITHMS[config.algo].resumable else None
    try:
        # From a checkpoint: the steps left, so that SB3's schedules see the same total as the first process.
        model.learn(total_timesteps=config.budget.timesteps - model.num_timesteps, callback=callback,
                    reset_num_timesteps=resumed is None)
    except StopTraining:
        pass
    finally:
        for e in extra:
            e.close()
    model.save(run_dir / "model.zip")
    return param_count(model)
