"""The trend table on hand-made run summaries: medians, convergence counts, the paper's columns, verdicts."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pandas as pd
import pytest
import scipy.stats
from conftest import REPO

from harness.core.survival import km_median
from harness.sweep import load_sweep
from harness.sweep.table import (
    KM_LINE,
    NO_CONVERGENCE,
    TABLE_COLUMNS,
    bootstrap_interval,
    comparison_markdown,
    comparison_table,
    convergence_text,
    definitions_markdown,
    definitions_table,
    to_csv_frame,
    to_markdown,
    trend_table,
    verdict,
)


def run(convergence: int | None, max_steps: int | None, min_steps: int | None, path_length: int = 16,
        turns: int = 2, wall: float | None = None) -> dict[str, Any]:
    """A summary as `harness train` writes it; the final greedy path reaches G exactly when the run converged."""
    return {"convergence_episode": convergence, "max_steps": max_steps, "min_steps": min_steps,
            "convergence_wall_seconds": wall,
            "final_greedy": {"success": convergence is not None, "path_length": path_length, "turns": turns}}


def table_lines(markdown: str) -> list[str]:
    """The Markdown table's lines (header, rule, rows), without the lines of text above it."""
    lines = markdown.splitlines()
    return lines[next(i for i, line in enumerate(lines) if line.startswith("|")):]


def summaries_of(cells: list[list[dict[str, Any]]]) -> dict[tuple[int, int], dict[str, Any]]:
    return {(cell, seed): s for cell, runs in enumerate(cells) for seed, s in enumerate(runs)}


@pytest.fixture
def sweep(tmp_path: Path):
    """Three zip cells; the paper converges in the first row only (like Table 3's rows 1 and 3)."""
    spec = tmp_path / "table.yaml"
    spec.write_text(f"""\
name: table
base: {REPO / 'experiments' / 'm1.yaml'}
params:
  dqn.learning_rate: [0.4, 0.2, 0.1]
  dqn.gamma: [0.4, 0.6, 0.7]
seeds: 5
paper:
  - {{convergence_episode: 640, max_steps: 108, min_steps: 18}}
  - {{convergence_episode: null, max_steps: 315, min_steps: 16}}
  - null
""", encoding="utf-8")
    return load_sweep(spec)


# Cell 0: 4 of 5 seeds converge (median of 100, 200, 300, 400 is 250); cell 1: 2 of 5 converge; cell 2: 2 of 4.
CELL_RUNS = [
    [run(100, 50, 16), run(200, 60, 18), run(None, 70, None), run(300, 80, 22), run(400, 90, 24)],
    [run(500, 300, 20), run(None, 310, None), run(None, 320, None), run(None, 330, None), run(700, 340, 30)],
    [run(None, 11, None), run(610, 13, 17), run(None, 15, None), run(650, 17, 19)],
]


@pytest.fixture
def table(sweep) -> pd.DataFrame:
    return trend_table(sweep, summaries_of(CELL_RUNS))


def test_medians_and_converged_seeds(table: pd.DataFrame) -> None:
    assert table["seeds"].tolist() == [5, 5, 4]
    assert table["converged_seeds"].tolist() == [4, 2, 2]
    assert table["convergence_episode"].tolist() == [250.0, 600.0, 630.0]
    assert table["max_steps"].tolist() == [70.0, 320.0, 14.0]
    # min_steps is the median over the seeds that have one (a run that never reached the goal has none).
    assert table["min_steps"].tolist() == [20.0, 25.0, 18.0]


def test_paper_columns_hold_each_rows_paper_numbers(table: pd.DataFrame) -> None:
    assert table["paper_convergence_episode"].tolist()[0] == 640
    assert pd.isna(table["paper_convergence_episode"].tolist()[1])
    assert table["paper_max_steps"].tolist()[:2] == [108, 315]
    assert table["paper_min_steps"].tolist()[:2] == [18, 16]
    assert table.loc[2, ["paper_convergence_episode", "paper_max_steps", "paper_min_steps"]].isna().all()


