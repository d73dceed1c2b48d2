"""Convergence as censored data: Kaplan-Meier medians, converged-fraction curves and log-rank tests (scipy).

A run that has not converged when its budget runs out is *right-censored* at that point: all we know is that its
convergence episode lies beyond it. Summarising only the runs that converged ("k/n: median over the k") hides
the n - k others and biases the median toward the early runs; the Kaplan-Meier (KM) estimator counts every run.

Units and conventions, for every function here:

- A run is one seed. Its *convergence episode* is an episode counted from 1 (``harness.core.metrics``), or None for
  a run that never converged. Its *censoring point* is the last episode it was observed through: the budget in
  episodes, or the run's own number of recorded episodes (`censoring_point`). Times may be in any one unit (the
  functions never look at what the numbers mean); `harness.reports.sota` passes environment steps to `logrank`.
- A convergence at or before the censoring point is an event at that episode; a run with None, or with an
  episode after its censoring point, is censored at the censoring point.
- S(e), the KM survival function, is the estimated fraction of runs *not yet converged* after episode e;
  ``scipy.stats.ecdf`` computes it as a right-continuous step function (it drops at each convergence episode).
- Empty answers are None (never NaN), so callers can print "-" and pandas writes an empty CSV cell.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Sequence
from typing import NamedTuple

import numpy as np
import scipy.stats

#: Slack when comparing S(e) with 1/2: the KM product (3/4 x 2/3, ...) lands on 1/2 only up to rounding.
_TOLERANCE = 1e-9


class KMMedian(NamedTuple):
    """The KM median convergence episode and the bounds of its confidence interval (None: not reached)."""

    median: float | None
    low: float | None
    high: float | None


class StepCurve(NamedTuple):
    """The fraction of runs converged by episode e, 1 - S(e), as a step curve to draw with ``where="post"``.

    ``episodes[0]`` is 0 (nothing converged yet); each later entry is a time at which a run converged or was
    censored, where the curve takes the value it holds until the next entry; the last is the largest censoring
    point (the curve is known up to the end of the longest budget, even when every run converged before it).
    ``low`` and ``high`` bound the curve pointwise at the confidence level asked (Greenwood's formula, as
    `km_median`).
    """

    episodes: np.ndarray
    fraction: np.ndarray
    low: np.ndarray
    high: np.ndarray


class LogRank(NamedTuple):
    """``scipy.stats.logrank`` of group A against group B: ``statistic`` is the signed normal z (positive when A
    converges more often than expected under "same curve", i.e. earlier than B; its square is the textbook
    chi-squared statistic) and ``pvalue`` the two-sided p-value."""

    statistic: float
    pvalue: float


def censoring_point(budget_episodes: int | None, recorded_episodes: int | None) -> int:
    """The episode a run is censored at: its recorded episode count where it recorded fewer than the budget (it
    stopped early: a budget of environment steps, a divergence) or where there is no episode budget
    (``budget.episodes: null``), else the budget in episodes. Either may be None (unknown), not both."""
    known = [value for value in (budget_episodes, recorded_episodes) if value is not None]
    if not known:
        raise ValueError("a run needs an episode budget or a recorded episode count to be censored")
    return int(min(known))


def _points(episodes: Sequence[int | None], budget: int | Sequence[int]) -> list[int]:
    """The censoring point of every run: ``budget`` itself, or its entry for that run."""
    points = [budget] * len(episodes) if isinstance(budget, int | np.integer) else list(budget)
    if len(points) != len(episodes):
        raise ValueError(f"{len(episodes)} convergence episodes but {len(points)} censoring points")
    return points


def _censored(episodes: Sequence[int | None], budget: int | Sequence[int]) -> scipy.stats.CensoredData:
    """``episodes`` as ``scipy.stats.CensoredData``, right-censored at ``budget`` (one point, or one per run)."""
    points = _points(episodes, budget)
    events = [e for e, point in zip(episodes, points, strict=True) if e is not None and e <= point]
    censored = [point for e, point in zip(episodes, points, strict=True) if e is None or e > point]
    return scipy.stats.CensoredData(uncensored=np.asarray(events, dtype=float),
                                    right=np.asarray(censored, dtype=float))


def _survival(data: scipy.stats.CensoredData, level: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Times, S at those times, and S's pointwise lower and upper confidence bounds there.

    The bounds are scipy's default, Greenwood's variance with a normal (linear) interval clipped to [0, 1]. Where
    that variance is undefined (S has reached 0: every run still at risk converged at once, as when all runs
    converge at one episode) scipy gives NaN; the band is then taken to be S itself, 0, since no run is left
    whose convergence could be in doubt.
    """
    sf = scipy.stats.ecdf(data).sf
    with warnings.catch_warnings():  # scipy warns on those NaN bounds; they are handled just below
        warnings.simplefilter("ignore", RuntimeWarning)
        band = sf.confidence_interval(confidence_level=level)
    low = np.where(np.isnan(band.low.probabilities), sf.probabilities, band.low.probabilities)
    high = np.where(np.isnan(band.high.probabilities), sf.probabilities, band.high.probabilities)
    return sf.quantiles, sf.probabilities, low, high


