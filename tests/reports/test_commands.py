"""``harness analyze``: the subcommands are built from one table (`harness.reports.commands.ANALYSES`), and each
of them parses its command line and runs on tiny real folders (tabular Q-learning, a few seconds in all)."""

from __future__ import annotations

import argparse
from pathlib import Path

import pytest
import yaml
from conftest import REPO

from harness.cli import main
from harness.reports import commands
from harness.sweep import run_sweep
from harness.sweep.tune import tune


def _sweep(folder: Path, name: str, data: dict) -> Path:
    spec = folder / f"{name}.yaml"
    spec.write_text(yaml.safe_dump({"name": name, "seeds": 2, **data}), encoding="utf-8")
    out = folder / "runs" / name
    run_sweep(spec, out=out, progress=False)
    return out


@pytest.fixture(scope="module")
def folders(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """One tiny folder of each kind the analyses read: a one-cell Q-learning sweep on M1 (budgets in episodes
    and in steps both set, for the reports that read either), the same on the dynamic M1, a one-map robustness
    sweep and a labelled one, the runs folder the ablation reads, a reference learner's folder and a one-trial
    search."""
    root = tmp_path_factory.mktemp("analyze")
    qlearning = str(REPO / "experiments" / "m1-qlearning.yaml")
    budget = {"budget.episodes": 20, "budget.timesteps": 2000}
    base = _sweep(root, "m1", {"mode": "configs", "configs": [qlearning], "set": budget})
    dynamic = _sweep(root, "dynamic-m1", {"mode": "configs", "configs": [qlearning],
                                          "set": {**budget, "env.id": "GridNav-Dynamic-M1-v0"}})
    robust = _sweep(root, "robust", {"base": qlearning, "mode": "grid", "seeds": 1,
                                     "set": {**budget, "env.id": "GridNav-v0"},
                                     "params": {"env.kwargs.map": ["random:9x9:0.25:0"]}})
    ablation = _sweep(root, "ablation", {"base": qlearning, "mode": "zip", "seeds": 1, "set": budget,
                                         "labels": ["literal"], "params": {"qlearning.alpha": [0.1]}})
    runs = root / "ablation-runs"
    runs.mkdir()
    (runs / "best").symlink_to(base)
    for name in ("ablation-m1", "ablation-m2"):
        (runs / name).symlink_to(ablation)
    (runs / "robust").symlink_to(robust)
    spec = root / "tune-sota-m2-qlearning.yaml"
    spec.write_text(yaml.safe_dump({"name": "tune-sota-m2-qlearning",
                                    "base": str(REPO / "experiments" / "m2-qlearning.yaml"),
                                    "params": {"qlearning.alpha": {"low": 0.05, "high": 0.5}},
                                    "seeds": 1, "set": {"budget.episodes": None, "budget.timesteps": 200}}))
    tune(spec, trials=1, out=root / "tune-runs" / "tune-sota-m2-qlearning-tune")
    (root / "out").mkdir()
    return {"root": root, "base": base, "dynamic": dynamic, "ablation": runs, "tune_spec": spec,
            "tune_runs": root / "tune-runs", "reference": root / "reference"}


def command_lines(f: dict[str, Path]) -> dict[str, list[str]]:
    """One command line per subcommand, on the `folders`, each writing under the fixture's root."""
    out = f["root"] / "out"
    base, ref = str(f["base"]), str(f["reference"])
    return {
        "audit": ["audit", base, "--grid", base, "--tables", base, "--qlearning-tables", base,
                  "--out", str(out / "audit.md")],
        "sota": ["sota", base, "--tuned", base, "--out", str(out / "sota.md")],
        "ablation": ["ablation", "--runs", str(f["ablation"]), "--out", str(out / "ablation" / "ablation.md")],
        "crosscheck-reference": ["crosscheck-reference", str(REPO / "tests" / "reference" / "qlearning.py"),
                                 "--env-id", "GridNav-M1-v0", "--seeds", "2", "--episodes", "40", "--out", ref],
        "crosscheck": ["crosscheck", f"m1-qlearning={base},{ref}", "--out", str(out / "crosscheck.md"),
                       "--figure", str(out / "crosscheck.png")],
        "tuned-configs": ["tuned-configs", str(f["tune_spec"]), "--runs", str(f["tune_runs"]),
                          "--out", str(out / "tuned")],
        "engines": ["engines", f"m1={base},{base}", "--out", str(out / "engines.md")],
        "dynamic": ["dynamic", str(f["dynamic"]), "--out", str(out / "dynamic.md")],
    }


#: What each subcommand writes (under the fixture's ``out``), and a line of it.
WRITES = {"audit": ("audit.md", "### m1"), "sota": ("sota.md", "## Both maps"),
          "ablation": ("ablation/ablation.md", "| map size | maps converged |"),
          "crosscheck": ("crosscheck.md", "### m1-qlearning"), "tuned-configs": ("tuned/m2-qlearning.yaml", "name:"),
          "engines": ("engines.md", "| m1 | all finished | `first_success` |"),
          "dynamic": ("dynamic.md", "### dynamic-m1 (GridNav-Dynamic-M1-v0)")}


def analyze_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="harness")
    commands.add_parser(parser.add_subparsers(dest="command"))
    return parser


def test_the_subcommands_are_the_table_s_entries() -> None:
    parser = analyze_parser()
    analyze = parser._subparsers._group_actions[0].choices["analyze"]
    choices = analyze._subparsers._group_actions[0].choices
    assert list(choices) == [a.name for a in commands.ANALYSES] == [
        "audit", "sota", "ablation", "crosscheck-reference", "crosscheck", "tuned-configs", "engines", "dynamic"]
    for analysis in commands.ANALYSES:
        assert choices[analysis.name].description == analysis.description


def test_a_bad_argument_of_a_table_entry_is_refused_by_its_type(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as stop:
        analyze_parser().parse_args(["analyze", "crosscheck-reference", "ref.py", "--env-id", "X", "--seeds", "2",
                                     "--out", "o", "--workers", "0"])
    assert stop.value.code == 2
    assert "expected a number >= 1 or 'auto', got '0'" in capsys.readouterr().err


# The table's order runs the reference before the cross-check that reads it.
@pytest.mark.parametrize("analysis", commands.ANALYSES, ids=lambda a: a.name)
def test_each_subcommand_parses_and_runs_on_tiny_folders(analysis: commands.Analysis, folders: dict[str, Path],
                                                         capsys: pytest.CaptureFixture[str]) -> None:
    if analysis.name == "crosscheck" and not (folders["reference"] / "seed-1.csv").exists():
        main(["analyze", *command_lines(folders)["crosscheck-reference"]])  # run alone (-k crosscheck)
    argv = command_lines(folders)[analysis.name]
    args = analyze_parser().parse_args(["analyze", *argv])
    assert args.analyze is analysis.handler
    assert main(["analyze", *argv]) == 0
    if analysis.name == "crosscheck-reference":
        assert sorted(p.name for p in folders["reference"].glob("seed-*.csv")) == ["seed-0.csv", "seed-1.csv"]
        return
    path, line = WRITES[analysis.name]
    written = folders["root"] / "out" / path
    assert line in written.read_text(encoding="utf-8")
    assert f"wrote {written}" in capsys.readouterr().out or analysis.name == "crosscheck"
