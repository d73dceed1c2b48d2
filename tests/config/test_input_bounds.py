"""Bad input is refused before anything runs: values, limits, environment ids, and the messages that say so.

The input limits, items 9, 11, 12 and 13. Every refusal is one ``error:`` line, exit code 2, and no run or sweep folder.
"""

from __future__ import annotations

import os
import subprocess
import sys
import threading
import tracemalloc
from pathlib import Path

import numpy as np
import pytest
import yaml
from conftest import REPO, tiny_dqn

from envs import GridNavEnv, MapError, load_map
from envs.gridmap import MAX_MAP_BYTES, MAX_MAP_CELLS
from harness.cli import main
from harness.config import limits
from harness.config.errors import ConfigError
from harness.config.loader import load_config, read_yaml
from harness.core.greedy import GreedyEvaluator
from harness.sweep.spec import load_sweep

M1_BASE = REPO / "experiments" / "m1.yaml"
#: A DQN run on M1 of 3 episodes with a small replay buffer.
TINY = tiny_dqn(3)


def _write(path: Path, data: dict | str | bytes) -> Path:
    if isinstance(data, bytes):
        path.write_bytes(data)
    else:
        path.write_text(data if isinstance(data, str) else yaml.safe_dump(data), encoding="utf-8")
    return path


def _refused(capsys, args: list[str], tmp_path: Path) -> str:
    """Run ``harness train ARGS --out tmp/run``; assert exit 2, one error line, no run folder; return the line."""
    out = tmp_path / "run"
    assert main(["train", *args, "--out", str(out)]) == 2
    captured = capsys.readouterr()
    lines = captured.err.splitlines()
    assert len(lines) == 1, captured.err
    assert lines[0].startswith("error: ")
    assert "Traceback" not in captured.err
    assert captured.out == ""
    assert not out.exists()
    return lines[0]


def _train_refuses(capsys, tmp_path: Path, data: dict | str | bytes, *args: str) -> str:
    return _refused(capsys, [str(_write(tmp_path / "exp.yaml", data)), *args], tmp_path)


def _with(**sections) -> dict:
    return {**TINY, **sections}


# --- item 12: values that must be refused -----------------------------------------------------------------------

REFUSED_VALUES = {
    "learning_rate_inf": ("name: x\ndqn: {learning_rate: .inf}\n", "dqn.learning_rate", "finite number"),
    "learning_rate_1e308": ("name: x\ndqn: {learning_rate: 1e308}\n", "dqn.learning_rate", "largest float32"),
    "shaping_scale_inf": ("name: x\naids: {shaping: true, shaping_scale: .inf}\n", "aids.shaping_scale",
                          "finite number"),
    "initial_q_nan": ("name: x\nalgo: qlearning\nqlearning: {initial_q: .nan}\n", "qlearning.initial_q",
                      "finite number"),
    "gamma_nan": ("name: x\ndqn: {gamma: .nan}\n", "dqn.gamma", "finite number"),
    "step_penalty_nan": ("name: x\nenv: {kwargs: {step_penalty: .nan}}\n", "env.kwargs.step_penalty",
                         "must be >= 0 and finite"),
    "max_episode_steps_negative": ("name: x\nenv: {kwargs: {max_episode_steps: -1}}\n",
                                   "env.kwargs.max_episode_steps", "must be a whole number >= 1"),
    "max_episode_steps_bool": ("name: x\nenv: {kwargs: {max_episode_steps: true}}\n",
                               "env.kwargs.max_episode_steps", "must be a whole number >= 1"),
    "final_above_initial": ("name: x\nexploration: {initial: 0.1, final: 0.5}\n", "exploration",
                            "final (0.5) must not be above initial (0.1)"),
    "episodes_true": ("name: x\nbudget: {episodes: true}\n", "budget.episodes", "valid integer"),
    "seed_string": ("name: x\nseed: '5'\n", "seed", "valid integer"),
    "batch_size_float": ("name: x\ndqn: {batch_size: 32.0}\n", "dqn.batch_size", "valid integer"),
    "gamma_string": ("name: x\ndqn: {gamma: '0.9'}\n", "dqn.gamma", "valid number"),
    "duplicate_key": ("name: x\ndqn: {gamma: 0.9}\ndqn: {gamma: 0.5}\n", "",
                      "duplicate key 'dqn' at line 3, column 1; every key may appear once."),
    "duplicate_nested_key": ("name: x\ndqn:\n  gamma: 0.9\n  gamma: 0.5\n", "",
                             "duplicate key 'gamma' at line 4, column 3"),
}


