"""The paper's evaluation measures (section 4.2), each defined once.

Episodes are numbered from 1, as the paper counts them ("converged at the 640th episode"). Every convergence
definition is a pure function of a run's ``episodes.csv`` columns that returns the episode, or None for never.
Its argument names are the columns it reads (``steps``, ``success``, ``greedy_success``) and the
``convergence.*`` keys it takes (``window``, ``fraction``, ``tolerance``), so that `convergence_summary` can call
every one of them from the same rows.
"""

from __future__ import annotations

import inspect
from collections import deque
from collections.abc import Callable, Mapping, Sequence
from typing import Any, Protocol

from envs.planning import count_turns
from harness.config.registry import CONVERGENCE_NAMES, DECIDED_AT_END

__all__ = [
    "CONVERGENCE_DEFINITIONS", "DECIDED_AT_END", "ConvergenceWatch", "convergence_episode", "convergence_episodes",
    "convergence_summary", "count_turns", "describe", "first_greedy_success", "first_success", "greedy_window",
    "max_steps", "min_steps", "stable_steps", "training_window",
]

#: Slack when comparing an episode's length with (1 + tolerance) x min_steps, so that a bound such as
#: 1.15 x 20 = 22.999999999999996 in floating point still admits 23 steps.
_ROUNDING = 1e-9


class ConvergenceParams(Protocol):
    """The ``convergence`` config section (`harness.config.schema.ConvergenceConfig`), as the metrics read it."""

    definition: str
    window: int
    fraction: float
    tolerance: float


def _check(window: int, fraction: float) -> None:
    if window < 1:
        raise ValueError("window must be >= 1")
    if not 0 < fraction <= 1:
        raise ValueError("fraction must be in (0, 1]")


def _first_window(flags: Sequence[bool], window: int, fraction: float) -> int | None:
    """The first episode e such that at least ``fraction`` of the flags of episodes e .. e+window-1 are true
    (only complete windows count); None if there is none."""
    _check(window, fraction)
    hits = 0
    for index, flag in enumerate(flags):
        hits += bool(flag)
        if index >= window:
            hits -= bool(flags[index - window])
        # hits / window, not fraction * window: 7 / 10 >= 0.7 holds in floating point, 7 >= 0.7 * 10 does not.
        if index >= window - 1 and hits / window >= fraction:
            return index - window + 2
    return None


def first_success(success: Sequence[bool]) -> int | None:
    """``first_success``: the first training episode (with exploration) that reaches the goal; None if none does.

    The paper's section 4.2 reading: "how many times the agent was able to find the path to the target"."""
    return _first_window(success, 1, 1.0)


def first_greedy_success(greedy_success: Sequence[bool]) -> int | None:
    """``first_greedy_success``: the first episode e after which the greedy policy (no exploration) reaches the
    goal; None if it never does."""
    return _first_window(greedy_success, 1, 1.0)


def greedy_window(greedy_success: Sequence[bool], window: int) -> int | None:
    """``greedy_window``: the first episode e such that the greedy rollouts after episodes e, e+1, ..., e+window-1
    all reach the goal; None if no such run of ``window`` consecutive successes exists."""
    return _first_window(greedy_success, window, 1.0)


#: The name this definition had before there were five; kept for callers of the old name.
convergence_episode = greedy_window


def training_window(success: Sequence[bool], window: int, fraction: float) -> int | None:
    """``training_window``: the first episode e such that at least a fraction ``fraction`` (p, in (0, 1]) of the
    training episodes e .. e+window-1 reach the goal; None if no such window exists. p = 1 asks for ``window``
    successes in a row; a window must lie inside the run."""
    return _first_window(success, window, fraction)


def stable_steps(steps: Sequence[int], success: Sequence[bool], tolerance: float, window: int,
                 fraction: float) -> int | None:
    """``stable_steps``: the first episode e from which the training episodes' length stays near the minimum.

    An episode is *near the minimum* when it reaches the goal in at most (1 + ``tolerance``) x ``min_steps`` steps,
    ``min_steps`` being the run's shortest successful episode. ``stable_steps`` is the first episode e such that
    every complete window of ``window`` episodes that starts at e or later (the last one ends at the run's last
    episode) has at least a fraction ``fraction`` of near-minimum episodes. None when no episode succeeds, the run
    is shorter than a window, or the last window falls short.

    Why this reading: the paper judges stabilisation by eye on the steps-per-episode curves (Figs. 7 and 9), where
    an isolated long or failed episode of the residual exploration (epsilon's floor) does not undo a flat curve;
    with ``window`` = 1 and ``fraction`` = 1 it is the strict reading (every episode from e to the end is a
    near-minimum success). A failed episode is never near the minimum, however short (a collision ends it early).
    It needs the whole run: a later window can move it, so early stop cannot use it.
    """
    _check(window, fraction)
    if tolerance < 0:
        raise ValueError("tolerance must be >= 0")
    best = min_steps(steps, success)
    if best is None or len(steps) < window:
        return None
    bound = (1 + tolerance) * best + _ROUNDING
    near = [bool(ok) and n <= bound for n, ok in zip(steps, success, strict=True)]
    # Walk the windows backwards from the last one; e is the start of the earliest of the trailing good windows.
    hits = sum(near[len(near) - window:])
    start = None
    for first in range(len(near) - window, -1, -1):
        if first < len(near) - window:
            hits += near[first] - near[first + window]
        if hits / window < fraction:
            break
        start = first + 1
    return start


