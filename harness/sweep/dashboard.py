"""``python -m harness.sweep.dashboard SWEEP_DIR``: optuna-dashboard on a sweep's study (``make dashboard``).

The storage is the folder's journal file, or, when its ``sweep.json`` names a PostgreSQL server, the ``--storage``
URL given (or ``GRIDNAV_STORAGE`` naming that same server; `harness.sweep.sweep_folder.storage_to_open`), the password
in the URL or read by the driver from ``PGPASSWORD`` or ``~/.pgpass``. Each trial shows its cell's swept values as
params, the objective is named ``convergence_episode`` (see the README, "Optuna dashboard").
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

from optuna.storages import BaseStorage

from harness.config.errors import ConfigError
from harness.sweep.storage import open_storage
from harness.sweep.sweep_folder import SWEEP_FILE
from harness.sweep.workers import SweepRun


def storage_of(sweep_dir: str | Path, storage: str | None = None) -> BaseStorage:
    """The Optuna storage that holds the study of the sweep folder ``sweep_dir`` (``storage``: ``--storage``)."""
    sweep_dir = Path(sweep_dir)
    if not (sweep_dir / SWEEP_FILE).is_file():
        raise ConfigError(str(sweep_dir), "", f"is not a sweep folder (it has no {SWEEP_FILE}).")
    run = SweepRun.from_folder(sweep_dir, storage)
    return open_storage(run.storage_url, sweep_dir)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m harness.sweep.dashboard", description=__doc__.splitlines()[0])
    parser.add_argument("sweep_dir", help="a sweep folder (runs/<name>/)")
    parser.add_argument("--host", default="127.0.0.1", help="address to listen on (default 127.0.0.1)")
    parser.add_argument("--port", type=int, default=8080, help="port (default 8080)")
    parser.add_argument("--storage", default=None, help="the study's storage URL, when sweep.json names a server "
                        "(opened only when you confirm it: this, or GRIDNAV_STORAGE naming the same server)")
    args = parser.parse_args(argv)
    try:
        storage = storage_of(args.sweep_dir, args.storage)
    except ConfigError as exc:
        print(exc.line(), file=sys.stderr)
        return 2
    try:
        from optuna_dashboard import run_server
    except ImportError:
        print("error: optuna-dashboard is not installed; pip install -e '.[dashboard]' (make install does)",
              file=sys.stderr)
        return 2
    run_server(storage, host=args.host, port=args.port)
    return 0


if __name__ == "__main__":
    sys.exit(main())
