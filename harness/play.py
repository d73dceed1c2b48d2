"""Using a run folder: `load_run` rebuilds a run's trained model and its environment from the folder alone, and
``harness play`` rolls the policy out greedily and animates the robot on the map.

Animations: GIF with Pillow (already a dependency, through matplotlib: no extra package, no binary) and MP4 with
imageio-ffmpeg (the optional ``video`` extra: a wheel that bundles its own ffmpeg), whose ``write_frames`` takes
the same RGB arrays.
"""

from __future__ import annotations

import inspect
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple

import gymnasium as gym
import numpy as np

from envs.gridmap import Cell
from envs.gridnav import MOVER_RGB, GridNavEnv
from envs.planning import env_optimum
from harness.algos import ALGORITHMS
from harness.algos.qlearning import tie_keys
from harness.config import ExperimentConfig
from harness.environment import make_env
from harness.errors import ConfigError
from harness.greedy import GreedyEvaluator
from harness.recorder import argmax_actions
from harness.run_folder import CONFIG, MODEL, QTABLE, read_config
from harness.sections import algorithm_class

#: Frames per second of an animation; its last frame is held for `HOLD_LAST_MS`.
FPS = 6
HOLD_LAST_MS = 1500
#: Colour of the cells the robot has visited (RGB), blended over the free-cell white.
TRAIL = (158, 202, 225)
#: Side of one cell in an animation, in pixels: a multiple of 16, so any map gives frames H.264 takes as they are.
CELL_PIXELS = 16
VIDEO_HINT = "MP4 needs imageio-ffmpeg: pip install 'gridnav-harness[video]' (or write a GIF with --gif)."


class QTablePolicy:
    """A trained Q-table (``qtable.npy``) behind SB3's ``predict``: the greedy action of an observation.

    A table row is a state of `GreedyEvaluator` (the agent's cell, and heading when the env observes it); an
    observation is matched to its state by its bytes against the evaluator's observation of every state, so no
    cell code is assumed. With ``masked``, the greedy choice is among the moves into free cells, as in training
    with ``aids.action_masking``. Ties between equal Q-values go to the first move, or with ``tie_keys`` to the
    move training's greedy evaluation chose (`harness.algos.qlearning.tie_keys`), so the rollout is the run's
    final greedy path.
    """

    def __init__(self, table: np.ndarray, evaluator: GreedyEvaluator, masked: bool,
                 tie_keys: np.ndarray | None = None) -> None:
        if table.shape != (len(evaluator.states), 4):
            raise ValueError(f"the Q-table has shape {table.shape}, the map has {len(evaluator.states)} states")
        self.table = table
        self.evaluator = evaluator
        self.masked = masked
        self._actions = argmax_actions(table, evaluator.blocked if masked else None, tie_keys)
        # With movers, two phases can show the same cells (a patrol passes a cell both ways): the phase decides.
        self._rows = {(np.ascontiguousarray(obs).tobytes(), phase): i
                      for i, (obs, phase) in enumerate(zip(evaluator.observations, evaluator.phases, strict=True))}
        self._dtype = evaluator.observations.dtype

    def state(self, observation: np.ndarray, phase: int = 0) -> int:
        """The table row of one observation at the movers' ``phase`` (``info["phase"]``; 0 without movers)."""
        return self._rows[(np.ascontiguousarray(observation, dtype=self._dtype).tobytes(), phase)]

    def q_values(self, observation: np.ndarray, phase: int = 0) -> np.ndarray:
        """The 4 Q-values of one observation (-inf for blocked moves when ``masked``)."""
        row = self.state(observation, phase)
        q = self.table[row].astype(np.float64)
        return np.where(self.evaluator.blocked[row], -np.inf, q) if self.masked else q

    def predict(self, observation: np.ndarray, state: Any = None, episode_start: Any = None,
                deterministic: bool = True, phase: int = 0) -> tuple[np.ndarray, Any]:
        """SB3's signature (and the movers' ``phase``); always the greedy action (a table keeps no exploration
        state)."""
        return np.asarray(int(self._actions[self.state(observation, phase)])), state


class LoadedRun(NamedTuple):
    """What `load_run` returns: the trained model, the run's environment, and the run's config."""

    model: Any
    env: gym.Env
    config: ExperimentConfig


