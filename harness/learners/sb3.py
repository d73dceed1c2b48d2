"""Every Stable-Baselines3 and sb3-contrib learner (`harness.config.learner_table.SB3_ALGORITHMS`), trained as the
library trains it and measured as the paper's DQN is.

The model is the library's own class, built from the config's section (its constructor keywords, as they are)
and ``policy:`` (net_arch, activation), on ``device`` with ``verbose``. Its ``env.n_envs`` environments (each in
SB3's ``Monitor`` and `EpisodeReturn`) are stepped by SB3's ``DummyVecEnv`` or, with ``env.vec: subproc``, its
``SubprocVecEnv`` (`vec_env`), wrapped in `RecordEpisodes`, which counts environment steps across all of them and
hands every finished episode to the run's `EpisodeRecorder` after each step of the vectorised environment; the
recorder evaluates the greedy policy after each (`PolicyLearner`: the library's deterministic action of every
state, one batched ``predict``; with the environment's masks for MaskablePPO). When the recorder says stop (the
budget, early stop, divergence) or SIGINT arrives, the wrapper ends training by raising `StopTraining` out of
``learn`` at the end of that step: SB3's on-policy learners honour a callback's False, but ARS ignores it, and one
way serves all of them. The run's ``timesteps`` (``summary.json``) are the environment steps taken, episodes in
progress at the end included, and the saved model's ``num_timesteps`` is that number. The model is saved with the
library's ``save``, so ``PPO.load`` (or ``MaskablePPO.load`` ...) reads ``model.zip`` without the harness.
"""

from __future__ import annotations

import contextlib
import multiprocessing.forkserver
from collections.abc import Callable
from functools import partial
from pathlib import Path
from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np
import torch
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import BaseCallback, CallbackList
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv, VecEnv, VecEnvWrapper
from stable_baselines3.common.vec_env.base_vec_env import VecEnvStepReturn

from harness.config.errors import ConfigError
from harness.config.learner_table import ALGORITHMS
from harness.config.registry import ACTIVATIONS
from harness.config.schema import ExperimentConfig
from harness.config.sections import algorithm_class, checked_section
from harness.core.checkpoint import restore_rng, restore_sb3, sb3_state
from harness.core.environment import make_env
from harness.core.greedy import GreedyEvaluator
from harness.core.interrupt import stop_requested
from harness.core.policy_rollout import Policy, PolicyRollout
from harness.core.recorder import EpisodeRecorder
from harness.learners.periodic_eval import console_logger, periodic_eval


class StopTraining(Exception):  # noqa: N818 - a signal, not an error
    """Raised from an environment step to end ``learn``: the recorder said stop, or SIGINT arrived."""


class EpisodeFeed:
    """Shared by a run's environments: environment steps counted across all of them (``timesteps``), and each
    finished episode handed to the recorder (attached once the learner exists, before training starts)."""

    def __init__(self) -> None:
        self.timesteps = 0
        self.recorder: EpisodeRecorder | None = None
        self.stop = False

    def end_episode(self, info: dict[str, Any], timesteps: int) -> None:
        """Record the episode whose last step's ``info`` this is, ended after ``timesteps`` steps in all; none
        once the recorder said stop."""
        assert self.recorder is not None, "attach the recorder before training"
        if self.stop:
            return
        self.stop = self.recorder.end_episode(
            timesteps=timesteps, steps=info["steps"], reward=info[EpisodeReturn.KEY], success=info["is_success"],
            collision=info["collision"], turns=info["turns"])


class EpisodeReturn(gym.Wrapper):
    """Sums the paper's reward of an episode (``info["paper_reward"]`` under shaping, else the reward) and puts
    the sum into its last step's info (`KEY`), in the environment's own process and float precision."""

    KEY = "paper_return"

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        self._reward = 0.0

    def reset(self, **kwargs: Any) -> tuple[Any, dict[str, Any]]:
        self._reward = 0.0
        return self.env.reset(**kwargs)

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        observation, reward, terminated, truncated, info = self.env.step(action)
        self._reward += float(info.get("paper_reward", reward))
        if terminated or truncated:
            info[self.KEY] = self._reward
        return observation, reward, terminated, truncated, info


class RecordEpisodes(VecEnvWrapper):
    """Reports every finished episode of the wrapped environments to an `EpisodeFeed` after each step of all of
    them (an episode of environment i ends after base + i + 1 timesteps, base those before the step, as if they
    were stepped one after the other), and raises `StopTraining` at the end of a step after which training
    should end; the feed records no episode after it said stop."""

    def __init__(self, venv: VecEnv, feed: EpisodeFeed | None) -> None:
        super().__init__(venv)
        self.feed = feed

    def __getstate__(self) -> dict[str, Any]:
        # A checkpoint keeps the environments (`harness.core.checkpoint`), not the run's recorder and writers.
        return {**self.__dict__, "feed": None}

    def reset(self) -> Any:
        return self.venv.reset()

    def step_wait(self) -> VecEnvStepReturn:
        observations, rewards, dones, infos = self.venv.step_wait()
        base = self.feed.timesteps
        self.feed.timesteps += self.num_envs
        for index in np.flatnonzero(dones):
            self.feed.end_episode(infos[index], base + int(index) + 1)
        if self.feed.stop or stop_requested():  # SIGINT: an unfinished episode is not recorded
            raise StopTraining
        return observations, rewards, dones, infos


