"""``harness analyze sota`` (`harness.reports.sota`): the statistics on known values, and the report
from real (tiny) sweeps, with the tuned learners beside the untuned ones."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import scipy.stats
import yaml
from conftest import REPO

from harness.cli import main
from harness.reports import sota
from harness.sweep import run_sweep


def test_iqm_is_the_mean_of_the_middle_half() -> None:
    assert float(sota.iqm(np.array([0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 100.0]))) == pytest.approx(3.5)


def test_probability_of_improvement_counts_pairs_where_fewer_steps_win() -> None:
    assert sota.improvement([0.1, 0.2], [0.5, 0.6]) == 1.0  # every x below every y
    assert sota.improvement([1.0, 1.0], [1.0, 1.0]) == 0.5  # ties count half
    assert sota.improvement([0.1, 0.9], [0.5, 0.5]) == 0.5


def test_stratified_interval_brackets_the_pooled_iqm() -> None:
    rng = np.random.default_rng(1)
    maps = [rng.uniform(0.0, 0.4, 10), rng.uniform(0.5, 1.0, 10)]
    low, high = sota.stratified_interval(maps, sota.pooled_iqm)
    point = float(sota.pooled_iqm(*maps))
    assert 0.0 <= low < point < high <= 1.0


def test_tuned_learners_are_named_apart() -> None:
    assert sota.display_name("m2-maskable-ppo") == "MaskablePPO"
    assert sota.display_name("m2-maskable-ppo", tuned=True) == "MaskablePPO (tuned)"
    assert sota.display_name("m2-maskable-ppo-tuned", tuned=True) == "MaskablePPO (tuned)"
    assert sota.display_name("m1-paper-tuned", tuned=True) == "paper's DQN (tuned)"


def learner(name: str, converged_at: list[int | None], episodes: list[int | None],
            censored_at: list[int]) -> object:
    """A learner of 1,000 steps with the given runs (steps to converge, convergence episode, censoring episode)."""
    runs = sota.Learner(name, "GridNav-M1-v0", 1000)
    runs.converged_at, runs.episodes, runs.censored_at = converged_at, episodes, censored_at
    runs.converged = [at is not None for at in converged_at]
    runs.steps = [at / 1000 if at is not None else 1.0 for at in converged_at]
    n = len(converged_at)
    runs.success, runs.path_length, runs.turns, runs.seconds = [False] * n, [None] * n, [None] * n, [1.0] * n
    return runs


def test_learner_table_gives_the_km_median_episode_and_the_log_rank_against_the_paper() -> None:
    paper = learner("paper literal", [None, None, 900, None], [None, None, 40, None], [44, 45, 40, 46])
    fast = learner("PPO", [100, 150, 200, None], [12, 20, 31, None], [12, 20, 31, 140])
    lines = sota.learner_table([paper, fast], {"path_length": 3, "turns": 0}, paper)
    assert "| KM median episode [95% CI] | log-rank p vs paper literal (steps) |" in lines[0]
    rows = [[c.strip() for c in line.strip("|").split("|")] for line in lines[2:]]
    # The paper's: 1 of 4 converged, S = 3/4 at episode 40: not reached. PPO's: S = 3/4, 1/2 at episodes 12, 20.
    assert rows[0][4:6] == ["not reached", "-"]
    assert rows[1][4].startswith("20 [12, ")
    # The log-rank is on steps to converge, every run that did not converge censored at the 1,000-step budget.
    expected = scipy.stats.logrank(scipy.stats.CensoredData(uncensored=[100, 150, 200], right=[1000]),
                                   scipy.stats.CensoredData(uncensored=[900], right=[1000] * 3)).pvalue
    assert rows[1][5] == f"{expected:.3g}"
    assert rows[2][:6] == ["planner optimum", "-", "-", "-", "-", "-"]
    assert sota.learner_table([fast], {"path_length": 3, "turns": 0})[2].split(" | ")[5] == "-"  # no paper learner


def tiny_sweep(folder: Path, name: str, configs: list[Path]) -> Path:
    spec = folder / f"{name}.yaml"
    spec.write_text(yaml.safe_dump({"name": name, "mode": "configs", "configs": [str(c) for c in configs],
                                    "seeds": 2, "set": {"budget.episodes": None, "budget.timesteps": 1500}}))
    out = folder / "runs" / name
    run_sweep(spec, out=out, progress=False)
    return out


def test_the_report_puts_tuned_learners_beside_the_map_s_others(tmp_path: Path) -> None:
    """One real sweep read twice: as the map's learners and as its tuned ones (named apart by --tuned)."""
    base = tiny_sweep(tmp_path, "sota-m1", [REPO / "experiments" / "m1-qlearning.yaml",
                                            REPO / "experiments" / "sota" / "m1-qlearning-masked.yaml"])
    out = tmp_path / "report" / "sota.md"
    out.parent.mkdir()
    assert main(["analyze", "sota", str(base), "--tuned", str(base), "--out", str(out)]) == 0
    text = out.read_text()
    rows = [line.split(" | ")[0] for line in text.splitlines() if line.startswith("| Q-learning")]
    both = ["| Q-learning", "| Q-learning (masked)", "| Q-learning (tuned)", "| Q-learning (masked) (tuned)"]
    assert rows == both + both[:2] + both[2:]  # the pooled table, then one table per folder
    assert text.count("### sota-m1 (GridNav-M1-v0)") == 2
    assert text.count("| KM median episode [95% CI] | log-rank p vs paper literal (steps) |") == 2
    for png in ("sota-m1.png", "sota-profiles.png"):
        assert (out.parent / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_the_report_refuses_a_tuned_folder_per_map_mismatch(tmp_path: Path,
                                                            capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["analyze", "sota", str(tmp_path / "a"), str(tmp_path / "b"), "--tuned", str(tmp_path / "c")]) == 2
    assert "one per map" in capsys.readouterr().err


def test_the_tuning_table_reads_a_real_search(tmp_path: Path) -> None:
    from harness.sweep.tune import tune

    spec = tmp_path / "tune-sota-m2-qlearning.yaml"
    spec.write_text(yaml.safe_dump({"name": "tune-sota-m2-qlearning",
                                    "base": str(REPO / "experiments" / "m2-qlearning.yaml"),
                                    "params": {"qlearning.alpha": {"low": 0.05, "high": 0.5}},
                                    "seeds": 1, "set": {"budget.episodes": None, "budget.timesteps": 500}}))
    tune_dir, study = tune(spec, trials=2, out=tmp_path / "tune-sota-m2-qlearning-tune")
    header, _, row = sota.tuning_table([tune_dir])
    assert header.startswith("| learner | trials (complete / pruned / failed)")
    cells = row.strip("| ").split(" | ")
    assert cells[:3] == ["Q-learning (tuned)", "2 / 0 / 0", f"{study.best_value:.0f}"]
    assert cells[3] == f"alpha {study.best_params['qlearning.alpha']:.3g}"


# --- rliable's definitions (Agarwal et al. 2021), on values worked out by hand -------------------------------


def test_the_pooled_iqm_is_rliable_s_aggregate_iqm_over_every_run_of_every_map() -> None:
    """rliable's ``aggregate_iqm``: ``trim_mean(scores, 0.25)`` over all runs of all tasks, not a mean of per-map
    IQMs. Pooled and sorted, 0 .1 .2 .3 .5 .6 .7 1: the middle half .2 .3 .5 .6, mean 0.4 (per map: 0.15, 0.65)."""
    maps = [np.array([0.0, 0.1, 0.2, 0.3]), np.array([0.5, 0.6, 0.7, 1.0])]
    assert float(sota.pooled_iqm(*maps)) == pytest.approx(0.4)


def test_the_probability_of_improvement_is_rliable_s_with_fewer_steps_better() -> None:
    """rliable's ``probability_of_improvement``: per map U / (n m), ties counted half, then the mean over maps.
    Map 1: 0.1 and 0.2 beat both 0.5s, 0.9 neither: 4/6. Map 2: each 0.3 ties 0.3 and beats 0.6: 3/4."""
    point, low, high = sota.improvement_interval([([0.1, 0.2, 0.9], [0.5, 0.5]), ([0.3, 0.3], [0.3, 0.6])])
    assert point == pytest.approx((4 / 6 + 3 / 4) / 2)
    assert low <= point <= high


def test_the_stratified_interval_resamples_each_map_on_its_own() -> None:
    """rliable's ``StratifiedBootstrap``: every resample keeps each map's number of runs. Maps [0, 0.1] and [1, 1]:
    a resample's pooled IQM is (max of map 1's two draws + 1) / 2, 0.5 (a quarter of the draws) or 0.55; a
    bootstrap of the four runs as one sample would also draw four from map 1 and fall to 0.05."""
    low, high = sota.stratified_interval([[0.0, 0.1], [1.0, 1.0]], sota.pooled_iqm)
    assert (low, high) == pytest.approx((0.5, 0.55))


def test_the_performance_profile_counts_the_runs_converged_within_tau() -> None:
    """rliable's ``create_performance_profile`` of the steps to converge: the share of runs at or under tau; a run
    that never converged (steps 1.0, the whole budget) counts at no tau."""
    steps, converged = np.array([0.2, 0.5, 1.0, 1.0]), np.array([True, True, True, False])
    profile = sota.performance_profile(steps, converged, np.array([0.0, 0.2, 0.49, 0.5, 1.0]))
    assert profile.tolist() == [0.0, 0.25, 0.25, 0.5, 0.75]
