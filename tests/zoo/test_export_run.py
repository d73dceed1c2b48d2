"""``harness export-run``: a finished run in rl-baselines3-zoo's layout, replayed by the zoo's own ``enjoy`` and
``record_video``; the Hub folder that the zoo's ``load_from_hub`` pulls into that layout; the ``zoo`` extra
installs what those scripts import; bad input is one line, exit 2, nothing written."""

from __future__ import annotations

import ast
import importlib.metadata
import json
import os
import re
import shutil
import subprocess
import sys
import tomllib
import zipfile
from collections import OrderedDict
from pathlib import Path

import pandas as pd
import pytest
import yaml
from conftest import REPO

from harness.cli import main
from harness.config.loader import load_config, validate
from harness.run.play import greedy_episode, load_run
from harness.zoo.syntax import ZooLoader, write_ordered

rl_zoo3 = pytest.importorskip("rl_zoo3")
ZOO_DIR = Path(rl_zoo3.__file__).parent
ENV_ID = "GridNav-M2-v0"


def _train(out: Path, config: str, *overrides: str) -> Path:
    words = ["train", config, "--out", str(out)]
    for item in overrides:
        words += ["--set", item]
    assert main(words) == 0
    return out


@pytest.fixture(scope="module")
def dqn_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The paper's DQN (experiments/m2-best.yaml without action masking, with its shaping), 30 episodes."""
    return _train(tmp_path_factory.mktemp("runs") / "dqn", str(REPO / "experiments" / "m2-best.yaml"),
                  "aids.action_masking=false", "budget.episodes=30")


def _greedy(run: Path) -> tuple[int, float, int]:
    """The harness's own greedy rollout of the run: the zoo's episode length it predicts (the steps to the goal
    or the collision, else the time limit), the paper's reward of it and the cells it visits."""
    model, env, config = load_run(run)
    try:
        episode = greedy_episode(model, env, seed=config.seed)
    finally:
        env.close()
    ended = episode.outcome in ("goal", "collision")
    length = episode.steps if ended else config.env.max_episode_steps
    return length, {"goal": 1.0, "collision": -1.0}.get(episode.outcome, 0.0), len(episode.path)


def _zoo(*commands: list[str], cwd: Path) -> list[subprocess.CompletedProcess[str]]:
    """``python -m`` each command, all at once (each spends seconds importing torch and the zoo)."""
    env = {**os.environ, "PYTHONPATH": str(REPO), "CUDA_VISIBLE_DEVICES": "", "MPLBACKEND": "Agg"}
    started = [(words, subprocess.Popen([sys.executable, "-m", *words], cwd=cwd, env=env, text=True,
                                        stdout=subprocess.PIPE, stderr=subprocess.PIPE)) for words in commands]
    done = []
    for words, process in started:
        out, err = process.communicate(timeout=180)
        done.append(subprocess.CompletedProcess(words, process.returncode, out, err))
    return done


def test_the_zoos_enjoy_and_record_video_replay_an_exported_run(dqn_run, tmp_path, capsys):
    assert main(["export-run", str(dqn_run), "--zoo", str(tmp_path / "logs")]) == 0
    printed = capsys.readouterr().out
    folder = tmp_path / "logs" / "dqn" / f"{ENV_ID}_1"
    assert printed.startswith(f"{folder}: the zoo's layout of {dqn_run}")
    assert sorted(str(p.relative_to(folder)) for p in folder.rglob("*")) == [
        "0.monitor.csv", ENV_ID, f"{ENV_ID}.zip", f"{ENV_ID}/args.yml", f"{ENV_ID}/config.yml"]
    assert (folder / f"{ENV_ID}.zip").read_bytes() == (dqn_run / "model.zip").read_bytes()
    length, _, _ = _greedy(dqn_run)
    video = tmp_path / "video"
    enjoy, record = _zoo(
        ["rl_zoo3.enjoy", "--algo", "dqn", "--env", ENV_ID, "-f", "logs", "--gym-packages", "envs", "-n", "50",
         "--no-render", "--device", "cpu"],
        ["harness.zoo.with_envs", "rl_zoo3.record_video", "--algo", "dqn", "--env", ENV_ID, "-f", "logs", "-n", "12",
         "--no-render", "-o", str(video)], cwd=tmp_path)
    assert enjoy.returncode == 0, enjoy.stderr[-2000:]
    lengths = [int(n) for n in re.findall(r"^Episode Length (\d+)$", enjoy.stdout, flags=re.MULTILINE)]
    assert len(lengths) == 50 // length and set(lengths) == {length}  # the harness's greedy path, every time
    assert record.returncode == 0, record.stderr[-2000:]
    clip = video / f"final-model-dqn-{ENV_ID}-step-0-to-step-12.mp4"
    assert clip.is_file() and clip.read_bytes()[4:8] == b"ftyp"  # an MP4 container


