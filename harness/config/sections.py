"""The config sections of the Stable-Baselines3 and sb3-contrib learners
(`harness.config.learner_table.SB3_ALGORITHMS`).

Each algorithm's section (``ppo:``, ``a2c:`` ...) holds keywords of that class's own constructor, forwarded as
they are; every key is checked against the class's signature (`inspect.signature`) and its value against the
parameter's annotation (pydantic, strict: ``'5'`` is not a number, ``true`` is not one either), so a misspelt
key or a wrong type is one line before anything runs. The keywords the harness sets itself (the policy, the
environment, the seed, the device, logging) are not taken from a section; ``policy:`` gives every learner its
network (`harness.config.schema.PolicyConfig`); a section's ``policy_kwargs`` may add the policy class's other
keywords (``n_quantiles`` for QR-DQN), checked against that class's signature the same way. A keyword that the
class annotates as a schedule (``learning_rate``...) may also take ``{schedule: linear, initial: X}`` (`SCHEDULES`).

The classes are imported when a section is checked or a run built, not when a config is read, so that reading
a Q-learning or DQN config does not import sb3-contrib.
"""

from __future__ import annotations

import collections.abc
import importlib
import inspect
import math
import sys
import typing
from collections.abc import Callable
from functools import cache
from typing import Any

from pydantic import ConfigDict, TypeAdapter, ValidationError

from harness.config.errors import close_keys
from harness.config.learner_table import ALGORITHMS

#: Constructor keywords the harness sets itself; a section may not hold them.
HARNESS_KEYWORDS: dict[str, str] = {
    "policy": "the harness builds the MLP policy; set its network under policy:",
    "env": "the environment comes from env:",
    "seed": "the seed is the config's seed:",
    "device": "set it with the config's top-level device: (auto, cpu, cuda)",
    "verbose": "set it with the config's top-level verbose: (0, 1, 2)",
    "tensorboard_log": "the harness writes the TensorBoard events (tb/)",
    "_init_setup_model": "the harness builds the model",
    "stats_window_size": "the harness computes every statistic from episodes.csv",
}


def algorithm_class(name: str) -> type[Any]:
    """The class of an SB3 learner (`harness.config.learner_table.Algorithm`: ``class_name`` from ``library``'s public
    API),
    its library imported now, not when a config is read."""
    algorithm = ALGORITHMS[name]
    assert algorithm.library is not None and algorithm.class_name is not None, f"{name} is not an SB3 learner"
    return getattr(importlib.import_module(algorithm.library), algorithm.class_name)


@cache
def parameters(name: str) -> dict[str, tuple[Any, Any]]:
    """The constructor keywords a section of algorithm ``name`` may hold: keyword -> (annotation, default)."""
    return {key: value for key, value in keywords(algorithm_class(name)).items() if key not in HARNESS_KEYWORDS}


@cache
def keywords(cls: type[Any]) -> dict[str, tuple[Any, Any]]:
    """Every constructor keyword of an SB3 class (an algorithm or a policy): keyword -> (annotation, default)."""
    from stable_baselines3.common.vec_env import VecEnv  # annotated under TYPE_CHECKING in SB3's modules

    hints = typing.get_type_hints(cls.__init__, globalns=dict(vars(sys.modules[cls.__module__])),
                                  localns={"VecEnv": VecEnv})
    return {key: (hints.get(key, Any), p.default) for key, p in inspect.signature(cls.__init__).parameters.items()
            if key != "self"}


def default(name: str, key: str, section: dict[str, Any], fallback: Any = None) -> Any:
    """The value of ``key`` for algorithm ``name``: the section's, else the class's default, else ``fallback``
    (for a keyword the class does not take, such as ARS's ``gamma``)."""
    if key in section:
        return section[key]
    params = parameters(name)
    return params[key][1] if key in params else fallback


def _as_tuples(value: Any) -> Any:
    """YAML has no tuples: lists become tuples (SB3's ``train_freq: (4, "step")``)."""
    return tuple(_as_tuples(v) for v in value) if isinstance(value, list) else value


def _describe(annotation: Any) -> str:
    text = getattr(annotation, "__name__", None) if isinstance(annotation, type) else None
    return text or str(annotation).replace("collections.abc.", "").replace("typing.", "")


#: Policy keywords that ``policy:`` gives every learner; a section's ``policy_kwargs`` may not set them.
POLICY_KEYWORDS = {"net_arch": "policy.net_arch", "activation_fn": "policy.activation"}
#: Policy keywords that would name classes, which a config cannot do.
POLICY_CLASSES = ("features_extractor_class", "optimizer_class")