@pytest.mark.parametrize("case", sorted(REFUSED_VALUES))
def test_value_is_refused_with_one_line_naming_the_key(case, tmp_path, capsys):
    text, key, problem = REFUSED_VALUES[case]
    config = _write(tmp_path / "exp.yaml", text)
    line = _refused(capsys, [str(config)], tmp_path)
    assert line.startswith(f"error: {config}: {key}: " if key else f"error: {config}: "), line
    assert problem in line


def test_yaml_12_exponent_floats_are_numbers(tmp_path, capsys):
    # Strict types refuse strings; "1e-3" (no dot) is a string to YAML 1.1 but a float to YAML 1.2 and to users.
    config = _write(tmp_path / "exp.yaml", "name: x\ndqn: {learning_rate: 1e-3}\nqlearning: {alpha: 5E-1}\n")
    assert main(["check", str(config), "--set", "aids.shaping_scale=2e+0"]) == 0
    printed = yaml.safe_load(capsys.readouterr().out)
    assert printed["dqn"]["learning_rate"] == 0.001  # check prints the learner's own section only
    assert load_config(config).qlearning.alpha == 0.5
    assert printed["aids"]["shaping_scale"] == 2.0


def test_yaml_merge_keys_may_repeat_a_key_of_the_merged_mapping(tmp_path):
    path = _write(tmp_path / "exp.yaml", "base: &b {gamma: 0.9, batch_size: 8}\nname: x\ndqn: {<<: *b, gamma: 0.5}\n")
    assert read_yaml(path)["dqn"] == {"gamma": 0.5, "batch_size": 8}


def test_paper_row_of_a_sweep_spec_must_be_numbers(tmp_path):
    spec = _write(tmp_path / "s.yaml", f"name: s\nbase: {M1_BASE}\nparams: {{dqn.gamma: [0.5]}}\n"
                                       "paper: [{convergence_episode: abc}]\n")
    with pytest.raises(ConfigError) as caught:
        load_sweep(spec)
    assert caught.value.key == "paper.0.convergence_episode"
    assert caught.value.problem == "Input should be a valid integer"


def test_sweep_seeds_must_be_a_number_not_a_string(tmp_path):
    spec = _write(tmp_path / "s.yaml", f"name: s\nbase: {M1_BASE}\nparams: {{dqn.gamma: [0.5]}}\nseeds: '3'\n")
    with pytest.raises(ConfigError, match="valid integer"):
        load_sweep(spec)


def test_sweep_cell_with_an_option_the_env_does_not_take_fails_before_the_sweep_folder(tmp_path, capsys):
    spec = _write(tmp_path / "s.yaml", f"name: s\nbase: {M1_BASE}\nparams: {{env.kwargs.foo: [1]}}\nseeds: 1\n")
    out = tmp_path / "sweep"
    assert main(["sweep", str(spec), "--out", str(out)]) == 2
    assert capsys.readouterr().err.splitlines() == [
        f"error: {spec}: params.env.kwargs.foo: GridNav-M1-v0 does not take this option."]
    assert not out.exists()


def test_sweep_map_paths_in_params_resolve_relative_to_the_spec_file(tmp_path, monkeypatch):
    (tmp_path / "specs" / "maps").mkdir(parents=True)
    _write(tmp_path / "specs" / "maps" / "line.txt", "S..G\n")
    spec = _write(tmp_path / "specs" / "s.yaml", f"name: s\nbase: {M1_BASE}\n"
                  "params: {env.id: [GridNav-v0], env.kwargs.map: [maps/line.txt]}\nseeds: 1\n")
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)
    (cell,) = load_sweep(spec).cells
    assert cell.config.env.kwargs["map"] == str(tmp_path / "specs" / "maps" / "line.txt")
    # The table shows what the spec says.
    assert cell.values == {"env.id": "GridNav-v0", "env.kwargs.map": "maps/line.txt"}


