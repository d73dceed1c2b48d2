"""Helpers for the tests that run real sweeps: a tiny two-cell spec, the CLI as a subprocess, the study's trials."""

from __future__ import annotations

import subprocess
import sys
from collections import Counter
from pathlib import Path

import optuna
from conftest import REPO
from optuna.trial import FrozenTrial, TrialState

from harness.sweep.storage import open_storage
from harness.sweep.trial_state import pair_of

#: The training engines the sweep tests run on (``harness sweep --engine``), and the options that pick each.
ENGINES = ("sb3", "batched")


def engine_args(engine: str) -> tuple[str, ...]:
    """The command-line options of ``engine`` (none for the default, sb3)."""
    return () if engine == "sb3" else ("--engine", engine)


def write_spec(folder: Path, name: str) -> Path:
    """A two-cell zip sweep over M1's learning rate; its base is the repository's ``experiments/m1.yaml``."""
    spec = folder / f"{name}.yaml"
    spec.write_text(f"""\
name: {name}
base: {REPO / 'experiments' / 'm1.yaml'}
mode: zip
params:
  dqn.learning_rate: [0.01, 0.001]
seeds: 2
paper:
  - {{convergence_episode: 640, max_steps: 108, min_steps: 18}}
  - {{convergence_episode: null, max_steps: 315, min_steps: 16}}
""", encoding="utf-8")
    return spec


def sweep_command(spec: Path, out: Path, *args: str) -> list[str]:
    return [sys.executable, "-m", "harness", "sweep", str(spec), "--out", str(out), *args]


def run_sweep_cli(spec: Path, out: Path, *args: str, timeout: float = 240) -> subprocess.CompletedProcess[str]:
    return subprocess.run(sweep_command(spec, out, *args), cwd=out.parent, capture_output=True, text=True,
                          timeout=timeout)


def journal_trials(sweep_dir: Path, name: str) -> list[FrozenTrial]:
    """Every trial of the sweep's study, read from the journal file in its folder."""
    study = optuna.load_study(study_name=name, storage=open_storage(None, sweep_dir))
    return study.get_trials(deepcopy=False)


def complete_pairs(trials: list[FrozenTrial]) -> Counter[tuple[int, int]]:
    """How many COMPLETE trials each (cell, seed) has."""
    return Counter(pair_of(t) for t in trials if t.state == TrialState.COMPLETE)


def all_pairs(cells: int, seeds: int) -> Counter[tuple[int, int]]:
    return Counter((cell, seed) for cell in range(cells) for seed in range(seeds))


def summary_line(stdout: str, out: Path) -> str:
    """The line ``harness sweep`` ends with (``OUT: N runs complete, ...``); before it come its per-run lines."""
    lines = [line for line in stdout.splitlines() if line.startswith(f"{out}: ")]
    assert len(lines) == 1, stdout
    return lines[0]


def write_converging_spec(folder: Path, name: str) -> Path:
    """A three-cell zip sweep of Q-learning on the one-row map ``S..G``, which converges (greedy window of 3) in a
    few dozen episodes: budgets of 40, 20 and 2 episodes, so the shorter budgets censor seeds (with 2 episodes no
    window of 3 fits: every seed is censored)."""
    spec = folder / f"{name}.yaml"
    spec.write_text(f"""\
name: {name}
base: {REPO / 'experiments' / 'm1-qlearning.yaml'}
mode: zip
params:
  budget.episodes: [40, 20, 2]
seeds: 3
set: {{env.id: GridNav-v0, env.kwargs.map: "S..G", convergence.window: 3}}
""", encoding="utf-8")
    return spec
