"""The batched engine (`harness.engines`) is PaperDQN's algorithm, update for update.

- `PerRunAdam` equals one ``torch.optim.Adam`` per run, runs with different learning rates and step counts;
- from the same weights, memories and sampled indices, one batched TD update of run i equals
  ``PaperDQN.train()``'s gradient step for every i (different learning rates, discounts, losses, clipping and
  target masking across the batch), to 1e-6;
- a batch of one run with seed s draws the same random numbers as the SB3 engine's run of seed s (see
  `harness.engines.run`), so the two runs are the same run for as long as their floating-point arithmetic
  agrees. Adam and the soft target update are SB3's to the bit; the batched matrix products (``baddbmm``) may
  round differently from ``nn.Linear``'s (``addmm``) in the last bits of float32, and such a difference would
  grow with the updates until a greedy choice between two nearly equal Q-values flips. Measured by `make
  engines` (results/engines.md): all 30 M1 and 30 M2-best runs the same throughout. The test here checks 25
  episodes of M1 (two runs in one batch) and 8 of M2-best (its episodes are long).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from conftest import EXPERIMENTS
from stable_baselines3 import DQN
from stable_baselines3.common.logger import Logger

from harness.algos.dqn import build_model
from harness.config import load_config
from harness.engines.adam import PerRunAdam
from harness.engines.batch import BatchGroup, batch_key
from harness.engines.run import open_run
from harness.engines.trainer import train_batched
from harness.environment import make_env
from harness.schedules import EpisodeSchedule
from harness.train import train


@pytest.mark.parametrize("fused", [True, False], ids=["fused-as-SB3s", "single-tensor"])
def test_per_run_adam_equals_torch_adam_per_run(fused: bool) -> None:
    """Bit for bit the fused Adam SB3's optimiser is (`build_model`), and the default one to rounding."""
    torch.manual_seed(0)
    lrs, eps = [1e-3, 1e-2, 0.3], [1e-8, 1e-7, 1e-8]
    start = torch.randn(3, 5, 4)
    refs = [start[i].clone().requires_grad_() for i in range(3)]
    optims = [torch.optim.Adam([p], lr=lr, eps=e, fused=fused) for p, lr, e in zip(refs, lrs, eps, strict=True)]
    stacked = start.clone().requires_grad_()
    adam = PerRunAdam([stacked.shape])
    for lr, e in zip(lrs, eps, strict=True):
        adam.add(lr, e)
    for step in range(6):
        grads = torch.randn(3, 5, 4)
        active = np.array([True, step % 2 == 0, step >= 2])  # run 1 every other step, run 2 joins late
        for i in range(3):
            if active[i]:
                refs[i].grad = grads[i].clone()
                optims[i].step()
        stacked.grad = grads
        adam.step([stacked], active)
        for i in range(3):
            if fused:
                assert torch.equal(stacked[i], refs[i]), (step, i)
            else:
                assert torch.allclose(stacked[i], refs[i], rtol=0, atol=1e-6), (step, i)
    assert adam.steps.tolist() == [6, 3, 4]


def _transitions(env, n: int, rng: np.random.RandomState) -> list[tuple]:
    """``n`` transitions of random moves in ``env`` (observation, next observation, action, reward, done)."""
    out, obs = [], env.reset(seed=0)[0]
    for _ in range(n):
        action = int(rng.randint(4))
        new, reward, terminated, truncated, _ = env.step(action)
        out.append((obs, new, action, reward, terminated))
        obs = env.reset()[0] if terminated or truncated else new
    return out


CASES = [  # different learning rates, discounts, losses, clipping and target masking in one batch
    {"dqn.learning_rate": 0.01, "dqn.gamma": 0.95, "dqn.loss": "mse", "dqn.max_grad_norm": None},
    {"dqn.learning_rate": 0.3, "dqn.gamma": 0.5, "dqn.loss": "huber", "dqn.max_grad_norm": 0.5},
    {"dqn.learning_rate": 0.001, "dqn.gamma": 0.99, "dqn.loss": "mse", "dqn.max_grad_norm": 10.0,
     "aids.action_masking": True, "aids.mask_target": True},
]


