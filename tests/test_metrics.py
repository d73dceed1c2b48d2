"""The paper's measures, the exploration schedules and the greedy rollout, on hand-made inputs."""

from __future__ import annotations

import numpy as np
import pytest

from envs.gridnav import GridNavEnv
from envs.planning import fewest_turn_shortest_path, path_actions
from harness.config import ExplorationConfig
from harness.greedy import GreedyEvaluator
from harness.metrics import convergence_episode, count_turns, max_steps, min_steps
from harness.schedules import EpisodeSchedule, epsilon_after

T, F = True, False
UP, DOWN, LEFT, RIGHT = 0, 1, 2, 3

# --- convergence_episode --------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("greedy_success", "window", "expected"),
    [
        ([F, T, T, T], 3, 2),
        ([T, T, F, T, T, T], 3, 4),
        ([T, T, F, T, T, F, T], 3, None),  # runs of two never make a window of three
        ([F, F, T, T, T], 3, 3),  # the window closes exactly on the last episode
        ([T, T, T], 3, 1),
        ([T, T, T, T, T], 3, 1),  # later successes do not move the first episode
        ([F, F, F, F], 3, None),
        ([], 3, None),
        ([T, T], 3, None),  # fewer episodes than the window
        ([F, T], 1, 2),
        ([F, F, T, F, T], 1, 3),
        ([T], 1, 1),
    ],
)
def test_convergence_episode_is_first_episode_of_window_successes(greedy_success, window, expected):
    assert convergence_episode(greedy_success, window) == expected


def test_convergence_episode_counts_episodes_from_one():
    # The paper counts episodes from 1 ("converged at the 640th episode").
    assert convergence_episode([F] * 639 + [T] * 20, 20) == 640


def test_convergence_episode_rejects_window_below_one():
    with pytest.raises(ValueError, match="window"):
        convergence_episode([T, T], 0)


# --- max_steps, min_steps, turns ------------------------------------------------------------------------


def test_max_steps_is_longest_training_episode():
    assert max_steps([3, 17, 5, 1000, 2]) == 1000
    assert max_steps([4]) == 4


def test_max_steps_of_no_episodes_is_none():
    assert max_steps([]) is None


def test_min_steps_is_shortest_successful_episode():
    # The 2-step episode failed (a collision), so it does not count.
    assert min_steps([30, 2, 18, 25], [T, F, T, T]) == 18


def test_min_steps_is_none_when_no_episode_succeeds():
    assert min_steps([3, 4, 1000], [F, F, F]) is None
    assert min_steps([], []) is None


def test_min_steps_requires_one_flag_per_episode():
    with pytest.raises(ValueError):
        min_steps([1, 2, 3], [T, F])


def test_count_turns_counts_changes_of_direction():
    straight = [(0, 0), (0, 1), (0, 2), (0, 3)]
    staircase = [(0, 0), (0, 1), (1, 1), (1, 2), (2, 2)]
    reversal = [(0, 0), (0, 1), (0, 0)]
    assert count_turns(straight) == 0
    assert count_turns(staircase) == 3
    assert count_turns(reversal) == 1
    assert count_turns([(0, 0)]) == 0


# --- exploration schedules ------------------------------------------------------------------------------


@pytest.mark.parametrize("episodes_done", [0, 1, 2, 10, 100, 447])
def test_exponential_epsilon_is_initial_times_decay_per_episode(episodes_done):
    config = ExplorationConfig(schedule="exponential", initial=0.9, final=0.01, decay=0.99)
    assert epsilon_after(config, episodes_done) == pytest.approx(0.9 * 0.99**episodes_done, rel=1e-12)


def test_exponential_epsilon_values_of_the_paper_setting():
    config = ExplorationConfig(schedule="exponential", initial=0.9, final=0.01, decay=0.99)
    assert epsilon_after(config, 0) == 0.9
    assert epsilon_after(config, 1) == pytest.approx(0.891)
    assert epsilon_after(config, 2) == pytest.approx(0.88209)
    assert epsilon_after(config, 100) == pytest.approx(0.3294291)


@pytest.mark.parametrize("episodes_done", [448, 500, 10_000])
def test_exponential_epsilon_is_floored_at_final(episodes_done):
    # 0.9 * 0.99**447 = 0.01004 > 0.01 > 0.9 * 0.99**448 = 0.00994.
    config = ExplorationConfig(schedule="exponential", initial=0.9, final=0.01, decay=0.99)
    assert epsilon_after(config, episodes_done) == 0.01


@pytest.mark.parametrize(
    ("episodes_done", "expected"),
    [(0, 1.0), (1, 0.9905), (50, 0.525), (99, 0.0595), (100, 0.05), (101, 0.05), (5000, 0.05)],
)
def test_linear_epsilon_goes_from_initial_to_final_over_decay_episodes(episodes_done, expected):
    config = ExplorationConfig(schedule="linear", initial=1.0, final=0.05, decay_episodes=100)
    assert epsilon_after(config, episodes_done) == pytest.approx(expected)


