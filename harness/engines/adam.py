"""Adam with one set of moments, one step count, one learning rate and one epsilon per run of a batch.

A single ``torch.optim.Adam`` over stacked parameters equals N independent Adams only when every member steps
together with the same hyper-parameters; here runs join and leave the batch at different times, differ in
learning rate and warm up for different numbers of steps, so each run keeps its own step count.

Definition (PyTorch's single-tensor Adam, ``torch.optim.adam._single_tensor_adam``, torch 2.x), for run k at its
step t_k (counted from 1), with gradient g of its parameters:

    m <- m + (1 - beta1) (g - m)                    (``lerp``)
    v <- beta2 v + (1 - beta2) g^2
    p <- p - (lr_k / (1 - beta1^t_k)) m / (sqrt(v) / sqrt(1 - beta2^t_k) + eps_k)

The last line is computed as ``p.addcdiv_(m * -(lr_k / (1 - beta1^t_k)), denominator)``, in PyTorch's order of
operations, so that a run's update rounds as the single-tensor Adam's does (tests/test_batched_engine.py).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch

#: SB3's (and torch's) Adam betas; the config has no key for them.
BETAS = (0.9, 0.999)


def _per_run(values: np.ndarray, like: torch.Tensor) -> torch.Tensor:
    """A (B,) float64 array as a float32 tensor that broadcasts over ``like`` (B, ...)."""
    return torch.as_tensor(values, dtype=torch.float32).view(-1, *([1] * (like.dim() - 1)))


class PerRunAdam:
    """Adam state of a batch of runs whose parameters are stacked along dimension 0 (one row per run).

    Attributes:
        exp_avg, exp_avg_sq: first and second moments, one tensor per stacked parameter, shape of the parameter.
        steps: (B,) int64, the updates each run has made.
        lr, eps: (B,) float64, each run's learning rate and Adam epsilon.
    """

    def __init__(self, shapes: Sequence[torch.Size], betas: tuple[float, float] = BETAS) -> None:
        self.betas = betas
        self.exp_avg = [torch.zeros((0, *shape[1:])) for shape in shapes]
        self.exp_avg_sq = [torch.zeros((0, *shape[1:])) for shape in shapes]
        self.steps = np.zeros(0, dtype=np.int64)
        self.lr = np.zeros(0)
        self.eps = np.zeros(0)

    def add(self, lr: float, eps: float, state: Sequence[tuple[torch.Tensor, torch.Tensor]] | None = None,
            steps: int = 0) -> None:
        """Append one run: zero moments (a fresh Adam), or ``state``'s (exp_avg, exp_avg_sq) per parameter."""
        for i in range(len(self.exp_avg)):
            m = state[i][0] if state else torch.zeros(self.exp_avg[i].shape[1:])
            v = state[i][1] if state else torch.zeros(self.exp_avg_sq[i].shape[1:])
            self.exp_avg[i] = torch.cat([self.exp_avg[i], m[None].float()])
            self.exp_avg_sq[i] = torch.cat([self.exp_avg_sq[i], v[None].float()])
        self.steps = np.append(self.steps, steps)
        self.lr = np.append(self.lr, lr)
        self.eps = np.append(self.eps, eps)

    def keep(self, rows: np.ndarray) -> None:
        """Keep only the runs at ``rows`` (in that order)."""
        index = torch.as_tensor(rows, dtype=torch.long)
        self.exp_avg = [m[index] for m in self.exp_avg]
        self.exp_avg_sq = [v[index] for v in self.exp_avg_sq]
        self.steps, self.lr, self.eps = self.steps[rows], self.lr[rows], self.eps[rows]

    def run_state(self, row: int) -> list[tuple[torch.Tensor, torch.Tensor]]:
        """Run ``row``'s (exp_avg, exp_avg_sq) per parameter (copies)."""
        return [(m[row].clone(), v[row].clone()) for m, v in zip(self.exp_avg, self.exp_avg_sq, strict=True)]

    @torch.no_grad()
    def step(self, params: Sequence[torch.Tensor], active: np.ndarray | None = None) -> None:
        """One Adam update of the runs where ``active`` (B,) is True (all when None), from ``params``' ``.grad``;
        the other runs' parameters, moments and step counts stay as they are."""
        beta1, beta2 = self.betas
        every = active is None or bool(active.all())
        if not every and not active.any():
            return
        mask = np.ones(len(self.steps), dtype=bool) if every else active
        self.steps = self.steps + mask
        t = np.maximum(self.steps, 1).astype(np.float64)
        bias1, bias2 = 1 - beta1**t, 1 - beta2**t
        per_run = {}  # by number of dimensions: (-step size, sqrt of bias correction 2, eps), broadcastable
        for p in params:
            if p.dim() not in per_run:
                per_run[p.dim()] = (_per_run(-self.lr / bias1, p), _per_run(np.sqrt(bias2), p),
                                    _per_run(self.eps, p))
        for i, p in enumerate(params):
            grad, m, v = p.grad, self.exp_avg[i], self.exp_avg_sq[i]
            neg_step, bias2_sqrt, eps = per_run[p.dim()]
            new_m = m.lerp(grad, 1 - beta1)
            new_v = (v * beta2).addcmul_(grad, grad, value=1 - beta2)
            denom = (new_v.sqrt() / bias2_sqrt).add_(eps)
            new_p = p.addcdiv(new_m * neg_step, denom)
            if every:
                m.copy_(new_m)
                v.copy_(new_v)
                p.copy_(new_p)
            else:
                rows = torch.as_tensor(np.flatnonzero(mask))
                m[rows], v[rows], p[rows] = new_m[rows], new_v[rows], new_p[rows]
