"""The learning aids of action masking, the masked TD target, potential-based shaping, random maps, and
the configs and sweeps that use them.

Every training run here is tiny (a few episodes, a short time limit) so that the file runs in seconds; the
measured ablation belongs to ``harness sweep`` and ``results/ablation.md``.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import gymnasium
import numpy as np
import pytest
import torch
from conftest import EXPERIMENTS, REPO
from stable_baselines3.common.logger import Logger

import envs  # noqa: F401 - registers the GridNav environments
from envs import GridNavEnv, MapError, load_map, random_map
from envs.planning import shortest_path
from envs.wrappers import PotentialShaping
from harness.config.errors import ConfigError
from harness.config.loader import apply_overrides, load_config, validate
from harness.config.schema import AidsConfig, ExperimentConfig
from harness.core.environment import make_env
from harness.core.greedy import GreedyEvaluator
from harness.core.schedules import EpisodeSchedule
from harness.learners.dqn import PaperDQN, build_model
from harness.learners.masking import action_masks
from harness.run.train import train
from harness.sweep.spec import load_sweep

SWEEPS = REPO / "sweeps"
GAMMA = 0.95
#: 5x5, one shortest path (12 steps, 4 turns) that twice moves away from G, and a dead-end column reached only
#: through G. Moving left on row 2 lowers the Manhattan potential, so shaping pulls the wrong way there.
DETOUR_MAP = "S..#.\n##.#.\n...#.\n.###.\n....G"
DETOUR_PATH = [(0, 0), (0, 1), (0, 2), (1, 2), (2, 2), (2, 1), (2, 0), (3, 0), (4, 0), (4, 1), (4, 2), (4, 3),
               (4, 4)]
#: 4x4 with one shortest path (6 steps) and four dead ends; tabular Q-learning learns it in a few episodes.
SMALL_MAP = "S.#.\n#...\n..#.\n##.G"
SMALL_PATH = [(0, 0), (0, 1), (1, 1), (1, 2), (1, 3), (2, 3), (3, 3)]


def states(env: GridNavEnv) -> list[tuple[tuple[int, int], int | None]]:
    """Every (cell, heading) the env can be in: free cells, times the 5 headings when it observes them."""
    headings = (None, 0, 1, 2, 3) if env.observe_heading else (None,)
    return [(cell, h) for cell in env.grid.free_cells() for h in headings]


def m2_dqn(overrides: dict[str, Any] | None = None) -> PaperDQN:
    """A PaperDQN from experiments/m2.yaml with ``overrides`` (dotted keys), untrained."""
    config = load_config(EXPERIMENTS / "m2.yaml", overrides)
    return build_model(config, make_env(config), EpisodeSchedule(config.exploration))


def set_output_bias(net: torch.nn.Module, bias: list[float]) -> None:
    """Make ``net`` output ``bias`` for every observation: last layer's weights 0, its bias ``bias``."""
    last = [m for m in net.modules() if isinstance(m, torch.nn.Linear)][-1]
    with torch.no_grad():
        last.weight.zero_()
        last.bias.copy_(torch.tensor(bias))


def tiny_run(overrides: dict[str, Any]) -> ExperimentConfig:
    """A short run: 5 episodes of at most 50 steps, a small replay buffer."""
    data = {"name": "aids", "budget": {"episodes": 5, "timesteps": 5000},
            "env": {"id": "GridNav-M2-v0", "kwargs": {"max_episode_steps": 50}},
            "dqn": {"buffer_size": 500, "learning_starts": 16, "batch_size": 8}}
    return validate(apply_overrides(data, overrides), "test")


# --- action masks -----------------------------------------------------------------------------------------


@pytest.mark.parametrize("observe_heading", [False, True])
@pytest.mark.parametrize("map_spec", ["m1", "m2", "random:13x13:0.25:4"])
def test_masks_from_observations_equal_env_action_masks_in_every_state(map_spec, observe_heading):
    env = GridNavEnv(map=map_spec, observe_heading=observe_heading)
    expected = []
    for cell, _ in states(env):
        env.position = cell
        expected.append(env.action_masks())
    observations = torch.as_tensor(np.stack([env.observation_at(cell, h) for cell, h in states(env)]))
    np.testing.assert_array_equal(action_masks(observations).numpy(), np.array(expected))


