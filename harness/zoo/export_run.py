"""``harness export-run RUN --zoo DIR``: a finished run folder in rl-baselines3-zoo's layout, so that the zoo's own
``enjoy`` and ``record_video`` replay it.

The zoo's ``train`` writes a run as ``<log>/<algo>/<env>_<n>/``: the model ``<env>.zip``, the hyperparams entry it
trained ``<env>/config.yml`` and its command line's arguments ``<env>/args.yml`` (each an ``OrderedDict``,
`harness.zoo.syntax.write_ordered`), and a Monitor file per environment (``0.monitor.csv``); ``n`` is one more
than the highest of that folder (the zoo's ``get_latest_run_id``). `export_zoo_run` writes the same from a run:

- ``<env>.zip``: the run's ``model.zip``, copied byte for byte (the paper's DQN saves one that plain
  ``stable_baselines3.DQN.load`` reads; `harness.learners.dqn.PaperDQN.save`);
- ``config.yml``: for a learner the zoo trains, `harness.zoo.convert.export_zoo`'s entry with ``n_timesteps`` the
  environment steps the run trained (``summary.json``'s ``timesteps``); for the paper's DQN, whose loss and
  exploration schedule SB3's DQN does not have, only what replays it (``policy``, ``policy_kwargs``,
  ``env_kwargs``, the shaping ``env_wrapper``) and that budget;
- ``args.yml``: the arguments the zoo's readers take (``env_kwargs``, written there too, since ``record_video``
  reads the environment's options from ``args.yml`` only), with ``gym_packages: [envs]``;
- ``0.monitor.csv``: the run's ``episodes.csv`` as a Monitor file (``r`` the paper's reward, ``l`` the steps,
  ``t`` the seconds since the run started), which the zoo's ``plots.plot_train`` reads.

Nothing of the run folder is unpickled: its config is read as every config is, the model's parameter files are
checked as tensors only (`harness.run.play.check_parameters`) and the file is copied; the zoo's ``enjoy`` later
loads it with SB3's ``load``, which the user chooses to run. The export is written into a temporary folder beside
the target and renamed onto it, so a refused or failed export leaves nothing behind.
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import shutil
import tempfile
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from harness.config.errors import ConfigError
from harness.config.schema import ExperimentConfig
from harness.run.play import check_parameters
from harness.run.run_folder import (
    CONFIG,
    EPISODES,
    MODEL,
    SUMMARY,
    is_complete,
    read_config,
    read_episodes,
    read_summary,
)
from harness.zoo.convert import HARNESS_TO_ZOO, SHAPING_WRAPPER, export_zoo
from harness.zoo.syntax import Name, write_expression, write_ordered

#: The harness's ``algo`` -> the zoo's algorithm whose class loads the run's model: the zoo's learners, and the
#: paper's DQN, whose ``model.zip`` SB3's ``DQN`` reads.
ZOO_LOADER: dict[str, str] = {**HARNESS_TO_ZOO, "dqn": "dqn"}
#: Learners refused, each with the reason.
NOT_EXPORTED: dict[str, str] = {
    "qlearning": "tabular Q-learning keeps a Q-table (qtable.npy), not an SB3 model, and the zoo loads SB3 models "
                 "only",
    "maskable_ppo": "the zoo has no MaskablePPO (rl_zoo3.utils.ALGOS), so its enjoy cannot load the model",
}
#: Why a run trained with ``aids.action_masking`` is refused.
MASKING = ("it was trained with aids.action_masking: its policy chooses among the moves into free cells, and the "
           "zoo's plain SB3 model would choose among all four, replaying another policy")


@dataclass(frozen=True)
class ExportedRun:
    """A finished run folder that the zoo can load: its config and summary, the zoo's algorithm name for it
    (`ZOO_LOADER`) and its environment's name in the zoo's paths (`env_name`)."""

    run_dir: Path
    config: ExperimentConfig
    summary: dict[str, Any]
    zoo_algo: str
    env_name: str


def env_name(env_id: str) -> str:
    """The environment's name in the zoo's paths and the Hub's repository names (``huggingface_sb3``'s
    ``EnvironmentName``: every ``/`` written as ``-``)."""
    return env_id.replace("/", "-")


def exportable_run(run_dir: str | Path) -> ExportedRun:
    """The run folder ``run_dir`` checked for export; `ConfigError` naming it when it is no run, an unfinished
    or interrupted one, a learner the zoo cannot load (`NOT_EXPORTED`, action masking) or holds no SB3 model."""
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise ConfigError(str(run_dir), "", "is not a run folder (no such folder).")
    config = read_config(run_dir)
    if not is_complete(run_dir):
        raise ConfigError(str(run_dir), "", f"is an unfinished run (no {SUMMARY}): let its harness train finish, "
                          "or continue it with the same command, then export it.")
    summary = read_summary(run_dir)
    if summary.get("interrupted"):
        raise ConfigError(str(run_dir), "", "is an interrupted run (its summary.json says so): continue it with the "
                          "same harness train command, then export it.")
    if config.algo in NOT_EXPORTED:
        raise ConfigError(str(run_dir), "algo", f"{config.algo} cannot be exported: {NOT_EXPORTED[config.algo]}.")
    if config.aids.action_masking:
        raise ConfigError(str(run_dir), "aids.action_masking", f"cannot be exported: {MASKING}.")
    for name in (MODEL, EPISODES):
        if not (run_dir / name).is_file():
            raise ConfigError(str(run_dir), "", f"holds no {name}: not a run folder the harness finished.")
    check_parameters(run_dir / MODEL)
    return ExportedRun(run_dir, config, summary, ZOO_LOADER[config.algo], env_name(config.env.id))


def zoo_env_kwargs(config: ExperimentConfig) -> dict[str, Any]:
    """The keywords the zoo passes to ``gymnasium.make``: the config's ``env.kwargs`` and its time limit as
    ``max_episode_steps``."""
    kwargs = dict(config.env.kwargs)
    if config.env.max_episode_steps is not None:
        kwargs["max_episode_steps"] = config.env.max_episode_steps
    return kwargs


def zoo_hyperparams(run: ExportedRun) -> dict[str, Any]:
    """The hyperparams entry of the run's ``config.yml`` (see the module's docstring)."""
    config = run.config
    if config.algo in HARNESS_TO_ZOO:
        entry = export_zoo(config, str(run.run_dir / CONFIG))[1]
    else:  # the paper's DQN: what the zoo needs to rebuild its environment and network
        policy = {"net_arch": list(config.policy.net_arch), "activation_fn": Name("activation",
                                                                                   config.policy.activation)}
        entry = {"policy": "MlpPolicy", "policy_kwargs": write_expression(policy)}
        kwargs = zoo_env_kwargs(config)
        if kwargs:
            entry["env_kwargs"] = kwargs
        if config.aids.shaping:
            entry["env_wrapper"] = [{SHAPING_WRAPPER: {"gamma": config.gamma, "scale": config.aids.shaping_scale}}]
    entry["n_timesteps"] = int(run.summary.get("timesteps") or entry.get("n_timesteps") or 0)
    return entry


def zoo_args(run: ExportedRun, log_folder: str) -> dict[str, Any]:
    """The run's ``args.yml``: the zoo's ``train`` arguments its readers take, as that command would have had them
    (``n_timesteps: -1``: the entry's; the zoo's defaults for the rest)."""
    kwargs = zoo_env_kwargs(run.config)
    return {"algo": run.zoo_algo, "conf_file": None, "env": run.config.env.id, "env_kwargs": kwargs or None,
            "gym_packages": ["envs"], "hyperparams": None, "log_folder": log_folder, "n_timesteps": -1,
            "seed": run.config.seed, "tensorboard_log": "", "trained_agent": ""}


def monitor_csv(run: ExportedRun) -> str:
    """The run's ``episodes.csv`` as SB3's Monitor writes its file: a ``#`` line with the start time (``t_start``,
    seconds since the epoch: when ``config.yaml``, written first, was written) and the environment id, then
    ``r,l,t`` per episode: the reward (the paper's, unshaped, as the zoo's Monitor inside the wrappers sees it),
    the length in steps, and the seconds since the start."""
    episodes = read_episodes(run.run_dir)
    header = json.dumps({"t_start": (run.run_dir / CONFIG).stat().st_mtime, "env_id": run.config.env.id})
    table = episodes.rename(columns={"reward": "r", "steps": "l", "wall_seconds": "t"})[["r", "l", "t"]]
    return f"#{header}\n" + table.to_csv(index=False)


def _header(run: ExportedRun, what: str) -> str:
    note = (" The harness's paper DQN (its TD loss and exploration schedule are the harness's, not SB3 DQN's): SB3's "
            "DQN reads its model, the zoo's train would not train it so; only what replays it is here."
            if run.config.algo == "dqn" else "")
    config = run.config
    return f"# {what} of the harness run {run.run_dir} (harness algo {config.algo}, seed {config.seed}).{note}\n"


def config_yml(run: ExportedRun) -> str:
    """The text of the run's ``config.yml`` (`zoo_hyperparams`, after a line saying where it comes from)."""
    return _header(run, "The hyperparams entry") + write_ordered(zoo_hyperparams(run))


