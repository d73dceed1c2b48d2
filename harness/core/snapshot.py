"""The state of live objects as plain data, and putting it back: what a checkpoint keeps of a learner and its
environments (`harness.core.checkpoint`), so that reading one runs no pickled code.

`capture` turns a value into data that ``torch.load(..., weights_only=True)`` reads: numbers, strings, bytes,
tensors, and tuples, lists, sets and dicts of them. What that loader does not take is a tagged dict, whose one
key starting with NUL says what it holds: a NumPy array or scalar (``"\\0nd"``, ``"\\0np"``), a deque, a frozenset,
an ordered dict, a NumPy, Python or torch random generator (its state), an object (``"\\0obj"``: its class's
name and its attributes), a value seen before (``"\\0ref"``), or a value that is not data (``"\\0keep"``).

An object is an instance of a plain Python class (an environment, a wrapper, SB3's spaces, buffers and schedules,
the exploration schedule): its attributes are captured, but for those its ``__getstate__`` leaves out or
replaces (what pickling it would not keep either). Functions, classes, enums, named tuples, dtypes, devices,
configs and objects of C classes are not data: they are marked ``keep``.

`restore` reads such data back against the objects that a run built afresh from the same config holds in the
same places (``fresh``): every object is a new instance of the fresh counterpart's class, holding the captured
attributes and, where it kept nothing, the fresh object's, as unpickling the object would give. No class is
looked up by a name the data holds: an object is built only as an instance of a class the fresh objects have, or
of the map's value classes that a fresh graph may lack (`_value_classes`: a map drawn at a reset, a patrol chosen
at one), so the data can only give data. Values shared in the captured graph are shared in the restored one
(each is captured once and referenced after).
"""

from __future__ import annotations

import collections
import enum
import io
import random
import types
from typing import Any

import numpy as np
import pydantic
import torch

#: The first character of a tag key (a dict with a key that starts with it is captured as ``"\\0dict"``).
TAG = "\x00"
#: NumPy bit generators a captured generator may name.
BIT_GENERATORS = ("PCG64", "PCG64DXSM", "MT19937", "Philox", "SFC64")
#: Plain data, stored as it is.
PRIMITIVES = (type(None), bool, int, float, complex, str, bytes)
#: Types that are never data: they come from the code and the config, so the fresh object's are kept.
NOT_DATA = (type, types.FunctionType, types.BuiltinFunctionType, types.MethodType, types.ModuleType, enum.Enum,
            pydantic.BaseModel, torch.nn.Module, io.IOBase, np.dtype, torch.device)


class SnapshotMismatchError(ValueError):
    """Captured data that does not fit the objects of the run it is restored into (``path``: where)."""


def _value_classes() -> dict[str, type]:
    from envs.gridmap import GridMap
    from envs.movers import Patrol

    return {qualified_name(cls): cls for cls in (GridMap, Patrol)}


def qualified_name(cls: type) -> str:
    return f"{cls.__module__}.{cls.__qualname__}"


def lineage(cls: type) -> list[str]:
    """The qualified names of ``cls`` and its bases, nearest first (``object`` left out)."""
    return [qualified_name(c) for c in cls.__mro__ if c is not object]


def same_kind(live: type, name: str, bases: list[str]) -> bool:
    """Whether a live object of class ``live`` takes the state of a captured ``name`` (whose bases were
    ``bases``): the same class, or one derived from the other. rl-baselines3-zoo, once imported, replaces
    Gymnasium's ``TimeLimit`` with its ``PatchedTimeLimit`` subclass, so one process may build either."""
    return name in lineage(live) or qualified_name(live) in bases


def _is_object(value: Any) -> bool:
    """An instance of a plain Python class, which `restore` can build again from its attributes."""
    cls = type(value)
    return hasattr(value, "__dict__") and cls.__new__ is object.__new__ and not isinstance(value, NOT_DATA)


def _plain_key(key: Any) -> bool:
    """A dict key or set element that ``weights_only`` reads as it is."""
    if isinstance(key, tuple) and type(key) is tuple:
        return all(_plain_key(k) for k in key)
    return type(key) in PRIMITIVES and not (isinstance(key, str) and key.startswith(TAG))


