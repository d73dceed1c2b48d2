"""Moving obstacles and unseen maps: the space-time planner, the greedy evaluation with movers, and the evaluation on
held-out maps."""

from __future__ import annotations

import itertools
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import yaml

import envs  # noqa: F401 - registers the ids
from envs import GridNavEnv
from envs.gridmap import MOVES
from envs.planning import dynamic_optimum, env_optimum, path_actions, space_time_path
from harness.config.errors import ConfigError
from harness.config.heldout import expand_maps
from harness.config.loader import load_config
from harness.core.greedy import GreedyEvaluator
from harness.run.evaluation import evaluate_map
from harness.run.preflight import check_env_config

#: A corridor S . . . G (row 2) with a pocket at (1, 1); the mover patrols column 2 from row 0 down to the corridor
#: cell (2, 2), which it holds at t = 2, 6, ..., so the robot steps aside once to let it pass.
CROSSING = "; patrol: 0,2 2,2\n##.##\n#..##\nS...G\n"


def play(env: GridNavEnv, actions: list[int]) -> list[dict]:
    env.reset(seed=0)
    return [env.step(a)[4] for a in actions]


def collision_free_lengths(env: GridNavEnv, longest: int) -> list[int]:
    """Every action sequence up to ``longest`` steps, by brute force: the lengths that reach G without collision."""
    found = []
    for n in range(1, longest + 1):
        for actions in itertools.product(range(4), repeat=n):
            infos = play(env, list(actions))
            if not any(i["collision"] for i in infos) and infos[-1]["is_success"]:
                found.append(n)
                break
    return found


def test_space_time_path_waits_by_a_detour_and_is_shortest():
    env = GridNavEnv(map=CROSSING, n_movers=1)
    path = space_time_path(env.grid, env.mover_schedule)
    assert path is not None and len(path) - 1 == 6  # 4 without the mover
    infos = play(env, path_actions(path))
    assert not any(i["collision"] for i in infos) and infos[-1]["is_success"]
    assert collision_free_lengths(env, 6) == [6]  # brute force: no shorter collision-free path exists


def test_space_time_path_is_the_static_one_when_the_movers_stay_clear():
    env = GridNavEnv(map="; patrol: 0,0 0,1\n...\nS.G\n", n_movers=1)
    assert len(space_time_path(env.grid, env.mover_schedule)) - 1 == 2


def test_space_time_path_is_none_when_a_mover_blocks_the_only_corridor():
    env = GridNavEnv(map="; patrol: 0,1 0,3\nS...G\n", n_movers=1)
    assert space_time_path(env.grid, env.mover_schedule) is None
    assert dynamic_optimum(env.grid, env.mover_schedule)["reachable"] is False


@pytest.mark.parametrize("env_id, length", [("GridNav-Dynamic-M1-v0", 22), ("GridNav-Dynamic-M2-v0", 22)])
def test_dynamic_maps_optimum_is_collision_free_in_the_env(env_id, length):
    env = gym.make(env_id).unwrapped
    best = env_optimum(env)
    assert best["path_length"] == length and best["lower_bound"] is False
    infos = play(env, path_actions(space_time_path(env.grid, env.mover_schedule)))
    assert len(infos) == length and infos[-1]["is_success"] and not any(i["collision"] for i in infos)


def test_random_movers_report_the_static_optimum_as_a_lower_bound():
    env = GridNavEnv(map="m1", n_movers=2, mover_rule="random")
    assert env_optimum(env) == {"path_length": 16, "turns": 2, "lower_bound": True, "reachable": True}
    assert env_optimum(GridNavEnv(map="m1")) == {"path_length": 16, "turns": 2}  # static: as before


def test_greedy_evaluator_follows_the_movers_phase_like_the_env():
    env = gym.make("GridNav-Dynamic-M1-v0", observe_heading=True).unwrapped
    evaluator = GreedyEvaluator(env)
    assert len(evaluator.states) == 42 * 5 * 8  # free cells x headings x the patrols' common period 8
    path = space_time_path(env.grid, env.mover_schedule)
    actions = np.zeros(len(evaluator.states), dtype=np.int64)
    heading = None
    for t, (cell, action) in enumerate(zip(path, path_actions(path), strict=False)):
        actions[evaluator.state_of(cell, heading, t % 8)] = action
        heading = action
    rollout = evaluator.rollout(actions)
    assert rollout.success and rollout.path == path
    obs, info = env.reset(seed=0)
    np.testing.assert_array_equal(evaluator.observations[evaluator.state_of(info["position"], None, 0)], obs)
    env.step(3)
    env.step(3)
    obs, *_, info = env.step(3)
    np.testing.assert_array_equal(evaluator.observations[evaluator.state_of((0, 3), 3, info["phase"])], obs)


def test_training_refuses_movers_that_change_between_episodes(tmp_path):
    path = tmp_path / "random.yaml"
    path.write_text(yaml.safe_dump({"name": "r", "env": {"id": "GridNav-Dynamic-M1-v0",
                                                         "kwargs": {"mover_rule": "random"}}}), encoding="utf-8")
    with pytest.raises(ConfigError, match=r"env\.kwargs\.mover_rule: training needs movers"):
        check_env_config(load_config(path), str(path))


