"""The ``harness`` command line: ``train`` and ``check``, their overrides, and every class of bad input."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
from pathlib import Path

import pytest
import yaml
from conftest import REPO, tiny_dqn

from harness.cli import main
from harness.config.learner_table import ALGORITHMS
from harness.config.loader import load_config, validate
from harness.config.schema import ExperimentConfig

EXPERIMENTS = sorted((REPO / "experiments").glob("*.yaml"))
#: A DQN run on M1 of 5 episodes with a small replay buffer.
TINY = tiny_dqn(5)


def _write(path: Path, data: dict | str) -> Path:
    path.write_text(data if isinstance(data, str) else yaml.safe_dump(data), encoding="utf-8")
    return path


def _with(**sections) -> dict:
    return {**TINY, **sections}


def without_time(path: Path) -> list[list[str]]:
    """The rows of an episodes.csv, as written, without the wall_seconds column."""
    with path.open(newline="") as handle:
        rows = list(csv.reader(handle))
    drop = rows[0].index("wall_seconds")
    return [row[:drop] + row[drop + 1:] for row in rows]


# --- bad input: exit code 2, one error line, no traceback, no run folder -----------------------------------

BAD_FILES = {
    "malformed_yaml": ("name: x\ndqn: {learning_rate: 0.1}}\nseed: 1\n", "", "malformed YAML at line 2, column 26."),
    "not_a_mapping": ("- name\n- x\n", "", "expected a YAML mapping"),
    "missing_name": ({"budget": {"episodes": 5}}, "name", "required key is missing."),
    "unknown_key": (_with(dqn={"lerning_rate": 0.1}), "dqn.lerning_rate",
                    "unknown key; did you mean dqn.learning_rate?"),
    "unknown_top_level_key": (_with(colour="red"), "colour", "unknown key."),
    "wrong_type": (_with(dqn={"batch_size": "many"}), "dqn.batch_size", "valid integer"),
    "wrong_type_in_list": (_with(policy={"net_arch": [64, "wide"]}), "policy.net_arch.1", "valid integer"),
    "out_of_range": (_with(exploration={"initial": 1.5}), "exploration.initial", "less than or equal to 1"),
    "out_of_range_seed": (_with(seed=-3), "seed", "greater than or equal to 0"),
    "unknown_algorithm": (_with(algo="sacc"), "algo", "unknown algorithm 'sacc'"),
    "unknown_activation": (_with(policy={"activation": "swish"}), "policy.activation", "unknown activation"),
    "unknown_loss": (_with(dqn={"loss": "l1"}), "dqn.loss", "unknown loss 'l1'"),
    "unknown_schedule": (_with(exploration={"schedule": "cosine"}), "exploration.schedule", "'exponential'"),
    "unknown_env_id": (_with(env={"id": "GridNav-M9-v0"}), "env.id", "unknown environment id 'GridNav-M9-v0'"),
    "not_a_gridnav_env": (_with(env={"id": "CartPole-v1"}), "env.id", "not a GridNav environment"),
    "missing_map_file": (_with(env={"id": "GridNav-v0", "kwargs": {"map": "maps/none.txt"}}), "env.kwargs.map",
                         "map file not found"),
    "gridnav_v0_without_map": (_with(env={"id": "GridNav-v0"}), "env.kwargs.map", "no map given: pass the option map="),
    "bad_map_text": (_with(env={"id": "GridNav-v0", "kwargs": {"map": "S..#\n....\n"}}), "env.kwargs.map",
                     "no goal cell"),
    "env_option_not_taken": (_with(env={"kwargs": {"colour": "red"}}), "env.kwargs.colour",
                             "GridNav-M1-v0 does not take this option."),
    "env_option_bad_value": (_with(env={"kwargs": {"on_collision": "bounce"}}), "env.kwargs.on_collision",
                             "on_collision must be one of"),
    "env_option_wrong_type": (_with(env={"kwargs": {"step_penalty": "high"}}), "env.kwargs", "wrong type"),
    "unknown_convergence_definition": (_with(convergence={"definition": "paper"}), "convergence.definition",
                                       "unknown convergence definition 'paper'"),
    "early_stop_on_stable_steps": (_with(early_stop=True, convergence={"definition": "stable_steps"}), "early_stop",
                                   "cannot stop early on convergence.definition 'stable_steps'"),
}


def _assert_one_error_line(err: str, prefix: str, problem: str) -> None:
    lines = err.splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith(prefix), lines[0]
    assert problem in lines[0]
    assert "Traceback" not in err


@pytest.mark.parametrize("case", sorted(BAD_FILES))
def test_bad_config_file_exits_2_with_one_error_line_and_no_run_folder(case, tmp_path, capsys):
    content, key, problem = BAD_FILES[case]
    config = _write(tmp_path / "exp.yaml", content)
    out = tmp_path / "run"
    assert main(["train", str(config), "--out", str(out)]) == 2
    captured = capsys.readouterr()
    _assert_one_error_line(captured.err, f"error: {config}: {key}: " if key else f"error: {config}: ", problem)
    assert captured.out == ""
    assert not out.exists()


@pytest.mark.parametrize("case", ["malformed_yaml", "unknown_key", "unknown_env_id", "env_option_not_taken"])
def test_check_reports_bad_config_the_same_way(case, tmp_path, capsys):
    content, key, problem = BAD_FILES[case]
    config = _write(tmp_path / "exp.yaml", content)
    assert main(["check", str(config)]) == 2
    captured = capsys.readouterr()
    _assert_one_error_line(captured.err, f"error: {config}: {key}" if key else f"error: {config}: ", problem)
    assert captured.out == ""


BAD_ARGS = {
    "set_without_equals": (["--set", "dqn.learning_rate"], "error: --set: dqn.learning_rate: ", "expected KEY=VALUE"),
    "set_without_key": (["--set", "=0.1"], "error: --set: =0.1: ", "expected KEY=VALUE"),
    "set_unparsable_value": (["--set", "policy.net_arch=[64,"], "error: --set: policy.net_arch: ", "cannot parse"),
    "set_below_a_scalar": (["--set", "dqn.buffer_size.x=1"], "error: --set: dqn.buffer_size: ", "is not a mapping"),
    "set_unknown_key": (["--set", "dqn.lr=0.1"], "error: --set: dqn.lr: ", "unknown key."),
    "set_unknown_deep_key": (["--set", "a.b.c.d=1"], "error: --set: a: ", "unknown key."),
    "set_out_of_range": (["--set", "dqn.gamma=2"], "error: --set: dqn.gamma: ", "less than or equal to 1"),
    "set_wrong_type": (["--set", "early_stop=maybe"], "error: --set: early_stop: ", "valid boolean"),
    "set_early_stop_on_stable_steps": (["--set", "early_stop=true", "--set", "convergence.definition=stable_steps"],
                                       "error: --set: early_stop: ", "which only the whole run decides"),
    "negative_seed": (["--seed", "-1"], "error: --seed: seed: ", "greater than or equal to 0"),
    "seed_too_large": (["--seed", str(2**32)], "error: --seed: seed: ", "less than or equal to 4294967295"),
}


@pytest.mark.parametrize("case", sorted(BAD_ARGS))
def test_bad_command_line_value_exits_2_with_one_error_line_and_no_run_folder(case, tmp_path, capsys):
    args, prefix, problem = BAD_ARGS[case]
    config = _write(tmp_path / "exp.yaml", TINY)
    out = tmp_path / "run"
    assert main(["train", str(config), "--out", str(out), *args]) == 2
    captured = capsys.readouterr()
    _assert_one_error_line(captured.err, prefix.format(config=config), problem)
    assert not out.exists()


@pytest.mark.parametrize("command", ["check", "train"])
def test_bad_env_option_given_by_set_names_set(command, tmp_path, capsys):
    config = _write(tmp_path / "exp.yaml", TINY)
    out = tmp_path / "run"
    argv = [command, str(config), "--set", "env.kwargs.on_collision=bounce"]
    assert main(argv + (["--out", str(out)] if command == "train" else [])) == 2
    captured = capsys.readouterr()
    _assert_one_error_line(captured.err, "error: --set: env.kwargs.on_collision: ", "on_collision must be one of")
    assert captured.out == ""
    assert not out.exists()


def test_bad_env_option_in_the_file_still_names_the_file_beside_a_set(tmp_path, capsys):
    config = _write(tmp_path / "exp.yaml", _with(env={"kwargs": {"on_collision": "bounce"}}))
    assert main(["check", str(config), "--set", "env.kwargs.max_episode_steps=50"]) == 2
    _assert_one_error_line(capsys.readouterr().err, f"error: {config}: env.kwargs.on_collision: ",
                           "on_collision must be one of")


def test_missing_config_file_exits_2(tmp_path, capsys):
    missing = tmp_path / "nowhere.yaml"
    assert main(["train", str(missing), "--out", str(tmp_path / "run")]) == 2
    _assert_one_error_line(capsys.readouterr().err, f"error: {missing}: file not found.", "")
    assert not (tmp_path / "run").exists()


# --- harness check --------------------------------------------------------------------------------------


def _without_other_learners(config: ExperimentConfig) -> dict:
    """The config's content less the sections of the learners it does not train."""
    return {k: v for k, v in config.model_dump().items() if k not in ALGORITHMS or k == config.algo}


