"""Using a run folder: `load_run` rebuilds a run's trained model and its environment from the folder alone, and
``harness play`` rolls the policy out greedily and animates the robot on the map.

Loading a model reads no pickle: the learner is built from the run's ``config.yaml`` as training built it, and
``model.zip``'s parameter files (``policy.pth``...) are read as tensors (``torch.load(weights_only=True)``) into it.
SB3's own ``load`` would also unpickle the ``data`` entry's objects (spaces, schedules, classes), and a pickle runs
whatever code it holds: a run folder from elsewhere could run code by being played. Only with ``trust`` (``harness
play --trust-run-folder``) is a model that the first way cannot read handed to SB3's ``load``.

Animations: GIF with Pillow (already a dependency, through matplotlib: no extra package, no binary) and MP4 with
imageio-ffmpeg (the optional ``video`` extra: a wheel that bundles its own ffmpeg), whose ``write_frames`` takes
the same RGB arrays.
"""

from __future__ import annotations

import inspect
import io
import json
import os
import zipfile
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple

import gymnasium as gym
import numpy as np
import torch

from envs.continuous.render import draw_world
from envs.gridmap import Cell
from envs.gridnav import MOVER_RGB, GridNavEnv
from envs.planning import env_optimum
from envs.world3d import GridNav3DEnv
from harness.config.errors import ConfigError
from harness.config.learner_table import ALGORITHMS
from harness.config.schema import ExperimentConfig
from harness.config.sections import algorithm_class
from harness.core.environment import make_env
from harness.core.greedy import GreedyEvaluator
from harness.core.recorder import argmax_actions
from harness.core.schedules import EpisodeSchedule
from harness.learners.qlearning import tie_keys
from harness.run.run_folder import CONFIG, MODEL, QTABLE, read_config

#: Frames per second of an animation; its last frame is held for `HOLD_LAST_MS`.
FPS = 6
HOLD_LAST_MS = 1500
#: Colour of the cells the robot has visited (RGB), blended over the free-cell white.
TRAIL = (158, 202, 225)
#: Side of one cell in an animation, in pixels: a multiple of 16, so any map gives frames H.264 takes as they are.
CELL_PIXELS = 16
VIDEO_HINT = "MP4 needs imageio-ffmpeg: pip install 'gridnav-harness[video]' (or write a GIF with --gif)."
#: What an SB3 ``model.zip`` may hold as parameter files (``save``'s state dicts and its torch variables).
PARAMETER_FILES = ("policy.pth", "policy.optimizer.pth", "pytorch_variables.pth")
#: Largest parameter file read, bytes uncompressed (the paper's network takes 0.2 MB; a zip bomb takes more).
MAX_PARAMETER_BYTES = 1 << 31
#: The model attributes taken from ``model.zip``'s ``data`` when they are plain JSON numbers there (what the run
#: counted); everything else of the model is the config's.
COUNTERS = ("num_timesteps", "_n_updates", "_n_calls", "_episode_num", "exploration_rate")
TRUST_HINT = ("SB3's own load (--trust-run-folder) unpickles the file's data, which runs whatever code it holds: "
              "only for run folders from a source you trust")


class QTablePolicy:
    """A trained Q-table (``qtable.npy``) behind SB3's ``predict``: the greedy action of an observation.

    A table row is a state of `GreedyEvaluator` (the agent's cell, and heading when the env observes it); an
    observation is matched to its state by its bytes against the evaluator's observation of every state, so no
    cell code is assumed. With ``masked``, the greedy choice is among the moves into free cells, as in training
    with ``aids.action_masking``. Ties between equal Q-values go to the first move, or with ``tie_keys`` to the
    move training's greedy evaluation chose (`harness.learners.qlearning.tie_keys`), so the rollout is the run's
    final greedy path.
    """

    def __init__(self, table: np.ndarray, evaluator: GreedyEvaluator, masked: bool,
                 tie_keys: np.ndarray | None = None) -> None:
        if table.shape != evaluator.blocked.shape:  # (states, actions): 4 moves, 6 on a voxel map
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
        """The Q-values of one observation (4, 6 on a voxel map) (-inf for blocked moves when ``masked``)."""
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