def test_the_exported_files_are_what_the_zoos_readers_take(dqn_run, tmp_path, capsys):
    """config.yml and args.yml as the zoo writes them, the environment's options and time limit in both (the
    zoo's record_video reads args.yml only), and the Monitor file SB3's reader takes, row for row."""
    from rl_zoo3.utils import get_saved_hyperparams
    from stable_baselines3.common.monitor import load_results

    assert main(["export-run", str(dqn_run), "--zoo", str(tmp_path)]) == 0
    assert main(["export-run", str(dqn_run), "--zoo", str(tmp_path)]) == 0  # the next run id, as the zoo's train
    assert sorted(p.name for p in (tmp_path / "dqn").iterdir()) == [f"{ENV_ID}_1", f"{ENV_ID}_2"]
    folder = tmp_path / "dqn" / f"{ENV_ID}_2"
    hyperparams, _ = get_saved_hyperparams(str(folder / ENV_ID))
    wanted = {"on_collision": "terminate", "max_episode_steps": 200}
    assert hyperparams["env_kwargs"] == wanted and hyperparams["normalize"] is False
    assert hyperparams["env_wrapper"] == [{"envs.wrappers.PotentialShaping": {"gamma": 0.95, "scale": 1.0}}]
    assert hyperparams["policy_kwargs"] == "dict(net_arch=[128, 128], activation_fn=nn.ReLU)"
    summary = json.loads((dqn_run / "summary.json").read_text())
    assert hyperparams["n_timesteps"] == summary["timesteps"]
    args = yaml.load((folder / ENV_ID / "args.yml").read_text(), Loader=ZooLoader)
    assert (args["env_kwargs"], args["gym_packages"], args["algo"], args["seed"]) == (wanted, ["envs"], "dqn", 0)
    monitor = load_results(str(folder))
    episodes = pd.read_csv(dqn_run / "episodes.csv")
    assert list(monitor["l"]) == list(episodes["steps"]) and list(monitor["r"]) == list(episodes["reward"])
    # SB3's reader adds t_start to t and takes the first file's off again: equal up to float rounding
    assert list(monitor["t"]) == pytest.approx(list(episodes["wall_seconds"]), abs=1e-5)


def test_write_ordered_writes_what_the_zoos_yaml_dump_writes():
    data = {"n_timesteps": 200, "policy": "MlpPolicy", "env_kwargs": {"max_episode_steps": 30, "map": "m2"},
            "env_wrapper": [{"envs.wrappers.PotentialShaping": {"gamma": 0.95}}], "seed": None, "lr": 1e-4}
    zoo = yaml.dump(OrderedDict(sorted(data.items())))  # rl_zoo3's ExperimentManager._save_config
    assert write_ordered(data) == zoo
    assert yaml.load(zoo, Loader=ZooLoader) == data


