"""The paper's measures, the exploration schedules and the greedy rollout, on hand-made inputs."""

from __future__ import annotations

import inspect

import numpy as np
import pytest

from envs.gridnav import GridNavEnv
from envs.planning import fewest_turn_shortest_path, path_actions
from harness.config.schema import ConvergenceConfig, ExplorationConfig
from harness.core.greedy import GreedyEvaluator
from harness.core.metrics import (
    CONVERGENCE_DEFINITIONS,
    DECIDED_AT_END,
    ConvergenceWatch,
    convergence_episode,
    convergence_episodes,
    convergence_summary,
    count_turns,
    describe,
    first_greedy_success,
    first_success,
    greedy_window,
    max_steps,
    min_steps,
    stable_steps,
    training_window,
)
from harness.core.schedules import EpisodeSchedule, epsilon_after

T, F = True, False
UP, DOWN, LEFT, RIGHT = 0, 1, 2, 3

# --- convergence definitions (each pinned on hand-made episode sequences) ------------------------------


@pytest.mark.parametrize(
    ("success", "expected"),
    [
        ([F, F, T, F], 3),
        ([T, F, F], 1),  # at the first episode
        ([F, F, F, T], 4),  # at the last episode
        ([F, F, F], None),  # never
        ([], None),
    ],
)
def test_first_success_is_first_training_episode_that_reaches_the_goal(success, expected):
    assert first_success(success) == expected


@pytest.mark.parametrize(
    ("greedy_success", "expected"),
    [([F, T, F], 2), ([T], 1), ([F, F, F, F, T], 5), ([F, F], None), ([], None)],
)
def test_first_greedy_success_is_first_episode_after_which_the_greedy_policy_reaches_the_goal(greedy_success,
                                                                                              expected):
    assert first_greedy_success(greedy_success) == expected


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
def test_greedy_window_is_first_episode_of_window_greedy_successes(greedy_success, window, expected):
    assert greedy_window(greedy_success, window) == expected


def test_greedy_window_counts_episodes_from_one():
    # The paper counts episodes from 1 ("converged at the 640th episode").
    assert greedy_window([F] * 639 + [T] * 20, 20) == 640


def test_convergence_episode_is_the_old_name_of_greedy_window():
    assert convergence_episode is greedy_window


@pytest.mark.parametrize("function", [greedy_window, training_window])
def test_windowed_definitions_reject_window_below_one(function):
    with pytest.raises(ValueError, match="window"):
        function([T, T], 0, *([1.0] if function is training_window else []))


@pytest.mark.parametrize(
    ("success", "window", "fraction", "expected"),
    [
        ([F, T, T, F, T, F], 4, 0.75, 2),  # 2/4 in episodes 1..4, 3/4 in 2..5
        ([T, T, T, F], 4, 0.75, 1),  # at the first episode
        ([T, F, T, F, T, F, T, F], 4, 0.75, None),  # every window holds 2 of 4: never
        ([F, F, F, T, T, T, T], 4, 1.0, 4),  # the last possible window (7 - 4 + 1)
        ([T, T, T], 4, 0.5, None),  # no complete window
        ([T, T, F, T, T], 5, 1.0, None),  # p = 1 asks for a run of successes
        ([F] * 3 + [T] * 7, 10, 0.7, 1),  # exactly 7 of 10 is at least 70% (7 >= 0.7 * 10 fails in floats)
        ([F] * 4 + [T] * 6, 10, 0.7, None),  # 6 of 10 is not
        ([F] * 24 + [T] + [F] * 5, 20, 0.05, 6),  # one success in 20 is enough: the first window holding ep 25
    ],
)
def test_training_window_is_first_window_with_a_fraction_of_training_successes(success, window, fraction,
                                                                                expected):
    assert training_window(success, window, fraction) == expected


@pytest.mark.parametrize("fraction", [0.0, -0.5, 1.01])
def test_training_window_rejects_a_fraction_outside_zero_one(fraction):
    with pytest.raises(ValueError, match="fraction"):
        training_window([T, T], 1, fraction)


# steps 16 is the minimum below; with tolerance 0.1 an episode is near it at up to 17.6 steps.
SPIKY = [50, 40, 16, 16, 30, 16, 16, 16, 16, 16]  # near the minimum: F F T T F T T T T T


