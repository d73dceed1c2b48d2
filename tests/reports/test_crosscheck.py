"""The learners against their independent references (tests/reference/): one update each, and tie-breaking.

The references import nothing from ``harness``; these tests hold each harness learner's update step against the
reference's on the same inputs, and both against the paper's Eq. 1 / Algorithm 1 on hand-made values.
"""

from __future__ import annotations

import importlib.util
import subprocess
import sys
from pathlib import Path
from types import ModuleType

import numpy as np
import pandas as pd
import pytest
import scipy.stats
import torch
from conftest import REPO
from stable_baselines3.common.logger import Logger
from stable_baselines3.common.type_aliases import ReplayBufferSamples

from harness.config.loader import read_yaml, validate
from harness.config.schema import ConvergenceConfig
from harness.core.environment import make_env
from harness.core.recorder import argmax_actions
from harness.core.schedules import EpisodeSchedule, epsilon_after
from harness.learners.dqn import build_model
from harness.learners.qlearning import eq1, greedy_move, td_target
from harness.reports.crosscheck import Check, Pair, Runs, compare, report, run_reference
from harness.run.train import train

REFERENCE = REPO / "tests" / "reference"


def reference(name: str) -> ModuleType:
    """tests/reference/<name>.py as a module (the folder is scripts, not a package)."""
    spec = importlib.util.spec_from_file_location(f"reference_{name}", REFERENCE / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up by name
    spec.loader.exec_module(module)
    return module


ref_q = reference("qlearning")
ref_dqn = reference("dqn")


def test_reference_files_import_nothing_from_harness():
    for path in REFERENCE.glob("*.py"):
        lines = path.read_text(encoding="utf-8").splitlines()
        assert not [line for line in lines if line.startswith(("import harness", "from harness"))], path


# --- Q-learning: Eq. 1 -------------------------------------------------------------------------------------


@pytest.mark.parametrize(("q_old", "reward", "next_max", "terminal", "expected"), [
    (0.5, 0.0, 2.0, False, 0.9 * 0.5 + 0.1 * (0.0 + 0.95 * 2.0)),  # 0.64
    (0.5, 1.0, 2.0, True, 0.9 * 0.5 + 0.1 * 1.0),  # the goal: no future, 0.55
    (0.0, -1.0, 3.0, True, -0.1),  # a collision ends the episode: no bootstrap
])
def test_one_qlearning_update_of_harness_and_reference_is_eq1(q_old, reward, next_max, terminal, expected):
    harness_q = eq1(q_old, td_target(reward, next_max, terminal, 0.95), 0.1)
    reference_q = ref_q.q_update(q_old, reward, next_max, terminal, alpha=0.1, gamma=0.95)
    assert harness_q == pytest.approx(expected, abs=1e-12)
    assert reference_q == pytest.approx(expected, abs=1e-12)


# --- DQN: one gradient step of Algorithm 1 -----------------------------------------------------------------


def test_one_dqn_gradient_step_of_paper_dqn_and_reference_agree():
    """From the same online and target weights, on the same minibatch (terminal and non-terminal transitions),
    one step of `PaperDQN.train` and the reference's `td_step` leave the same online weights, to 1e-6."""
    config = validate({"name": "step", "env": {"id": "GridNav-M1-v0"}}, "test")  # Table 2: lr 0.01, gamma 0.95
    env = make_env(config)
    model = build_model(config, env, EpisodeSchedule(config.exploration))
    torch.manual_seed(3)
    online, target = ref_dqn.QNetwork(81), ref_dqn.QNetwork(81)  # two different networks
    with torch.no_grad():  # SB3's QNetwork: Flatten, then the same three Linear layers in the same order
        for ours, theirs in ((model.q_net, online), (model.q_net_target, target)):
            for mine, its in zip(ours.parameters(), theirs.parameters(), strict=True):
                mine.copy_(its)
    start = [p.detach().clone() for p in online.parameters()]
    rng = np.random.default_rng(0)
    obs = torch.as_tensor(rng.choice([0.0, -1.0, 0.5, 1.0], size=(32, 9, 9)).astype(np.float32))
    next_obs = torch.as_tensor(rng.choice([0.0, -1.0, 0.5, 1.0], size=(32, 9, 9)).astype(np.float32))
    actions = torch.as_tensor(rng.integers(0, 4, 32))
    rewards = torch.as_tensor(rng.choice([-1.0, 0.0, 1.0], 32).astype(np.float32))
    terminal = torch.as_tensor((rewards != 0).numpy().astype(np.float32))
    samples = ReplayBufferSamples(obs, actions[:, None], next_obs, terminal[:, None], rewards[:, None])
    model.replay_buffer.sample = lambda *_args, **_kwargs: samples
    model.set_logger(Logger(folder=None, output_formats=[]))
    model.train(gradient_steps=1, batch_size=32)
    optimizer = torch.optim.Adam(online.parameters(), lr=config.dqn.learning_rate)
    ref_dqn.td_step(online, target, optimizer, (obs, actions, rewards, next_obs, terminal), config.dqn.gamma)
    for got, want, was in zip(model.q_net.parameters(), online.parameters(), start, strict=True):
        assert torch.allclose(got, want, atol=1e-6, rtol=0), float((got - want).abs().max())
        assert (want - was).abs().max() > 1e-4  # the step moved every tensor: the check is not of a no-op


# --- tie-breaking --------------------------------------------------------------------------------------------


def test_random_tie_break_picks_every_tied_move_about_equally_often():
    """Moves 0, 2 and 3 tie at the maximum, 1 is lower: over 6000 draws each tied move comes up about 2000 times
    (chi-square goodness of fit), and move 1 never."""
    rng = np.random.default_rng(0)
    values, moves = np.array([1.0, 0.5, 1.0, 1.0]), np.arange(4)
    picks = np.bincount([greedy_move(values, moves, rng) for _ in range(6000)], minlength=4)
    assert picks[1] == 0
    assert scipy.stats.chisquare(picks[[0, 2, 3]]).pvalue > 0.001
    table = np.tile(values, (6000, 1))  # the greedy evaluation's batched choice, one row per state
    evaluated = np.bincount(argmax_actions(table, tie_keys=rng.random(table.shape)), minlength=4)
    assert evaluated[1] == 0 and scipy.stats.chisquare(evaluated[[0, 2, 3]]).pvalue > 0.001


def test_first_tie_break_picks_the_first_tied_move():
    values = np.array([0.5, 1.0, 1.0, 1.0])
    assert greedy_move(values, np.arange(4), None) == 1
    assert greedy_move(values, np.array([2, 3]), None) == 2  # masking: the first of the allowed moves
    assert argmax_actions(np.tile(values, (5, 1))).tolist() == [1] * 5


def test_masked_random_tie_break_only_draws_among_allowed_moves():
    rng = np.random.default_rng(1)
    picks = {greedy_move(np.zeros(4), np.array([1, 3]), rng) for _ in range(200)}
    assert picks == {1, 3}


@pytest.mark.parametrize(("tie_break", "reaches_goal"), [("random", True), ("first", False)])
def test_m1_qlearning_reaches_the_goal_only_when_ties_break_at_random(tmp_path, tie_break, reaches_goal):
    """experiments/m1-qlearning.yaml (initial_q 0: every unvisited state is a tie). With ``first``, ties go to
    "up", off the grid from S, and the robot repeats the same moves: in 600 episodes it never reaches G."""
    config = validate({"name": "q", "algo": "qlearning", "env": {"id": "GridNav-M1-v0"},
                       "qlearning": {"tie_break": tie_break}, "budget": {"episodes": 600, "timesteps": 200_000},
                       "exploration": {"initial": 0.9, "final": 0.01, "decay": 0.99}}, "test")
    episodes = train(config, out=tmp_path / "run", progress=False).episodes
    assert bool(episodes["greedy_success"].any()) is reaches_goal
    assert bool(episodes["success"].any()) is reaches_goal


# --- the cross-check report ---------------------------------------------------------------------------------


def test_crosscheck_report_from_a_real_sweep_and_reference_runs(tmp_path):
    """The harness's M1 Q-learning (a real 3-seed sweep of 450 episodes) beside the reference on the same seeds:
    they consume their generators alike, so the training episodes are identical and every definition agrees."""
    repo = REFERENCE.parents[1]
    done = subprocess.run([sys.executable, "-m", "harness", "sweep", str(repo / "sweeps/crosscheck-m1-qlearning.yaml"),
                           "--seeds", "3", "--set", "budget.episodes=450", "--workers", "2",
                           "--out", str(tmp_path / "harness")], capture_output=True, text=True, timeout=240)
    assert done.returncode == 0, done.stderr
    run_reference(REFERENCE / "qlearning.py", "GridNav-M1-v0", 3, tmp_path / "reference", workers=2, episodes=450)
    figure = tmp_path / "figures" / "crosscheck.png"
    text = report([Pair("m1-qlearning", tmp_path / "harness", tmp_path / "reference")], tmp_path / "crosscheck.md",
                  figure, "test")
    row = next(line for line in text.splitlines() if line.startswith("| **greedy_window**"))
    assert row.endswith("| **agree** |")
    assert "(the same steps, successes and collisions in every episode): 3/3." in text
    assert "| differ |" not in text
    assert figure.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert (tmp_path / "crosscheck.md").read_text(encoding="utf-8") == text


def test_crosscheck_compare_says_differ_for_runs_that_converge_apart():
    def runs(first_goal: int, seeds: int) -> Runs:
        frames = {}
        for seed in range(seeds):
            greedy = [episode >= first_goal + seed for episode in range(1, 201)]
            frames[seed] = pd.DataFrame({"steps": [10] * 200, "success": greedy, "greedy_success": greedy})
        return Runs("x", frames, 200, None, None, 0.0, None)

    params = ConvergenceConfig(definition="greedy_window", window=20)
    pair = Pair("x", Path("h"), Path("r"))
    apart = compare(Check.of(pair, runs(20, 10), runs(120, 10), params)).set_index("definition")
    assert apart.loc["greedy_window", "verdict"] == "differ" and apart.loc["greedy_window", "logrank_p"] < 1e-3
    same = compare(Check.of(pair, runs(20, 10), runs(20, 10), params)).set_index("definition")
    assert same.loc["greedy_window", "verdict"] == "agree" and same.loc["greedy_window", "logrank_p"] == 1.0
    assert same.loc["greedy_window", "harness_km_median_episode"] == 24  # seeds converge at 20 .. 29


def test_the_exploration_schedules_of_harness_and_references_agree_episode_by_episode():
    """experiments/m1.yaml's epsilon after e finished episodes, max(0.01, 0.9 x 0.99^e), in the harness's
    schedule and in both references."""
    config = validate(read_yaml(REPO / "experiments" / "m1.yaml"), "m1.yaml")
    for e in range(0, 1001, 7):
        harness_epsilon = epsilon_after(config.exploration, e)
        assert harness_epsilon == pytest.approx(ref_dqn.epsilon_at(ref_dqn.Args(), e), abs=1e-15)
        assert harness_epsilon == pytest.approx(ref_q.epsilon_at(ref_q.Args(), e), abs=1e-15)
    assert epsilon_after(config.exploration, 1000) == 0.01
