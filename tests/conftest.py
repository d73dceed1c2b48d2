"""What the test files share: the repository's paths, the tiny DQN config the CLI tests write, and fixtures.

pytest puts this folder on ``sys.path`` (its default ``prepend`` import mode), so test files and
``sweep_helpers.py`` import the constants with ``from conftest import REPO``."""

from __future__ import annotations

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
    stop a run (`harness.interrupt` takes over only the default handler) also works in a pytest-xdist worker,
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