def test_csv_columns_are_the_swept_keys_then_the_table_columns(table: pd.DataFrame) -> None:
    frame = to_csv_frame(table)
    assert list(frame.columns) == ["dqn.learning_rate", "dqn.gamma", "seeds", "converged_seeds",
                                   "convergence_definition", "convergence_episode", "km_median_episode",
                                   "km_ci_low", "km_ci_high", "max_steps", "min_steps",
                                   "paper_convergence_episode", "paper_max_steps", "paper_min_steps",
                                   "greedy_success_rate", "path_length", "turns", "convergence_wall_seconds"]
    assert list(frame.columns)[2:] == list(TABLE_COLUMNS)
    assert frame["dqn.learning_rate"].tolist() == [0.4, 0.2, 0.1]
    assert frame["dqn.gamma"].tolist() == [0.4, 0.6, 0.7]


def test_a_cell_without_runs_has_zero_seeds(sweep) -> None:
    table = trend_table(sweep, summaries_of(CELL_RUNS[:1]))
    assert table["seeds"].tolist() == [5, 0, 0]
    assert table["converged_seeds"].tolist() == [4, 0, 0]
    assert table["convergence_episode"].isna().tolist() == [False, True, True]
    assert convergence_text(table.iloc[1]) == NO_CONVERGENCE


def test_bootstrap_interval_contains_the_median_and_is_deterministic() -> None:
    values = [100.0, 200.0, 300.0, 400.0, 520.0, 610.0]
    low, high = bootstrap_interval(values)
    assert 100.0 <= low <= 350.0 <= high <= 610.0
    assert low < high
    assert bootstrap_interval(values) == (low, high)
    other_low, other_high = bootstrap_interval(values, seed=1)
    assert other_low <= 350.0 <= other_high


def test_bootstrap_interval_of_identical_values_is_that_value() -> None:
    assert bootstrap_interval([640.0, 640.0, 640.0]) == (640.0, 640.0)


def test_bootstrap_interval_needs_two_values() -> None:
    assert bootstrap_interval([640.0]) is None
    assert bootstrap_interval([]) is None


def test_convergence_text_is_no_convergence_when_fewer_than_half_converge(table: pd.DataFrame) -> None:
    low, high = bootstrap_interval([100, 200, 300, 400])
    assert convergence_text(table.iloc[0]) == f"250 [{round(low, 1):g}, {round(high, 1):g}]"
    assert convergence_text(table.iloc[1]) == NO_CONVERGENCE  # 2 of 5
    assert convergence_text(table.iloc[2]).startswith("630 [")  # 2 of 4 is half: not fewer


def test_markdown_rows_give_ours_beside_the_paper(table: pd.DataFrame) -> None:
    lines = table_lines(to_markdown(table, ["dqn.learning_rate", "dqn.gamma"]))
    assert lines[0] == ("| dqn.learning_rate | dqn.gamma | seeds | converged | convergence episode (95% CI) | "
                        "KM median (95% CI) | paper | max steps | paper | min steps | paper | verdict | "
                        "final greedy reaches G | path / turns | s to converge |")
    assert len(lines) == 2 + 3
    row0, row1, row2 = ([c.strip() for c in line.strip("|").split("|")] for line in lines[2:])
    assert row0[:4] == ["0.4", "0.4", "5", "4/5"]
    assert row0[4] == convergence_text(table.iloc[0])
    assert row0[5] == "300 [100, -]"
    assert row0[6:11] == ["640", "70", "108", "20", "18"]
    assert row0[11] == "differs: we converge earlier (250 vs 640)"
    assert row1[:11] == ["0.2", "0.6", "5", "2/5", "No convergence", "not reached [500, -]", "No convergence", "320",
                         "315", "25", "16"]
    assert row1[11] == "agrees: neither converges"
    assert row2[3] == "2/4"
    assert row2[5] == "650 [610, -]"
    assert row2[6:12] == ["-", "14", "-", "18", "-", "-"]
    assert row2[12:] == ["50%", "16 / 2", "-"]


