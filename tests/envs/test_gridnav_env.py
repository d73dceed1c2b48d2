"""The GridNav environment: registration, dynamics, rewards, termination, rendering and checkers."""

from __future__ import annotations

import copy
import pickle
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

import envs
from envs import GridNavEnv, MapError, builtin_map_path, load_map, random_map
from envs.gridmap import MOVES
from envs.gridnav import AGENT, FREE, GOAL, NO_HEADING, OBSTACLE
from envs.planning import count_turns, fewest_turn_shortest_path, path_actions

ENV_IDS = ("GridNav-M1-v0", "GridNav-M2-v0")
UP, DOWN, LEFT, RIGHT = 0, 1, 2, 3
OPEN_5X5_CENTRE = ".....\n.....\n..S..\n.....\n....G\n"
L_MAP = "S..\n..G\n"  # right, down, right reaches G with two turns


def expected_observation(grid, agent):
    obs = np.full(grid.shape, FREE, dtype=np.float32)
    obs[grid.obstacles] = OBSTACLE
    obs[grid.goal] = GOAL
    obs[agent] = AGENT
    return obs


def rollout(env, actions, seed=0):
    """(obs, reward, terminated, truncated, info) of every step, resetting after each episode end."""
    obs, info = env.reset(seed=seed)
    out = [(obs, 0.0, False, False, info)]
    for action in actions:
        obs, reward, terminated, truncated, info = env.step(action)
        out.append((obs, reward, terminated, truncated, info))
        if terminated or truncated:
            obs, info = env.reset()
            out.append((obs, 0.0, False, False, info))
    return out


def assert_same_rollouts(first, second):
    assert len(first) == len(second)
    for (obs_a, *rest_a), (obs_b, *rest_b) in zip(first, second, strict=True):
        np.testing.assert_array_equal(obs_a, obs_b)
        assert rest_a == rest_b


# --- registration -----------------------------------------------------------------------------------


@pytest.mark.parametrize(("env_id", "name"), [("GridNav-M1-v0", "m1"), ("GridNav-M2-v0", "m2")])
def test_import_registers_builtin_map_envs(env_id, name):
    assert env_id in gym.registry
    env = gym.make(env_id)
    assert isinstance(env.unwrapped, GridNavEnv)
    assert env.unwrapped.grid.source == str(builtin_map_path(name))
    assert env.spec.max_episode_steps == envs.MAX_EPISODE_STEPS == 1000


def test_gridnav_v0_takes_a_map_path(tmp_path):
    path = tmp_path / "small.txt"
    path.write_text("S.#\n...\n#.G\n", encoding="utf-8")
    env = gym.make("GridNav-v0", map=str(path))
    assert env.unwrapped.grid.source == str(path)
    assert env.observation_space.shape == (3, 3)
    env = gym.make("GridNav-v0", map=path)
    assert env.unwrapped.grid.goal == (2, 2)


def test_gridnav_v0_takes_map_text():
    env = gym.make("GridNav-v0", map=OPEN_5X5_CENTRE)
    assert env.unwrapped.grid.start == (2, 2)
    assert env.observation_space.shape == (5, 5)


def test_gridnav_v0_takes_a_gridmap():
    grid = random_map(21, 21, 0.2, seed=0)
    env = gym.make("GridNav-v0", map=grid)
    assert env.unwrapped.grid is grid


def test_gridnav_v0_without_a_map_is_an_error_naming_the_map_option():
    with pytest.raises(MapError, match="no map given: pass the option map="):
        gym.make("GridNav-v0")


def test_gridnav_v0_with_a_bad_map_raises_map_error():
    with pytest.raises(MapError, match="no goal cell"):
        gym.make("GridNav-v0", map="S..\n...\n")


# --- spaces and observations ------------------------------------------------------------------------


@pytest.mark.parametrize(("env_id", "shape"), [("GridNav-M1-v0", (9, 9)), ("GridNav-M2-v0", (11, 11))])
def test_spaces(env_id, shape):
    env = gym.make(env_id)
    assert env.action_space == gym.spaces.Discrete(4)
    assert env.observation_space == gym.spaces.Box(-1.0, 1.0, shape=shape, dtype=np.float32)


def test_cell_codes():
    assert (FREE, OBSTACLE, GOAL, AGENT) == (0.0, -1.0, 0.5, 1.0)


