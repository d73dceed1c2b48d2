"""Sweep specs: which cells (config variants) to run, over how many seeds, and what the paper reports for each.

A spec is YAML data validated like an experiment config. ``mode``:

- ``zip``: row i takes the i-th value of every list in ``params`` (the paper's trend tables);
- ``grid``: the Cartesian product of the lists;
- ``configs``: one cell per experiment file in ``configs`` (the paper's section 4.4 comparison);
- ``cells``: one cell per mapping of dotted overrides in ``cells`` (``{}`` is the base itself): one factor at a
  time, where a factor may be a few keys that only make sense together (the audit, ``sweeps/audit-m1.yaml``).

``labels`` optionally names the cells (one per cell) in tables and figures. ``set`` holds dotted-key overrides
applied to every cell's base config, as ``--set`` does (which wins).
For ``harness tune``, ``params`` values are ranges ``{low, high, log}`` instead of lists, and ``first_seed``
moves the trials' seeds to first_seed .. first_seed+seeds-1 (so that a search keeps off the seeds a comparison
reports; ``harness sweep`` always runs seeds 0 .. seeds-1 and refuses a non-zero ``first_seed``).
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from harness.config import limits
from harness.config.builtins import sweep_file
from harness.config.errors import ConfigError
from harness.config.loader import (
    apply_overrides,
    flat_config,
    load_config,
    names_override,
    read_yaml,
    resolved_map,
    validate,
)
from harness.config.schema import ExperimentConfig, first_error
from harness.engines import ENGINES
from harness.run.preflight import check_env_config

#: The dotted key of a map; a relative file path under it in a spec is relative to the spec file.
MAP_KEY = "env.kwargs.map"


class Range(BaseModel):
    """A search range for ``harness tune``: a float in [low, high], sampled on a log scale when ``log``."""

    model_config = ConfigDict(extra="forbid", strict=True, allow_inf_nan=False, use_attribute_docstrings=True)
    low: float
    """The range's lower end."""
    high: float
    """The range's upper end (above low)."""
    log: bool = False
    """Sample on a log scale (low must be > 0)."""

    @model_validator(mode="after")
    def _ordered(self) -> Range:
        if not self.low < self.high:
            raise ValueError("low must be smaller than high")
        if self.log and self.low <= 0:
            raise ValueError("a log range needs low > 0")
        return self


class PaperRow(BaseModel):
    """What the paper reports for one cell (its "No convergence" as null)."""

    model_config = ConfigDict(extra="forbid", strict=True, use_attribute_docstrings=True)
    convergence_episode: int | None = Field(None, ge=1)
    """The paper's convergence episode; null for 'No convergence'."""
    max_steps: int | None = Field(None, ge=0)
    """The paper's Maximum Steps."""
    min_steps: int | None = Field(None, ge=0)
    """The paper's Minimum Steps."""
    turns: int | None = Field(None, ge=0)
    """The paper's turns on its final path."""