#: ``convergence.definition`` -> the function computing it. Its arguments are named after ``episodes.csv`` columns
#: and ``convergence.*`` keys.
CONVERGENCE_DEFINITIONS: dict[str, Callable[..., int | None]] = {
    "first_success": first_success,
    "first_greedy_success": first_greedy_success,
    "greedy_window": greedy_window,
    "training_window": training_window,
    "stable_steps": stable_steps,
}

if tuple(CONVERGENCE_DEFINITIONS) != CONVERGENCE_NAMES:  # the config's names (the bottom layer) and the functions
    raise ImportError("CONVERGENCE_DEFINITIONS and harness.config.registry.CONVERGENCE_NAMES differ")

_PARAMS = ("window", "fraction", "tolerance")


def convergence_episodes(columns: Mapping[str, Sequence[Any]], params: ConvergenceParams) -> dict[str, int | None]:
    """Every definition's episode from a run's columns (``steps``, ``success``, ``greedy_success``); a definition
    whose columns are missing (an old run's stored curves) is left out."""
    values = {key: getattr(params, key) for key in _PARAMS}
    out = {}
    for name, function in CONVERGENCE_DEFINITIONS.items():
        arguments = inspect.signature(function).parameters
        if all(arg in values or arg in columns for arg in arguments):
            out[name] = function(**{arg: values[arg] if arg in values else columns[arg] for arg in arguments})
    return out


def convergence_summary(rows: Sequence[Mapping[str, Any]], params: ConvergenceParams) -> dict[str, Any]:
    """The ``convergence`` block of ``summary.json``: the chosen definition, its parameters, and every
    definition's episode (None for never) from a run's ``episodes.csv`` rows."""
    columns = {key: [row[key] for row in rows] for key in ("steps", "success", "greedy_success")}
    return {"definition": params.definition, **{key: getattr(params, key) for key in _PARAMS},
            "episodes": convergence_episodes(columns, params)}


def describe(params: ConvergenceParams) -> str:
    """The chosen definition in words, its parameters filled in (for the tables' heading line)."""
    w, p, t = params.window, params.fraction, params.tolerance
    return {
        "first_success": "the first training episode that reaches G",
        "first_greedy_success": "the first episode after which the greedy policy reaches G",
        "greedy_window": f"the first episode e such that the greedy policy reaches G after each of episodes "
                         f"e .. e+{w - 1}",
        "training_window": f"the first episode e such that at least {p:.0%} of training episodes e .. e+{w - 1} "
                           f"reach G",
        "stable_steps": f"the first episode e from which every window of {w} training episodes has at least {p:.0%} "
                        f"reaching G in at most {1 + t:g} x min_steps steps",
    }[params.definition]


class ConvergenceWatch:
    """Whether a run has converged so far by one definition, in O(1) per episode (for early stop).

    After the rows of episodes 1 .. n, `converged` equals ``CONVERGENCE_DEFINITIONS[definition](...) is not None``
    on those rows. Not defined for `DECIDED_AT_END` definitions.
    """

    def __init__(self, params: ConvergenceParams) -> None:
        if params.definition in DECIDED_AT_END:
            raise ValueError(f"{params.definition} is decided only at the end of a run")
        windowed = params.definition in ("greedy_window", "training_window")
        self.column = "success" if params.definition in ("first_success", "training_window") else "greedy_success"
        self.window = params.window if windowed else 1
        self.fraction = params.fraction if params.definition == "training_window" else 1.0
        self._recent: deque[bool] = deque(maxlen=self.window)
        self._hits = 0  # true flags in _recent
        self.converged = False

    def update(self, row: Mapping[str, Any]) -> bool:
        """Take one episode's row; return whether the run has converged."""
        if len(self._recent) == self.window:
            self._hits -= self._recent[0]
        flag = bool(row[self.column])
        self._recent.append(flag)
        self._hits += flag
        if not self.converged and len(self._recent) == self.window:
            self.converged = self._hits / self.window >= self.fraction
        return self.converged


def max_steps(steps: Sequence[int]) -> int | None:
    """The paper's "Maximum Steps": the length of the longest training episode (None when there are none)."""
    return max(steps) if len(steps) else None


def min_steps(steps: Sequence[int], success: Sequence[bool]) -> int | None:
    """The paper's "Minimum Steps": the length of the shortest successful training episode (None if none)."""
    lengths = [n for n, ok in zip(steps, success, strict=True) if ok]
    return min(lengths) if lengths else None