@pytest.mark.parametrize("name", ["m1", "m2"])
def test_reset_observation_encodes_free_obstacle_goal_and_agent(name):
    env = GridNavEnv(map=name)
    obs, _ = env.reset(seed=0)
    assert obs.dtype == np.float32
    assert obs.shape == env.grid.shape
    np.testing.assert_array_equal(obs, expected_observation(env.grid, env.grid.start))
    assert int((obs == AGENT).sum()) == 1
    assert obs[env.grid.goal] == GOAL
    assert int((obs == OBSTACLE).sum()) == int(env.grid.obstacles.sum())
    assert obs in env.observation_space


def test_step_observation_moves_the_agent_code():
    env = GridNavEnv(map="m1")
    env.reset(seed=0)
    obs, *_ = env.step(RIGHT)
    np.testing.assert_array_equal(obs, expected_observation(env.grid, (0, 1)))
    assert obs[0, 0] == FREE


def test_observation_is_a_fresh_array_on_each_call():
    env = GridNavEnv(map="m1")
    obs0, _ = env.reset(seed=0)
    obs0[:] = 7.0
    obs1, *_ = env.step(RIGHT)
    assert obs1 is not obs0
    np.testing.assert_array_equal(obs1, expected_observation(env.grid, (0, 1)))
    obs1[:] = -7.0
    obs2, *_ = env.step(UP)  # collision: same position, still a fresh, correct array
    assert obs2 is not obs1
    np.testing.assert_array_equal(obs2, expected_observation(env.grid, (0, 1)))
    obs3, _ = env.reset()
    np.testing.assert_array_equal(obs3, expected_observation(env.grid, env.grid.start))


def test_agent_code_replaces_goal_code_at_the_goal():
    env = GridNavEnv(map="S.G")
    env.reset(seed=0)
    env.step(RIGHT)
    obs, *_ = env.step(RIGHT)
    assert obs[0, 2] == AGENT
    assert GOAL not in obs


# --- actions ----------------------------------------------------------------------------------------


@pytest.mark.parametrize(("action", "position"), [(UP, (1, 2)), (DOWN, (3, 2)), (LEFT, (2, 1)), (RIGHT, (2, 3))])
def test_action_meanings_up_down_left_right(action, position):
    env = GridNavEnv(map=OPEN_5X5_CENTRE)
    _, info = env.reset(seed=0)
    assert info["position"] == (2, 2)
    _, reward, terminated, truncated, info = env.step(action)
    assert info["position"] == position
    assert (reward, terminated, truncated, info["collision"]) == (0.0, False, False, False)


def test_numpy_integer_actions_are_accepted():
    env = GridNavEnv(map=OPEN_5X5_CENTRE)
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.int64(DOWN))
    assert info["position"] == (3, 2)


# --- rewards and termination ------------------------------------------------------------------------


@pytest.mark.parametrize(("name", "steps", "turns"), [("m1", 16, 2), ("m2", 20, 6)])
def test_following_the_planner_path_reaches_goal_with_plus_one(name, steps, turns):
    env = GridNavEnv(map=name)
    env.reset(seed=0)
    actions = path_actions(fewest_turn_shortest_path(name))
    for action in actions[:-1]:
        _, reward, terminated, truncated, info = env.step(action)
        assert (reward, terminated, truncated, info["is_success"]) == (0.0, False, False, False)
    _, reward, terminated, truncated, info = env.step(actions[-1])
    assert reward == 1.0
    assert terminated is True
    assert truncated is False
    assert info["is_success"] is True
    assert info["collision"] is False
    assert info["position"] == env.grid.goal
    assert info["steps"] == steps
    assert info["turns"] == turns


def test_collision_with_obstacle_terminates_with_minus_one():
    env = GridNavEnv(map="m1")
    env.reset(seed=0)
    env.step(RIGHT)  # (0, 1); (1, 1) below is an obstacle
    assert env.grid.obstacles[1, 1]
    obs, reward, terminated, truncated, info = env.step(DOWN)
    assert reward == -1.0
    assert terminated is True
    assert truncated is False
    assert info["collision"] is True
    assert info["is_success"] is False
    assert info["position"] == (0, 1)
    np.testing.assert_array_equal(obs, expected_observation(env.grid, (0, 1)))


@pytest.mark.parametrize("action", [UP, LEFT])
def test_moving_off_the_grid_terminates_with_minus_one(action):
    env = GridNavEnv(map="m1")
    env.reset(seed=0)
    _, reward, terminated, truncated, info = env.step(action)
    assert (reward, terminated, truncated) == (-1.0, True, False)
    assert info["collision"] is True
    assert info["position"] == (0, 0)


