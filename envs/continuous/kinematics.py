"""Robot kinematics of the continuous world: a pose ``(x, y, heading)`` moved by one action over ``dt`` seconds.

Units: cells, seconds, radians (the frame of `envs.continuous.geometry`). Actions are the normalised ``[-1, 1]``
pairs SB3's policies emit, clipped into that box first.
"""

from __future__ import annotations

import numpy as np

KINEMATICS = ("unicycle", "holonomic")


def substep_poses(pose: np.ndarray, action: np.ndarray, kinematics: str, max_speed: float,
                  max_turn_rate: float, dt: float, substeps: int) -> np.ndarray:
    """The poses at the end of each of ``substeps`` equal parts of ``dt``, shape (substeps, 3).

    ``unicycle``: ``action = (v, w)``, forward speed ``v * max_speed`` (cells/s, negative backwards) and turn rate
    ``w * max_turn_rate`` (rad/s); each substep turns about its midpoint heading, so the chords between substep
    poses stay within ``max_speed * dt * (max_turn_rate * dt / substeps) / 8`` cells of the true arc.
    ``holonomic``: ``action = (vx, vy)``, a velocity of ``max_speed`` times it, its norm capped at
    ``max_speed``; the heading becomes the direction of motion (unchanged when standing still).
    """
    a = np.clip(np.asarray(action, dtype=float).reshape(2), -1.0, 1.0)
    h = dt / substeps
    k = np.arange(1, substeps + 1)
    x, y, heading = (float(v) for v in pose)
    if kinematics == "unicycle":
        speed, rate = a[0] * max_speed, a[1] * max_turn_rate
        headings = heading + rate * h * k
        mids = headings - 0.5 * rate * h
        xs = x + np.cumsum(speed * h * np.cos(mids))
        ys = y + np.cumsum(speed * h * np.sin(mids))
        return np.stack([xs, ys, headings], axis=1)
    velocity = a * max_speed
    norm = float(np.hypot(*velocity))
    if norm > max_speed:
        velocity *= max_speed / norm
    moving = norm > 1e-9
    new_heading = float(np.arctan2(velocity[1], velocity[0])) if moving else heading
    xs, ys = x + velocity[0] * h * k, y + velocity[1] * h * k
    return np.stack([xs, ys, np.full(substeps, new_heading)], axis=1)


def wrap_angle(angle: np.ndarray | float) -> np.ndarray | float:
    """``angle`` in ``[-pi, pi)``."""
    return (np.asarray(angle) + np.pi) % (2 * np.pi) - np.pi
