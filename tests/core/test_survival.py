"""harness/core/survival.py: Kaplan-Meier medians, converged-fraction curves and log-rank tests on hand-made runs whose
answers are worked out by hand (Greenwood's variance, the log-rank's observed minus expected)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.stats

from harness.core.survival import KMMedian, censoring_point, converged_fraction_curve, km_median, logrank
from harness.reports import audit

Z = scipy.stats.norm.ppf(0.975)


def greenwood_upper(survival: float, at_risk_and_converged: list[tuple[int, int]]) -> float:
    """S + z se(S), se by Greenwood's formula over (at risk, converged) at each convergence so far."""
    return survival + Z * survival * math.sqrt(sum(d / (n * (n - d)) for n, d in at_risk_and_converged))


def test_km_median_of_four_uncensored_runs_is_the_first_episode_where_half_converged() -> None:
    # S = 3/4, 1/2, 1/4, 0 after episodes 100, 200, 300, 400: S first reaches 1/2 at 200 (numpy.median says 250).
    median, low, high = km_median([100, 200, 300, 400], budget=1000)
    assert median == 200.0
    # Lower bound: S - z se at episode 100 is 0.75 - 1.96 x 0.217 = 0.33 <= 1/2 already.
    assert 0.75 - (greenwood_upper(0.75, [(4, 1)]) - 0.75) < 0.5
    assert low == 100.0
    # Upper bound: S + z se is 0.99 at 200 and 0.67 at 300, both above 1/2; at 400 S is 0 (no run left).
    assert greenwood_upper(0.5, [(4, 1), (3, 1)]) > 0.5
    assert greenwood_upper(0.25, [(4, 1), (3, 1), (2, 1)]) > 0.5
    assert high == 400.0
    assert low <= median <= high


def test_fewer_than_half_converged_leaves_the_median_empty() -> None:
    km = km_median([500, None, None, None, 700], budget=1000)  # S = 0.8, 0.6: never at or below 1/2
    assert km.median is None
    assert km.high is None
    assert km.low == 500.0  # but the interval's lower bound is reached: S - z se = 0.45 after 500
    assert 0.8 - (greenwood_upper(0.8, [(5, 1)]) - 0.8) < 0.5


def test_censoring_moves_the_median_away_from_the_median_over_converged_runs() -> None:
    episodes = [100, 200, None, 300, 400]
    converged = [e for e in episodes if e is not None]
    assert np.median(converged) == 250.0  # the tables' "4/5: median over the 4"
    assert km_median(converged, budget=1000).median == 200.0  # the 4 alone, as if the fifth never ran
    km = km_median(episodes, budget=1000)  # S = 0.8, 0.6, 0.4 after 100, 200, 300: the fifth run counts
    assert km.median == 300.0
    assert km.low == 100.0 and km.high is None  # S + z se = 0.2 + 1.96 x 0.179 = 0.55 > 1/2 even after 400
    assert km.low <= km.median


def test_each_run_can_have_its_own_censoring_point() -> None:
    # Two runs censored at 150 leave 2 at risk at 200: S = 0.8 x 1/2 = 0.4 there.
    assert km_median([100, 200, 300, None, None], budget=[1000, 1000, 1000, 150, 150]).median == 200.0
    assert km_median([100, 200, 300, None, None], budget=1000).median == 300.0  # S = 0.8, 0.6, 0.4


def test_a_convergence_after_the_censoring_point_is_censored() -> None:
    assert km_median([999], budget=1000) == KMMedian(999.0, 999.0, 999.0)
    assert km_median([1001], budget=1000) == KMMedian(None, None, None)


@pytest.mark.parametrize(("episodes", "budget", "expected"), [
    ([], 1000, KMMedian(None, None, None)),  # no runs
    ([None, None, None], 1000, KMMedian(None, None, None)),  # all censored
    ([640, 640, 640], 1000, KMMedian(640.0, 640.0, 640.0)),  # all converge at one episode
    ([7], 10, KMMedian(7.0, 7.0, 7.0)),  # one run that converged
    ([None], 10, KMMedian(None, None, None)),  # one run that did not
])
def test_km_median_edge_cases(episodes: list[int | None], budget: int, expected: KMMedian) -> None:
    assert km_median(episodes, budget) == expected


