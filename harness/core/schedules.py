"""Exploration schedules: epsilon as a function of the number of finished training episodes or steps."""

from __future__ import annotations

from harness.config.schema import ExplorationConfig


def epsilon_after(config: ExplorationConfig, done: int) -> float:
    """Epsilon after ``done`` finished episodes (``decay_per: episode``) or environment steps (``step``).

    exponential: ``max(final, initial * decay ** done)`` (the paper's Algorithm 1, "decaying").
    linear: from ``initial`` to ``final`` over ``decay_episodes`` episodes (``decay_steps`` steps), then ``final``.
    """
    if config.schedule == "exponential":
        return max(config.final, config.initial * config.decay**done)
    span = config.decay_episodes if config.decay_per == "episode" else config.decay_steps
    fraction = min(1.0, done / span)
    return config.initial + fraction * (config.final - config.initial)


class EpisodeSchedule:
    """A Stable-Baselines3 schedule (called with progress_remaining, which it ignores) that holds the current
    epsilon; the learner calls `step` after every environment step and `advance` at the end of every episode, and
    the one that ``decay_per`` names moves epsilon on."""

    def __init__(self, config: ExplorationConfig) -> None:
        self.config = config
        self.per_step = config.decay_per == "step"
        self.episodes_done = 0
        self.steps_done = 0
        self.value = epsilon_after(config, 0)

    def __call__(self, _progress_remaining: float) -> float:
        return self.value

    def step(self) -> float:
        """Count one more environment step; return the epsilon for the next one."""
        self.steps_done += 1
        if self.per_step:
            self.value = epsilon_after(self.config, self.steps_done)
        return self.value

    def advance(self) -> float:
        """Count one more finished episode; return the new epsilon."""
        self.episodes_done += 1
        if not self.per_step:
            self.value = epsilon_after(self.config, self.episodes_done)
        return self.value
