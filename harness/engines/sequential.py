"""The SB3 engine: one run at a time, each trained from start to end by `harness.run.train.train` on SB3's own
``learn`` loop (the `harness.engines.protocol.Engine` protocol; one step is one whole run)."""

from __future__ import annotations

from harness.engines.protocol import RunJob


class SB3Engine:
    """Runs jobs one after another; `step` trains the oldest to its end. A `KeyboardInterrupt` (SIGINT,
    SIGTERM) is raised with its job still held (`jobs`), for the caller to fail."""

    name = "sb3"

    def __init__(self) -> None:
        self._jobs: list[RunJob] = []

    def __len__(self) -> int:
        return len(self._jobs)

    @property
    def jobs(self) -> list[RunJob]:
        return list(self._jobs)

    def add(self, job: RunJob) -> None:
        job.engine = self.name
        self._jobs.append(job)

    def step(self) -> list[RunJob]:
        if not self._jobs:
            return []
        from harness.run.train import train

        job = self._jobs[0]
        try:
            job.result = train(job.config, out=job.run_dir, progress=False, on_episode=job.on_episode,
                               hparam_keys=job.hparam_keys, tb_dir=job.tb_dir, checked=True)
        except Exception as exc:  # the run's failure, for the caller to record (KeyboardInterrupt goes up)
            job.error = exc
        self._jobs.pop(0)
        return [job]