def load_run(run_dir: str | Path, render_mode: str | None = None, trust: bool = False) -> LoadedRun:
    """The trained model of a run folder and the environment it was trained on, rebuilt from ``config.yaml``
    (env id and keyword arguments, the heading channel, the shaping wrapper).

    The model is a `harness.learners.dqn.PaperDQN` (SB3's ``DQN``, masking its greedy choice where the run used
    action masking) from ``model.zip``, the library's own class for an SB3 learner (``PPO``, ``MaskablePPO``...;
    MaskablePPO's ``predict`` takes ``action_masks=env.unwrapped.action_masks()``), or a `QTablePolicy` from
    ``qtable.npy``. All answer ``model.predict(obs, deterministic=True)``. The model is built from the config and
    its parameters read as tensors (`load_sb3_model`): nothing of the folder is unpickled, unless ``trust`` and
    the model cannot be read so (then SB3's own ``load`` reads it, or ``numpy.load`` with pickles allowed).

    Raises:
        ConfigError: when the folder holds no config or no model, or a model that cannot be read without
            unpickling it (and not ``trust``).
    """
    run_dir = Path(run_dir)
    config = read_config(run_dir)
    trained = config
    if render_mode is not None:  # a display option, not a new config: nothing to validate again
        env_config = config.env.model_copy(update={"kwargs": {**config.env.kwargs, "render_mode": render_mode}})
        config = config.model_copy(update={"env": env_config})
    env = make_env(config, str(run_dir / CONFIG))
    try:
        if (run_dir / MODEL).exists() and config.algo != "qlearning":
            model: Any = load_sb3_model(run_dir / MODEL, trained, trust)
        elif (run_dir / QTABLE).exists():
            model = _qtable_policy(run_dir / QTABLE, config, env, trust)
        else:
            raise ConfigError(str(run_dir), "", "holds no trained model (model.zip or qtable.npy).")
    except BaseException:
        env.close()
        raise
    return LoadedRun(model, env, config)


def _qtable_policy(path: Path, config: ExperimentConfig, env: gym.Env, trust: bool) -> QTablePolicy:
    """`QTablePolicy` of a ``qtable.npy``, read without pickles unless ``trust``."""
    try:
        table = np.load(path, allow_pickle=trust)
        keys = tie_keys(config.seed, *table.shape) if config.qlearning.tie_break == "random" else None
        return QTablePolicy(table, GreedyEvaluator(env.unwrapped), config.aids.action_masking, keys)
    except (OSError, EOFError, ValueError, TypeError) as exc:
        raise ConfigError(str(path), "", f"is not a Q-table of this run's map ({exc}).") from None


def build_learner(config: ExperimentConfig) -> Any:
    """The model a run of ``config`` trains, with its initial weights, built as its runner builds it (on
    ``env.n_envs`` environments for an SB3 learner): what a ``model.zip``'s parameters are read into."""
    if not ALGORITHMS[config.algo].sb3:
        from harness.learners.dqn import build_model

        return build_model(config, make_env(config), EpisodeSchedule(config.exploration))
    from stable_baselines3.common.vec_env import DummyVecEnv

    from harness.learners.sb3 import build_model as build_sb3

    return build_sb3(config, DummyVecEnv([lambda: make_env(config)] * config.env.n_envs))