class SweepSpec(BaseModel):
    """A validated sweep spec (see the module docstring and the README, "Sweep spec")."""

    # strict: ``seeds: '5'`` or ``true`` is not a number
    model_config = ConfigDict(extra="forbid", strict=True, allow_inf_nan=False, use_attribute_docstrings=True)
    name: str = Field(pattern=r"^[A-Za-z0-9][A-Za-z0-9_.-]*$")
    """The sweep's name: its default folder is runs/<name>/ and its study's name."""
    base: str | None = None
    """The experiment config every cell starts from, relative to the spec file."""
    mode: Literal["zip", "grid", "configs", "cells"] = "zip"
    """How cells are made: zip (row i takes the i-th value of every list), grid (the Cartesian product), configs
    (one cell per file) or cells (one cell per mapping of overrides)."""
    params: dict[str, list[Any] | Range] = Field(default_factory=dict)
    """Dotted config keys and their values per cell (zip, grid); for harness tune, ranges {low, high, log} or lists
    of choices."""
    configs: list[str] = Field(default_factory=list)
    """Experiment config files, one cell each (mode: configs), relative to the spec file."""
    cells: list[dict[str, Any]] = Field(default_factory=list)
    """One mapping of dotted overrides per cell (mode: cells); {} is the base itself."""
    seeds: int = Field(5, ge=1, le=limits.MAX_SEEDS)
    """Seeds per cell: runs seed first_seed .. first_seed + seeds - 1."""
    first_seed: int = Field(0, ge=0, le=2**31 - 1)
    """The first seed of every cell."""
    set: dict[str, Any] = Field(default_factory=dict)
    """Dotted overrides for every cell, as --set (which wins)."""
    labels: list[str] | None = None
    """One name per cell for tables and figures."""
    paper: list[PaperRow | None] | None = None
    """The paper's result for each cell, printed beside ours; a null convergence_episode is its 'No convergence'."""
    engine: Literal[ENGINES] = "sb3"
    """the training engine (`harness.engines.ENGINES`); ``harness sweep --engine`` wins over it"""

    @model_validator(mode="after")
    def _consistent(self) -> SweepSpec:
        if self.mode != "cells" and self.cells:
            raise ValueError(f"mode {self.mode!r} takes no 'cells' (mode 'cells' does)")
        if self.mode == "configs":
            if not self.configs:
                raise ValueError("mode 'configs' needs a non-empty 'configs' list of experiment files")
            if self.params:
                raise ValueError("mode 'configs' takes no 'params'")
        elif self.mode == "cells":
            if not self.cells or self.params or self.base is None:
                raise ValueError("mode 'cells' needs 'base' and a non-empty 'cells' list of overrides, no 'params'")
        else:
            if self.base is None:
                raise ValueError(f"mode {self.mode!r} needs 'base', the experiment config every cell starts from")
            lists = {k: v for k, v in self.params.items() if isinstance(v, list)}
            if self.mode == "zip" and not self.tuning and len({len(v) for v in lists.values()}) > 1:
                lengths = ", ".join(f"{k}: {len(v)}" for k, v in lists.items())
                raise ValueError(f"in mode 'zip' every params list must have the same length ({lengths})")
            if any(len(v) == 0 for v in lists.values()):
                raise ValueError("every params list needs at least one value")
        return self

    @property
    def tuning(self) -> bool:
        """Whether this is a ``harness tune`` search: some ``params`` value is a range. Its lists are then
        categories to search, not cells to zip, and it expands to the base alone (``harness sweep`` refuses it)."""
        return any(isinstance(v, Range) for v in self.params.values())


@dataclass(frozen=True)
class Cell:
    """One row of a sweep: its index, the swept values by dotted key, its config, and the paper's numbers."""

    index: int
    values: dict[str, Any]
    config: ExperimentConfig
    paper: dict[str, Any] | None
    label: str | None = None

    @property
    def title(self) -> str:
        """The cell's label, or its swept values as ``key=value`` pairs."""
        return self.label or ", ".join(f"{k}={v}" for k, v in self.values.items()) or self.config.name


@dataclass(frozen=True)
class Sweep:
    """A loaded sweep: the spec, the file it came from, its expanded cells, and the effective base config every
    cell starts from (with the spec's ``set`` and the command line's overrides; None in ``configs`` mode)."""

    spec: SweepSpec
    source: Path
    cells: list[Cell]
    base: dict[str, Any] | None = None

    @property
    def swept_keys(self) -> list[str]:
        """The table's leading columns: ``setting`` (with labels), then each swept key."""
        if self.spec.mode == "cells":
            return ["setting"]
        keys = list(self.spec.params) if self.spec.mode != "configs" else ["config"]
        return ["setting", *keys] if self.spec.labels else keys

    def hparam_keys(self) -> list[str]:
        """The dotted config keys whose values differ between the cells (what TensorBoard's HPARAMS tab shows
        for every run of the sweep; ``name`` and ``seed`` left out)."""
        flats = [flat_config(c.config) for c in self.cells]
        keys = sorted(set().union(*flats)) if flats else []
        return [k for k in keys if k not in ("name", "seed") and len({json.dumps(f.get(k)) for f in flats}) > 1]

    def run_name(self, cell: Cell) -> str:
        """The cell's name as a folder name: its title (label or swept values) with path separators and other
        characters a folder name should not hold replaced by ``_``; prefixed by the index when two cells'
        titles would be the same."""
        def clean(title: str) -> str:
            return re.sub(r"[^A-Za-z0-9 =.,+()\[\]_-]", "_", title)[:120].strip() or f"cell-{cell.index}"

        names = [clean(c.title) for c in self.cells]
        name = names[cell.index]
        return name if names.count(name) == 1 else f"{cell.index} {name}"

    def outputs(self, sweep_dir: str | Path, cell: Cell, seed: int) -> dict[str, Any]:
        """`harness.run.train.train` keywords for a run of the sweep: its HPARAMS keys, and its event folder
        ``<sweep>/tb/<run name>/seed-<s>/``, so that ``tensorboard --logdir <sweep>`` names every (cell, seed)
        by the cell's label or values (the run folder ``cell-<i>/seed-<s>/`` holds everything else)."""
        return {"hparam_keys": self.hparam_keys(),
                "tb_dir": Path(sweep_dir) / "tb" / self.run_name(cell) / f"seed-{seed}"}

    def fingerprint(self) -> str:
        """A hash of every cell's effective config: a study holds one sweep, never two mixed."""
        data = [c.config.model_dump(mode="json") for c in self.cells]
        return hashlib.sha256(json.dumps(data, sort_keys=True).encode()).hexdigest()[:16]


