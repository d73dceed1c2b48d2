"""One run of the batched engine: its folder, environment, generators, replay memory and SB3 model, and its
step in the environment (`RunState.move`, `RunState.settle`); the network work is the batch's
(`harness.engines.batch_group`).

A run's folder is written as `harness.run.train.train` writes it (the same writers, config, summary, TensorBoard
events, ``model.zip``). Its initial weights come from the SB3 model `harness.learners.dqn.build_model` builds for
the run's seed, so they (and Glorot initialisation, with ``policy.init``) are SB3's own; the batch takes them and
the model is let go (`RunState.model` is None from then on). At the end an SB3 model is built again, only to
receive the trained weights, target weights and Adam state and write ``model.zip`` (`save_model`).

Random draws, and what they share with the SB3 engine's run of the same seed (``harness train``):

- ``rng``: a legacy ``numpy.random.RandomState(seed)``, the same stream SB3's ``set_random_seed(seed)`` starts
  numpy's global generator with; the run draws from it what PaperDQN draws from the global one, in the same
  order: epsilon's coin (``rand``), a masked random move (``choice``) and the minibatch indices (``randint``).
- ``action_space``: the environment's own action space, which SB3 seeds with ``action_space.seed(seed)``; an
  unmasked random move is ``action_space.sample()``, as SB3's.
- the environment: reset with ``seed`` at the first reset, as SB3's ``DummyVecEnv`` does after ``env.seed``.
- torch: only the initial weights (SB3's, built under ``torch.manual_seed(seed)``); no later draw.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch

from envs.planning import env_optimum
from harness.config.schema import ExperimentConfig
from harness.core.environment import make_env
from harness.core.greedy import GreedyEvaluator
from harness.core.recorder import EpisodeRecorder, Learner, Row
from harness.core.schedules import EpisodeSchedule
from harness.engines.replay import RunReplay
from harness.learners.dqn import PaperDQN, build_model, param_count
from harness.run.lifecycle import RunFolder
from harness.run.run_folder import MODEL, RunFolderLock


@dataclass(eq=False)
class RunState:
    """One run inside a batch: what SB3's DQN keeps per run, with SB3's names where it has one.

    Attributes:
        timesteps: environment steps taken (SB3's ``num_timesteps``); n_calls: steps counted for the target
            update (``_n_calls``); n_updates: TD updates made (``_n_updates``); episodes: finished episodes.
        row: the run's position in its batch's stacked tensors.
        stopped: the recorder ended the run (budget, divergence, early stop); error: what made it fail.
        tag: the caller's (a sweep's claim).
    """

    config: ExperimentConfig
    run_dir: Path
    env: gym.Env
    evaluator: GreedyEvaluator
    model: PaperDQN | None
    schedule: EpisodeSchedule
    replay: RunReplay
    rng: np.random.RandomState
    writers: list[Any]
    on_episode: Callable[[Row], None] | None = None
    recorder: EpisodeRecorder | None = None
    last_obs: np.ndarray | None = None
    timesteps: int = 0
    n_calls: int = 0
    n_updates: int = 0
    episodes: int = 0
    episode_reward: float = 0.0
    last_loss: float = float("nan")
    row: int = -1
    stopped: bool = False
    error: BaseException | None = None
    tag: Any = None
    #: trainable parameters of the online network (`harness.learners.dqn.param_count`)
    params: int = 0
    result: Any = field(default=None, repr=False)
    #: the greedy evaluation's Q-values of every state (`GreedyEvaluator.q_values`), computed by the batch for
    #: every run whose episode ended in this step; None once the recorder has read them
    q_cache: np.ndarray | None = field(default=None, repr=False)
    _pending: tuple | None = field(default=None, repr=False)
    #: the run folder's lock (`harness.run.run_folder.RunFolderLock`), held from `open_run` to `close_run` or
    #: `abandon_run`
    lock: RunFolderLock | None = field(default=None, repr=False)

    # --- the config's values, by SB3's names ---------------------------------------------------------------

    @property
    def obs_shape(self) -> tuple[int, ...]:
        return tuple(self.env.observation_space.shape)

    @property
    def n_actions(self) -> int:
        return int(self.env.action_space.n)

    @property
    def encoding(self) -> str:
        return self.env.unwrapped.encoding

    @property
    def action_space(self) -> gym.spaces.Discrete:
        return self.env.action_space

    @property
    def masking(self) -> bool:
        return self.config.aids.action_masking

    @property
    def learning_starts(self) -> int:
        return self.config.dqn.learning_starts

    @property
    def lr(self) -> float:
        return self.config.dqn.learning_rate

    @property
    def target_interval(self) -> int:
        return self.config.dqn.target_update_interval

    # --- one environment step ------------------------------------------------------------------------------

    def move(self, action: int) -> bool:
        """Step the environment with ``action`` (the first half of SB3's step, module docstring of
        `harness.engines.batch_group`, item 2); returns whether the episode ended, so that the batch can evaluate the
        greedy policies of every run whose episode ended at once (`q_cache`) before `settle`."""
        new_obs, reward, terminated, truncated, info = self.env.step(action)
        self._pending = (self.last_obs, action, new_obs, reward, terminated, truncated, info)
        self.timesteps += 1
        return bool(terminated or truncated)

    def settle(self) -> bool:
        """The rest of SB3's per-step bookkeeping after `move` (items 2 to 4): the reward, the schedule, the
        recorder at an episode's end, the transition and the reset; returns whether the target update is due."""
        obs, action, new_obs, reward, terminated, truncated, info = self._pending
        self._pending = None
        # SB3's callback reads the VecEnv's float32 reward where the env reports no paper_reward
        self.episode_reward += float(info.get("paper_reward", np.float32(reward)))
        self.schedule.step()
        done = terminated or truncated
        if done:
            self.episodes += 1
            stop = self.recorder.end_episode(
                timesteps=self.timesteps, steps=info["steps"], reward=self.episode_reward,
                success=info["is_success"], collision=info["collision"], turns=info["turns"])
            self.q_cache = None
            self.episode_reward = 0.0
            self.schedule.advance()
            if stop:
                self.stopped = True
                return False
        self.replay.add(obs, new_obs, action, reward, terminal=bool(terminated))
        self.last_obs = self.env.reset()[0] if done else new_obs
        self.n_calls += 1
        return self.n_calls % max(self.target_interval, 1) == 0


