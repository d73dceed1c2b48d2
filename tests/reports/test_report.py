"""`harness report`: report.md and real PNG figures for a run folder and for a sweep folder."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import matplotlib.image
import pandas as pd
import pytest
from PIL import Image
from sweep_helpers import REPO, write_converging_spec, write_spec

from harness.cli import main
from harness.config.errors import ConfigError
from harness.config.schema import ExperimentConfig
from harness.reports import report
from harness.reports.report import km_figure, write_report
from harness.run.train import train
from harness.sweep import run_sweep

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def assert_png(path: Path, min_width: int = 300) -> None:
    assert path.read_bytes()[:8] == PNG_MAGIC
    image = matplotlib.image.imread(path)
    assert image.shape[1] >= min_width and image.shape[2] in (3, 4)
    assert image.std() > 0.05  # not a blank canvas


def assert_gif(path: Path, frames: int) -> None:
    with Image.open(path) as image:
        assert image.format == "GIF"
        assert image.n_frames == frames  # one per cell of the path
        assert image.size[0] >= 9 * 16


def test_run_report_writes_its_table_and_figures(tmp_path: Path) -> None:
    result = train(REPO / "experiments" / "m2-best.yaml", out=tmp_path / "run",
                   overrides={"budget.episodes": 30}, progress=False)
    path = write_report(result.run_dir)
    text = path.read_text()
    s = result.summary
    assert f"| final greedy path length | {s['final_greedy']['path_length']} | 20 |" in text
    assert f"| final greedy turns | {s['final_greedy']['turns']} | 6 |" in text
    assert f"| maximum steps | {s['max_steps']} | - |" in text
    for name in ("steps_per_episode.png", "greedy_paths.png"):
        assert f"]({name})" in text
        assert_png(result.run_dir / name)
    assert "](greedy_path.gif)" in text
    assert_gif(result.run_dir / "greedy_path.gif", frames=len(s["final_greedy"]["path"]))


def test_sweep_report_holds_the_trend_table_beside_the_paper_and_figures(tmp_path: Path) -> None:
    spec = write_spec(tmp_path, "report-sweep")
    run, final = run_sweep(spec, seeds=1, workers=1, overrides={"budget.episodes": 3}, out=tmp_path / "sweep",
                           progress=False)
    assert final.complete == 2
    path = write_report(run.sweep_dir)
    text = path.read_text()
    assert "2 cells x 1 seeds (2/2 runs complete)" in text
    assert "| dqn.learning_rate | seeds | converged |" in text
    assert "| 0.01 | 1 | 0/1 | No convergence | not reached | 640 |" in text
    assert "undecided: budget 3 ends before the paper's 640" in text  # not "we do not converge"
    assert text.startswith("# Sweep report: report-sweep (budget 3 episodes or 200000 timesteps)\n")
    assert (Path(run.sweep_dir) / "trend_table.md").read_text().startswith(
        "# report-sweep (budget 3 episodes or 200000 timesteps)\n")
    assert ("Convergence episode by `convergence.definition`: `greedy_window`, the first episode e such that the "
            "greedy policy reaches G after each of episodes e .. e+19.") in text
    definitions = text.split("## Every convergence definition", 1)[1]
    assert ("| dqn.learning_rate | seeds | first_success | first_greedy_success | greedy_window | training_window | "
            "stable_steps | paper |") in definitions
    # Three episodes of M1 reach G by no definition.
    assert "| 0.01 | 1 | 0/1: - | 0/1: - | 0/1: - | 0/1: - | 0/1: - | 640 |" in definitions
    assert "| 0.001 | 1 | 0/1: - | 0/1: - | 0/1: - | 0/1: - | 0/1: - | No convergence |" in definitions
    for name in ("steps_per_episode.png", "greedy_paths.png", "convergence_km.png"):
        assert_png(Path(run.sweep_dir) / name, min_width=600)
    assert "](convergence_km.png)" in text
    assert "counts the runs that did not converge as censored at the budget" in text
    # One animation per cell: the final greedy path of the cell's first seed.
    for cell in (0, 1):
        assert f"](greedy_cell-{cell}.gif)" in text
        path = json.loads((Path(run.sweep_dir) / f"cell-{cell}" / "seed-0" / "summary.json").read_text())[
            "final_greedy"]["path"]
        assert_gif(Path(run.sweep_dir) / f"greedy_cell-{cell}.gif", frames=len(path))


def lower_middle(episodes: list[int | None]) -> int | None:
    """The KM median where every run that did not converge is censored after the last convergence: the ceil(n/2)-th
    smallest convergence episode, or None when fewer than half of the n runs converged."""
    converged = sorted(e for e in episodes if e is not None)
    half = -(-len(episodes) // 2)
    return converged[half - 1] if len(converged) >= half else None


def test_sweep_report_draws_the_seeds_converged_by_episode_and_the_km_columns(tmp_path: Path) -> None:
    spec = write_converging_spec(tmp_path, "km-sweep")
    run, final = run_sweep(spec, workers=1, out=tmp_path / "sweep", progress=False)
    assert final.complete == 9
    sweep_dir = Path(run.sweep_dir)
    text = write_report(sweep_dir).read_text()
    table = pd.read_csv(sweep_dir / "trend_table.csv")
    assert {"km_median_episode", "km_ci_low", "km_ci_high"} <= set(table.columns)
    for cell, budget in enumerate((40, 20, 2)):
        paths = sorted((sweep_dir / f"cell-{cell}").glob("seed-*/summary.json"))
        summaries = [json.loads(path.read_text()) for path in paths]
        episodes = [s["convergence_episode"] for s in summaries]
        # A run that did not converge ran its whole budget, so it is censored after every convergence.
        assert all(s["episodes"] == budget for s, e in zip(summaries, episodes, strict=True) if e is None)
        row = table.iloc[cell]
        expected = lower_middle(episodes)
        assert (None if pd.isna(row["km_median_episode"]) else row["km_median_episode"]) == expected
        if expected is not None:
            assert row["km_ci_low"] <= expected
            assert pd.isna(row["km_ci_high"]) or expected <= row["km_ci_high"]
        assert row["converged_seeds"] == sum(e is not None for e in episodes)
    assert table["converged_seeds"][2] == 0  # no window of 3 fits in 2 episodes
    assert table.loc[2, ["km_median_episode", "km_ci_low", "km_ci_high"]].isna().all()
    assert_png(sweep_dir / "convergence_km.png", min_width=600)
    assert "## Seeds converged by episode (Kaplan-Meier)" in text
    assert "![seeds converged by episode](convergence_km.png)" in text
    assert "| budget.episodes | seeds | converged | convergence episode (95% CI) | KM median (95% CI) |" in text
    assert "| 2 | 3 | 0/3 | No convergence | not reached |" in text


def _km_sweep(budgets: tuple[int, ...]) -> SimpleNamespace:
    """A sweep as `km_figure` reads it: a spec name and cells with an index, a title and a config."""
    cells = [SimpleNamespace(index=i, title=f"budget.episodes={budget}",
                             config=ExperimentConfig.model_validate({"name": "km", "budget": {"episodes": budget}}))
             for i, budget in enumerate(budgets)]
    return SimpleNamespace(spec=SimpleNamespace(name="km"), cells=cells)


def _drawn_km_figure(monkeypatch: pytest.MonkeyPatch, summaries: dict, path: Path) -> Any:
    """`km_figure` of two cells (budgets 5 and 8) with ``summaries``; the figure, as it was when saved."""
    figures = []
    save = report._save
    monkeypatch.setattr(report, "_save", lambda fig, out: (figures.append(fig), save(fig, out)))
    km_figure(_km_sweep((5, 8)), summaries, path)
    (fig,) = figures
    return fig


def test_km_figure_says_so_when_no_run_converged(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    summaries = {(cell, seed): {"convergence_episode": None, "episodes": budget}
                 for cell, budget in enumerate((5, 8)) for seed in range(3)}
    fig = _drawn_km_figure(monkeypatch, summaries, tmp_path / "convergence_km.png")
    (ax,) = fig.axes
    assert [t.get_text() for t in ax.texts] == ["no run converged within the budget (6 runs)"]
    assert len(ax.get_lines()) == 0  # no flat curves drawn over one another
    assert_png(tmp_path / "convergence_km.png", min_width=600)


def test_km_figure_draws_the_curves_when_a_run_converged(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    summaries = {(0, 0): {"convergence_episode": 3, "episodes": 5},
                 (0, 1): {"convergence_episode": None, "episodes": 5},
                 (1, 0): {"convergence_episode": None, "episodes": 8}}
    fig = _drawn_km_figure(monkeypatch, summaries, tmp_path / "convergence_km.png")
    (ax,) = fig.axes
    assert len(ax.texts) == 0
    assert len(ax.get_lines()) == 2  # one step line per cell
    assert_png(tmp_path / "convergence_km.png", min_width=600)


def test_run_report_lists_every_definition_and_recomputes_an_old_summary(tmp_path: Path) -> None:
    result = train(REPO / "experiments" / "m1-qlearning.yaml", out=tmp_path / "q",
                   overrides={"budget.episodes": 40, "env.id": "GridNav-v0", "env.kwargs.map": "S..G",
                              "convergence.window": 3}, progress=False)
    episodes = result.summary["convergence"]["episodes"]
    assert episodes["first_success"] is not None  # the one-row map is solved within 40 episodes
    expected = [f"| convergence episode: `{name}` | {episodes[name] or 'No convergence'} | - |" for name in episodes]
    assert all(line in write_report(result.run_dir).read_text() for line in expected)
    # A summary.json from before the convergence block: the report recomputes it from episodes.csv.
    path = result.run_dir / "summary.json"
    old = json.loads(path.read_text())
    del old["convergence"], old["convergence_definition"]
    path.write_text(json.dumps(old))
    assert all(line in write_report(result.run_dir).read_text() for line in expected)


def test_report_of_a_folder_that_is_neither_is_one_error_line(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    with pytest.raises(ConfigError):
        write_report(tmp_path)
    assert main(["report", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"error: {tmp_path}: neither a sweep folder")


def test_report_command_runs_as_a_module(tmp_path: Path) -> None:
    result = train(REPO / "experiments" / "m1-qlearning.yaml", out=tmp_path / "q",
                   overrides={"budget.episodes": 20}, progress=False)
    done = subprocess.run([sys.executable, "-m", "harness", "report", str(result.run_dir)], capture_output=True,
                          text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert (result.run_dir / "report.md").exists()