def test_km_columns_count_the_seeds_that_did_not_converge_as_censored_at_the_budget(table: pd.DataFrame) -> None:
    # Cell 0 (100, 200, never, 300, 400 in a budget of 1000): S = 0.8, 0.6, 0.4 after 100, 200, 300, so the KM
    # median is 300 where the median over the 4 that converged is 250. Cell 1: 2 of 5, S never reaches 1/2.
    # Cell 2 (never, 610, never, 650): S = 0.75, 0.5: 650, against 630 over the converged.
    assert table["km_median_episode"].tolist()[0] == 300.0
    assert table["km_median_episode"].isna().tolist() == [False, True, False]
    assert table["km_median_episode"].tolist()[2] == 650.0
    assert table["convergence_episode"].tolist() == [250.0, 600.0, 630.0]
    assert table["km_ci_low"].tolist() == [100.0, 500.0, 610.0]
    assert table["km_ci_high"].isna().all()  # 4 or 5 seeds: Greenwood's upper band stays above 1/2
    for (_, row), runs in zip(table.iterrows(), CELL_RUNS, strict=True):
        expected = km_median([r["convergence_episode"] for r in runs], 1000)  # m1.yaml: budget.episodes 1000
        assert [None if pd.isna(row[c]) else row[c] for c in ("km_median_episode", "km_ci_low", "km_ci_high")] == \
            list(expected)
    assert KM_LINE.strip() in to_markdown(table, ["dqn.learning_rate", "dqn.gamma"])


def test_km_columns_censor_a_run_at_its_own_episodes_without_an_episode_budget(tmp_path: Path) -> None:
    spec = tmp_path / "steps.yaml"
    spec.write_text(f"""\
name: steps
base: {REPO / 'experiments' / 'm1.yaml'}
params:
  dqn.learning_rate: [0.4]
set: {{budget.episodes: null, budget.timesteps: 5000}}
""", encoding="utf-8")
    runs = [run(100, 9, 9), run(None, 9, None), run(None, 9, None), run(200, 9, 9), run(300, 9, 9)]
    for summary, episodes in zip(runs, [400, 150, 160, 400, 400], strict=True):
        summary["episodes"] = episodes
    row = trend_table(load_sweep(spec), summaries_of([runs])).iloc[0]
    # S = 0.8 after 100; two censored at 150 and 160 leave 2 at risk at 200: S = 0.4 there.
    assert row["km_median_episode"] == 200.0
    assert row["convergence_episode"] == 200.0 and row["converged_seeds"] == 3


def verdict_of(sweep, runs: list[dict[str, Any]], paper_episode: int | None) -> str:
    """The verdict of cell 0 when its runs are ``runs`` and the paper reports ``paper_episode`` for it."""
    sweep.cells[0] = type(sweep.cells[0])(0, sweep.cells[0].values, sweep.cells[0].config,
                                          {"convergence_episode": paper_episode, "max_steps": 1, "min_steps": 1})
    return verdict(trend_table(sweep, summaries_of([runs])).iloc[0])


def test_verdict_words(sweep) -> None:
    converging = [run(600, 9, 9), run(640, 9, 9), run(660, 9, 9), run(700, 9, 9)]
    failing = [run(None, 9, None), run(None, 9, None), run(500, 9, 9)]
    assert verdict_of(sweep, converging, 650) == "consistent: the paper's episode lies in our interval"
    assert verdict_of(sweep, converging, 900) == "differs: we converge earlier (650 vs 900)"
    assert verdict_of(sweep, converging, 300) == "differs: we converge later (650 vs 300)"
    assert verdict_of(sweep, converging, None) == "differs: we converge, the paper does not"
    assert verdict_of(sweep, failing, 640) == "differs: the paper converges at 640, we do not"
    assert verdict_of(sweep, failing, None) == "agrees: neither converges"


def test_verdict_with_one_seed_equal_to_the_paper_is_consistent(sweep) -> None:
    assert verdict_of(sweep, [run(640, 9, 9)], 640) == "consistent: the paper's episode lies in our interval"
    assert verdict_of(sweep, [run(500, 9, 9)], 640) == "differs: we converge earlier (500 vs 640)"