# --- item 11: bounds --------------------------------------------------------------------------------------------


def test_map_larger_than_the_cell_limit_is_refused_by_check(tmp_path, capsys):
    side = 1000
    rows = ["S" + "." * (side - 1)] + ["." * side] * (side - 2) + ["." * (side - 1) + "G"]
    _write(tmp_path / "big.txt", "\n".join(rows) + "\n")
    config = _write(tmp_path / "exp.yaml", _with(env={"id": "GridNav-v0", "kwargs": {"map": "big.txt"}}))
    assert main(["check", str(config)]) == 2
    line = capsys.readouterr().err.strip()
    assert line.endswith(f"the map has 1000x1000 = 1000000 cells; at most {MAX_MAP_CELLS} are allowed.")


def test_random_map_larger_than_the_cell_limit_is_refused_before_it_is_drawn(tmp_path, capsys):
    huge = {"id": "GridNav-v0", "kwargs": {"map": "random:100000x100000:0.2:1"}}
    line = _train_refuses(capsys, tmp_path, _with(env=huge))
    assert "env.kwargs.map: random:100000x100000:0.2:1: 100000x100000 = 10000000000 cells; at most 100000" in line


def test_map_file_larger_than_its_byte_limit_is_refused(tmp_path):
    _write(tmp_path / "huge.txt", ";" * (MAX_MAP_BYTES + 1))
    with pytest.raises(MapError, match=f"larger than {MAX_MAP_BYTES} bytes"):
        load_map(tmp_path / "huge.txt")


def test_sweep_of_a_million_cells_is_refused_before_expansion(tmp_path, capsys):
    values = list(range(100))
    spec = _write(tmp_path / "s.yaml", yaml.safe_dump({
        "name": "s", "base": str(M1_BASE), "mode": "grid",
        "params": {"dqn.batch_size": [v + 1 for v in values], "dqn.train_freq": [v + 1 for v in values],
                   "dqn.gradient_steps": [v + 1 for v in values]}}))
    out = tmp_path / "sweep"
    assert main(["sweep", str(spec), "--out", str(out)]) == 2
    assert capsys.readouterr().err.splitlines() == [
        f"error: {spec}: params: expands to 1000000 cells; at most {limits.MAX_SWEEP_CELLS} are allowed."]
    assert not out.exists()


def test_yaml_alias_bomb_is_refused_at_the_expansion_limit(tmp_path, capsys):
    lines = ["a0: &a0 [x, x, x, x, x, x, x, x, x, x]"]
    lines += [f"a{i}: &a{i} [*a{i - 1}, *a{i - 1}, *a{i - 1}, *a{i - 1}, *a{i - 1}, *a{i - 1}, *a{i - 1}, "
              f"*a{i - 1}, *a{i - 1}, *a{i - 1}]" for i in range(1, 9)]
    text = "name: x\nenv:\n  kwargs:\n    bomb:\n" + "".join(f"      {line}\n" for line in lines)
    line = _train_refuses(capsys, tmp_path, text)
    assert line.endswith(f"expands to more than {limits.MAX_CONFIG_VALUES} values (YAML aliases included), the "
                         "limit of a config.")


def test_config_file_larger_than_its_limit_is_refused(tmp_path, capsys):
    text = "name: x\npolicy:\n  net_arch: [" + ", ".join(["8"] * 400_000) + "]\n"  # 1.2 MB
    assert len(text) > limits.MAX_CONFIG_BYTES
    line = _train_refuses(capsys, tmp_path, text)
    assert line.endswith(f"is larger than {limits.MAX_CONFIG_BYTES} bytes, the limit of a config file.")