def load_run(run_dir: str | Path, render_mode: str | None = None) -> LoadedRun:
    """The trained model of a run folder and the environment it was trained on, rebuilt from ``config.yaml``
    (env id and keyword arguments, the heading channel, the shaping wrapper).

    The model is a `harness.algos.dqn.PaperDQN` (SB3's ``DQN``, masking its greedy choice where the run used
    action masking) from ``model.zip``, the library's own class for an SB3 learner (``PPO``, ``MaskablePPO``...;
    MaskablePPO's ``predict`` takes ``action_masks=env.unwrapped.action_masks()``), or a `QTablePolicy` from
    ``qtable.npy``. All answer ``model.predict(obs, deterministic=True)``.

    Raises:
        ConfigError: when the folder holds no config or no model.
    """
    run_dir = Path(run_dir)
    config = read_config(run_dir)
    if render_mode is not None:  # a display option, not a new config: nothing to validate again
        env_config = config.env.model_copy(update={"kwargs": {**config.env.kwargs, "render_mode": render_mode}})
        config = config.model_copy(update={"env": env_config})
    env = make_env(config, str(run_dir / CONFIG))
    if (run_dir / MODEL).exists() and ALGORITHMS[config.algo].sb3:
        model: Any = algorithm_class(config.algo).load(run_dir / MODEL, device="cpu")
    elif (run_dir / MODEL).exists():
        from harness.algos.dqn import PaperDQN

        model = PaperDQN.load(run_dir / MODEL, device="cpu")
    elif (run_dir / QTABLE).exists():
        table = np.load(run_dir / QTABLE)
        keys = tie_keys(config.seed, len(table)) if config.qlearning.tie_break == "random" else None
        model = QTablePolicy(table, GreedyEvaluator(env.unwrapped), config.aids.action_masking, keys)
    else:
        env.close()
        raise ConfigError(str(run_dir), "", "holds no trained model (model.zip or qtable.npy).")
    return LoadedRun(model, env, config)


@dataclass(frozen=True)
class Episode:
    """A greedy rollout: ``path`` the visited cells from S; ``outcome`` goal, collision, loop or time limit;
    ``steps`` and ``turns`` as the environment counts them; ``frames`` the RGB images, when recorded."""

    path: list[Cell]
    outcome: str
    steps: int
    turns: int
    frames: list[np.ndarray]


def greedy_episode(model: Any, env: gym.Env, record: bool = False, seed: int = 0) -> Episode:
    """Roll ``model`` out greedily on ``env`` from its start (reset with ``seed``) until the goal, a terminating
    collision, the time limit, or a repeated state (a deterministic policy on a static map would loop for ever;
    with movers the state includes their phase, and random movers never repeat one for sure)."""
    obs, info = env.reset(seed=seed)
    canvas = GridNavEnv(map=env.unwrapped.grid, render_mode="rgb_array", cell_pixels=CELL_PIXELS)
    path: list[Cell] = [info["position"]]
    seen = {(info["position"], info["heading"])}
    frames = [draw(canvas, path, info.get("movers", ()))] if record else []
    masked = "action_masks" in inspect.signature(model.predict).parameters  # MaskablePPO: moves into free cells
    while True:
        masks = {"action_masks": env.unwrapped.action_masks()} if masked else {}
        if isinstance(model, QTablePolicy):  # its state holds the movers' phase, which no observation shows
            masks["phase"] = info.get("phase", 0)
        action, _ = model.predict(obs, deterministic=True, **masks)
        obs, _, terminated, truncated, info = env.step(int(action))
        if info["position"] != path[-1]:
            path.append(info["position"])
        if record:
            frames.append(draw(canvas, path, info.get("movers", ())))
        state = (info["position"], info["heading"], info.get("phase"))
        looped = state in seen and ("movers" not in info or "phase" in info)
        outcome = ("goal" if info["is_success"] else "collision" if terminated else "time limit" if truncated
                   else "loop" if looped else None)
        if outcome is not None:
            return Episode(path, outcome, info["steps"], info["turns"], frames)
        seen.add(state)


