"""Built-in names: a command's CONFIG or SPEC argument that names no file resolves to a shipped experiment config or
sweep spec (`harness.config.builtins`), from any folder; ``harness list`` prints them."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from conftest import EXPERIMENTS, REPO

from harness.cli import main
from harness.config.builtins import builtin_files, data_root, experiment_file, first_sentence, sweep_file
from harness.config.errors import ConfigError
from harness.config.loader import load_config
from harness.sweep.spec import load_sweep
from harness.sweep.workers import SweepRun


@pytest.fixture
def elsewhere(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """A working folder outside the repository, where ``experiments/`` and ``sweeps/`` are not."""
    monkeypatch.chdir(tmp_path)
    return tmp_path


def test_a_checkout_reads_the_repository_folders() -> None:
    assert data_root() == REPO
    assert [b.name for b in builtin_files("experiment")][:8] == [
        "m1", "m1-best", "m1-dqn-classic", "m1-qlearning", "m2", "m2-best", "m2-dqn-classic", "m2-qlearning"]
    assert len(builtin_files("experiment")) == len(list(EXPERIMENTS.rglob("*.yaml")))


def test_a_name_resolves_to_the_shipped_file_from_another_folder(elsewhere: Path) -> None:
    assert experiment_file("m2-best") == REPO / "experiments" / "m2-best.yaml"
    assert experiment_file("sota/m1-ppo") == REPO / "experiments" / "sota" / "m1-ppo.yaml"
    assert sweep_file("tune-sota/m2-ppo") == REPO / "sweeps" / "tune-sota" / "m2-ppo.yaml"
    config = load_config("m2-best", {"budget.episodes": 3})
    assert (config.name, config.budget.episodes, config.env.id) == ("m2-best", 3, "GridNav-M2-v0")


def test_an_existing_file_wins_over_a_name(elsewhere: Path) -> None:
    (elsewhere / "m2-best").write_text("name: mine\nalgo: qlearning\n", encoding="utf-8")
    assert experiment_file("m2-best") == Path("m2-best")
    assert load_config("m2-best").name == "mine"


def test_a_path_stays_a_path(elsewhere: Path) -> None:
    assert experiment_file("m2-best.yaml") == Path("m2-best.yaml")  # missing: the reader says so, as before
    assert experiment_file("configs/m2-best") == Path("configs/m2-best")
    with pytest.raises(ConfigError, match="file not found"):
        load_config("m2-best.yaml")


def test_an_unknown_name_lists_the_close_ones(elsewhere: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["check", "m2-bst"]) == 2
    assert capsys.readouterr().err == ("error: m2-bst: is neither a file nor the name of a built-in experiment "
                                       "(harness list prints them); did you mean m2-best or m1-best?\n")
    with pytest.raises(ConfigError) as caught:
        sweep_file("nothing-like-it")
    assert caught.value.line() == ("error: nothing-like-it: is neither a file nor the name of a built-in sweep "
                                   "(harness list prints them).")


def test_a_name_of_the_other_kind_says_which_command_takes_it(elsewhere: Path) -> None:
    with pytest.raises(ConfigError) as caught:
        experiment_file("smoke")
    assert caught.value.line() == ("error: smoke: is a built-in sweep, not an experiment config (harness sweep "
                                   "smoke runs it).")
    with pytest.raises(ConfigError) as caught:
        load_sweep("m2-best")
    assert caught.value.line() == ("error: m2-best: is a built-in experiment config, not a sweep spec (harness "
                                   "train m2-best runs it).")


def test_harness_check_takes_a_name(elsewhere: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["check", "m1-qlearning"]) == 0
    assert capsys.readouterr().out.startswith("name: m1-qlearning\nseed: 0\n")


def test_a_builtin_sweep_loads_its_experiments_beside_it(elsewhere: Path) -> None:
    sweep = load_sweep("smoke", {"budget.episodes": 4})
    assert sweep.source == REPO / "sweeps" / "smoke.yaml"
    assert [c.config.dqn.learning_rate for c in sweep.cells] == [0.01, 0.001]
    assert {c.config.budget.episodes for c in sweep.cells} == {4}


def test_a_sweep_folder_records_the_file_a_name_resolved_to(elsewhere: Path) -> None:
    run = SweepRun("smoke", {}, str(elsewhere / "runs" / "smoke"), None, 1)
    (elsewhere / "runs" / "smoke").mkdir(parents=True)
    run.save(load_sweep("smoke"))
    meta = json.loads((elsewhere / "runs" / "smoke" / "sweep.json").read_text(encoding="utf-8"))
    assert meta["spec"] == str(REPO / "sweeps" / "smoke.yaml")
    assert run.resume_command().startswith("harness sweep smoke --out ")


def test_first_sentence_keeps_abbreviations_and_shortens() -> None:
    text = "# Tabular Q-learning (Eq. 1) on M1, see Fig. 5. More here.\n# Next line.\nname: x\n"
    assert first_sentence(text, "#") == "Tabular Q-learning (Eq. 1) on M1, see Fig. 5."
    long = "# " + " ".join(["word"] * 40) + ".\n"
    assert first_sentence(long, "#") == " ".join(["word"] * 13) + " ..."
    assert first_sentence("name: x\n", "#") == ""


def test_harness_list_prints_names_and_descriptions(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["list"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0] == f"experiments in {REPO / 'experiments'} (harness train NAME, harness check NAME):"
    assert "  m1                                     The paper's final setting (Table 2) on map M1." in lines
    assert f"sweeps in {REPO / 'sweeps'} (harness sweep NAME; a spec with ranges: harness tune NAME):" in lines
    assert any(line.startswith("  smoke  ") and "A tiny sweep for CI" in line for line in lines)
    maps = lines[lines.index(next(line for line in lines if line.startswith("maps in "))):]
    assert [line.split()[0] for line in maps[1:] if line] == ["m1", "m2", "m1-dynamic", "m2-dynamic",
                                                              "m1-3d", "m2-3d"]
    assert maps[1] == "  m1          M1: 9x9 obstacle-rich structured layout (paper section 4.1, Fig. 5)."


def test_harness_list_prints_one_section(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["list", "maps"]) == 0
    out = capsys.readouterr().out
    assert out.startswith("maps in ") and "experiments in" not in out and len(out.splitlines()) == 7


def test_a_search_by_name_records_the_file_it_ran(elsewhere: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = elsewhere / "runs" / "tune"
    assert main(["tune", "tune-m2", "--trials", "1", "--seeds", "1", "--set", "budget.episodes=1",
                 "--out", str(out)]) == 0
    marker = json.loads((out / "tune.json").read_text(encoding="utf-8"))
    assert marker == {"name": "tune-m2", "spec": str(REPO / "sweeps" / "tune-m2.yaml")}
    assert (out / "best.yaml").is_file()