def args_yml(run: ExportedRun, log_folder: str) -> str:
    """The text of the run's ``args.yml`` (`zoo_args`, after a line saying where it comes from)."""
    return _header(run, "The zoo's arguments") + write_ordered(zoo_args(run, log_folder))


def write_zoo_files(run: ExportedRun, folder: Path, log_folder: str) -> None:
    """The zoo's files of one run into ``folder`` (the zoo's ``<algo>/<env>_<n>/``)."""
    (folder / run.env_name).mkdir(parents=True)
    shutil.copyfile(run.run_dir / MODEL, folder / f"{run.env_name}.zip")
    (folder / run.env_name / "config.yml").write_text(config_yml(run), encoding="utf-8")
    (folder / run.env_name / "args.yml").write_text(args_yml(run, log_folder), encoding="utf-8")
    (folder / "0.monitor.csv").write_text(monitor_csv(run), encoding="utf-8")


def latest_run_id(algo_dir: Path, name: str) -> int:
    """The highest ``n`` of the folders ``<name>_<n>`` in ``algo_dir`` (0: none), as the zoo's
    ``get_latest_run_id`` finds it."""
    pattern = re.compile(rf"^{re.escape(name)}_(\d+)$")
    found = [int(m[1]) for p in algo_dir.glob(f"{name}_*") if (m := pattern.match(p.name))] if algo_dir.is_dir() \
        else []
    return max(found, default=0)