def test_moving_off_the_far_edges_is_a_collision():
    env = GridNavEnv(map="G.S")
    env.reset(seed=0)
    for action in (DOWN, RIGHT, UP):
        _, reward, terminated, _, info = env.step(action)
        assert (reward, terminated, info["collision"]) == (-1.0, True, True)


def test_collision_with_stay_keeps_position_and_goes_on():
    env = GridNavEnv(map="m1", on_collision="stay")
    env.reset(seed=0)
    env.step(RIGHT)
    obs, reward, terminated, truncated, info = env.step(DOWN)
    assert reward == -1.0
    assert (terminated, truncated) == (False, False)
    assert info["collision"] is True
    assert info["position"] == (0, 1)
    assert info["steps"] == 2
    np.testing.assert_array_equal(obs, expected_observation(env.grid, (0, 1)))
    _, reward, terminated, _, info = env.step(UP)  # off the grid, also stays
    assert (reward, terminated, info["position"]) == (-1.0, False, (0, 1))
    _, reward, terminated, _, info = env.step(RIGHT)  # and the episode goes on
    assert (reward, terminated, info["position"], info["collision"]) == (0.0, False, (0, 2), False)


def test_ordinary_move_gives_zero_reward():
    env = GridNavEnv(map="m2")
    env.reset(seed=0)
    _, reward, terminated, truncated, info = env.step(RIGHT)
    assert (reward, terminated, truncated, info["collision"], info["is_success"]) == (0.0, False, False, False, False)


def test_step_penalty_is_subtracted_on_every_non_goal_step():
    env = GridNavEnv(map="S..G", on_collision="stay", step_penalty=0.1)
    env.reset(seed=0)
    assert env.step(RIGHT)[1] == pytest.approx(-0.1)
    assert env.step(UP)[1] == pytest.approx(-1.1)  # collision: -1 and the step penalty
    assert env.step(RIGHT)[1] == pytest.approx(-0.1)
    assert env.step(RIGHT)[1] == 1.0  # goal: no penalty


def test_turn_penalty_is_subtracted_on_every_change_of_direction():
    env = GridNavEnv(map=L_MAP, on_collision="stay", turn_penalty=0.2)
    env.reset(seed=0)
    assert env.step(RIGHT)[1] == 0.0  # first move: no previous direction
    assert env.step(UP)[1] == -1.0  # a collision is not a turn
    assert env.step(DOWN)[1] == pytest.approx(-0.2)
    _, reward, terminated, _, info = env.step(RIGHT)  # turn into the goal
    assert reward == pytest.approx(0.8)
    assert terminated is True
    assert info["turns"] == 2


def test_step_and_turn_penalties_add_up():
    env = GridNavEnv(map=L_MAP, step_penalty=0.05, turn_penalty=0.2)
    env.reset(seed=0)
    assert env.step(RIGHT)[1] == pytest.approx(-0.05)
    assert env.step(DOWN)[1] == pytest.approx(-0.25)
    assert env.step(RIGHT)[1] == pytest.approx(0.8)


def test_default_penalties_are_zero():
    env = GridNavEnv()
    assert (env.step_penalty, env.turn_penalty, env.on_collision) == (0.0, 0.0, "terminate")
    assert env.grid.source == str(builtin_map_path("m1"))


def test_time_limit_truncates_and_never_terminates():
    env = gym.make("GridNav-M1-v0", max_episode_steps=5, on_collision="stay")
    env.reset(seed=0)
    for step in range(1, 6):
        _, reward, terminated, truncated, info = env.step(UP)
        assert reward == -1.0
        assert terminated is False
        assert truncated is (step == 5)
        assert info["steps"] == step


def test_time_limit_truncates_an_ordinary_walk():
    env = gym.make("GridNav-M2-v0", max_episode_steps=3)
    env.reset(seed=0)
    results = [env.step(action)[2:4] for action in (RIGHT, RIGHT, RIGHT)]
    assert results == [(False, False), (False, False), (False, True)]


# --- info -------------------------------------------------------------------------------------------


def test_reset_info_holds_position_steps_and_turns():
    env = GridNavEnv(map="m2")
    _, info = env.reset(seed=0)
    assert info == {"position": (0, 0), "heading": NO_HEADING, "steps": 0, "turns": 0, "is_success": False,
                    "collision": False}


