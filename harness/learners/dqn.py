"""The paper's deep Q-learning on Stable-Baselines3: SB3's DQN with the loss made a choice (MSE or Huber)."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
import torch
from stable_baselines3 import DQN
from stable_baselines3.common.callbacks import BaseCallback, CallbackList
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.utils import ConstantSchedule
from stable_baselines3.dqn.policies import DQNPolicy

from harness.config.registry import ACTIVATIONS, LOSSES
from harness.config.schema import ExperimentConfig
from harness.core.checkpoint import restore_rng, restore_sb3, sb3_state
from harness.core.greedy import GreedyEvaluator
from harness.core.interrupt import stop_requested
from harness.core.recorder import EpisodeRecorder, argmax_actions
from harness.core.schedules import EpisodeSchedule
from harness.learners.masking import action_masks
from harness.learners.periodic_eval import console_logger, periodic_eval


class PaperPolicy(DQNPolicy):
    """SB3's DQN policy without the train/eval mode switch.

    SB3 switches the mode twice per step (``predict`` and ``train``), walking every module each time: about a
    tenth of a training step for this network. Its layers (`harness.config.schema.PolicyConfig`: linear layers and an
    activation, no dropout, no batch norm) compute the same in both modes, so only the flag is kept.
    """

    def set_training_mode(self, mode: bool) -> None:
        self.training = mode


class PaperDQN(DQN):
    """SB3's `DQN` with a configurable TD loss and optional action masking.

    SB3 hard-codes the Huber loss in ``train``; the paper (section 3.7) uses mean-squared error. ``train`` below
    is SB3 2.9's, with the loss line replaced by ``LOSSES[loss]`` and, with ``mask_target``, the target's max
    taken over the moves into free cells only.

    Args:
        loss: ``"mse"`` (the paper's) or ``"huber"`` (SB3's); see `harness.config.registry.LOSSES`.
        action_masking: exploration and the greedy choice take only moves into free cells
            (`harness.learners.masking`).
        mask_target: the TD target's max ignores blocked moves.
        encoding: the environment's observation encoding (`envs.gridnav.ENCODINGS`), to read masks off it.
        **kwargs: every `stable_baselines3.DQN` argument.
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {"MlpPolicy": PaperPolicy}

    def __init__(self, *args: Any, loss: str = "mse", action_masking: bool = False, mask_target: bool = False,
                 encoding: str = "codes", movers: bool = False, axes: int = 2, **kwargs: Any) -> None:
        self.loss = loss
        self.axes = axes  # the map's axes: 3 on a voxel map, whose masks hold six moves
        self.movers = movers  # mover cells count as blocked in the masks
        self.action_masking = action_masking
        self.mask_target = mask_target
        self.encoding = encoding
        super().__init__(*args, **kwargs)

    def save(self, path: Any, exclude: Any = None, include: Any = None) -> None:
        """SB3 2.9's ``save``, with SB3's own classes in the file in place of the harness's.

        SB3 pickles ``policy_class`` and ``exploration_schedule`` into ``model.zip``; `PaperPolicy` and
        `EpisodeSchedule` would make the file load only where ``harness`` imports. `PaperPolicy` holds the same
        parameters as SB3's `DQNPolicy` and the schedule's current value is all a loaded model needs, so the file
        names `DQNPolicy` and a `ConstantSchedule` of the current epsilon: plain ``stable_baselines3.DQN.load``
        reads it (tests/run/test_run_folder.py loads one in a Python that cannot import ``harness``).
        """
        own = {"policy_class": self.policy_class, "exploration_schedule": self.exploration_schedule}
        self.policy_class = DQNPolicy
        self.exploration_schedule = ConstantSchedule(self.exploration_rate)
        try:
            super().save(path, exclude=exclude, include=include)
        finally:
            self.__dict__.update(own)

    def masked_action(self, observations: np.ndarray, explore: bool) -> np.ndarray:
        """A random free move per observation when ``explore``, else the greedy move among the free ones."""
        obs = torch.as_tensor(observations)
        masks = action_masks(obs, self.encoding, self.movers, self.axes)
        if explore:
            return np.array([np.random.choice(np.flatnonzero(m)) for m in masks.numpy()])
        with torch.no_grad():
            q = self.q_net(obs.to(self.device)).cpu()
        return q.masked_fill(~masks, -torch.inf).argmax(dim=1).numpy()

    def _sample_action(self, learning_starts: int, action_noise: Any = None,
                       n_envs: int = 1) -> tuple[np.ndarray, np.ndarray]:
        if not self.action_masking:
            return super()._sample_action(learning_starts, action_noise, n_envs)
        explore = self.num_timesteps < learning_starts or np.random.rand() < self.exploration_rate
        action = self.masked_action(self._last_obs, explore)
        return action, action

    def predict(self, observation: np.ndarray, state: Any = None, episode_start: np.ndarray | None = None,
                deterministic: bool = False) -> tuple[np.ndarray, Any]:
        if not self.action_masking:
            return super().predict(observation, state, episode_start, deterministic)
        batched = observation.ndim == len(self.observation_space.shape) + 1
        explore = not deterministic and np.random.rand() < self.exploration_rate
        action = self.masked_action(observation if batched else observation[None], explore)
        return (action if batched else action[0]), state

    def train(self, gradient_steps: int, batch_size: int = 100) -> None:
        self.policy.set_training_mode(True)
        self._update_learning_rate(self.policy.optimizer)
        loss_fn = LOSSES[self.loss]
        losses = []
        for _ in range(gradient_steps):
            replay = self.replay_buffer.sample(batch_size, env=self._vec_normalize_env)  # type: ignore[union-attr]
            discounts = replay.discounts if replay.discounts is not None else self.gamma
            with torch.no_grad():
                next_q = self.q_net_target(replay.next_observations)
                if self.mask_target:  # no state is boxed in on all four sides, so a finite max remains
                    masks = action_masks(replay.next_observations.cpu(), self.encoding, self.movers, self.axes)
                    next_q = next_q.masked_fill(~masks.to(next_q.device), -torch.inf)
                next_q, _ = next_q.max(dim=1)
                target_q = replay.rewards + (1 - replay.dones) * discounts * next_q.reshape(-1, 1)
            current_q = torch.gather(self.q_net(replay.observations), dim=1, index=replay.actions.long())
            loss = loss_fn(current_q, target_q)
            losses.append(loss.item())
            self.policy.optimizer.zero_grad()
            loss.backward()
            if self.max_grad_norm is not None:
                torch.nn.utils.clip_grad_norm_(self.policy.parameters(), self.max_grad_norm)
            self.policy.optimizer.step()
        self._n_updates += gradient_steps
        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        self.logger.record("train/loss", np.mean(losses))