def training_env(env: gym.Env) -> gym.Env:
    """A training environment as the runner steps it: in SB3's ``Monitor`` (the console table's ``rollout/*``)
    and `EpisodeReturn`."""
    return EpisodeReturn(Monitor(env))


def subprocess_env(config: ExperimentConfig) -> gym.Env:
    """A training environment built in a ``SubprocVecEnv``'s process, whose torch uses one thread (it steps an
    environment; the learner's threads are the training process's)."""
    torch.set_num_threads(1)
    return training_env(make_env(config))


#: The start method of ``env.vec: subproc``'s processes: forks of a server that imported this module (torch, SB3,
#: the environments) once (`forkserver_preload`), where ``spawn`` imports them again in each process (4 processes:
#: 7.6-7.9 s against 27.7 s on a loaded 2-core machine whose import of the harness took 5.6-6.9 s).
START_METHOD = "forkserver"


def forkserver_preload() -> list[str]:
    """What the forkserver imports once, before it forks the environments' processes: the main script (as
    multiprocessing's own default) and this module, with SB3, torch and the environments."""
    return ["__main__", __name__]


def vec_env(config: ExperimentConfig, env: gym.Env, feed: EpisodeFeed) -> tuple[RecordEpisodes, list[gym.Env]]:
    """The run's ``env.n_envs`` training environments, ``env`` the first (``env.vec: dummy``, SB3's
    ``DummyVecEnv``) or each in a process of its own built from the config (``subproc``, ``SubprocVecEnv``); SB3
    seeds environment i with seed + i either way, so both give the same run. Also the environments this
    function built in this process, which the caller closes."""
    if config.env.vec == "subproc":
        multiprocessing.forkserver.set_forkserver_preload(forkserver_preload())
        fns = [partial(subprocess_env, config) for _ in range(config.env.n_envs)]
        return RecordEpisodes(SubprocVecEnv(fns, start_method=START_METHOD), feed), []
    extra = [make_env(config) for _ in range(config.env.n_envs - 1)]
    return RecordEpisodes(DummyVecEnv([(lambda e=e: training_env(e)) for e in (env, *extra)]), feed), extra


class CheckpointCallback(BaseCallback):
    """Takes the recorder's checkpoints at the start of a rollout, the point between two updates of every
    learner but ARS (`harness.core.checkpoint`): the model and the steps counted across the environments."""

    def __init__(self, feed: EpisodeFeed, evaluation: Any = None) -> None:
        super().__init__()
        self.feed, self.evaluation = feed, evaluation

    def _on_rollout_start(self) -> None:
        recorder, steps = self.feed.recorder, self.feed.timesteps
        if recorder is not None and recorder.checkpoint_due(steps):
            state = {"model": sb3_state(self.model), "timesteps": steps}
            if self.evaluation is not None:
                state["periodic_eval"] = self.evaluation.state()
            recorder.checkpoint(state, steps)

    def _on_step(self) -> bool:
        return True


def resume(model: BaseAlgorithm, feed: EpisodeFeed, state: dict[str, Any]) -> None:
    """Put ``model`` and ``feed`` back where a checkpoint left them (the environments' episodes in progress
    included), the generators last."""
    restore_sb3(model, state["model"])
    model.env.feed = feed  # the restored environments report to this run's feed
    feed.timesteps = state["timesteps"]
    restore_rng(state["rng"])


class PolicyLearner:
    """The recorder's view of an SB3 model (`harness.core.recorder.Learner`).

    ``greedy_actions``: ``model.predict(observations, deterministic=True)`` over every state of the evaluator
    (with a `PolicyRollout`, continuous actions: that deterministic policy itself, for the evaluator to roll out),
    chunk by chunk (with ``action_masks``, the moves into free cells, when ``masked``); None once a weight is not
    finite. The weights change only in the library's ``train``, which counts its updates in ``_n_updates``
    (every SB3 and sb3-contrib learner), so the actions are evaluated again only after an update: an on-policy
    learner updates once per rollout, and its early episodes last a few steps each. ``epsilon``: the model's
    ``exploration_rate`` for the value-based learners, NaN for the others (they
    do not explore by epsilon). ``train_stats``: every ``train/*`` value SB3 logged since its last dump.
    """

    def __init__(self, model: BaseAlgorithm, evaluator: GreedyEvaluator | PolicyRollout, masked: bool) -> None:
        self.model = model
        self.evaluator = evaluator
        self.masked = masked
        self._evaluated: tuple[int, np.ndarray | None] | None = None  # (_n_updates, actions) of the last call

    def greedy_actions(self) -> np.ndarray | Policy | None:
        updates = self.model._n_updates
        if self._evaluated is None or self._evaluated[0] != updates:
            self._evaluated = updates, self._evaluate()
        return self._evaluated[1]

    def _evaluate(self) -> np.ndarray | Policy | None:
        if not all(bool(torch.isfinite(p).all()) for p in self.model.policy.parameters()):
            return None
        if isinstance(self.evaluator, PolicyRollout):  # continuous actions: the policy itself, one per update
            if self.masked:  # the coverage task's MaskablePPO: among the moves into free cells, as in training
                world = self.evaluator.env
                return lambda observation: self.model.predict(observation, deterministic=True,
                                                              action_masks=world.action_masks())[0]
            return lambda observation: self.model.predict(observation, deterministic=True)[0]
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