def draw(canvas: GridNavEnv, path: Sequence[Cell], movers: Sequence[Cell] = ()) -> np.ndarray:
    """The map as ``canvas`` renders it (an ``rgb_array`` env), the robot on the last cell of ``path``, the
    cells it visited before shaded, and the movers on their cells ``movers``."""
    canvas.position = path[-1]
    image = canvas.render()
    trail = [cell for cell in path[:-1] if tuple(cell) != tuple(path[-1])]  # with movers a path revisits cells
    for (row, col), colour in [*((cell, TRAIL) for cell in trail), *((cell, MOVER_RGB) for cell in movers)]:
        if (row, col) != canvas.grid.goal:
            block = image[row * CELL_PIXELS + 1:(row + 1) * CELL_PIXELS, col * CELL_PIXELS + 1:(col + 1) * CELL_PIXELS]
            block[:] = colour
    return image


def path_frames(grid: Any, path: Sequence[Sequence[int]]) -> list[np.ndarray]:
    """One frame per cell of a recorded path (``summary.json``'s ``final_greedy.path``), the robot moving along
    it."""
    canvas = GridNavEnv(map=grid, render_mode="rgb_array", cell_pixels=CELL_PIXELS)
    cells: list[Cell] = [(int(r), int(c)) for r, c in path]
    return [draw(canvas, cells[: i + 1]) for i in range(len(cells))]


def write_gif(frames: Sequence[np.ndarray], path: Path, fps: int = FPS) -> None:
    """An animated GIF that loops, one frame per step, the last held for `HOLD_LAST_MS`."""
    from PIL import Image

    images = [Image.fromarray(frame) for frame in frames]
    durations = [1000 // fps] * (len(images) - 1) + [HOLD_LAST_MS]
    images[0].save(path, save_all=True, append_images=images[1:], duration=durations, loop=0)


def write_mp4(frames: Sequence[np.ndarray], path: Path, fps: int = FPS) -> None:
    """An H.264 MP4 with imageio-ffmpeg's bundled ffmpeg; `ConfigError` when imageio-ffmpeg is not installed."""
    try:
        import imageio_ffmpeg
    except ImportError:
        raise ConfigError("--mp4", "", VIDEO_HINT) from None
    height, width = frames[0].shape[:2]
    hold = [frames[-1]] * max(0, HOLD_LAST_MS * fps // 1000 - 1)
    writer = imageio_ffmpeg.write_frames(str(path), (width, height), fps=fps, macro_block_size=1,
                                         ffmpeg_log_level="error")
    writer.send(None)
    for frame in [*frames, *hold]:
        writer.send(np.ascontiguousarray(frame))
    writer.close()


def play(run_dir: str | Path, episodes: int = 1, gif: str | Path | None = None,
         mp4: str | Path | None = None) -> tuple[list[Episode], dict[str, int]]:
    """Greedy rollouts of a run's trained policy; the animation of them all to ``gif`` or ``mp4``.

    Returns the episodes and the planner's optimum (``path_length``, ``turns``) on the run's map.
    """
    if episodes < 1:
        raise ConfigError("--episodes", "", "must be >= 1.")
    for flag, target in (("--gif", gif), ("--mp4", mp4)):
        if target is not None:
            check_output(flag, Path(target))
    if mp4 is not None:
        try:
            import imageio_ffmpeg  # noqa: F401 - fail before the rollout, not after
        except ImportError:
            raise ConfigError("--mp4", "", VIDEO_HINT) from None
    model, env, _ = load_run(run_dir)
    try:
        done = [greedy_episode(model, env, record=gif is not None or mp4 is not None) for _ in range(episodes)]
        best = env_optimum(env.unwrapped)
    finally:
        env.close()
    frames = [frame for episode in done for frame in episode.frames]
    for flag, target, write in (("--gif", gif, write_gif), ("--mp4", mp4, write_mp4)):
        if target is not None:
            try:
                write(frames, Path(target))
            except OSError as exc:  # checked before the rollout, but the disk may still refuse (full, quota)
                raise ConfigError(flag, str(target), f"cannot write it ({exc.strerror or exc}).") from None
    return done, best


def check_output(flag: str, path: Path) -> None:
    """Refuse, before any rollout, an animation file whose folder does not exist or cannot be written, or that
    is a folder: `ConfigError` naming the option and the path."""
    folder = path.parent
    if path.is_dir():
        raise ConfigError(flag, str(path), "is a folder; give the animation's file name.")
    if not folder.is_dir():
        raise ConfigError(flag, str(path), f"its folder {folder} does not exist; create it or choose another "
                          "path.")
    if not os.access(folder, os.W_OK):
        raise ConfigError(flag, str(path), f"its folder {folder} is not writable; choose another path.")
