"""The continuous-action world on the paper's maps: a disc robot at a continuous pose."""

from __future__ import annotations

from pathlib import Path
from typing import Any, Literal

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from envs.continuous.geometry import boxes_near, cell_centre, obstacle_boxes, ray_lengths, segments_free
from envs.continuous.kinematics import KINEMATICS, substep_poses, wrap_angle
from envs.continuous.render import draw_world
from envs.continuous.rrt_star import rrt_star
from envs.gridmap import RANDOM_DRAW, GridMap, MapError, load_map, random_map
from envs.gridnav import AGENT, COLLISION_MODES, FREE, GOAL, OBSTACLE

OBSERVATIONS = ("grid", "lidar")
#: (low, high) of each bounded option; ``low`` excluded where `_OPEN_LOW` names it.
BOUNDS: dict[str, tuple[float, float]] = {
    "radius": (0.0, 0.49), "max_speed": (0.0, 10.0), "max_turn_rate": (0.0, 4 * np.pi), "dt": (0.0, 1.0),
    "substeps": (1, 100), "goal_radius": (0.0, 1.0), "n_beams": (3, 360), "lidar_range": (0.0, 100.0),
    "direction_threshold": (0.0, np.pi),
}
_OPEN_LOW = {"radius", "max_speed", "max_turn_rate", "dt", "goal_radius", "lidar_range", "direction_threshold"}
_WHOLE = {"substeps", "n_beams"}
#: Sample budgets of the RRT* waypoint aid (``rrt_waypoints``), 0 meaning off.
WAYPOINT_BUDGETS = (100, 100_000)


def check_option(name: str, value: Any) -> float:
    """``value`` as a number within `BOUNDS`, or a `ValueError` whose sentence starts with ``name``."""
    low, high = BOUNDS[name]
    whole = name in _WHOLE
    if isinstance(value, bool) or not isinstance(value, int | float) or (whole and not isinstance(value, int)):
        kind = "a whole number" if whole else "a number"
        raise ValueError(f"{name} must be {kind} from {low:g} to {high:g}, got {value!r}")
    opening = ">" if name in _OPEN_LOW else ">="
    if not ((value > low if name in _OPEN_LOW else value >= low) and value <= high):  # NaN fails both
        raise ValueError(f"{name} must be {opening} {low:g} and <= {high:g}, got {value!r}")
    return value


