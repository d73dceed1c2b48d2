"""Checkpoints of a run in training (``checkpoint_every: N``), and continuing a run from one.

A checkpoint is one file, ``checkpoint.pt`` in the run folder (`harness.run_folder.CHECKPOINT`), replaced
atomically (written to a temporary file, then renamed over the last one, as `harness.writers.atomic_write`
does), so a kill leaves the last whole checkpoint. It is taken at the first point after every N recorded
episodes where the learner is between two updates: after the episode for tabular Q-learning; at the start of
SB3's next ``collect_rollouts`` for the paper's DQN and the SB3 learners (for the DQN with ``train_freq: 1``,
the step after the episode's last; for PPO, the end of the rollout in which the episode ended). It holds all
that decides what the run does next:

- the learner (`sb3_state`): the network and optimizer state (SB3's ``get_parameters``); every attribute SB3's
  own ``save`` keeps (timesteps, updates, the exploration rate and schedule, the last observation, the action
  space with its generator...); the replay buffer; the environments themselves, pickled with their generators,
  time limits and the episode in progress. For tabular Q-learning, the table, its generator and the schedule;
- the global generators of Python, NumPy and torch (`capture_rng`);
- the ``episodes.csv`` rows so far, the last finite greedy rollout and the training time so far.

``harness train CONFIG --out RUN`` on a folder that holds one (and the same config) continues the run from it,
and the rows after it are those of a run that never stopped (tests/test_checkpoint.py kills runs with SIGKILL).
A run that ends removes its checkpoint; one stopped by SIGINT keeps it, to be continued.

The file is a pickle (``torch.save``), as SB3's replay-buffer files are: load only checkpoints a harness run
wrote.
"""

from __future__ import annotations

import io
import pickle
import random
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from harness.errors import ConfigError
from harness.writers import atomic_write_bytes

#: Bumped when the content changes; a checkpoint of another format is refused, not misread.
FORMAT = 1


@dataclass
class Checkpoint:
    """A run in training.

    Attributes:
        config: the run's ``config.yaml`` text (a checkpoint continues only the config that wrote it).
        rows: the ``episodes.csv`` rows so far.
        last_greedy: the last finite greedy rollout (`harness.greedy.GreedyPath`), for the summary.
        wall_seconds: training time so far, seconds.
        learner: the learner's state, as its runner saved it, with ``rng``: `capture_rng` at the checkpoint.
        continued_from: the episodes after which the run was continued before (``summary.json``).
    """

    config: str
    rows: list[dict[str, Any]]
    last_greedy: Any
    wall_seconds: float
    learner: dict[str, Any]
    continued_from: list[int] = field(default_factory=list)


def capture_rng() -> dict[str, Any]:
    """The state of Python's, NumPy's global and torch's (CPU) random generators."""
    return {"python": random.getstate(), "numpy": np.random.get_state(), "torch": torch.get_rng_state()}


def restore_rng(state: dict[str, Any]) -> None:
    """Put the generators back where `capture_rng` found them."""
    random.setstate(state["python"])
    np.random.set_state(state["numpy"])
    torch.set_rng_state(state["torch"])


def write_checkpoint(path: Path, checkpoint: Checkpoint) -> None:
    """Write ``checkpoint`` to ``path`` atomically."""
    buffer = io.BytesIO()
    torch.save({"format": FORMAT, "checkpoint": checkpoint}, buffer)
    atomic_write_bytes(path, buffer.getvalue())


def read_checkpoint(path: Path, config_yaml: str) -> Checkpoint:
    """The checkpoint at ``path``, written by the run of ``config_yaml``; `ConfigError` naming the file when it
    is damaged, of another format, or another config's."""
    fix = "remove it (or pass --overwrite) to start the run again"
    try:
        data = torch.load(path, map_location="cpu", weights_only=False)  # a pickle: ours (see the module doc)
    except (OSError, EOFError, RuntimeError, pickle.UnpicklingError, AttributeError, ImportError) as exc:
        raise ConfigError(str(path), "", f"is damaged ({exc.__class__.__name__}); {fix}.") from None
    if not isinstance(data, dict) or data.get("format") != FORMAT or not isinstance(data.get("checkpoint"),
                                                                                   Checkpoint):
        raise ConfigError(str(path), "", f"is not a checkpoint of this harness (format {FORMAT}); {fix}.")
    checkpoint: Checkpoint = data["checkpoint"]
    if checkpoint.config != config_yaml:
        raise ConfigError(str(path), "", f"was written by a run of another config; {fix}.")
    return checkpoint


# --- Stable-Baselines3 models ------------------------------------------------------------------------------


def sb3_state(model: Any) -> dict[str, Any]:
    """All of an SB3 model's training state at a point between two ``collect_rollouts``: its attributes as SB3's
    ``save`` picks them (everything but the policy, the environment, buffers and logger), its parameters and
    optimizer state (``get_parameters``), its replay buffer, its environments (a ``VecEnv``, pickled whole) and
    what its logger holds since the last dump (the ``train/*`` scalars TensorBoard gets)."""
    skip = set(model._excluded_save_params())
    state_dicts, torch_variables = model._get_torch_save_params()
    skip |= {name.split(".")[0] for name in (*state_dicts, *torch_variables)}
    logger = model.logger
    return {
        "attrs": {key: value for key, value in model.__dict__.items() if key not in skip},
        "parameters": model.get_parameters(),
        "replay_buffer": getattr(model, "replay_buffer", None),
        "env": model.env,
        "logged": (dict(logger.name_to_value), dict(logger.name_to_count), dict(logger.name_to_excluded)),
    }


def restore_sb3(model: Any, state: dict[str, Any]) -> None:
    """Put a model built from the same config back into the state `sb3_state` saved (call `restore_rng` after,
    right before ``learn(..., reset_num_timesteps=False)``)."""
    model.set_env(state["env"], force_reset=False)
    model.__dict__.update(state["attrs"])
    model.set_parameters(state["parameters"], exact_match=True, device=model.device)
    if state["replay_buffer"] is not None:
        model.replay_buffer = state["replay_buffer"]
    values, counts, excluded = state["logged"]
    model.logger.name_to_value.update(values)
    model.logger.name_to_count.update(counts)
    model.logger.name_to_excluded.update(excluded)
