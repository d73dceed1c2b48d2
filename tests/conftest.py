"""What the test files share: the repository's paths, the tiny DQN config the CLI tests write, and fixtures.

pytest puts this folder on ``sys.path`` (its default ``prepend`` import mode), so test files and
``sweep_helpers.py`` import the constants with ``from conftest import REPO``."""

from __future__ import annotations

import subprocess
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


@pytest.fixture
def small_disk(tmp_path: Path):
    """A 1 MiB tmpfs: a real full disk (needs root and mount; skipped where the sandbox has neither)."""
    mount = tmp_path / "disk"
    mount.mkdir()
    made = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=1m", "tmpfs", str(mount)], capture_output=True,
                          text=True)
    if made.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here ({made.stderr.strip()}); "
                    "test_a_torn_journal_tail_... covers the torn journal")
    yield mount
    subprocess.run(["umount", "-l", str(mount)], check=False)