def test_km_median_refuses_censoring_points_that_do_not_match_the_runs() -> None:
    with pytest.raises(ValueError, match="2 convergence episodes but 3 censoring points"):
        km_median([1, 2], budget=[10, 10, 10])


def test_censoring_point_is_the_budget_or_the_runs_own_episodes_when_fewer() -> None:
    assert censoring_point(1000, 1000) == 1000
    assert censoring_point(1000, 312) == 312  # stopped early (a step budget, a divergence)
    assert censoring_point(None, 412) == 412  # budget.episodes: null
    assert censoring_point(1000, None) == 1000
    with pytest.raises(ValueError):
        censoring_point(None, None)


def test_converged_fraction_curve_is_one_minus_the_survival_function() -> None:
    curve = converged_fraction_curve([100, 200, None], budget=1000)
    assert curve.episodes.tolist() == [0.0, 100.0, 200.0, 1000.0]
    assert curve.fraction == pytest.approx([0.0, 1 / 3, 2 / 3, 2 / 3])
    assert np.all(curve.low <= curve.fraction) and np.all(curve.fraction <= curve.high)
    # The band at 100: 1/3 -+ z sqrt((2/3)^2 / (3 x 2)), clipped to [0, 1].
    half_width = Z * (2 / 3) * math.sqrt(1 / 6)
    assert curve.low[1] == pytest.approx(max(0.0, 1 / 3 - half_width))
    assert curve.high[1] == pytest.approx(1 / 3 + half_width)
    # Every run converged before its budget: the curve holds its last value up to the longest budget.
    done = converged_fraction_curve([100, 200], budget=[1000, 800])
    assert done.episodes.tolist() == [0.0, 100.0, 200.0, 1000.0]
    assert done.fraction.tolist() == [0.0, 0.5, 1.0, 1.0]
    empty = converged_fraction_curve([], budget=1000)
    assert empty.episodes.tolist() == [0.0] and empty.fraction.tolist() == [0.0]


def test_logrank_of_one_run_each_by_hand() -> None:
    # At episode 1: 2 at risk, 1 converges (A's): expected 1/2 in A, variance 1/4, z = (1 - 1/2) / (1/2) = 1.
    test = logrank([1], 2, [None], 2)
    assert test.statistic == pytest.approx(1.0)
    assert test.pvalue == pytest.approx(2 * scipy.stats.norm.sf(1.0))


def test_logrank_separates_clearly_different_groups_and_not_identical_ones() -> None:
    early = [10, 20, 30, 40, 50, 60, 70, 80]
    late = [None, None, None, None, 90, 95, None, None]
    different = logrank(early, 100, late, 100)
    assert different.pvalue < 0.001
    assert different.statistic > 0  # A converges earlier than "same curve" expects
    assert logrank(late, 100, early, 100).statistic == pytest.approx(-different.statistic)
    same = logrank(early, 100, list(early), 100)
    assert same.statistic == 0.0
    assert same.pvalue == pytest.approx(1.0)


def test_logrank_is_none_where_it_is_undefined() -> None:
    assert logrank([None, None], 100, [None], 100) is None  # no convergence in either group
    assert logrank([], 100, [10], 100) is None  # an empty group
    assert logrank([100], 1000, [100], 1000) is None  # both converge at once, no one else at risk: variance 0
    assert logrank([None], 10, [100], 1000) is None  # A was censored before B's only convergence
    assert logrank([None, None], 100, [10, None], 100) is not None  # one group all censored is fine


# --- harness analyze audit's table cell (harness.reports.audit) ------------------------------------------------


def test_audit_cells_give_the_km_median_beside_the_median_over_converged_seeds() -> None:
    cell = audit.CellResult("literal", {}, "GridNav-M1-v0", None)
    cell.episodes["greedy_window"] = [100, 200, None, 300, 400]
    cell.episodes["first_success"] = [None] * 5
    cell.censored_at = [1000] * 5
    cell.greedy_success = [True] * 5
    low, high = cell.interval("greedy_window")
    assert audit.cell_text(cell, "greedy_window") == (f"4/5: 250 [{audit._num(low)}, {audit._num(high)}]; "
                                                      "KM 300 [100, -]")
    assert audit.cell_text(cell, "first_success") == "0/5"
    cell.episodes["training_window"] = [100, None, None, None, 400]
    assert audit.cell_text(cell, "training_window").endswith("; KM not reached")