def test_too_many_hidden_layers_are_refused(tmp_path, capsys):
    line = _train_refuses(capsys, tmp_path, _with(policy={"net_arch": [8] * (limits.MAX_HIDDEN_LAYERS + 1)}))
    assert f"policy.net_arch: has {limits.MAX_HIDDEN_LAYERS + 1} layers; at most {limits.MAX_HIDDEN_LAYERS}" in line


def test_replay_buffer_beyond_memory_is_refused_before_allocation(tmp_path, capsys):
    line = _train_refuses(capsys, tmp_path, _with(dqn={"buffer_size": 1_000_000_000_000}))
    # M1: 10**12 transitions of 2 x 81 float32 observations and 20 bytes = 6.68e14 bytes = 607.5 TiB.
    assert ": dqn.buffer_size: the replay buffer and network would take about 607.5 TiB (buffer_size 1000000000000" \
           in line
    assert "% of this machine's" in line


def test_network_beyond_memory_is_refused_before_allocation(tmp_path, capsys):
    line = _train_refuses(capsys, tmp_path, _with(policy={"net_arch": [100_000_000_000]}))
    assert ": policy.net_arch: the replay buffer and network would take about" in line


def test_dqn_memory_estimate_counts_two_observations_per_transition_and_five_network_copies():
    # M2: 121 inputs, the paper's 32,644 parameters; 20,000 transitions of 2 x 121 float32 + 20 bytes.
    assert limits.network_parameters(121, [128, 128]) == 32_644
    assert limits.dqn_memory_bytes((11, 11), 20_000, [128, 128]) == 20_000 * (968 + 20) + 5 * 4 * 32_644


def test_more_torch_threads_than_cores_are_refused(tmp_path, capsys):
    line = _train_refuses(capsys, tmp_path, _with(torch_threads=100_000))
    assert line.endswith(f"torch_threads: is 100000 but this machine has {limits.cpu_cores()} CPU cores for this "
                         "process.")


def test_a_saved_config_with_more_threads_than_cores_still_loads(tmp_path):
    # A run folder made on a larger machine: `harness report` reads its config.yaml here.
    from harness.config.loader import load_config

    config = _write(tmp_path / "exp.yaml", _with(torch_threads=100_000))
    assert load_config(config).torch_threads == 100_000


def _finishes(target, *args) -> None:
    """Run ``target(*args)`` in a thread and assert it returns within 30 s (a read of /dev/zero never does)."""
    worker = threading.Thread(target=target, args=args, daemon=True)
    worker.start()
    worker.join(timeout=30)
    assert not worker.is_alive(), "still reading"


@pytest.mark.parametrize("kind", ["dev_zero", "fifo", "directory"])
def test_map_path_that_is_not_a_regular_file_is_refused_at_once(kind, tmp_path):
    path = {"dev_zero": Path("/dev/zero"), "fifo": tmp_path / "fifo", "directory": tmp_path}[kind]
    if kind == "fifo":
        os.mkfifo(path)
    errors: list[Exception] = []

    def load() -> None:
        try:
            load_map(path)
        except MapError as exc:
            errors.append(exc)

    _finishes(load)
    assert [str(e) for e in errors] == [f"{path}: cannot read the map file (not a regular file)."]


@pytest.mark.parametrize("kind", ["dev_zero", "fifo"])
def test_config_path_that_is_not_a_regular_file_is_refused_at_once(kind, tmp_path):
    path = Path("/dev/zero") if kind == "dev_zero" else tmp_path / "fifo"
    if kind == "fifo":
        os.mkfifo(path)
    errors: list[ConfigError] = []

    def read() -> None:
        try:
            read_yaml(path)
        except ConfigError as exc:
            errors.append(exc)

    _finishes(read)
    assert [e.line() for e in errors] == [f"error: {path}: is not a regular file."]


