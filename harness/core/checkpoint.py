"""Checkpoints of a run in training (``checkpoint_every: N`` episodes, ``checkpoint_every_timesteps: T`` steps),
and continuing a run from one.

A checkpoint is one file, ``checkpoint.pt`` in the run folder (`harness.run.run_folder.CHECKPOINT`), replaced
atomically (written to a temporary file, then renamed over the last one, as `harness.core.files.atomic_write`
does), so a kill leaves the last whole checkpoint. It is taken at the first point after N recorded episodes, or
after T environment steps, since the last checkpoint (whichever comes first when both are set; each count starts
again at every checkpoint) where the learner is between two updates: after the episode for tabular Q-learning;
at the start of SB3's next ``collect_rollouts`` for the paper's DQN and the SB3 learners (for the DQN with
``train_freq: 1``, the step after the episode's last; for PPO, the end of the rollout in which the episode
ended). It holds all that decides what the run does next:

- the learner (`sb3_state`): the network and optimizer state (SB3's ``get_parameters``); every attribute SB3's
  own ``save`` keeps (timesteps, updates, the exploration rate and schedule, the last observation, the action
  space with its generator...); the replay buffer; the environments themselves, with their generators, time
  limits and the episode in progress. For tabular Q-learning, the table, its generator and the schedule;
- the global generators of Python, NumPy and torch (`capture_rng`);
- the ``episodes.csv`` rows so far, the last finite greedy rollout, the training time and environment steps
  so far;
- the periodic evaluation's state (``eval_callback``, `harness.learners.periodic_eval`): its evaluations, the best
  model's bytes, its environment.

``harness train CONFIG --out RUN`` on a folder that holds one (and the same config) continues the run from it,
and the rows after it are those of a run that never stopped (tests/run/test_checkpoint.py kills runs with SIGKILL).
A run that ends removes its checkpoint; one stopped by SIGINT keeps it, to be continued.

The file is data, not a pickle, so that a checkpoint from elsewhere (a shared run folder) cannot run code: a
header line ``gridnav-harness checkpoint FORMAT sha256=HEX`` and then what ``torch.save`` writes of tensors,
numbers, strings, lists and dicts, which ``torch.load(..., weights_only=True)`` reads. Objects (environments,
spaces, buffers, schedules) are stored as their attributes' data (`harness.core.snapshot`) and put back into the
objects that the continuing run builds from the same config. The SHA-256 of the payload is checked before
anything is read from it, so a damaged file is one error line. Checkpoints of older harness versions were
pickles: they are read only with ``--trust-run-folder`` (`read_checkpoint`).
"""

from __future__ import annotations

import hashlib
import io
import random
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from harness.config.errors import ConfigError
from harness.core.files import atomic_write_bytes
from harness.core.greedy import GreedyPath
from harness.core.snapshot import SnapshotMismatchError, capture, holds_objects, restore

#: Bumped when the content changes; a checkpoint of another format is refused, not misread. Format 1 was a
#: pickle (``torch.save`` of the objects themselves).
FORMAT = 2
#: The start of a checkpoint's header line.
MAGIC = b"gridnav-harness checkpoint "
_HEADER = re.compile(rb"gridnav-harness checkpoint (\d{1,6}) sha256=([0-9a-f]{64})\n")
#: What a checkpoint of format 1 starts with: a ``torch.save`` zip archive, or a bare pickle.
_PICKLE_STARTS = (b"PK\x03\x04", b"\x80")
FIX = "remove it (or pass --overwrite) to start the run again"
TRUST_HINT = ("pass --trust-run-folder to unpickle it if you trust where the folder came from (unpickling runs "
              "whatever code the file holds)")


@dataclass
class Checkpoint:
    """A run in training.

    Attributes:
        config: the run's ``config.yaml`` text (a checkpoint continues only the config that wrote it).
        rows: the ``episodes.csv`` rows so far.
        last_greedy: the last finite greedy rollout (`harness.core.greedy.GreedyPath`), for the summary.
        wall_seconds: training time so far, seconds.
        learner: the learner's state, as its runner saved it, with ``rng``: `capture_rng` at the checkpoint. Read
            back, an entry that held objects is a `Snapshot`, which the runner restores into its own objects
            (`restore_sb3`, `restore_into`); the others are their values.
        continued_from: the episodes after which the run was continued before (``summary.json``).
        timesteps: the environment steps taken when it was written (at least the last row's ``timesteps``: an
            SB3 learner's episodes in progress count too).
    """

    config: str
    rows: list[dict[str, Any]]
    last_greedy: Any
    wall_seconds: float
    learner: dict[str, Any]
    continued_from: list[int] = field(default_factory=list)
    timesteps: int | None = None

    def __post_init__(self) -> None:
        if self.timesteps is None:  # a checkpoint written before the steps were kept: those of its rows
            self.timesteps = int(self.rows[-1]["timesteps"]) if self.rows else 0


