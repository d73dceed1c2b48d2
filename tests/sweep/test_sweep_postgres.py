"""Two sweep processes sharing one study on a real PostgreSQL server (``.ci/run`` starts one on a loopback port).

The server's URL comes from ``GRIDNAV_TEST_PG_URL``. Without it, or with a server that does not answer, these tests
skip on a workstation but fail under CI, where the server is part of the test setup.
"""

from __future__ import annotations

import json
import os
import shlex
import signal
import subprocess
import sys
import time
import uuid
from pathlib import Path

import optuna
import pandas as pd
import pytest
from optuna.trial import TrialState
from sweep_helpers import ENGINES, all_pairs, complete_pairs, engine_args, summary_line, sweep_command, write_spec

from harness.cli import main
from harness.sweep.storage import open_storage
from harness.sweep.trial_state import pair_of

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


@pytest.mark.parametrize("engine", ENGINES)
def test_two_sweep_processes_share_one_study_and_run_every_pair_once(tmp_path: Path, pg_url: str,
                                                                      study_name: str, engine: str) -> None:
    spec = write_spec(tmp_path, study_name)
    # a batched worker of 2 runs, so that the first process does not claim all 8 before the second starts
    batch = ("--batch-size-runs", "2") if engine != "sb3" else ()
    args = ("--storage", pg_url, "--workers", "1", "--seeds", "4", "--set", "budget.episodes=30",
            *engine_args(engine), *batch)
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


# --- faults: a host killed, a server outage, a fresh database, a password --------------------------------------

FAST_HEARTBEAT = {"GRIDNAV_HEARTBEAT_SECONDS": "1", "GRIDNAV_HEARTBEAT_GRACE_SECONDS": "4"}


def on_host(host: str, command: list[str]) -> list[str]:
    """``command`` run as if on another machine: in its own UTS namespace, with its own host name."""
    return ["unshare", "-u", "sh", "-c", f'hostname {host} && exec "$@"', "sh", *command]


def pg_trials(url: str, name: str) -> list[optuna.trial.FrozenTrial]:
    storage = optuna.storages.RDBStorage(url)
    try:
        return optuna.load_study(study_name=name, storage=storage).get_trials(deepcopy=False)
    except KeyError:
        return []
    finally:
        storage.remove_session()
        storage.engine.dispose()


def heartbeat_count(url: str, trial_id: int) -> int:
    import sqlalchemy

    engine = sqlalchemy.create_engine(url)
    try:
        with engine.connect() as conn:
            return conn.execute(sqlalchemy.text("SELECT count(*) FROM trial_heartbeats WHERE trial_id = :t"),
                                {"t": trial_id}).scalar_one()
    finally:
        engine.dispose()


def wait_for(proc: subprocess.Popen, check, what: str, timeout: float = 120):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        assert proc.poll() is None, f"the sweep ended before {what}"
        found = check()
        if found:
            return found
        time.sleep(0.2)
    pytest.fail(f"timed out waiting for {what}")


