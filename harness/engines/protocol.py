"""The engine protocol: what a sweep worker asks of a training engine, whichever it is.

A worker hands an engine runs (`RunJob`: a checked config with its seed, a run folder, the caller's tag) with
`Engine.add`, and calls `Engine.step` while the engine holds runs; each step returns the runs that left it,
finished (``result``, a `harness.run.train.RunResult`) or failed (``error``). The SB3 engine trains one run per
step from start to end (`harness.engines.sequential.SB3Engine`); the batched engine trains many runs of the paper's
DQN together, one environment step of each per step (`harness.engines.batched.BatchedEngine`). Both write the
same run folder (`harness.run.lifecycle.RunFolder`).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

from harness.config.schema import ExperimentConfig

if TYPE_CHECKING:
    from harness.run.train import RunResult


@dataclass(eq=False)
class RunJob:
    """One run handed to an engine.

    Attributes:
        config: the run's effective config, its seed set, already pre-flight checked
            (`harness.run.preflight.check_env_config`: a sweep checks each cell once).
        run_dir: the run folder it writes.
        tag: the caller's (a sweep's claim).
        on_episode: called with each ``episodes.csv`` row; what it raises ends the run with that error.
        hparam_keys, tb_dir: `harness.run.train.train`'s (a sweep's HPARAMS keys and event folder).
        engine: the name of the engine that took it (`harness.engines.ENGINES`), set by `Engine.add`.
        result: the finished run's `RunResult`; error: what made it fail (None while it trains).
    """

    config: ExperimentConfig
    run_dir: Path
    tag: Any = None
    on_episode: Callable[[dict[str, Any]], None] | None = None
    hparam_keys: Sequence[str] | None = None
    tb_dir: Path | None = None
    engine: str = ""
    result: RunResult | None = None
    error: BaseException | None = None


class Engine(Protocol):
    """A training engine: add runs, step, collect the runs that left.

    Attributes:
        name: its ``--engine`` name (`harness.engines.ENGINES`).
    """

    name: str

    def add(self, job: RunJob) -> None:
        """Take ``job``; an error of its run folder or config may be raised here (nothing of it is then held)."""

    def step(self) -> list[RunJob]:
        """Train a while; the jobs that left (each with ``result`` or ``error``)."""

    @property
    def jobs(self) -> list[RunJob]:
        """The jobs held, in flight or waiting."""

    def __len__(self) -> int:
        """How many jobs it holds."""
