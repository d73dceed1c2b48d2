"""Two sweep processes sharing one study on a real PostgreSQL server (``.ci/run`` starts one on a loopback port).

The server's URL comes from ``GRIDNAV_TEST_PG_URL``. Without it, or with a server that does not answer, these tests
skip on a workstation but fail under CI, where the server is part of the test setup.
"""

from __future__ import annotations

import os
import subprocess
import uuid
from pathlib import Path

import optuna
import pandas as pd
import pytest
from optuna.trial import TrialState
from sweep_helpers import all_pairs, complete_pairs, sweep_command, write_spec

from harness.cli import main
from harness.sweep.study import open_storage, pair_of

# Optuna marks RDBStorage's heartbeat_interval experimental; the sweep relies on it on purpose.
pytestmark = pytest.mark.filterwarnings("ignore::optuna.exceptions.ExperimentalWarning")


def _unavailable(reason: str) -> None:
    if os.environ.get("CI"):
        pytest.fail(f"{reason}, and CI is set: the PostgreSQL tests must run in CI (.ci/run starts the server).")
    pytest.skip(reason)


@pytest.fixture(scope="module")
def pg_url() -> str:
    url = os.environ.get("GRIDNAV_TEST_PG_URL")
    if not url:
        _unavailable("GRIDNAV_TEST_PG_URL is not set")
    import sqlalchemy

    engine = sqlalchemy.create_engine(url, connect_args={"connect_timeout": 5})
    try:
        with engine.connect():
            pass
    except sqlalchemy.exc.SQLAlchemyError as exc:
        _unavailable(f"no PostgreSQL server answers at GRIDNAV_TEST_PG_URL={url} ({exc.__class__.__name__})")
    finally:
        engine.dispose()
    return url


@pytest.fixture
def study_name(pg_url: str):
    """A name no earlier test run used in this database; the study is deleted afterwards."""
    name = f"pg-{uuid.uuid4().hex[:12]}"
    yield name
    storage = optuna.storages.RDBStorage(pg_url)
    try:
        optuna.delete_study(study_name=name, storage=storage)
    except KeyError:
        pass
    finally:
        storage.remove_session()
        storage.engine.dispose()


def test_two_sweep_processes_share_one_study_and_run_every_pair_once(tmp_path: Path, pg_url: str,
                                                                      study_name: str) -> None:
    spec = write_spec(tmp_path, study_name)
    args = ("--storage", pg_url, "--workers", "1", "--seeds", "4", "--set", "budget.episodes=30")
    outs = [tmp_path / "machine-a", tmp_path / "machine-b"]
    logs = [(tmp_path / f"{out.name}.log").open("w") for out in outs]
    try:
        procs = [subprocess.Popen(sweep_command(spec, out, *args), cwd=tmp_path, stdout=log, stderr=subprocess.STDOUT)
                 for out, log in zip(outs, logs, strict=True)]
        codes = [proc.wait(timeout=240) for proc in procs]
    finally:
        for log in logs:
            log.close()
    output = [(tmp_path / f"{out.name}.log").read_text(encoding="utf-8") for out in outs]
    assert codes == [0, 0], output

    storage = open_storage(pg_url, tmp_path)
    trials = optuna.load_study(study_name=study_name, storage=storage).get_trials(deepcopy=False)
    assert complete_pairs(trials) == all_pairs(cells=2, seeds=4)
    number_of = {t.number: t for t in trials}
    for trial in trials:
        if trial.state != TrialState.COMPLETE:
            # Both processes may enqueue a missing pair at once; the later claim is dropped, never run.
            assert trial.state == TrialState.PRUNED
            assert pair_of(number_of[trial.user_attrs["duplicate_of"]]) == pair_of(trial)

    complete = [t for t in trials if t.state == TrialState.COMPLETE]
    by_machine = {out: [t for t in complete if Path(t.user_attrs["run_dir"]).parent.parent == out] for out in outs}
    assert sum(len(done) for done in by_machine.values()) == 8
    assert all(by_machine.values()), {out.name: len(done) for out, done in by_machine.items()}
    pids = [{t.user_attrs["pid"] for t in done} for done in by_machine.values()]
    assert not pids[0] & pids[1]
    for trial in complete:
        assert (Path(trial.user_attrs["run_dir"]) / "summary.json").exists()

    tables = [(out / "trend_table.csv").read_text(encoding="utf-8") for out in outs]
    assert tables[0] == tables[1]
    table = pd.read_csv(outs[0] / "trend_table.csv")
    assert table["seeds"].tolist() == [4, 4]
    assert table["dqn.learning_rate"].tolist() == [0.01, 0.001]


def test_an_unreachable_storage_is_one_error_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    spec = write_spec(tmp_path, "unreachable")
    url = "postgresql+psycopg2://postgres@127.0.0.1:1/postgres"
    assert main(["sweep", str(spec), "--out", str(tmp_path / "out"), "--storage", url]) == 2
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1
    assert err[0].startswith(f"error: --storage: {url}: cannot open the study storage (OperationalError: ")