def check_seeds(seeds: int | None, cells: int) -> None:
    """Refuse a ``--seeds`` outside 1 .. `limits.MAX_SEEDS`, and cells x seeds above `limits.MAX_SWEEP_RUNS`,
    before anything is allocated (``seeds`` None: the spec's, already bounded by `SweepSpec`)."""
    if seeds is not None and not 1 <= seeds <= limits.MAX_SEEDS:
        raise ConfigError("--seeds", "", f"must be a whole number from 1 to {limits.MAX_SEEDS:,}, got {seeds}.")
    if seeds is not None and cells * seeds > limits.MAX_SWEEP_RUNS:
        raise ConfigError("--seeds", "", f"{cells} cells x {seeds} seeds is {cells * seeds:,} runs, more than "
                          f"{limits.MAX_SWEEP_RUNS:,}.")


def cell_count(spec: SweepSpec) -> int:
    """How many cells ``spec`` expands to, counted without expanding it."""
    if spec.mode == "configs":
        return len(spec.configs)
    if spec.mode == "cells":
        return len(spec.cells)
    if spec.tuning:
        return 1
    lengths = [len(v) for v in spec.params.values() if isinstance(v, list)]
    if not lengths:
        return 1
    return lengths[0] if spec.mode == "zip" else math.prod(lengths)


def _rows(spec: SweepSpec) -> list[dict[str, Any]]:
    if spec.mode == "cells":
        return [dict(cell) for cell in spec.cells]
    lists = {k: v for k, v in spec.params.items() if isinstance(v, list)}
    if not lists or spec.tuning:
        return [{}]
    if spec.mode == "zip":
        return [dict(zip(lists, values, strict=True)) for values in zip(*lists.values(), strict=True)]
    return [dict(zip(lists, values, strict=True)) for values in itertools.product(*lists.values())]


def cell_config(data: dict[str, Any], values: dict[str, Any], name: str, source: str) -> ExperimentConfig:
    """The validated config of one cell: the base ``data`` with the cell's dotted ``values`` and ``name``; a
    relative map file path among ``values`` is relative to the spec file ``source``."""
    if isinstance(values.get(MAP_KEY), str):
        values = {**values, MAP_KEY: resolved_map(values[MAP_KEY], Path(source).parent)}
    merged = apply_overrides(data, {**values, "name": name}, source)
    try:
        return validate(merged, source)
    except ConfigError as exc:
        key = f"params.{exc.key}" if exc.key in values else exc.key
        raise ConfigError(source, key, exc.problem) from None


def cell_label(values: dict[str, Any], base: str = "base") -> str:
    """A ``cells`` row's default label: its overrides as ``key=value`` pairs, or ``base`` for ``{}``."""
    return ", ".join(f"{k}={v}" for k, v in values.items()) or base