class RecorderCallback(BaseCallback):
    """Feeds every finished episode to the `EpisodeRecorder`, advances the per-episode epsilon, stops
    training when the recorder says so (budget, divergence, early stop), and takes the recorder's checkpoints
    at the start of a rollout, the point between two updates (`harness.core.checkpoint`)."""

    def __init__(self, recorder: EpisodeRecorder, schedule: EpisodeSchedule, evaluation: Any = None) -> None:
        super().__init__()
        self.recorder = recorder
        self.schedule = schedule
        self.evaluation = evaluation  # the periodic evaluation, whose state a checkpoint keeps too
        self._reward = 0.0

    def _on_rollout_start(self) -> None:
        if self.recorder.checkpoint_due(self.num_timesteps):
            state = {"model": sb3_state(self.model), "reward": self._reward}
            if self.evaluation is not None:
                state["periodic_eval"] = self.evaluation.state()
            self.recorder.checkpoint(state, self.num_timesteps)

    def resume(self, state: dict[str, Any]) -> None:
        """Put the model, the schedule and the episode in progress back where a checkpoint left them."""
        restore_sb3(self.model, state["model"])
        self.schedule.__dict__.update(self.model.exploration_schedule.__dict__)
        self.model.exploration_schedule = self.schedule  # the one the learner and this callback hold
        self._reward = state["reward"]

    def _on_step(self) -> bool:
        info = self.locals["infos"][0]
        self._reward += float(info.get("paper_reward", self.locals["rewards"][0]))
        self.model.exploration_rate = self.schedule.step()
        if not self.locals["dones"][0]:
            return not stop_requested()  # SIGINT: end after this step; the unfinished episode is not recorded
        stop = self.recorder.end_episode(
            timesteps=self.num_timesteps, steps=info["steps"], reward=self._reward,
            success=info["is_success"], collision=info["collision"], turns=info["turns"],
        )
        self._reward = 0.0
        self.model.exploration_rate = self.schedule.advance()
        return not (stop or stop_requested())