def test_action_masks_of_m1_start_allow_down_and_right_only():
    env = GridNavEnv(map="m1")
    env.reset()
    np.testing.assert_array_equal(env.action_masks(), [False, True, False, True])
    np.testing.assert_array_equal(action_masks(torch.as_tensor(env.observation_at((0, 0)))[None]).numpy(),
                                  [[False, True, False, True]])


def test_action_masks_of_the_goal_cell_see_the_agent_not_the_goal_code():
    env = GridNavEnv(map="m2")  # G at (10, 10), in the corner below a wall: only left is free
    env.position = env.grid.goal
    np.testing.assert_array_equal(env.action_masks(), [False, False, True, False])
    obs = torch.as_tensor(env.observation_at(env.grid.goal))[None]
    np.testing.assert_array_equal(action_masks(obs).numpy(), [[False, False, True, False]])


# --- masking never chooses a blocked move (DQN) -----------------------------------------------------------


@pytest.fixture(scope="module")
def masked_m2() -> tuple[PaperDQN, np.ndarray, np.ndarray]:
    """A masked PaperDQN on M2, the observations of every free cell, and their blocked moves."""
    model = m2_dqn({"aids.action_masking": True})
    evaluator = GreedyEvaluator(GridNavEnv(map="m2"))
    return model, evaluator.observations, evaluator.blocked


@pytest.mark.parametrize("preferred", [0, 1, 2, 3])
def test_masked_greedy_action_is_the_best_free_move(masked_m2, preferred):
    model, observations, blocked = masked_m2
    bias = [0.0, 1.0, 2.0, 3.0]
    bias[preferred] = 100.0  # the unmasked argmax is `preferred` everywhere, blocked or not
    set_output_bias(model.q_net, bias)
    actions, _ = model.predict(observations, deterministic=True)
    assert not blocked[np.arange(len(actions)), actions].any()
    free = ~blocked[:, preferred]
    assert (actions[free] == preferred).all()
    # Where `preferred` is blocked, the next-best free move by the bias order.
    order = np.argsort(bias)[::-1]
    for i in np.flatnonzero(~free):
        assert actions[i] == next(a for a in order if not blocked[i, a])
    assert (~free).sum() > 0  # the test means something: `preferred` is blocked somewhere on M2


def test_unmasked_greedy_action_does_choose_blocked_moves(masked_m2):
    _, observations, blocked = masked_m2
    model = m2_dqn()
    set_output_bias(model.q_net, [100.0, 0.0, 0.0, 0.0])
    actions, _ = model.predict(observations, deterministic=True)
    assert (actions == 0).all()
    assert blocked[:, 0].sum() == 21  # 21 of M2's 48 free cells have an obstacle or the border above


def test_masked_single_observation_predict_returns_one_free_action(masked_m2):
    model, observations, _ = masked_m2
    set_output_bias(model.q_net, [100.0, 0.0, 0.0, 50.0])
    action, state = model.predict(observations[0], deterministic=True)  # S (0, 0): up and left blocked
    assert np.ndim(action) == 0 and int(action) == 3 and state is None


def test_masked_exploration_samples_every_free_move_and_no_blocked_one(masked_m2):
    model, observations, blocked = masked_m2
    model.exploration_rate = 1.0
    np.random.seed(0)
    taken = np.zeros_like(blocked)
    for _ in range(60):
        actions, _ = model.predict(observations, deterministic=False)
        taken[np.arange(len(actions)), actions] = True
    assert not (taken & blocked).any()
    np.testing.assert_array_equal(taken, ~blocked)  # 60 draws from at most 4 moves: each free one seen


def test_masked_sample_action_before_learning_starts_explores_free_moves_only(masked_m2):
    model, observations, blocked = masked_m2
    model.exploration_rate = 0.0  # only the learning_starts warm-up explores
    model.num_timesteps = 0
    np.random.seed(1)
    taken = np.zeros_like(blocked)
    for _ in range(40):
        for i, obs in enumerate(observations):
            model._last_obs = obs[None]
            action, buffer_action = model._sample_action(learning_starts=100)
            assert action.shape == (1,) and buffer_action[0] == action[0]
            taken[i, action[0]] = True
    assert not (taken & blocked).any()
    np.testing.assert_array_equal(taken, ~blocked)


