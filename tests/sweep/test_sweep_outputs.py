"""What a sweep shows the outside world: Optuna params and a metric name that Optuna's own tools read, one log
line per finished run when stdout is not a terminal, and ``--workers auto``."""

from __future__ import annotations

import io
import json
import os
import re
import warnings
from pathlib import Path

import optuna
import pytest
from optuna.distributions import CategoricalDistribution
from optuna.trial import TrialState
from sweep_helpers import all_pairs, run_sweep_cli, summary_line, write_spec

from harness.config.loader import validate
from harness.run import run_folder
from harness.sweep import sweep_folder as folder
from harness.sweep.dashboard import storage_of
from harness.sweep.storage import open_storage
from harness.sweep.trial_state import pair_of

RUN_LINE = re.compile(r"run cell (\d) \(dqn\.learning_rate=([0-9.]+)\) seed (\d): (converged at episode \d+|no "
                      r"convergence), (\d+\.\d) s; (\d) runs left")


@pytest.fixture(scope="module")
def finished(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, str]:
    """A finished 2-cell x 2-seed sweep run with ``--workers auto``, its stdout a pipe: (folder, stdout)."""
    folder = tmp_path_factory.mktemp("outputs")
    spec = write_spec(folder, "outputs")
    out = folder / "out"
    result = run_sweep_cli(spec, out, "--workers", "auto", "--set", "budget.episodes=3")
    assert result.returncode == 0, result.stderr
    return out, result.stdout


def test_each_trial_records_its_cells_values_as_categorical_params(finished: tuple[Path, str]) -> None:
    out, _ = finished
    study = optuna.load_study(study_name="outputs", storage=open_storage(None, out))
    trials = study.get_trials(states=(TrialState.COMPLETE,))
    assert len(trials) == 4
    for trial in trials:
        cell, _ = pair_of(trial)
        assert trial.params == {"dqn.learning_rate": [0.01, 0.001][cell]}
        assert trial.distributions == {"dqn.learning_rate": CategoricalDistribution((0.01, 0.001))}
    assert study.metric_names == ["convergence_episode"]
    # Optuna's own tools now see the sweep's search space (before: empty, importances {}).
    with warnings.catch_warnings():  # every run has the same value at this budget, which PED-ANOVA remarks on
        warnings.simplefilter("ignore", UserWarning)
        assert optuna.importance.get_param_importances(study) == {"dqn.learning_rate": 1.0}
    frame = study.trials_dataframe()
    assert sorted(frame["params_dqn.learning_rate"].tolist()) == [0.001, 0.001, 0.01, 0.01]


def test_a_sweep_logs_one_line_per_finished_run_when_stdout_is_not_a_terminal(finished: tuple[Path, str]) -> None:
    out, stdout = finished
    lines = [line for line in stdout.splitlines() if line.startswith("run ")]
    matches = [RUN_LINE.fullmatch(line) for line in lines]
    assert all(matches), lines
    assert sorted((int(m[1]), int(m[3])) for m in matches) == sorted(all_pairs(cells=2, seeds=2))
    for m in matches:
        assert float(m[2]) == [0.01, 0.001][int(m[1])]
    left = [int(m[6]) for m in matches]
    assert left == sorted(left, reverse=True) and left[-1] == 0
    assert stdout.index(lines[-1]) < stdout.index(summary_line(stdout, out))


def test_workers_auto_uses_the_usable_cores(finished: tuple[Path, str]) -> None:
    out, _ = finished
    timing = json.loads((out / "timing.json").read_text(encoding="utf-8"))
    assert timing["workers"] == len(os.sched_getaffinity(0))


def test_the_folder_reader_reads_back_what_the_sweep_wrote(finished: tuple[Path, str]) -> None:
    """`harness.sweep.sweep_folder`, the one reader of a sweep folder, on the folder a real sweep wrote."""
    out, _ = finished
    meta = folder.read_meta(out)
    assert (meta["name"], meta["seeds"], meta["overrides"]) == ("outputs", 2, {"budget.episodes": 3})
    cells = folder.read_cells(out)
    assert [(c.index, c.values) for c in cells] == [(0, {"dqn.learning_rate": 0.01}), (1, {"dqn.learning_rate": 0.001})]
    assert [c.config["dqn"]["learning_rate"] for c in cells] == [0.01, 0.001]
    assert [c.paper["convergence_episode"] for c in cells] == [640, None]
    assert folder.read_timing(out)["complete"] == 4
    assert folder.read_timing(out / "cell-0") == {}  # no timing.json there
    for cell in cells:
        seeds = folder.finished_seed_dirs(out, cell.index)
        assert list(seeds) == list(folder.seed_dirs(out, cell.index)) == [0, 1]
        for seed, path in seeds.items():
            assert path == folder.seed_dir(out, cell.index, seed) == out / f"cell-{cell.index}" / f"seed-{seed}"
            assert run_folder.read_summary(path)["episodes"] == len(run_folder.read_episodes(path)) == 3
    grid = folder.map_of(validate(cells[0].config, "cells"))
    assert (grid.shape, grid.start, grid.goal) == ((9, 9), (0, 0), (8, 8))


def test_optuna_dashboard_shows_the_sweeps_search_space_metric_and_importances(finished: tuple[Path, str]) -> None:
    from wsgiref.util import setup_testing_defaults

    optuna_dashboard = pytest.importorskip("optuna_dashboard", reason="pip install -e '.[dashboard]'")
    out, _ = finished
    app = optuna_dashboard.wsgi(storage_of(out))  # what `make dashboard SWEEP=...` serves

    def get(path: str) -> dict:
        status: list[str] = []
        environ: dict = {}
        setup_testing_defaults(environ)
        environ.update(PATH_INFO=path, **{"wsgi.errors": io.StringIO()})
        body = b"".join(app(environ, lambda code, headers, exc_info=None: status.append(code)))
        assert status == ["200 OK"], (path, status, body[:500])
        return json.loads(body)

    [summary] = get("/api/studies")["study_summaries"]
    assert summary["study_name"] == "outputs"
    study = get(f"/api/studies/{summary['study_id']}")
    assert study["objective_names"] == ["convergence_episode"]
    [space] = study["union_search_space"]
    assert space["name"] == "dqn.learning_rate"
    assert [c["value"] for c in space["distribution"]["choices"]] == ["0.01", "0.001"]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        importances = get(f"/api/studies/{summary['study_id']}/param_importances")["param_importances"]
    assert [(p["name"], p["importance"]) for p in importances[0]] == [("dqn.learning_rate", 1.0)]
