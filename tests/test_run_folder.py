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

from harness.train import RunResult, train

REPO = Path(__file__).resolve().parents[1]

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
    from harness.algos.dqn import PaperDQN
    from harness.environment import make_env
    from harness.train import resolve

    config, _ = resolve(run_dir / "config.yaml")
    obs, _ = make_env(config).reset(seed=0)
    trained = PaperDQN.load(run_dir / "model.zip", device="cpu")
    with torch.no_grad():
        expected = trained.q_net(torch.as_tensor(obs[None])).numpy()[0]
    np.testing.assert_allclose(out["first_q"], expected, rtol=1e-6)