def test_check_prints_the_resolved_config_as_yaml_that_validates_back(tmp_path, capsys):
    config = _write(tmp_path / "exp.yaml", _with(algo="qlearning"))
    assert main(["check", str(config)]) == 0
    printed = yaml.safe_load(capsys.readouterr().out)
    assert _without_other_learners(validate(printed, "stdout")) == _without_other_learners(load_config(config))
    # Resolved: every key is there, defaults included.
    assert printed["qlearning"] == {"alpha": 0.1, "gamma": 0.95, "initial_q": 0.0, "tie_break": "random"}
    assert printed["convergence"] == {"definition": "greedy_window", "window": 20, "fraction": 0.9, "tolerance": 0.1}


@pytest.mark.parametrize(("algo", "printed_section"), [("ppo", {"n_steps": 64}), ("dqn", None),
                                                        ("qlearning", None)])
def test_check_prints_only_the_section_of_the_configs_learner(algo, printed_section, tmp_path, capsys):
    config = _write(tmp_path / "exp.yaml", _with(algo=algo, ppo={"n_steps": 64} if algo == "ppo" else {}))
    assert main(["check", str(config)]) == 0
    printed = yaml.safe_load(capsys.readouterr().out)
    assert [key for key in printed if key in ALGORITHMS] == [algo]
    if printed_section is not None:
        assert printed[algo] == printed_section
    # config.yaml, written by to_yaml, keeps every section
    assert set(yaml.safe_load(load_config(config).to_yaml())) >= set(ALGORITHMS)


