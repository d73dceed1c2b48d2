"""What rl-baselines3-zoo writes that is not plain YAML data, read as data: the ``OrderedDict`` tag of a zoo run's
saved ``config.yml``, the Python expressions of ``policy_kwargs`` and the ``lin_<value>`` schedules; and the
same forms written back (`harness.zoo.convert.export_zoo`, `write_ordered` for `harness.zoo.export_run`).

The zoo ``eval``s these strings (``ExperimentManager._preprocess_hyperparams``); here they are parsed with
`ast` and only literals (numbers, strings, ``True``/``False``/``None``, lists, tuples, dicts, ``dict(k=v, ...)``)
and the names of `ALLOWED_NAMES` are taken: no call, attribute or name outside that table is ever evaluated.
"""

from __future__ import annotations

import ast
import math
import re
from dataclasses import dataclass
from typing import Any

import yaml

from harness.config.loader import ConfigLoader
from harness.config.registry import ACTIVATIONS

ORDERED_DICT_TAG = "tag:yaml.org,2002:python/object/apply:collections.OrderedDict"


class ZooLoader(ConfigLoader):
    """`harness.config.loader.ConfigLoader` that also reads PyYAML's ``!!python/object/apply:collections.OrderedDict``
    (how the zoo's ``yaml.dump`` writes an ``OrderedDict``) as a plain mapping, constructing no Python object;
    every other Python tag is still refused."""

    def construct_ordered_dict(self, node: yaml.Node) -> dict[Any, Any]:
        # PyYAML writes an OrderedDict as a one-item sequence holding its [key, value] pairs.
        if isinstance(node, yaml.SequenceNode) and len(node.value) == 1 and isinstance(node.value[0],
                                                                                        yaml.SequenceNode):
            pairs = self.construct_sequence(node.value[0], deep=True)
            if all(isinstance(p, list) and len(p) == 2 for p in pairs):
                result: dict[Any, Any] = {}
                for key, value in pairs:
                    if key in result:
                        raise yaml.constructor.ConstructorError(None, None, f"duplicate key {key!r}", node.start_mark)
                    result[key] = value
                return result
        raise yaml.constructor.ConstructorError(None, None, "an OrderedDict that is not a list of [key, value] "
                                                "pairs", node.start_mark)


ZooLoader.add_constructor(ORDERED_DICT_TAG, ZooLoader.construct_ordered_dict)


@dataclass(frozen=True)
class Name:
    """A name of `ALLOWED_NAMES` found in an expression (``nn.ReLU``), by what it stands for here."""

    kind: str  #: ``activation``
    value: str  #: the harness's name for it (``relu``, a key of `harness.config.registry.ACTIVATIONS`)


#: The dotted names a zoo expression may use, and what each stands for: the activation classes of
#: `harness.config.registry.ACTIVATIONS` as the zoo writes them (``nn.ReLU``; ``th.nn.ReLU``, ``torch.nn.ReLU``).
ALLOWED_NAMES: dict[str, Name] = {
    f"{prefix}{cls.__name__}": Name("activation", name)
    for name, cls in ACTIVATIONS.items() for prefix in ("nn.", "th.nn.", "torch.nn.")
}


class ExpressionError(ValueError):
    """A zoo expression that is not one of the data forms this module reads; the message says what it met."""


#: Longest zoo expression read, in characters (the zoo's own ``policy_kwargs`` are under 200): Python's parser
#: recurses once per sign or bracket and runs out of memory on a long run of signs before any check could see it.
MAX_EXPRESSION_CHARS = 4096
#: Deepest nesting of an expression's lists, dicts and signs (``dict(net_arch=dict(pi=[64]))`` is 3 deep).
MAX_EXPRESSION_DEPTH = 50


def _dotted(node: ast.expr) -> str | None:
    parts: list[str] = []
    while isinstance(node, ast.Attribute):  # a loop, not recursion: ``a.a.a...`` may be thousands long
        parts.append(node.attr)
        node = node.value
    return ".".join([node.id, *reversed(parts)]) if isinstance(node, ast.Name) else None


def _value(node: ast.expr, depth: int = 0) -> Any:
    """The data of one expression node ``depth`` levels down (see the module docstring); `ExpressionError` for
    anything else, and for nesting deeper than `MAX_EXPRESSION_DEPTH`."""
    if depth > MAX_EXPRESSION_DEPTH:
        raise ExpressionError(f"lists, dicts or signs nested deeper than {MAX_EXPRESSION_DEPTH} levels")
    if isinstance(node, ast.Constant) and (node.value is None or isinstance(node.value, bool | int | float | str)):
        return node.value
    if isinstance(node, ast.UnaryOp) and isinstance(node.op, ast.USub | ast.UAdd):
        inner = _value(node.operand, depth + 1)
        if isinstance(inner, bool) or not isinstance(inner, int | float):
            raise ExpressionError("a sign before something that is not a number")
        return -inner if isinstance(node.op, ast.USub) else inner
    if isinstance(node, ast.List | ast.Tuple):
        return [_value(item, depth + 1) for item in node.elts]  # YAML and the config have lists only
    if isinstance(node, ast.Dict):
        if any(k is None for k in node.keys):
            raise ExpressionError("a ** expansion")
        return {_key(k, depth + 1): _value(v, depth + 1)  # type: ignore[arg-type]
                for k, v in zip(node.keys, node.values, strict=True)}
    if isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id == "dict":
        if node.args or any(k.arg is None for k in node.keywords):
            raise ExpressionError("dict() with positional or ** arguments")
        return {k.arg: _value(k.value, depth + 1) for k in node.keywords}
    dotted = _dotted(node)
    if dotted is not None:
        if dotted in ALLOWED_NAMES:
            return ALLOWED_NAMES[dotted]
        shown = dotted if len(dotted) <= 60 else f"{dotted[:60]}..."
        raise ExpressionError(f"the name {shown!r}, which is not one the harness knows (it knows "
                              f"{', '.join(sorted(n for n in ALLOWED_NAMES if n.startswith('nn.')))})")
    raise ExpressionError(f"{ast.dump(node)[:60]}..., which is not a literal, dict(...) or a known name")