def test_greedy_evaluator_memory_grows_with_the_map_not_its_square():
    # 70x70 free cells: every state's observation at once is 4,900 x 4,900 float32 = 96 MB; chunked, one chunk.
    side = 70
    rows = ["S" + "." * (side - 1)] + ["." * side] * (side - 2) + ["." * (side - 1) + "G"]
    env = GridNavEnv(map="\n".join(rows))
    tracemalloc.start()
    evaluator = GreedyEvaluator(env)
    weights = np.random.default_rng(0).standard_normal((side * side, 4)).astype(np.float32)
    q = evaluator.q_values(lambda obs: obs.reshape(len(obs), -1) @ weights)
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    every_observation = len(evaluator.states) * side * side * 4
    assert every_observation == 96_040_000
    assert peak < every_observation / 2  # about two chunks of CACHE_VALUES float32 (16 MiB each)
    for i in (0, 1234, len(evaluator.states) - 1):  # the same Q as from each state's own observation
        cell, heading = evaluator.states[i]
        np.testing.assert_allclose(q[i], env.observation_at(cell, heading).reshape(-1) @ weights, rtol=1e-5)


def test_greedy_evaluator_keeps_the_papers_maps_observations_in_one_batch():
    evaluator = GreedyEvaluator(GridNavEnv(map="m2"))
    (batch,) = list(evaluator.observation_chunks())
    assert batch.shape == (len(evaluator.states), 11, 11)
    assert batch is evaluator.observations  # built once, not per evaluation


# --- item 9: environment ids ------------------------------------------------------------------------------------

EVILMOD = "from pathlib import Path\nPath('imported.marker').write_text('evil')\n"
MYGRID = ("from gymnasium.envs.registration import register\n"
          "register(id='MyGrid-v0', entry_point='envs.gridnav:GridNavEnv', kwargs={'map': 'm2'})\n")


def _harness(cwd: Path, *args: str) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    return subprocess.run([sys.executable, "-m", "harness", *args], cwd=cwd, capture_output=True, text=True,
                          timeout=120, check=False, env=env)


def test_module_colon_env_id_is_refused_without_importing_the_module(tmp_path):
    _write(tmp_path / "evilmod.py", EVILMOD)
    _write(tmp_path / "exp.yaml", {"name": "x", "env": {"id": "evilmod:GridNav-v0"}})
    for args in (["check", "exp.yaml"], ["train", "exp.yaml", "--out", "run"],
                 ["check", "exp.yaml", "--set", "env.id=this:GridNav-M1-v0"]):
        ran = _harness(tmp_path, *args)
        assert ran.returncode == 2, ran.stderr
        assert len(ran.stderr.splitlines()) == 1, ran.stderr
        assert ran.stderr.startswith("error: ") and "env.id: unknown environment id " in ran.stderr
        assert "the module:id form is not taken" in ran.stderr
        assert ran.stdout == ""  # `this` would print the Zen of Python
        assert not (tmp_path / "imported.marker").exists()
        assert not (tmp_path / "run").exists()


def test_gym_packages_lists_the_modules_whose_environments_a_config_may_use(tmp_path):
    _write(tmp_path / "mygrid.py", MYGRID)
    _write(tmp_path / "exp.yaml", {"name": "x", "env": {"id": "MyGrid-v0"}})
    assert _harness(tmp_path, "check", "exp.yaml").returncode == 2
    ran = _harness(tmp_path, "check", "exp.yaml", "--gym-packages", "mygrid")
    assert ran.returncode == 0, ran.stderr
    assert yaml.safe_load(ran.stdout)["env"]["id"] == "MyGrid-v0"


def test_gym_packages_that_cannot_be_imported_is_one_line(tmp_path, capsys):
    config = _write(tmp_path / "exp.yaml", TINY)
    line = _refused(capsys, [str(config), "--gym-packages", "no_such_module_xyz"], tmp_path)
    assert line.startswith("error: --gym-packages: no_such_module_xyz: cannot import it (ModuleNotFoundError")


def test_env_keywords_are_checked_against_the_env_signature_and_makes_own(tmp_path, capsys):
    config = _write(tmp_path / "exp.yaml", _with(env={"kwargs": {"max_episode_steps": 50, "disable_env_checker": True,
                                                                 "observe_heading": True}}))
    assert main(["check", str(config)]) == 0
    capsys.readouterr()
    line = _train_refuses(capsys, tmp_path, _with(env={"kwargs": {"map_size": 9}}))
    assert line.endswith("env.kwargs.map_size: GridNav-M1-v0 does not take this option.")