def test_another_host_fails_a_killed_hosts_trial_after_the_heartbeat_grace_and_reruns_it(
        tmp_path: Path, pg_url: str, study_name: str) -> None:
    if subprocess.run(["unshare", "-u", "true"], capture_output=True).returncode != 0:
        _unavailable("unshare -u does not work here (needs root or user namespaces)")
    spec = write_spec(tmp_path, study_name)
    args = ("--storage", pg_url, "--workers", "1", "--seeds", "2", "--set", "budget.episodes=60")
    env = {**os.environ, **FAST_HEARTBEAT}
    logs = {host: (tmp_path / f"{host}.log").open("w") for host in ("hostA", "hostB")}
    try:
        host_a = subprocess.Popen(on_host("hostA", sweep_command(spec, tmp_path / "a", *args)), cwd=tmp_path,
                                  env=env, stdout=logs["hostA"], stderr=subprocess.STDOUT, start_new_session=True)
        host_b = subprocess.Popen(on_host("hostB", sweep_command(spec, tmp_path / "b", *args)), cwd=tmp_path,
                                  env=env, stdout=logs["hostB"], stderr=subprocess.STDOUT)

        def a_beating() -> optuna.trial.FrozenTrial | None:
            for trial in pg_trials(pg_url, study_name):
                if (trial.state == TrialState.RUNNING and trial.user_attrs.get("host") == "hostA"
                        and heartbeat_count(pg_url, trial._trial_id) == 1):
                    return trial
            return None

        victim = wait_for(host_a, a_beating, "host A ran a trial with a heartbeat")
        os.killpg(host_a.pid, signal.SIGKILL)  # host A is gone mid-trial, its workers with it
        host_a.wait()
        try:
            code = host_b.wait(timeout=180)
        except subprocess.TimeoutExpired:
            host_b.kill()
            pytest.fail("host B waited forever on host A's RUNNING trial")
    finally:
        for log in logs.values():
            log.close()
    assert code == 0, (tmp_path / "hostB.log").read_text(encoding="utf-8")
    trials = {t.number: t for t in pg_trials(pg_url, study_name)}
    assert trials[victim.number].state == TrialState.FAIL
    assert complete_pairs(list(trials.values())) == all_pairs(cells=2, seeds=2)
    rerun = [t for t in trials.values() if t.state == TrialState.COMPLETE and pair_of(t) == pair_of(victim)]
    assert rerun[0].user_attrs["host"] == "hostB"
    assert rerun[0].number > victim.number


@pytest.fixture(scope="module")
def own_server() -> dict[str, str]:
    """A throw-away PostgreSQL server of this test module on another loopback port, which tests stop and start;
    over TCP it authenticates by password (scram), as `.ci/start-postgres`'s server does."""
    import shutil
    import socket
    import tempfile

    found = sorted(Path("/usr/lib/postgresql").glob("*/bin/pg_ctl"))
    if not found or os.geteuid() != 0:
        _unavailable("no PostgreSQL binaries under /usr/lib/postgresql, or not root (the server runs as postgres)")
    bin_dir = found[-1].parent
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
    data = Path(tempfile.mkdtemp(prefix="gridnav-pg-outage-", dir="/tmp"))
    shutil.chown(data, "postgres")
    server = {"bin": str(bin_dir), "data": str(data), "port": str(port),
              "url": f"postgresql+psycopg2://postgres:own-pw@127.0.0.1:{port}/postgres"}
    (data / "pw").write_text("own-pw\n", encoding="utf-8")
    shutil.chown(data / "pw", "postgres")
    subprocess.run(["su", "postgres", "-c", f"{bin_dir}/initdb -D {data}/db -U postgres --auth-local=trust "
                    f"--auth-host=scram-sha-256 --pwfile={data}/pw"], check=True, capture_output=True)
    server["data"] = str(data / "db")
    pg_ctl(server, "start")
    yield server
    pg_ctl(server, "stop")
    shutil.rmtree(data, ignore_errors=True)


def pg_ctl(server: dict[str, str], action: str) -> None:
    """Start or stop (fast: connections are dropped, as in a crash or a restart) the test's own server."""
    options = f"-o '-p {server['port']} -k /tmp -c listen_addresses=127.0.0.1' -l {server['data']}/log"
    command = f"{server['bin']}/pg_ctl -D {server['data']} -w " + (
        f"{options} start" if action == "start" else "-m fast stop")
    subprocess.run(["su", "postgres", "-c", command], check=True, capture_output=True)


def away_until_it_ends(proc: subprocess.Popen, server: dict[str, str], check, what: str,
                       timeout: float = 120) -> tuple[list, str]:
    """Once ``check()`` finds trials (``what``), stop the server until ``proc`` ends; return what ``check``
    found and ``proc``'s stderr. The server is started again, and ``proc`` killed, whatever happens."""
    try:
        found = wait_for(proc, check, what)
        pg_ctl(server, "stop")
        try:
            _, stderr = proc.communicate(timeout=timeout)
        finally:
            pg_ctl(server, "start")
    finally:
        if proc.poll() is None:
            proc.kill()
    return found, stderr


