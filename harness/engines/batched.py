"""The batched engine behind the engine protocol (`harness.engines.protocol.Engine`): each job is opened into a
`harness.engines.run_state.RunState` and trained with the others of its kind by a
`harness.engines.trainer.BatchTrainer`, one environment step of every run per step."""

from __future__ import annotations

from harness.engines.protocol import RunJob
from harness.engines.run_state import open_run
from harness.engines.trainer import BatchTrainer


class BatchedEngine:
    """Many runs of the paper's DQN at once (`harness.engines.unbatchable` says which configs it takes).
    ``sb3_kernels``: `BatchTrainer`'s."""

    name = "batched"

    def __init__(self, *, sb3_kernels: bool = False) -> None:
        self.trainer = BatchTrainer(sb3_kernels=sb3_kernels)

    def __len__(self) -> int:
        return len(self.trainer)

    @property
    def jobs(self) -> list[RunJob]:
        return [run.tag for run in self.trainer.runs]

    def add(self, job: RunJob) -> None:
        """Open the job's run folder (refusing a foreign one, taking its lock), build its run and take it in."""
        state = open_run(job.config, job.run_dir, hparam_keys=job.hparam_keys, tb_dir=job.tb_dir,
                         on_episode=job.on_episode)
        state.tag = job
        job.engine = self.name
        self.trainer.add(state)

    def step(self) -> list[RunJob]:
        left = []
        for state in self.trainer.step():
            job: RunJob = state.tag
            job.result, job.error = state.result, state.error
            left.append(job)
        return left