def load_sb3_model(path: Path, config: ExperimentConfig, trust: bool = False) -> Any:
    """The model of a ``model.zip`` that a run of ``config`` wrote: `build_learner`, its parameters read as
    tensors (`read_parameters`), and its `COUNTERS` from the ``data`` entry's plain JSON. With ``trust``, a file
    that cannot be read so goes to SB3's own ``load`` (which unpickles the ``data`` entry); without it, such a
    file is a `ConfigError` naming it."""
    model = build_learner(config)
    state_dicts, variables = model._get_torch_save_params()
    try:
        params = read_parameters(path, [f"{name}.pth" for name in state_dicts])
        model.set_parameters({name: params[f"{name}.pth"] for name in state_dicts}, exact_match=True, device="cpu")
        if variables:  # SB3's load: each torch variable's data, from pytorch_variables.pth
            from stable_baselines3.common.save_util import recursive_setattr

            saved = read_parameters(path, ["pytorch_variables.pth"])["pytorch_variables.pth"]
            for name in variables:
                if saved.get(name) is not None:
                    recursive_setattr(model, f"{name}.data", saved[name].data)
    except ConfigError:
        if not trust:
            raise
        return _sb3_load(path, config)
    except (RuntimeError, ValueError, KeyError, TypeError, AttributeError) as exc:
        if trust:
            return _sb3_load(path, config)
        raise ConfigError(str(path), "", f"holds a network that does not fit the learner of its run's config "
                          f"({exc.__class__.__name__}); {TRUST_HINT}.") from None
    for name, value in _plain_data(path).items():
        if name in COUNTERS and type(value) in (int, float) and hasattr(model, name):
            setattr(model, name, value)
    return model


def _sb3_load(path: Path, config: ExperimentConfig) -> Any:
    """SB3's own ``load`` of a ``model.zip`` (it unpickles the ``data`` entry): only for a trusted folder."""
    if ALGORITHMS[config.algo].sb3:
        return algorithm_class(config.algo).load(path, device="cpu")
    from harness.learners.dqn import PaperDQN

    return PaperDQN.load(path, device="cpu")


def read_parameters(path: Path, names: Sequence[str]) -> dict[str, Any]:
    """The parameter files ``names`` (`PARAMETER_FILES`) of an SB3 ``model.zip``, each read as tensors and
    numbers (``torch.load(weights_only=True)``, as SB3 reads them); the ``data`` entry is not read. `ConfigError`
    naming the file when it is not a zip archive, or lacks one, or one holds more than tensors."""
    try:
        with zipfile.ZipFile(path) as archive:
            listed = {info.filename: info for info in archive.infolist()}
            found = {}
            for name in names:
                info = listed.get(name)
                if info is None:
                    raise ConfigError(str(path), "", f"holds no {name}: not a model SB3 saved; {TRUST_HINT}.")
                if info.file_size > MAX_PARAMETER_BYTES:
                    raise ConfigError(str(path), "", f"its {name} takes {info.file_size} bytes, more than the "
                                      f"{MAX_PARAMETER_BYTES} read.")
                try:
                    found[name] = torch.load(io.BytesIO(archive.read(info)), map_location="cpu", weights_only=True)
                except Exception as exc:  # a parameter file that is not tensors only: not loaded
                    raise ConfigError(str(path), "", f"its {name} holds more than tensors "
                                      f"({exc.__class__.__name__}); {TRUST_HINT}.") from None
            return found
    except (zipfile.BadZipFile, OSError, EOFError) as exc:
        raise ConfigError(str(path), "", f"is not a model SB3 saved (not a zip archive: {exc}).") from None


def check_parameters(path: Path) -> None:
    """Refuse an SB3 ``model.zip`` whose parameter files SB3's ``set_parameters`` (``harness train --from``)
    would not read as tensors alone, or that holds parameter files SB3 does not write: `ConfigError`."""
    try:
        with zipfile.ZipFile(path) as archive:
            names = [n for n in archive.namelist() if n.endswith(".pth")]
    except (zipfile.BadZipFile, OSError, EOFError) as exc:
        raise ConfigError(str(path), "", f"is not a model SB3 saved (not a zip archive: {exc}).") from None
    strange = [n for n in names if n not in PARAMETER_FILES]
    if strange:
        raise ConfigError(str(path), "", f"holds the parameter file {strange[0]!r}, which SB3 does not write: not "
                          "a model SB3 saved.")
    if "policy.pth" not in names:
        raise ConfigError(str(path), "", "holds no policy.pth: not a model SB3 saved.")
    read_parameters(path, names)