class _Capture:
    """One capture: the values seen so far, numbered in the order met (the order `_Restore` meets them)."""

    def __init__(self) -> None:
        self.seen: dict[int, tuple[int, Any]] = {}  # id -> (number, the value, kept alive while capturing)

    def _first(self, value: Any) -> dict[str, Any] | None:
        """A reference to ``value`` if it was captured before; else None, and it is numbered now."""
        if id(value) in self.seen:
            return {f"{TAG}ref": self.seen[id(value)][0]}
        self.seen[id(value)] = (len(self.seen), value)
        return None

    def value(self, value: Any) -> Any:
        kind = type(value)
        if kind in PRIMITIVES or isinstance(value, torch.Tensor):
            return value
        if kind is tuple:
            return tuple(self.value(v) for v in value)
        if isinstance(value, NOT_DATA):
            return {f"{TAG}keep": None}
        if kind in (list, dict, set, collections.deque, collections.OrderedDict, np.ndarray) or _is_object(value) \
                or isinstance(value, (np.random.Generator, np.random.RandomState, random.Random, torch.Generator)):
            ref = self._first(value)
            if ref is not None:
                return ref
        if kind is list:
            return [self.value(v) for v in value]
        if kind is dict:
            return self._dict(value)
        if kind is collections.OrderedDict:
            return {f"{TAG}odict": [(self.value(k), self.value(v)) for k, v in value.items()]}
        if kind is collections.deque:
            return {f"{TAG}deque": [self.value(v) for v in value], "maxlen": value.maxlen}
        if kind in (set, frozenset):
            items = value if all(_plain_key(v) for v in value) else [self.value(v) for v in value]
            return {f"{TAG}{kind.__name__}": list(items)}
        if kind is np.ndarray:
            return self._array(value)
        if isinstance(value, np.generic) and not isinstance(value, np.object_):
            return {f"{TAG}np": value.dtype.str, "bytes": value.tobytes()}
        if isinstance(value, np.random.Generator):
            return {f"{TAG}generator": self.value(value.bit_generator.state)}
        if isinstance(value, np.random.RandomState):
            return {f"{TAG}randomstate": self.value(value.get_state(legacy=True))}
        if isinstance(value, random.Random):
            return {f"{TAG}pyrandom": self.value(value.getstate())}
        if isinstance(value, torch.Generator):
            return {f"{TAG}torchgen": value.get_state()}
        if _is_object(value):
            return self._object(value)
        return {f"{TAG}keep": None}

    def _dict(self, value: dict[Any, Any]) -> dict[Any, Any]:
        if all(_plain_key(k) for k in value):
            return {k: self.value(v) for k, v in value.items()}
        return {f"{TAG}dict": [(self.value(k), self.value(v)) for k, v in value.items()]}

    def _array(self, value: np.ndarray) -> dict[str, Any]:
        if value.dtype == object:
            return {f"{TAG}ndo": [self.value(v) for v in value.ravel().tolist()], "shape": value.shape}
        if value.dtype.isnative and value.dtype.kind in "biufc" and value.dtype.names is None:
            data = value if value.flags.c_contiguous and value.flags.writeable else value.copy()
            return {f"{TAG}nd": torch.from_numpy(data), "dtype": value.dtype.str, "shape": value.shape}
        dtype = value.dtype.descr if value.dtype.names is not None else value.dtype.str  # a record's fields too
        return {f"{TAG}nd": np.ascontiguousarray(value).tobytes(), "dtype": dtype, "shape": value.shape}

    def _object(self, value: Any) -> dict[str, Any]:
        attrs = vars(value)
        getstate = type(value).__getstate__
        if getstate is not object.__getstate__:  # what pickling it leaves out or replaces is not its state
            state = value.__getstate__()
            attrs = {k: v for k, v in attrs.items() if isinstance(state, dict) and k in state and state[k] is v}
        return {f"{TAG}obj": qualified_name(type(value)), "attrs": {k: self.value(v) for k, v in attrs.items()},
                "bases": lineage(type(value))[1:]}


def capture(value: Any) -> Any:
    """``value`` as data that ``torch.load(..., weights_only=True)`` reads (module docstring)."""
    return _Capture().value(value)


def holds_objects(data: Any) -> bool:
    """Whether captured ``data`` holds an object or a kept value, which only `restore` can put back."""
    if isinstance(data, dict):
        if any(isinstance(k, str) and k in (f"{TAG}obj", f"{TAG}keep") for k in data):
            return True
        return any(holds_objects(v) for v in data.values())
    if isinstance(data, (list, tuple)):
        return any(holds_objects(v) for v in data)
    return False


_MISSING = object()