def build_model(config: ExperimentConfig, env: gym.Env | VecEnv, verbose: int | None = None) -> BaseAlgorithm:
    """The configured algorithm's class, built on ``env`` from its section and ``policy:``, on ``device`` with
    ``verbose`` (default the config's); a constructor that refuses the section's values is a `ConfigError` naming
    the section."""
    cls = algorithm_class(config.algo)
    kwargs = checked_section(config.algo, config.section)
    policy_kwargs = {**kwargs.pop("policy_kwargs", {}), "net_arch": list(config.policy.net_arch),
                     "activation_fn": ACTIVATIONS[config.policy.activation]}
    try:
        return cls("MlpPolicy", env, policy_kwargs=policy_kwargs, seed=config.seed, device=config.device,
                   verbose=config.verbose if verbose is None else verbose, **kwargs)
    except (AssertionError, ValueError, TypeError) as exc:  # SB3 checks its arguments with asserts
        raise ConfigError("config", config.algo, f"{cls.__name__} refused these keywords ({exc}).") from None


def check_build(config: ExperimentConfig, env: gym.Env, source: str) -> None:
    """Build the model once on ``env`` (then drop it), so that values the class refuses fail before any run
    folder exists."""
    extra = [make_env(config, source) for _ in range(config.env.n_envs - 1)]
    try:
        build_model(config, DummyVecEnv([(lambda e=e: e) for e in (env, *extra)]), verbose=0)
    except ConfigError as exc:
        raise ConfigError(source, exc.key, exc.problem) from None
    finally:
        for e in extra:
            e.close()


def param_count(model: BaseAlgorithm) -> int:
    """Trainable parameters of the policy, less a target network's copy (``q_net_target``, ``quantile_net_target``)."""
    return sum(p.numel() for name, p in model.policy.named_parameters()
               if p.requires_grad and not name.split(".")[0].endswith("_target"))


def run(config: ExperimentConfig, env: gym.Env, evaluator: GreedyEvaluator | PolicyRollout,
        record: Callable[[PolicyLearner], EpisodeRecorder], run_dir: Path) -> int:
    """Train the configured SB3 learner until the recorder stops it or ``budget.timesteps`` environment steps
    have run (with the periodic evaluation of ``eval_callback``); save ``model.zip``; return the parameter count."""
    assert ALGORITHMS[config.algo].sb3
    feed = EpisodeFeed()
    envs, extra = vec_env(config, env, feed)
    try:
        model = build_model(config, envs)
        masked = ALGORITHMS[config.algo].masked
        feed.recorder = record(PolicyLearner(model, evaluator, masked))
        model.set_logger(console_logger(config.verbose))  # the recorder writes the run's files
        evaluation = periodic_eval(config, run_dir, feed.recorder.writers)
        resumed = feed.recorder.resumed_state
        if resumed is not None:
            resume(model, feed, resumed)
            if evaluation is not None:
                evaluation.restore(resumed["periodic_eval"])
        elif feed.recorder.start_from is not None:  # harness train --from: a finished run's network and optimizer
            model.set_parameters(str(feed.recorder.start_from), exact_match=True, device=model.device)
        callbacks = [CheckpointCallback(feed, evaluation)] if ALGORITHMS[config.algo].resumable else []
        with contextlib.suppress(StopTraining):
            # From a checkpoint: the steps left, so that SB3's schedules see the same total as the first process.
            model.learn(total_timesteps=config.budget.timesteps - model.num_timesteps,
                        callback=CallbackList([*callbacks, *([evaluation] if evaluation else [])]),
                        reset_num_timesteps=resumed is None)
    finally:
        for e in [envs] if config.env.vec == "subproc" else extra:  # env itself is the caller's to close
            e.close()
    # The step that raised StopTraining was whole, but SB3 counts a step after it returns (and ARS counts n_envs
    # per environment): the model and the summary hold the steps taken.
    model.num_timesteps = feed.recorder.timesteps_run = feed.timesteps
    model.save(run_dir / "model.zip")
    return param_count(model)
