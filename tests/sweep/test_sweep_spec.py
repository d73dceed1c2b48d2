"""Sweep specs: the paper's Tables 3 and 4 as data, zip/grid/configs expansion, --set, and one-line spec errors."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
from conftest import REPO

from harness.cli import main
from harness.config.errors import ConfigError
from harness.sweep import load_sweep

M1_BASE = REPO / "experiments" / "m1.yaml"

# The paper's Table 3 (M1), column for column:
# (learning rate, discount factor, exploration factor, convergence episodes, max steps, min steps);
# None is the paper's "No convergence".
TABLE_3 = [
    (0.4, 0.4, 0.5, 640, 108, 18),
    (0.3, 0.5, 0.6, 590, 138, 17),
    (0.2, 0.6, 0.7, None, 315, 16),
    (0.1, 0.7, 0.8, None, 305, 18),
    (0.01, 0.8, 0.85, None, 510, 15),
]

# The paper's Table 4 (M2). The paper prints the columns as discount, convergence, exploration, learning rate,
# max, min; they are reordered here to Table 3's order.
TABLE_4 = [
    (0.02, 0.6, 0.62, None, 640, 21),
    (0.12, 0.7, 0.72, None, 710, 20),
    (0.22, 0.8, 0.81, 690, 780, 18),
    (0.32, 0.85, 0.87, 670, 620, 19),
    (0.42, 0.9, 0.91, 640, 320, 22),
]


def write_spec(path: Path, body: str) -> Path:
    path.write_text(body, encoding="utf-8")
    return path


def two_list_spec(tmp_path: Path, mode: str) -> Path:
    return write_spec(tmp_path / f"{mode}.yaml", f"""\
name: {mode}-sweep
base: {M1_BASE}
mode: {mode}
params:
  dqn.learning_rate: [0.1, 0.01]
  dqn.gamma: [0.5, 0.6]
seeds: 2
""")


@pytest.mark.parametrize(("spec", "table", "env_id"), [("m1.yaml", TABLE_3, "GridNav-M1-v0"),
                                                       ("m2.yaml", TABLE_4, "GridNav-M2-v0")])
def test_paper_sweeps_carry_the_papers_trend_tables(spec: str, table: list[tuple], env_id: str) -> None:
    sweep = load_sweep(REPO / "sweeps" / spec)
    assert sweep.spec.mode == "zip"
    assert sweep.swept_keys == ["dqn.learning_rate", "dqn.gamma", "exploration.initial"]
    assert len(sweep.cells) == len(table)
    for cell, (lr, gamma, exploration, convergence, max_steps, min_steps) in zip(sweep.cells, table, strict=True):
        assert cell.values == {"dqn.learning_rate": lr, "dqn.gamma": gamma, "exploration.initial": exploration}
        assert (cell.config.dqn.learning_rate, cell.config.dqn.gamma, cell.config.exploration.initial) == (
            lr, gamma, exploration)
        assert cell.config.env.id == env_id
        assert cell.paper == {"convergence_episode": convergence, "max_steps": max_steps, "min_steps": min_steps}


def test_zip_takes_the_ith_value_of_every_list(tmp_path: Path) -> None:
    sweep = load_sweep(two_list_spec(tmp_path, "zip"))
    assert [c.values for c in sweep.cells] == [{"dqn.learning_rate": 0.1, "dqn.gamma": 0.5},
                                              {"dqn.learning_rate": 0.01, "dqn.gamma": 0.6}]
    assert [(c.config.dqn.learning_rate, c.config.dqn.gamma) for c in sweep.cells] == [(0.1, 0.5), (0.01, 0.6)]
    assert [c.index for c in sweep.cells] == [0, 1]
    assert [c.config.name for c in sweep.cells] == ["zip-sweep-cell0", "zip-sweep-cell1"]


def test_grid_takes_the_cartesian_product(tmp_path: Path) -> None:
    sweep = load_sweep(two_list_spec(tmp_path, "grid"))
    assert [(c.config.dqn.learning_rate, c.config.dqn.gamma) for c in sweep.cells] == [
        (0.1, 0.5), (0.1, 0.6), (0.01, 0.5), (0.01, 0.6)]
    assert [c.index for c in sweep.cells] == [0, 1, 2, 3]


def test_cells_keep_the_base_configs_other_keys(tmp_path: Path) -> None:
    cell = load_sweep(two_list_spec(tmp_path, "zip")).cells[0]
    assert cell.config.env.id == "GridNav-M1-v0"
    assert cell.config.budget.episodes == 1000
    assert cell.config.exploration.initial == 0.9
    assert cell.config.policy.net_arch == [128, 128]


def test_cells_mode_has_one_cell_per_mapping_of_overrides(tmp_path: Path) -> None:
    sweep = load_sweep(write_spec(tmp_path / "oat.yaml", f"""\
name: oat
base: {M1_BASE}
mode: cells
cells:
  - {{}}
  - {{dqn.target_update_interval: 50}}
  - {{exploration.decay_per: step, exploration.decay: 0.995}}