def test_episode_schedule_advances_once_per_episode_and_ignores_progress():
    config = ExplorationConfig(schedule="exponential", initial=0.5, final=0.0, decay=0.5)
    schedule = EpisodeSchedule(config)
    assert schedule(1.0) == schedule(0.0) == 0.5  # SB3's progress_remaining does not matter
    assert schedule.advance() == 0.25
    assert schedule.advance() == 0.125
    assert schedule.episodes_done == 2
    assert schedule(0.3) == 0.125


# --- greedy rollout on hand-made action tables ----------------------------------------------------------


@pytest.fixture
def m1_evaluator() -> GreedyEvaluator:
    return GreedyEvaluator(GridNavEnv(map="m1"))


def _table(evaluator: GreedyEvaluator, moves: dict[tuple[int, int], int], default: int = UP) -> np.ndarray:
    """One action per free cell: ``moves`` where given, ``default`` elsewhere."""
    return np.array([moves.get(cell, default) for cell in evaluator.cells], dtype=np.int64)


def test_rollout_along_planner_path_reaches_goal_with_its_length_and_turns(m1_evaluator):
    path = fewest_turn_shortest_path("m1")
    moves = dict(zip(path[:-1], path_actions(path), strict=True))
    result = m1_evaluator.rollout(_table(m1_evaluator, moves))
    assert result.outcome == "goal"
    assert result.success
    assert result.path == path
    assert result.steps == 16  # M1's shortest path
    assert result.turns == 2  # M1's fewest turns on a shortest path


def test_rollout_stops_at_collision_with_the_border(m1_evaluator):
    result = m1_evaluator.rollout(_table(m1_evaluator, {(0, 0): UP}))
    assert result.outcome == "collision"
    assert not result.success
    assert result.path == [(0, 0)]
    assert result.steps == 1  # the move into the wall counts as a step
    assert result.turns == 0


def test_rollout_stops_at_collision_with_an_obstacle(m1_evaluator):
    # Right along the top row from S (0, 0) to (0, 5); (0, 6) is an obstacle.
    moves = {(0, c): RIGHT for c in range(6)}
    result = m1_evaluator.rollout(_table(m1_evaluator, moves))
    assert result.outcome == "collision"
    assert result.path == [(0, c) for c in range(6)]
    assert result.steps == 6
    assert result.turns == 0


def test_rollout_detects_a_loop_between_two_cells(m1_evaluator):
    result = m1_evaluator.rollout(_table(m1_evaluator, {(0, 0): RIGHT, (0, 1): LEFT}))
    assert result.outcome == "loop"
    assert not result.success
    assert result.path == [(0, 0), (0, 1), (0, 0)]
    assert result.steps == 2
    assert result.turns == 1  # a reversal counts as a turn


def test_rollout_detects_a_loop_around_a_block(m1_evaluator):
    # Around the top-left 3x3 block: right along row 0, down col 4, left along row 4, up col 0.
    moves = {(0, c): RIGHT for c in range(4)}
    moves |= {(r, 4): DOWN for r in range(4)}
    moves |= {(4, c): LEFT for c in range(1, 5)}
    moves |= {(r, 0): UP for r in range(1, 5)}
    result = m1_evaluator.rollout(_table(m1_evaluator, moves))
    assert result.outcome == "loop"
    assert result.path[0] == result.path[-1] == (0, 0)
    assert result.steps == 16
    assert result.turns == 3


def test_rollout_on_a_one_row_map():
    evaluator = GreedyEvaluator(GridNavEnv(map="S..G"))
    assert evaluator.cells == [(0, 0), (0, 1), (0, 2), (0, 3)]
    result = evaluator.rollout(np.array([RIGHT, RIGHT, RIGHT, UP]))
    assert (result.outcome, result.steps, result.turns) == ("goal", 3, 0)


def test_greedy_q_values_come_from_one_batched_call_over_free_cells(m1_evaluator):
    calls = []

    def q_function(observations: np.ndarray) -> np.ndarray:
        calls.append(observations.shape)
        return np.zeros((len(observations), 4), dtype=np.float32)

    q = m1_evaluator.q_values(q_function)
    free = len(GridNavEnv(map="m1").grid.free_cells())
    assert calls == [(free, 9, 9)]
    assert q.shape == (free, 4)
    for i, cell in enumerate(m1_evaluator.cells):
        assert m1_evaluator.observations[i][cell] == 1.0  # the agent's code at that cell
        assert (m1_evaluator.observations[i] == 1.0).sum() == 1


def test_blocked_marks_moves_into_obstacles_and_off_the_grid(m1_evaluator):
    start = m1_evaluator.cells.index((0, 0))
    assert m1_evaluator.blocked[start].tolist() == [True, False, True, False]  # up, down, left, right