class _Restore:
    """One restore: the values made so far, numbered as `_Capture` numbered them."""

    def __init__(self) -> None:
        self.made: list[Any] = []
        self.classes = _value_classes()

    def _made(self, value: Any) -> Any:
        self.made.append(value)
        return value

    def value(self, data: Any, fresh: Any, path: str) -> Any:
        if type(data) in PRIMITIVES or isinstance(data, torch.Tensor):
            return data
        if type(data) is tuple:
            return tuple(self.value(v, _item(fresh, i, len(data)), f"{path}[{i}]") for i, v in enumerate(data))
        if type(data) is list:
            made = self._made([])
            made.extend(self.value(v, _item(fresh, i, len(data)), f"{path}[{i}]") for i, v in enumerate(data))
            return made
        if type(data) is not dict:
            raise SnapshotMismatchError(f"{path}: a {type(data).__name__}, which no capture writes")
        tags = [k for k in data if isinstance(k, str) and k.startswith(TAG)]
        if not tags:
            made = self._made({})
            for key, item in data.items():
                made[key] = self.value(item, _entry(fresh, key), f"{path}[{key!r}]")
            return made
        return self._tagged(tags[0][1:], data, fresh, path)

    def _tagged(self, tag: str, data: dict[str, Any], fresh: Any, path: str) -> Any:
        body = data[TAG + tag]
        if tag == "ref":
            return self.made[body]
        if tag == "keep":
            if fresh is _MISSING:
                raise SnapshotMismatchError(f"{path}: this run holds nothing where the checkpoint kept a value")
            return fresh
        if tag in ("dict", "odict"):
            made = self._made({} if tag == "dict" else collections.OrderedDict())
            for key, item in body:
                key = self.value(key, _MISSING, path)
                made[key] = self.value(item, _entry(fresh, key), f"{path}[{key!r}]")
            return made
        if tag == "deque":
            made = self._made(collections.deque(maxlen=data["maxlen"]))
            made.extend(self.value(v, _MISSING, path) for v in body)
            return made
        if tag in ("set", "frozenset"):
            items = [self.value(v, _MISSING, path) for v in body]
            return self._made(set(items)) if tag == "set" else frozenset(items)
        if tag == "ndo":
            made = self._made(np.empty(len(body), dtype=object))
            for i, item in enumerate(body):
                made[i] = self.value(item, _MISSING, f"{path}[{i}]")
            return made.reshape(tuple(data["shape"]))
        if tag == "nd":
            return self._made(_array(body, data, path))
        if tag == "np":
            return np.frombuffer(data["bytes"], dtype=np.dtype(body))[0]
        if tag in ("generator", "randomstate", "pyrandom", "torchgen"):
            return self._generator(tag, body, path)
        if tag == "obj":
            return self._object(body, data["attrs"], fresh, path, data.get("bases", []))
        raise SnapshotMismatchError(f"{path}: an unknown tag {tag!r}")

    def _generator(self, tag: str, body: Any, path: str) -> Any:
        index = len(self.made)
        self.made.append(None)  # numbered before its state's values, as the capture numbered it
        if tag == "torchgen":
            generator: Any = torch.Generator()
            generator.set_state(body)
        elif tag == "pyrandom":
            generator = random.Random()
            generator.setstate(self.value(body, _MISSING, path))
        elif tag == "randomstate":
            generator = np.random.RandomState()
            generator.set_state(self.value(body, _MISSING, path))
        else:
            state = self.value(body, _MISSING, path)
            name = state.get("bit_generator") if isinstance(state, dict) else None
            if name not in BIT_GENERATORS:
                raise SnapshotMismatchError(f"{path}: a generator of an unknown kind {name!r}")
            bits = getattr(np.random, name)()
            bits.state = state
            generator = np.random.Generator(bits)
        self.made[index] = generator
        return generator

    def _object(self, name: str, attrs: dict[str, Any], fresh: Any, path: str, bases: list[str]) -> Any:
        matched = fresh is not _MISSING and _is_object(fresh) and same_kind(type(fresh), name, bases)
        cls = type(fresh) if matched else self.classes.get(name)
        if cls is None:
            here = "nothing" if fresh is _MISSING or fresh is None else f"a {qualified_name(type(fresh))}"
            raise SnapshotMismatchError(f"{path}: the checkpoint holds a {name} where this run holds {here}")
        self.classes[name] = cls
        made = self._made(object.__new__(cls))
        if matched:
            made.__dict__.update(vars(fresh))  # what the capture kept: the fresh object's
        for key, item in attrs.items():
            value = self.value(item, vars(fresh).get(key, _MISSING) if matched else _MISSING, f"{path}.{key}")
            made.__dict__[key] = value
        return made


def _item(fresh: Any, index: int, length: int) -> Any:
    if isinstance(fresh, (list, tuple)) and len(fresh) == length:
        return fresh[index]
    return _MISSING


def _entry(fresh: Any, key: Any) -> Any:
    if isinstance(fresh, dict):
        try:
            return fresh.get(key, _MISSING)
        except TypeError:  # an unhashable key
            return _MISSING
    return _MISSING


def _array(body: Any, data: dict[str, Any], path: str) -> np.ndarray:
    shape = tuple(data["shape"])
    dtype = np.dtype(data["dtype"])
    if isinstance(body, torch.Tensor):
        array = body.numpy()
        if array.dtype != dtype:
            raise SnapshotMismatchError(f"{path}: an array of {array.dtype} said to be {dtype}")
        return array.reshape(shape)
    return np.frombuffer(bytearray(body), dtype=dtype).reshape(shape)


def restore(data: Any, fresh: Any = _MISSING) -> Any:
    """The value that `capture` gave ``data`` for, rebuilt against ``fresh``: the value a run built afresh from
    the same config holds in its place (module docstring). Raises `SnapshotMismatchError` where they do not fit."""
    return _Restore().value(data, fresh, "state")