def open_run(config: ExperimentConfig, run_dir: Path, *, hparam_keys: Sequence[str] | None = None,
             tb_dir: Path | None = None, on_episode: Callable[[Row], None] | None = None) -> RunState:
    """Prepare ``run_dir`` as `harness.run.train.train` does (a folder of another config or seed is refused, and
    so is one that another run holds: the run holds the folder's lock until `close_run` or `abandon_run`) and
    build the run's environment, SB3 model (initial weights) and generators. ``config`` carries its seed."""
    folder = RunFolder(run_dir, config, tb_dir)
    folder.refuse_foreign()
    lock = folder.lock().acquire()
    try:
        run = _open_run(folder, hparam_keys=hparam_keys, on_episode=on_episode)
    except BaseException:
        lock.release()
        raise
    run.lock = lock
    return run


def _open_run(folder: RunFolder, *, hparam_keys: Sequence[str] | None,
              on_episode: Callable[[Row], None] | None) -> RunState:
    """`open_run` in ``folder``, whose lock the caller holds."""
    config, run_dir = folder.config, folder.path
    folder.refuse_foreign()  # again, under the lock
    folder.prepare()  # an SB3-engine checkpoint there is not continued: the run starts over
    env = make_env(config)
    schedule = EpisodeSchedule(config.exploration)
    model = build_model(config, env, schedule)  # seeds numpy's and torch's global generators and the action space
    model.replay_buffer = None  # the run's memory is its RunReplay; SB3's would double it
    writers = folder.writers(env, hparam_keys)
    run = RunState(config=config, run_dir=run_dir, env=env, evaluator=GreedyEvaluator(env.unwrapped), model=model,
                   schedule=schedule, replay=RunReplay(model.buffer_size, tuple(env.observation_space.shape)),
                   rng=np.random.RandomState(config.seed), writers=writers, on_episode=on_episode,
                   params=param_count(model))
    run.last_obs = env.reset(seed=config.seed)[0]
    return run


def recorder_for(run: RunState) -> Callable[[Learner], EpisodeRecorder]:
    """The factory a batch calls with the run's learner (`harness.engines.batch_group.BatchGroup.add`)."""
    return lambda learner: EpisodeRecorder(run.config, run.evaluator, learner, run.writers, on_episode=run.on_episode)


def save_model(run: RunState, nets: Any, adam: Any) -> None:
    """Build the run's SB3 model, copy its trained weights, target weights and Adam state into it and save
    ``model.zip`` (plain ``stable_baselines3.DQN.load`` reads it, `PaperDQN.save`). Building it seeds the global
    generators; their states are put back, so that the other runs of the process draw as before."""
    from harness.core.checkpoint import capture_rng, restore_rng
    from harness.engines.network import linear_layers

    generators = capture_rng()
    try:
        model = build_model(run.config, run.env, run.schedule)
    finally:
        restore_rng(generators)
    nets.online.write_into(run.row, linear_layers(model.q_net))
    nets.target.write_into(run.row, linear_layers(model.q_net_target))
    optimizer = model.policy.optimizer
    if run.n_updates:
        for p, (m, v) in zip(optimizer.param_groups[0]["params"], adam.run_state(run.row), strict=True):
            optimizer.state[p] = {"step": torch.tensor(float(adam.steps[run.row])), "exp_avg": m, "exp_avg_sq": v}
    model.num_timesteps, model._n_calls, model._n_updates = run.timesteps, run.n_calls, run.n_updates
    model._episode_num = run.episodes
    model.exploration_rate = run.schedule.value
    model.save(run.run_dir / MODEL)


def close_run(run: RunState) -> dict[str, Any]:
    """Write the run's summary (last, as train does) and close its environment; return the summary."""
    from harness.run.evaluation import evaluate_run

    recorder = run.recorder
    summary = {**recorder.summary(env_optimum(run.env.unwrapped), run.params), "interrupted": False,
               "continued_from": [], "started_from": None}
    if run.config.evaluation is not None:  # the final policy on held-out maps, from model.zip
        summary["evaluation"] = evaluate_run(run.run_dir, run.config.evaluation)
    recorder.close(summary)
    run.env.close()
    if run.lock is not None:
        run.lock.release()
    return summary


def abandon_run(run: RunState) -> None:
    """Release a run that will not finish (failed, or its claim was lost): its environment and event file."""
    run.env.close()
    for writer in run.writers:
        inner = getattr(writer, "writer", None)
        if inner is not None:
            inner.close()
    if run.lock is not None:
        run.lock.release()