def test_one_batched_update_equals_paper_dqn_train_step(tmp_path: Path) -> None:
    configs = [load_config(EXPERIMENTS / "m1.yaml", {**case, "dqn.buffer_size": 100}).with_seed(i)
               for i, case in enumerate(CASES)]
    runs = [open_run(c, tmp_path / f"run-{i}") for i, c in enumerate(configs)]
    group = BatchGroup(batch_key(runs[0]))
    for run in runs:
        group.add(run, lambda learner: None)
    refs = []
    for i, (config, run) in enumerate(zip(configs, runs, strict=True)):
        env = make_env(config)
        model = build_model(config, env, EpisodeSchedule(config.exploration))  # the same seed: the same weights
        model.set_logger(Logger(folder=None, output_formats=[]))
        for obs, new, action, reward, done in _transitions(env, 60 + 10 * i, np.random.RandomState(i)):
            model.replay_buffer.add(obs[None], new[None], np.array([action]), np.array([reward]),
                                    np.array([done]), [{}])
            run.replay.add(obs, new, action, reward, done)
        run.timesteps = 1000  # past learning_starts: every run trains
        run.rng = np.random.RandomState(100 + i)
        np.random.seed(100 + i)  # SB3 samples the minibatch from numpy's global generator
        model.train(gradient_steps=1, batch_size=config.dqn.batch_size)
        refs.append(model)
    group._train()
    for row, model in enumerate(refs):
        ours = [p[row] for p in group.nets.online.params]
        theirs = list(model.q_net.parameters())
        assert len(ours) == len(theirs)
        for a, b in zip(ours, theirs, strict=True):
            assert torch.allclose(a, b, rtol=0, atol=1e-6), row
        assert runs[row].last_loss == pytest.approx(model.logger.name_to_value["train/loss"], rel=1e-6)
    moved = [float((p[0].detach() - q.detach()).abs().max()) for p, q in zip(group.nets.online.params,
                                                            refs[0].q_net_target.parameters(), strict=True)]
    assert max(moved) > 1e-4  # the update did change the weights (the target still holds the initial ones)


@pytest.mark.parametrize("rows", [[0, 1, 2, 3], [1, 3]], ids=["whole-batch", "some-runs"])
def test_a_soft_target_update_is_sb3s_polyak_update_bit_for_bit(rows: list[int]) -> None:
    """SB3's ``polyak_update`` rounds once for ``target + tau * online`` (``torch.add`` with ``alpha``); a
    product then a sum would round twice and part the runs within a few episodes of M2-best's every-step update."""
    from stable_baselines3.common.utils import polyak_update

    from harness.engines.network import BatchedQNets

    torch.manual_seed(0)
    nets = BatchedQNets([121, 128, 128, 4], "relu")
    online, target = [], []
    for _ in range(4):
        online.append(torch.nn.Sequential(torch.nn.Linear(121, 128), torch.nn.ReLU(), torch.nn.Linear(128, 128),
                                          torch.nn.ReLU(), torch.nn.Linear(128, 4)))
        target.append(torch.nn.Sequential(*[torch.nn.Linear(m.in_features, m.out_features) if
                                            isinstance(m, torch.nn.Linear) else m for m in online[-1]]))
        nets.add(online[-1], target[-1])
    taus = np.array([0.02, 0.5, 1.0, 0.02])
    chosen = np.array(rows)
    nets.update_target(chosen, taus[chosen])
    for k in range(4):
        if k in rows:
            polyak_update(online[k].parameters(), target[k].parameters(), float(taus[k]))
        ours = [p[k] for p in nets.target.params]
        for a, b in zip(ours, target[k].parameters(), strict=True):
            assert torch.equal(a, b), k


def test_the_batched_greedy_evaluation_equals_each_runs_own(tmp_path: Path) -> None:
    """The Q-values of every state for the runs whose episodes end in one step, from one batched pass, are each
    run's own evaluation (`GreedyEvaluator.q_values` on its network alone), and so are their greedy moves."""
    runs = [open_run(load_config(EXPERIMENTS / "m1.yaml").with_seed(s), tmp_path / f"run-{s}") for s in range(3)]
    group = BatchGroup(batch_key(runs[0]))
    for run in runs:
        group.add(run, lambda learner: None)
    group._evaluate_greedy(runs[1:])
    assert runs[0].q_cache is None
    for run in runs[1:]:
        own = run.evaluator.q_values(lambda obs, run=run: group.q_of(run, obs))
        assert run.q_cache.shape == own.shape == (len(run.evaluator.states), 4)
        assert np.allclose(run.q_cache, own, rtol=0, atol=1e-6)
        assert np.array_equal(run.q_cache.argmax(axis=1), own.argmax(axis=1))
    assert not np.allclose(runs[1].q_cache, runs[2].q_cache)  # each run's own weights, not one run's twice