def build_model(config: ExperimentConfig, env: gym.Env, schedule: EpisodeSchedule) -> PaperDQN:
    """The Q-network of paper Fig. 3 / Table 1 (Flatten -> 128 ReLU -> 128 ReLU -> 4) inside `PaperDQN`."""
    dqn = config.dqn
    model = PaperDQN(
        "MlpPolicy", env, loss=dqn.loss, action_masking=config.aids.action_masking,
        mask_target=config.aids.mask_target, encoding=env.unwrapped.encoding,
        movers=env.unwrapped.n_movers > 0, axes=env.unwrapped.grid.obstacles.ndim, learning_rate=dqn.learning_rate,
        gamma=dqn.gamma, buffer_size=dqn.buffer_size, batch_size=dqn.batch_size,
        train_freq=(dqn.train_freq, dqn.train_freq_unit),
        gradient_steps=dqn.gradient_steps, learning_starts=dqn.learning_starts,
        target_update_interval=dqn.target_update_interval, tau=dqn.tau, max_grad_norm=dqn.max_grad_norm,
        n_steps=dqn.n_steps,
        policy_kwargs={"net_arch": list(config.policy.net_arch),
                       "activation_fn": ACTIVATIONS[config.policy.activation],
                       # one fused kernel instead of ~6 per parameter tensor: 15% of a step for this network
                       "optimizer_kwargs": {"fused": True, "eps": dqn.adam_eps}},
        seed=config.seed, device=config.device, verbose=config.verbose,
    )
    if config.policy.init == "glorot_uniform":
        glorot_init(model)
    model.exploration_schedule = schedule
    model.exploration_rate = schedule.value
    return model


def glorot_init(model: PaperDQN) -> None:
    """Keras' Dense default: Glorot-uniform weights, zero biases, in the online network; the target is a copy."""
    for layer in model.q_net.modules():
        if isinstance(layer, torch.nn.Linear):
            torch.nn.init.xavier_uniform_(layer.weight)
            torch.nn.init.zeros_(layer.bias)
    model.q_net_target.load_state_dict(model.q_net.state_dict())


def param_count(model: PaperDQN) -> int:
    """Trainable parameters of the online Q-network (the target network is a copy, not counted)."""
    return sum(p.numel() for p in model.q_net.parameters() if p.requires_grad)


class DQNLearner:
    """The recorder's view of a `PaperDQN` (`harness.core.recorder.Learner`).

    ``train_stats`` reads ``train/loss`` (the mean TD loss of the last ``train`` call) and ``train/learning_rate``
    from the model's SB3 logger, where SB3 records them, before SB3 clears them at its next ``dump_logs``.
    """

    STATS = ("train/loss", "train/learning_rate")

    def __init__(self, model: PaperDQN, schedule: EpisodeSchedule, evaluator: GreedyEvaluator) -> None:
        self.model = model
        self.schedule = schedule
        self.evaluator = evaluator
        self.blocked = evaluator.blocked if model.action_masking else None

    def _q(self, observations: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            return self.model.q_net(torch.as_tensor(observations, device=self.model.device)).cpu().numpy()

    def q_values(self) -> np.ndarray:
        return self.evaluator.q_values(self._q)  # chunk by chunk: a large map's observations do not fit at once

    def greedy_actions(self) -> np.ndarray | None:
        return argmax_actions(self.q_values(), self.blocked)

    def epsilon(self) -> float:
        return self.schedule.value

    def train_stats(self) -> dict[str, float]:
        logged = self.model.logger.name_to_value
        return {key: float(logged[key]) for key in self.STATS if key in logged}


def run(config: ExperimentConfig, env: gym.Env, evaluator: GreedyEvaluator,
        record: Callable[[DQNLearner], EpisodeRecorder], run_dir: Path) -> int:
    """Train DQN until the recorder stops it (with the periodic evaluation of ``eval_callback``); save
    ``model.zip``; return the parameter count."""
    schedule = EpisodeSchedule(config.exploration)
    model = build_model(config, env, schedule)
    recorder = record(DQNLearner(model, schedule, evaluator))
    model.set_logger(console_logger(config.verbose))  # the recorder writes the run's files
    evaluation = periodic_eval(config, run_dir, recorder.writers)
    callback = RecorderCallback(recorder, schedule, evaluation)
    resumed = recorder.resumed_state
    if resumed is not None:
        callback.model = model  # what init_callback sets in learn; restore needs it first
        callback.resume(resumed)
        if evaluation is not None:
            evaluation.restore(resumed["periodic_eval"])
        restore_rng(resumed["rng"])
    elif recorder.start_from is not None:  # harness train --from: a finished run's network and optimizer
        model.set_parameters(str(recorder.start_from), exact_match=True, device=model.device)
    # The recorder stops training at the end of an episode, as for Q-learning; SB3's own total_timesteps cap
    # would cut the last episode short and leave its steps out of episodes.csv and summary.json.
    model.learn(total_timesteps=10**12 - model.num_timesteps,
                callback=CallbackList([callback, *([evaluation] if evaluation else [])]),
                reset_num_timesteps=resumed is None)
    recorder.timesteps_run = model.num_timesteps  # a SIGINT's unfinished episode included
    model.save(run_dir / "model.zip")
    return param_count(model)
