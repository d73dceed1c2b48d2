"""rl-baselines3-zoo interop (``harness import-zoo``, ``harness export-zoo``): each learner the zoo has
round-trips both ways, the zoo's own train runs an exported file, and whatever the zoo writes as Python is read
as data or refused in one line, never evaluated."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path
from typing import Any

import gymnasium as gym
import pandas as pd
import pytest
import yaml
from conftest import REPO

import envs  # noqa: F401 - registers GridNav
from harness.cli import main
from harness.config.learner_table import ALGORITHMS
from harness.config.loader import load_config, validate
from harness.config.registry import ACTIVATIONS
from harness.config.sections import algorithm_class
from harness.zoo.convert import DEFAULT_POLICY, HARNESS_TO_ZOO, ZOO_ALGOS
from harness.zoo.syntax import ZooLoader, parse_expression, parse_schedule

rl_zoo3 = pytest.importorskip("rl_zoo3")
ZOO_HYPERPARAMS = Path(rl_zoo3.__file__).parent / "hyperparams"

#: One config per learner the zoo has, each with values off the library's defaults, a schedule where the class
#: takes one, extra policy keywords, environment options and a time limit.
CONFIGS: dict[str, dict[str, Any]] = {
    "ppo": {"ppo": {"n_steps": 32, "batch_size": 32, "n_epochs": 2, "learning_rate": {"schedule": "linear",
                                                                                        "initial": 0.001},
                    "clip_range": {"schedule": "linear", "initial": 0.2}, "policy_kwargs": {"ortho_init": False}},
            "env": {"n_envs": 2}},
    "a2c": {"a2c": {"n_steps": 5, "ent_coef": 0.01, "learning_rate": {"schedule": "linear", "initial": 0.0007}},
            "env": {"n_envs": 4}, "aids": {"shaping": True, "shaping_scale": 0.5}},
    "dqn_sb3": {"dqn_sb3": {"buffer_size": 500, "learning_starts": 50, "train_freq": [1, "episode"],
                            "exploration_fraction": 0.3, "target_update_interval": 100}},
    "qrdqn": {"qrdqn": {"buffer_size": 500, "learning_starts": 50, "policy_kwargs": {"n_quantiles": 10}}},
    "trpo": {"trpo": {"n_steps": 64, "batch_size": 32, "cg_damping": 0.001}},
    "ars": {"ars": {"n_delta": 2, "delta_std": {"schedule": "linear", "initial": 0.05}}},
}


def config_data(algo: str) -> dict[str, Any]:
    data = {"name": f"rt-{algo}", "algo": algo, "policy": {"net_arch": [32, 16], "activation": "elu"},
            "budget": {"episodes": None, "timesteps": 3000}, **CONFIGS[algo]}
    data["env"] = {"id": "GridNav-M2-v0", "kwargs": {"on_collision": "stay", "step_penalty": 0.01},
                   "max_episode_steps": 60, **data.get("env", {})}
    return data


def write(path: Path, data: Any) -> Path:
    path.write_text(yaml.safe_dump(data, sort_keys=False), encoding="utf-8")
    return path


def test_zoo_names_are_the_zoos_own_classes():
    from rl_zoo3.utils import ALGOS

    for zoo, ours in ZOO_ALGOS.items():
        assert ALGOS[zoo] is algorithm_class(ours)
    zoo_classes = set(ALGOS.values())
    missing = [a for a in ALGORITHMS if a not in HARNESS_TO_ZOO]
    # the paper's DQN, tabular, and a class the zoo lacks; then the zoo's TD3, DDPG and CrossQ (see ZOO_ALGOS)
    assert missing == ["dqn", "qlearning", "maskable_ppo", "td3", "ddpg", "crossq"]
    assert all(not ALGORITHMS[a].sb3 or algorithm_class(a) not in zoo_classes for a in missing[:3])


@pytest.mark.parametrize("algo", sorted(DEFAULT_POLICY))
def test_default_policy_is_the_one_the_library_builds(algo):
    cls = algorithm_class(algo)
    continuous = ALGORITHMS[algo].actions == "box"
    model = cls("MlpPolicy", gym.make("GridNav-Continuous-M1-v0" if continuous else "GridNav-M1-v0"), device="cpu")
    net_arch, activation = DEFAULT_POLICY[algo]
    built = model.policy.net_arch
    # actor-critic learners build one network per head, the Q-networks one list
    assert built == ({"pi": net_arch, "vf": net_arch} if isinstance(built, dict) else net_arch)
    assert model.policy.activation_fn is ACTIVATIONS[activation]


@pytest.mark.parametrize("algo", list(CONFIGS))
def test_export_then_import_gives_the_same_config(tmp_path, algo):
    source = write(tmp_path / "ours.yaml", config_data(algo))
    original = load_config(source)
    hyper, back = tmp_path / "hyperparams.yml", tmp_path / "back.yaml"
    assert main(["export-zoo", str(source), "--out", str(hyper)]) == 0
    entry = yaml.safe_load(hyper.read_text())["GridNav-M2-v0"]
    assert entry["env_kwargs"] == {"on_collision": "stay", "step_penalty": 0.01, "max_episode_steps": 60}
    assert entry["n_timesteps"] == 3000 and entry["policy"] == "MlpPolicy"
    assert parse_expression(entry["policy_kwargs"])["net_arch"] == [32, 16]
    assert main(["import-zoo", str(hyper), "--env-id", "GridNav-M2-v0", "--algo", HARNESS_TO_ZOO[algo],
                 "--name", f"rt-{algo}", "--out", str(back)]) == 0
    assert load_config(back) == original


#: The zoo entry and GridNav id of the learners the zoo has no CartPole-v1 entry for (continuous actions).
ZOO_ENTRY = {"sac": ("Pendulum-v1", "GridNav-Continuous-M1-v0"), "tqc": ("Pendulum-v1", "GridNav-Continuous-M1-v0")}


def _zoo_entry(zoo_algo: str, entry: str = "CartPole-v1") -> dict[str, Any]:
    return yaml.safe_load((ZOO_HYPERPARAMS / f"{zoo_algo}.yml").read_text())[entry]


def _normal(key: str, value: Any) -> Any:
    """A zoo value as data: expressions and schedules parsed, whole floats as ints (``!!float 5e4``)."""
    if key == "policy_kwargs":
        return parse_expression(value)
    if isinstance(value, str) and value.startswith("lin_"):
        return parse_schedule(value)
    return int(value) if isinstance(value, float) and value.is_integer() else value


@pytest.mark.parametrize("zoo_algo", list(ZOO_ALGOS))
def test_zoo_entries_import_then_export_keep_every_key(tmp_path, zoo_algo):
    """The zoo's own CartPole-v1 entry of each learner (Pendulum-v1 for the continuous ones), imported for GridNav
    (its continuous world for those) and exported again: every key it sets comes back with the same value; the
    keys added state the library's defaults."""
    entry, env_id = ZOO_ENTRY.get(zoo_algo, ("CartPole-v1", "GridNav-M1-v0"))
    original = _zoo_entry(zoo_algo, entry)
    ours, hyper = tmp_path / "ours.yaml", tmp_path / "hyper.yml"
    args = ["--env-id", env_id, "--algo", zoo_algo, "--entry", entry]
    assert main(["import-zoo", str(ZOO_HYPERPARAMS / f"{zoo_algo}.yml"), *args, "--out", str(ours)]) == 0
    assert main(["export-zoo", str(ours), "--out", str(hyper)]) == 0
    exported = yaml.safe_load(hyper.read_text())[env_id]
    net_arch, activation = DEFAULT_POLICY[ZOO_ALGOS[zoo_algo]]
    if original.get("policy") == "LinearPolicy":  # ARS: no hidden layer, no output bias
        net_arch = []
        assert parse_expression(exported["policy_kwargs"])["with_bias"] is False
    for key, value in original.items():
        if key == "policy":
            assert exported[key] == "MlpPolicy"
        elif key == "policy_kwargs":
            assert parse_expression(value).items() <= parse_expression(exported[key]).items()
        else:
            assert _normal(key, exported[key]) == _normal(key, value), key
    policy = parse_expression(exported["policy_kwargs"])
    assert policy.get("net_arch") == parse_expression(original.get("policy_kwargs", "{}")).get("net_arch", net_arch)
    assert policy["activation_fn"].value == activation
    assert load_config(ours).budget.episodes is None  # the zoo has only a budget in steps