def test_verdict_without_a_paper_row_is_a_dash(table: pd.DataFrame) -> None:
    assert verdict(table.iloc[2]) == "-"


def compare_run(convergence: int | None, success: bool, path_length: int, turns: int,
                wall: float) -> dict[str, Any]:
    return {"convergence_episode": convergence, "wall_seconds": wall, "optimal": {"path_length": 16, "turns": 2},
            "final_greedy": {"success": success, "path_length": path_length, "turns": turns}}


def test_comparison_table_of_the_section_4_4_configs() -> None:
    sweep = load_sweep(REPO / "sweeps" / "compare-m1.yaml")
    summaries = summaries_of([
        [compare_run(640, True, 16, 2, 10), compare_run(700, True, 18, 4, 12), compare_run(None, False, 3, 0, 11)],
        [compare_run(300, True, 20, 7, 5), compare_run(None, False, 4, 1, 6), compare_run(None, False, 5, 1, 7)],
        [compare_run(None, False, 2, 0, 1), compare_run(None, False, 2, 0, 1), compare_run(None, False, 2, 0, 2)],
    ])
    table = comparison_table(sweep, summaries)
    assert table["config"].tolist() == ["m1-paper", "m1-dqn-classic", "m1-qlearning", "planner optimum (BFS)"]
    assert table["algo"].tolist() == ["dqn", "dqn", "qlearning", "planner"]
    assert table["converged_seeds"].tolist()[:3] == [2, 1, 0]
    assert table["convergence_episode"].tolist()[:2] == [670.0, 300.0]
    assert table["success_rate"].tolist()[:3] == pytest.approx([2 / 3, 1 / 3, 0.0])
    assert table["path_length"].tolist()[:2] == [17.0, 20.0]  # medians over the seeds whose greedy path succeeds
    assert table["turns"].tolist()[:2] == [3.0, 7.0]
    assert table["wall_seconds"].tolist()[:3] == [11.0, 6.0, 1.0]
    assert table.loc[3, ["path_length", "turns"]].tolist() == [16, 2]
    assert table["paper_convergence_episode"].tolist()[:2] == [640, 300]
    assert table["paper_turns"].tolist()[:2] == [2, 7]

    lines = table_lines(comparison_markdown(table))
    assert lines[0] == ("| config | algo | converged | convergence episode | KM median (95% CI) | log-rank p vs "
                        "first | paper | greedy success | path length | turns | paper turns | optimal paths | "
                        "s to converge | wall s |")
    rows = [[c.strip() for c in line.strip("|").split("|")] for line in lines[2:]]
    assert table["optimal_paths"].tolist()[:3] == [1, 0, 0]  # only (16 steps, 2 turns) matches the optimum
    # KM: 640, 700, never in 1000 episodes: S = 2/3, 1/3, so 700; 300, never, never: S = 2/3, never 1/2.
    assert table["km_median_episode"][0] == 700.0 and pd.isna(table["km_median_episode"][1])
    assert rows[0] == ["m1-paper", "dqn", "2/3", "670", "700 [640, -]", "-", "640", "67%", "17", "3", "2", "1/3",
                       "-", "11"]
    p_classic = table["logrank_p"].tolist()[1]
    assert rows[1][:7] == ["m1-dqn-classic", "dqn", "1/3", NO_CONVERGENCE, "not reached [300, -]",
                           f"{p_classic:.3g}", "300"]
    assert rows[2][:8] == ["m1-qlearning", "qlearning", "0/3", NO_CONVERGENCE, "not reached",
                           f"{table['logrank_p'][2]:.3g}", "-", "0%"]
    assert rows[3] == ["planner optimum (BFS)", "planner", "-", "-", "-", "-", "-", "-", "16", "2", "-", "-", "-",
                       "-"]
    # logrank_p: each config against the first (the paper's), by scipy on the runs censored at 1000 episodes.
    paper = scipy.stats.CensoredData(uncensored=[640, 700], right=[1000])
    expected = [scipy.stats.logrank(scipy.stats.CensoredData(uncensored=[300], right=[1000, 1000]), paper).pvalue,
                scipy.stats.logrank(scipy.stats.CensoredData(right=[1000, 1000, 1000]), paper).pvalue]
    assert pd.isna(table["logrank_p"][0]) and pd.isna(table["logrank_p"][3])  # the first row, the planner
    assert table["logrank_p"].tolist()[1:3] == pytest.approx(expected)
    assert "log-rank p: the log-rank test of each row's convergence episodes" in comparison_markdown(table)
    assert "against the first row's, m1-paper;" in comparison_markdown(table)