@contextlib.contextmanager
def staged_folder(target: Path, flag: str) -> Iterator[Path]:
    """A new temporary folder beside ``target`` to write into, renamed onto ``target`` (which must be missing or
    an empty folder) when the block ends. When the block raises, the temporary folder is removed, and so are the
    folders above ``target`` that were made for it: ``target`` and its parents are left as they were."""
    made = [p for p in [target.parent, *target.parent.parents] if not p.exists()]
    target.parent.mkdir(parents=True, exist_ok=True)
    stage = Path(tempfile.mkdtemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent))
    try:
        yield stage
        try:
            os.rename(stage, target)
        except OSError as exc:  # another writer made the folder in the meantime
            raise ConfigError(flag, str(target), f"cannot be written ({exc.strerror}); nothing was written.") from None
    except BaseException:
        shutil.rmtree(stage, ignore_errors=True)
        for folder in made:  # the deepest first
            with contextlib.suppress(OSError):
                folder.rmdir()
        raise


def check_target_dir(flag: str, path: Path) -> None:
    """Refuse a target that is a file, or a folder that holds anything: `ConfigError` naming the option."""
    if path.exists() and not path.is_dir():
        raise ConfigError(flag, str(path), "is a file; give a folder.")
    if path.is_dir() and any(path.iterdir()):
        raise ConfigError(flag, str(path), "exists and is not empty; give a new or empty folder (nothing was "
                          "written).")


def export_zoo_run(run_dir: str | Path, log_dir: str | Path) -> tuple[ExportedRun, Path]:
    """Write the run folder ``run_dir`` into the zoo log folder ``log_dir`` as the zoo's next run of its algorithm
    and environment (``<log_dir>/<algo>/<env>_<n>/``); the checked run and that folder."""
    run = exportable_run(run_dir)
    log_dir = Path(log_dir)
    if log_dir.exists() and not log_dir.is_dir():
        raise ConfigError("--zoo", str(log_dir), "is a file; give the zoo's log folder (the -f of its enjoy).")
    algo_dir = log_dir / run.zoo_algo
    if algo_dir.exists() and not algo_dir.is_dir():
        raise ConfigError("--zoo", str(algo_dir), "is a file, where the zoo keeps its runs of this algorithm.")
    target = algo_dir / f"{run.env_name}_{latest_run_id(algo_dir, run.env_name) + 1}"
    with staged_folder(target, "--zoo") as stage:
        write_zoo_files(run, stage, str(log_dir))
    return run, target


def zoo_commands(run: ExportedRun, log_dir: str | Path, exp_id: int) -> list[str]:
    """The zoo's commands that replay the exported run (``record_video`` through `harness.zoo.with_envs`, which
    registers GridNav for zoo scripts that have no ``--gym-packages``)."""
    where = f"--algo {run.zoo_algo} --env {run.config.env.id} -f {log_dir} --exp-id {exp_id}"
    return [f"python -m rl_zoo3.enjoy {where} --gym-packages envs",
            f"python -m harness.zoo.with_envs rl_zoo3.record_video {where} -n 200"]