"""))
    assert sweep.swept_keys == ["setting"]
    assert [c.title for c in sweep.cells] == ["base", "dqn.target_update_interval=50",
                                              "exploration.decay_per=step, exploration.decay=0.995"]
    base, interval, per_step = (c.config for c in sweep.cells)
    assert (base.dqn.target_update_interval, base.exploration.decay_per) == (200, "episode")
    assert interval.dqn.target_update_interval == 50 and interval.exploration.decay_per == "episode"
    assert (per_step.exploration.decay_per, per_step.exploration.decay) == ("step", 0.995)
    assert per_step.dqn.target_update_interval == 200


def test_audit_specs_vary_one_choice_at_a_time_from_the_literal_setting() -> None:
    for map_name in ("m1", "m2"):
        sweep = load_sweep(REPO / "sweeps" / f"audit-{map_name}.yaml")
        literal = load_sweep(REPO / "sweeps" / f"audit-{map_name}.yaml").cells[0].config
        assert sweep.cells[0].values == {} and sweep.spec.seeds >= 10
        assert literal.budget.episodes == 1000 and literal.dqn.learning_rate == 0.01
        for cell in sweep.cells[1:]:
            assert 1 <= len(cell.values) <= 2
            assert cell.config.model_dump() != literal.model_dump()


def test_cells_mode_takes_no_params(tmp_path: Path) -> None:
    spec = write_spec(tmp_path / "bad.yaml", f"name: bad\nbase: {M1_BASE}\nmode: cells\nparams: {{seed: [1]}}\n")
    with pytest.raises(ConfigError, match="mode 'cells' needs"):
        load_sweep(spec)


def test_configs_mode_has_one_cell_per_experiment_file() -> None:
    sweep = load_sweep(REPO / "sweeps" / "compare-m1.yaml")
    assert sweep.spec.mode == "configs"
    assert sweep.swept_keys == ["config"]
    assert [c.config.name for c in sweep.cells] == ["m1-paper", "m1-dqn-classic", "m1-qlearning"]
    assert [c.values for c in sweep.cells] == [{"config": "m1-paper"}, {"config": "m1-dqn-classic"},
                                              {"config": "m1-qlearning"}]
    assert [c.config.algo for c in sweep.cells] == ["dqn", "dqn", "qlearning"]
    assert [c.paper for c in sweep.cells] == [{"convergence_episode": 640, "turns": 2},
                                             {"convergence_episode": 300, "turns": 7}, None]


def test_set_applies_to_every_cells_base(tmp_path: Path) -> None:
    sweep = load_sweep(two_list_spec(tmp_path, "grid"), {"budget.episodes": 3, "exploration.initial": 0.5})
    assert [c.config.budget.episodes for c in sweep.cells] == [3, 3, 3, 3]
    assert [c.config.exploration.initial for c in sweep.cells] == [0.5, 0.5, 0.5, 0.5]
    assert [c.config.dqn.learning_rate for c in sweep.cells] == [0.1, 0.1, 0.01, 0.01]


def test_set_applies_to_every_config_of_a_configs_sweep() -> None:
    sweep = load_sweep(REPO / "sweeps" / "compare-m1.yaml", {"budget.episodes": 3})
    assert [c.config.budget.episodes for c in sweep.cells] == [3, 3, 3]


def test_fingerprint_changes_with_the_effective_configs(tmp_path: Path) -> None:
    spec = two_list_spec(tmp_path, "zip")
    assert load_sweep(spec).fingerprint() == load_sweep(spec).fingerprint()
    assert load_sweep(spec).fingerprint() != load_sweep(spec, {"budget.episodes": 3}).fingerprint()


@pytest.mark.parametrize("spec", sorted(p.name for p in (REPO / "sweeps").glob("*.yaml")))
def test_every_shipped_sweep_loads(spec: str) -> None:
    sweep = load_sweep(REPO / "sweeps" / spec)
    assert sweep.cells
    assert sweep.spec.seeds >= 1


BAD_SPECS = {
    "unknown_key": (f"name: bad\nbase: {M1_BASE}\nparams: {{dqn.gamma: [0.5]}}\nbogus: 1\n", "bogus",
                    "unknown key"),
    "unknown_param": (f"name: bad\nbase: {M1_BASE}\nparams: {{dqn.bogus: [1, 2]}}\n", "params.dqn.bogus",
                      "unknown key"),
    "out_of_range_value": (f"name: bad\nbase: {M1_BASE}\nparams: {{dqn.gamma: [0.5, 1.5]}}\n", "params.dqn.gamma",
                           "less than or equal to 1"),
    "missing_base": ("name: bad\nbase: no-such-experiment.yaml\nparams: {dqn.gamma: [0.5]}\n", "base",
                     "no-such-experiment.yaml not found"),
    "paper_rows_mismatch": (
        f"name: bad\nbase: {M1_BASE}\nparams: {{dqn.gamma: [0.5, 0.6]}}\n"
        "paper:\n  - {convergence_episode: 1}\n  - null\n  - null\n", "paper",
        "has 3 rows but the sweep has 2 cells"),
    "bad_mode": (f"name: bad\nbase: {M1_BASE}\nmode: random\nparams: {{dqn.gamma: [0.5]}}\n", "mode",
                 "'zip', 'grid', 'configs' or 'cells'"),
    "bad_name": (f"name: a/b\nbase: {M1_BASE}\nparams: {{dqn.gamma: [0.5]}}\n", "name", "should match pattern"),
    "zero_seeds": (f"name: bad\nbase: {M1_BASE}\nparams: {{dqn.gamma: [0.5]}}\nseeds: 0\n", "seeds",
                   "greater than or equal to 1"),
    # A model-level check: its key is the whole spec, and the sentence names the offending keys.
    "zip_unequal_lengths": (f"name: bad\nbase: {M1_BASE}\nparams:\n  dqn.learning_rate: [0.1, 0.01]\n"
                            "  dqn.gamma: [0.5, 0.6, 0.7]\n", "",
                            "every params list must have the same length (dqn.learning_rate: 2, dqn.gamma: 3)"),
    "empty_list": (f"name: bad\nbase: {M1_BASE}\nparams: {{dqn.gamma: []}}\n", "", "at least one value"),
    "zip_without_base": ("name: bad\nparams: {dqn.gamma: [0.5]}\n", "", "needs 'base'"),
    "configs_with_params": ("name: bad\nmode: configs\nconfigs: [x.yaml]\nparams: {dqn.gamma: [0.5]}\n", "",
                            "takes no 'params'"),
}


@pytest.mark.parametrize("case", sorted(BAD_SPECS))
def test_bad_spec_is_one_config_error_naming_file_and_key(tmp_path: Path, case: str) -> None:
    body, key, problem = BAD_SPECS[case]
    spec = write_spec(tmp_path / f"{case}.yaml", body)
    with pytest.raises(ConfigError) as caught:
        load_sweep(spec)
    assert caught.value.source == str(spec)
    assert caught.value.key == key
    assert problem in caught.value.problem


def test_missing_experiment_of_a_configs_sweep_names_that_file(tmp_path: Path) -> None:
    spec = write_spec(tmp_path / "cfg.yaml", "name: bad\nmode: configs\nconfigs: [missing.yaml]\n")
    with pytest.raises(ConfigError, match="file not found") as caught:
        load_sweep(spec)
    assert caught.value.source == str(tmp_path / "missing.yaml")


def test_bad_set_value_is_a_config_error(tmp_path: Path) -> None:
    with pytest.raises(ConfigError) as caught:
        load_sweep(two_list_spec(tmp_path, "zip"), {"budget.episodes": 0})
    assert caught.value.key == "budget.episodes"


def test_cli_bad_spec_exits_2_with_one_error_line_and_no_sweep_folder(tmp_path: Path) -> None:
    body, _, _ = BAD_SPECS["unknown_param"]
    spec = write_spec(tmp_path / "bad.yaml", body)
    result = subprocess.run([sys.executable, "-m", "harness", "sweep", str(spec), "--out", str(tmp_path / "out")],
                            cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert result.returncode == 2
    assert result.stdout == ""
    assert result.stderr.splitlines() == [f"error: {spec}: params.dqn.bogus: unknown key."]
    assert not (tmp_path / "out").exists()
    assert not (tmp_path / "runs").exists()


@pytest.mark.parametrize(("args", "line"), [
    (["--seeds", "0"], "error: --seeds: must be a whole number from 1 to 10,000, got 0."),
    (["--seeds", "-1"], "error: --seeds: must be a whole number from 1 to 10,000, got -1."),
    (["--workers", "0"], "error: --workers: 0: must be at least 1."),
])
def test_cli_bad_counts_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture[str], args: list[str],
                               line: str) -> None:
    spec = two_list_spec(tmp_path, "zip")
    assert main(["sweep", str(spec), "--out", str(tmp_path / "out"), *args]) == 2
    assert capsys.readouterr().err.splitlines() == [line]
    assert not (tmp_path / "out").exists()


def test_cli_sweep_over_a_range_exits_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    spec = write_spec(tmp_path / "range.yaml", f"""\
name: ranged
base: {M1_BASE}
params:
  dqn.learning_rate: {{low: 0.001, high: 0.1, log: true}}
""")
    assert main(["sweep", str(spec), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1
    assert err[0].startswith(f"error: {spec}: params.dqn.learning_rate: is a range")
    assert not (tmp_path / "out").exists()


def test_cli_sqlite_storage_exits_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    spec = two_list_spec(tmp_path, "zip")
    db = f"sqlite:///{tmp_path / 'study.db'}"
    assert main(["sweep", str(spec), "--out", str(tmp_path / "out"), "--storage", db]) == 2
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1
    assert err[0].startswith(f"error: --storage: {db}: SQLite is not safe for parallel workers")