def test_masked_sample_action_after_learning_starts_is_the_masked_greedy_move(masked_m2):
    model, observations, _ = masked_m2
    set_output_bias(model.q_net, [100.0, 0.0, 80.0, 50.0])
    model.exploration_rate = 0.0
    model.num_timesteps = 1000
    model._last_obs = observations[:1]  # S (0, 0): up and left blocked; right preferred over down
    action, _ = model._sample_action(learning_starts=100)
    assert action.tolist() == [3]


@pytest.fixture(scope="module")
def masked_and_unmasked_runs(tmp_path_factory) -> dict[bool, Any]:
    out = tmp_path_factory.mktemp("masking")
    return {masked: train(tiny_run({"aids.action_masking": masked}), out=out / str(masked), progress=False)
            for masked in (False, True)}


def test_training_with_masking_never_collides(masked_and_unmasked_runs):
    episodes = masked_and_unmasked_runs[True].episodes
    assert len(episodes) == 5
    assert not episodes["collision"].any()
    assert ((episodes["steps"] == 50) | episodes["success"]).all()  # no wall ends an episode: the time limit or G
    assert (episodes["greedy_outcome"] != "collision").all()  # the greedy rollout ignores blocked moves too


def test_training_without_masking_collides(masked_and_unmasked_runs):
    episodes = masked_and_unmasked_runs[False].episodes
    assert episodes["collision"].sum() >= 3
    assert (episodes.loc[episodes["collision"], "reward"] == -1.0).all()


# --- mask_target: the TD target's max over free moves only ------------------------------------------------


@pytest.mark.parametrize(("mask_target", "next_max"), [(False, 100.0), (True, 3.0)])
def test_td_target_max_ignores_blocked_moves_with_mask_target(mask_target, next_max):
    """One transition S (0, 0) -right-> (0, 1), reward 0, not done. At (0, 1) on M2 up (border) and down (an
    obstacle) are blocked; the target network says Q = [100, 50, 2, 3] everywhere, so the target is
    0.95 * 100 = 95 unmasked and 0.95 * max(Q_left, Q_right) = 0.95 * 3 = 2.85 masked."""
    model = m2_dqn({"aids.action_masking": True, "aids.mask_target": mask_target, "dqn.batch_size": 4})
    env = GridNavEnv(map="m2")
    env.position = (0, 1)
    np.testing.assert_array_equal(env.action_masks(), [False, False, True, True])
    model.replay_buffer.add(env.observation_at((0, 0))[None], env.observation_at((0, 1))[None],
                            np.array([[3]]), np.array([0.0]), np.array([False]), [{}])
    set_output_bias(model.q_net_target, [100.0, 50.0, 2.0, 3.0])
    set_output_bias(model.q_net, [0.0, 0.0, 0.0, 1.0])  # Q(S, right) = 1
    model.set_logger(Logger(folder=None, output_formats=[]))
    model.train(gradient_steps=1, batch_size=4)
    target = 0.0 + GAMMA * next_max
    assert model.logger.name_to_value["train/loss"] == pytest.approx((1.0 - target) ** 2, rel=1e-6)


def test_td_target_of_a_terminal_transition_is_its_reward_with_or_without_mask_target():
    losses = []
    for mask_target in (False, True):
        model = m2_dqn({"aids.action_masking": True, "aids.mask_target": mask_target, "dqn.batch_size": 2})
        env = GridNavEnv(map="m2")
        model.replay_buffer.add(env.observation_at((10, 9))[None], env.observation_at((10, 10))[None],
                                np.array([[3]]), np.array([1.0]), np.array([True]), [{}])
        set_output_bias(model.q_net_target, [100.0, 50.0, 2.0, 3.0])
        set_output_bias(model.q_net, [0.0, 0.0, 0.0, 0.5])
        model.set_logger(Logger(folder=None, output_formats=[]))
        model.train(gradient_steps=1, batch_size=2)
        losses.append(model.logger.name_to_value["train/loss"])
    assert losses == pytest.approx([0.25, 0.25])  # (0.5 - 1)^2: no bootstrap from G


# --- tabular Q-learning with masking ----------------------------------------------------------------------


def qlearning_run(tmp_path: Path, overrides: dict[str, Any]) -> Any:
    config = validate(apply_overrides(
        {"name": "q", "algo": "qlearning", "env": {"id": "GridNav-M1-v0", "kwargs": {"max_episode_steps": 100}},
         "budget": {"episodes": 20, "timesteps": 100_000}, "qlearning": {"initial_q": 0.5}}, overrides), "test")
    return train(config, out=tmp_path, progress=False)