def test_zoo_trains_an_exported_file_and_its_saved_config_imports_back(tmp_path):
    """``python -m rl_zoo3.train`` on an exported PPO file for 256 steps: its environments take the exported
    options and time limit, its model has our network, and the ``config.yml`` it saves (an OrderedDict) imports
    back to the config that was exported."""
    data = config_data("ppo") | {"aids": {"shaping": True, "shaping_scale": 2.0}}
    data["env"]["max_episode_steps"] = 20
    original = load_config(write(tmp_path / "ours.yaml", data))
    assert main(["export-zoo", str(tmp_path / "ours.yaml"), "--out", str(tmp_path / "hyperparams.yml")]) == 0
    env = {**os.environ, "PYTHONPATH": str(REPO), "CUDA_VISIBLE_DEVICES": ""}
    done = subprocess.run([sys.executable, "-m", "rl_zoo3.train", "--algo", "ppo", "--env", "GridNav-M2-v0",
                           "--gym-packages", "envs", "-conf", "hyperparams.yml", "-n", "256", "--seed", "3",
                           "-f", "logs", "--eval-freq", "-1", "--n-eval-envs", "1", "--device", "cpu"],
                          cwd=tmp_path, env=env, capture_output=True, text=True, timeout=180)
    assert done.returncode == 0, done.stderr[-2000:]
    run = tmp_path / "logs" / "ppo" / "GridNav-M2-v0_1"
    saved = run / "GridNav-M2-v0" / "config.yml"
    assert saved.read_text().startswith("!!python/object/apply:collections.OrderedDict")
    back = tmp_path / "back.yaml"
    assert main(["import-zoo", str(saved), "--env-id", "GridNav-M2-v0", "--algo", "ppo", "--name", "rt-ppo",
                 "--out", str(back)]) == 0
    assert load_config(back) == original
    lengths = pd.concat([pd.read_csv(run / f"{i}.monitor.csv", skiprows=1) for i in range(2)])["l"]
    assert len(lengths) >= 256 // 20 and lengths.max() == 20  # the time limit; "stay": no episode ends on a wall
    from stable_baselines3 import PPO

    model = PPO.load(run / "GridNav-M2-v0.zip", device="cpu")
    from harness.learners.sb3 import build_model

    ours = build_model(original, gym.make("GridNav-M2-v0"))
    shapes = {k: tuple(v.shape) for k, v in ours.policy.state_dict().items()}
    assert {k: tuple(v.shape) for k, v in model.policy.state_dict().items()} == shapes
    assert model.policy.activation_fn is ACTIVATIONS["elu"] and model.policy.ortho_init is False
    assert model.lr_schedule(1.0) == pytest.approx(0.001) and model.lr_schedule(0.25) == pytest.approx(0.00025)