class Oracle:
    """A policy that reads the robot's cell from a ``codes`` observation and follows the BFS distances to G."""

    def __init__(self, spec: str) -> None:
        from envs.planning import distances_to

        self.env = GridNavEnv(map=spec)
        self.dist = distances_to(self.env.grid)

    def predict(self, obs, deterministic=True):
        row, col = np.argwhere(obs == 1.0)[0]
        best = min((self.dist[row + dr, col + dc], a) for a, (dr, dc) in enumerate(MOVES)
                   if self.env.grid.is_free((row + dr, col + dc)))
        return np.asarray(best[1]), None


class Up:
    def predict(self, obs, deterministic=True):
        return np.asarray(0), None


def _config(tmp_path: Path, **extra) -> object:
    path = tmp_path / "eval.yaml"
    data = {"name": "e", "env": {"id": "GridNav-v0", "kwargs": {"map": "m1"}}, "algo": "ppo",
            "budget": {"episodes": None, "timesteps": 100}, **extra}
    path.write_text(yaml.safe_dump(data), encoding="utf-8")
    return load_config(path)


def test_evaluation_on_held_out_maps_scores_success_length_and_collisions(tmp_path):
    config = _config(tmp_path)
    for spec in ("m1", "random:9x9:0.25:100000"):
        good = evaluate_map(Oracle(spec), config, spec, episodes=2)
        assert (good["success_rate"], good["length_ratio"], good["collisions"]) == (1.0, 1.0, 0)
        bad = evaluate_map(Up(), config, spec, episodes=3)
        assert (bad["success_rate"], bad["length_ratio"], bad["collisions"]) == (0.0, None, 3)
    assert good["optimum"] == env_optimum(GridNavEnv(map=spec))["path_length"]


def test_evaluation_maps_expand_seed_ranges_and_are_checked_before_training(tmp_path):
    assert expand_maps(["m1", "random:9x9:0.25:7-9"]) == ["m1", "random:9x9:0.25:7", "random:9x9:0.25:8",
                                                          "random:9x9:0.25:9"]
    config = _config(tmp_path, evaluation={"maps": ["m2"]})
    with pytest.raises(ConfigError, match=r"evaluation.maps: 'm2' gives observations of shape \(11, 11\)"):
        check_env_config(config, "eval.yaml")
    tabular = _config(tmp_path, algo="qlearning", budget={"episodes": 5}, evaluation={"maps": ["m1"]})
    with pytest.raises(ConfigError, match="evaluation: qlearning learns a table"):
        check_env_config(tabular, "eval.yaml")


def test_a_run_records_its_evaluation_in_summary_json(tmp_path):
    import json

    from conftest import tiny_dqn

    from harness.run.train import train

    data = {**tiny_dqn(4), "env": {"id": "GridNav-v0", "kwargs": {"map": "random:9x9:0.25", "view": {"radius": 1},
                                                                  "max_episode_steps": 30}},
            "evaluation": {"maps": ["m1", "m2", "random:11x11:0.25:100000-100001"], "episodes": 2}}
    path = tmp_path / "gen.yaml"
    path.write_text(yaml.safe_dump(data), encoding="utf-8")
    result = train(path, seed=0, out=tmp_path / "run")
    evaluation = json.loads((tmp_path / "run" / "summary.json").read_text(encoding="utf-8"))["evaluation"]
    assert evaluation == result.summary["evaluation"]
    assert [m["map"] for m in evaluation["maps"]] == ["m1", "m2", "random:11x11:0.25:100000",
                                                      "random:11x11:0.25:100001"]
    assert [m["optimum"] for m in evaluation["maps"][:2]] == [16, 20]
    assert all(m["episodes"] == 2 and 0 <= m["collisions"] <= 2 for m in evaluation["maps"])
    assert evaluation["success_rate"] == np.mean([m["success_rate"] for m in evaluation["maps"]])


def test_play_follows_a_q_tables_greedy_path_among_the_movers(tmp_path):
    import json

    from harness.run.play import greedy_episode, load_run
    from harness.run.train import train

    data = {"name": "q", "env": {"id": "GridNav-Dynamic-M1-v0", "kwargs": {"on_collision": "terminate"}},
            "algo": "qlearning", "qlearning": {"alpha": 0.5, "initial_q": 1.0}, "budget": {"episodes": 300}}
    path = tmp_path / "q.yaml"
    path.write_text(yaml.safe_dump(data), encoding="utf-8")
    train(path, seed=0, out=tmp_path / "run")
    trained = json.loads((tmp_path / "run" / "summary.json").read_text(encoding="utf-8"))["final_greedy"]["path"]
    model, env, _ = load_run(tmp_path / "run")
    played = greedy_episode(model, env).path
    # the same moves while the training rollout lasted (play may detect a loop a step later: it keys on heading)
    n = min(len(trained), len(played))
    assert n > 5 and [list(c) for c in played[:n]] == trained[:n]
