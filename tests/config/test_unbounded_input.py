"""Input whose size is in its structure, not its bytes, is refused before it is built: deep nesting in every YAML
and JSON reader and in zoo expressions, patrol schedules of a huge common period, seed ranges of evaluation maps,
random maps drawn at a density that rarely gives a solvable map; and the key each such refusal names.

Every refusal is one ``error:`` line, exit code 2, nothing written.
"""

from __future__ import annotations

import json
import math
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml
from conftest import REPO, tiny_dqn

import envs.gridnav
from envs import GridNavEnv, MapError
from envs.movers import MAX_SCHEDULE_PERIOD, file_patrols, map_text, patrol_schedule
from harness.cli import main
from harness.config import limits
from harness.config.errors import ConfigError
from harness.config.heldout import MAX_EVALUATION_MAPS, expand_maps
from harness.config.loader import NestingError, load_config, load_yaml_text, parse_override
from harness.run.map_checks import check_random_draw, solvable_draws
from harness.run.preflight import check_env_config
from harness.zoo.convert import default_name
from harness.zoo.syntax import ExpressionError, parse_expression

#: A DQN run on M1 of 3 episodes with a small replay buffer.
TINY = tiny_dqn(3)
#: A list nested 500 deep: 1 KB of brackets.
DEEP = "[" * 500 + "]" * 500


def _write(path: Path, data: dict | str) -> Path:
    path.write_text(data if isinstance(data, str) else yaml.safe_dump(data), encoding="utf-8")
    return path


def _one_error_line(capsys) -> str:
    captured = capsys.readouterr()
    lines = captured.err.splitlines()
    assert len(lines) == 1, captured.err
    assert lines[0].startswith("error: ")
    assert "Traceback" not in captured.err
    return lines[0]


def _config(tmp_path: Path, **env_and_more) -> Path:
    return _write(tmp_path / "exp.yaml", {**TINY, **env_and_more})


@pytest.fixture(scope="module")
def run_folder(tmp_path_factory) -> Path:
    """A finished run of `TINY` on M1."""
    folder = tmp_path_factory.mktemp("run") / "run"
    config = _write(folder.parent / "tiny.yaml", TINY)
    assert main(["train", str(config), "--out", str(folder)]) == 0
    return folder


def _tampered(run_folder: Path, tmp_path: Path, name: str, text: str) -> Path:
    """A copy of the run folder with its file ``name`` replaced by ``text``."""
    copy = tmp_path / "copied-run"
    shutil.copytree(run_folder, copy)
    (copy / name).write_text(text, encoding="utf-8")
    return copy


# --- deep nesting: every reader --------------------------------------------------------------------------------

DEEP_CONFIG = f"name: x\nbudget: {{episodes: 3}}\nenv:\n  kwargs:\n    deep: {DEEP}\n"


@pytest.mark.parametrize("command", ["check", "train"])
def test_a_500_deep_config_is_one_line_in_a_fresh_process(command, tmp_path):
    config = _write(tmp_path / "deep.yaml", DEEP_CONFIG)
    out = tmp_path / "run"
    args = [sys.executable, "-m", "harness", command, str(config), *(["--out", str(out)] if command == "train" else [])]
    done = subprocess.run(args, capture_output=True, text=True, cwd=REPO, timeout=120)
    assert done.returncode == 2, done.stderr[-2000:]
    assert done.stderr.splitlines() == [
        f"error: {config}: nests deeper than {limits.MAX_NESTING_DEPTH} levels at line 5, column 58; a config's "
        f"lists and mappings nest at most {limits.MAX_NESTING_DEPTH} deep."]
    assert done.stdout == ""
    assert not out.exists()


def _sweep_spec(tmp_path: Path) -> list[str]:
    spec = _write(tmp_path / "s.yaml", f"name: s\nbase: {REPO / 'experiments' / 'm1.yaml'}\nmode: grid\n"
                  f"params: {{dqn.batch_size: {DEEP}}}\n")
    return ["sweep", str(spec), "--out", str(tmp_path / "out")]


def _tune_spec(tmp_path: Path) -> list[str]:
    return ["tune", _sweep_spec(tmp_path)[1], "--trials", "1", "--out", str(tmp_path / "out")]


def _set(tmp_path: Path) -> list[str]:
    config = _write(tmp_path / "exp.yaml", TINY)
    return ["train", str(config), "--set", f"dqn.batch_size={DEEP}", "--out", str(tmp_path / "out")]