@dataclass(frozen=True)
class Snapshot:
    """A learner-state entry that held objects, as data (`harness.core.snapshot.capture`); `restore_into` puts it
    back into the objects a run built afresh holds in its place."""

    data: Any


class CheckpointMismatchError(ValueError):
    """A checkpoint's data that does not fit the objects of the run that continues from it."""


def restore_into(snapshot: Snapshot, fresh: Any) -> Any:
    """The object ``snapshot`` captured, rebuilt against ``fresh``, the object that a run built from the same
    config holds in its place (`harness.core.snapshot.restore`); `CheckpointMismatchError` where they do not fit."""
    if not isinstance(snapshot, Snapshot):
        raise CheckpointMismatchError(f"a learner state of {type(snapshot).__name__} where objects were expected")
    try:
        return restore(snapshot.data, fresh)
    except (SnapshotMismatchError, KeyError, TypeError, ValueError, IndexError, AttributeError) as exc:
        raise CheckpointMismatchError(str(exc)) from None


def capture_rng() -> dict[str, Any]:
    """The state of Python's, NumPy's global and torch's (CPU) random generators, and of torch's CUDA generators
    once a model on ``device: cuda`` has used them."""
    state = {"python": random.getstate(), "numpy": np.random.get_state(), "torch": torch.get_rng_state()}
    if torch.cuda.is_initialized():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def restore_rng(state: dict[str, Any]) -> None:
    """Put the generators back where `capture_rng` found them."""
    try:
        random.setstate(state["python"])
        np.random.set_state(state["numpy"])
        torch.set_rng_state(state["torch"])
        if "cuda" in state:
            torch.cuda.set_rng_state_all(state["cuda"])
    except (KeyError, TypeError, ValueError, RuntimeError) as exc:
        raise CheckpointMismatchError(f"the random generators' state is not one ({exc})") from None


# --- the file ----------------------------------------------------------------------------------------------


def encode_checkpoint(checkpoint: Checkpoint) -> dict[str, Any]:
    """``checkpoint`` as data that ``torch.load(..., weights_only=True)`` reads. Each learner entry is captured
    on its own (`harness.core.snapshot.capture`): what it shares with another entry is not shared when read back."""
    greedy = checkpoint.last_greedy
    return {"format": FORMAT, "config": checkpoint.config, "rows": capture(checkpoint.rows),
            "last_greedy": None if greedy is None else capture({"path": greedy.path, "outcome": greedy.outcome}),
            "wall_seconds": float(checkpoint.wall_seconds), "continued_from": list(checkpoint.continued_from),
            "timesteps": checkpoint.timesteps,
            "learner": {key: capture(value) for key, value in checkpoint.learner.items()}}


def decode_checkpoint(data: Any) -> Checkpoint:
    """The `Checkpoint` that `encode_checkpoint` gave ``data`` for; KeyError, TypeError or ValueError when
    ``data`` is not one."""
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        raise ValueError("not of this format")
    config, rows, learner = data["config"], restore(data["rows"]), data["learner"]
    if not (isinstance(config, str) and isinstance(rows, list) and all(isinstance(r, dict) for r in rows)
            and isinstance(learner, dict)):
        raise TypeError("not the fields of a checkpoint")
    greedy = None if data["last_greedy"] is None else restore(data["last_greedy"])
    if greedy is not None:
        greedy = GreedyPath([tuple(cell) for cell in greedy["path"]], str(greedy["outcome"]))
    continued = [int(n) for n in data["continued_from"]]
    state = {str(key): Snapshot(value) if holds_objects(value) else restore(value) for key, value in learner.items()}
    timesteps = data.get("timesteps")
    return Checkpoint(config, rows, greedy, float(data["wall_seconds"]), state, continued,
                      None if timesteps is None else int(timesteps))


def write_checkpoint(path: Path, checkpoint: Checkpoint) -> None:
    """Write ``checkpoint`` to ``path`` atomically: the header line with the payload's SHA-256, the payload."""
    buffer = io.BytesIO()
    torch.save(encode_checkpoint(checkpoint), buffer)
    payload = buffer.getvalue()
    header = MAGIC + f"{FORMAT} sha256={hashlib.sha256(payload).hexdigest()}\n".encode("ascii")
    atomic_write_bytes(path, header + payload)


