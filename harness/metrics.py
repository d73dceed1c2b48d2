"""The paper's evaluation measures (section 4.2), each defined once.

Episodes are numbered from 1, as the paper counts them ("converged at the 640th episode").
"""

from __future__ import annotations

from collections.abc import Sequence

from envs.planning import count_turns

__all__ = ["convergence_episode", "count_turns", "max_steps", "min_steps"]


def convergence_episode(greedy_success: Sequence[bool], window: int) -> int | None:
    """The first episode e (1-based) such that the greedy rollouts after episodes e, e+1, ..., e+window-1 all
    reach the goal; None if no such run of ``window`` consecutive successes exists."""
    if window < 1:
        raise ValueError("window must be >= 1")
    run = 0
    for index, success in enumerate(greedy_success):
        run = run + 1 if success else 0
        if run == window:
            return index - window + 2
    return None


def max_steps(steps: Sequence[int]) -> int | None:
    """The paper's "Maximum Steps": the length of the longest training episode (None when there are none)."""
    return max(steps) if len(steps) else None


def min_steps(steps: Sequence[int], success: Sequence[bool]) -> int | None:
    """The paper's "Minimum Steps": the length of the shortest successful training episode (None if none)."""
    lengths = [n for n, ok in zip(steps, success, strict=True) if ok]
    return min(lengths) if lengths else None
