"""A run folder (``runs/<name>/seed-<N>/``): its file names and the one reader of its files.

`harness.train` writes a run folder; ``harness play``, ``harness report``, `harness.load_run`, the sweep folder's
reader and train's own resume check read it through the functions here, so that each file is parsed in one
place and a config read back is validated as every other config is (`harness.config.loader.load_config`).
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import json
import os
import sys
from pathlib import Path
from typing import Any

import pandas as pd

from harness.config.errors import ConfigError
from harness.config.limits import NestingError, load_json_text
from harness.config.loader import load_config
from harness.config.schema import ExperimentConfig

CONFIG = "config.yaml"  #: the resolved config that ran (`ExperimentConfig.to_yaml`)
EPISODES = "episodes.csv"  #: one row per training episode (`harness.core.recorder.EPISODE_COLUMNS`)
SUMMARY = "summary.json"  #: the run's summary (`harness.core.recorder.run_summary`)
MODEL = "model.zip"  #: an SB3 model (the paper's DQN and the SB3 learners)
QTABLE = "qtable.npy"  #: tabular Q-learning's table, shape (states, 4)
TB = "tb"  #: TensorBoard event files
CHECKPOINT = "checkpoint.pt"  #: a run in training, to continue from (`harness.core.checkpoint`); removed when it ends
EVALUATIONS = "evaluations.npz"  #: the periodic evaluations, SB3's format (`harness.learners.periodic_eval`)
BEST_MODEL = "best_model.zip"  #: the model of the periodic evaluation's best mean reward
#: The lock a training run holds on its folder for its life (`RunFolderLock`); removed when the run ends, and
#: left unlocked by a killed one. Not a run file: a run never removes another's lock.
LOCK = ".lock"

#: Everything a run writes.
RUN_FILES = (CONFIG, EPISODES, SUMMARY, MODEL, QTABLE, TB, CHECKPOINT, EVALUATIONS, BEST_MODEL)
#: Files made from a run's files (``harness report``, ``harness play --gif``) and a writer's temporary files.
DERIVED_FILES = ("report.md", "steps_per_episode.png", "greedy_paths.png", "greedy_path.gif", f"{CONFIG}.tmp",
                 f"{EPISODES}.tmp", f"{SUMMARY}.tmp", f"{CHECKPOINT}.tmp")


def read_config(run_dir: Path) -> ExperimentConfig:
    """The validated config of a run folder; `ConfigError` naming the folder when it holds none, or naming
    ``config.yaml`` and the key when the file is not a valid config."""
    if not (run_dir / CONFIG).exists():
        raise ConfigError(str(run_dir), "", f"not a run folder (no {CONFIG}).")
    return load_config(run_dir / CONFIG)


def is_complete(run_dir: Path) -> bool:
    """Whether the run finished writing its folder: ``summary.json`` is written last, atomically."""
    return (run_dir / SUMMARY).is_file()


def read_summary(run_dir: Path) -> dict[str, Any]:
    """A run folder's ``summary.json``; `ConfigError` naming the file when it is not a JSON object."""
    path = run_dir / SUMMARY
    try:
        summary = load_json_text(path.read_text(encoding="utf-8"))
    except UnicodeDecodeError:
        raise ConfigError(str(path), "", "is not UTF-8 text: not a summary the harness wrote.") from None
    except NestingError as exc:
        raise ConfigError(str(path), "", f"is damaged: it {exc} (a summary the harness writes nests a few "
                          "levels).") from None
    except json.JSONDecodeError as exc:
        raise ConfigError(str(path), "", f"is damaged: not valid JSON at line {exc.lineno} ({exc.msg}).") from None
    if not isinstance(summary, dict):
        raise ConfigError(str(path), "", "is damaged: not a JSON object.")
    return summary


def read_episodes(run_dir: Path) -> pd.DataFrame:
    """A run folder's ``episodes.csv``, one row per training episode."""
    return pd.read_csv(run_dir / EPISODES)


class RunFolderLock:
    """A training run's hold on its folder: an exclusive ``flock`` on the folder's `LOCK` file, which holds the
    holder's pid. The kernel releases it when the process ends, however it ends (a ``kill -9`` included), so a
    lock is never stale; only the file may stay, unlocked.

    `acquire` creates the folder when it does not exist; `release` removes the file, then unlocks it.
    """

    def __init__(self, run_dir: Path) -> None:
        self.run_dir = run_dir
        self.path = run_dir / LOCK
        self._fd: int | None = None

    def acquire(self) -> RunFolderLock:
        """Take the folder, or `ConfigError` naming it when another process holds it."""
        self.run_dir.mkdir(parents=True, exist_ok=True)
        while True:
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError as exc:
                holder = _read_pid(fd)
                os.close(fd)
                if exc.errno not in (errno.EAGAIN, errno.EACCES):  # a filesystem without locks (some network ones)
                    print(f"warning: {self.run_dir}: cannot lock the run folder ({exc.strerror}); a second harness "
                          "train on it would not be refused", file=sys.stderr)
                    return self
                raise ConfigError(str(self.run_dir), "", f"is in use by another harness train (pid {holder}); "
                                  "wait until it ends, or choose another --out.") from None
            try:  # the file a releasing holder removed in the meantime is not the folder's lock: take the new one
                same = os.fstat(fd).st_ino == os.stat(self.path).st_ino
            except FileNotFoundError:
                same = False
            if same:
                break
            os.close(fd)
        self._fd = fd
        with contextlib.suppress(OSError):  # who holds it, for the next one's message; a full disk is no stop
            os.ftruncate(fd, 0)
            os.write(fd, f"{os.getpid()}\n".encode("ascii"))
        return self

    def release(self) -> None:
        """Give the folder back (removing the file first, so no one takes a lock on a file about to go)."""
        if self._fd is None:
            return
        with contextlib.suppress(OSError):  # a folder become read-only: the lock goes with the descriptor anyway
            self.path.unlink(missing_ok=True)
        os.close(self._fd)
        self._fd = None

    def __enter__(self) -> RunFolderLock:
        return self.acquire()

    def __exit__(self, *exc: object) -> None:
        self.release()


def _read_pid(fd: int) -> str:
    """The pid a lock file holds, or ``?`` (a holder that has not written it yet)."""
    try:
        text = os.pread(fd, 32, 0).decode("ascii").strip()
    except (OSError, UnicodeDecodeError):
        return "?"
    return text if text.isdigit() else "?"