def load_sweep(path: str | Path, overrides: dict[str, Any] | None = None) -> Sweep:
    """Read and validate a sweep spec (a file, or the built-in spec of that name:
    `harness.config.builtins.sweep_file`) and every cell's config; ``overrides`` apply to every cell's base."""
    path = sweep_file(path)
    raw = read_yaml(path)
    try:
        spec = SweepSpec.model_validate(raw)
    except ValidationError as exc:
        key, message = first_error(exc, SweepSpec)
        raise ConfigError(str(path), key, message) from None
    cells = cell_count(spec)
    if cells > limits.MAX_SWEEP_CELLS:
        raise ConfigError(str(path), "params" if spec.mode != "configs" else "configs", f"expands to {cells} "
                          f"cells; at most {limits.MAX_SWEEP_CELLS} are allowed.")
    spec_set = dict(spec.set)
    if isinstance(spec_set.get(MAP_KEY), str):  # written in the spec, so relative to it
        spec_set[MAP_KEY] = resolved_map(spec_set[MAP_KEY], path.parent)
    command_line = list(overrides or {})
    overrides = {**spec_set, **(overrides or {})}  # the command line's --set wins over the spec's set
    base: dict[str, Any] | None = None
    rows: list[tuple[dict[str, Any], ExperimentConfig]] = []
    if spec.mode == "configs":
        for name in spec.configs:
            config = _load_with_set(path.parent / name, overrides, command_line, path)
            rows.append(({"config": config.name}, config))
    else:
        base_path = path.parent / str(spec.base)
        if not base_path.exists():
            raise ConfigError(str(path), "base", f"experiment config {base_path} not found.")
        base = _load_with_set(base_path, overrides, command_line, path).model_dump(mode="json")
        rows = [(values, cell_config(base, values, f"{spec.name}-cell{i}", str(path)))
                for i, values in enumerate(_rows(spec))]
    for key, given in (("paper", spec.paper), ("labels", spec.labels)):
        if given is not None and len(given) != len(rows):
            raise ConfigError(str(path), key, f"has {len(given)} rows but the sweep has {len(rows)} cells.")
    check_cell_environments(rows, spec, str(path))
    papers = [row.model_dump(exclude_unset=True) if row is not None else None for row in spec.paper or []]
    labels = spec.labels or ([cell_label(values) for values, _ in rows] if spec.mode == "cells" else None)
    cells = [Cell(i, values, config, papers[i] if papers else None, labels[i] if labels else None)
             for i, (values, config) in enumerate(rows)]
    return Sweep(spec, path, cells, base)


def _load_with_set(config_path: Path, overrides: dict[str, Any], command_line: list[str],
                   spec_path: Path) -> ExperimentConfig:
    """`load_config` with the spec's ``set`` and the command line's overrides; a problem at a key that the
    command line does not give names the spec (``set.KEY``), not ``--set``."""
    try:
        return load_config(config_path, overrides)
    except ConfigError as exc:
        if exc.source == "--set" and not names_override(exc.key, command_line):
            raise ConfigError(str(spec_path), f"set.{exc.key}", exc.problem) from None
        raise


def check_cell_environments(rows: list[tuple[dict[str, Any], ExperimentConfig]], spec: SweepSpec,
                            source: str) -> None:
    """Build each distinct environment of the cells once (`harness.core.environment.check_env_config`; with an SB3
    learner's section, its model too), so that an option the environment does not take, a bad map, a run too
    large for memory or a value the learner's class refuses fails before any sweep folder exists; a problem at a
    swept key is named ``params.KEY``."""
    checked: set[str] = set()
    for values, config in rows:
        what = json.dumps([config.env.model_dump(mode="json"), config.algo, config.aids.model_dump(mode="json"),
                           config.dqn.buffer_size, config.policy.net_arch, config.section], sort_keys=True,
                          default=str)
        if what in checked:
            continue
        checked.add(what)
        try:
            check_env_config(config, source)
        except ConfigError as exc:
            swept = [k for k in values if exc.key == k or exc.key.startswith(f"{k}.") or k.startswith(f"{exc.key}.")]
            key = f"params.{swept[0]}" if swept and spec.mode != "configs" else exc.key
            raise ConfigError(exc.source, key, exc.problem) from None