def test_tabular_qlearning_with_masking_never_collides_nor_updates_blocked_moves(tmp_path):
    result = qlearning_run(tmp_path, {"aids.action_masking": True})
    episodes = result.episodes
    assert len(episodes) == 20
    assert not episodes["collision"].any()
    assert (episodes["greedy_outcome"] != "collision").all()
    table = np.load(tmp_path / "qtable.npy")
    blocked = GreedyEvaluator(GridNavEnv(map="m1")).blocked
    assert (table[blocked] == 0.5).all()  # never taken, so still initial_q
    assert (table[~blocked] != 0.5).any()


def test_tabular_qlearning_without_masking_collides_and_its_greedy_walks_into_walls(tmp_path):
    episodes = qlearning_run(tmp_path, {"aids.action_masking": False, "qlearning.tie_break": "first"}).episodes
    assert episodes["collision"].sum() >= 10
    # All Q equal at first: the first tied move is "up", off the grid from S.
    assert episodes.loc[0, "greedy_outcome"] == "collision" and episodes.loc[0, "greedy_steps"] == 1


@pytest.mark.parametrize(("mask_target", "q_s_right", "q_1_right"), [(False, 4.75, 4.75), (True, 0.9025, 0.95)])
def test_tabular_target_max_ignores_blocked_moves_with_mask_target(tmp_path, mask_target, q_s_right, q_1_right):
    """On S..G with alpha 1 and initial_q 5, masked moves (up, down everywhere) are never updated and stay 5. The
    unmasked target's max sees them: 0 + 0.95 * 5 = 4.75 for every move that does not reach G. The masked target
    sees only the free moves and gives the true values 0.95**2 and 0.95."""
    config = validate({"name": "q", "algo": "qlearning", "env": {"id": "GridNav-v0", "kwargs": {"map": "S..G"}},
                       "aids": {"action_masking": True, "mask_target": mask_target},
                       "qlearning": {"alpha": 1.0, "initial_q": 5.0},
                       "budget": {"episodes": 150, "timesteps": 100_000}}, "test")
    train(config, out=tmp_path, progress=False)
    table = np.load(tmp_path / "qtable.npy")  # rows: (0, 0), (0, 1), (0, 2), (0, 3); columns up, down, left, right
    assert (table[:, :2] == 5.0).all() and table[0, 2] == 5.0
    assert table[2, 3] == 1.0  # into G: the reward, no bootstrap
    assert table[0, 3] == pytest.approx(q_s_right) and table[1, 3] == pytest.approx(q_1_right)


# --- potential-based shaping ------------------------------------------------------------------------------


def test_shaping_adds_gamma_phi_next_minus_phi_on_m1_steps():
    """M1 is 9x9 with G at (8, 8): phi(cell) = -manhattan(cell, G) / 16, phi(S) = -1."""
    env = PotentialShaping(GridNavEnv(map="m1"), gamma=GAMMA)
    env.reset()
    _, reward, terminated, _, info = env.step(3)  # right, towards G: 0.95 * (-15/16) + 1
    assert (reward, terminated, info["paper_reward"]) == (pytest.approx(0.109375), False, 0.0)
    _, reward, _, _, info = env.step(2)  # left, away from G: 0.95 * (-1) + 15/16
    assert (reward, info["paper_reward"]) == (pytest.approx(-0.0125), 0.0)
    _, reward, terminated, _, info = env.step(0)  # up off the grid: -1, terminal so phi' = 0: -1 + 0 + 1
    assert (reward, terminated, info["collision"], info["paper_reward"]) == (pytest.approx(0.0), True, True, -1.0)
    env.reset()
    for action in [3] * 4 + [1] * 8 + [3] * 3:  # down the middle street to (8, 7)
        _, reward, terminated, _, _ = env.step(action)
        assert not terminated
    _, reward, terminated, _, info = env.step(3)  # into G: +1, terminal: 1 + 0 + 1/16
    assert (reward, terminated, info["is_success"], info["paper_reward"]) == (pytest.approx(1.0625), True, True, 1.0)