@pytest.mark.parametrize(("config", "seeds", "episodes"), [("m1.yaml", (3, 4), 25), ("m2-best.yaml", (3,), 8)])
def test_batch_of_one_is_the_sb3_run(tmp_path: Path, config: str, seeds: tuple[int, ...], episodes: int) -> None:
    """Runs of one batch draw independently: each equals the SB3 engine's run of its seed."""
    base = load_config(EXPERIMENTS / config, {"budget.episodes": episodes})
    ours = train_batched([(base.with_seed(s), tmp_path / f"batched-{s}") for s in seeds])
    for seed, result in zip(seeds, ours, strict=True):
        theirs = train(base, seed=seed, out=tmp_path / f"sb3-{seed}", progress=False)
        columns = [c for c in theirs.episodes.columns if c != "wall_seconds"]
        assert result.episodes[columns].equals(theirs.episodes[columns])
        assert result.summary["convergence"] == theirs.summary["convergence"]


def test_run_folder_is_the_sb3_engines_and_dqn_load_reads_the_trained_model(tmp_path: Path) -> None:
    config = load_config(EXPERIMENTS / "m1.yaml", {"budget.episodes": 40}).with_seed(5)
    (ours,) = train_batched([(config, tmp_path / "batched")])
    theirs = train(config, out=tmp_path / "sb3", progress=False)
    assert sorted(p.name for p in ours.run_dir.iterdir()) == sorted(p.name for p in theirs.run_dir.iterdir())
    assert sorted(ours.summary) == sorted(theirs.summary)
    assert ours.summary["convergence"]["episodes"].keys() == theirs.summary["convergence"]["episodes"].keys()
    assert (ours.run_dir / "config.yaml").read_text() == (theirs.run_dir / "config.yaml").read_text()
    assert list((ours.run_dir / "tb").iterdir())
    loaded, reference = (DQN.load(r.run_dir / "model.zip", device="cpu") for r in (ours, theirs))
    initial = build_model(config, make_env(config), EpisodeSchedule(config.exploration))
    assert loaded.num_timesteps == reference.num_timesteps == ours.summary["timesteps"]
    for a, b in zip(loaded.q_net.parameters(), reference.q_net.parameters(), strict=True):
        assert torch.allclose(a, b, rtol=0, atol=1e-5)  # the same run's trained weights, to rounding
    moved = max(float((a - c).abs().max()) for a, c in zip(loaded.q_net.parameters(), initial.q_net.parameters(),
                                                            strict=True))
    assert moved > 1e-3


def test_a_batched_sweep_says_in_one_line_which_cells_run_on_sb3_and_shares_the_runs(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from harness.sweep.batched import plan
    from harness.sweep.spec import load_sweep
    from harness.sweep.workers import SweepRun

    spec = tmp_path / "mixed.yaml"
    spec.write_text(f"name: mixed\nmode: configs\nengine: batched\nseeds: 5\n"
                    f"configs: [{EXPERIMENTS / 'm1.yaml'}, {EXPERIMENTS / 'm1-qlearning.yaml'}]\n", encoding="utf-8")
    sweep = load_sweep(spec)
    assert sweep.spec.engine == "batched"
    run = SweepRun(str(spec), {}, str(tmp_path / "out"), None, 5, engine="batched")
    planned = plan(run, sweep, workers=2)
    assert planned.batch_runs == 3  # 5 batchable runs over 2 workers
    assert plan(run, sweep, workers=1).batch_runs == 5
    small = plan(SweepRun(str(spec), {}, str(tmp_path / "out"), None, 5, engine="batched", batch_runs=2), sweep, 1)
    assert small.batch_runs == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert lines[0] == "engine batched: 1 of 2 cells cannot be batched and run on the SB3 engine: cell 1 (algo " \
                       "'qlearning' is not the paper's DQN)"
    assert "--engine batched" in run.resume_command()