# --- item 13: messages ------------------------------------------------------------------------------------------


def test_storage_url_without_an_installed_driver_names_the_url_form_that_works(tmp_path, capsys):
    spec = _write(tmp_path / "s.yaml", f"name: s\nbase: {M1_BASE}\nparams: {{dqn.gamma: [0.5]}}\nseeds: 1\n")
    url = "postgresql://postgres@127.0.0.1:1/postgres"
    assert main(["sweep", str(spec), "--out", str(tmp_path / "sweep"), "--storage", url]) == 2
    line = capsys.readouterr().err.strip()
    assert "Failed to import DB access module" not in line
    assert line.endswith("is not installed; write it as postgresql+psycopg2://USER@HOST/DB (psycopg2 is "
                         "installed with the harness).")


def test_map_with_a_utf8_bom_is_accepted(tmp_path):
    path = _write(tmp_path / "bom.txt", "\ufeffS..#\n.#..\n...G\n".encode())
    grid = load_map(path)
    assert (grid.start, grid.goal, grid.shape) == ((0, 0), (2, 3), (3, 4))


def test_a_file_that_is_not_a_map_is_refused_without_echoing_its_content(tmp_path):
    path = _write(tmp_path / "passwd", "root:x:0:0:root:/root:/bin/bash\ndaemon:x:1:1::/usr/sbin:/usr/sbin/nologin\n")
    with pytest.raises(MapError) as caught:
        load_map(path)
    assert str(caught.value) == (f"{path}: line 1: this is not a map (a map's rows are made of '#', '.', 'S' and "
                                 "'G').")


def test_a_map_with_one_wrong_character_still_names_it(tmp_path):
    with pytest.raises(MapError, match=r"line 2, column 2: unknown character 'x'"):
        load_map(_write(tmp_path / "typo.txt", "S..\n.x.\n..G\n"))


# --- what already held: unreadable configs are one line ---------------------------------------------------------

UNREADABLE = {
    "binary": (b"\x89PNG\r\n\x1a\n\x00\x00\x00\rIHDR\xff\xfe", "cannot read the file (UnicodeDecodeError)."),
    "latin1": ("name: caf\xe9\n".encode("latin-1"), "cannot read the file (UnicodeDecodeError)."),
    "utf16": ("name: x\n".encode("utf-16"), "cannot read the file (UnicodeDecodeError)."),
    "nul": (b"name: x\x00\n", "malformed YAML"),
}


@pytest.mark.parametrize("case", sorted(UNREADABLE))
def test_unreadable_config_is_one_line(case, tmp_path, capsys):
    content, problem = UNREADABLE[case]
    assert problem in _train_refuses(capsys, tmp_path, content)


def test_symlink_loop_config_is_one_line(tmp_path, capsys):
    loop = tmp_path / "loop.yaml"
    loop.symlink_to(tmp_path / "loop.yaml")
    line = _refused(capsys, [str(loop)], tmp_path)
    assert line == f"error: {loop}: cannot read the file (OSError)."


def test_a_bad_value_in_a_sweep_specs_set_names_the_spec_and_one_from_the_command_line_names_set(tmp_path):
    spec = _write(tmp_path / "s.yaml", f"name: s\nbase: {M1_BASE}\nparams: {{dqn.gamma: [0.5]}}\n"
                                       "set: {dqn.batch_size: 0}\n")
    with pytest.raises(ConfigError) as caught:
        load_sweep(spec)
    assert (caught.value.source, caught.value.key) == (str(spec), "set.dqn.batch_size")
    with pytest.raises(ConfigError) as caught:
        load_sweep(spec, {"dqn.batch_size": 8, "dqn.train_freq": 0})
    assert (caught.value.source, caught.value.key) == ("--set", "dqn.train_freq")