def test_check_applies_dotted_set_overrides_as_yaml_scalars_and_the_seed(tmp_path, capsys):
    config = _write(tmp_path / "exp.yaml", TINY)
    assert main(["check", str(config), "--set", "dqn.learning_rate=0.1", "--set", "early_stop=true",
                 "--set", "policy.net_arch=[64,64]", "--set", "env.kwargs.max_episode_steps=50",
                 "--set", "budget.timesteps=null", "--seed", "7"]) == 0
    printed = validate(yaml.safe_load(capsys.readouterr().out), "stdout")
    assert printed.dqn.learning_rate == 0.1
    assert printed.early_stop is True
    assert printed.policy.net_arch == [64, 64]
    assert printed.env.kwargs == {} and printed.env.max_episode_steps == 50  # one key for the time limit
    assert printed.budget.timesteps is None
    assert printed.seed == 7
    assert printed.dqn.buffer_size == 300  # untouched keys keep the file's values


def test_experiment_files_are_all_there():
    assert {p.name for p in EXPERIMENTS} >= {"m1.yaml", "m2.yaml", "m1-dqn-classic.yaml", "m2-dqn-classic.yaml",
                                            "m1-qlearning.yaml", "m2-qlearning.yaml"}


@pytest.mark.parametrize("path", EXPERIMENTS, ids=lambda p: p.name)
def test_every_experiment_file_passes_check(path, capsys):
    assert main(["check", str(path)]) == 0
    printed = validate(yaml.safe_load(capsys.readouterr().out), "stdout")
    assert _without_other_learners(printed) == _without_other_learners(load_config(path))


# --- harness train --------------------------------------------------------------------------------------