class ContinuousNavEnv(gym.Env):
    """A disc robot with continuous actions on a grid map's obstacles, from S's centre to G's.

    ## Description
    Each cell is a 1 x 1 square (`envs.continuous.geometry`: ``x`` along columns, ``y`` along rows, headings in
    radians from ``+x`` towards ``+y``). The robot is a disc of ``radius`` cells at pose ``(x, y, heading)``,
    starting at S's centre heading ``+x``. An action is integrated over ``dt`` seconds in ``substeps`` parts;
    each part is a straight move tested exactly against every obstacle square, so no step, however long, passes
    through a cell corner or a one-cell wall.

    ## Action Space
    ``Box(-1, 1, (2,), float32)``, clipped into it. ``kinematics="unicycle"``: (forward speed, turn rate) as
    fractions of ``max_speed`` (cells/s; negative: backwards) and ``max_turn_rate`` (rad/s).
    ``kinematics="holonomic"``: a velocity ``(vx, vy)`` as a fraction of ``max_speed``, its norm capped at
    ``max_speed``; the heading follows the direction of motion.

    ## Observation Space
    ``observation="grid"``: ``Box(-1, 1, (height * width + 4,), float32)``: the paper's occupancy plane
    (free 0, obstacle -1, goal 0.5, the robot's cell 1), row-major, then ``x / width``, ``y / height``,
    ``cos(heading)``, ``sin(heading)``. ``observation="lidar"``: ``Box(-1, 1, (n_beams + 3,), float32)``: ``n_beams``
    ranges from the robot's centre to the nearest obstacle square or border at equal angles from its heading,
    divided by ``lidar_range`` (1: nothing within range), then the goal's distance over the map's diagonal and
    its bearing from the heading as ``cos``, ``sin``. With ``rrt_waypoints`` (the RRT* waypoint aid: a global
    planner beside the learned controller), 3 more values end either observation: the distance over the diagonal
    and the bearing (``cos``, ``sin``) of the next waypoint of an RRT* path from S to G (`next_waypoint`).

    ## Rewards
    As the paper's (Eq. 4): +1 when the centre comes within ``goal_radius`` of G's centre, -1 when the disc
    touches an obstacle or the border, 0 otherwise.

    ## Termination
    ``terminated`` on the goal (``info["is_success"]``) and, with ``on_collision="terminate"``, on a collision
    (``info["collision"]``); with ``"stay"`` the robot goes back to its pose before the step and the episode
    goes on. ``truncated`` only from the time limit.

    ``info``, of one type from ``reset`` on: ``position`` ((x, y) floats), ``heading`` (rad, in [-pi, pi)),
    ``steps``, ``path_length`` (cells travelled), ``heading_change`` (total absolute heading change, rad),
    ``direction_changes`` (times the heading drifted more than ``direction_threshold`` rad from where it was at
    the last change: a right-angle turn counts 1 at the default pi/4, as a grid turn does), ``is_success`` and
    ``collision``; ``turns`` repeats ``direction_changes`` under the grid's name, so code that reads a grid
    episode's turns reads these.

    ## Registered Configurations
    ``GridNav-Continuous-M1-v0``, ``GridNav-Continuous-M2-v0`` (maps M1, M2) and ``GridNav-Continuous-v0``
    (any map via ``map=``, ``random:`` maps included), ``max_episode_steps=500``.

    Args:
        map: a `GridMap`, a built-in name, a file path, map text, ``random:HxW:DENSITY:SEED``, or
            ``random:HxW:DENSITY`` (a fresh map at each reset).
        kinematics: ``"unicycle"`` or ``"holonomic"``.
        observation: ``"grid"`` or ``"lidar"``.
        radius: the robot's radius in cells, in (0, 0.49]: below half a cell every one-cell corridor of a solvable
            map is open, so S and G are always reachable.
        max_speed: cells per second, in (0, 10].
        max_turn_rate: rad per second (unicycle), in (0, 4 pi].
        dt: seconds per step, in (0, 1].
        substeps: parts of a step, 1 to 100 (they bound how far a unicycle's chords leave its arc).
        goal_radius: cells, in (0, 1].
        on_collision: ``"terminate"`` or ``"stay"``.
        n_beams: lidar beams, 3 to 360.
        lidar_range: cells, in (0, 100].
        direction_threshold: rad, in (0, pi].
        rrt_waypoints: the RRT* sample budget of the waypoint aid, 100 to 100,000, or 0 (off, the default). The
            path is planned once per map (seed 0 on a fixed map, refused when RRT* finds none in the budget; from
            the episode's generator on a map drawn at reset, falling back to G's centre when it finds none).
        render_mode: ``"rgb_array"`` or None.
        cell_pixels: side of a cell in images, in pixels.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 8}

    def __init__(
        self,
        map: GridMap | str | Path = "m1",  # noqa: A002 - the public keyword of gymnasium.make
        kinematics: Literal["unicycle", "holonomic"] = "unicycle",
        observation: Literal["grid", "lidar"] = "grid",
        radius: float = 0.25,
        max_speed: float = 2.0,
        max_turn_rate: float = np.pi,
        dt: float = 0.25,
        substeps: int = 4,
        goal_radius: float = 0.5,
        on_collision: Literal["terminate", "stay"] = "terminate",
        n_beams: int = 16,
        lidar_range: float = 5.0,
        direction_threshold: float = np.pi / 4,
        rrt_waypoints: int = 0,
        render_mode: str | None = None,
        cell_pixels: int = 32,
    ) -> None:
        for name, allowed in (("kinematics", KINEMATICS), ("observation", OBSERVATIONS),
                              ("on_collision", COLLISION_MODES)):
            if locals()[name] not in allowed:
                raise ValueError(f"{name} must be one of {allowed}, got {locals()[name]!r}")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be one of {self.metadata['render_modes']}, got {render_mode!r}")
        if isinstance(cell_pixels, bool) or not isinstance(cell_pixels, int) or not 2 <= cell_pixels <= 256:
            raise ValueError(f"cell_pixels must be a whole number from 2 to 256, got {cell_pixels!r}")
        values = {"radius": radius, "max_speed": max_speed, "max_turn_rate": max_turn_rate, "dt": dt,
                  "substeps": substeps, "goal_radius": goal_radius, "n_beams": n_beams,
                  "lidar_range": lidar_range, "direction_threshold": direction_threshold}
        for name, value in values.items():
            check_option(name, value)
        low, high = WAYPOINT_BUDGETS
        if isinstance(rrt_waypoints, bool) or not isinstance(rrt_waypoints, int) or \
                not (rrt_waypoints == 0 or low <= rrt_waypoints <= high):
            raise ValueError(f"rrt_waypoints must be 0 (off) or a whole number from {low} to {high}, got "
                             f"{rrt_waypoints!r}")
        self.rrt_waypoints = rrt_waypoints
        self.kinematics, self.observation, self.on_collision = kinematics, observation, on_collision
        self.radius, self.max_speed, self.max_turn_rate = float(radius), float(max_speed), float(max_turn_rate)
        self.dt, self.substeps, self.goal_radius = float(dt), int(substeps), float(goal_radius)
        self.n_beams, self.lidar_range = int(n_beams), float(lidar_range)
        self.direction_threshold = float(direction_threshold)
        self.render_mode, self.cell_pixels = render_mode, cell_pixels
        draw = RANDOM_DRAW.match(map) if isinstance(map, str) else None
        #: (height, width, density) of a map drawn afresh at each reset, or None for one fixed map.
        self.map_draw = (int(draw[1]), int(draw[2]), float(draw[3])) if draw else None
        try:
            grid = random_map(*self.map_draw, seed=0) if self.map_draw else load_map(map)
        except MapError:
            raise
        except ValueError as exc:  # random_map's own checks (size, density): a bad map option
            raise MapError(f"{map}: {exc}.") from None
        self._use_map(grid)
        if self.rrt_waypoints and len(self.waypoints) == 2 and self.map_draw is None:
            raise ValueError(f"rrt_waypoints: RRT* found no path on {grid.source} within {self.rrt_waypoints} "
                             "samples; give it more")
        self.action_space = spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
        size = (grid.height * grid.width + 4 if observation == "grid" else self.n_beams + 3) + 3 * bool(rrt_waypoints)
        self.observation_space = spaces.Box(-1.0, 1.0, shape=(size,), dtype=np.float32)
        self._beams = np.linspace(0.0, 2 * np.pi, self.n_beams, endpoint=False)
        self._start_episode()

    def _use_map(self, grid: GridMap, plan_seed: int = 0) -> None:
        """Make ``grid`` the map of the episodes to come (its boxes, plane, goal point and, with the waypoint aid,
        the RRT* path planned with ``plan_seed``)."""
        self.grid = grid
        self.boxes = obstacle_boxes(grid)
        self.size = (float(grid.width), float(grid.height))
        self.goal = cell_centre(grid.goal)
        plane = np.where(grid.obstacles, OBSTACLE, FREE).astype(np.float32)
        plane[grid.goal] = GOAL
        self._plane = plane
        self._diagonal = float(np.hypot(*self.size))
        #: The waypoint aid's path (k, 2) from S's centre to G's; S and G alone without the aid or a path.
        self.waypoints = np.array([cell_centre(grid.start), self.goal])
        if self.rrt_waypoints:
            plan = rrt_star(grid, self.radius, samples=self.rrt_waypoints, seed=plan_seed)
            if plan.success:
                self.waypoints = plan.path

    def _start_episode(self) -> None:
        start = cell_centre(self.grid.start)
        self.pose = np.array([start[0], start[1], 0.0])
        self.trajectory: list[tuple[float, float]] = [(float(start[0]), float(start[1]))]
        self.steps, self.path_length, self.heading_change, self.direction_changes = 0, 0.0, 0.0, 0
        self._reference_heading = 0.0

    @property
    def position(self) -> tuple[float, float]:
        """The robot's centre ``(x, y)``."""
        return float(self.pose[0]), float(self.pose[1])

    def goal_distance(self, position: tuple[float, float]) -> float:
        """Straight-line distance from ``position`` to G's centre over the map's diagonal (the shaping
        potential's distance, in [0, 1])."""
        return float(np.hypot(position[0] - self.goal[0], position[1] - self.goal[1])) / self._diagonal

    def next_waypoint(self, position: np.ndarray) -> np.ndarray:
        """The waypoint after the one nearest ``position`` on the aid's path (G's centre after the last): a
        function of the position alone, so the observation stays Markov."""
        nearest = int(np.argmin(np.hypot(*(self.waypoints - position).T)))
        return self.waypoints[min(nearest + 1, len(self.waypoints) - 1)]

    def _towards(self, target: np.ndarray, pose: np.ndarray) -> list[float]:
        """``target``'s distance over the diagonal (at most 1) and bearing from the heading (cos, sin)."""
        offset = target - pose[:2]
        bearing = np.arctan2(offset[1], offset[0]) - pose[2]
        return [min(float(np.hypot(*offset)) / self._diagonal, 1.0), float(np.cos(bearing)), float(np.sin(bearing))]

    def optimum(self) -> dict[str, float]:
        """The optimum a learned path is reported against: ``path_length`` of the disc's exact shortest path
        (`envs.continuous.optimum.shortest_path`, cells), its ``heading_change`` (rad: the arcs it wraps, plus
        the turn from the start heading onto its first segment) and its ``turns``, the direction changes that
        ``info`` would count along its waypoints' segments."""
        from envs.continuous.optimum import shortest_path

        best = shortest_path(self.grid, self.radius)
        directions = np.diff(best.waypoints, axis=0)
        keep = np.hypot(*directions.T) > 1e-9
        headings = np.arctan2(directions[keep, 1], directions[keep, 0])
        turning = float(np.sum(np.abs(wrap_angle(np.diff(np.concatenate([[0.0], headings]))))))
        turns, reference = 0, 0.0
        for heading in headings:
            if abs(float(wrap_angle(heading - reference))) > self.direction_threshold:
                turns, reference = turns + 1, float(heading)
        return {"path_length": best.length, "heading_change": turning, "turns": turns}

    def observation_at(self, pose: np.ndarray) -> np.ndarray:
        """The observation with the robot at ``pose`` (a fresh float32 array)."""
        x, y, heading = pose
        if self.observation == "grid":
            plane = self._plane.copy()
            row = min(int(y), self.grid.height - 1)
            col = min(int(x), self.grid.width - 1)
            plane[row, col] = AGENT
            extra = [x / self.size[0], y / self.size[1], np.cos(heading), np.sin(heading)]
            parts = [plane.ravel(), extra]
        else:
            near = boxes_near(self.boxes, pose[None, :2], self.lidar_range)
            ranges = ray_lengths(pose[:2], heading + self._beams, near, self.size, self.lidar_range)
            parts = [ranges / self.lidar_range, self._towards(self.goal, pose)]
        if self.rrt_waypoints:
            parts.append(self._towards(self.next_waypoint(pose[:2]), pose))
        return np.clip(np.concatenate(parts), -1.0, 1.0).astype(np.float32)

    def _info(self, success: bool = False, collision: bool = False) -> dict[str, Any]:
        return {"position": self.position, "heading": float(wrap_angle(self.pose[2])), "steps": self.steps,
                "path_length": self.path_length, "heading_change": self.heading_change,
                "direction_changes": self.direction_changes, "turns": self.direction_changes,
                "is_success": success, "collision": collision}

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        if self.map_draw is not None:
            try:
                grid = random_map(*self.map_draw, seed=int(self.np_random.integers(2**63 - 1)))
            except ValueError as exc:  # no solvable draw: a density too high for this size
                raise MapError(f"random:{self.map_draw[0]}x{self.map_draw[1]}:{self.map_draw[2]}: {exc}.") from None
            self._use_map(grid, plan_seed=int(self.np_random.integers(2**31)))
        self._start_episode()
        return self.observation_at(self.pose), self._info()

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict]:
        poses = substep_poses(self.pose, action, self.kinematics, self.max_speed, self.max_turn_rate, self.dt,
                              self.substeps)
        points = np.vstack([self.pose[None, :2], poses[:, :2]])
        near = boxes_near(self.boxes, points, self.radius)
        free = segments_free(points[:-1], points[1:], near, self.radius, self.size, slack=0.0)
        self.steps += 1
        n_ok = len(free) if free.all() else int(np.argmin(free))  # substeps before the first contact
        goal_dist = _segment_point_distance(points[: n_ok + 1], self.goal)
        reached = np.nonzero(goal_dist <= self.goal_radius)[0]
        if len(reached):  # the goal is reached before any contact: the step ends with that substep
            poses, collision = poses[: reached[0] + 1], False
        elif n_ok < len(free):
            if self.on_collision == "stay":
                return self.observation_at(self.pose), -1.0, False, False, self._info(collision=True)
            poses, collision = poses[:n_ok], True
        else:
            collision = False
        success = len(reached) > 0
        self._advance(poses)
        reward = 1.0 if success else (-1.0 if collision else 0.0)
        return self.observation_at(self.pose), reward, success or collision, False, self._info(success, collision)

    def _advance(self, poses: np.ndarray) -> None:
        """Move along ``poses`` (k, 3), adding to the path length, heading change and direction changes."""
        previous = self.pose
        for pose in poses:
            self.path_length += float(np.hypot(*(pose[:2] - previous[:2])))
            self.heading_change += abs(float(wrap_angle(pose[2] - previous[2])))
            if abs(float(wrap_angle(pose[2] - self._reference_heading))) > self.direction_threshold:
                self.direction_changes += 1
                self._reference_heading = float(pose[2])
            self.trajectory.append((float(pose[0]), float(pose[1])))
            previous = pose
        self.pose = np.array(previous, dtype=float)

    def render(self) -> np.ndarray | None:
        if self.render_mode != "rgb_array":
            return None
        return draw_world(self.grid, self.pose, self.radius, self.trajectory, self.cell_pixels)


def _segment_point_distance(points: np.ndarray, target: np.ndarray) -> np.ndarray:
    """Distance of ``target`` to each segment ``points[i] -> points[i + 1]``, shape (len(points) - 1,)."""
    a, b = points[:-1], points[1:]
    ab = b - a
    length2 = np.maximum(np.sum(ab * ab, axis=1), 1e-300)
    t = np.clip(np.sum((target - a) * ab, axis=1) / length2, 0.0, 1.0)
    return np.hypot(*(a + t[:, None] * ab - target).T)