def _first_at_or_below_half(times: np.ndarray, survival: np.ndarray) -> float | None:
    """The quantile of the survival function at 1/2: the first time at which ``survival`` is at most 1/2."""
    reached = np.flatnonzero(survival <= 0.5 + _TOLERANCE)
    return float(times[reached[0]]) if len(reached) else None


def km_median(episodes: Sequence[int | None], budget: int | Sequence[int], level: float = 0.95) -> KMMedian:
    """The Kaplan-Meier median convergence episode of some runs, with its confidence interval at ``level``.

    ``episodes``: each run's convergence episode, None for never; ``budget``: the censoring point in episodes,
    one for every run or one per run (`censoring_point`). The median is the first episode e at which S(e) <= 1/2
    (the survival function's quantile at 1/2: Brookmeyer and Crowley 1982, lifelines' ``median_survival_time_``).
    Without censoring and with an even number of runs it is the lower of the two middle episodes, not their mean
    (runs converging at 100, 200, 300, 400: 200, where ``numpy.median`` says 250). The interval's low (high)
    bound is the first episode at which S's pointwise lower (upper) confidence bound is at most 1/2: inverting
    Greenwood's pointwise interval, as Brookmeyer and Crowley do.

    Returns None for the median where S never gets to 1/2 (fewer than half of the runs converged before being
    censored, all censored, no runs), and None for a bound the confidence band never takes to 1/2 (not reached
    within the budget). All runs converging at one episode e give (e, e, e); one run converging at e too.
    """
    if not len(episodes):
        return KMMedian(None, None, None)
    times, survival, low, high = _survival(_censored(episodes, budget), level)
    return KMMedian(_first_at_or_below_half(times, survival), _first_at_or_below_half(times, low),
                    _first_at_or_below_half(times, high))


def converged_fraction_curve(episodes: Sequence[int | None], budget: int | Sequence[int],
                             level: float = 0.95) -> StepCurve:
    """The fraction of runs converged by episode e, 1 - S(e), as a `StepCurve` from episode 0 to the largest
    censoring point, with its pointwise confidence band at ``level``. Arguments as `km_median`. No runs: the
    single point (0, 0)."""
    if not len(episodes):
        return StepCurve(*(np.zeros(1),) * 4)
    times, survival, low, high = _survival(_censored(episodes, budget), level)
    horizon = float(max(_points(episodes, budget)))
    if horizon > times[-1]:  # every run converged before the end of its budget: the curve holds its last value
        times, survival, low, high = (np.append(values, extra) for values, extra in
                                      ((times, horizon), (survival, survival[-1]), (low, low[-1]),
                                       (high, high[-1])))
    start = np.zeros(1)
    return StepCurve(np.concatenate((start, times)), np.concatenate((start, 1.0 - survival)),
                     np.concatenate((start, 1.0 - high)), np.concatenate((start, 1.0 - low)))


def logrank(a_episodes: Sequence[int | None], a_budget: int | Sequence[int], b_episodes: Sequence[int | None],
            b_budget: int | Sequence[int]) -> LogRank | None:
    """The log-rank test of "groups A and B converge along the same curve" (``scipy.stats.logrank``, two-sided).

    Each group is given as `km_median` takes it: its runs' convergence episodes (None: never) and censoring
    point(s). Returns None where the test is undefined, meaning "no evidence either way, not p = 1": a group
    with no runs; no convergence in either group (both curves stay at S = 1, the statistic is 0/0); or a variance
    of 0, where at every convergence one group had no run left at risk or every run still at risk converged at
    once (one run in each group converging at the same episode; one group censored before the other's first).
    """
    if not len(a_episodes) or not len(b_episodes):
        return None
    a, b = _censored(a_episodes, a_budget), _censored(b_episodes, b_budget)
    if a.num_censored() == len(a) and b.num_censored() == len(b):
        return None
    with np.errstate(divide="ignore", invalid="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        result = scipy.stats.logrank(a, b)
    statistic, pvalue = float(result.statistic), float(result.pvalue)
    if not (math.isfinite(statistic) and math.isfinite(pvalue)):
        return None
    return LogRank(statistic, pvalue)
