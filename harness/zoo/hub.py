"""``harness export-run RUN --hub DIR``: the folder that a push to the Hugging Face Hub uploads, written without
the network, so that it can be pushed from a machine that has one (``hf upload ORG/NAME DIR .``).

The folder holds what ``huggingface_sb3.package_to_hub`` and the zoo's ``rl_zoo3.push_to_hub.package_to_hub``
write, and so what the zoo's ``rl_zoo3.load_from_hub`` downloads into its layout before ``enjoy`` (``NAME`` is
``<algo>-<env>``, the zoo's ``ModelName``):

- ``NAME.zip`` (the run's ``model.zip``) and ``NAME/``, its entries unzipped;
- ``config.json``: the model's ``data`` entry (JSON, read as text) and ``system_info``, the exporting machine's
  versions (SB3's ``get_system_info``);
- ``config.yml``, ``args.yml``, ``env_kwargs.yml`` and ``train_eval_metrics.zip`` (the Monitor file): the zoo's
  files (`harness.zoo.export_run`);
- ``results.json``: ``mean_reward`` and ``std_reward`` of `N_EVAL_EPISODES` deterministic episodes (SB3's
  ``evaluate_policy``, the paper's unshaped reward, the environment seeded with the run's seed),
  ``is_deterministic``, ``n_eval_episodes``, ``eval_datetime``;
- ``replay.gif``: a greedy episode (``harness play``'s animation; the Hub's own packager records an MP4 with the
  ffmpeg program);
- ``README.md``: the model card, its metadata in huggingface_sb3's format (vendored here: `card_metadata`,
  checked against ``huggingface_sb3`` where it is installed), with the run's results table, the environment's
  description and the commands that load it.

The model is read for the evaluation and the replay as ``harness play`` reads it (`harness.run.play.load_run`):
its parameters as tensors, nothing unpickled.
"""

from __future__ import annotations

import datetime
import inspect
import json
import re
import shutil
import zipfile
from dataclasses import dataclass
from pathlib import Path
from pprint import pformat
from typing import Any

import numpy as np
import yaml

from harness.config.errors import ConfigError
from harness.config.learner_table import ALGORITHMS
from harness.config.schema import ExperimentConfig
from harness.core.environment import make_env
from harness.run.play import greedy_episode, load_run, write_gif
from harness.run.run_folder import CONFIG, MODEL
from harness.zoo.export_run import (
    ExportedRun,
    args_yml,
    check_target_dir,
    config_yml,
    exportable_run,
    monitor_csv,
    staged_folder,
    zoo_env_kwargs,
)

#: Evaluation episodes when none is asked for (``package_to_hub``'s default).
N_EVAL_EPISODES = 10
#: The organization the card's commands name when ``--org`` gives none.
PLACEHOLDER_ORG = "ORG"
#: The run's own ``config.yaml`` in the folder (``harness train`` trains it again).
HARNESS_CONFIG = "harness-config.yaml"
#: Largest entry of a ``model.zip`` unzipped into the folder, bytes (m2-best's largest, its optimizer state, takes
#: 0.27 MB).
MAX_ENTRY_BYTES = 1 << 31


@dataclass(frozen=True)
class Evaluation:
    """``evaluate_policy``'s result: the mean and standard deviation of the episodes' rewards."""

    mean_reward: float
    std_reward: float
    n_eval_episodes: int


def model_name(run: ExportedRun) -> str:
    """``<algo>-<env>``: the zoo's ``ModelName``, the Hub repository's default name and its model file's stem."""
    return f"{run.zoo_algo}-{run.env_name}"


def class_of(config: ExperimentConfig) -> tuple[str, str]:
    """The library and the class name that load the run's model (the paper's DQN: SB3's ``DQN``)."""
    algorithm = ALGORITHMS[config.algo]
    return (algorithm.library, algorithm.class_name) if algorithm.sb3 else ("stable_baselines3", "DQN")


def evaluate(model: Any, config: ExperimentConfig, episodes: int) -> Evaluation:
    """SB3's ``evaluate_policy`` of ``model``, deterministic, on the run's environment without shaping (the paper's
    reward, as the zoo's Monitor inside its wrappers records it), seeded with the run's seed."""
    from stable_baselines3.common.evaluation import evaluate_policy
    from stable_baselines3.common.monitor import Monitor
    from stable_baselines3.common.vec_env import DummyVecEnv

    unshaped = config.model_copy(update={"aids": config.aids.model_copy(update={"shaping": False})})
    env = DummyVecEnv([lambda: Monitor(make_env(unshaped))])
    env.seed(config.seed)
    try:
        mean, std = evaluate_policy(model, env, n_eval_episodes=episodes, deterministic=True)
    finally:
        env.close()
    return Evaluation(float(mean), float(std), episodes)