@pytest.mark.parametrize(
    ("steps", "success", "tolerance", "window", "fraction", "expected"),
    [
        ([40, 30, 17, 16, 16], [T] * 5, 0.1, 1, 1.0, 3),  # strict reading: every episode from e on
        ([16, 17, 16, 16], [T] * 4, 0.1, 1, 1.0, 1),  # at the first episode
        ([40, 30, 17, 16, 20], [T] * 5, 0.1, 1, 1.0, None),  # the last episode is too long
        ([40, 16, 16, 16], [T, T, T, F], 0.1, 1, 1.0, None),  # the last episode fails
        ([40, 16, 2, 16], [T, T, F, T], 0.1, 1, 1.0, 4),  # a short collision is not near the minimum
        ([5, 8, 3], [F, F, F], 0.1, 1, 1.0, None),  # no success: no minimum
        ([16, 16], [T, T], 0.1, 3, 1.0, None),  # shorter than a window
        (SPIKY, [T] * 10, 0.1, 4, 0.75, 3),  # windows from episode 3 on hold 3 or 4 of 4: the spike at 5 passes
        (SPIKY, [T] * 10, 0.1, 4, 1.0, 6),  # with p = 1 the spike counts
        (SPIKY, [T] * 10, 0.1, 1, 1.0, 6),
        (SPIKY, [T] * 10, 0.1, 7, 1.0, None),  # the last window, episodes 4..10, holds the spike
        ([16, 17, 16, 16], [T] * 4, 0.0, 1, 1.0, 3),  # tolerance 0: only the minimum itself
        ([16, 17, 16, 16], [T] * 4, 1 / 16, 1, 1.0, 1),  # 17 = (1 + 1/16) x 16 is within
        ([20, 23, 20], [T] * 3, 0.15, 1, 1.0, 1),  # (1 + 0.15) x 20 = 22.999999999999996 in floats admits 23
        ([20, 24, 20], [T] * 3, 0.15, 1, 1.0, 3),
    ],
)
def test_stable_steps_is_first_episode_from_which_lengths_stay_near_the_minimum(steps, success, tolerance, window,
                                                                                 fraction, expected):
    assert stable_steps(steps, success, tolerance, window, fraction) == expected


def test_stable_steps_rejects_negative_tolerance():
    with pytest.raises(ValueError, match="tolerance"):
        stable_steps([16], [T], -0.1, 1, 1.0)


def test_registry_names_the_five_definitions_and_each_takes_columns_and_convergence_keys():
    assert list(CONVERGENCE_DEFINITIONS) == ["first_success", "first_greedy_success", "greedy_window",
                                             "training_window", "stable_steps"]
    allowed = {"steps", "success", "greedy_success"} | set(ConvergenceConfig.model_fields) - {"definition"}
    for function in CONVERGENCE_DEFINITIONS.values():
        assert set(inspect.signature(function).parameters) <= allowed
    assert set(DECIDED_AT_END) == {"stable_steps"}


ROWS = [{"steps": n, "success": ok, "greedy_success": g} for n, ok, g in [
    (100, F, F), (40, T, F), (90, F, T), (20, T, T), (18, T, T), (30, T, F), (18, T, T), (18, T, T), (19, T, T),
]]


def test_convergence_summary_gives_every_definition_and_its_parameters():
    params = ConvergenceConfig(definition="training_window", window=3, fraction=0.6, tolerance=0.1)
    assert convergence_summary(ROWS, params) == {
        "definition": "training_window", "window": 3, "fraction": 0.6, "tolerance": 0.1,
        "episodes": {"first_success": 2, "first_greedy_success": 3, "greedy_window": 3, "training_window": 2,
                     # near 18 (at most 19.8 steps): episodes 5, 7, 8, 9; windows of 3 from 5 on hold >= 2 of 3
                     "stable_steps": 5},
    }


def test_convergence_episodes_leaves_out_definitions_whose_columns_are_missing():
    # An old sweep stored only the steps and greedy success curves.
    columns = {"steps": [r["steps"] for r in ROWS], "greedy_success": [r["greedy_success"] for r in ROWS]}
    assert convergence_episodes(columns, ConvergenceConfig(window=3)) == {"first_greedy_success": 3,
                                                                          "greedy_window": 3}


@pytest.mark.parametrize("definition", sorted(set(CONVERGENCE_DEFINITIONS) - DECIDED_AT_END))
def test_convergence_watch_agrees_with_the_definition_after_every_episode(definition):
    params = ConvergenceConfig(definition=definition, window=4, fraction=0.75)
    rng = np.random.default_rng(0)
    for _ in range(200):
        flags = rng.random((int(rng.integers(0, 12)), 2)) < rng.random()
        rows = [{"steps": 16, "success": bool(a), "greedy_success": bool(b)} for a, b in flags]
        watch = ConvergenceWatch(params)
        for n, row in enumerate(rows, start=1):
            episode = convergence_summary(rows[:n], params)["episodes"][definition]
            assert watch.update(row) == (episode is not None)


def test_convergence_watch_refuses_a_definition_decided_at_the_end():
    with pytest.raises(ValueError, match="stable_steps"):
        ConvergenceWatch(ConvergenceConfig(definition="stable_steps"))


def test_describe_fills_in_the_parameters():
    params = ConvergenceConfig(definition="greedy_window", window=20)
    assert describe(params) == ("the first episode e such that the greedy policy reaches G after each of episodes "
                                "e .. e+19")
    params = ConvergenceConfig(definition="stable_steps", window=10, fraction=0.9, tolerance=0.1)
    assert describe(params) == ("the first episode e from which every window of 10 training episodes has at least "
                                "90% reaching G in at most 1.1 x min_steps steps")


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