def test_reset_clears_steps_turns_and_position():
    env = GridNavEnv(map=OPEN_5X5_CENTRE)
    env.reset(seed=0)
    for action in (UP, LEFT, DOWN):
        env.step(action)
    _, info = env.reset()
    assert (info["position"], info["steps"], info["turns"]) == ((2, 2), 0, 0)
    _, _, _, _, info = env.step(RIGHT)
    assert info["turns"] == 0  # the heading was reset too


@pytest.mark.parametrize("on_collision", ["stay", "terminate"])
@pytest.mark.parametrize("name", ["m1", "m2"])
def test_info_turns_match_count_turns_of_visited_cells(name, on_collision):
    env = GridNavEnv(map=name, on_collision=on_collision)
    actions = np.random.default_rng(1).integers(0, 4, size=2000)
    _, info = env.reset(seed=0)
    visited = [info["position"]]
    most_turns = 0
    for step, action in enumerate(actions, start=1):
        _, _, terminated, _, info = env.step(action)
        visited.append(info["position"])
        assert info["turns"] == count_turns(visited), f"step {step}"
        assert info["steps"] == len(visited) - 1
        most_turns = max(most_turns, info["turns"])
        if terminated:
            _, info = env.reset()
            visited = [info["position"]]
    assert most_turns > 0


# --- rendering --------------------------------------------------------------------------------------


def test_render_ansi_shows_agent_goal_and_obstacles():
    env = GridNavEnv(map="m1", render_mode="ansi")
    env.reset(seed=0)
    text = env.render()
    assert isinstance(text, str)
    rows = text.splitlines()
    assert len(rows) == 9
    assert all(len(row) == 9 for row in rows)
    assert rows[0][0] == "A"
    assert rows[8][8] == "G"
    assert text.count("A") == 1
    assert text.count("#") == int(env.grid.obstacles.sum())
    env.step(RIGHT)
    assert env.render().splitlines()[0][:2] == ".A"


