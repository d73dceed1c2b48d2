"""The Q-networks of a batch of runs, stacked: one online and one target multilayer perceptron per run, each
layer's weights of every run in one tensor, evaluated for all runs at once by batched matrix products.

Layer l of run k computes ``h @ W_l[k].T + b_l[k]`` (``torch.nn.Linear``'s definition, with ``W_l[k]`` of
shape (out, in) as SB3 stores it), followed by the activation on every layer but the last: SB3's
``QNetwork`` (Flatten -> Linear -> act -> ... -> Linear) for ``policy.net_arch`` and ``policy.activation``.
Inputs are observations flattened to (runs, N, features), float32; outputs (runs, N, actions).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch
from torch import nn

from harness.config.registry import ACTIVATIONS


def linear_layers(module: nn.Module) -> list[nn.Linear]:
    """The ``nn.Linear`` layers of an SB3 Q-network, in order."""
    return [m for m in module.modules() if isinstance(m, nn.Linear)]


class StackedMLP:
    """Stacked weights (runs, out, in) and biases (runs, out) of one MLP per run (online or target)."""

    def __init__(self, sizes: Sequence[int], activation: str) -> None:
        self.sizes = list(sizes)
        self.act = ACTIVATIONS[activation]()
        self.weights = [torch.zeros((0, o, i)) for i, o in zip(self.sizes[:-1], self.sizes[1:], strict=True)]
        self.biases = [torch.zeros((0, o)) for o in self.sizes[1:]]

    @property
    def params(self) -> list[torch.Tensor]:
        """Weights and biases, layer by layer (w0, b0, w1, b1, ...)."""
        return [t for pair in zip(self.weights, self.biases, strict=True) for t in pair]

    def _set(self, params: list[torch.Tensor], grad: bool) -> None:
        self.weights = [p.detach().requires_grad_(grad) for p in params[0::2]]
        self.biases = [p.detach().requires_grad_(grad) for p in params[1::2]]

    def add(self, layers: Sequence[nn.Linear], grad: bool) -> None:
        """Append one run whose layers are ``layers`` (copied)."""
        rows = [t for layer in layers for t in (layer.weight.detach(), layer.bias.detach())]
        self._set([torch.cat([p.detach(), r[None].float()]) for p, r in zip(self.params, rows, strict=True)], grad)

    def keep(self, rows: np.ndarray, grad: bool) -> None:
        """Keep only the runs at ``rows`` (in that order)."""
        index = torch.as_tensor(rows, dtype=torch.long)
        self._set([p.detach()[index] for p in self.params], grad)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Q-values (runs, N, actions) of observations ``x`` (runs, N, features)."""
        last = len(self.weights) - 1
        for i, (w, b) in enumerate(zip(self.weights, self.biases, strict=True)):
            x = torch.baddbmm(b.unsqueeze(1), x, w.mT)
            if i < last:
                x = self.act(x)
        return x

    def forward_rows(self, rows: np.ndarray, x: torch.Tensor) -> torch.Tensor:
        """Q-values (len(rows), N, actions) of the runs at ``rows`` for observations ``x`` (len(rows), N,
        features): `forward` on those runs' weights alone."""
        index = torch.as_tensor(rows, dtype=torch.long)
        last = len(self.weights) - 1
        for i, (w, b) in enumerate(zip(self.weights, self.biases, strict=True)):
            x = torch.baddbmm(b[index].unsqueeze(1), x, w[index].mT)
            if i < last:
                x = self.act(x)
        return x

    def forward_one(self, row: int, x: torch.Tensor) -> torch.Tensor:
        """Q-values (N, actions) of run ``row`` alone for observations ``x`` (N, features)."""
        last = len(self.weights) - 1
        for i, (w, b) in enumerate(zip(self.weights, self.biases, strict=True)):
            x = torch.addmm(b[row], x, w[row].T)
            if i < last:
                x = self.act(x)
        return x

    def write_into(self, row: int, layers: Sequence[nn.Linear]) -> None:
        """Copy run ``row``'s weights into ``layers`` (an SB3 Q-network's, to save it)."""
        with torch.no_grad():
            for layer, w, b in zip(layers, self.weights, self.biases, strict=True):
                layer.weight.copy_(w[row])
                layer.bias.copy_(b[row])


class BatchedQNets:
    """Online (trained) and target networks of a batch of runs.

    Target update of run k with rate tau_k (SB3's ``polyak_update``): ``target <- (1 - tau_k) target + tau_k
    online``; tau 1 is a copy.
    """

    def __init__(self, sizes: Sequence[int], activation: str) -> None:
        self.online = StackedMLP(sizes, activation)
        self.target = StackedMLP(sizes, activation)

    def __len__(self) -> int:
        return int(self.online.weights[0].shape[0])

    def add(self, online: nn.Module, target: nn.Module) -> None:
        """Append one run, its weights copied from SB3's q_net and q_net_target."""
        self.online.add(linear_layers(online), grad=True)
        self.target.add(linear_layers(target), grad=False)

    def keep(self, rows: np.ndarray) -> None:
        self.online.keep(rows, grad=True)
        self.target.keep(rows, grad=False)

    @torch.no_grad()
    def update_target(self, rows: np.ndarray, tau: np.ndarray) -> None:
        """Polyak-update the targets of runs ``rows`` (ascending) with their ``tau`` (same length), in SB3's own
        arithmetic (``polyak_update``: ``target.mul_(1 - tau)`` then ``torch.add(target, online, alpha=tau)``,
        one rounding for the product and the sum), so that a soft update is bit for bit SB3's; runs are updated
        in groups of equal tau, the whole batch in place when every run takes part. tau 1 is a copy."""
        if len(rows) == 0:
            return
        for value in np.unique(tau):
            members = rows[tau == value]
            whole = len(members) == len(self)
            index = torch.as_tensor(members, dtype=torch.long)
            for t, o in zip(self.target.params, self.online.params, strict=True):
                if value == 1.0:  # SB3's 0 * target + 1 * online, for finite weights
                    if whole:
                        t.copy_(o)
                    else:
                        t[index] = o[index]
                    continue
                part = t if whole else t[index]
                part.mul_(float(1 - value))
                torch.add(part, o if whole else o[index], alpha=float(value), out=part)
                if not whole:
                    t[index] = part
