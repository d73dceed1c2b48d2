"""Explicit registries: every name a config may use resolves here (the learners of ``algo`` in their own table,
`harness.config.learner_table.ALGORITHMS`), never through eval or import strings.

Each table maps a config's name to an attribute of a fixed torch module, named here and nowhere else; the module
is imported the first time a value is read, so that reading and checking a config (``harness sweep``'s parent
process, ``harness report``, every exit-2 error) does not import torch (``python -c 'import torch'``: 2.7-3.5 s
of CPU on the 2-core machine, 2026-12-15).
"""

from __future__ import annotations

import importlib
from collections.abc import Iterator, Mapping, MutableMapping
from typing import Any


class LazyRegistry(MutableMapping[str, Any]):
    """Name -> object, each object ``getattr(import_module(module), attribute)`` of the fixed ``(module,
    attribute)`` the table was built with, imported on first read. Its names are known without any import."""

    def __init__(self, where: Mapping[str, tuple[str, str]]) -> None:
        self._where = dict(where)
        self._loaded: dict[str, Any] = {}

    def __getitem__(self, name: str) -> Any:
        if name not in self._loaded:
            module, attribute = self._where[name]  # KeyError for a name the table does not hold
            self._loaded[name] = getattr(importlib.import_module(module), attribute)
        return self._loaded[name]

    def __setitem__(self, name: str, value: Any) -> None:  # tests replace a loss by a spy
        self._where.setdefault(name, ("", ""))
        self._loaded[name] = value

    def __delitem__(self, name: str) -> None:
        del self._where[name]
        self._loaded.pop(name, None)

    def __contains__(self, name: object) -> bool:  # a name check imports nothing
        return name in self._where

    def __iter__(self) -> Iterator[str]:
        return iter(self._where)

    def __len__(self) -> int:
        return len(self._where)


#: ``policy.activation`` -> activation module class (``torch.nn``).
ACTIVATIONS = LazyRegistry({
    "relu": ("torch.nn", "ReLU"),
    "tanh": ("torch.nn", "Tanh"),
    "elu": ("torch.nn", "ELU"),
    "leaky_relu": ("torch.nn", "LeakyReLU"),
})

#: ``dqn.loss`` -> loss between predicted and target Q-values, mean over the batch (``torch.nn.functional``).
LOSSES = LazyRegistry({
    "mse": ("torch.nn.functional", "mse_loss"),  # the paper's section 3.7
    "huber": ("torch.nn.functional", "smooth_l1_loss"),  # Stable-Baselines3's DQN default
})


#: The definitions of convergence a config may name (``convergence.definition``), in the order reports list them;
#: `harness.core.metrics.CONVERGENCE_DEFINITIONS` holds the function of each.
CONVERGENCE_NAMES = ("first_success", "first_greedy_success", "greedy_window", "training_window", "stable_steps")

#: Definitions that only the whole run decides (a later episode can move them), so early stop cannot use them.
DECIDED_AT_END = frozenset({"stable_steps"})