def _import_zoo(tmp_path: Path) -> list[str]:
    path = _write(tmp_path / "ppo.yml", f"GridNav-M1-v0:\n  n_timesteps: 100\n  n_epochs: {DEEP}\n")
    return ["import-zoo", str(path), "--env-id", "GridNav-M1-v0", "--algo", "ppo", "--out", str(tmp_path / "out")]


READERS = {"sweep": _sweep_spec, "tune": _tune_spec, "set": _set, "import_zoo": _import_zoo}


@pytest.mark.parametrize("reader", sorted(READERS))
def test_a_500_deep_value_is_one_line_in_every_yaml_reader(reader, tmp_path, capsys):
    args = READERS[reader](tmp_path)
    assert main(args) == 2
    line = _one_error_line(capsys)
    assert f"nests deeper than {limits.MAX_NESTING_DEPTH} levels" in line
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("command", ["report", "play", "from"])
def test_a_500_deep_config_yaml_of_a_run_folder_is_one_line(command, run_folder, tmp_path, capsys):
    text = (run_folder / "config.yaml").read_text(encoding="utf-8").replace("seed: 0", f"seed: {DEEP}")
    folder = _tampered(run_folder, tmp_path, "config.yaml", text)
    out = tmp_path / "again"
    args = {"report": ["report", str(folder)], "play": ["play", str(folder)],
            "from": ["train", "--from", str(folder), "--out", str(out)]}[command]
    assert main(args) == 2
    line = _one_error_line(capsys)
    assert line.startswith(f"error: {folder / 'config.yaml'}: nests deeper than {limits.MAX_NESTING_DEPTH} levels")
    assert not out.exists() and not (folder / "report.md").exists()


@pytest.mark.parametrize("depth", [60, 5000])
def test_a_deep_summary_json_is_a_damaged_summary(depth, run_folder, tmp_path, capsys):
    summary = json.loads((run_folder / "summary.json").read_text(encoding="utf-8"))
    text = json.dumps(summary).replace('"name": "tiny"', '"name": ' + "[" * depth + "]" * depth)
    folder = _tampered(run_folder, tmp_path, "summary.json", text)
    assert main(["report", str(folder)]) == 2
    assert _one_error_line(capsys) == (f"error: {folder / 'summary.json'}: is damaged: it nests deeper than "
                                       f"{limits.MAX_NESTING_DEPTH} levels (a summary the harness writes nests a few "
                                       "levels).")
    assert not (folder / "report.md").exists()


def test_a_deep_sweep_json_is_a_damaged_sweep_folder(tmp_path, capsys):
    (tmp_path / "sweep.json").write_text('{"name": ' + "[" * 5000 + "]" * 5000 + "}", encoding="utf-8")
    assert main(["report", str(tmp_path)]) == 2
    assert _one_error_line(capsys) == (f"error: {tmp_path / 'sweep.json'}: is damaged: nests deeper than "
                                       f"{limits.MAX_NESTING_DEPTH} levels.")


def test_yaml_nests_up_to_the_bound_and_not_one_level_more():
    bound = limits.MAX_NESTING_DEPTH
    assert load_yaml_text("[" * bound + "]" * bound) == json.loads("[" * bound + "]" * bound)
    with pytest.raises(NestingError):
        load_yaml_text("[" * (bound + 1) + "]" * (bound + 1))
    with pytest.raises(ConfigError, match=f"--set: seed: nests deeper than {bound} levels"):
        parse_override("seed=" + DEEP)


def test_aliases_that_nest_past_the_bound_are_refused_too():
    # Each line nests 10 levels around the one before, by an alias: no line is deep, the data is 51 deep.
    lines = ["a0: &a0 " + "[" * 10 + "1" + "]" * 10]
    lines += [f"a{i}: &a{i} " + "[" * 10 + f"*a{i - 1}" + "]" * 10 for i in range(1, 5)]
    text = "\n".join(lines) + "\n"
    with pytest.raises(NestingError, match="YAML aliases included"):
        load_yaml_text(text)
    assert load_yaml_text("\n".join(lines[:4]) + "\n")["a3"] is not None  # 41 deep: read


def test_a_value_that_holds_itself_is_deeper_than_any_bound():
    itself: list = []
    itself.append(itself)
    assert limits.deeper_than(itself, 10**4)
    with pytest.raises(NestingError):
        load_yaml_text("a: &a [*a]\n")


