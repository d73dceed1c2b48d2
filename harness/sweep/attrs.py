"""A sweep trial's results as Optuna user attributes: scalars only, and the one reader of them.

A run's ``summary.json`` content is stored flat, one attribute per leaf under ``summary.`` (``summary.
convergence_episode``, ``summary.final_greedy.path_length``...), so that ``optuna trials`` and optuna-dashboard
show one short column each; a list (the final greedy path) is stored as its JSON text, under its key with the
suffix ``:json``. The curves (steps, success, greedy success of every episode) are not stored: they are the run
folder's ``episodes.csv``. Studies written before this hold the summary as one mapping under
``summary`` and the curves under ``curves``; `trial_summary` and `trial_curves` read both forms.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

SUMMARY_PREFIX = "summary."
VALUE_PREFIX = "value."
JSON_SUFFIX = ":json"
#: The ``episodes.csv`` columns a report plots or recomputes convergence from.
CURVE_COLUMNS = ("steps", "success", "greedy_success")

Scalar = None | bool | int | float | str


def _flat(node: Any, key: str, out: dict[str, Scalar]) -> None:
    if isinstance(node, dict) and node:
        for name, value in node.items():
            _flat(value, f"{key}.{name}", out)
    elif isinstance(node, list | tuple | dict):  # a list, or an empty mapping: one attribute of JSON text
        out[key + JSON_SUFFIX] = json.dumps(node)
    else:
        out[key] = node


def trial_attrs(summary: dict[str, Any], run_dir: Path, values: dict[str, Any]) -> dict[str, Scalar]:
    """The user attributes of a finished sweep run: its ``summary`` flat under ``summary.``, its run folder
    (``run_dir``) and the cell's swept ``values`` under ``value.<dotted key>`` (a list as JSON text)."""
    out: dict[str, Scalar] = {"run_dir": str(run_dir)}
    for name, value in summary.items():
        _flat(value, SUMMARY_PREFIX + name, out)
    for name, value in values.items():  # dotted keys already: one attribute each
        if isinstance(value, list | tuple | dict):
            out[VALUE_PREFIX + name + JSON_SUFFIX] = json.dumps(value)
        else:
            out[VALUE_PREFIX + name] = value
    return out


def _unflat(attrs: dict[str, Any], prefix: str) -> dict[str, Any]:
    tree: dict[str, Any] = {}
    for key, value in attrs.items():
        if not key.startswith(prefix):
            continue
        path = key[len(prefix):]
        if path.endswith(JSON_SUFFIX):
            path, value = path[: -len(JSON_SUFFIX)], json.loads(value)
        *parents, leaf = path.split(".")
        node = tree
        for part in parents:
            node = node.setdefault(part, {})
        node[leaf] = value
    return tree


def trial_summary(attrs: dict[str, Any]) -> dict[str, Any] | None:
    """The run summary stored on a trial (`trial_attrs`, or an older study's ``summary`` mapping); None for a
    trial that stores none."""
    if "summary" in attrs:
        return attrs["summary"]
    summary = _unflat(attrs, SUMMARY_PREFIX)
    return summary or None


def trial_values(attrs: dict[str, Any]) -> dict[str, Any]:
    """The cell's swept values stored on a trial, by dotted config key."""
    if "values" in attrs:
        return attrs["values"]
    return {key[len(VALUE_PREFIX):].removesuffix(JSON_SUFFIX): json.loads(value) if key.endswith(JSON_SUFFIX)
            else value for key, value in attrs.items() if key.startswith(VALUE_PREFIX)}


def trial_curves(attrs: dict[str, Any], run_dir: Path) -> dict[str, list[int]]:
    """A trial's per-episode curves (`CURVE_COLUMNS`): an older study's stored ``curves``, else read from the run
    folder's ``episodes.csv`` at ``run_dir``; empty when the folder is not here (a run of another machine)."""
    from harness.run.run_folder import EPISODES, read_episodes

    if "curves" in attrs:
        return attrs["curves"]
    if not (run_dir / EPISODES).is_file():
        return {}
    try:
        rows = read_episodes(run_dir)
    except (OSError, ValueError):  # a damaged file: the report goes on without this run's curves
        return {}
    return {column: rows[column].astype(int).tolist() for column in CURVE_COLUMNS if column in rows}