def _key(node: ast.expr, depth: int) -> str:
    key = _value(node, depth)
    if not isinstance(key, str):
        raise ExpressionError(f"the dict key {key!r}, which is not a string")
    return key


def parse_expression(text: str) -> Any:
    """The data of a zoo expression string (``"dict(net_arch=[64, 64], activation_fn=nn.ReLU)"``): literals,
    ``dict(...)`` and `Name` for the names of `ALLOWED_NAMES`; `ExpressionError` for any other form (a call, an
    operator, an unknown name), which is never evaluated; longer than `MAX_EXPRESSION_CHARS` or nested deeper
    than `MAX_EXPRESSION_DEPTH`, it is refused before Python's parser or this one could run out of stack."""
    if len(text) > MAX_EXPRESSION_CHARS:
        raise ExpressionError(f"{len(text)} characters, more than the {MAX_EXPRESSION_CHARS} of an expression read")
    try:
        tree = ast.parse(text.strip(), mode="eval")
    except (SyntaxError, ValueError):  # ValueError: a NUL character
        raise ExpressionError("text that is not a Python expression") from None
    except (RecursionError, MemoryError):  # the parser's own recursion, on thousands of signs
        raise ExpressionError(f"lists, dicts or signs nested deeper than {MAX_EXPRESSION_DEPTH} levels") from None
    return _value(tree.body)


#: ``lin_<initial>``: the zoo's linear schedule, from ``initial`` to 0 over training (its SimpleLinearSchedule).
LINEAR = re.compile(r"^lin_(?P<initial>[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?)$")


def parse_schedule(text: str) -> dict[str, Any]:
    """``lin_0.001`` as the config's schedule ``{schedule: linear, initial: 0.001}``
    (`harness.config.sections.SCHEDULES`); `ExpressionError` for any other string."""
    match = LINEAR.match(text.strip())
    if match is None or not math.isfinite(float(match["initial"])):
        raise ExpressionError(f"{text!r}, which is not a schedule the harness knows (lin_<number>)")
    return {"schedule": "linear", "initial": float(match["initial"])}


def write_schedule(value: dict[str, Any]) -> str:
    """The zoo's form of a config schedule: ``{schedule: linear, initial: 0.001}`` -> ``lin_0.001``."""
    assert value.get("schedule") == "linear", value
    return f"lin_{value['initial']!r}"


def write_expression(value: Any) -> str:
    """``value`` (data and `Name`) as the Python expression the zoo evaluates: mappings as ``dict(k=v, ...)``
    when every key is an identifier, activations as ``nn.ReLU``."""
    if isinstance(value, Name):
        return f"nn.{ACTIVATIONS[value.value].__name__}"
    if isinstance(value, dict):
        if all(isinstance(k, str) and k.isidentifier() for k in value):
            return "dict(" + ", ".join(f"{k}={write_expression(v)}" for k, v in value.items()) + ")"
        return "{" + ", ".join(f"{k!r}: {write_expression(v)}" for k, v in value.items()) + "}"
    if isinstance(value, list | tuple):
        return "[" + ", ".join(write_expression(v) for v in value) + "]"
    if value is None or isinstance(value, bool | int | float | str):
        return repr(value)
    raise TypeError(f"cannot write {value!r} as a zoo expression")


class OrderedMapping(dict):
    """A mapping that `ZooDumper` writes with the zoo's ``OrderedDict`` tag (an inner mapping stays plain)."""


class ZooDumper(yaml.SafeDumper):
    """`yaml.SafeDumper` that writes an `OrderedMapping` as the zoo's ``yaml.dump`` writes an ``OrderedDict``
    (the tag `ORDERED_DICT_TAG` over a one-item sequence of ``[key, value]`` pairs), as in a zoo run's
    ``config.yml`` and ``args.yml``; what it holds must be plain data (no other Python tag is ever written)."""


def _represent_ordered(dumper: ZooDumper, data: OrderedMapping) -> yaml.Node:
    return dumper.represent_sequence(ORDERED_DICT_TAG, [[[key, value] for key, value in data.items()]])


ZooDumper.add_representer(OrderedMapping, _represent_ordered)


def write_ordered(data: dict[str, Any], sort: bool = True) -> str:
    """``data`` as the zoo writes a run's ``config.yml`` or ``args.yml``: an ``OrderedDict`` of its keys, sorted
    as the zoo sorts them when ``sort``; `ZooLoader` (and the zoo's own loader) read it back as ``data``."""
    items = sorted(data.items()) if sort else list(data.items())
    return yaml.dump(OrderedMapping(items), Dumper=ZooDumper, default_flow_style=False)  # inner keys sorted, as PyYAML
