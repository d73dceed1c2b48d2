"""A sweep folder on disk: its file names, and the one reader of what `harness sweep` writes there.

A sweep folder (``runs/<name>/``, or ``--out``) holds:

- ``sweep.json`` (`SWEEP_FILE`): the last invocation's spec path, storage, seeds and overrides (`read_meta`;
  the storage a reader may open: `storage_to_open`);
- ``cells.yaml`` (`CELLS_FILE`): every cell's index, swept values, paper numbers and effective config
  (`read_cells`);
- ``timing.json`` (`TIMING_FILE`): the last invocation's wall seconds, workers and run counts (`read_timing`);
- ``cell-<i>/seed-<s>/`` (`seed_dir`): one run folder per (cell, seed), with the run's ``summary.json`` and
  ``episodes.csv`` (read by `harness.run.run_folder`, beside `harness.train`, which writes them); `read_runs`
  gives every cell with its validated config and its finished runs.

The writers (`harness.sweep.launch.prepare`, `harness.sweep.run_sweep`) name these files by the constants here; every
report (`harness.reports.report`, `harness.reports`) reads them through the functions here.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from typing import Any

import pandas as pd
from pydantic import ValidationError

from envs.gridmap import GridMap
from harness.config.errors import ConfigError
from harness.config.limits import NestingError, load_json_text
from harness.config.loader import load_yaml_text, validate
from harness.config.schema import ExperimentConfig, first_error
from harness.core.environment import make_env
from harness.run.run_folder import is_complete, read_episodes, read_summary
from harness.sweep.spec import Cell, Sweep, SweepSpec, load_sweep
from harness.sweep.urls import mask_url, same_server, url_to_open

#: The last invocation's spec, storage, seeds and overrides; also the marker of a sweep folder.
SWEEP_FILE = "sweep.json"
#: Every cell's index, values, paper numbers and effective config.
CELLS_FILE = "cells.yaml"
#: The last invocation's wall time, workers and run counts.
TIMING_FILE = "timing.json"
#: Prefixes of the folders ``cell-<i>`` and ``cell-<i>/seed-<s>``.
CELL_PREFIX = "cell-"
SEED_PREFIX = "seed-"
#: The environment setting that confirms the server a sweep folder's ``sweep.json`` names (`storage_to_open`).
STORAGE_ENV = "GRIDNAV_STORAGE"


@dataclass(frozen=True)
class CellEntry:
    """One cell as ``cells.yaml`` holds it: its index, swept values, the paper's numbers for it (or None) and its
    effective config as a plain dict (``ExperimentConfig.model_dump(mode="json")``)."""

    index: int
    values: dict[str, Any]
    paper: dict[str, Any] | None
    config: dict[str, Any]
    label: str | None = None


def cell_dir(sweep_dir: str | Path, cell: int) -> Path:
    """``<sweep_dir>/cell-<cell>``: the folder of one cell's runs."""
    return Path(sweep_dir) / f"{CELL_PREFIX}{cell}"


def seed_dir(sweep_dir: str | Path, cell: int, seed: int) -> Path:
    """``<sweep_dir>/cell-<cell>/seed-<seed>``: the run folder of one (cell, seed)."""
    return cell_dir(sweep_dir, cell) / f"{SEED_PREFIX}{seed}"


def is_sweep_folder(folder: str | Path) -> bool:
    """Whether ``folder`` holds a sweep (its `SWEEP_FILE`)."""
    return (Path(folder) / SWEEP_FILE).exists()


def read_meta(sweep_dir: str | Path) -> dict[str, Any]:
    """``sweep.json``: the last invocation's name, spec (absolute path), storage (password masked), seeds,
    overrides and fingerprint."""
    path = Path(sweep_dir) / SWEEP_FILE
    try:
        return load_json_text(path.read_text(encoding="utf-8"))
    except (NestingError, json.JSONDecodeError) as exc:
        raise ConfigError(str(path), "", f"is damaged: {exc}.") from None


def storage_to_open(sweep_dir: str | Path, given: str | None = None) -> str | None:
    """The storage a reader of the sweep folder opens (report, dashboard, analyses): None for the folder's own
    journal file, else a URL the user confirmed.

    A folder is data: anyone may have written the server its ``sweep.json`` names, and opening it would send
    that server the user's name and the password of ``PGPASSWORD``. So a server named there is opened only at
    the user's word: ``given`` (the command line's ``--storage``, opened whatever ``sweep.json`` names, since the
    user chose it), or the environment's `STORAGE_ENV` when it names the same server (`same_server`). A folder
    whose study is in its journal file reads that file, ``given`` or not.

    Raises:
        ConfigError: ``sweep.json`` names a server that neither confirms, or its storage is not a URL.
    """
    source = str(Path(sweep_dir) / SWEEP_FILE)
    stored = read_meta(sweep_dir).get("storage")
    if stored is None:
        return None
    if not isinstance(stored, str):
        raise ConfigError(source, "storage", f"must be a storage URL or null, not {stored!r}.")
    if given is not None:
        return url_to_open(given)
    confirmed = os.environ.get(STORAGE_ENV)
    if confirmed and same_server(confirmed, stored):
        return url_to_open(confirmed)
    raise ConfigError(source, "storage", f"names the server {mask_url(stored)}, which is opened only when you "
                      f"confirm it (a sweep folder may name any server, and would be sent your password): pass "
                      f"--storage URL, or set {STORAGE_ENV} to that URL.")


