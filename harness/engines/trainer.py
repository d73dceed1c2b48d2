"""Many runs in one process: groups of batchable runs (`harness.engines.batch_group.BatchGroup`, one per
`BatchKey`), stepped in turn until every run has left; finished runs write their folders.

`BatchTrainer` is what the batched engine drives (`harness.engines.batched`); `train_batched` trains a fixed
list of runs to the end (tests, benchmarks).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import torch

from harness.config.schema import ExperimentConfig
from harness.core.recorder import Row
from harness.engines.adam import PerRunAdam
from harness.engines.batch_group import BatchGroup, BatchKey, batch_key
from harness.engines.network import BatchedQNets
from harness.engines.replay import replay_bytes
from harness.engines.run_state import RunState, abandon_run, close_run, open_run, recorder_for, save_model
from harness.run.train import RunResult

#: A worker's memory budget (bytes) for its runs' replay memories, by default (``--batch-size-runs``).
WORKER_BYTES = 2 * 1024**3
#: What a worker process holds besides its runs' memories (interpreter, torch, SB3), bytes.
BASE_BYTES = 600 * 1024**2
#: Per run besides its replay memory (SB3 model, environment, evaluator, writers, batch tensors), bytes: measured
#: by bench/batched.py, 100 M1 runs with almost empty memories took 14 MiB each above the process's base.
RUN_OVERHEAD_BYTES = 14 * 1024**2


def run_bytes(config: ExperimentConfig, obs_shape: tuple[int, ...]) -> int:
    """The memory one run takes in a batched worker, bytes (replay memory plus `RUN_OVERHEAD_BYTES`)."""
    return replay_bytes(config.dqn.buffer_size, obs_shape) + RUN_OVERHEAD_BYTES


def default_batch_size(config: ExperimentConfig, obs_shape: tuple[int, ...]) -> int:
    """Runs of ``config``'s kind a worker holds at once within `WORKER_BYTES` (at least 1)."""
    return max(1, (WORKER_BYTES - BASE_BYTES) // run_bytes(config, obs_shape))


def finish_run(run: RunState, nets: BatchedQNets, adam: PerRunAdam) -> None:
    """Write a stopped run's folder while its weights are still in the batch: ``model.zip``, then the other
    files, ``summary.json`` last; failures (and failed runs) release the run."""
    if run.error is None:
        try:
            save_model(run, nets, adam)
            summary = close_run(run)
            run.result = RunResult(run.run_dir, summary, run.recorder.frame())
        except Exception as exc:
            run.error = exc
    if run.error is not None:
        abandon_run(run)


class BatchTrainer:
    """The runs one process trains, grouped by `BatchKey`; ``sb3_kernels``: `BatchGroup`'s, SB3's own
    floating-point calls per run (slower; a batch of one is then the SB3 engine's run bit for bit)."""

    def __init__(self, *, sb3_kernels: bool = False) -> None:
        self.groups: dict[BatchKey, BatchGroup] = {}
        self.sb3_kernels = sb3_kernels

    def __len__(self) -> int:
        return sum(len(g) for g in self.groups.values())

    @property
    def runs(self) -> list[RunState]:
        return [run for group in self.groups.values() for run in group.runs]

    def add(self, run: RunState) -> None:
        """Take an opened run (`harness.engines.run_state.open_run`) into the batch of its kind."""
        key = batch_key(run)
        group = self.groups.get(key)
        if group is None:
            group = self.groups[key] = BatchGroup(key, sb3_kernels=self.sb3_kernels)
        group.add(run, recorder_for(run))
        run.model = None  # the batch holds its weights from now on; save_model builds the model it writes

    def step(self) -> list[RunState]:
        """One iteration of every group; the runs that left (finished: ``stopped``, with ``result`` its
        `RunResult`; or failed: ``error``, also for an error while its folder was written)."""
        leaving: list[RunState] = []
        for key, group in list(self.groups.items()):
            leaving += group.step(finish_run)
            if not group.runs:
                del self.groups[key]
        return leaving

    def drop(self, run: RunState) -> None:
        """Take ``run`` out of its batch unfinished (its claim was lost); its files are left as they are."""
        for key, group in list(self.groups.items()):
            if run in group.runs:
                group.remove([run])
                abandon_run(run)
                if not group.runs:
                    del self.groups[key]
                return


def train_batched(items: Sequence[tuple[ExperimentConfig, Path]], *,
                  on_episode: Callable[[Row], None] | None = None, sb3_kernels: bool = False,
                  **outputs: Any) -> list[RunResult]:
    """Train every (config with its seed, run folder) of ``items`` in one batch to the end; their results in
    order. ``sb3_kernels``: `BatchTrainer`'s. ``outputs``: `harness.engines.run_state.open_run`'s ``hparam_keys`` and
    ``tb_dir``. Torch runs on ``torch_threads`` threads (the largest of the configs'), as `harness.run.train.train`
    sets them for its run: torch's default, one per core, spends most of a small batch's time waking threads
    on a busy machine (a sweep's workers take one thread each, `harness.sweep.workers`)."""
    if items:
        torch.set_num_threads(max(config.torch_threads for config, _ in items))
    trainer = BatchTrainer(sb3_kernels=sb3_kernels)
    runs = [open_run(config, Path(run_dir), on_episode=on_episode, **outputs) for config, run_dir in items]
    for run in runs:
        trainer.add(run)
    while len(trainer):
        for run in trainer.step():
            if run.error is not None:
                raise run.error
    return [run.result for run in runs]