def test_final_greedy_columns_are_medians_over_the_seeds_that_reach_the_goal() -> None:
    sweep = load_sweep(REPO / "sweeps" / "m1.yaml")
    runs = [run(30, 50, 16, path_length=16, turns=2, wall=4.0), run(50, 60, 16, path_length=18, turns=4, wall=8.0),
            run(None, 90, None, path_length=3, turns=0)]
    table = trend_table(sweep, summaries_of([runs]))
    first = table.iloc[0]
    assert first["greedy_success_rate"] == 2 / 3
    assert first["path_length"] == 17.0
    assert first["turns"] == 3.0
    assert first["convergence_wall_seconds"] == 6.0


def test_markdown_of_a_sweep_without_paper_rows_has_no_paper_columns() -> None:
    sweep = load_sweep(REPO / "sweeps" / "smoke.yaml")
    table = trend_table(sweep, summaries_of([[run(12, 40, 20, wall=3.04)], [run(None, 200, None)]]))
    lines = table_lines(to_markdown(table, ["dqn.learning_rate"]))
    assert lines[0] == ("| dqn.learning_rate | seeds | converged | convergence episode (95% CI) | KM median (95% CI) | "
                        "max steps | min steps | final greedy reaches G | path / turns | s to converge |")
    assert [c.strip() for c in lines[2].strip("|").split("|")] == ["0.01", "1", "1/1", "12", "12 [12, 12]", "40",
                                                                   "20", "100%", "16 / 2", "3"]
    assert [c.strip() for c in lines[3].strip("|").split("|")] == ["0.001", "1", "0/1", "No convergence",
                                                                   "not reached", "200", "-", "0%", "- / -", "-"]


# --- the convergence definition -------------------------------------------------------------------------------


def test_table_names_the_definition_above_the_markdown_and_in_a_csv_column(table: pd.DataFrame) -> None:
    assert to_csv_frame(table)["convergence_definition"].tolist() == ["greedy_window"] * 3
    lines = to_markdown(table, ["dqn.learning_rate", "dqn.gamma"]).splitlines()
    assert lines[0] == ("Convergence episode by `convergence.definition`: `greedy_window`, the first episode e such "
                        "that the greedy policy reaches G after each of episodes e .. e+19.")
    assert lines[1] == ""


def test_table_follows_a_definition_set_for_every_cell(tmp_path: Path) -> None:
    spec = tmp_path / "chosen.yaml"
    spec.write_text(f"""\
name: chosen
base: {REPO / 'experiments' / 'm1.yaml'}
params:
  dqn.learning_rate: [0.4]
set: {{convergence.definition: training_window, convergence.window: 10, convergence.fraction: 0.8}}
""", encoding="utf-8")
    table = trend_table(load_sweep(spec), summaries_of([[run(336, 50, 16), run(517, 60, 18)]]))
    assert to_csv_frame(table)["convergence_definition"].tolist() == ["training_window"]
    assert table["convergence_episode"].tolist() == [426.5]
    assert to_markdown(table, ["dqn.learning_rate"]).splitlines()[0] == (
        "Convergence episode by `convergence.definition`: `training_window`, the first episode e such that at "
        "least 80% of training episodes e .. e+9 reach G.")


def test_comparison_table_names_the_definition() -> None:
    sweep = load_sweep(REPO / "sweeps" / "compare-m1.yaml")
    table = comparison_table(sweep, summaries_of([[compare_run(640, True, 16, 2, 10)]] * 3))
    assert table["convergence_definition"].tolist()[:3] == ["greedy_window"] * 3
    assert comparison_markdown(table).splitlines()[0].startswith(
        "Convergence episode by `convergence.definition`: `greedy_window`, the first episode e such that")
    assert "_definition_text" not in to_csv_frame(table).columns