@pytest.mark.parametrize(("name", "cell_pixels"), [("m1", 16), ("m2", 5)])
def test_render_rgb_array_is_uint8_image_of_cells(name, cell_pixels):
    env = GridNavEnv(map=name, render_mode="rgb_array", cell_pixels=cell_pixels)
    env.reset(seed=0)
    image = env.render()
    height, width = env.grid.shape
    assert image.dtype == np.uint8
    assert image.shape == (height * cell_pixels, width * cell_pixels, 3)

    def centre(cell):
        return tuple(image[cell[0] * cell_pixels + cell_pixels // 2, cell[1] * cell_pixels + cell_pixels // 2])

    obstacle = tuple(int(v) for v in np.argwhere(env.grid.obstacles)[0])
    free = next(c for c in env.grid.free_cells() if c not in (env.grid.start, env.grid.goal))
    colours = {centre(env.grid.start), centre(env.grid.goal), centre(obstacle), centre(free)}
    assert len(colours) == 4, "agent, goal, obstacle and free cells are drawn in distinct colours"


def test_render_human_draws_each_reset_and_step_without_a_display(monkeypatch):
    plt = pytest.importorskip("matplotlib.pyplot")
    plt.switch_backend("agg")  # no display: the window is an off-screen figure
    env = GridNavEnv(map="m1", render_mode="human")
    frames = []  # the window's image at each redraw (plt.pause is the redraw's last call)
    monkeypatch.setattr(plt, "pause", lambda interval: frames.append(env._window.get_array().copy()))
    expected = GridNavEnv(map="m1", render_mode="rgb_array")
    env.reset(seed=0)
    expected.reset(seed=0)
    assert len(frames) == 1
    np.testing.assert_array_equal(frames[0], expected.render())
    env.step(RIGHT)
    expected.step(RIGHT)
    assert len(frames) == 2
    np.testing.assert_array_equal(frames[1], expected.render())
    assert not np.array_equal(frames[0], frames[1])  # the agent moved on screen
    env.close()


def test_render_without_mode_returns_none():
    env = GridNavEnv(map="m1")
    env.reset(seed=0)
    assert env.render() is None


# --- action masks -----------------------------------------------------------------------------------


@pytest.mark.parametrize("name", ["m1", "m2"])
def test_action_masks_are_true_exactly_where_moves_lead_to_free_cells(name):
    env = GridNavEnv(map=name, on_collision="stay")
    env.reset(seed=0)
    for cell in env.grid.free_cells():
        env.position = cell
        mask = env.action_masks()
        assert mask.dtype == bool
        assert mask.shape == (4,)
        for action, (d_row, d_col) in enumerate(MOVES):
            target = (cell[0] + d_row, cell[1] + d_col)
            free = 0 <= target[0] < env.grid.height and 0 <= target[1] < env.grid.width and (
                not env.grid.obstacles[target]
            )
            assert mask[action] == free, f"{cell}, action {action}"
            probe = copy.deepcopy(env)
            _, _, _, _, info = probe.step(action)
            assert info["collision"] is not bool(mask[action])


def test_action_masks_at_m1_start():
    env = GridNavEnv(map="m1")
    env.reset(seed=0)
    assert env.action_masks().tolist() == [False, True, False, True]


def test_action_masks_are_reachable_through_gymnasium_make():
    env = gym.make("GridNav-M2-v0")
    env.reset(seed=0)
    assert env.unwrapped.action_masks().tolist() == [False, True, False, True]


# --- checkers ---------------------------------------------------------------------------------------


@pytest.mark.parametrize("render_mode", [None, "ansi", "rgb_array"])
@pytest.mark.parametrize("env_id", ENV_IDS)
def test_gymnasium_env_checker_passes(env_id, render_mode):
    env = gym.make(env_id, render_mode=render_mode).unwrapped
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        gym_check_env(env)


def test_gymnasium_env_checker_passes_on_a_random_map():
    env = gym.make("GridNav-v0", map=random_map(21, 21, 0.2, seed=0)).unwrapped
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        gym_check_env(env)


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_stable_baselines3_env_checker_passes(env_id):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        sb3_check_env(gym.make(env_id).unwrapped)
        sb3_check_env(gym.make(env_id))


# --- determinism and pickling ----------------------------------------------------------------------


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_same_seed_gives_identical_rollouts(env_id):
    actions = np.random.default_rng(0).integers(0, 4, size=300).tolist()
    first = rollout(gym.make(env_id), actions, seed=42)
    second = rollout(gym.make(env_id), actions, seed=42)
    assert_same_rollouts(first, second)


@pytest.mark.parametrize(
    "make",
    [
        lambda: gym.make("GridNav-M1-v0"),
        lambda: gym.make("GridNav-M2-v0", on_collision="stay", turn_penalty=0.1),
        lambda: gym.make("GridNav-v0", map=random_map(15, 15, 0.2, seed=3)),
        lambda: GridNavEnv(map="m2", render_mode="ansi"),
    ],
    ids=["m1", "m2-stay", "random", "raw"],
)
def test_pickle_round_trip_continues_identically(make):
    env = make()
    env.reset(seed=0)
    for action in (RIGHT, RIGHT, DOWN):
        env.step(action)
    clone = pickle.loads(pickle.dumps(env))
    assert clone.unwrapped.position == env.unwrapped.position
    assert clone.unwrapped.steps == env.unwrapped.steps
    np.testing.assert_array_equal(clone.unwrapped.grid.obstacles, env.unwrapped.grid.obstacles)
    actions = np.random.default_rng(5).integers(0, 4, size=200).tolist()
    outputs = []
    for candidate in (env, clone):
        trajectory = []
        for action in actions:
            obs, reward, terminated, truncated, info = candidate.step(action)
            trajectory.append((obs, reward, terminated, truncated, info))
            if terminated or truncated:
                obs, info = candidate.reset()
                trajectory.append((obs, 0.0, False, False, info))
        outputs.append(trajectory)
    assert_same_rollouts(*outputs)


# --- constructor validation -------------------------------------------------------------------------


@pytest.mark.parametrize(
    "kwargs",
    [
        {"on_collision": "bogus"},
        {"step_penalty": -0.1},
        {"turn_penalty": -1.0},
        {"render_mode": "bogus"},
    ],
)
def test_invalid_constructor_args_raise_value_error(kwargs):
    with pytest.raises(ValueError):
        GridNavEnv(map="m1", **kwargs)
    with pytest.raises(ValueError), warnings.catch_warnings():
        warnings.simplefilter("ignore")  # gymnasium.make warns about an unknown render_mode first
        gym.make("GridNav-M1-v0", **kwargs)


def test_map_argument_is_loaded_like_load_map():
    grid = load_map("m2")
    env = GridNavEnv(map=grid)
    assert env.grid is grid