def test_train_writes_the_run_folder_and_prints_its_summary(tmp_path, capsys):
    config = _write(tmp_path / "exp.yaml", TINY)
    out = tmp_path / "run"
    assert main(["train", str(config), "--out", str(out)]) == 0
    line = capsys.readouterr().out.strip()
    summary = json.loads((out / "summary.json").read_text())
    assert line.startswith(f"{out}: convergence_episode=None episodes=5 timesteps={summary['timesteps']} ")
    assert 'optimal={"path_length": 16, "turns": 2}' in line
    assert {p.name for p in out.iterdir()} == {"config.yaml", "episodes.csv", "summary.json", "model.zip", "tb"}


def test_train_from_a_run_folders_config_reproduces_the_run(tmp_path, capsys):
    config = _write(tmp_path / "exp.yaml", TINY)
    first = tmp_path / "first"
    assert main(["train", str(config), "--out", str(first), "--seed", "3",
                 "--set", "dqn.learning_rate=0.005", "--set", "exploration.decay=0.9"]) == 0
    again = tmp_path / "again"
    assert main(["train", str(first / "config.yaml"), "--out", str(again)]) == 0
    assert without_time(again / "episodes.csv") == without_time(first / "episodes.csv")
    assert (again / "config.yaml").read_text() == (first / "config.yaml").read_text()
    saved = load_config(first / "config.yaml")
    assert (saved.seed, saved.dqn.learning_rate, saved.exploration.decay) == (3, 0.005, 0.9)


def test_saved_config_with_a_map_file_reproduces_the_run_from_elsewhere(tmp_path, monkeypatch, capsys):
    (tmp_path / "exp").mkdir()
    (tmp_path / "exp" / "corridor.txt").write_text("S...#\n.##.#\n....G\n", encoding="utf-8")
    config = _write(tmp_path / "exp" / "exp.yaml",
                    _with(algo="qlearning", env={"id": "GridNav-v0", "kwargs": {"map": "corridor.txt"}}))
    assert main(["train", str(config), "--out", str(tmp_path / "first")]) == 0
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)
    assert main(["train", str(tmp_path / "first" / "config.yaml"), "--out", "again"]) == 0
    assert without_time(elsewhere / "again" / "episodes.csv") == without_time(tmp_path / "first" / "episodes.csv")
    assert json.loads((elsewhere / "again" / "summary.json").read_text())["optimal"] == {"path_length": 6,
                                                                                        "turns": 1}


def test_python_dash_m_harness_runs_the_command_line(tmp_path):
    config = _write(tmp_path / "exp.yaml", _with(algo="qlearning", budget={"episodes": 3}))
    out = tmp_path / "run"
    ran = subprocess.run([sys.executable, "-m", "harness", "train", str(config), "--out", str(out)],
                         cwd=REPO, capture_output=True, text=True, timeout=120, check=False)
    assert ran.returncode == 0, ran.stderr
    assert ran.stdout.startswith(f"{out}: convergence_episode=")
    assert json.loads((out / "summary.json").read_text())["episodes"] == 3


def test_python_dash_m_harness_bad_option_gives_one_line_on_stderr(tmp_path):
    config = _write(tmp_path / "exp.yaml", _with(env={"kwargs": {"colour": "red"}}))
    out = tmp_path / "run"
    ran = subprocess.run([sys.executable, "-m", "harness", "train", str(config), "--out", str(out)],
                         cwd=REPO, capture_output=True, text=True, timeout=120, check=False)
    assert ran.returncode == 2
    assert ran.stderr == f"error: {config}: env.kwargs.colour: GridNav-M1-v0 does not take this option.\n"
    assert ran.stdout == ""
    assert not out.exists()


def test_version_prints_the_installed_package_version(capsys):
    from importlib.metadata import version

    with pytest.raises(SystemExit) as info:
        main(["--version"])
    assert info.value.code == 0
    assert capsys.readouterr().out == f"harness {version('gridnav-harness')}\n"
    assert version("gridnav-harness") == "0.1.0"  # pyproject.toml's