def with_block(episodes: dict[str, int | None]) -> dict[str, Any]:
    """A summary with the ``convergence`` block `harness train` writes since every definition is computed."""
    return {**run(episodes["greedy_window"], 50, 16), "convergence": {"definition": "greedy_window", "window": 20,
                                                                      "fraction": 0.9, "tolerance": 0.1,
                                                                      "episodes": episodes}}


def block(first: int | None, greedy: int | None, window: int | None, training: int | None,
          stable: int | None) -> dict[str, int | None]:
    return {"first_success": first, "first_greedy_success": greedy, "greedy_window": window,
            "training_window": training, "stable_steps": stable}


def test_definitions_table_counts_converged_seeds_and_medians_per_definition(sweep) -> None:
    summaries = summaries_of([
        [with_block(block(300, 320, 640, None, None)), with_block(block(336, 350, 700, 800, None)),
         with_block(block(517, None, None, None, None))],
        [with_block(block(None, None, None, None, None))],
    ])
    table = definitions_table(sweep, summaries)
    assert table["seeds"].tolist() == [3, 1, 0]
    assert table["first_success_converged"].tolist() == [3, 0, 0]
    assert table["first_success_episode"].tolist()[0] == 336.0
    assert table["first_greedy_success_episode"].tolist()[0] == 335.0
    assert table["greedy_window_converged"].tolist()[:2] == [2, 0]
    assert table["stable_steps_seeds"].tolist() == [3, 1, 0]
    lines = definitions_markdown(table, ["dqn.learning_rate", "dqn.gamma"]).splitlines()
    assert lines[0] == ("| dqn.learning_rate | dqn.gamma | seeds | first_success | first_greedy_success | "
                        "greedy_window | training_window | stable_steps | paper |")
    cells = [[c.strip() for c in line.strip("|").split("|")] for line in lines[2:]]
    assert cells[0] == ["0.4", "0.4", "3", "3/3: 336", "2/3: 335", "2/3: 670", "1/3: 800", "0/3: -", "640"]
    assert cells[1] == ["0.2", "0.6", "1", "0/1: -", "0/1: -", "0/1: -", "0/1: -", "0/1: -", NO_CONVERGENCE]
    assert cells[2] == ["0.1", "0.7", "0", "-", "-", "-", "-", "-", "-"]


def test_definitions_table_recomputes_old_summaries_from_their_curves(sweep) -> None:
    # Summaries from before the convergence block; the first stored success curves, the second did not.
    steps = [100, 40, 30] + [16] * 21  # near the minimum (16 x 1.1) from episode 4 on
    curves = {(0, 0): {"steps": steps, "success": [0, 1] + [1] * 22, "greedy_success": [0, 0, 1] + [1] * 21},
              (0, 1): {"steps": steps, "greedy_success": [0] * 24}, (0, 2): {}}
    summaries = {(0, 0): run(3, 100, 16), (0, 1): run(None, 100, 16), (0, 2): run(None, 100, 16)}
    table = definitions_table(sweep, summaries, curves)
    row = table.iloc[0]
    assert (row["first_success_seeds"], row["first_success_converged"], row["first_success_episode"]) == (1, 1, 2.0)
    assert (row["greedy_window_seeds"], row["greedy_window_converged"], row["greedy_window_episode"]) == (2, 1, 3.0)
    # From episode 2 every window of 20 holds at least 18 near-minimum episodes; from episode 1 only 17.
    assert (row["stable_steps_seeds"], row["stable_steps_episode"]) == (1, 2.0)
    cells = [c.strip() for c in definitions_markdown(table, ["dqn.learning_rate", "dqn.gamma"]).splitlines()[2]
             .strip("|").split("|")]
    assert cells[3:8] == ["1/1: 2", "1/2: 3", "1/2: 3", "1/1: 1", "1/1: 2"]