def test_json_nests_up_to_the_bound_and_not_one_level_more():
    bound = limits.MAX_NESTING_DEPTH
    assert limits.load_json_text("[" * bound + "]" * bound) is not None
    for depth in (bound + 1, 100_000):  # the second beyond the decoder's own recursion limit
        with pytest.raises(limits.NestingError):
            limits.load_json_text("[" * depth + "]" * depth)


@pytest.mark.parametrize("text", ["-" * 3000 + "1", "-" * 1000 + "1", "-" * 100_000, "[" * 60 + "]" * 60,
                                  "a." * 2000 + "b"])
def test_a_deep_or_long_zoo_expression_is_an_expression_error(text):
    with pytest.raises(ExpressionError):
        parse_expression(text)


def test_a_zoo_expression_within_the_bounds_is_read():
    assert parse_expression("-" * 40 + "1") == 1
    assert parse_expression("dict(net_arch=dict(pi=[64, 64], vf=[64, 64]))") == {
        "net_arch": {"pi": [64, 64], "vf": [64, 64]}}


@pytest.mark.parametrize("expression", ["-" * 3000 + "1", "-" * 100_000])
def test_a_deep_zoo_expression_is_one_line_of_import_zoo(expression, tmp_path, capsys):
    path = _write(tmp_path / "ppo.yml", f"GridNav-M1-v0:\n  n_timesteps: 100\n  policy_kwargs: \"{expression}\"\n")
    out = tmp_path / "out.yaml"
    assert main(["import-zoo", str(path), "--env-id", "GridNav-M1-v0", "--algo", "ppo", "--out", str(out)]) == 2
    line = _one_error_line(capsys)
    assert line.startswith(f"error: {path}: GridNav-M1-v0.policy_kwargs: cannot read '-----")
    assert len(line) - len(str(path)) < 400  # the expression (3,000 characters or more) is not echoed whole
    assert not out.exists()


# --- patrol schedules ------------------------------------------------------------------------------------------


def _patrol_map(path: Path, lengths: list[int], side: int = 50) -> Path:
    """An open ``side`` x ``side`` map with one patrol of each length (in cells) on rows 2, 4, ..."""
    lines = [f"; patrol: {2 + 2 * i},1 {2 + 2 * i},{length}" for i, length in enumerate(lengths)]
    rows = ["S" + "." * (side - 1)] + ["." * side] * (side - 2) + ["." * (side - 1) + "G"]
    return _write(path, "\n".join(lines + rows) + "\n")


#: Patrols of 3, 4, 6, ..., 48 cells: periods 2p for the primes p up to 47, a common period of about 1.2e18 steps.
PRIME_LENGTHS = [p + 1 for p in range(2, 48) if all(p % d for d in range(2, p))]


def test_patrols_of_a_huge_common_period_are_refused_before_their_schedule_is_built(tmp_path):
    path = _patrol_map(tmp_path / "primes.txt", PRIME_LENGTHS)
    periods = [2 * (n - 1) for n in PRIME_LENGTHS]
    assert math.lcm(*periods) > 10**18
    with pytest.raises(MapError, match=rf"the 15 patrols repeat together only after about 1\.2e\+18 steps .*at "
                                       rf"most {MAX_SCHEDULE_PERIOD} are allowed"):
        GridNavEnv(map=str(path), n_movers=len(PRIME_LENGTHS))


def test_check_refuses_five_patrols_of_a_period_of_646646_steps(tmp_path, capsys):
    map_path = _patrol_map(tmp_path / "five.txt", [8, 12, 14, 18, 20])
    config = _config(tmp_path, env={"id": "GridNav-v0", "kwargs": {"map": str(map_path), "n_movers": 5}})
    assert main(["check", str(config)]) == 2
    assert _one_error_line(capsys).startswith(
        f"error: {config}: env.kwargs.map: {map_path}: the 5 patrols repeat together only after 646646 steps (the "
        f"least common multiple of their periods 14, 22, 26, 34, 38); at most {MAX_SCHEDULE_PERIOD} are allowed")


def test_check_refuses_more_cell_step_pairs_than_the_space_time_bound(tmp_path, capsys):
    map_path = _patrol_map(tmp_path / "p400.txt", [9, 26])  # periods 16 and 50: 400 steps, on 2,500 cells
    config = _config(tmp_path, env={"id": "GridNav-v0", "kwargs": {"map": str(map_path), "n_movers": 2}})
    out = tmp_path / "run"
    assert main(["train", str(config), "--out", str(out)]) == 2
    assert _one_error_line(capsys) == (
        f"error: {config}: env.kwargs.map: {map_path}: its 2500 free cells at each of the 400 steps of the movers' "
        f"common period make 1000000 states; at most {limits.MAX_SPACE_TIME_STATES} are allowed (the greedy "
        "evaluation visits each, and the space-time planner each (cell, step) pair): use a smaller map or patrols "
        "with a shorter common period.")
    assert not out.exists()


