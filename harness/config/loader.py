"""Reading configs: the safe YAML loader (`ConfigLoader`: no Python tags, no duplicate keys, a nesting bound,
YAML 1.2 floats), whole files within the size and value limits (`read_yaml`), and ``--set KEY=VALUE`` overrides
applied as dotted keys (`parse_override`, `apply_overrides`). Nothing read is evaluated."""

from __future__ import annotations

import copy
import re
from collections.abc import Collection
from pathlib import Path
from typing import Any

import yaml
from pydantic import ValidationError

from envs.gridmap import BUILTIN_MAPS
from harness.config import limits
from harness.config.builtins import experiment_file
from harness.config.errors import ConfigError
from harness.config.heldout import resolve_evaluation_maps
from harness.config.schema import ExperimentConfig, first_error


class UnsupportedTagError(yaml.constructor.ConstructorError):
    """A YAML tag (``!!python/object``, ``!foo``) that the config loader does not construct."""


class NestingError(yaml.composer.ComposerError):
    """YAML that nests lists and mappings deeper than `limits.MAX_NESTING_DEPTH`."""


class ConfigLoader(yaml.SafeLoader):
    """``yaml.SafeLoader`` for configs: refuses duplicate keys, unsupported tags and nesting deeper than
    `limits.MAX_NESTING_DEPTH`, and reads ``1e-3`` as a number.

    PyYAML implements YAML 1.1, whose floats need a dot (``1.0e-3``); YAML 1.2 and every user write ``1e-3``. With
    strict config types a string would be refused, so the loader resolves that form as a float. PyYAML's composer
    recurses once per level of nesting, so a few hundred ``[`` end in a RecursionError: the loader counts the
    levels and stops at the bound, before Python's stack does.
    """

    _depth = 0

    def compose_node(self, parent: yaml.Node | None, index: Any) -> yaml.Node | None:
        self._depth += 1
        try:
            if self._depth > limits.MAX_NESTING_DEPTH:
                raise NestingError(None, None, f"nests deeper than {limits.MAX_NESTING_DEPTH} levels",
                                   self.peek_event().start_mark)
            return super().compose_node(parent, index)
        finally:
            self._depth -= 1

    def construct_mapping(self, node: yaml.MappingNode, deep: bool = False) -> dict[Any, Any]:
        seen: set[Any] = set()
        for key_node, _ in node.value:
            if key_node.tag == "tag:yaml.org,2002:merge":  # ``<<: *base`` may repeat keys; the mapping's own win
                continue
            key = self.construct_object(key_node, deep=deep)
            if isinstance(key, list | dict):
                continue  # unhashable; SafeConstructor reports it
            if key in seen:  # SafeLoader keeps the last silently
                raise yaml.constructor.ConstructorError(None, None, f"duplicate key {key!r}", key_node.start_mark)
            seen.add(key)
        return super().construct_mapping(node, deep=deep)

    def construct_unsupported(self, node: yaml.Node) -> Any:
        tag = node.tag.replace("tag:yaml.org,2002:", "!!")
        raise UnsupportedTagError(None, None, f"unsupported YAML tag {tag!r}", node.start_mark)


ConfigLoader.add_constructor(None, ConfigLoader.construct_unsupported)
ConfigLoader.add_implicit_resolver(
    "tag:yaml.org,2002:float", re.compile(r"^[-+]?[0-9][0-9_]*(?:\.[0-9_]*)?[eE][-+]?[0-9]+$"), list("-+0123456789"))


def load_yaml_text(text: str, loader_class: type[ConfigLoader] | None = None) -> Any:
    """``text`` as YAML data, by `ConfigLoader` or a subclass (safe: plain data only, never an object built from a
    tag)."""
    loader = (loader_class or ConfigLoader)(text)  # PyYAML's own loading steps, with the SafeLoader subclass
    try:
        data = loader.get_single_data()
    except RecursionError:  # a path PyYAML recurses on that the composer's count does not see
        raise NestingError(None, None, f"nests deeper than {limits.MAX_NESTING_DEPTH} levels", None) from None
    finally:
        loader.dispose()
    if limits.deeper_than(data, limits.MAX_NESTING_DEPTH):  # aliases nest without composing: count the data
        raise NestingError(None, None, f"nests deeper than {limits.MAX_NESTING_DEPTH} levels (YAML aliases "
                           "included)", None)
    return data


def _yaml_problem(exc: yaml.YAMLError) -> str:
    mark = getattr(exc, "problem_mark", None)
    where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""
    if isinstance(exc, UnsupportedTagError):
        return f"{exc.problem}{where}; a config holds plain data only."
    if isinstance(exc, NestingError):
        return f"{exc.problem}{where}; a config's lists and mappings nest at most {limits.MAX_NESTING_DEPTH} deep."
    if isinstance(exc, yaml.constructor.ConstructorError) and str(exc.problem).startswith("duplicate key"):
        return f"{exc.problem}{where}; every key may appear once."
    return f"malformed YAML{where}."


