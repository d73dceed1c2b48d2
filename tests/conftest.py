"""What the test files share: the repository's paths, the tiny DQN config the CLI tests write, and fixtures.

pytest puts this folder on ``sys.path`` (its default ``prepend`` import mode), so test files and
``sweep_helpers.py`` import the constants with ``from conftest import REPO``."""

from __future__ import annotations

import os
import signal
import subprocess
from collections.abc import Iterator
from pathlib import Path

import pytest

#: The repository's root, and its experiment configs.
REPO = Path(__file__).resolve().parents[1]
EXPERIMENTS = REPO / "experiments"


def tiny_dqn(episodes: int) -> dict:
    """The paper's DQN shrunk to run in about a second: a small replay buffer that fills at once, small batches,
    ``episodes`` episodes (a config mapping, as a test writes it to a YAML file)."""
    return {"name": "tiny", "budget": {"episodes": episodes},
            "dqn": {"buffer_size": 300, "learning_starts": 16, "batch_size": 8}}


def _tmpfs(mount: Path, options: str) -> Iterator[Path]:
    """A tmpfs mounted at ``mount`` with ``options``, unmounted afterwards (needs root and mount; the test is
    skipped where the sandbox has neither)."""
    mount.mkdir()
    made = subprocess.run(["mount", "-t", "tmpfs", "-o", options, "tmpfs", str(mount)], capture_output=True,
                          text=True)
    if made.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here ({made.stderr.strip()})")
    yield mount
    subprocess.run(["umount", "-l", str(mount)], check=False)


@pytest.fixture
def ctrl_c() -> Iterator[None]:
    """Python's default SIGINT handler in this test process, as in a terminal: a test that sends itself SIGINT to
    stop a run (`harness.core.interrupt` takes over only the default handler) also works in a pytest-xdist worker,
    which ignores SIGINT."""
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    yield
    signal.signal(signal.SIGINT, previous)


@pytest.fixture
def small_disk(tmp_path: Path) -> Iterator[Path]:
    """A 1 MiB tmpfs: a real full disk."""
    yield from _tmpfs(tmp_path / "disk", "size=1m")


@pytest.fixture
def read_only_disk(tmp_path: Path) -> Iterator[Path]:
    """A read-only 1 MiB tmpfs."""
    yield from _tmpfs(tmp_path / "ro", "size=1m,ro")


# --- PostgreSQL servers ----------------------------------------------------------------------------------------

def pg_unavailable(reason: str) -> None:
    """Skip a test whose PostgreSQL server is not configured or does not answer; under CI (``CI`` set), where
    ``.ci/run`` starts the server, fail instead."""
    if os.environ.get("CI"):
        pytest.fail(f"{reason}, and CI is set: the PostgreSQL tests must run in CI (.ci/run starts the server).")
    pytest.skip(reason)


@pytest.fixture(scope="session")
def pg_password_url() -> str:
    """``GRIDNAV_TEST_PG_PASSWORD_URL``: a PostgreSQL server that authenticates by password over TCP (scram, as
    ``.ci/start-postgres`` starts it), its URL with the password in it. Checked to let that password in and to
    refuse a wrong one: a server that trusts every connection would let a test pass that sends the wrong one."""
    url = os.environ.get("GRIDNAV_TEST_PG_PASSWORD_URL")
    if not url:
        pg_unavailable("GRIDNAV_TEST_PG_PASSWORD_URL is not set")
    import sqlalchemy

    parsed = sqlalchemy.engine.make_url(url)
    if not parsed.password:
        pytest.fail(f"GRIDNAV_TEST_PG_PASSWORD_URL={url} holds no password")
    for password, lets_in in ((parsed.password, True), (f"wrong-{parsed.password}", False)):
        engine = sqlalchemy.create_engine(parsed.set(password=password), connect_args={"connect_timeout": 5})
        try:
            with engine.connect():
                pass
            if not lets_in:
                pytest.fail("the server of GRIDNAV_TEST_PG_PASSWORD_URL lets a wrong password in (trust "
                            "authentication); start it with .ci/start-postgres")
        except sqlalchemy.exc.OperationalError as exc:
            if lets_in:
                pg_unavailable(f"no PostgreSQL server lets GRIDNAV_TEST_PG_PASSWORD_URL in "
                               f"({str(exc).strip().splitlines()[0]})")
        finally:
            engine.dispose()
    return url