def card_metadata(class_name: str, env_id: str, evaluation: Evaluation) -> dict[str, Any]:
    """The card's YAML metadata as huggingface_sb3 writes it (``_generate_metadata``: the library, the tags and a
    ``model-index`` with the mean reward)."""
    value = f"{evaluation.mean_reward:.2f} +/- {evaluation.std_reward:.2f}"
    return {"library_name": "stable-baselines3",
            "tags": [env_id, "deep-reinforcement-learning", "reinforcement-learning", "stable-baselines3"],
            "model-index": [{"name": class_name, "results": [{
                "task": {"type": "reinforcement-learning", "name": "reinforcement-learning"},
                "dataset": {"name": env_id, "type": env_id},
                "metrics": [{"type": "mean_reward", "value": value, "name": "mean_reward", "verified": False}]}]}]}


def results_table(summary: dict[str, Any], evaluation: Evaluation) -> str:
    """The run's results (``summary.json``) and the evaluation, as a Markdown table."""
    greedy, best = summary["final_greedy"], summary["optimal"]
    converged = summary.get("convergence_episode")
    rows = [
        ("Episodes trained", summary["episodes"]), ("Environment steps", summary["timesteps"]),
        (f"Converged at episode ({summary.get('convergence_definition')})",
         converged if converged is not None else "not within the budget"),
        ("Training episodes reaching the goal", f"{summary['success_rate']:.1%}"),
        ("Final greedy path", f"{'reaches the goal' if greedy['success'] else 'does not reach the goal'}: "
                              f"{greedy['path_length']} steps, {greedy['turns']} turns"),
        ("Shortest path (planner)", f"{best['path_length']} steps, {best['turns']} turns"),
        ("Q-network / policy parameters", summary.get("param_count")),
        ("Training time", f"{summary['wall_seconds']} s ({summary['fps']} steps/s, CPU "
                          f"{summary.get('versions', {}).get('cpu', 'unknown')})"),
        (f"Mean reward, {evaluation.n_eval_episodes} deterministic episodes",
         f"{evaluation.mean_reward:.2f} +/- {evaluation.std_reward:.2f}"),
    ]
    return "| | |\n|---|---|\n" + "".join(f"| {name} | {value} |\n" for name, value in rows)


def _docstring_sections(cls: type, names: tuple[str, ...]) -> str:
    """The ``## NAME`` sections of ``cls``'s docstring (Gymnasium's environment docstring form), as Markdown."""
    parts = re.split(r"^## ", inspect.getdoc(cls) or "", flags=re.MULTILINE)
    kept = [f"### {p.strip()}" for p in parts if p.split("\n", 1)[0].strip() in names]
    return "\n\n".join(kept).replace("``", "`")


def environment_text(config: ExperimentConfig) -> str:
    """The environment's description (its class's docstring sections) and this run's instance of it: the id,
    the options, the time limit, the spaces and the map."""
    env = make_env(config)
    try:
        described = _docstring_sections(type(env.unwrapped), ("Description", "Rewards", "Termination"))
        grid = env.unwrapped.grid.to_text()
        limit = env.spec.max_episode_steps if env.spec is not None else None
        spaces = f"observation space `{env.observation_space}`, action space `{env.action_space}`"
    finally:
        env.close()
    shaping = f"potential-based, scale {config.aids.shaping_scale}" if config.aids.shaping else "none"
    facts = (f"- `{config.env.id}` with the options `{config.env.kwargs or {}}` and a time limit of {limit} steps\n"
             f"- {spaces}\n- reward shaping while training: {shaping}\n")
    return (f"{described}\n\n### This run's environment\n\n{facts}\nThe map (`S` start, `G` goal, `#` obstacle):"
            f"\n\n```text\n{grid.rstrip()}\n```\n")


def card_text(run: ExportedRun, evaluation: Evaluation, org: str) -> str:
    """The model card (``README.md``): the metadata, then huggingface_sb3's and the zoo's sections (usage with the
    zoo and with SB3, the hyperparameters, the environment's arguments) and the harness's results and
    environment."""
    config, name = run.config, model_name(run)
    library, class_name = class_of(config)
    env_id = config.env.id
    metadata = yaml.safe_dump(card_metadata(class_name, env_id, evaluation), sort_keys=False)
    learner = (f"\nIts learner is the paper's deep Q-learning as the harness trains it ({config.dqn.loss} TD loss, "
               f"exploration decayed per {config.exploration.decay_per}); SB3's `DQN` loads and runs it.\n"
               if config.algo == "dqn" else "")
    kwargs = zoo_env_kwargs(config)
    text = f"""---
{metadata}---

# **{class_name}** Agent playing **{env_id}**

This is a trained model of a **{class_name}** agent playing **{env_id}**, a grid-world path-planning environment
of gridnav-harness, using the [stable-baselines3 library](https://github.com/DLR-RM/stable-baselines3), in the
layout of the [RL Zoo](https://github.com/DLR-RM/rl-baselines3-zoo).
{learner}
![A greedy episode](replay.gif)

## Results

{results_table(run.summary, evaluation)}
## The environment

{environment_text(config)}
## Usage (with SB3 RL Zoo)

The environment comes with gridnav-harness (its `envs` package registers `{env_id}`); install it with its `zoo`
extra, then:

```bash
python -m rl_zoo3.load_from_hub --algo {run.zoo_algo} --env {env_id} -orga {org} -f logs/
python -m rl_zoo3.enjoy --algo {run.zoo_algo} --env {env_id} -f logs/ --gym-packages envs
```

## Usage (with Stable-baselines3)

```python
import gymnasium as gym
from huggingface_sb3 import load_from_hub
from {library} import {class_name}

import envs  # registers {env_id}

model = {class_name}.load(load_from_hub("{org}/{name}", "{name}.zip"))
env = gym.make("{env_id}"{"".join(f", {k}={v!r}" for k, v in kwargs.items())})
```

## Training (with gridnav-harness)

```bash
harness train {HARNESS_CONFIG}
```

## Hyperparameters

The run's resolved config (`{HARNESS_CONFIG}`, its learner's section):

```yaml
{yaml.safe_dump(json.loads(json.dumps(_config_data(config))), sort_keys=False).rstrip()}
```
"""
    if kwargs:
        text += f"\n# Environment Arguments\n```python\n{pformat(kwargs)}\n```\n"
    return text