def test_an_sb3_learners_exported_config_imports_back_to_the_run(tmp_path):
    run = _train(tmp_path / "ppo", str(REPO / "experiments" / "sota" / "m2-ppo.yaml"), "env.n_envs=2",
                 "ppo.n_steps=32", "ppo.batch_size=32", "ppo.n_epochs=1", "budget.timesteps=128",
                 "budget.episodes=null")
    assert main(["export-run", str(run), "--zoo", str(tmp_path / "logs")]) == 0
    saved = tmp_path / "logs" / "ppo" / f"{ENV_ID}_1" / ENV_ID / "config.yml"
    back = tmp_path / "back.yaml"
    assert main(["import-zoo", str(saved), "--env-id", ENV_ID, "--algo", "ppo", "--name", "m2-ppo",
                 "--out", str(back)]) == 0
    trained = load_config(run / "config.yaml")
    steps = json.loads((run / "summary.json").read_text())["timesteps"]
    budget = trained.budget.model_copy(update={"episodes": None, "timesteps": steps})
    assert load_config(back) == trained.model_copy(update={"budget": budget})


def _metadata_of(card: str) -> dict:
    head, _, _ = card.removeprefix("---\n").partition("\n---\n")
    return yaml.safe_load(head)


def test_the_hub_folder_is_what_a_push_uploads_and_the_zoo_pulls_it_back(dqn_run, tmp_path, capsys, monkeypatch):
    hub = tmp_path / "hub"
    assert main(["export-run", str(dqn_run), "--hub", str(hub), "--org", "alice", "--eval-episodes", "3"]) == 0
    assert capsys.readouterr().out.splitlines()[-1] == f"  hf upload alice/dqn-{ENV_ID} {hub} ."
    name = f"dqn-{ENV_ID}"
    assert sorted(p.name for p in hub.iterdir()) == sorted([
        f"{name}.zip", name, "config.json", "config.yml", "args.yml", "env_kwargs.yml", "train_eval_metrics.zip",
        "results.json", "replay.gif", "README.md", "harness-config.yaml"])
    with zipfile.ZipFile(dqn_run / "model.zip") as archive:
        assert sorted(p.name for p in (hub / name).iterdir()) == sorted(archive.namelist())
        data = json.loads(archive.read("data"))
    config_json = json.loads((hub / "config.json").read_text())
    assert config_json.pop("system_info")["Stable-Baselines3"] and config_json == data
    _, reward, cells = _greedy(dqn_run)
    results = json.loads((hub / "results.json").read_text())
    assert (results["mean_reward"], results["std_reward"], results["n_eval_episodes"]) == (reward, 0.0, 3)
    from PIL import Image

    with Image.open(hub / "replay.gif") as gif:
        assert gif.n_frames == cells  # one frame per cell visited (a step that stays adds no new frame)

    card = (hub / "README.md").read_text()
    metadata = _metadata_of(card)
    assert metadata["model-index"][0]["results"][0]["metrics"][0]["value"] == f"{reward:.2f} +/- 0.00"
    hf_sb3 = pytest.importorskip("huggingface_sb3.push_to_hub")
    if hasattr(hf_sb3, "_generate_metadata"):  # the vendored format is huggingface_sb3's
        assert metadata == hf_sb3._generate_metadata("DQN", ENV_ID, reward, 0.0).to_dict()
    summary = json.loads((dqn_run / "summary.json").read_text())
    assert f"| Episodes trained | {summary['episodes']} |" in card
    assert f"| Environment steps | {summary['timesteps']} |" in card
    assert "S...#.....#" in card and "the options `{'on_collision': 'terminate'}` and a time limit of 200" in card
    assert f"python -m rl_zoo3.load_from_hub --algo dqn --env {ENV_ID} -orga alice -f logs/" in card

    import rl_zoo3.load_from_hub as pull
    from huggingface_sb3 import EnvironmentName
    from requests.exceptions import HTTPError
    from rl_zoo3.utils import get_model_path, get_saved_hyperparams

    def from_folder(repo_id: str, filename: str) -> str:  # huggingface_sb3.load_from_hub, without the network
        assert repo_id == f"alice/{name}"
        if not (hub / filename).is_file():
            raise HTTPError(f"404: {filename}")
        return str(hub / filename)

    monkeypatch.setattr(pull, "load_from_hub", from_folder)
    pull.download_from_hub(algo="dqn", env_name=EnvironmentName(ENV_ID), exp_id=0, folder=str(tmp_path / "logs"),
                           organization="alice")
    _, model_path, log_path = get_model_path(0, str(tmp_path / "logs"), "dqn", EnvironmentName(ENV_ID))
    assert Path(model_path).read_bytes() == (dqn_run / "model.zip").read_bytes()
    hyperparams, _ = get_saved_hyperparams(os.path.join(log_path, ENV_ID))
    assert hyperparams["env_kwargs"] == {"on_collision": "terminate", "max_episode_steps": 200}
    assert len(pd.read_csv(Path(log_path) / "0.monitor.csv", skiprows=1)) == summary["episodes"]


