"""The state-of-the-art comparison: the tuned learners' experiment configs, from each learner's ``harness tune`` search.

Usage (``make tune-sota`` runs it after the searches)::

    harness analyze tuned-configs sweeps/tune-sota/*.yaml [--runs runs] [--out experiments/sota/tuned]

For each tuning spec ``sweeps/tune-sota/m2-<learner>.yaml`` it reads the search's ``best.json`` from
``<runs>/<spec name>-tune/`` and writes ``<out>/m2-<learner>.yaml``: the spec's base experiment file with the
spec's ``set`` (budget, and any key the search holds fixed; ``early_stop`` left out) and the best trial's values,
named ``m2-<learner>-tuned``. It also writes ``<out>/m1-<learner>.yaml``, the same values on M1: the searches ran
on M2 alone, so M1 shows how well each learner's tuning carries to the other map. Each file's header says which
search, trial and score it came from.
"""

from __future__ import annotations

import csv
import json
import textwrap
from collections import Counter
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import yaml

from harness.config.errors import ConfigError
from harness.config.loader import apply_overrides, read_yaml, validate
from harness.sweep.spec import SweepSpec, load_sweep
from harness.sweep.tune_trials import STOPPED_ATTR

#: The map the searches ran on, and the other map the tuned values are carried to.
TUNED_ON, CARRIED_TO = ("m2", "GridNav-M2-v0"), ("m1", "GridNav-M1-v0")


def tuned_data(spec: SweepSpec, spec_path: Path, best: dict[str, Any], prefix: str, env_id: str) -> dict[str, Any]:
    """The base experiment file's data with the spec's ``set`` (but ``early_stop``) and the best values."""
    learner = spec.name.removeprefix(f"tune-sota-{TUNED_ON[0]}-")
    base = read_yaml(spec_path.parent / str(spec.base))
    fixed = {k: v for k, v in spec.set.items() if k != "early_stop"}
    data = apply_overrides(base, {**fixed, **best["params"], "name": f"{prefix}-{learner}-tuned",
                                  "env.id": env_id}, str(spec_path))
    validate(data, str(spec_path))
    return data


def header(spec: SweepSpec, spec_path: Path, trials: list[dict[str, str]], best: dict[str, Any], on_map: str) -> str:
    """The file's opening comment: the search (its command, trials by state, best trial) and where it ran.
    ``trials`` are the rows of the search's ``tune.csv``; the trials stopped from outside do not count towards
    ``--trials``."""
    seeds = f"{spec.first_seed}-{spec.first_seed + spec.seeds - 1}"
    states = Counter(row["state"] for row in trials)
    counts = ", ".join(f"{n} {s.lower()}" for s, n in sorted(states.items()))
    asked = sum(1 for row in trials if not row.get(f"user_attrs_{STOPPED_ATTR}"))
    lines = [f"Written by `harness analyze tuned-configs` from `harness tune {spec_path} --trials {asked} "
             f"--workers 2` ({counts}): trial #{best['trial']}, median score {best['value']:.0f} over its "
             f"{spec.seeds} seeds (the convergence step; a run that never converged scores between one and two "
             f"budgets of {spec.set['budget.timesteps']:,} steps, the more the less often its greedy policy "
             "reached the goal).",
             f"{'Tuned on M2.' if on_map == TUNED_ON[0] else 'The values tuned on M2, run on M1 (not tuned on M1).'}"
             f" The comparison (sweeps/sota-tuned-m*.yaml) runs it on seeds 0-9, the search ran on seeds {seeds}."]
    return "".join(f"# {line}\n" for line in textwrap.wrap(" ".join(lines), 112))


def _trials(tune_dir: Path) -> list[dict[str, str]]:
    with open(tune_dir / "tune.csv", encoding="utf-8", newline="") as handle:
        return list(csv.DictReader(handle))


def write_tuned_configs(spec_path: Path, runs: Path, out: Path) -> Iterator[Path]:
    """Write the two tuned configs of one tuning spec (``harness analyze tuned-configs``), yielding each path once
    written: ``<out>/m2-<learner>.yaml`` and ``<out>/m1-<learner>.yaml``, from the search's ``best.json`` in
    ``<runs>/<spec name>-tune/``.

    Raises:
        ConfigError: the search folder has no ``best.json`` (the search has not run).
    """
    out.mkdir(parents=True, exist_ok=True)
    spec = load_sweep(spec_path).spec
    tune_dir = runs / f"{spec.name}-tune"
    if not (tune_dir / "best.json").exists():
        raise ConfigError(str(tune_dir), "", f"no best.json (run `harness tune {spec_path}` first).")
    best = json.loads((tune_dir / "best.json").read_text(encoding="utf-8"))
    trials = _trials(tune_dir)
    for prefix, env_id in (TUNED_ON, CARRIED_TO):
        data = tuned_data(spec, spec_path, best, prefix, env_id)
        path = out / f"{data['name'].removesuffix('-tuned')}.yaml"
        path.write_text(header(spec, spec_path, trials, best, prefix) + yaml.safe_dump(data, sort_keys=False),
                        encoding="utf-8")
        yield path