def test_ordered_dict_tag_reads_as_a_mapping_and_other_python_tags_are_refused(tmp_path):
    text = "!!python/object/apply:collections.OrderedDict\n- - - n_timesteps\n    - 1000.0\n  - - n_steps\n    - 16\n"
    assert yaml.load(text, Loader=ZooLoader) == {"n_timesteps": 1000.0, "n_steps": 16}
    with pytest.raises(yaml.YAMLError, match="unsupported YAML tag"):
        yaml.load("!!python/object/apply:os.system ['touch x']\n", Loader=ZooLoader)
    with pytest.raises(yaml.YAMLError, match="duplicate key"):
        yaml.load(text + "  - - n_steps\n    - 8\n", Loader=ZooLoader)


def _import_error(tmp_path, capsys, entry: dict[str, Any], algo: str = "ppo") -> str:
    path = write(tmp_path / "h.yml", {"GridNav-M1-v0": {"n_timesteps": 1000, "policy": "MlpPolicy", **entry}})
    out = tmp_path / "x.yaml"
    assert main(["import-zoo", str(path), "--env-id", "GridNav-M1-v0", "--algo", algo, "--out", str(out)]) == 2
    assert not out.exists()
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1
    return lines[0].removeprefix(f"error: {path}: ")


@pytest.mark.parametrize(("entry", "expected"), [
    ({"policy_kwargs": "__import__('os').system('touch pwned')"}, "GridNav-M1-v0.policy_kwargs: cannot read"),
    ({"policy_kwargs": "dict(net_arch=[64] * 2)"}, "GridNav-M1-v0.policy_kwargs: cannot read"),
    ({"policy_kwargs": "dict(activation_fn=nn.Sigmoid)"}, "the name 'nn.Sigmoid', which is not one the harness"),
    ({"policy_kwargs": "dict(optimizer_class=th.optim.RMSprop)"}, "'th.optim.RMSprop'"),
    ({"policy_kwargs": "dict(net_arch=dict(pi=[64], vf=[32]))"}, "policy_kwargs.net_arch: {'pi': [64], 'vf': [32]}"),
    ({"learning_rate": "cos_0.1"}, "GridNav-M1-v0.learning_rate: cannot read 'cos_0.1'"),
    ({"normalize": True}, "GridNav-M1-v0.normalize: is not taken: VecNormalize"),
    ({"env_wrapper": "gymnasium.wrappers.TimeAwareObservation"}, "GridNav-M1-v0.env_wrapper: is not taken"),
    ({"env_wrapper": [{"envs.wrappers.PotentialShaping": {"gamma": 0.9}}]},
     "GridNav-M1-v0.env_wrapper: envs.wrappers.PotentialShaping's gamma 0.9 is not the learner's gamma 0.99"),
    ({"env_wrapper": [{"envs.wrappers.PotentialShaping": {"gamma": 0.99, "scale": -1}}]},
     "GridNav-M1-v0.env_wrapper.shaping_scale: Input should be greater than 0"),
    ({"policy": "CnnPolicy"}, "GridNav-M1-v0.policy: 'CnnPolicy'"),
    ({"n_stepz": 64}, "GridNav-M1-v0.n_stepz: unknown key: PPO takes no keyword 'n_stepz'"),
    ({"env_kwargs": {"on_colision": "stay"}}, "GridNav-M1-v0.env_kwargs.on_colision: GridNav-M1-v0 does not take"),
    ({"n_timesteps": 1.5}, "GridNav-M1-v0.n_timesteps: must be a whole number"),
    ({"n_envs": 0}, "GridNav-M1-v0.n_envs: "),
])
def test_import_refuses_in_one_line_naming_the_zoo_key(tmp_path, capsys, monkeypatch, entry, expected):
    monkeypatch.chdir(tmp_path)
    assert expected in _import_error(tmp_path, capsys, entry)
    assert not (tmp_path / "pwned").exists()