def test_the_space_time_bound_counts_the_headings_observed(tmp_path, capsys):
    map_path = _patrol_map(tmp_path / "p50.txt", [26])  # a period of 50 steps on 2,500 cells: 125,000 pairs
    kwargs = {"map": str(map_path), "n_movers": 1}
    plain = _config(tmp_path, env={"id": "GridNav-v0", "kwargs": kwargs})
    check_env_config(load_config(plain), str(plain))  # 125,000 states
    heading = _write(tmp_path / "heading.yaml", {**TINY, "env": {"id": "GridNav-v0",
                                                                  "kwargs": {**kwargs, "observe_heading": True}}})
    assert main(["check", str(heading)]) == 2
    assert (f"{map_path}: its 2500 free cells at each of the 50 steps of the movers' common period x 5 headings "
            f"make 625000 states; at most {limits.MAX_SPACE_TIME_STATES} are allowed") in _one_error_line(capsys)


def test_an_evaluation_map_of_too_many_cell_step_pairs_is_refused_under_evaluation_maps(tmp_path, capsys):
    big = _patrol_map(tmp_path / "p400.txt", [9, 26])
    config = _config(tmp_path, env={"id": "GridNav-v0", "kwargs": {"map": "m1-dynamic", "n_movers": 2,
                                                                    "view": {"radius": 2}}},
                     evaluation={"maps": [str(big)]})
    assert main(["check", str(config)]) == 2
    assert _one_error_line(capsys).startswith(f"error: {config}: evaluation.maps: {big}: its 2500 free cells")


def test_patrol_schedule_holds_each_patrols_cell_at_every_step():
    env = GridNavEnv(map="m1-dynamic", n_movers=2)
    patrols = file_patrols(env.grid, map_text("m1-dynamic"))
    schedule = patrol_schedule(patrols)
    assert schedule.shape == (8, 2, 2)
    assert schedule.tolist() == [[list(p.at(t)) for p in patrols] for t in range(8)]
    np.testing.assert_array_equal(env.mover_schedule, schedule)


# --- evaluation seed ranges ------------------------------------------------------------------------------------


def test_a_seed_range_of_10_to_the_20_maps_is_refused_by_arithmetic():
    with pytest.raises(ValueError, match=rf"names 100000000000000000000 maps; at most {MAX_EVALUATION_MAPS} are "):
        expand_maps(["random:9x9:0.25:0-99999999999999999999"])


def test_seed_ranges_are_counted_together_against_the_map_limit():
    assert len(expand_maps(["m1", f"random:9x9:0.25:1-{MAX_EVALUATION_MAPS - 1}"])) == MAX_EVALUATION_MAPS
    with pytest.raises(ValueError, match=f"names {MAX_EVALUATION_MAPS} maps after the others"):
        expand_maps(["m1", f"random:9x9:0.25:1-{MAX_EVALUATION_MAPS}"])
    with pytest.raises(ValueError, match="at most 20 digits"):
        expand_maps(["random:9x9:0.25:0-" + "9" * 5000])


def test_check_names_evaluation_maps_for_a_huge_seed_range(tmp_path, capsys):
    config = _config(tmp_path, evaluation={"maps": ["random:9x9:0.25:0-99999999999999999999"]})
    assert main(["check", str(config)]) == 2
    assert _one_error_line(capsys).startswith(f"error: {config}: evaluation.maps: 'random:9x9:0.25:0-9999")


# --- maps drawn at reset ---------------------------------------------------------------------------------------


def test_solvable_draws_counts_the_solvable_maps_of_a_density():
    assert solvable_draws(9, 9, 0.6) == 3  # of 1,000: a reset's 1,000 tries fail about 5 % of the time
    assert solvable_draws(9, 9, 0.5) == limits.DRAW_SOLVABLE_NEEDED  # 3.3 %: counted up to the 20 needed
    assert solvable_draws(31, 31, limits.RELIABLE_DENSITY) == limits.DRAW_SOLVABLE_NEEDED


