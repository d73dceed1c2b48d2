"""The engine protocol: both engines take runs, step, and return the runs that left, with a result or an error;
a checked config is not checked again; the batched engine holds no SB3 model while it trains."""

from __future__ import annotations

from pathlib import Path

import pytest
from stable_baselines3 import DQN

from harness.config.loader import load_config
from harness.engines import ENGINES, RunJob, make_engine

ROOT = Path(__file__).resolve().parents[2]


def tiny(episodes: int = 3):
    return load_config(ROOT / "experiments" / "m2-best.yaml", {"budget.episodes": episodes})


def drain(engine) -> list[RunJob]:
    left = []
    while len(engine):
        left += engine.step()
    return left


def test_every_engine_name_makes_an_engine_of_that_name() -> None:
    assert [make_engine(name).name for name in ENGINES] == list(ENGINES)


@pytest.mark.parametrize("name", ENGINES)
def test_an_engine_trains_its_runs_and_returns_each_once_with_its_result(tmp_path: Path, name: str) -> None:
    engine = make_engine(name)
    jobs = [RunJob(tiny().with_seed(seed), tmp_path / f"seed-{seed}", tag=seed) for seed in (0, 1)]
    for job in jobs:
        engine.add(job)
    assert len(engine) == 2 and {j.tag for j in engine.jobs} == {0, 1}
    left = drain(engine)
    assert sorted(j.tag for j in left) == [0, 1] and len(engine) == 0
    for job in left:
        assert job.error is None and job.engine == name
        assert job.result.summary["episodes"] == 3 and job.result.summary["seed"] == job.tag
        assert DQN.load(job.run_dir / "model.zip").num_timesteps == job.result.summary["timesteps"]


@pytest.mark.parametrize("name", ENGINES)
def test_a_runs_failure_comes_back_on_its_job_and_the_engine_goes_on(tmp_path: Path, name: str) -> None:
    class StopError(Exception):
        pass

    def fail_at_two(row: dict) -> None:
        if row["episode"] == 2:
            raise StopError("on purpose")

    engine = make_engine(name)
    engine.add(RunJob(tiny().with_seed(0), tmp_path / "bad", tag="bad", on_episode=fail_at_two))
    engine.add(RunJob(tiny().with_seed(1), tmp_path / "good", tag="good"))
    left = {job.tag: job for job in drain(engine)}
    assert isinstance(left["bad"].error, StopError) and left["bad"].result is None
    assert left["good"].error is None and left["good"].result.summary["episodes"] == 3


def test_a_checked_config_is_not_checked_again(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import harness.run.train as train_module

    calls = []
    monkeypatch.setattr(train_module, "check_env_config", lambda *a, **k: calls.append(a))
    engine = make_engine("sb3")
    engine.add(RunJob(tiny(2).with_seed(0), tmp_path / "run"))
    (job,) = drain(engine)
    assert job.error is None and calls == []
    train_module.train(tiny(2), seed=0, out=tmp_path / "again")
    assert len(calls) == 1  # harness train checks what it is given


def test_the_batched_engine_holds_no_sb3_model_while_it_trains(tmp_path: Path) -> None:
    engine = make_engine("batched")
    engine.add(RunJob(tiny().with_seed(0), tmp_path / "run"))
    (state,) = engine.trainer.runs
    assert state.model is None
    (job,) = drain(engine)
    assert job.error is None
    model = DQN.load(tmp_path / "run" / "model.zip")  # built at the end, with the trained weights
    assert job.result.summary["param_count"] == state.params == sum(p.numel() for p in model.q_net.parameters())