def _config_data(config: ExperimentConfig) -> dict[str, Any]:
    """The config as ``harness check`` prints it: its learner's section only."""
    return {key: value for key, value in config.model_dump(mode="json").items()
            if key not in ALGORITHMS or key == config.algo}


def _unzip_model(model: Path, folder: Path) -> dict[str, Any]:
    """``model``'s entries into ``folder`` (each a plain file name, as SB3 writes them), and its ``data`` entry
    read as JSON (nothing of it unpickled)."""
    folder.mkdir()
    with zipfile.ZipFile(model) as archive:
        for info in archive.infolist():
            if "/" in info.filename or info.filename in ("", ".", "..") or info.file_size > MAX_ENTRY_BYTES:
                continue  # SB3 writes flat entries only; anything else is not copied
            (folder / info.filename).write_bytes(archive.read(info))
        return json.loads(archive.read("data"))


def write_hub_files(run: ExportedRun, folder: Path, evaluation: Evaluation, frames: list[np.ndarray],
                    org: str) -> None:
    """Every file of the Hub folder (the module's docstring) into ``folder``."""
    import stable_baselines3

    name = model_name(run)
    shutil.copyfile(run.run_dir / MODEL, folder / f"{name}.zip")
    data = _unzip_model(run.run_dir / MODEL, folder / name)
    data["system_info"] = stable_baselines3.get_system_info(print_info=False)[0]
    (folder / "config.json").write_text(json.dumps(data), encoding="utf-8")
    (folder / "config.yml").write_text(config_yml(run), encoding="utf-8")
    (folder / "args.yml").write_text(args_yml(run, "logs"), encoding="utf-8")
    (folder / "env_kwargs.yml").write_text(yaml.safe_dump(zoo_env_kwargs(run.config)), encoding="utf-8")
    with zipfile.ZipFile(folder / "train_eval_metrics.zip", "w", zipfile.ZIP_DEFLATED) as archive:
        archive.writestr("0.monitor.csv", monitor_csv(run))
    shutil.copyfile(run.run_dir / CONFIG, folder / HARNESS_CONFIG)
    results = {"mean_reward": evaluation.mean_reward, "std_reward": evaluation.std_reward, "is_deterministic": True,
               "n_eval_episodes": evaluation.n_eval_episodes,
               "eval_datetime": datetime.datetime.now().isoformat()}
    (folder / "results.json").write_text(json.dumps(results), encoding="utf-8")
    write_gif(frames, folder / "replay.gif")
    (folder / "README.md").write_text(card_text(run, evaluation, org), encoding="utf-8")


def export_hub_run(run_dir: str | Path, hub_dir: str | Path, org: str | None = None,
                   eval_episodes: int | None = None) -> tuple[ExportedRun, Path, Evaluation]:
    """Write the Hub folder of the run folder ``run_dir`` to ``hub_dir`` (new, or an empty folder): the checked
    run, the folder and the evaluation (of `N_EVAL_EPISODES` episodes unless ``eval_episodes``)."""
    eval_episodes = N_EVAL_EPISODES if eval_episodes is None else eval_episodes
    if eval_episodes < 1:
        raise ConfigError("--eval-episodes", str(eval_episodes), "must be >= 1.")
    run = exportable_run(run_dir)
    target = Path(hub_dir)
    check_target_dir("--hub", target)
    model, env, config = load_run(run.run_dir)
    try:
        evaluation = evaluate(model, config, eval_episodes)
        frames = greedy_episode(model, env, record=True, seed=config.seed).frames
    finally:
        env.close()
    with staged_folder(target, "--hub") as stage:
        write_hub_files(run, stage, evaluation, frames, org or PLACEHOLDER_ORG)
    return run, target, evaluation


def push_command(run: ExportedRun, hub_dir: str | Path, org: str | None) -> str:
    """The command that uploads the folder to the Hub's repository ``ORG/<algo>-<env>``."""
    return f"hf upload {org or PLACEHOLDER_ORG}/{model_name(run)} {hub_dir} ."
