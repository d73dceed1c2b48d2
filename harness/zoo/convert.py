"""rl-baselines3-zoo interop, both ways: ``harness import-zoo`` and ``harness export-zoo``.

A zoo hyperparams file (``hyperparams/ppo.yml``) maps environment ids to entries of one algorithm's constructor
keywords plus the zoo's own keys (``n_timesteps``, ``n_envs``, ``env_kwargs``, ``policy``, ``normalize``...); a
zoo run saves the entry it ran as ``config.yml`` (an ``OrderedDict``, `harness.zoo.syntax.ZooLoader`).

`import_zoo` turns one entry into an experiment config (`ExperimentConfig`, validated as every config is, the
environment and the model built once) and `export_zoo` writes a config of a learner the zoo has as an entry, so
that ``python -m rl_zoo3.train --algo ppo --env GridNav-M1-v0 --gym-packages envs -conf hyperparams.yml`` trains
the same setting. What maps to what (`zoo_data`; `zoo_key` the other way):

- ``n_timesteps`` <-> ``budget.timesteps`` (the imported config has no episode budget, ``budget.episodes: null``:
  the zoo stops at n_timesteps only);
- ``n_envs`` <-> ``env.n_envs``; ``env_kwargs`` <-> ``env.kwargs``, with ``env.max_episode_steps`` as
  ``env_kwargs.max_episode_steps`` (``gymnasium.make`` takes it);
- ``policy: MlpPolicy`` (ARS's ``LinearPolicy`` = no hidden layer, no output bias); ``policy_kwargs``' ``net_arch``
  and ``activation_fn`` <-> ``policy:``, its other keywords <-> the section's ``policy_kwargs``; an entry without
  them gets the library's defaults (`DEFAULT_POLICY`), which the harness then states;
- ``lin_<x>`` schedules <-> ``{schedule: linear, initial: x}``; ``env_wrapper: [envs.wrappers.PotentialShaping:
  {gamma, scale}]`` <-> ``aids.shaping`` (the one wrapper taken, `SHAPING_WRAPPER`); every other key <-> the
  learner's section.

Zoo keys that are dropped on import (`IGNORED`) and the ones refused (`REFUSED`) each say why; any other key must
be a keyword of the learner's class. Nothing the zoo writes is evaluated (`harness.zoo.syntax`).
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import yaml

from harness.config.errors import ConfigError
from harness.config.loader import load_config, read_yaml, validate
from harness.config.schema import ExperimentConfig
from harness.run.run_folder import read_config
from harness.zoo.syntax import (
    ExpressionError,
    Name,
    ZooLoader,
    parse_expression,
    parse_schedule,
    write_expression,
    write_schedule,
)

#: The zoo's algorithm name (``rl_zoo3.utils.ALGOS``) -> the harness's ``algo`` for the same class. Not mapped: the
#: zoo's RecurrentPPO (the harness has no recurrent learner); its TD3 and DDPG entries, whose ``noise_type`` and
#: ``noise_std`` the zoo turns into an action-noise object that no harness key holds yet; and CrossQ, whose default
#: network (actor and critic of different sizes) no ``policy:`` states. The harness's ``dqn`` (the paper's),
#: ``qlearning`` and ``maskable_ppo`` are not in the zoo.
ZOO_ALGOS: dict[str, str] = {"a2c": "a2c", "dqn": "dqn_sb3", "ppo": "ppo", "qrdqn": "qrdqn", "trpo": "trpo",
                             "ars": "ars", "sac": "sac", "tqc": "tqc"}
#: The harness's ``algo`` -> the zoo's name.
HARNESS_TO_ZOO: dict[str, str] = {ours: zoo for zoo, ours in ZOO_ALGOS.items()}

#: The network of each learner's ``MlpPolicy`` when ``policy_kwargs`` names none: (net_arch, activation) as the
#: library builds it (SB3 2.x: actor-critic policies pi and vf of [64, 64] with tanh; Q-networks and ARS
#: [64, 64] with ReLU; pinned by tests/zoo/test_zoo.py against the built policies).
DEFAULT_POLICY: dict[str, tuple[list[int], str]] = {
    "a2c": ([64, 64], "tanh"), "ppo": ([64, 64], "tanh"), "trpo": ([64, 64], "tanh"),
    "dqn_sb3": ([64, 64], "relu"), "qrdqn": ([64, 64], "relu"), "ars": ([64, 64], "relu"),
    "sac": ([256, 256], "relu"), "tqc": ([256, 256], "relu"),  # actor and critics alike
}

#: The zoo's schedule keys (``ExperimentManager._preprocess_schedules``): a string there is ``lin_<value>``.
SCHEDULE_KEYS = ("learning_rate", "clip_range", "clip_range_vf", "delta_std")

#: Zoo keys dropped on import, each with the reason it changes nothing the harness trains.
IGNORED: dict[str, str] = {
    "monitor_kwargs": "it sets what the zoo's Monitor wrapper logs; the harness records every episode itself",
}
#: Zoo keys the harness cannot honour, each with the reason; ``normalize: false`` (the zoo's default) is taken.
REFUSED: dict[str, str] = {
    "normalize": "VecNormalize rescales observations and rewards while training; the harness trains on GridNav's "
                 "own observations and the paper's rewards",
    "frame_stack": "stacked frames change the observation; the harness observes one grid",
    "env_wrapper": "the zoo wraps the environment in classes it imports by name; the harness runs the "
                   "registered GridNav environment, and takes one wrapper, [envs.wrappers.PotentialShaping: "
                   "{gamma: G, scale: S}] with G the learner's gamma, as aids.shaping",
    "vec_env_wrapper": "the zoo wraps the environments in classes it imports by name",
    "callback": "the zoo imports callback classes by name; the harness's training loop is its own",
    "replay_buffer_class": "a class name; the harness uses the learner's own replay buffer",
    "noise_type": "action noise is for continuous actions; GridNav's are discrete",
    "noise_std": "action noise is for continuous actions; GridNav's are discrete",
}


#: The one environment wrapper an entry may name (``env_wrapper``): the harness's ``aids.shaping``
#: (`envs.wrappers.PotentialShaping`), with its keywords ``gamma`` (the learner's) and ``scale``.
SHAPING_WRAPPER = "envs.wrappers.PotentialShaping"


class ZooKeyError(ValueError):
    """A zoo key that the import refuses: ``key`` (the zoo's), ``problem`` (one sentence)."""

    def __init__(self, key: str, problem: str) -> None:
        super().__init__(f"{key}: {problem}")
        self.key, self.problem = key, problem


def read_zoo_entry(path: str | Path, env_id: str, entry: str | None = None) -> tuple[dict[str, Any], str]:
    """The entry of a zoo hyperparams file named ``entry`` (default: ``env_id``), or the whole of a zoo run's
    saved ``config.yml`` (a single entry: it holds ``n_timesteps``), and the prefix of its keys in messages."""
    data = read_yaml(path, ZooLoader)
    if "n_timesteps" in data and not isinstance(data["n_timesteps"], dict):
        return data, ""
    name = entry or env_id
    if name not in data:
        hint = "" if entry else "; pass --entry NAME to take another environment's entry"
        names = list(map(str, data))
        listed = ", ".join(names[:8]) + (f" and {len(names) - 8} more" if len(names) > 8 else "")
        raise ConfigError(str(path), name, f"no such entry; the file has {listed}{hint}.")
    if not isinstance(data[name], dict):
        raise ConfigError(str(path), name, "is not a mapping of hyperparameters.")
    return data[name], f"{name}."


def _expression(value: Any, key: str) -> Any:
    """A zoo value that may be written as a Python expression string, as data (`parse_expression`)."""
    try:
        return parse_expression(value) if isinstance(value, str) else value
    except ExpressionError as exc:
        shown = repr(value) if len(repr(value)) <= 80 else f"{repr(value)[:80]}..."
        raise ZooKeyError(key, f"cannot read {shown}: it holds {exc}; only literals, dict(...) and the "
                          "activations nn.ReLU, nn.Tanh, nn.ELU, nn.LeakyReLU are read (nothing is "
                          "evaluated).") from None


def _policy(algo: str, hyper: dict[str, Any]) -> tuple[dict[str, Any], dict[str, Any]]:
    """``policy:`` and the section's ``policy_kwargs`` from the entry's ``policy`` and ``policy_kwargs``."""
    name = hyper.get("policy", "MlpPolicy")
    linear = algo == "ars" and name == "LinearPolicy"
    if name != "MlpPolicy" and not linear:
        raise ZooKeyError("policy", f"{name!r}: the harness builds every learner's MlpPolicy (ARS's LinearPolicy "
                          "too), from policy: and policy_kwargs.")
    kwargs = _expression(hyper.get("policy_kwargs", {}), "policy_kwargs")
    if not isinstance(kwargs, dict):
        raise ZooKeyError("policy_kwargs", f"must be a mapping of the policy's keywords, got {kwargs!r}.")
    kwargs = dict(kwargs)
    net_arch, activation = DEFAULT_POLICY[algo]
    if linear:
        net_arch = []
        kwargs.setdefault("with_bias", False)  # ARSLinearPolicy: no hidden layer, no bias
    if "net_arch" in kwargs:
        net_arch = kwargs.pop("net_arch")
        if isinstance(net_arch, dict):  # SB3's dict(pi=..., vf=...): the harness gives both one network
            if set(net_arch) != {"pi", "vf"} or net_arch["pi"] != net_arch["vf"]:
                raise ZooKeyError("policy_kwargs.net_arch", f"{net_arch!r}: the harness gives the actor and the "
                                  "critic one architecture, policy.net_arch (dict(pi=X, vf=X) with one X is taken).")
            net_arch = net_arch["pi"]
    if "activation_fn" in kwargs:
        function = kwargs.pop("activation_fn")
        if not isinstance(function, Name) or function.kind != "activation":
            raise ZooKeyError("policy_kwargs.activation_fn", f"{function!r} is not an activation class such as "
                              "nn.ReLU.")
        activation = function.value
    stray = [k for k, v in kwargs.items() if isinstance(v, Name)]
    if stray:
        raise ZooKeyError(f"policy_kwargs.{stray[0]}", "an activation class is taken only as activation_fn.")
    return {"net_arch": net_arch, "activation": activation}, kwargs


def _shaping(value: Any) -> tuple[dict[str, Any], Any]:
    """``aids:`` and the discount of an ``env_wrapper`` that is `SHAPING_WRAPPER` with its keywords; `ZooKeyError`
    for any other wrapper."""
    items = value if isinstance(value, list) else [value]
    kwargs = items[0].get(SHAPING_WRAPPER) if len(items) == 1 and isinstance(items[0], dict) and len(items[0]) == 1 \
        else None
    if not isinstance(kwargs, dict) or "gamma" not in kwargs or not set(kwargs) <= {"gamma", "scale"}:
        raise ZooKeyError("env_wrapper", f"is not taken: {REFUSED['env_wrapper']}.")
    return {"shaping": True, "shaping_scale": kwargs.get("scale", 1.0)}, kwargs["gamma"]


def zoo_data(hyper: dict[str, Any], env_id: str, zoo_algo: str, name: str) -> dict[str, Any]:
    """The experiment config data (not yet validated) of one zoo entry; `ZooKeyError` for a key that is refused
    (`REFUSED`), unreadable or of a form the harness does not take."""
    algo = ZOO_ALGOS[zoo_algo]
    section: dict[str, Any] = {}
    env: dict[str, Any] = {"id": env_id}
    budget: dict[str, Any] = {"episodes": None}
    data: dict[str, Any] = {"name": name, "env": env, "algo": algo, algo: section}
    for key, value in hyper.items():
        if key in IGNORED or key in ("policy", "policy_kwargs"):
            continue
        if key == "env_wrapper":
            data["aids"] = _shaping(value)[0]
            continue
        if key in REFUSED and not (key == "normalize" and value is False):
            raise ZooKeyError(key, f"is not taken: {REFUSED[key]}.")
        if key == "n_timesteps":
            if isinstance(value, bool) or not isinstance(value, int | float) or value != int(value) or value < 1:
                raise ZooKeyError(key, f"must be a whole number of environment steps >= 1, got {value!r}.")
            budget["timesteps"] = int(value)
        elif key == "n_envs":
            env["n_envs"] = value
        elif key == "env_kwargs":
            env["kwargs"] = _expression(value, key)
        elif key in SCHEDULE_KEYS and isinstance(value, str):
            try:
                section[key] = parse_schedule(value)
            except ExpressionError as exc:
                raise ZooKeyError(key, f"cannot read {exc}.") from None
        elif key == "replay_buffer_kwargs":
            section[key] = _expression(value, key)
        elif key != "normalize":
            section[key] = value
    if "timesteps" not in budget:
        raise ZooKeyError("n_timesteps", "required key is missing (the zoo needs it too).")
    policy, policy_kwargs = _policy(algo, hyper)
    if policy_kwargs:
        section["policy_kwargs"] = policy_kwargs
    return {**data, "policy": policy, "budget": budget}


def zoo_key(key: str, algo: str) -> str:
    """The zoo's key for a dotted config key (the inverse of `zoo_data`'s mapping), for messages."""
    pairs = ((f"{algo}.", ""), ("env.kwargs.", "env_kwargs."), ("policy.net_arch", "policy_kwargs.net_arch"),
             ("policy.activation", "policy_kwargs.activation_fn"), ("env.n_envs", "n_envs"),
             ("budget.timesteps", "n_timesteps"), ("env.max_episode_steps", "env_kwargs.max_episode_steps"),
             ("aids.", "env_wrapper."))
    for ours, theirs in pairs:
        if key.startswith(ours):
            return theirs + key[len(ours):]
    return key


def check_env_id(env_id: str) -> None:
    """`ConfigError` naming ``--env-id`` when no environment of that id is registered after ``import envs``
    (nothing is imported for it: Gymnasium's ``module:id`` form would import the module)."""
    import gymnasium as gym

    import envs  # noqa: F401 - registers the GridNav environments

    if gym.registry.get(env_id) is None:
        hint = " (the module:id form, which would import a module, is not taken)" if ":" in env_id else ""
        known = ", ".join(sorted(k for k in gym.registry if k.startswith("GridNav")))
        raise ConfigError("--env-id", "", f"{env_id!r} is not a registered environment id{hint}; the GridNav "
                          f"ids are {known}.")


def default_name(zoo_algo: str, env_id: str) -> str:
    """The imported config's name without ``--name``: ``zoo-ALGO-ENV`` with every character a config name does
    not take (``/`` of a namespaced id) written as ``-``."""
    return re.sub(r"[^A-Za-z0-9_.-]", "-", f"zoo-{zoo_algo}-{env_id}")


def import_zoo(path: str | Path, env_id: str, zoo_algo: str, entry: str | None = None,
               name: str | None = None) -> tuple[ExperimentConfig, list[str]]:
    """The experiment config of one entry of a zoo hyperparams file (or of a zoo run's ``config.yml``), validated
    and its environment and model built once, and the entry's keys it dropped (`IGNORED`); `ConfigError` naming
    the file and the zoo key otherwise."""
    from harness.run.preflight import check_env_config

    if zoo_algo not in ZOO_ALGOS:
        raise ConfigError("--algo", zoo_algo, f"the harness does not import the zoo's {zoo_algo!r} entries; it "
                          f"imports {', '.join(ZOO_ALGOS)}.")
    check_env_id(env_id)
    hyper, prefix = read_zoo_entry(path, env_id, entry)
    run_name = name or default_name(zoo_algo, env_id)
    try:
        data = zoo_data(hyper, env_id, zoo_algo, run_name)
    except ZooKeyError as exc:
        raise ConfigError(str(path), prefix + exc.key, exc.problem) from None
    algo = ZOO_ALGOS[zoo_algo]
    try:
        config = validate(data, str(path))
        check_env_config(config, str(path))
    except ConfigError as exc:
        where = {"env.id": "--env-id", "name": "--name"}.get(exc.key)
        if where is not None:
            raise ConfigError(where, "", exc.problem) from None
        # a suggestion names the zoo's key too (``n_steps``, not ``ppo.n_steps``)
        problem = exc.problem.replace(f"mean {algo}.", f"mean {prefix}").replace(f" or {algo}.", f" or {prefix}")
        raise ConfigError(str(path), prefix + zoo_key(exc.key, algo) if exc.key else "", problem) from None
    shaping_gamma = _shaping(hyper["env_wrapper"])[1] if "env_wrapper" in hyper else None
    if shaping_gamma is not None and shaping_gamma != config.gamma:
        raise ConfigError(str(path), f"{prefix}env_wrapper", f"{SHAPING_WRAPPER}'s gamma {shaping_gamma!r} is not "
                          f"the learner's gamma {config.gamma!r}; the harness shapes with the learner's discount.")
    return config, [k for k in hyper if k in IGNORED]


def _imported_yaml(config: ExperimentConfig, command: str, dropped: list[str]) -> str:
    """The config's file as `import_zoo` writes it: the keys the entry gave, after a header saying where from."""
    data = {"name": config.name, "env": {"id": config.env.id, **config.env.model_dump(mode="json",
                                                                                        exclude_defaults=True)},
            "algo": config.algo, config.algo: config.section,
            "policy": {"net_arch": config.policy.net_arch, "activation": config.policy.activation},
            "aids": config.aids.model_dump(mode="json", exclude_defaults=True),
            "budget": config.budget.model_dump(mode="json")}
    if not data["aids"]:
        del data["aids"]
    header = f"# Imported from rl-baselines3-zoo by `{command}`; keys not given here are the harness's defaults.\n"
    if dropped:
        header += f"# Zoo keys dropped: {'; '.join(f'{k} ({IGNORED[k]})' for k in dropped)}.\n"
    return header + yaml.safe_dump(data, sort_keys=False, default_flow_style=None)


def _zoo_value(value: Any) -> Any:
    """A section value as the zoo writes it: a schedule as ``lin_<x>``, the rest as it is."""
    if isinstance(value, dict) and "schedule" in value:
        return write_schedule(value)
    return value


def export_zoo(config: ExperimentConfig, source: str) -> tuple[str, dict[str, Any], list[str]]:
    """The zoo's algorithm name, its hyperparams entry for ``config`` (`zoo_data` in reverse), and the config
    keys the zoo has no place for, which change what the harness measures, not what the zoo trains (the episode
    budget, the convergence definition...); `ConfigError` for a learner the zoo does not have or an option it
    cannot express."""
    if config.algo not in HARNESS_TO_ZOO:
        raise ConfigError(source, "algo", f"{config.algo} is not a learner of rl-baselines3-zoo; it has "
                          f"{', '.join(HARNESS_TO_ZOO)} of the harness's learners.")
    kwargs = dict(config.env.kwargs)
    if config.env.max_episode_steps is not None:
        kwargs["max_episode_steps"] = config.env.max_episode_steps
    section = {k: _zoo_value(v) for k, v in config.section.items() if k != "policy_kwargs"}
    policy_kwargs = {"net_arch": list(config.policy.net_arch), "activation_fn": Name("activation",
                                                                                      config.policy.activation),
                     **config.section.get("policy_kwargs", {})}
    entry: dict[str, Any] = {"n_timesteps": config.budget.timesteps, "policy": "MlpPolicy",
                             "n_envs": config.env.n_envs, **section,
                             "policy_kwargs": write_expression(policy_kwargs)}
    if kwargs:
        entry["env_kwargs"] = kwargs
    if config.aids.shaping:  # the zoo imports the wrapper by name and wraps each environment in it
        entry["env_wrapper"] = [{SHAPING_WRAPPER: {"gamma": config.gamma, "scale": config.aids.shaping_scale}}]
    unexported = [f"budget.episodes={config.budget.episodes} (the zoo stops at n_timesteps only)"] \
        if config.budget.episodes is not None else []
    unexported += ["convergence, early_stop and torch_threads (the harness's measurement of a run, not the "
                   "learner)"]
    return HARNESS_TO_ZOO[config.algo], entry, unexported


def exported_yaml(config: ExperimentConfig, source: str, out_name: str) -> str:
    """The hyperparams file `export_zoo` writes: one entry under the config's environment id, after a header with
    the zoo command that trains it and what was not exported."""
    zoo_algo, entry, unexported = export_zoo(config, source)
    header = (f"# Exported by `harness export-zoo {source}` (harness algo {config.algo}, seed {config.seed}). Train "
              f"it with rl-baselines3-zoo:\n#   python -m rl_zoo3.train --algo {zoo_algo} --env {config.env.id} "
              f"--gym-packages envs -conf {out_name} --seed {config.seed}\n# Not exported: {'; '.join(unexported)}.\n")
    return header + yaml.safe_dump({config.env.id: entry}, sort_keys=False, default_flow_style=None)


def load_config_or_run(path: str | Path) -> ExperimentConfig:
    """The config of a config file, or of a run folder (`harness.run.run_folder.read_config`)."""
    path = Path(path)
    return read_config(path) if path.is_dir() else load_config(path)


def write_output(text: str, out: str | None, overwrite: bool) -> None:
    """``text`` to ``out`` (atomically, refusing an existing file unless ``overwrite``) or to stdout."""
    import sys

    from harness.core.files import atomic_write

    if out is None:
        sys.stdout.write(text)
        return
    target = Path(out)
    if target.exists() and not overwrite:
        raise ConfigError("--out", str(target), "exists; pass --overwrite to replace it.")
    target.parent.mkdir(parents=True, exist_ok=True)
    atomic_write(target, text)


def imported_yaml(path: str | Path, env_id: str, zoo_algo: str, entry: str | None = None,
                  name: str | None = None) -> str:
    """`import_zoo`, as the text of an experiment config file."""
    import shlex

    config, dropped = import_zoo(path, env_id, zoo_algo, entry, name)
    words = ["harness", "import-zoo", str(path), "--env-id", env_id, "--algo", zoo_algo]
    words += ["--entry", entry] if entry else []
    words += ["--name", name] if name else []
    return _imported_yaml(config, shlex.join(words), dropped)
