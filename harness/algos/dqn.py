"""The paper's deep Q-learning on Stable-Baselines3: SB3's DQN with the loss made a choice (MSE or Huber)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from stable_baselines3 import DQN
from stable_baselines3.common.callbacks import BaseCallback

from harness.config import ExperimentConfig
from harness.recorder import EpisodeRecorder
from harness.registry import ACTIVATIONS, LOSSES
from harness.schedules import EpisodeSchedule


class PaperDQN(DQN):
    """SB3's `DQN` with a configurable TD loss.

    SB3 hard-codes the Huber loss in ``train``; the paper (section 3.7) uses mean-squared error. ``train`` below
    is SB3 2.9's, with the one loss line replaced by ``LOSSES[loss]``.

    Args:
        loss: ``"mse"`` (the paper's) or ``"huber"`` (SB3's); see `harness.registry.LOSSES`.
        **kwargs: every `stable_baselines3.DQN` argument.
    """

    def __init__(self, *args: Any, loss: str = "mse", **kwargs: Any) -> None:
        self.loss = loss
        super().__init__(*args, **kwargs)

    def train(self, gradient_steps: int, batch_size: int = 100) -> None:
        self.policy.set_training_mode(True)
        self._update_learning_rate(self.policy.optimizer)
        loss_fn = LOSSES[self.loss]
        losses = []
        for _ in range(gradient_steps):
            replay = self.replay_buffer.sample(batch_size, env=self._vec_normalize_env)  # type: ignore[union-attr]
            discounts = replay.discounts if replay.discounts is not None else self.gamma
            with torch.no_grad():
                next_q, _ = self.q_net_target(replay.next_observations).max(dim=1)
                target_q = replay.rewards + (1 - replay.dones) * discounts * next_q.reshape(-1, 1)
            current_q = torch.gather(self.q_net(replay.observations), dim=1, index=replay.actions.long())
            loss = loss_fn(current_q, target_q)
            losses.append(loss.item())
            self.policy.optimizer.zero_grad()
            loss.backward()
            torch.nn.utils.clip_grad_norm_(self.policy.parameters(), self.max_grad_norm)
            self.policy.optimizer.step()
        self._n_updates += gradient_steps
        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        self.logger.record("train/loss", np.mean(losses))


class RecorderCallback(BaseCallback):
    """Feeds every finished episode to the `EpisodeRecorder`, advances the per-episode epsilon, and stops
    training when the recorder says so (budget, divergence, early stop)."""

    def __init__(self, recorder: EpisodeRecorder, schedule: EpisodeSchedule) -> None:
        super().__init__()
        self.recorder = recorder
        self.schedule = schedule
        self._reward = 0.0

    def _on_step(self) -> bool:
        info = self.locals["infos"][0]
        self._reward += float(info.get("paper_reward", self.locals["rewards"][0]))
        if not self.locals["dones"][0]:
            return True
        stop = self.recorder.end_episode(
            timesteps=self.num_timesteps, steps=info["steps"], reward=self._reward,
            success=info["is_success"], collision=info["collision"], turns=info["turns"],
        )
        self._reward = 0.0
        self.model.exploration_rate = self.schedule.advance()
        return not stop


def build_model(config: ExperimentConfig, env: gym.Env, schedule: EpisodeSchedule) -> PaperDQN:
    """The Q-network of paper Fig. 3 / Table 1 (Flatten -> 128 ReLU -> 128 ReLU -> 4) inside `PaperDQN`."""
    dqn = config.dqn
    model = PaperDQN(
        "MlpPolicy", env, loss=dqn.loss, learning_rate=dqn.learning_rate, gamma=dqn.gamma,
        buffer_size=dqn.buffer_size, batch_size=dqn.batch_size, train_freq=dqn.train_freq,
        gradient_steps=dqn.gradient_steps, learning_starts=dqn.learning_starts,
        target_update_interval=dqn.target_update_interval, tau=dqn.tau, max_grad_norm=dqn.max_grad_norm,
        n_steps=dqn.n_steps,
        policy_kwargs={"net_arch": list(config.policy.net_arch),
                       "activation_fn": ACTIVATIONS[config.policy.activation]},
        seed=config.seed, device="cpu", verbose=0,
    )
    model.exploration_schedule = schedule
    model.exploration_rate = schedule.value
    return model


def param_count(model: PaperDQN) -> int:
    """Trainable parameters of the online Q-network (the target network is a copy, not counted)."""
    return sum(p.numel() for p in model.q_net.parameters() if p.requires_grad)


def run(config: ExperimentConfig, env: gym.Env, recorder: EpisodeRecorder, run_dir: Path) -> int:
    """Train DQN until the recorder stops it; save ``model.zip``; return the parameter count."""
    schedule = EpisodeSchedule(config.exploration)
    model = build_model(config, env, schedule)
    observations = torch.as_tensor(recorder.evaluator.observations)

    def q_table() -> np.ndarray:
        with torch.no_grad():
            return model.q_net(observations).numpy()

    recorder.q_table = q_table
    recorder.epsilon = lambda: schedule.value
    total = config.budget.timesteps or 10**12
    model.learn(total_timesteps=total, callback=RecorderCallback(recorder, schedule))
    model.save(run_dir / "model.zip")
    return param_count(model)