def read_yaml(path: str | Path, loader_class: type[ConfigLoader] | None = None) -> dict[str, Any]:
    """Read a YAML mapping by `load_yaml_text`; `ConfigError` if missing, not a regular file, larger than
    `limits.MAX_CONFIG_BYTES`, malformed, expanding to more than `limits.MAX_CONFIG_VALUES` values, or not a
    mapping."""
    path = Path(path)
    problem = limits.regular_file_problem(path)
    if problem is not None:
        raise ConfigError(str(path), "", problem)
    try:
        raw = limits.read_bounded(path, limits.MAX_CONFIG_BYTES)
        if raw is None:
            raise ConfigError(str(path), "", f"is larger than {limits.MAX_CONFIG_BYTES} bytes, the limit of a "
                              "config file.")
        text = raw.decode("utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(str(path), "", f"cannot read the file ({exc.__class__.__name__}).") from None
    try:
        data = load_yaml_text(text, loader_class)
    except yaml.YAMLError as exc:
        raise ConfigError(str(path), "", _yaml_problem(exc)) from None
    if limits.count_values(data, limits.MAX_CONFIG_VALUES) > limits.MAX_CONFIG_VALUES:
        raise ConfigError(str(path), "", f"expands to more than {limits.MAX_CONFIG_VALUES} values (YAML aliases "
                          "included), the limit of a config.")
    if not isinstance(data, dict):
        raise ConfigError(str(path), "", "expected a YAML mapping of keys to values.")
    return data


def parse_override(text: str) -> tuple[str, Any]:
    """Parse one ``--set KEY=VALUE``; VALUE is read as a YAML scalar (``0.1``, ``true``, ``null``, ``[1, 2]``)."""
    key, sep, raw = text.partition("=")
    if not sep or not key.strip():
        raise ConfigError("--set", text, "expected KEY=VALUE with a dotted KEY, e.g. dqn.learning_rate=0.1.")
    try:
        value = load_yaml_text(raw) if raw.strip() else None
    except yaml.YAMLError as exc:
        problem = _yaml_problem(exc)
        if problem.startswith("malformed YAML"):
            problem = f"cannot parse the value {raw!r} as YAML."
        raise ConfigError("--set", key.strip(), problem) from None
    if limits.count_values(value, limits.MAX_CONFIG_VALUES) > limits.MAX_CONFIG_VALUES:
        raise ConfigError("--set", key.strip(), f"expands to more than {limits.MAX_CONFIG_VALUES} values.")
    return key.strip(), value


def set_dotted(data: dict[str, Any], key: str, value: Any, source: str = "--set") -> None:
    """Set ``data[a][b][c] = value`` for ``key = "a.b.c"``, creating mappings on the way."""
    parts = key.split(".")
    node = data
    for i, part in enumerate(parts[:-1]):
        child = node.setdefault(part, {})
        if not isinstance(child, dict):
            raise ConfigError(source, ".".join(parts[: i + 1]), "is not a mapping, so it has no sub-keys.")
        node = child
    node[parts[-1]] = value


def apply_overrides(data: dict[str, Any], overrides: dict[str, Any], source: str = "--set") -> dict[str, Any]:
    """A deep copy of ``data`` with every dotted override applied."""
    data = copy.deepcopy(data)
    for key, value in overrides.items():
        set_dotted(data, key, value, source)
    return data


def validate(data: dict[str, Any], source: str) -> ExperimentConfig:
    """Validate a config mapping; the first problem is raised as a `ConfigError` naming ``source`` and the key."""
    try:
        config = ExperimentConfig.model_validate(data)
    except ValidationError as exc:
        key, message = first_error(exc, ExperimentConfig)
        raise ConfigError(source, key, message) from None
    return config


def resolved_map(spec: str, base_dir: Path) -> str:
    """A map file path made absolute against ``base_dir`` when the file exists there; other specs unchanged."""
    if "\n" in spec or spec in BUILTIN_MAPS or spec.startswith("random:") or Path(spec).is_absolute():
        return spec
    candidate = base_dir / spec
    return str(candidate.resolve()) if candidate.exists() else spec


def _resolve_map_path(data: dict[str, Any], base_dir: Path) -> None:
    """Make a relative ``env.kwargs.map`` file path absolute, relative to the config file when it exists there."""
    kwargs = (data.get("env") or {}).get("kwargs") if isinstance(data.get("env"), dict) else None
    if not isinstance(kwargs, dict) or not isinstance(kwargs.get("map"), str):
        return
    kwargs["map"] = resolved_map(kwargs["map"], base_dir)


def names_override(key: str, overrides: Collection[str]) -> bool:
    """True when the problem at dotted ``key`` comes from an override: the key one sets, lies under or above."""
    return any(key == k or key.startswith(f"{k}.") or k.startswith(f"{key}.") for k in overrides)


def validate_overridden(data: dict[str, Any], overrides: Collection[str], source: str,
                        override_source: str = "--set") -> ExperimentConfig:
    """Validate ``data`` (with ``overrides`` already applied); a problem at an overridden key names
    ``override_source``: ``--set a.b.c.d=1`` is the command line's mistake, not the file's."""
    try:
        return validate(data, source)
    except ConfigError as exc:
        if exc.key and names_override(exc.key, overrides):
            raise ConfigError(override_source, exc.key, exc.problem) from None
        raise


def load_config(path: str | Path, overrides: dict[str, Any] | None = None) -> ExperimentConfig:
    """Read, override and validate an experiment config file, or the built-in config of that name
    (`harness.config.builtins.experiment_file`: ``m2-best`` where no file ``m2-best`` exists)."""
    path = experiment_file(path)
    data = apply_overrides(read_yaml(path), overrides or {})
    _resolve_map_path(data, Path(path).parent)
    resolve_evaluation_maps(data, lambda spec: resolved_map(spec, Path(path).parent))
    return validate_overridden(data, list(overrides or {}), str(path))


def flat_config(config: ExperimentConfig) -> dict[str, Any]:
    """Every leaf of a config by its dotted key (``dqn.learning_rate``, ``env.kwargs.map``...), in JSON types;
    a list (``policy.net_arch``) is one leaf."""
    flat: dict[str, Any] = {}

    def walk(node: dict[str, Any], prefix: str) -> None:
        for key, value in node.items():
            if isinstance(value, dict) and value:
                walk(value, f"{prefix}{key}.")
            else:
                flat[f"{prefix}{key}"] = value

    walk(config.model_dump(mode="json"), "")
    return flat
