"""The greedy evaluation on an environment whose states cannot be listed (continuous actions and poses): one
deterministic rollout of the policy from the start, on a copy of the environment.

The grid's `harness.core.greedy.GreedyEvaluator` takes the greedy action of every state from one batched
evaluation and follows a table; here the learner hands over the policy itself (`Policy`: observation to action,
SB3's ``predict(..., deterministic=True)``) and the rollout steps a private copy of the run's environment from its
start for at most its time limit. The result reads as a grid rollout does (`RolloutPath`: ``steps``, ``turns``,
``success``, ``outcome``) and adds the continuous measures ``path_length`` (cells) and ``heading_change`` (rad).
"""

from __future__ import annotations

import copy
from collections.abc import Callable
from dataclasses import dataclass

import gymnasium as gym
import numpy as np

from envs.coverage import CoverageEnv
from harness.core.greedy import GreedyEvaluator

#: Steps of a rollout on an environment without a time limit.
DEFAULT_MAX_STEPS = 1000
#: A deterministic policy: one observation to one action.
Policy = Callable[[np.ndarray], np.ndarray]


@dataclass(frozen=True)
class RolloutPath:
    """A greedy rollout: ``path`` the robot's positions from S after each step; ``outcome`` goal, collision or
    timeout (the time limit ran out); ``steps`` the steps taken; ``turns`` the direction changes,
    ``path_length`` the distance travelled (cells) and ``heading_change`` the total absolute turning (rad), as
    the environment's ``info`` reports them."""

    path: list[tuple[float, float]]
    outcome: str
    steps: int
    turns: int
    path_length: float
    heading_change: float

    @property
    def success(self) -> bool:
        return self.outcome == "goal"


class PolicyRollout:
    """Rolls out a deterministic policy from the start of (a copy of) ``env``, an unwrapped environment.

    The copy is reset with seed 0 (on a map drawn at reset: the map of seed 0, the same every time) and
    stepped until it ends or ``max_steps`` steps (the environment's time limit) have run. The last rollout is
    kept: the same policy object (the learner hands out a new one after each update) is not rolled out again.
    """

    def __init__(self, env: gym.Env, max_steps: int) -> None:
        self.env = copy.deepcopy(env)
        self.env.render_mode = None
        self.max_steps = int(max_steps)
        self._last: tuple[Policy, RolloutPath] | None = None

    def rollout(self, policy: Policy) -> RolloutPath:
        """The rollout of ``policy`` from the start."""
        if self._last is not None and self._last[0] is policy:
            return self._last[1]
        observation, info = self.env.reset(seed=0)
        path = [tuple(info["position"])]
        outcome = "timeout"
        for _ in range(self.max_steps):
            observation, _, terminated, _, info = self.env.step(policy(observation))
            path.append(tuple(info["position"]))
            if terminated:
                outcome = "goal" if info["is_success"] else "collision"
                break
        result = RolloutPath(path, outcome, int(info["steps"]), int(info["turns"]), float(info["path_length"]),
                             float(info["heading_change"]))
        self._last = policy, result
        return result


def greedy_evaluator(env: gym.Env) -> GreedyEvaluator | PolicyRollout:
    """The greedy evaluation of a run on ``env`` (as `harness.core.environment.make_env` builds it): the grid's
    `GreedyEvaluator` over every state for discrete actions, a `PolicyRollout` for ``Box`` actions."""
    # A coverage state holds the covered cells too: too many to list, so a rollout, as on the continuous world.
    if isinstance(env.action_space, gym.spaces.Box) or isinstance(env.unwrapped, CoverageEnv):
        limit = env.spec.max_episode_steps if env.spec is not None else None
        return PolicyRollout(env.unwrapped, limit or DEFAULT_MAX_STEPS)
    return GreedyEvaluator(env.unwrapped)
