"""Exploration schedules: epsilon as a function of the number of finished training episodes."""

from __future__ import annotations

from harness.config import ExplorationConfig


def epsilon_after(config: ExplorationConfig, episodes_done: int) -> float:
    """Epsilon for the episode that follows ``episodes_done`` finished episodes.

    exponential: ``max(final, initial * decay ** episodes_done)`` (the paper's Algorithm 1, "decaying").
    linear: from ``initial`` to ``final`` over ``decay_episodes`` episodes, then ``final``.
    """
    if config.schedule == "exponential":
        return max(config.final, config.initial * config.decay**episodes_done)
    fraction = min(1.0, episodes_done / config.decay_episodes)
    return config.initial + fraction * (config.final - config.initial)


class EpisodeSchedule:
    """A Stable-Baselines3 schedule (called with progress_remaining, which it ignores) that holds the
    current per-episode epsilon; `advance` moves it on at the end of every episode."""

    def __init__(self, config: ExplorationConfig) -> None:
        self.config = config
        self.episodes_done = 0
        self.value = epsilon_after(config, 0)

    def __call__(self, _progress_remaining: float) -> float:
        return self.value

    def advance(self) -> float:
        """Count one more finished episode; return the new epsilon."""
        self.episodes_done += 1
        self.value = epsilon_after(self.config, self.episodes_done)
        return self.value
