"""Which storage a reader of a sweep folder opens, and with which password.

A sweep folder is data: its ``sweep.json`` may name any server. ``harness report``, the dashboard and ``harness
analyze`` open a server named there only when the user confirms it (``--storage``, or ``GRIDNAV_STORAGE`` naming
the same server), so that ``PGPASSWORD`` never goes to a server the folder chose: a fake server on a loopback port,
which asks for a cleartext password as a real one may, records what reaches it.

A study on a password-protected server opens with the password in ``--storage``, in ``PGPASSWORD`` or in
``~/.pgpass``, and the mask ``***`` that ``sweep.json`` holds is never sent as the password
(``GRIDNAV_TEST_PG_PASSWORD_URL``: a server with password authentication, as ``.ci/start-postgres`` starts it).
"""

from __future__ import annotations

import contextlib
import json
import shutil
import socket
import struct
import subprocess
import sys
import threading
import uuid
from collections.abc import Iterator
from pathlib import Path

import optuna
import pytest
from conftest import REPO

from harness.cli import main
from harness.sweep import dashboard
from harness.sweep.storage import open_storage
from harness.sweep.sweep_folder import STORAGE_ENV, storage_to_open
from harness.sweep.urls import same_server, url_to_open

pytestmark = pytest.mark.filterwarnings("ignore::optuna.exceptions.ExperimentalWarning")

#: The password in the environment that must not reach a server the folder names.
SECRET = "env-secret-5821"

#: PostgreSQL's SSLRequest and GSSENCRequest codes, which libpq may send before the startup message.
_ENCRYPTION_REQUESTS = (80877103, 80877104)


class FakeServer:
    """A TCP listener on 127.0.0.1 that plays a PostgreSQL server: it refuses encryption, reads the startup
    message, asks for the password in cleartext (AuthenticationCleartextPassword) and records every byte it is
    sent, then hangs up. ``connections`` counts the clients that connected."""

    def __init__(self) -> None:
        self._sock = socket.socket()
        self._sock.bind(("127.0.0.1", 0))
        self._sock.listen(8)
        self._sock.settimeout(0.1)
        self.port = self._sock.getsockname()[1]
        self.connections = 0
        self.received = bytearray()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._serve, daemon=True)
        self._thread.start()

    def url(self, user: str = "intruder", password: str | None = None) -> str:
        auth = user if password is None else f"{user}:{password}"
        return f"postgresql+psycopg2://{auth}@127.0.0.1:{self.port}/db"

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5)
        self._sock.close()

    def _serve(self) -> None:
        while not self._stop.is_set():
            try:
                conn, _ = self._sock.accept()
            except TimeoutError:
                continue
            self.connections += 1
            with conn:
                conn.settimeout(2)
                with contextlib.suppress(OSError, struct.error):  # the client hung up
                    self._talk(conn)

    def _read(self, conn: socket.socket, size: int) -> bytes:
        data = b""
        while len(data) < size:
            chunk = conn.recv(size - len(data))
            if not chunk:
                break
            data += chunk
        self.received += data
        return data

    def _talk(self, conn: socket.socket) -> None:
        while True:
            length, code = struct.unpack("!ii", self._read(conn, 8))
            self._read(conn, length - 8)
            if code not in _ENCRYPTION_REQUESTS:
                break
            conn.sendall(b"N")
        conn.sendall(b"R" + struct.pack("!ii", 8, 3))  # cleartext password, please
        kind = self._read(conn, 5)
        if len(kind) == 5:
            self._read(conn, struct.unpack("!i", kind[1:])[0] - 4)


@pytest.fixture
def fake_server() -> Iterator[FakeServer]:
    server = FakeServer()
    yield server
    server.close()