def _read_whole(path: Path) -> dict | None:
    """A kept result as JSON, or None while it is not there or not yet whole (it is written by a rename, so a
    reader sees all of it or none; a stored result's file is removed)."""
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (FileNotFoundError, json.JSONDecodeError):
        return None


def test_an_outage_mid_sweep_is_retried_and_a_result_finished_meanwhile_is_kept_and_stored(
        tmp_path: Path, own_server: dict[str, str]) -> None:
    url = own_server["url"]
    name = f"outage-{uuid.uuid4().hex[:8]}"
    spec = write_spec(tmp_path, name)
    out = tmp_path / "out"
    env = {**os.environ, "GRIDNAV_STORAGE_RETRY_SECONDS": "90", "GRIDNAV_HEARTBEAT_SECONDS": "1",
           "GRIDNAV_HEARTBEAT_GRACE_SECONDS": "60"}
    proc = subprocess.Popen(sweep_command(spec, out, "--storage", url, "--workers", "1", "--seeds", "2", "--set",
                                          "budget.episodes=30"), cwd=tmp_path, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    try:
        running = wait_for(proc, lambda: [t for t in pg_trials(url, name) if t.state == TrialState.RUNNING
                                          and "pid" in t.user_attrs], "a trial ran")
        pg_ctl(own_server, "stop")
        try:
            # The run finishes while the server is away: its result is kept on disk, not lost.
            pending = wait_for(proc, lambda: list((out / "pending-results").glob("trial-*.json")),
                               "the finished run's result was kept", timeout=60)
            kept = wait_for(proc, lambda: _read_whole(pending[0]), "the kept result was readable", timeout=30)
        finally:
            pg_ctl(own_server, "start")
        stdout, stderr = proc.communicate(timeout=180)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, stderr
    assert summary_line(stdout, out).startswith(f"{out}: 4 runs complete, 0 failed;")
    assert "Traceback" not in stderr, stderr
    assert not list((out / "pending-results").glob("trial-*.json"))  # stored once the server was back
    trials = {t.number: t for t in pg_trials(url, name)}
    assert complete_pairs(list(trials.values())) == all_pairs(cells=2, seeds=2)
    assert len(trials) == 4  # nothing ran twice
    assert trials[running[0].number].state == TrialState.COMPLETE
    assert kept["number"] == running[0].number  # the result kept during the outage was the run in flight's


def test_an_outage_past_the_retry_bound_is_one_error_line_and_the_resume_stores_the_kept_result(
        tmp_path: Path, own_server: dict[str, str]) -> None:
    url = own_server["url"]
    name = f"away-{uuid.uuid4().hex[:8]}"
    spec = write_spec(tmp_path, name)
    out = tmp_path / "out"
    args = ("--storage", url, "--workers", "1", "--seeds", "2", "--set", "budget.episodes=30")
    # The bound must outlast the run in flight (30 tiny episodes, a few seconds; much longer on a loaded machine).
    env = {**os.environ, "GRIDNAV_STORAGE_RETRY_SECONDS": "40"}
    proc = subprocess.Popen(sweep_command(spec, out, *args), cwd=tmp_path, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    running, stderr = away_until_it_ends(proc, own_server, lambda: [
        t for t in pg_trials(url, name) if t.state == TrialState.RUNNING and "pid" in t.user_attrs], "a trial ran")
    assert proc.returncode == 1, stderr
    assert "Traceback" not in stderr, stderr
    lines = stderr.strip().splitlines()
    assert len(lines) == 1, stderr
    shown = url.replace(":own-pw@", ":***@")  # the password is masked in every message
    assert "own-pw" not in stderr
    assert lines[0].startswith(f"error: --storage: {shown}: the study storage did not answer for 40 s while "), lines[0]
    assert "exceeding max length" not in lines[0]
    assert lines[0].endswith(f"resume with: harness sweep {spec} --out {out} --seeds 2 --storage "
                             f"{shlex.quote(shown)} --set budget.episodes=30"), lines[0]
    # The run that finished during the outage was kept on disk; the resume stores it instead of running it again.
    pending = list((out / "pending-results").glob("trial-*.json"))
    assert [json.loads(p.read_text(encoding="utf-8"))["number"] for p in pending] == [running[0].number]
    run_dir = out / f"cell-{running[0].user_attrs['cell']}" / f"seed-{running[0].user_attrs['seed']}"
    written = (run_dir / "summary.json").stat().st_mtime_ns

    resumed = subprocess.run(sweep_command(spec, out, *args), cwd=tmp_path, capture_output=True, text=True,
                             timeout=240)
    assert resumed.returncode == 0, resumed.stderr
    trials = {t.number: t for t in pg_trials(url, name)}
    assert complete_pairs(list(trials.values())) == all_pairs(cells=2, seeds=2)
    assert trials[running[0].number].state == TrialState.COMPLETE
    assert (run_dir / "summary.json").stat().st_mtime_ns == written
    assert not list((out / "pending-results").glob("trial-*.json"))


def test_processes_opening_a_fresh_database_at_once_all_succeed(tmp_path: Path, own_server: dict[str, str]) -> None:
    import sqlalchemy

    database = f"fresh_{uuid.uuid4().hex[:8]}"
    admin = sqlalchemy.create_engine(own_server["url"], isolation_level="AUTOCOMMIT")
    with admin.connect() as conn:
        conn.execute(sqlalchemy.text(f"CREATE DATABASE {database}"))
    url = own_server["url"].rsplit("/", 1)[0] + f"/{database}"
    go = tmp_path / "go"
    # Each process imports everything, says so, and waits for the go file, so that all create Optuna's tables
    # at the same moment (without this test's fix, most of 6 such processes fail with an IntegrityError).
    code = ("import sys, os; from pathlib import Path; from harness.sweep.storage import open_storage; "
            "print('ready', flush=True)\n"
            "while not os.path.exists(sys.argv[2]): pass\n"
            "open_storage(sys.argv[1], Path('.'))")
    procs = [subprocess.Popen([sys.executable, "-c", code, url, str(go)], stdout=subprocess.PIPE,
                              stderr=subprocess.STDOUT, text=True) for _ in range(6)]
    try:
        for proc in procs:
            assert proc.stdout.readline() == "ready\n"
        go.touch()
        results = [(proc.wait(timeout=120), proc.stdout.read()) for proc in procs]
    finally:
        for proc in procs:
            if proc.poll() is None:
                proc.kill()
        with admin.connect() as conn:
            conn.execute(sqlalchemy.text(f"DROP DATABASE IF EXISTS {database} WITH (FORCE)"))
        admin.dispose()
    assert [code for code, _ in results] == [0] * 6, [text for _, text in results]


def test_a_password_in_the_storage_url_is_masked_everywhere_and_the_folder_still_reports(
        tmp_path: Path, pg_url: str, study_name: str) -> None:
    import sqlalchemy

    url = sqlalchemy.engine.make_url(pg_url)
    password = url.password or "s3cret-Pw-4711"  # a server that trusts ignores the password
    user, rest = url.username, pg_url.split("@", 1)[1]
    with_password = url.set(password=password).render_as_string(hide_password=False)
    without_password = f"postgresql+psycopg2://{user}@{rest}"
    spec = write_spec(tmp_path, study_name)
    out = tmp_path / "out"
    ran = subprocess.run(sweep_command(spec, out, "--storage", with_password, "--seeds", "1", "--set",
                                       "budget.episodes=3"), cwd=tmp_path, capture_output=True, text=True,
                         timeout=240)
    assert ran.returncode == 0, ran.stderr
    # The folder's server is opened only when the user names it: here without the password, from PGPASSWORD.
    report = subprocess.run([sys.executable, "-m", "harness", "report", str(out), "--storage", without_password],
                            cwd=tmp_path, capture_output=True, text=True, timeout=240,
                            env={**os.environ, "PGPASSWORD": password})
    assert report.returncode == 0, report.stderr
    bad = f"postgresql+psycopg2://{user}:{password}@127.0.0.1:1/postgres"  # nothing listens on port 1
    refused = subprocess.run(sweep_command(spec, tmp_path / "other", "--storage", bad), cwd=tmp_path,
                             capture_output=True, text=True, timeout=120)
    assert refused.returncode == 2
    assert refused.stderr.startswith(f"error: --storage: postgresql+psycopg2://{user}:***@127.0.0.1:1/postgres: "
                                     "cannot open the study storage (OperationalError: ")
    outputs = [ran.stdout, ran.stderr, report.stdout, report.stderr, refused.stdout, refused.stderr]
    for text in outputs:
        assert password not in text
    files = [path for path in out.rglob("*") if path.is_file()]
    assert len(files) > 10
    for path in files:
        assert password.encode() not in path.read_bytes(), path
    meta = json.loads((out / "sweep.json").read_text(encoding="utf-8"))
    assert meta["storage"] == f"postgresql+psycopg2://{user}:***@{rest}"


@pytest.mark.parametrize("engine", ENGINES)
def test_a_worker_whose_trial_another_process_failed_drops_its_work(tmp_path: Path, pg_url: str,
                                                                     study_name: str, engine: str) -> None:
    """A worker frozen past the grace on one host (SIGSTOP, a stalled network) has its trial failed by another
    host, which runs the pair again; after SIGCONT it trained on, rewrote that run folder and stored a second
    COMPLETE trial for the pair. Its heartbeat now sees the trial is no longer its own: it stops at the end of the
    episode (writing no run file), stores nothing, and the pair has one COMPLETE trial, the re-run's."""
    from harness.sweep.study import fail_trial

    spec, out = write_spec(tmp_path, study_name), tmp_path / "out"
    env = {**os.environ, "GRIDNAV_HEARTBEAT_SECONDS": "1", "GRIDNAV_HEARTBEAT_GRACE_SECONDS": "60"}
    args = ("--storage", pg_url, "--workers", "1", "--seeds", "1", "--set", "budget.episodes=null", "--set",
            "budget.timesteps=3000", *engine_args(engine))  # about 20 s a run: the trial is failed while it trains
    proc = subprocess.Popen(sweep_command(spec, out, *args), cwd=tmp_path, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    deadline, victim = time.monotonic() + 120, None
    while victim is None and time.monotonic() < deadline:
        victim = next((t for t in pg_trials(pg_url, study_name)
                       if t.state == TrialState.RUNNING and "pid" in t.user_attrs), None)
        time.sleep(0.2)
    assert victim is not None, "no trial ran"
    storage = optuna.storages.RDBStorage(pg_url)
    try:  # what another host's stale-trial check does once the worker's heartbeats stopped past the grace
        assert fail_trial(storage, victim, {})
    finally:
        storage.remove_session()
        storage.engine.dispose()
    _, stderr = proc.communicate(timeout=300)
    cell, seed = pair_of(victim)
    assert f"warning: run cell {cell} seed {seed}: its trial {victim.number} was failed by another process" in stderr
    assert proc.returncode == 0, stderr[-2000:]
    trials = pg_trials(pg_url, study_name)
    # One COMPLETE trial per pair: the pair's run again (here by the same sweep, which found it missing), never
    # the dropped run's result stored late beside it.
    assert complete_pairs(trials) == all_pairs(cells=2, seeds=1)
    assert not [t.number for t in trials if "stored_late_for" in t.user_attrs]
    assert [t.state for t in trials if t.number == victim.number] == [TrialState.FAIL]


# --- harness tune across a server restart ---------------------------------------------------------------------

def write_tune_spec(tmp_path: Path, name: str, timesteps: int) -> Path:
    """A search over the paper's DQN's learning rate on M1, one seed a trial, ``timesteps`` environment steps."""
    import yaml
    from conftest import EXPERIMENTS

    spec = {"name": name, "base": str(EXPERIMENTS / "m1.yaml"),
            "params": {"dqn.learning_rate": {"low": 0.0001, "high": 0.01, "log": True}},
            "seeds": 1, "set": {"budget.episodes": None, "budget.timesteps": timesteps}}
    path = tmp_path / f"{name}.yaml"
    path.write_text(yaml.safe_dump(spec), encoding="utf-8")
    return path


def tune_command(spec: Path, out: Path, url: str, trials: int) -> list[str]:
    return [sys.executable, "-m", "harness", "tune", str(spec), "--trials", str(trials), "--workers", "1",
            "--out", str(out), "--storage", url]


def start_tune(spec: Path, out: Path, url: str, trials: int, retry_seconds: int) -> subprocess.Popen:
    env = {**os.environ, "GRIDNAV_STORAGE_RETRY_SECONDS": str(retry_seconds)}
    return subprocess.Popen(tune_command(spec, out, url, trials), cwd=out.parent, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)


def reporting(url: str, study: str):
    """A check for `wait_for`: the study's running trials that reported progress."""
    return lambda: [t for t in pg_trials(url, study) if t.state == TrialState.RUNNING and t.intermediate_values]


def test_a_server_restart_during_tune_is_retried_and_the_search_finishes(
        tmp_path: Path, own_server: dict[str, str]) -> None:
    url = own_server["url"]
    name = f"tune-restart-{uuid.uuid4().hex[:8]}"
    spec, out = write_tune_spec(tmp_path, name, timesteps=1500), tmp_path / "out"
    proc = start_tune(spec, out, url, trials=3, retry_seconds=90)
    try:
        wait_for(proc, reporting(url, f"{name}-tune"), "a trial reported its progress")
        pg_ctl(own_server, "stop")  # a restart: every connection dropped, the server away for a while
        time.sleep(4)
        pg_ctl(own_server, "start")
        stdout, stderr = proc.communicate(timeout=300)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, stderr
    assert "Traceback" not in stderr, stderr
    states = [t.state for t in pg_trials(url, f"{name}-tune")]
    assert len(states) == 3 and all(s in (TrialState.COMPLETE, TrialState.PRUNED) for s in states), states
    assert stdout.startswith(f"{out}: trials: "), stdout


def test_an_outage_past_the_bound_during_tune_is_one_line_and_the_resume_fails_the_trial_left_running(
        tmp_path: Path, own_server: dict[str, str]) -> None:
    url = own_server["url"]
    name = f"tune-away-{uuid.uuid4().hex[:8]}"
    spec, out = write_tune_spec(tmp_path, name, timesteps=1500), tmp_path / "out"
    proc = start_tune(spec, out, url, trials=2, retry_seconds=6)
    running, stderr = away_until_it_ends(proc, own_server, reporting(url, f"{name}-tune"),
                                         "a trial reported its progress")
    assert proc.returncode == 1, stderr
    assert "Traceback" not in stderr, stderr
    lines = stderr.strip().splitlines()
    assert len(lines) == 1, stderr
    shown = url.replace(":own-pw@", ":***@")  # the password is masked in every message
    assert "own-pw" not in stderr
    assert lines[0].startswith(f"error: --storage: {shown}: the study storage did not answer for 6 s while "), lines
    assert lines[0].endswith(f"resume with: harness tune {spec} --trials 2 --workers 1 --out {out} "
                             f"--storage {shlex.quote(shown)}"), lines[0]
    assert pg_trials(url, f"{name}-tune")[running[0].number].state == TrialState.RUNNING

    resumed = subprocess.run(tune_command(spec, out, url, trials=2), cwd=tmp_path, capture_output=True, text=True,
                             timeout=300)
    assert resumed.returncode == 0, resumed.stderr
    trials = pg_trials(url, f"{name}-tune")
    assert trials[running[0].number].state == TrialState.FAIL  # failed on resume, not counted, not waited on
    counted = [t for t in trials if t.state in (TrialState.COMPLETE, TrialState.PRUNED)]
    assert len(counted) == 2, [t.state for t in trials]