def checked_policy_kwargs(name: str, value: Any) -> dict[str, Any]:
    """A section's ``policy_kwargs``: keywords of the algorithm's ``MlpPolicy`` class besides the network of
    ``policy:`` (``n_quantiles`` for QR-DQN, ``ortho_init`` for PPO...), checked against that class's signature
    and annotations as the section's own keys are."""
    if not isinstance(value, dict):
        raise SectionError("policy_kwargs", f"must be a mapping of the policy's keywords, got {value!r}.")
    policy = algorithm_class(name).policy_aliases["MlpPolicy"]
    params = keywords(policy)
    accepted = [k for k in params if k not in ("observation_space", "action_space", "lr_schedule")]
    for key, item in value.items():
        if key in POLICY_KEYWORDS:
            raise SectionError(f"policy_kwargs.{key}", f"is set by {POLICY_KEYWORDS[key]}, which applies to "
                               "every learner.")
        if key not in accepted or key in POLICY_CLASSES:
            allowed = sorted(set(accepted) - set(POLICY_KEYWORDS) - set(POLICY_CLASSES))
            raise SectionError(f"policy_kwargs.{key}", f"unknown key: {policy.__name__} takes no keyword {key!r} "
                               f"(it takes {', '.join(allowed)}){close_keys(key, allowed)}")
        _check_type(params[key][0], item, f"policy_kwargs.{key}", policy.__name__)
    return dict(value)


def _check_type(annotation: Any, value: Any, key: str, owner: str) -> Any:
    """``value`` (or its lists as tuples) when it is of type ``annotation``; `SectionError` otherwise."""
    adapter = TypeAdapter(annotation, config=ConfigDict(allow_inf_nan=False, arbitrary_types_allowed=True))
    for candidate in (value, _as_tuples(value)):
        try:
            adapter.validate_python(candidate, strict=True)
        except ValidationError:
            continue
        return candidate
    raise SectionError(key, f"must be of type {_describe(annotation)} ({owner}'s annotation), got {value!r}.")


class SectionError(ValueError):
    """A section key that its class does not take, or a value not of the keyword's annotated type."""

    def __init__(self, key: str, problem: str) -> None:
        super().__init__(f"{key}: {problem}")
        self.key = key
        self.problem = problem


def checked_section(name: str, section: dict[str, Any]) -> dict[str, Any]:
    """Algorithm ``name``'s section as the keywords its constructor gets (YAML lists become tuples where the
    annotation asks for a tuple); `SectionError` for the first key the class does not take or whose value is
    not of the annotated type."""
    params = parameters(name)
    cls_name = ALGORITHMS[name].class_name
    checked: dict[str, Any] = {}
    for key, value in section.items():
        if key == "policy_kwargs":
            checked[key] = checked_policy_kwargs(name, value)
            continue
        if key in HARNESS_KEYWORDS:
            raise SectionError(key, f"is set by the harness, not by a section: {HARNESS_KEYWORDS[key]}.")
        if key not in params:
            raise SectionError(key, f"unknown key: {cls_name} takes no keyword {key!r} (it takes "
                                 f"{', '.join(sorted(params))}){close_keys(f'{name}.{key}', params)}")
        if isinstance(value, dict) and accepts_schedule(params[key][0]):
            checked[key] = schedule(value, key)
            continue
        checked[key] = _check_type(params[key][0], value, key, cls_name)
    return checked


#: ``{schedule: NAME, ...}`` -> the keys it takes besides ``schedule``; a section key whose class annotates it as
#: a schedule (a callable of SB3's progress_remaining: ``learning_rate``, ``clip_range``, ARS's ``delta_std``) may
#: take one instead of a number.
SCHEDULES: dict[str, tuple[str, ...]] = {
    # progress_remaining * initial: from initial at the first step to 0 at the last (rl-zoo's lin_<initial>)
    "linear": ("initial",),
}


def accepts_schedule(annotation: Any) -> bool:
    """Whether a keyword annotated ``annotation`` takes a schedule: a callable is one of its types."""
    members = typing.get_args(annotation) or (annotation,)
    return any(typing.get_origin(m) is collections.abc.Callable or m is collections.abc.Callable for m in members)


def schedule(value: dict[str, Any], key: str) -> Callable[[float], float]:
    """The schedule a section's ``{schedule: linear, initial: X}`` names (`SCHEDULES`): SB3's
    ``LinearSchedule(X, 0, 1)``, X * progress_remaining; `SectionError` for any other mapping."""
    from stable_baselines3.common.utils import LinearSchedule

    kind = value.get("schedule")
    if not isinstance(kind, str) or kind not in SCHEDULES or set(value) != {"schedule", *SCHEDULES[kind]}:
        raise SectionError(key, f"a schedule is {{schedule: linear, initial: NUMBER}}, got {value!r}.")
    initial = value["initial"]
    if isinstance(initial, bool) or not isinstance(initial, int | float) or not math.isfinite(initial) or initial <= 0:
        raise SectionError(f"{key}.initial", f"must be a finite number > 0, got {initial!r}.")
    return LinearSchedule(float(initial), 0.0, 1.0)