def read_checkpoint(path: Path, config_yaml: str, trust: bool = False) -> Checkpoint:
    """The checkpoint at ``path``, written by the run of ``config_yaml``; `ConfigError` naming the file when it
    is damaged (its checksum does not match), of another format, or another config's.

    Nothing of the file is read before its checksum matched, and then only as data (``weights_only``). A
    checkpoint of format 1 (a pickle, as older harness versions wrote) is refused unless ``trust``
    (``--trust-run-folder``): unpickling runs whatever code the file holds.
    """
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise ConfigError(str(path), "", f"cannot be read ({exc.strerror or exc}); {FIX}.") from None
    if raw.startswith(_PICKLE_STARTS):
        if not trust:
            raise ConfigError(str(path), "", f"is a pickle (the checkpoint format of older harness versions), "
                              f"which is not loaded: {TRUST_HINT}; or {FIX}.")
        checkpoint = _read_pickle(path, raw)
    else:
        checkpoint = _read_data(path, raw)
    if checkpoint.config != config_yaml:
        raise ConfigError(str(path), "", f"was written by a run of another config; {FIX}.")
    return checkpoint


def _read_data(path: Path, raw: bytes) -> Checkpoint:
    """A checkpoint of this format, its checksum checked first."""
    header = _HEADER.match(raw[:200])
    if not raw.startswith(MAGIC):
        raise ConfigError(str(path), "", f"is not a checkpoint of this harness; {FIX}.")
    if header is None:
        raise ConfigError(str(path), "", f"is damaged (its header line is not whole); {FIX}.")
    if int(header[1]) != FORMAT:
        raise ConfigError(str(path), "", f"is a checkpoint of format {int(header[1])}, which this harness (format "
                          f"{FORMAT}) does not read; {FIX}.")
    payload = raw[header.end():]
    if hashlib.sha256(payload).hexdigest() != header[2].decode("ascii"):
        raise ConfigError(str(path), "", f"is damaged (its checksum does not match its content); {FIX}.")
    try:
        return decode_checkpoint(torch.load(io.BytesIO(payload), map_location="cpu", weights_only=True))
    except Exception as exc:  # data that checksums but is no checkpoint: not one this harness wrote
        raise ConfigError(str(path), "", f"is not a checkpoint this harness wrote ({exc.__class__.__name__}); "
                          f"{FIX}.") from None


def _read_pickle(path: Path, raw: bytes) -> Checkpoint:
    """A checkpoint of format 1 (the user trusts it): unpickled, then made data as this format's are."""
    import pickle

    try:
        data = torch.load(io.BytesIO(raw), map_location="cpu", weights_only=False)  # trusted by the user
    except (OSError, EOFError, RuntimeError, ValueError, pickle.UnpicklingError, AttributeError,
            ImportError) as exc:
        raise ConfigError(str(path), "", f"is damaged ({exc.__class__.__name__}); {FIX}.") from None
    if not isinstance(data, dict) or data.get("format") != 1 or not isinstance(data.get("checkpoint"), Checkpoint):
        raise ConfigError(str(path), "", f"is not a checkpoint of this harness; {FIX}.")
    return decode_checkpoint(encode_checkpoint(data["checkpoint"]))


# --- Stable-Baselines3 models ------------------------------------------------------------------------------


def sb3_state(model: Any) -> dict[str, Any]:
    """All of an SB3 model's training state at a point between two ``collect_rollouts``: its attributes as SB3's
    ``save`` picks them (everything but the policy, the environment, buffers and logger), its parameters and
    optimizer state (``get_parameters``), its replay buffer, its environments (a ``VecEnv``) and what its logger
    holds since the last dump (the ``train/*`` scalars TensorBoard gets). Captured as one entry, so that what the
    attributes and the environments share (the action space) stays shared."""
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


def restore_sb3(model: Any, state: Snapshot) -> None:
    """Put a model built from the same config back into the state `sb3_state` saved (call `restore_rng` after,
    right before ``learn(..., reset_num_timesteps=False)``): its attributes, replay buffer and environments are
    rebuilt against the model's own (`restore_into`)."""
    fresh = {"attrs": model.__dict__, "parameters": None, "replay_buffer": getattr(model, "replay_buffer", None),
             "env": model.env, "logged": None}
    saved = restore_into(state, fresh)
    try:
        model.set_env(saved["env"], force_reset=False)
        model.__dict__.update(saved["attrs"])
        model.set_parameters(saved["parameters"], exact_match=True, device=model.device)
        values, counts, excluded = saved["logged"]
    except (KeyError, TypeError, ValueError, RuntimeError, AssertionError, AttributeError) as exc:
        raise CheckpointMismatchError(f"the model's state does not fit this run's model ({exc})") from None
    if saved["replay_buffer"] is not None:
        model.replay_buffer = saved["replay_buffer"]
    model.logger.name_to_value.update(values)
    model.logger.name_to_count.update(counts)
    model.logger.name_to_excluded.update(excluded)
