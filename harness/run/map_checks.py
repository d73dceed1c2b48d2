"""Checks of a map that its environment builds without complaint but a run could not use: patrols the harness
does not take, the movers' (cell, step) pairs beyond `harness.config.limits.MAX_SPACE_TIME_STATES`, and random
maps at a density that cannot be drawn reliably. Used by the pre-flight checks (`harness.run.preflight`) for the
training map and by the held-out evaluation (`harness.run.evaluation`) for each of its maps."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from harness.config import limits
from harness.config.errors import ConfigError


def short_list(values: Sequence[Any]) -> str:
    return str(list(values)) if len(values) <= 6 else f"[{', '.join(map(str, values[:6]))}, ...]"


def check_movers(env: Any, source: str) -> None:
    """Refuse training with movers that differ from episode to episode: the greedy evaluation after every
    episode (`harness.core.greedy`) enumerates the states cell x the movers' phase, which needs their trajectories
    known (patrols from the map file). Random movers can be judged by ``evaluation:`` episodes instead."""
    if getattr(env, "n_movers", 0) and env.mover_schedule is None:
        key = "env.kwargs.mover_rule" if env.mover_rule == "random" else "env.kwargs.n_movers"
        raise ConfigError(source, key, "training needs movers that are the same in every episode (mover_rule "
                          "patrol, one '; patrol:' line per mover in the map file, on a fixed map): the greedy "
                          "evaluation after each episode follows their known trajectories.")


def check_space_time(env: Any, source: str, key: str = "env.kwargs.map") -> None:
    """Refuse movers whose known schedule makes more greedy-evaluation states than
    `limits.MAX_SPACE_TIME_STATES` (free cells x the schedule's period x the headings observed): the greedy
    evaluation enumerates every state and the space-time planner searches the (cell, step) pairs, so the product
    bounds their time and memory (the period itself is bounded by the environment,
    `envs.movers.MAX_SCHEDULE_PERIOD`)."""
    schedule = getattr(env, "mover_schedule", None) if getattr(env, "n_movers", 0) else None
    if schedule is None:
        return
    cells, period, headings = len(env.grid.free_cells()), len(schedule), 5 if env.observe_heading else 1
    states = cells * period * headings
    if states > limits.MAX_SPACE_TIME_STATES:
        times = " x 5 headings" if headings > 1 else ""
        raise ConfigError(source, key, f"{env.grid.source}: its {cells} free cells at each of the {period} steps of "
                          f"the movers' common period{times} make {states} states; at most "
                          f"{limits.MAX_SPACE_TIME_STATES} are allowed (the greedy evaluation visits each, and the "
                          "space-time planner each (cell, step) pair): use a smaller map or patrols with a shorter "
                          "common period.")


def solvable_draws(height: int, width: int, density: float) -> int:
    """How many of `limits.DRAW_SAMPLE` maps drawn as `envs.random_map` draws them (each cell but S and G an
    obstacle with probability ``density``, from a generator seeded 0) have a path from S (top left) to G (bottom
    right), counting up to `limits.DRAW_SOLVABLE_NEEDED` at most (it stops there)."""
    from scipy import ndimage  # connected components in C: a thousand 316x316 draws in 2 s

    rng = np.random.default_rng(0)
    solvable = 0
    for _ in range(limits.DRAW_SAMPLE):
        obstacles = rng.random((height, width)) < density
        obstacles[0, 0] = obstacles[-1, -1] = False
        labels, _ = ndimage.label(~obstacles)  # 4-connected, as the robot moves
        solvable += bool(labels[0, 0] == labels[-1, -1])
        if solvable >= limits.DRAW_SOLVABLE_NEEDED:
            break
    return solvable


def check_random_draw(env: Any, source: str, key: str = "env.kwargs.map") -> None:
    """Refuse a map drawn at each reset (``random:HxW:DENSITY``) at a density where too few draws are solvable
    for every reset to find one (`limits.DRAW_SAMPLE`), before training meets a reset that finds none."""
    draw = getattr(env, "map_draw", None)
    if draw is None:
        return
    height, width, density = draw
    solvable = solvable_draws(height, width, density)
    if solvable < limits.DRAW_SOLVABLE_NEEDED:
        raise ConfigError(source, key, f"random:{height}x{width}:{density}: only {solvable} of "
                          f"{limits.DRAW_SAMPLE} maps drawn at this density have a path from S to G; at least "
                          f"{limits.DRAW_SOLVABLE_NEEDED} are needed for the draw at every reset (up to 1000 "
                          f"tries) to find one: lower the density ({limits.RELIABLE_DENSITY} or less draws "
                          "reliably on square maps of every size).")


def check_map_bounds(env: Any, source: str, key: str = "env.kwargs.map") -> None:
    """The checks of a map that its environment builds without complaint but a run could not use: the movers'
    (cell, step) pairs (`check_space_time`) and the density of maps drawn at reset (`check_random_draw`)."""
    check_space_time(env, source, key)
    check_random_draw(env, source, key)