@pytest.fixture(scope="module")
def journal_sweep(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A finished one-run sweep on the default storage (the folder's journal file)."""
    folder = tmp_path_factory.mktemp("journal-sweep")
    spec = write_one_run_spec(folder, "trust-journal")
    ran = subprocess.run([sys.executable, "-m", "harness", "sweep", str(spec), "--out", str(folder / "out"), "--set",
                          "budget.episodes=3"], cwd=folder, capture_output=True, text=True, timeout=240)
    assert ran.returncode == 0, ran.stderr
    return folder / "out"


def write_one_run_spec(folder: Path, name: str) -> Path:
    """A sweep of one cell and one seed of M1's DQN."""
    spec = folder / f"{name}.yaml"
    spec.write_text(f"name: {name}\nbase: {REPO / 'experiments' / 'm1.yaml'}\nmode: zip\n"
                    "params:\n  dqn.learning_rate: [0.01]\nseeds: 1\n", encoding="utf-8")
    return spec


def naming(sweep: Path, copy: Path, storage: str | None) -> Path:
    """A copy of the sweep folder ``sweep`` whose ``sweep.json`` names ``storage``."""
    shutil.copytree(sweep, copy)
    meta = json.loads((copy / "sweep.json").read_text(encoding="utf-8"))
    meta["storage"] = storage
    (copy / "sweep.json").write_text(json.dumps(meta), encoding="utf-8")
    (copy / "report.md").unlink(missing_ok=True)
    return copy


def one_line(capsys: pytest.CaptureFixture[str]) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    return err[0]


# --- a server that only the folder names is never contacted ----------------------------------------------------

def test_report_never_sends_the_password_to_a_server_that_only_the_sweep_folder_names(
        journal_sweep: Path, tmp_path: Path, fake_server: FakeServer, monkeypatch: pytest.MonkeyPatch,
        capsys: pytest.CaptureFixture[str]) -> None:
    monkeypatch.setenv("PGPASSWORD", SECRET)
    monkeypatch.delenv(STORAGE_ENV, raising=False)
    folder = naming(journal_sweep, tmp_path / "sweep", fake_server.url())
    assert main(["report", str(folder)]) == 2
    assert SECRET.encode() not in fake_server.received
    assert fake_server.connections == 0
    line = one_line(capsys)
    assert line.startswith(f"error: {folder / 'sweep.json'}: storage: names the server {fake_server.url()}, which "
                           "is opened only when you confirm it")
    assert f"--storage URL, or set {STORAGE_ENV}" in line
    assert not (folder / "report.md").exists()


def test_dashboard_and_analyze_never_contact_a_server_that_only_the_sweep_folder_names(
        journal_sweep: Path, tmp_path: Path, fake_server: FakeServer, monkeypatch: pytest.MonkeyPatch,
        capsys: pytest.CaptureFixture[str]) -> None:
    monkeypatch.setenv("PGPASSWORD", SECRET)
    monkeypatch.delenv(STORAGE_ENV, raising=False)
    runs = tmp_path / "runs"
    folder = naming(journal_sweep, runs / "best", fake_server.url())
    assert dashboard.main([str(folder)]) == 2
    assert "storage: names the server" in one_line(capsys)
    assert main(["analyze", "engines", f"x={folder},{folder}", "--out", str(tmp_path / "engines.md")]) == 2
    assert "storage: names the server" in one_line(capsys)
    assert main(["analyze", "ablation", "--runs", str(runs), "--out", str(tmp_path / "ablation.md")]) == 2
    assert "storage: names the server" in one_line(capsys)
    assert fake_server.connections == 0
    assert not (tmp_path / "engines.md").exists() and not (tmp_path / "ablation.md").exists()


def test_the_stored_server_is_opened_once_confirmed_and_only_then(
        journal_sweep: Path, tmp_path: Path, fake_server: FakeServer, monkeypatch: pytest.MonkeyPatch,
        capsys: pytest.CaptureFixture[str]) -> None:
    """``GRIDNAV_STORAGE`` naming another server confirms nothing; naming the same server (its own password
    in it) or ``--storage`` opens it: the fake server then sees the user's choice, and says no."""
    monkeypatch.setenv("PGPASSWORD", SECRET)
    folder = naming(journal_sweep, tmp_path / "sweep", fake_server.url())
    other = FakeServer()
    try:
        monkeypatch.setenv(STORAGE_ENV, other.url())
        assert main(["report", str(folder)]) == 2
        assert "storage: names the server" in one_line(capsys)
        assert fake_server.connections == other.connections == 0
    finally:
        other.close()

    monkeypatch.setenv(STORAGE_ENV, fake_server.url(password="chosen-pw"))
    assert main(["report", str(folder)]) == 2
    line = one_line(capsys)
    assert line.startswith(f"error: --storage: {fake_server.url(password='***')}: cannot open the study storage")
    assert fake_server.connections >= 1
    assert b"chosen-pw" in fake_server.received and SECRET.encode() not in fake_server.received

    monkeypatch.delenv(STORAGE_ENV)
    fake_server.received.clear()
    assert main(["report", str(folder), "--storage", fake_server.url(user="me")]) == 2
    assert one_line(capsys).startswith(f"error: --storage: {fake_server.url(user='me')}: cannot open")
    assert b"me\x00" in fake_server.received  # the user's choice, with the user's PGPASSWORD


def test_a_journal_folder_reads_its_own_journal_whatever_storage_is_given(
        journal_sweep: Path, tmp_path: Path, fake_server: FakeServer, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv(STORAGE_ENV, fake_server.url())
    folder = naming(journal_sweep, tmp_path / "sweep", None)
    assert main(["report", str(folder), "--storage", fake_server.url()]) == 0
    assert (folder / "report.md").exists()
    assert storage_to_open(folder, fake_server.url()) is None
    assert fake_server.connections == 0


def test_a_stored_storage_that_is_not_a_url_is_one_line(journal_sweep: Path, tmp_path: Path,
                                                        capsys: pytest.CaptureFixture[str]) -> None:
    folder = naming(journal_sweep, tmp_path / "sweep", None)
    meta = json.loads((folder / "sweep.json").read_text(encoding="utf-8"))
    (folder / "sweep.json").write_text(json.dumps({**meta, "storage": 5432}), encoding="utf-8")
    assert main(["report", str(folder)]) == 2
    assert one_line(capsys) == f"error: {folder / 'sweep.json'}: storage: must be a storage URL or null, not 5432."


# --- URLs -------------------------------------------------------------------------------------------------------

@pytest.mark.parametrize(("saved", "opened"), [
    ("postgresql+psycopg2://u:***@db.example:5433/d", "postgresql+psycopg2://u@db.example:5433/d"),
    ("postgresql+psycopg2://u:%2A%2A%2A@db/d?sslmode=require", "postgresql+psycopg2://u@db/d?sslmode=require"),
    ("postgresql+psycopg2://u:real-pw@db/d", "postgresql+psycopg2://u:real-pw@db/d"),
    ("postgresql+psycopg2://u@db/d", "postgresql+psycopg2://u@db/d"),
    (None, None),
])
def test_url_to_open_drops_a_masked_password_and_keeps_everything_else(saved: str | None,
                                                                       opened: str | None) -> None:
    assert url_to_open(saved) == opened


def test_same_server_ignores_only_the_password() -> None:
    url = "postgresql+psycopg2://u:***@db:5432/d"
    assert same_server(url, "postgresql+psycopg2://u:pw@db:5432/d")
    assert same_server(url, "postgresql+psycopg2://u@db:5432/d")
    for other in ("postgresql+psycopg2://u@db:5433/d", "postgresql+psycopg2://v@db:5432/d",
                  "postgresql+psycopg2://u@evil:5432/d", "postgresql+psycopg2://u@db:5432/e",
                  "postgresql+psycopg2://u@db:5432/d?host=evil"):
        assert not same_server(url, other), other


# --- a password-protected server --------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def pg_sweep(pg_password_url: str, tmp_path_factory: pytest.TempPathFactory) -> Iterator[Path]:
    """A finished one-run sweep on the password-protected server, run with the password in ``--storage``;
    ``sweep.json`` holds the URL with the password masked."""
    folder = tmp_path_factory.mktemp("pg-sweep")
    name = f"trust-{uuid.uuid4().hex[:10]}"
    spec = write_one_run_spec(folder, name)
    ran = subprocess.run([sys.executable, "-m", "harness", "sweep", str(spec), "--out", str(folder / "out"),
                          "--storage", pg_password_url, "--set", "budget.episodes=3"], cwd=folder,
                         capture_output=True, text=True, timeout=240)
    assert ran.returncode == 0, ran.stderr
    yield folder / "out"
    storage = optuna.storages.RDBStorage(pg_password_url)
    try:
        optuna.delete_study(study_name=name, storage=storage)
    finally:
        storage.remove_session()
        storage.engine.dispose()


def bare(url: str) -> str:
    """``url`` without its password."""
    import sqlalchemy

    parsed = sqlalchemy.engine.make_url(url)
    return sqlalchemy.engine.URL.create(parsed.drivername, parsed.username, None, parsed.host, parsed.port,
                                        parsed.database).render_as_string(hide_password=False)


@pytest.fixture
def no_password(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """An environment with no password in it: no PGPASSWORD, no PGPASSFILE, an empty HOME (``tmp_path/home``)."""
    for name in ("PGPASSWORD", "PGPASSFILE", STORAGE_ENV):
        monkeypatch.delenv(name, raising=False)
    home = tmp_path / "home"
    home.mkdir()
    monkeypatch.setenv("HOME", str(home))
    return home


def reports(sweep: Path, out: Path, *args: str) -> int:
    code = main(["report", str(sweep), "--out", str(out), *args])
    assert code != 0 or (out / "report.md").exists()
    return code


def test_sweep_json_holds_the_masked_url_and_is_refused_without_confirmation(
        pg_sweep: Path, pg_password_url: str, tmp_path: Path, no_password: Path,
        capsys: pytest.CaptureFixture[str]) -> None:
    stored = json.loads((pg_sweep / "sweep.json").read_text(encoding="utf-8"))["storage"]
    assert stored == bare(pg_password_url).replace("postgres@", "postgres:***@")
    assert reports(pg_sweep, tmp_path / "report") == 2
    assert "storage: names the server" in one_line(capsys)


def test_report_opens_a_password_protected_study_with_pgpassword(
        pg_sweep: Path, pg_password_url: str, tmp_path: Path, no_password: Path,
        monkeypatch: pytest.MonkeyPatch) -> None:
    import sqlalchemy

    monkeypatch.setenv("PGPASSWORD", sqlalchemy.engine.make_url(pg_password_url).password)
    assert reports(pg_sweep, tmp_path / "report", "--storage", bare(pg_password_url)) == 0
    text = (tmp_path / "report" / "report.md").read_text(encoding="utf-8")
    assert "(1/1 runs complete)" in text


def test_report_opens_a_password_protected_study_with_a_pgpass_file(
        pg_sweep: Path, pg_password_url: str, tmp_path: Path, no_password: Path) -> None:
    import sqlalchemy

    url = sqlalchemy.engine.make_url(pg_password_url)
    escaped = url.password.replace("\\", "\\\\").replace(":", "\\:")
    pgpass = no_password / ".pgpass"
    pgpass.write_text(f"{url.host}:{url.port}:{url.database}:{url.username}:{escaped}\n", encoding="utf-8")
    pgpass.chmod(0o600)
    assert reports(pg_sweep, tmp_path / "report", "--storage", bare(pg_password_url)) == 0


def test_report_opens_a_password_protected_study_with_the_password_in_storage(
        pg_sweep: Path, pg_password_url: str, tmp_path: Path, no_password: Path,
        capsys: pytest.CaptureFixture[str]) -> None:
    assert reports(pg_sweep, tmp_path / "report", "--storage", pg_password_url) == 0
    import sqlalchemy

    assert sqlalchemy.engine.make_url(pg_password_url).password not in capsys.readouterr().out


def test_the_masked_password_is_never_sent_as_the_password(
        pg_sweep: Path, pg_password_url: str, tmp_path: Path, no_password: Path,
        monkeypatch: pytest.MonkeyPatch) -> None:
    """The folder's own URL (``user:***@``) given back, by ``--storage``, ``GRIDNAV_STORAGE``, or a resume line
    copied into ``harness sweep --storage``: the driver takes the password from PGPASSWORD, not the mask."""
    import sqlalchemy

    stored = json.loads((pg_sweep / "sweep.json").read_text(encoding="utf-8"))["storage"]
    monkeypatch.setenv("PGPASSWORD", sqlalchemy.engine.make_url(pg_password_url).password)
    assert reports(pg_sweep, tmp_path / "by-storage", "--storage", stored) == 0
    monkeypatch.setenv(STORAGE_ENV, stored)
    assert reports(pg_sweep, tmp_path / "by-env") == 0
    storage = dashboard.storage_of(pg_sweep)  # what the dashboard serves
    name = json.loads((pg_sweep / "sweep.json").read_text(encoding="utf-8"))["name"]
    assert len(optuna.load_study(study_name=name, storage=storage).get_trials()) == 1
    open_storage(stored, pg_sweep).engine.dispose()  # as `harness sweep --storage <the resume line's URL>`


def test_a_wrong_password_is_one_clean_line(pg_sweep: Path, pg_password_url: str, tmp_path: Path,
                                            no_password: Path, monkeypatch: pytest.MonkeyPatch,
                                            capsys: pytest.CaptureFixture[str]) -> None:
    url = bare(pg_password_url)
    monkeypatch.setenv("PGPASSWORD", "not-the-password")
    assert reports(pg_sweep, tmp_path / "report", "--storage", url) == 2
    line = one_line(capsys)
    assert line.startswith(f"error: --storage: {url}: cannot open the study storage (OperationalError: ")
    assert 'password authentication failed for user "postgres"' in line
    monkeypatch.delenv("PGPASSWORD")
    wrong = url.replace("postgres@", "postgres:wrong-pw-93@")
    assert reports(pg_sweep, tmp_path / "report", "--storage", wrong) == 2
    line = one_line(capsys)
    assert line.startswith(f"error: --storage: {url.replace('postgres@', 'postgres:***@')}: cannot open")
    assert "wrong-pw-93" not in line
    assert not (tmp_path / "report" / "report.md").exists()


def test_analyze_engines_reads_a_password_protected_study_with_storage(
        pg_sweep: Path, pg_password_url: str, tmp_path: Path, no_password: Path,
        monkeypatch: pytest.MonkeyPatch) -> None:
    import sqlalchemy

    monkeypatch.setenv("PGPASSWORD", sqlalchemy.engine.make_url(pg_password_url).password)
    out = tmp_path / "engines.md"
    assert main(["analyze", "engines", f"x={pg_sweep},{pg_sweep}", "--storage", bare(pg_password_url), "--out",
                 str(out)]) == 0
    assert "| x | sb3 |" in out.read_text(encoding="utf-8")