def test_check_refuses_a_density_whose_draws_are_rarely_solvable(tmp_path, capsys):
    config = _config(tmp_path, env={"id": "GridNav-v0", "kwargs": {"map": "random:9x9:0.6"}})
    out = tmp_path / "run"
    assert main(["check", str(config)]) == 2
    assert _one_error_line(capsys) == (
        f"error: {config}: env.kwargs.map: random:9x9:0.6: only 3 of {limits.DRAW_SAMPLE} maps drawn at this "
        f"density have a path from S to G; at least {limits.DRAW_SOLVABLE_NEEDED} are needed for the draw at every "
        f"reset (up to 1000 tries) to find one: lower the density ({limits.RELIABLE_DENSITY} or less draws "
        "reliably on square maps of every size).")
    assert main(["train", str(config), "--out", str(out)]) == 2
    assert not out.exists()


def test_a_density_drawn_reliably_passes_the_check():
    check_random_draw(GridNavEnv(map="random:9x9:0.5"), "exp.yaml")
    check_random_draw(GridNavEnv(map="random:11x11:0.25"), "exp.yaml")


def test_an_evaluation_map_drawn_at_reset_is_checked_under_evaluation_maps(tmp_path, capsys):
    config = _config(tmp_path, env={"id": "GridNav-v0", "kwargs": {"map": "random:9x9:0.25"}},
                     evaluation={"maps": ["random:9x9:0.6"]})
    assert main(["check", str(config)]) == 2
    assert _one_error_line(capsys).startswith(f"error: {config}: evaluation.maps: random:9x9:0.6: only 3 of")


def _failing_reset_draws(monkeypatch) -> None:
    """``random_map`` as a reset sees it when no draw is solvable; the constructor's draw (seed 0) still works."""
    real = envs.gridnav.random_map

    def draw(height: int, width: int, density: float, seed: int | None = None) -> object:
        if seed == 0:
            return real(height, width, density, seed=seed)
        raise ValueError(f"no solvable {height}x{width} map at density {density} in 1000 draws")

    monkeypatch.setattr(envs.gridnav, "random_map", draw)


def test_a_reset_that_draws_no_solvable_map_raises_a_map_error(monkeypatch):
    env = GridNavEnv(map="random:9x9:0.25")
    _failing_reset_draws(monkeypatch)
    with pytest.raises(MapError, match=r"^random:9x9:0\.25: no solvable 9x9 map at density 0\.25 in 1000 draws at "
                                       r"this reset; lower the density\.$"):
        env.reset(seed=1)


def test_a_reset_that_draws_no_solvable_map_ends_train_with_one_line(monkeypatch, tmp_path, capsys):
    config = _config(tmp_path, env={"id": "GridNav-v0", "kwargs": {"map": "random:9x9:0.25"}})
    _failing_reset_draws(monkeypatch)
    assert main(["train", str(config), "--out", str(tmp_path / "run")]) == 2
    assert _one_error_line(capsys) == ("error: random:9x9:0.25: no solvable 9x9 map at density 0.25 in 1000 draws "
                                       "at this reset; lower the density.")


# --- the key or option a refusal names -------------------------------------------------------------------------


def test_an_unsolvable_evaluation_map_is_reported_under_evaluation_maps(tmp_path, capsys):
    blocked = _write(tmp_path / "blocked.txt", "S#.\n#..\n..G\n")
    config = _config(tmp_path, evaluation={"maps": ["m1", str(blocked)]})
    assert main(["check", str(config)]) == 2
    assert _one_error_line(capsys) == (f"error: {config}: evaluation.maps: {blocked}: line 3, column 3: the goal is "
                                       "unreachable from the start at line 1, column 1.")


def test_import_zoo_names_an_env_id_that_is_not_registered(tmp_path, capsys):
    path = _write(tmp_path / "ppo.yml", "os:system:\n  n_timesteps: 100\n")
    assert main(["import-zoo", str(path), "--env-id", "os:system", "--algo", "ppo"]) == 2
    line = _one_error_line(capsys)
    assert line.startswith("error: --env-id: 'os:system' is not a registered environment id (the module:id form, "
                           "which would import a module, is not taken); the GridNav ids are ")
    assert "GridNav-M1-v0" in line


def test_import_zoos_default_name_takes_only_the_characters_a_name_may_have():
    assert default_name("ppo", "GridNav-M1-v0") == "zoo-ppo-GridNav-M1-v0"
    assert default_name("ppo", "ns/Env:v0") == "zoo-ppo-ns-Env-v0"
