"""The batched engine (`harness.engines`) is PaperDQN's algorithm, update for update, and the SB3 engine's runs in
distribution on any x86-64 CPU; bit for bit where that is guaranteed.

What holds on every CPU (Intel or AMD, AVX2 or AVX-512), and is asserted so:

- `PerRunAdam` equals one ``torch.optim.Adam`` per run, runs with different learning rates and step counts, and
  the soft target update is SB3's ``polyak_update`` to the bit (both elementwise: one rounding per value);
- from the same weights, memories and sampled indices, one batched TD update of run i (forward, loss, backward,
  clipping, Adam, then the target update) equals ``PaperDQN.train()``'s gradient step and SB3's target update
  for every i, with different losses, discounts, clipping, masking, learning rates and soft or hard target
  updates across the batch: gradients to 1e-5 of their largest entry, weights to 1e-6, the loss to a relative
  1e-6 (the batched products, ``baddbmm``, may round differently from ``nn.Linear``'s ``addmm`` in float32's
  last bits: on an AMD EPYC with AVX-512 the last layer's weight gradient does, from the first update on);
- every run of a batch draws the same random numbers in the same order as the SB3 engine's run of its seed:
  with a learning rate of 0 the networks never change, so every decision comes from the same draws and the same
  fixed network, and the two engines give the same episodes (no greedy choice of those networks is near enough
  to a tie for any rounding of a product to flip it, which the test checks too);
- whole runs agree in distribution: the log-rank test (`harness.core.survival.logrank`) of their convergence episodes
  on fixed seeds of a cheap config does not tell the engines apart.

Bit for bit, where it is guaranteed: a batch of one run with ``sb3_kernels=True`` (`harness.engines.batch_group`,
"Floating point": each run's forward pass, loss, gradient and clipping by SB3's own calls on its weights alone) is
the SB3 engine's run, every episode. With the batched products, whole runs are the same run only where the CPU
rounds both alike: all 30 M1 and 30 M2-best runs of `make engines` on the Intel Xeon it was measured on
(results/engines.md), but on an AMD EPYC with AVX-512 M2-best's runs part from episode 3 to 11.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from conftest import EXPERIMENTS
from stable_baselines3 import DQN
from stable_baselines3.common.logger import Logger

from harness.config.loader import load_config
from harness.config.schema import ExperimentConfig
from harness.core.environment import make_env
from harness.core.greedy import GreedyEvaluator
from harness.core.schedules import EpisodeSchedule
from harness.core.survival import logrank
from harness.engines.adam import PerRunAdam
from harness.engines.batch_group import BatchGroup, batch_key
from harness.engines.run_state import open_run
from harness.engines.trainer import train_batched
from harness.learners.dqn import build_model
from harness.run.train import RunResult, train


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


#: Every loss, clipping, target rule and target update the batched engine takes, in one batch: the TD target is
#: the target network's max (over the free moves with ``mask_target``, with or without masked exploration), the
#: loss MSE or Huber, the gradient norm clipped or not (1e-3 is below every gradient norm here: it clips), the
#: target updated softly or copied; discounts from 0 to 1, learning rates and Adam epsilons differ too.
CASES = [
    {"dqn.learning_rate": 0.01, "dqn.gamma": 0.95, "dqn.loss": "mse", "dqn.max_grad_norm": None, "dqn.tau": 1.0},
    {"dqn.learning_rate": 0.3, "dqn.gamma": 0.5, "dqn.loss": "huber", "dqn.max_grad_norm": 1e-3, "dqn.tau": 0.02},
    {"dqn.learning_rate": 0.001, "dqn.gamma": 0.99, "dqn.loss": "mse", "dqn.max_grad_norm": 10.0, "dqn.tau": 0.5,
     "aids.action_masking": True, "aids.mask_target": True},
    {"dqn.learning_rate": 0.01, "dqn.gamma": 0.0, "dqn.loss": "huber", "dqn.max_grad_norm": None, "dqn.tau": 1.0,
     "aids.mask_target": True, "dqn.adam_eps": 1e-7},
    {"dqn.learning_rate": 0.05, "dqn.gamma": 1.0, "dqn.loss": "mse", "dqn.max_grad_norm": 1e-3, "dqn.tau": 0.02,
     "aids.action_masking": True, "aids.mask_target": True},
]
#: Networks and observations: one batch per kind (`harness.engines.batch_group.batch_key`).
KINDS = {
    "codes-relu": {},
    "onehot-tanh": {"env.kwargs.encoding": "onehot", "policy.activation": "tanh"},
    "binary-heading-leaky_relu": {"env.kwargs.encoding": "binary", "env.kwargs.observe_heading": True,
                                  "policy.activation": "leaky_relu"},
}


def _one_update(tmp_path: Path, configs: list, sb3_kernels: bool = False) -> tuple[BatchGroup, list, list]:
    """One batch of ``configs`` (with their seeds) and one PaperDQN per config, filled with the same transitions;
    one TD update of each (the batch's; ``PaperDQN.train``'s from the same minibatch indices), then each run's
    target update with its tau (the batch's; SB3's ``polyak_update``). Returns (batch, runs, SB3 models)."""
    from stable_baselines3.common.utils import polyak_update

    runs = [open_run(c, tmp_path / f"run-{c.seed}") for c in configs]
    group = BatchGroup(batch_key(runs[0]), sb3_kernels=sb3_kernels)
    for run in runs:
        group.add(run, lambda learner: None)
    refs = []
    for config, run in zip(configs, runs, strict=True):
        env = make_env(config)
        model = build_model(config, env, EpisodeSchedule(config.exploration))  # the same seed: the same weights
        model.set_logger(Logger(folder=None, output_formats=[]))
        for obs, new, action, reward, done in _transitions(env, 60 + 10 * config.seed,
                                                          np.random.RandomState(config.seed)):
            model.replay_buffer.add(obs[None], new[None], np.array([action]), np.array([reward]),
                                    np.array([done]), [{}])
            run.replay.add(obs, new, action, reward, done)
        run.timesteps = 1000  # past learning_starts: every run trains
        run.rng = np.random.RandomState(100 + config.seed)
        np.random.seed(100 + config.seed)  # SB3 samples the minibatch from numpy's global generator
        model.train(gradient_steps=1, batch_size=config.dqn.batch_size)
        polyak_update(model.q_net.parameters(), model.q_net_target.parameters(), config.dqn.tau)
        refs.append(model)
    group._train()
    rows = np.arange(len(runs))
    group.nets.update_target(rows, group._hyper["tau"][rows])
    return group, runs, refs


def _compared(group: BatchGroup, row: int, model: DQN) -> list[tuple[str, torch.Tensor, torch.Tensor]]:
    """(what, the batch's tensor of run ``row``, SB3's) for every gradient, weight and target weight."""
    params = group.nets.online.params
    pairs = ([("gradient", p.grad[row], q.grad) for p, q in zip(params, model.q_net.parameters(), strict=True)]
             + [("weight", p[row], q) for p, q in zip(params, model.q_net.parameters(), strict=True)]
             + [("target", p[row], q) for p, q in zip(group.nets.target.params, model.q_net_target.parameters(),
                                                      strict=True)])
    return [(what, a.detach(), b.detach()) for what, a, b in pairs]


@pytest.mark.parametrize("kind", list(KINDS))
def test_one_batched_update_equals_paper_dqn_train_step(tmp_path: Path, kind: str) -> None:
    configs = [load_config(EXPERIMENTS / "m1.yaml", {**case, **KINDS[kind], "dqn.buffer_size": 100}).with_seed(i)
               for i, case in enumerate(CASES)]
    group, runs, refs = _one_update(tmp_path, configs)
    for row, (config, model) in enumerate(zip(configs, refs, strict=True)):
        for what, ours, theirs in _compared(group, row, model):
            scale = float(theirs.abs().max())
            tolerance = 1e-5 * scale if what == "gradient" else 1e-6
            assert float((ours - theirs).abs().max()) <= tolerance, (row, what)
        assert runs[row].last_loss == pytest.approx(model.logger.name_to_value["train/loss"], rel=1e-6)
        norm = float(torch.nn.utils.get_total_norm([q.grad for q in model.q_net.parameters()]))
        if config.dqn.max_grad_norm == 1e-3:  # the clipping took place: SB3's gradient norm is the bound
            assert norm == pytest.approx(1e-3, rel=1e-4), row
            assert float(torch.nn.utils.get_total_norm([p.grad[row] for p in group.nets.online.params])) == \
                pytest.approx(1e-3, rel=1e-4)
        else:
            assert norm > 1e-3, row
    initial = build_model(configs[0], make_env(configs[0]), EpisodeSchedule(configs[0].exploration))
    moved = max(float((p[0].detach() - q.detach()).abs().max()) for p, q in zip(group.nets.online.params,
                                                              initial.q_net.parameters(), strict=True))
    assert moved > 1e-4  # the update did change the weights


@pytest.mark.parametrize("case", range(len(CASES)))
def test_one_update_on_sb3_kernels_is_paper_dqns_bit_for_bit(tmp_path: Path, case: int) -> None:
    """A batch of one run on SB3's own kernels (``sb3_kernels``) makes SB3's update exactly, on any CPU."""
    config = load_config(EXPERIMENTS / "m1.yaml", {**CASES[case], "dqn.buffer_size": 100}).with_seed(case)
    group, runs, (model,) = _one_update(tmp_path, [config], sb3_kernels=True)
    for what, ours, theirs in _compared(group, 0, model):
        assert torch.equal(ours, theirs), what
    assert runs[0].last_loss == model.logger.name_to_value["train/loss"]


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


def _same_episodes(ours: RunResult, theirs: RunResult) -> bool:
    columns = [c for c in theirs.episodes.columns if c != "wall_seconds"]
    return ours.episodes[columns].equals(theirs.episodes[columns])


def _fixed(config: ExperimentConfig) -> ExperimentConfig:
    """``config`` with a learning rate of 0 (which the schema refuses: a test's model_copy): Adam's step is
    0 x its direction, so the online network keeps its initial weights bit for bit on both engines."""
    return config.model_copy(update={"dqn": config.dqn.model_copy(update={"learning_rate": 0.0})})


def _greedy_margin(config: ExperimentConfig) -> float:
    """The smallest gap, over every state, between the best and the second-best Q-value of the moves the run's
    greedy choice is among (the free ones with action masking), for the run's initial network."""
    env = make_env(config)
    model = build_model(config, env, EpisodeSchedule(config.exploration))
    evaluator = GreedyEvaluator(env.unwrapped)
    with torch.no_grad():
        q = evaluator.q_values(lambda obs: model.q_net(torch.as_tensor(obs)).numpy())
    allowed = ~evaluator.blocked if config.aids.action_masking else np.ones_like(evaluator.blocked)
    ranked = -np.sort(-np.where(allowed, q, -np.inf), axis=1)
    gaps = ranked[:, 0] - ranked[:, 1]
    return float(gaps[np.isfinite(gaps)].min())


#: (config, overrides, seeds): runs with fixed networks, in one batch per config; M1 explores by the action
#: space's sample, M2-best (masked) by ``rng.choice``, and M1 with ``on_collision: stay`` has long episodes.
FIXED = [("m1.yaml", {"budget.episodes": 60}, (3, 4)),
         ("m1.yaml", {"budget.episodes": 3, "env.kwargs.on_collision": "stay", "env.max_episode_steps": 150}, (5,)),
         ("m2-best.yaml", {"budget.episodes": 3, "env.kwargs.max_episode_steps": 100}, (3,))]


def test_runs_with_fixed_networks_are_the_sb3_runs_draw_for_draw(tmp_path: Path) -> None:
    """With the networks fixed, every decision comes from the run's random draws (epsilon's coin, the random
    move, the minibatch indices, all from one stream) and a fixed network: equal episodes mean the same draws in
    the same order, on any CPU, since no greedy choice is within rounding of a tie."""
    items = [(_fixed(load_config(EXPERIMENTS / name, over)).with_seed(s), tmp_path / f"batched-{k}-{s}")
             for k, (name, over, seeds) in enumerate(FIXED) for s in seeds]
    for config, _ in items:
        assert _greedy_margin(config) > 1e-5, config.seed  # float32 products round at about 1e-8 here
    ours = train_batched(items)
    for (config, run_dir), result in zip(items, ours, strict=True):
        theirs = train(config, out=run_dir.with_name("sb3-" + run_dir.name), progress=False)
        assert _same_episodes(result, theirs), config.seed
        assert result.summary["timesteps"] == theirs.summary["timesteps"] > 100


#: The runs compared in distribution: M2-best (episodes cut at 100 steps, a convergence window of 3, so that the
#: runs converge within the budget), whose runs on an AMD EPYC with AVX-512 part from the SB3 engine's at
#: episodes 5 to 10 (or not at all) within 10 episodes.
DISTRIBUTION = ("m2-best.yaml", {"budget.episodes": 10, "convergence.window": 3, "env.kwargs.max_episode_steps": 100},
                range(6))


def test_whole_runs_are_the_sb3_engines_in_distribution(tmp_path: Path) -> None:
    """The log-rank test does not tell the engines' convergence episodes apart, by three definitions (seeds
    fixed: one p-value per CPU, 1.0 where the runs are the same throughout). A batched engine that learned
    differently would be: with a learning rate 100 times too small, p = 0.0005 by ``first_greedy_success``."""
    name, over, seeds = DISTRIBUTION
    base = load_config(EXPERIMENTS / name, over)
    ours = train_batched([(base.with_seed(s), tmp_path / f"batched-{s}") for s in seeds])
    theirs = [train(base, seed=s, out=tmp_path / f"sb3-{s}", progress=False) for s in seeds]
    budget = base.budget.episodes
    for definition in ("first_success", "first_greedy_success", "greedy_window"):
        a = [r.summary["convergence"]["episodes"][definition] for r in ours]
        b = [r.summary["convergence"]["episodes"][definition] for r in theirs]
        test = logrank(a, budget, b, budget)
        assert test is not None and test.pvalue > 0.01, (definition, a, b)


@pytest.mark.parametrize(("config", "overrides", "seed"), [
    ("m1.yaml", {"budget.episodes": 60}, 3), ("m2-best.yaml", {"budget.episodes": 6}, 3),
    ("m1.yaml", {"budget.episodes": 4, "env.kwargs.on_collision": "stay", "env.max_episode_steps": 200}, 4)],
    ids=["m1", "m2-best", "m1-stay"])
def test_a_batch_of_one_on_sb3_kernels_is_the_sb3_run_bit_for_bit(tmp_path: Path, config: str,
                                                                  overrides: dict, seed: int) -> None:
    """With SB3's own kernels (``sb3_kernels``) a batch of one run computes what SB3 computes, call for call, so
    its run is the SB3 engine's run of its seed on any CPU, every episode (the batched products are that only
    where the CPU rounds them alike)."""
    base = load_config(EXPERIMENTS / config, overrides)
    (ours,) = train_batched([(base.with_seed(seed), tmp_path / "batched")], sb3_kernels=True)
    theirs = train(base, seed=seed, out=tmp_path / "sb3", progress=False)
    assert _same_episodes(ours, theirs)
    assert ours.summary["convergence"] == theirs.summary["convergence"]


def test_run_folder_is_the_sb3_engines_and_dqn_load_reads_the_trained_model(tmp_path: Path) -> None:
    config = load_config(EXPERIMENTS / "m1.yaml", {"budget.episodes": 40}).with_seed(5)
    (ours,) = train_batched([(config, tmp_path / "batched")], sb3_kernels=True)  # the same run on any CPU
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
        assert torch.equal(a, b)  # the same run's trained weights
    moved = max(float((a - c).abs().max().detach()) for a, c in zip(loaded.q_net.parameters(),
                                                                     initial.q_net.parameters(), strict=True))
    assert moved > 1e-3


def test_a_batched_sweep_says_in_one_line_which_cells_run_on_sb3_and_shares_the_runs(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from harness.sweep.spec import load_sweep
    from harness.sweep.worker_loop import plan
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


def test_batch_size_runs_on_the_sb3_engine_is_a_usage_error(tmp_path: Path) -> None:
    """``--batch-size-runs`` is the batched engine's: with the SB3 engine (the spec's, or ``--engine sb3``) it is
    one line and exit 2, before the sweep folder is made, not silently ignored."""
    import subprocess
    import sys

    from sweep_helpers import write_spec

    from harness.config.errors import ConfigError
    from harness.sweep import run_sweep

    spec = write_spec(tmp_path, "sized")
    out = tmp_path / "out"
    done = subprocess.run([sys.executable, "-m", "harness", "sweep", str(spec), "--out", str(out),
                           "--batch-size-runs", "2"], capture_output=True, text=True, timeout=120)
    assert done.returncode == 2
    assert done.stderr.splitlines() == ["error: --batch-size-runs: 2: applies to --engine batched only; this sweep "
                                        "runs on the sb3 engine."]
    with pytest.raises(ConfigError, match="applies to --engine batched only"):
        run_sweep(spec, out=out, engine="sb3", batch_runs=4)
    assert not out.exists()