def _plain_data(path: Path) -> dict[str, Any]:
    """``model.zip``'s ``data`` entry as JSON (SB3 writes it so, with pickles for objects inside), or {} when it
    holds none or no JSON object; nothing of it is unpickled."""
    try:
        with zipfile.ZipFile(path) as archive:
            info = archive.getinfo("data")
            if info.file_size > MAX_PARAMETER_BYTES:
                return {}
            data = json.loads(archive.read(info))
    except (KeyError, zipfile.BadZipFile, OSError, ValueError, RecursionError):
        return {}
    return data if isinstance(data, dict) else {}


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
    if isinstance(env.action_space, gym.spaces.Box):
        return continuous_episode(model, env, record, seed)
    obs, info = env.reset(seed=seed)
    canvas = canvas_for(env.unwrapped.grid)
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
        # A coverage state also holds the covered cells, which a cell and heading do not show: no loop test there.
        looped = state in seen and ("movers" not in info or "phase" in info) and "coverage" not in info
        outcome = ("goal" if info["is_success"] else "collision" if terminated else "time limit" if truncated
                   else "loop" if looped else None)
        if outcome is not None:
            return Episode(path, outcome, info["steps"], info["turns"], frames)
        seen.add(state)


def continuous_episode(model: Any, env: gym.Env, record: bool = False, seed: int = 0) -> Episode:
    """`greedy_episode` on the continuous world (`envs.continuous`): until the goal, a terminating collision or
    the time limit; ``path`` the robot's positions (x, y), ``turns`` its direction changes, and frames with its
    disc, heading and trajectory."""
    obs, info = env.reset(seed=seed)
    world = env.unwrapped
    path, frames = [_rounded(info["position"])], []
    while True:
        if record:
            frames.append(draw_world(world.grid, world.pose, world.radius, world.trajectory, CELL_PIXELS))
        action, _ = model.predict(obs, deterministic=True)
        obs, _, terminated, truncated, info = env.step(action)
        path.append(_rounded(info["position"]))
        if terminated or truncated:
            if record:
                frames.append(draw_world(world.grid, world.pose, world.radius, world.trajectory, CELL_PIXELS))
            outcome = "goal" if info["is_success"] else "collision" if terminated else "time limit"
            return Episode(path, outcome, info["steps"], info["turns"], frames)


def _rounded(position: tuple[float, float]) -> tuple[float, float]:
    """A continuous position to the millicell, as ``harness play`` prints it."""
    return round(position[0], 3), round(position[1], 3)


def canvas_for(grid: Any) -> GridNavEnv:
    """An ``rgb_array`` env that draws ``grid``: `GridNavEnv`, or `GridNav3DEnv` for a voxel map."""
    kind = GridNav3DEnv if grid.obstacles.ndim == 3 else GridNavEnv
    return kind(map=grid, render_mode="rgb_array", cell_pixels=CELL_PIXELS)


def draw(canvas: GridNavEnv, path: Sequence[Cell], movers: Sequence[Cell] = ()) -> np.ndarray:
    """The map as ``canvas`` renders it (an ``rgb_array`` env), the robot on the last cell of ``path``, the
    cells it visited before shaded, and the movers on their cells ``movers``."""
    if isinstance(canvas, GridNav3DEnv):  # its floors side by side: it draws the path and movers itself
        return canvas.draw_path(path, movers)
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
    canvas = canvas_for(grid)
    cells: list[Cell] = [tuple(int(i) for i in cell) for cell in path]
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
         mp4: str | Path | None = None, trust: bool = False) -> tuple[list[Episode], dict[str, int]]:
    """Greedy rollouts of a run's trained policy; the animation of them all to ``gif`` or ``mp4``. ``trust``:
    `load_run`'s.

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
    model, env, _ = load_run(run_dir, trust=trust)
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