def test_shaping_scale_multiplies_the_potential_and_phi_is_zero_at_the_goal():
    env = PotentialShaping(GridNavEnv(map="m1"), gamma=0.5, scale=4.0)
    assert env.potential((0, 0)) == -4.0 and env.potential((8, 8)) == 0.0 and env.potential((4, 4)) == -2.0
    env.reset()
    _, reward, _, _, _ = env.step(1)  # down to (1, 0): 0.5 * (-4 * 15/16) + 4
    assert reward == pytest.approx(2.125)


def test_shaping_with_collisions_that_stay_is_not_terminal_and_keeps_phi():
    env = PotentialShaping(GridNavEnv(map="m1", on_collision="stay"), gamma=GAMMA)
    env.reset()
    _, reward, terminated, _, info = env.step(0)  # bump, stay at S: -1 + 0.95 * (-1) + 1
    assert (reward, terminated, info["paper_reward"]) == (pytest.approx(-0.95), False, -1.0)


@pytest.mark.parametrize("algo", ["dqn", "qlearning"])
def test_episode_reward_is_the_paper_reward_when_shaping(tmp_path, algo):
    config = validate({"name": "shaped", "algo": algo, "aids": {"shaping": True},
                       "env": {"id": "GridNav-M1-v0", "kwargs": {"max_episode_steps": 60}},
                       "budget": {"episodes": 8, "timesteps": 5000},
                       "dqn": {"buffer_size": 500, "learning_starts": 16, "batch_size": 8}}, "test")
    assert isinstance(make_env(config), PotentialShaping)
    episodes = train(config, out=tmp_path, progress=False).episodes
    expected = np.where(episodes["collision"], -1.0, np.where(episodes["success"], 1.0, 0.0))
    np.testing.assert_array_equal(episodes["reward"].to_numpy(), expected)
    assert episodes["collision"].any()  # shaped, a collision at S would sum to 0.0, not -1.0


def transitions(env: GridNavEnv) -> dict[tuple[tuple[int, int], int], tuple[float, tuple[int, int], bool]]:
    """(cell, action) -> (reward, next cell, terminated) for every non-goal free cell, as the env steps."""
    table = {}
    for cell in env.grid.free_cells():
        if cell == env.grid.goal:
            continue
        for action in range(4):
            env.reset()
            env.position = cell
            _, reward, terminated, _, info = env.step(action)
            table[cell, action] = (float(reward), info["position"], terminated)
    return table


def optimal_q(env: GridNavEnv, potential: Any = None, gamma: float = GAMMA) -> np.ndarray:
    """Optimal Q by value iteration over (free cells in `GreedyEvaluator` order) x actions, rewards plus
    F = gamma * phi(s') - phi(s) (phi' = 0 after a terminal step) when ``potential`` is given."""
    cells = env.grid.free_cells()
    index = {cell: i for i, cell in enumerate(cells)}
    step = transitions(env)
    q = np.zeros((len(cells), 4))
    for _ in range(1000):
        new = np.zeros_like(q)
        for (cell, action), (reward, nxt, terminated) in step.items():
            if potential is not None:
                reward += (0.0 if terminated else gamma * potential(nxt)) - potential(cell)
            new[index[cell], action] = reward + (0.0 if terminated else gamma * q[index[nxt]].max())
        if np.abs(new - q).max() < 1e-13:
            return new
        q = new
    raise AssertionError("value iteration did not converge")


def test_shaping_leaves_the_optimal_greedy_path_unchanged_on_a_small_map():
    env = GridNavEnv(map=DETOUR_MAP)
    shaping = PotentialShaping(env, gamma=GAMMA)
    plain, shaped = optimal_q(env), optimal_q(env, shaping.potential)
    evaluator = GreedyEvaluator(env)
    goal = evaluator.cells.index(env.grid.goal)
    # Ng et al. 1999: Q_shaped(s, a) = Q(s, a) - phi(s) exactly, so every argmax is the same.
    phi = np.array([shaping.potential(cell) for cell in evaluator.cells])
    non_goal = np.arange(len(evaluator.cells)) != goal
    np.testing.assert_allclose(shaped[non_goal], (plain - phi[:, None])[non_goal], atol=1e-12)
    np.testing.assert_array_equal(plain[non_goal].argmax(axis=1), shaped[non_goal].argmax(axis=1))
    assert plain[evaluator.cells.index((0, 0))].max() == pytest.approx(GAMMA**11)  # +1 after 12 steps
    for q in (plain, shaped):
        path = evaluator.rollout(q.argmax(axis=1))
        assert (path.path, path.outcome, path.steps, path.turns) == (DETOUR_PATH, "goal", 12, 4)
    assert shortest_path(DETOUR_MAP) == DETOUR_PATH