def test_import_suggests_the_close_key(tmp_path, capsys):
    assert _import_error(tmp_path, capsys, {"n_stepz": 64}).endswith("did you mean GridNav-M1-v0.n_steps?")


def test_import_drops_only_the_listed_logging_key_and_says_so(tmp_path, capsys):
    path = write(tmp_path / "h.yml", {"GridNav-M1-v0": {"n_timesteps": 1000, "normalize": False,
                                                        "monitor_kwargs": "dict(info_keywords=('is_success',))"}})
    assert main(["import-zoo", str(path), "--env-id", "GridNav-M1-v0", "--algo", "a2c"]) == 0
    text = capsys.readouterr().out
    assert "# Zoo keys dropped: monitor_kwargs (it sets what the zoo's Monitor wrapper logs" in text
    config = validate(yaml.safe_load(text), "stdout")
    assert config.algo == "a2c" and config.section == {} and config.budget.timesteps == 1000


@pytest.mark.parametrize(("args", "expected"), [
    (["--algo", "td3"], "error: --algo: td3: the harness does not import the zoo's 'td3' entries"),
    (["--algo", "ppo", "--entry", "Nope-v0"], "Nope-v0: no such entry; the file has GridNav-M1-v0."),
])
def test_import_refuses_an_unknown_algo_or_entry(tmp_path, capsys, args, expected):
    path = write(tmp_path / "h.yml", {"GridNav-M1-v0": {"n_timesteps": 1000}})
    assert main(["import-zoo", str(path), "--env-id", "GridNav-M1-v0", *args]) == 2
    assert expected in capsys.readouterr().err