def _fake_run(tmp_path: Path, dqn_run: Path, name: str, **data) -> Path:
    """A finished run folder of another config: ``dqn_run``'s files, the config replaced."""
    run = tmp_path / name
    shutil.copytree(dqn_run, run)
    base = load_config(dqn_run / "config.yaml").model_dump(mode="json")
    (run / "config.yaml").write_text(validate({**base, **data}, "test").to_yaml())
    return run


def _refused(words: list[str], capsys) -> str:
    assert main(words) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err
    return err.strip()


def test_bad_input_is_one_line_exit_2_and_nothing_written(dqn_run, tmp_path, capsys):
    logs, hub = tmp_path / "logs", tmp_path / "hub"
    (tmp_path / "empty").mkdir()
    assert _refused(["export-run", str(tmp_path / "empty"), "--zoo", str(logs)], capsys) == \
        f"error: {tmp_path / 'empty'}: not a run folder (no config.yaml)."
    unfinished = tmp_path / "unfinished"
    shutil.copytree(dqn_run, unfinished)
    (unfinished / "summary.json").unlink()
    assert _refused(["export-run", str(unfinished), "--hub", str(hub)], capsys).startswith(
        f"error: {unfinished}: is an unfinished run (no summary.json)")
    qlearning = _fake_run(tmp_path, dqn_run, "qlearning", algo="qlearning")
    assert _refused(["export-run", str(qlearning), "--zoo", str(logs)], capsys).startswith(
        f"error: {qlearning}: algo: qlearning cannot be exported: tabular Q-learning keeps a Q-table")
    masked = _fake_run(tmp_path, dqn_run, "masked", aids={"action_masking": True})
    assert "aids.action_masking: cannot be exported" in _refused(["export-run", str(masked), "--zoo", str(logs)],
                                                                 capsys)
    maskable = _fake_run(tmp_path, dqn_run, "maskable", algo="maskable_ppo", aids={"mask_target": False})
    assert "the zoo has no MaskablePPO" in _refused(["export-run", str(maskable), "--hub", str(hub)], capsys)
    hub.mkdir()
    (hub / "notes.txt").write_text("mine")
    assert _refused(["export-run", str(dqn_run), "--hub", str(hub)], capsys) == \
        f"error: --hub: {hub}: exists and is not empty; give a new or empty folder (nothing was written)."
    assert [p.name for p in hub.iterdir()] == ["notes.txt"]
    assert _refused(["export-run", str(dqn_run), "--zoo", str(logs), "--org", "alice"], capsys) == \
        "error: --org: applies to --hub only (a zoo log folder has no card)."
    (tmp_path / "file").write_text("")
    assert "is a file" in _refused(["export-run", str(dqn_run), "--zoo", str(tmp_path / "file")], capsys)
    assert not logs.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(["empty", "unfinished", "qlearning", "masked",
                                                                 "maskable", "hub", "file"])


