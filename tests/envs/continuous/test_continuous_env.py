"""The continuous-action world: kinematics, exact collisions, rewards, observations, measures and images."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gymnasium_check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

import envs
from envs.continuous import ContinuousNavEnv
from envs.continuous.geometry import segments_free
from envs.continuous.render import COLOURS

IDS = [("GridNav-Continuous-M1-v0", {}), ("GridNav-Continuous-M2-v0", {}),
       ("GridNav-Continuous-v0", {"map": "random:6x7:0.2"}), ("GridNav-Continuous-v0", {"map": "m2"})]

# Two obstacle squares meeting at the corner (2, 2) only, and a one-cell wall with a gap at the bottom.
CORNER_MAP = "S....\n.#...\n..#..\n....G\n"
WALL_MAP = "S.#..\n..#..\n..#..\n....G\n"


@pytest.mark.parametrize("observation", ["grid", "lidar"])
@pytest.mark.parametrize("kinematics", ["unicycle", "holonomic"])
@pytest.mark.parametrize(("env_id", "kwargs"), IDS)
def test_both_env_checkers_pass(env_id: str, kwargs: dict, observation: str, kinematics: str) -> None:
    env = gym.make(env_id, observation=observation, kinematics=kinematics, render_mode="rgb_array", **kwargs)
    gymnasium_check_env(env.unwrapped, skip_render_check=False)
    sb3_check_env(env.unwrapped)
    assert env.spec.max_episode_steps == envs.CONTINUOUS_MAX_EPISODE_STEPS


def _placed(text: str, position: tuple[float, float], **kwargs: object) -> ContinuousNavEnv:
    env = ContinuousNavEnv(map=text, kinematics="holonomic", substeps=1, **kwargs)
    env.reset(seed=0)
    env.pose = np.array([*position, 0.0])
    return env


def test_a_long_diagonal_step_cannot_slip_through_a_corner() -> None:
    env = _placed(CORNER_MAP, (1.5, 2.5), max_speed=10.0, dt=0.25)
    end = np.array([1.5, 2.5]) + 2.5 * np.array([1.0, -1.0]) / np.sqrt(2)
    # Both ends of the step are free: a test at the poses alone would let the disc through the corner.
    assert segments_free(end[None], end[None], env.boxes, env.radius, env.size).all()
    _, reward, terminated, _, info = env.step(np.array([1.0, -1.0], dtype=np.float32))
    assert (reward, terminated, info["collision"]) == (-1.0, True, True)


def test_a_long_step_cannot_jump_a_one_cell_wall_and_stay_keeps_the_pose() -> None:
    env = _placed(WALL_MAP, (1.5, 1.5), max_speed=8.0, dt=0.25, on_collision="stay")
    _, reward, terminated, _, info = env.step(np.array([1.0, 0.0], dtype=np.float32))  # 2 cells: to (3.5, 1.5)
    assert (reward, terminated, info["collision"]) == (-1.0, False, True)
    assert info["position"] == (1.5, 1.5) and info["path_length"] == 0.0


def test_goal_within_radius_gives_plus_one_and_measures_the_path() -> None:
    env = ContinuousNavEnv(map="S.G", kinematics="holonomic", max_speed=2.0, dt=0.25, goal_radius=0.5)
    _, info = env.reset(seed=0)
    rewards, step = [], None
    for _ in range(3):
        _, reward, terminated, truncated, step = env.step(np.array([1.0, 0.0], dtype=np.float32))
        rewards.append(reward)
    assert rewards == [0.0, 0.0, 1.0] and terminated and not truncated and step["is_success"]
    assert step["path_length"] == pytest.approx(1.5) and step["position"] == pytest.approx((2.0, 0.5))
    assert {k: type(v) for k, v in info.items()} == {k: type(v) for k, v in step.items()}


def test_actions_outside_the_box_are_clipped() -> None:
    poses = []
    for action in ([5.0, -7.0], [1.0, -1.0]):
        env = ContinuousNavEnv(map="m1")
        env.reset(seed=0)
        env.step(np.array(action, dtype=np.float32))
        poses.append(env.pose.copy())
    np.testing.assert_array_equal(poses[0], poses[1])


def test_a_right_angle_turn_counts_one_direction_change() -> None:
    env = ContinuousNavEnv(map="m1", max_turn_rate=np.pi, dt=0.25)  # pi/8 rad per step at half the rate
    env.reset(seed=0)
    for _ in range(4):
        _, _, _, _, info = env.step(np.array([0.0, 0.5], dtype=np.float32))
    assert info["heading_change"] == pytest.approx(np.pi / 2) and info["heading"] == pytest.approx(np.pi / 2)
    assert info["direction_changes"] == 1 and info["path_length"] == 0.0


def test_lidar_reads_the_border_and_the_goal() -> None:
    env = ContinuousNavEnv(map="S.G", observation="lidar", n_beams=4, lidar_range=5.0)
    obs, _ = env.reset(seed=0)  # at (0.5, 0.5) heading +x; beams +x, +y, -x, -y
    np.testing.assert_allclose(obs, [2.5 / 5, 0.1, 0.1, 0.1, 2.0 / np.sqrt(10), 1.0, 0.0], atol=1e-6)


def test_grid_observation_marks_the_robot_cell_and_its_pose() -> None:
    env = ContinuousNavEnv(map="m1")
    obs, _ = env.reset(seed=0)
    plane, pose = obs[:81].reshape(9, 9), obs[81:]
    assert plane[0, 0] == 1.0 and plane[8, 8] == 0.5 and plane[1, 1] == -1.0
    np.testing.assert_allclose(pose, [0.5 / 9, 0.5 / 9, 1.0, 0.0], atol=1e-6)


def test_rgb_image_shows_the_robot_and_its_trajectory() -> None:
    env = ContinuousNavEnv(map="m1", render_mode="rgb_array", cell_pixels=20)
    env.reset(seed=0)
    for _ in range(3):
        env.step(np.array([1.0, 0.0], dtype=np.float32))
    image = env.render()
    assert image.shape == (180, 180, 3)
    x, y = (env.pose[:2] * 20).astype(int)
    assert tuple(image[y, x - 2]) == COLOURS["robot"]
    assert tuple(image[10, 12]) == COLOURS["trajectory"]  # where it started, (0.5, 0.5) cells


@pytest.mark.parametrize(("key", "value"), [("radius", 0.5), ("radius", 0.0), ("substeps", 0), ("substeps", 2.5),
                                            ("dt", float("nan")), ("n_beams", 2), ("max_speed", -1.0),
                                            ("kinematics", "ackermann"), ("observation", "camera")])
def test_out_of_bounds_options_are_one_sentence_naming_the_key(key: str, value: object) -> None:
    with pytest.raises(ValueError, match=rf"^{key} must be"):
        ContinuousNavEnv(map="m1", **{key: value})


def test_random_maps_are_drawn_from_the_episode_seed() -> None:
    env = ContinuousNavEnv(map="random:6x6:0.3")
    maps = []
    for seed in (1, 2, 1):
        env.reset(seed=seed)
        maps.append(env.grid.obstacles.copy())
    assert (maps[0] == maps[2]).all() and (maps[0] != maps[1]).any()


def test_potential_shaping_uses_the_straight_line_distance_to_the_goal() -> None:
    from envs.wrappers import PotentialShaping

    env = PotentialShaping(ContinuousNavEnv(map="S.G", kinematics="holonomic"), gamma=0.9, scale=2.0)
    env.reset(seed=0)
    _, reward, _, _, info = env.step(np.array([1.0, 0.0], dtype=np.float32))  # from x = 0.5 to 1.0, G at 2.5
    diagonal = np.sqrt(10)
    assert info["paper_reward"] == 0.0
    assert reward == pytest.approx(0.9 * (-2.0 * 1.5 / diagonal) - (-2.0 * 2.0 / diagonal))


def test_the_waypoint_aid_observes_the_next_point_of_an_rrt_star_path() -> None:
    from envs.continuous.rrt_star import rrt_star

    env = gym.make("GridNav-Continuous-M1-v0", observation="lidar", rrt_waypoints=1000).unwrapped
    gymnasium_check_env(env)
    obs, _ = env.reset(seed=0)
    plan = rrt_star(env.grid, env.radius, samples=1000, seed=0)
    np.testing.assert_array_equal(env.waypoints, plan.path)
    offset = plan.path[1] - plan.path[0]  # heading +x at S: the bearing is the offset's own angle
    expected = [np.hypot(*offset) / np.hypot(9, 9), *(offset / np.hypot(*offset))]
    assert obs.shape == (16 + 3 + 3,)
    np.testing.assert_allclose(obs[-3:], expected, atol=1e-6)
    np.testing.assert_array_equal(env.next_waypoint(plan.path[-1]), plan.path[-1])  # G's centre after the last


@pytest.mark.parametrize(("budget", "message"), [(50, "rrt_waypoints must be 0 .off. or a whole number"),
                                                 (100, "rrt_waypoints: RRT\\* found no path on .*m2.txt")])
def test_the_waypoint_aid_refuses_a_budget_out_of_bounds_or_too_small(budget: int, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        ContinuousNavEnv(map="m2", rrt_waypoints=budget)


def test_lidar_ranges_match_a_march_along_each_ray() -> None:
    from envs.continuous.geometry import point_box_distance, ray_lengths

    env = ContinuousNavEnv(map="m2")
    rng = np.random.default_rng(1)
    origins = rng.uniform(0.3, 10.7, size=(30, 2))
    origins = origins[(point_box_distance(origins, env.boxes) > 0).all(axis=1)]  # free points only
    steps = np.linspace(0.0, 5.0, 2001)
    for origin in origins:
        angles = rng.uniform(0.0, 2 * np.pi, 4)
        for angle, found in zip(angles, ray_lengths(origin, angles, env.boxes, env.size, 5.0), strict=True):
            points = origin + steps[:, None] * [np.cos(angle), np.sin(angle)]
            blocked = ((points < 0) | (points > 11)).any(axis=1) | (point_box_distance(points, env.boxes) == 0).any(1)
            assert found == pytest.approx(steps[np.argmax(blocked)] if blocked.any() else 5.0, abs=3e-3)
