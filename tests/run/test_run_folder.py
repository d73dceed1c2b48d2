"""A run folder used the way outside tools use it: SB3's own ``DQN.load`` in a Python without ``harness``,
`harness.load_run`, and ``harness play``."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml
from conftest import REPO
from PIL import Image

import harness
from harness.cli import main
from harness.config.errors import ConfigError
from harness.config.loader import validate
from harness.run.train import RunResult, train

#: Runs in ``python -I`` (no script folder, no PYTHONPATH, no user site) with ``harness`` made unimportable by a
#: meta-path finder that refuses it; ``envs`` stays importable, as for anyone who installed the environments.
#: Prints the greedy rollout (with the env's own action masks) of ``DQN.load(argv[1])`` on the env that
#: ``config.yaml`` (argv[2]) names, and the Q-values of the first observation.
CLEAN_LOAD = """
import importlib.abc, json, sys

class NoHarness(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name == "harness" or name.startswith("harness."):
            raise ModuleNotFoundError(f"No module named {name!r}", name=name)
        return None

sys.meta_path.insert(0, NoHarness())
try:
    import harness  # noqa: F401
except ModuleNotFoundError:
    pass
else:
    raise SystemExit("harness is importable")

import gymnasium as gym, numpy as np, torch, yaml
import envs  # noqa: F401 - registers GridNav-*
from stable_baselines3 import DQN

model = DQN.load(sys.argv[1], device="cpu")
config = yaml.safe_load(open(sys.argv[2], encoding="utf-8"))
env = gym.make(config["env"]["id"], **config["env"]["kwargs"])
obs, info = env.reset(seed=0)
first_q = model.q_net(torch.as_tensor(obs[None])).detach().numpy()[0].tolist()
path, done = [list(info["position"])], False
while not done:
    with torch.no_grad():
        q = model.q_net(torch.as_tensor(obs[None]))[0]
    q[~torch.as_tensor(env.unwrapped.action_masks())] = -torch.inf
    obs, _, terminated, truncated, info = env.step(int(q.argmax()))
    path.append(list(info["position"]))
    done = terminated or truncated
print(json.dumps({"success": info["is_success"], "steps": info["steps"], "first_q": first_q,
                  "harness_loaded": "harness" in sys.modules, "policy": type(model.policy).__name__}))
"""


@pytest.fixture(scope="module")
def m2_best(tmp_path_factory: pytest.TempPathFactory) -> RunResult:
    """experiments/m2-best.yaml until its greedy path reaches the goal (window 1, early stop): ~20 episodes."""
    result = train(REPO / "experiments" / "m2-best.yaml", out=tmp_path_factory.mktemp("m2best") / "run",
                   overrides={"budget.episodes": 80, "convergence.window": 1, "early_stop": True}, progress=False)
    assert result.summary["final_greedy"]["success"], "m2-best did not converge within 80 episodes"
    return result


def test_model_zip_loads_with_plain_sb3_where_harness_cannot_be_imported(m2_best: RunResult) -> None:
    run_dir = m2_best.run_dir
    done = subprocess.run([sys.executable, "-I", "-c", CLEAN_LOAD, str(run_dir / "model.zip"),
                           str(run_dir / "config.yaml")], capture_output=True, text=True, timeout=120, cwd="/")
    assert done.returncode == 0, done.stderr
    out = json.loads(done.stdout.strip().splitlines()[-1])
    assert out["harness_loaded"] is False
    assert out["policy"] == "DQNPolicy"
    assert out["success"] is True
    assert out["steps"] == m2_best.summary["final_greedy"]["path_length"] == 20  # M2's optimum
    # The weights are the trained ones, not a fresh network that happens to find the goal.
    from harness.core.environment import make_env
    from harness.learners.dqn import PaperDQN
    from harness.run.train import resolve

    config, _ = resolve(run_dir / "config.yaml")
    obs, _ = make_env(config).reset(seed=0)
    trained = PaperDQN.load(run_dir / "model.zip", device="cpu")
    with torch.no_grad():
        expected = trained.q_net(torch.as_tensor(obs[None])).numpy()[0]
    np.testing.assert_allclose(out["first_q"], expected, rtol=1e-6)


# --- harness.load_run ---------------------------------------------------------------------------------------

#: A small map on which tabular Q-learning with the heading channel converges within a few dozen episodes.
SMALL_MAP = "S..#\n.#..\n...G\n"


@pytest.fixture(scope="module")
def heading_qlearning(tmp_path_factory: pytest.TempPathFactory) -> RunResult:
    config = validate({"name": "qh", "algo": "qlearning", "budget": {"episodes": 300}, "early_stop": True,
                       "convergence": {"window": 5}, "aids": {"action_masking": True},
                       "env": {"id": "GridNav-v0", "kwargs": {"map": SMALL_MAP, "observe_heading": True,
                                                               "turn_penalty": 0.05, "max_episode_steps": 50}}},
                      "test")
    result = train(config, out=tmp_path_factory.mktemp("qh") / "run", progress=False)
    assert result.summary["final_greedy"]["success"]
    return result


def test_load_run_rebuilds_a_dqn_runs_env_and_model_from_its_folder(m2_best: RunResult) -> None:
    from envs.wrappers import PotentialShaping
    from harness.learners.dqn import PaperDQN

    model, env, config = harness.load_run(m2_best.run_dir)
    assert isinstance(model, PaperDQN) and model.action_masking
    assert config.name == "m2-best" and env.spec.id == "GridNav-M2-v0"
    assert env.spec.max_episode_steps == 200  # m2-best's env.kwargs
    assert isinstance(env, PotentialShaping)  # aids.shaping
    assert env.observation_space == model.observation_space
    obs, _ = env.reset(seed=0)
    action, _ = model.predict(obs, deterministic=True)
    assert int(action) in range(4)


def test_load_run_rebuilds_the_heading_channel_and_wraps_the_q_table(heading_qlearning: RunResult) -> None:
    from harness.run.play import QTablePolicy, greedy_episode

    model, env, _ = harness.load_run(heading_qlearning.run_dir)
    assert isinstance(model, QTablePolicy)
    assert env.observation_space.shape == (2, 3, 4)  # the heading channel of observe_heading
    assert env.unwrapped.turn_penalty == 0.05
    np.testing.assert_array_equal(model.table, np.load(heading_qlearning.run_dir / "qtable.npy"))
    episode = greedy_episode(model, env)
    final = heading_qlearning.summary["final_greedy"]
    assert (episode.outcome, episode.steps, episode.turns) == ("goal", final["path_length"], final["turns"])
    assert [list(c) for c in episode.path] == final["path"]


def test_load_run_of_a_folder_without_a_model_is_a_config_error(tmp_path: Path) -> None:
    (tmp_path / "config.yaml").write_text("name: x\n", encoding="utf-8")
    with pytest.raises(ConfigError, match="holds no trained model"):
        harness.load_run(tmp_path)
    with pytest.raises(ConfigError, match="not a run folder"):
        harness.load_run(tmp_path / "nothing")


# --- harness play ---------------------------------------------------------------------------------------------


def test_play_prints_the_greedy_path_beside_the_optimum_and_writes_a_gif(m2_best: RunResult, tmp_path: Path,
                                                                         capsys: pytest.CaptureFixture) -> None:
    gif = tmp_path / "m2.gif"
    assert main(["play", str(m2_best.run_dir), "--episodes", "2", "--gif", str(gif)]) == 0
    out = capsys.readouterr().out.splitlines()
    final = m2_best.summary["final_greedy"]
    head = (f"episode 1: goal, length 20, turns {final['turns']}; planner optimum: length 20, turns 6")
    assert out[0] == head
    assert out[1] == "  path: " + " ".join(f"({r},{c})" for r, c in final["path"])
    assert out[2] == head.replace("episode 1", "episode 2")
    assert out[-1] == f"animation: {gif}"
    with Image.open(gif) as image:
        assert image.format == "GIF"
        assert image.size == (11 * 16, 11 * 16)
        assert image.n_frames == 2 * 21  # two episodes of 20 moves, each with its start frame
        image.seek(0)
        first = np.asarray(image.convert("RGB"))
        image.seek(20)
        last = np.asarray(image.convert("RGB"))
    assert not np.array_equal(first, last)  # the robot moved


def test_play_writes_an_mp4_with_the_bundled_ffmpeg(heading_qlearning: RunResult, tmp_path: Path) -> None:
    imageio_ffmpeg = pytest.importorskip("imageio_ffmpeg")
    mp4 = tmp_path / "q.mp4"
    assert main(["play", str(heading_qlearning.run_dir), "--mp4", str(mp4)]) == 0
    assert mp4.read_bytes()[4:8] == b"ftyp"
    frames, _ = imageio_ffmpeg.count_frames_and_secs(str(mp4))
    assert frames > heading_qlearning.summary["final_greedy"]["path_length"]


def test_play_mp4_without_imageio_ffmpeg_is_one_error_line(heading_qlearning: RunResult, tmp_path: Path,
                                                           monkeypatch: pytest.MonkeyPatch,
                                                           capsys: pytest.CaptureFixture) -> None:
    monkeypatch.setitem(sys.modules, "imageio_ffmpeg", None)  # import raises ImportError
    assert main(["play", str(heading_qlearning.run_dir), "--mp4", str(tmp_path / "q.mp4")]) == 2
    err = capsys.readouterr().err
    assert err == "error: --mp4: MP4 needs imageio-ffmpeg: pip install 'gridnav-harness[video]' (or write a GIF " \
                  "with --gif).\n"
    assert not (tmp_path / "q.mp4").exists()


def test_every_reader_of_a_run_folder_refuses_a_config_that_breaks_a_rule(m2_best: RunResult, tmp_path: Path,
                                                                         capsys: pytest.CaptureFixture) -> None:
    # One reader (harness.run.run_folder.read_config) for train's resume check, load_run/play and report: a
    # config.yaml edited by hand into one the harness would refuse is refused by all three, naming the key.
    import shutil

    run = tmp_path / "run"
    shutil.copytree(m2_best.run_dir, run)
    text = (run / "config.yaml").read_text(encoding="utf-8")
    (run / "config.yaml").write_text(text.replace("n_envs: 1", "n_envs: 2"), encoding="utf-8")
    for argv in (["report", str(run)], ["play", str(run), "--episodes", "1"]):
        assert main(argv) == 2
        assert f"{run / 'config.yaml'}: env.n_envs: dqn steps one environment" in capsys.readouterr().err
    with pytest.raises(ConfigError, match=r"holds run files without a valid config\.yaml"):
        train(validate(yaml.safe_load(text), "config.yaml"), out=run, progress=False)