def test_an_export_that_fails_midway_leaves_nothing(dqn_run, tmp_path, monkeypatch):
    import harness.zoo.hub as hub_module

    def full_disk(*args, **kwargs):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(hub_module, "write_gif", full_disk)
    assert main(["export-run", str(dqn_run), "--hub", str(tmp_path / "new" / "folders" / "hub")]) == 1
    assert list(tmp_path.iterdir()) == []  # no target, no temporary folder, no folder made for them


def test_with_envs_runs_only_the_zoos_scripts(capsys):
    from harness.zoo.with_envs import main as with_envs

    assert with_envs(["os", "-c", "print(1)"]) == 2
    assert capsys.readouterr().err.startswith("error: os: not one of the zoo's scripts")
    assert with_envs([]) == 2


def _module_imports(path: Path) -> set[str]:
    """The modules a file imports unconditionally at its top level (not inside try, if or a function)."""
    names: set[str] = set()
    for node in ast.parse(path.read_text(encoding="utf-8")).body:
        if isinstance(node, ast.Import):
            names.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module)
    return names


def _zoo_module_file(module: str) -> Path | None:
    """The file of one of the zoo's modules (``rl_zoo3`` itself: its ``__init__.py``), or None for a name that is
    not a module (``from rl_zoo3.utils import ALGOS`` names the module ``rl_zoo3.utils``)."""
    parts = module.split(".")[1:]
    path = ZOO_DIR.joinpath(*parts, "__init__.py") if not parts else ZOO_DIR.joinpath(*parts).with_suffix(".py")
    return path if path.is_file() else None


def _needed_distributions(scripts: list[str]) -> set[str]:
    """The distributions the zoo's ``scripts`` import at their top level, following the zoo's own modules."""
    from packaging.utils import canonicalize_name

    owners = importlib.metadata.packages_distributions()
    seen: set[str] = set()
    todo, needed = list(scripts), set()
    while todo:
        module = todo.pop()
        path = _zoo_module_file(module)
        if module in seen or path is None:
            continue
        seen.add(module)
        for name in _module_imports(path):
            top = name.split(".")[0]
            if top == "rl_zoo3":
                todo.append(name)
            elif top not in sys.stdlib_module_names and top != "__future__":
                needed.update(canonicalize_name(d) for d in owners[top])
    return needed


def _installed_by(requirements: list[str]) -> set[str]:
    """The distributions that installing ``requirements`` brings in, by the installed packages' metadata."""
    from packaging.requirements import Requirement
    from packaging.utils import canonicalize_name

    found: set[str] = set()
    todo = [Requirement(r) for r in requirements]
    done: set[tuple[str, frozenset[str]]] = set()
    while todo:
        requirement = todo.pop()
        key = (canonicalize_name(requirement.name), frozenset(requirement.extras))
        if key in done:
            continue
        done.add(key)
        found.add(key[0])
        for text in importlib.metadata.distribution(requirement.name).requires or []:
            sub = Requirement(text)
            if sub.marker is None or any(sub.marker.evaluate({"extra": e}) for e in requirement.extras or {""}):
                todo.append(sub)
    return found


def test_the_zoo_extra_installs_what_enjoy_record_video_and_record_training_import():
    """Every distribution that the zoo's enjoy, record_video and record_training import (and moviepy, which
    SB3's VecVideoRecorder imports when record_video records) comes with the harness and its ``zoo`` extra."""
    project = tomllib.loads((REPO / "pyproject.toml").read_text(encoding="utf-8"))["project"]
    installed = _installed_by([*project["dependencies"], *project["optional-dependencies"]["zoo"]])
    needed = _needed_distributions(["rl_zoo3.enjoy", "rl_zoo3.record_video", "rl_zoo3.record_training"])
    assert {"requests", "sb3-team-hf-integration", "stable-baselines3", "optuna"} <= needed  # enjoy's load_from_hub
    assert sorted((needed | {"moviepy"}) - installed) == []