def test_tabular_qlearning_with_and_without_shaping_learns_the_same_shortest_path(tmp_path):
    paths = {}
    for shaping in (False, True):
        # Masking on in both, so that unshaped exploration survives long enough to find G at all.
        config = validate({"name": "q", "algo": "qlearning", "seed": 0,
                           "env": {"id": "GridNav-v0", "kwargs": {"map": SMALL_MAP, "max_episode_steps": 100}},
                           "aids": {"action_masking": True, "shaping": shaping},
                           "budget": {"episodes": 300, "timesteps": 100_000}}, "test")
        summary = train(config, out=tmp_path / str(shaping), progress=False).summary
        assert summary["convergence_episode"] is not None
        paths[shaping] = [tuple(c) for c in summary["final_greedy"]["path"]]
    assert paths[False] == paths[True] == SMALL_PATH == shortest_path(SMALL_MAP)


# --- random maps ------------------------------------------------------------------------------------------


def test_random_map_spec_loads_the_same_map_as_random_map():
    loaded, made = load_map("random:21x21:0.25:3"), random_map(21, 21, 0.25, 3)
    np.testing.assert_array_equal(loaded.obstacles, made.obstacles)
    assert (loaded.start, loaded.goal, loaded.shape) == (made.start, made.goal, (21, 21)) == ((0, 0), (20, 20),
                                                                                             (21, 21))
    assert not np.array_equal(loaded.obstacles, load_map("random:21x21:0.25:4").obstacles)


@pytest.mark.parametrize("spec", ["random:21x21:0.25", "random:21x21:0.25:3:1", "random:21:0.25:3",
                                  "random:axb:0.25:3", "random:21x21:-0.1:3", "random:1x21:0.25:3",
                                  "random:9x9:1.5:0", "random:9x9:1:0"])
def test_bad_random_map_specs_raise_map_error_naming_the_spec(spec):
    with pytest.raises(MapError, match=re.escape(spec)):
        load_map(spec)


def test_random_map_spec_is_accepted_as_env_kwargs_map(tmp_path):
    path = tmp_path / "random.yaml"
    path.write_text("name: r\nenv: {id: GridNav-v0, kwargs: {map: 'random:9x9:0.25:2'}}\n", encoding="utf-8")
    config = load_config(path)
    assert config.env.kwargs["map"] == "random:9x9:0.25:2"  # not taken for a file path
    env = make_env(config)
    np.testing.assert_array_equal(env.unwrapped.grid.obstacles, random_map(9, 9, 0.25, 2).obstacles)
    assert env.observation_space.shape == (9, 9)


def test_bad_random_map_spec_in_a_config_is_a_config_error_on_env_kwargs_map():
    config = validate({"name": "r", "env": {"id": "GridNav-v0", "kwargs": {"map": "random:9x9:2:0"}}}, "bad.yaml")
    with pytest.raises(ConfigError) as caught:
        make_env(config, "bad.yaml")
    assert (caught.value.source, caught.value.key) == ("bad.yaml", "env.kwargs.map")
    assert "random:9x9:2:0" in caught.value.problem


# --- the shipped configs and sweeps -----------------------------------------------------------------------

M1_BEST_ENV = {"on_collision": "terminate", "max_episode_steps": 200, "turn_penalty": 0.05, "observe_heading": True}
M2_BEST_ENV = {"on_collision": "terminate", "max_episode_steps": 200}
TUNED_DQN = {"learning_rate": 0.001, "target_update_interval": 1, "tau": 0.02, "max_grad_norm": None,
             "loss": "mse", "gamma": 0.95, "buffer_size": 20000, "batch_size": 32}


@pytest.mark.parametrize(("name", "env_id", "env_kwargs"), [("m1-best", "GridNav-M1-v0", M1_BEST_ENV),
                                                             ("m2-best", "GridNav-M2-v0", M2_BEST_ENV)])