def test_train_prints_a_line_every_n_episodes_when_stdout_is_not_a_terminal(tmp_path):
    config = _write(tmp_path / "exp.yaml", _with(algo="qlearning", budget={"episodes": 5}))
    out = tmp_path / "run"
    ran = subprocess.run([sys.executable, "-m", "harness", "train", str(config), "--out", str(out), "--log-every", "2"],
                         cwd=REPO, capture_output=True, text=True, timeout=120, check=False)
    assert ran.returncode == 0, ran.stderr
    lines = ran.stdout.splitlines()
    assert [line.split(":")[0] for line in lines[:2]] == ["tiny seed 0", "tiny seed 0"]
    rows = list(csv.DictReader((out / "episodes.csv").open()))
    for line, episode in zip(lines[:2], (2, 4), strict=True):
        row = rows[episode - 1]
        assert line.startswith(f"tiny seed 0: episode {episode}/5 timesteps {row['timesteps']} "
                               f"epsilon {float(row['epsilon']):.3f} success_rate(100) ")
    assert lines[2].startswith(f"{out}: convergence_episode=")
    assert len(lines) == 3


# --- harness analyze: the reports that were scripts under results/ ----------------------------------------


@pytest.mark.parametrize(("argv", "expected"), [
    (["audit", "a", "b", "--grid", "g", "--tables", "t", "--qlearning-tables", "q", "--definition", "first_success",
      "--out", "o.md", "--note", "n"],
     {"audits": [Path("a"), Path("b")], "grid": [Path("g")], "tables": [Path("t")], "qlearning_tables": [Path("q")],
      "definition": "first_success", "out": Path("o.md"), "note": "n"}),
    (["sota", "s1", "s2", "--tuned", "t1", "t2", "--tuning", "x", "--definition", "first_success", "--out", "o.md",
      "--note", "n"],
     {"sweeps": [Path("s1"), Path("s2")], "tuned": [Path("t1"), Path("t2")], "tuning": [Path("x")],
      "definition": "first_success", "out": Path("o.md"), "note": "n"}),
    (["sota", "s1"], {"tuned": [], "tuning": [], "definition": "greedy_window", "out": Path("results/sota.md")}),
    (["ablation"], {"runs": Path("runs"), "out": Path("results/ablation.md")}),
    (["crosscheck-reference", "r.py", "--env-id", "GridNav-M1-v0", "--seeds", "3", "--out", "o", "--episodes", "9",
      "--workers", "2"],
     {"script": Path("r.py"), "env_id": "GridNav-M1-v0", "seeds": 3, "out": Path("o"), "episodes": 9, "workers": 2}),
    (["crosscheck", "m1=h,r", "--command-line", "c", "--findings", "f.md"],
     {"out": Path("results/crosscheck.md"), "figure": Path("results/figures/crosscheck.png"), "command_line": "c",
      "findings": Path("f.md")}),
    (["tuned-configs", "a.yaml", "b.yaml"],
     {"specs": [Path("a.yaml"), Path("b.yaml")], "runs": Path("runs"), "out": Path("experiments/sota/tuned")}),
])
def test_analyze_subcommands_take_the_options_of_the_scripts_they_replace(argv, expected):
    from harness.cli import build_parser

    args = vars(build_parser().parse_args(["analyze", *argv]))
    assert {key: args[key] for key in expected} == expected


def test_analyze_crosscheck_reads_name_equals_sweep_comma_reference_pairs(capsys):
    from harness.cli import build_parser

    (pair,) = build_parser().parse_args(["analyze", "crosscheck", "m1-dqn=runs/a,runs/b"]).pairs
    assert (pair.name, pair.harness_dir, pair.reference_dir) == ("m1-dqn", Path("runs/a"), Path("runs/b"))
    with pytest.raises(SystemExit) as stop:
        build_parser().parse_args(["analyze", "crosscheck", "m1-dqn=runs/a"])
    assert stop.value.code == 2
    assert "expected NAME=SWEEP_DIR,REFERENCE_DIR, got 'm1-dqn=runs/a'" in capsys.readouterr().err


def test_analyze_tuned_configs_without_a_search_is_one_error_line(tmp_path, capsys):
    spec = REPO / "sweeps" / "tune-sota" / "m2-qlearning.yaml"
    assert main(["analyze", "tuned-configs", str(spec), "--runs", str(tmp_path), "--out", str(tmp_path / "out")]) == 2
    tune_dir = tmp_path / "tune-sota-m2-qlearning-tune"
    assert capsys.readouterr().err.strip() == (f"error: {tune_dir}: no best.json (run `harness tune {spec}` "
                                               "first).")