@pytest.mark.parametrize(("data", "expected"), [
    ({"name": "p", "algo": "dqn"}, "algo: dqn is not a learner of rl-baselines3-zoo"),
    ({"name": "m", "algo": "maskable_ppo", "budget": {"episodes": None, "timesteps": 100}},
     "algo: maskable_ppo is not a learner of rl-baselines3-zoo"),
])
def test_export_refuses_what_the_zoo_cannot_train(tmp_path, capsys, data, expected):
    path = write(tmp_path / "c.yaml", data)
    assert main(["export-zoo", str(path), "--out", str(tmp_path / "h.yml")]) == 2
    assert not (tmp_path / "h.yml").exists()
    assert capsys.readouterr().err.strip().startswith(f"error: {path}: {expected}")


def test_export_reads_a_run_folder_and_states_what_it_leaves_out(tmp_path, capsys):
    config = validate(config_data("qrdqn") | {"budget": {"episodes": 400, "timesteps": 3000}}, "test")
    run = tmp_path / "run"
    run.mkdir()
    (run / "config.yaml").write_text(config.to_yaml())
    assert main(["export-zoo", str(run)]) == 0
    text = capsys.readouterr().out
    assert "python -m rl_zoo3.train --algo qrdqn --env GridNav-M2-v0 --gym-packages envs -conf hyperparams.yml" \
           " --seed 0" in text
    assert "budget.episodes=400 (the zoo stops at n_timesteps only)" in text
    entry = yaml.safe_load(text)["GridNav-M2-v0"]
    assert parse_expression(entry["policy_kwargs"]) == {"net_arch": [32, 16], "activation_fn": parse_expression(
        "nn.ELU"), "n_quantiles": 10}
    out = tmp_path / "h.yml"
    out.write_text("keep")
    assert main(["export-zoo", str(run), "--out", str(out)]) == 2
    assert out.read_text() == "keep" and "exists; pass --overwrite" in capsys.readouterr().err


def test_a_linear_schedule_in_a_section_trains_and_is_saved_with_the_model(tmp_path):
    """The config's form of the zoo's ``lin_0.001`` (``{schedule: linear, initial: 0.001}``) reaches the
    library: ``harness train`` runs it, and ``PPO.load`` of its model gives 0.001 * progress_remaining."""
    from stable_baselines3 import PPO

    from harness.run.train import train

    data = {"name": "sched", "algo": "ppo", "budget": {"episodes": None, "timesteps": 64},
            "ppo": {"n_steps": 16, "batch_size": 16, "n_epochs": 1,
                    "learning_rate": {"schedule": "linear", "initial": 0.001}}}
    train(write(tmp_path / "c.yaml", data), out=tmp_path / "run")
    model = PPO.load(tmp_path / "run" / "model.zip", device="cpu")
    assert [model.lr_schedule(p) for p in (1.0, 0.5, 0.0)] == pytest.approx([0.001, 0.0005, 0.0])


@pytest.mark.parametrize(("value", "problem"), [
    ({"schedule": "cosine", "initial": 0.1}, "a schedule is {schedule: linear, initial: NUMBER}"),
    ({"schedule": "linear", "initial": "big"}, "ppo.learning_rate.initial: must be a finite number > 0"),
])
def test_a_bad_schedule_is_one_error_naming_the_key(value, problem):
    from harness.config.errors import ConfigError

    with pytest.raises(ConfigError, match=re.escape(problem)):
        validate({"name": "x", "algo": "ppo", "ppo": {"learning_rate": value}}, "c.yaml")
    # a schedule only where the class takes one
    with pytest.raises(ConfigError, match=re.escape("dqn_sb3.gamma: must be of type float")):
        validate({"name": "x", "algo": "dqn_sb3", "dqn_sb3": {"gamma": {"schedule": "linear", "initial": 0.9}}}, "c")