def test_best_configs_validate_and_enable_the_aids_they_document(name, env_id, env_kwargs):
    config = load_config(EXPERIMENTS / f"{name}.yaml")
    assert config.name == name and config.algo == "dqn" and config.env.id == env_id
    assert config.aids == AidsConfig(action_masking=True, mask_target=True, shaping=True, shaping_scale=1.0)
    assert {**config.env.kwargs, "max_episode_steps": config.env.max_episode_steps} == env_kwargs  # one time limit
    assert config.dqn.model_dump(include=set(TUNED_DQN)) == TUNED_DQN
    assert config.policy.net_arch == [128, 128] and config.exploration.initial == 0.9
    env = make_env(config)
    assert isinstance(env, PotentialShaping) and env.gamma == 0.95
    assert env.unwrapped.observe_heading == env_kwargs.get("observe_heading", False)


@pytest.mark.parametrize(("sweep", "paper", "best", "cells"), [("ablation-m1", "m1", "m1-best", 9),
                                                                ("ablation-m2", "m2", "m2-best", 8)])
def test_ablation_sweeps_go_from_the_literal_setting_to_the_best_config(sweep, paper, best, cells):
    loaded = load_sweep(SWEEPS / f"{sweep}.yaml")
    assert len(loaded.cells) == cells and loaded.spec.seeds == 10
    literal, last = loaded.cells[0].config, loaded.cells[-1].config
    assert literal.aids == AidsConfig()
    assert literal.dqn == load_config(EXPERIMENTS / f"{paper}.yaml").dqn
    assert literal.dqn.learning_rate == 0.01 and literal.dqn.target_update_interval == 200
    assert literal.env.kwargs.get("turn_penalty", 0.0) == 0.0 and not literal.env.kwargs.get("observe_heading")
    best_config = load_config(EXPERIMENTS / f"{best}.yaml")
    assert last.aids == best_config.aids
    assert last.dqn == best_config.dqn
    assert last.env.kwargs == best_config.env.kwargs
    # One budget for every row, stopping at convergence.
    assert {(c.config.budget.episodes, c.config.budget.timesteps, c.config.early_stop) for c in loaded.cells} == {
        (200, 20000, True)}


def test_ablation_rows_each_aid_alone():
    cells = load_sweep(SWEEPS / "ablation-m2.yaml").cells
    aids = [(c.config.aids.action_masking, c.config.aids.shaping, c.config.dqn.learning_rate) for c in cells]
    assert aids == [(False, False, 0.01), (True, False, 0.01), (False, True, 0.01), (False, False, 0.001),
                    (True, True, 0.01), (True, False, 0.001), (False, True, 0.001), (True, True, 0.001)]


def test_robust_sweep_has_ten_random_maps_of_each_size_on_the_m2_best_config():
    loaded = load_sweep(SWEEPS / "robust.yaml")
    assert len(loaded.cells) == 40 and loaded.spec.seeds == 1
    maps = [c.config.env.kwargs["map"] for c in loaded.cells]
    sizes = [int(re.match(r"random:(\d+)x\1:0.25:\d$", m)[1]) for m in maps]
    assert sorted(set(sizes)) == [9, 13, 17, 21] and all(sizes.count(s) == 10 for s in (9, 13, 17, 21))
    assert len(set(maps)) == 40
    best = load_config(EXPERIMENTS / "m2-best.yaml")
    for cell in loaded.cells:
        assert cell.config.env.id == "GridNav-v0" and cell.config.aids == best.aids and cell.config.dqn == best.dqn
        assert cell.config.budget.episodes == 300 and cell.config.early_stop
    assert gymnasium.make("GridNav-v0", map=maps[-1]).unwrapped.grid.shape == (21, 21)


# --- one quick convergence check --------------------------------------------------------------------------


def test_m2_best_converges_within_60_episodes_on_the_fewest_turn_shortest_path(tmp_path):
    result = train(EXPERIMENTS / "m2-best.yaml", seed=0, overrides={"budget.episodes": 60}, out=tmp_path,
                   progress=False)
    summary = result.summary
    assert summary["convergence_episode"] is not None and summary["convergence_episode"] <= 40
    assert not result.episodes["collision"].any()
    greedy = summary["final_greedy"]
    assert (greedy["success"], greedy["path_length"], greedy["turns"]) == (True, 20, 6)
    assert summary["optimal"] == {"path_length": 20, "turns": 6}