def read_cells(sweep_dir: str | Path) -> list[CellEntry]:
    """``cells.yaml``: every cell of the sweep, in index order."""
    cells = load_yaml_text((Path(sweep_dir) / CELLS_FILE).read_text(encoding="utf-8"))
    return [CellEntry(cell["cell"], cell["values"], cell.get("paper"), cell["config"], cell.get("label"))
            for cell in cells]


def read_sweep(sweep_dir: str | Path) -> Sweep:
    """The sweep a folder holds, as it ran: its spec from the snapshot in ``sweep.json`` and every cell's
    effective config from ``cells.yaml``, so that a report does not depend on the spec file, which may since have
    been edited or moved. A folder written before the snapshot existed loads its spec file as before."""
    meta = read_meta(sweep_dir)
    if "spec_data" not in meta:
        return load_sweep(meta["spec"], meta["overrides"])
    source = str(Path(sweep_dir) / SWEEP_FILE)
    try:
        spec = SweepSpec.model_validate(meta["spec_data"])
    except ValidationError as exc:
        raise ConfigError(source, *first_error(exc)) from None
    cells_source = str(Path(sweep_dir) / CELLS_FILE)
    cells = [Cell(c.index, c.values, validate(c.config, cells_source), c.paper, c.label)
             for c in read_cells(sweep_dir)]
    return Sweep(spec, Path(meta["spec"]), cells)


def read_timing(folder: str | Path) -> dict[str, Any]:
    """``timing.json`` of a sweep folder (or of a cross-check reference folder, which writes one alike); ``{}``
    where the folder has none (no invocation finished)."""
    path = Path(folder) / TIMING_FILE
    return json.loads(path.read_text(encoding="utf-8")) if path.exists() else {}


def seed_dirs(sweep_dir: str | Path, cell: int) -> dict[int, Path]:
    """Every ``seed-<s>`` folder of a cell, finished or not, by seed number in ascending order. A sweep resumed
    with fewer ``--seeds`` keeps the folders of the seeds it had."""
    found = cell_dir(sweep_dir, cell).glob(f"{SEED_PREFIX}*")
    return dict(sorted((int(path.name.removeprefix(SEED_PREFIX)), path) for path in found))


def finished_seed_dirs(sweep_dir: str | Path, cell: int) -> dict[int, Path]:
    """The `seed_dirs` of a cell whose run finished (`harness.run.run_folder.is_complete`)."""
    return {seed: path for seed, path in seed_dirs(sweep_dir, cell).items() if is_complete(path)}


@dataclass(frozen=True)
class FinishedRun:
    """One finished run of a cell: its seed and run folder; its ``summary.json`` and ``episodes.csv`` are read
    when first asked for (a report that needs only the summaries never parses the episodes)."""

    seed: int
    path: Path

    @cached_property
    def summary(self) -> dict[str, Any]:
        """The run's ``summary.json`` (`harness.run.run_folder.read_summary`)."""
        return read_summary(self.path)

    @cached_property
    def episodes(self) -> pd.DataFrame:
        """The run's ``episodes.csv``, one row per training episode (`harness.run.run_folder.read_episodes`)."""
        return read_episodes(self.path)


@dataclass(frozen=True)
class CellRuns:
    """One cell of a sweep folder: its ``cells.yaml`` entry, its effective config validated, and its finished
    runs in ascending seed order."""

    cell: CellEntry
    config: ExperimentConfig
    runs: list[FinishedRun]


def read_runs(sweep_dir: str | Path) -> list[CellRuns]:
    """Every cell of a sweep folder (``cells.yaml``, in index order) with its finished runs (`finished_seed_dirs`:
    a sweep resumed with fewer ``--seeds`` keeps the runs it had): what the analyses of `harness.reports` read.

    Raises:
        ConfigError: the folder has no ``cells.yaml`` (not a sweep folder), or a cell's config is not valid.
    """
    cells_file = Path(sweep_dir) / CELLS_FILE
    if not cells_file.exists():
        raise ConfigError(str(sweep_dir), "", f"not a sweep folder (no {CELLS_FILE}).")
    return [CellRuns(cell, validate(cell.config, str(cells_file)),
                     [FinishedRun(seed, path) for seed, path in finished_seed_dirs(sweep_dir, cell.index).items()])
            for cell in read_cells(sweep_dir)]


def map_of(config: ExperimentConfig) -> GridMap:
    """The grid map a config's environment runs on (a cell's map, for drawing its paths and its optimum)."""
    env = make_env(config)
    grid = env.unwrapped.grid
    env.close()
    return grid
