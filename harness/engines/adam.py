"""Adam with one set of moments, one step count, one learning rate and one epsilon per run of a batch.

A single ``torch.optim.Adam`` over stacked parameters equals N independent Adams only when every member steps
together with the same hyper-parameters; here runs join and leave the batch at different times, differ in
learning rate and warm up for different numbers of steps, so each run keeps its own step count.

Definition (PyTorch's single-tensor Adam, ``torch.optim.adam._single_tensor_adam``, torch 2.x), for run k at its
step t_k (counted from 1), with gradient g of its parameters:

    m <- m + (1 - beta1) (g - m)                    (``lerp``)
    v <- beta2 v + (1 - beta2) g^2
    p <- p - (lr_k / (1 - beta1^t_k)) m / (sqrt(v) / sqrt(1 - beta2^t_k) + eps_k)

It is computed by PyTorch's fused Adam kernel (``torch._fused_adam_``, what ``torch.optim.Adam(fused=True)``
runs, and what SB3's optimiser is here), on each run's rows with that run's step count, so a run's update is
bit for bit the one ``torch.optim.Adam(fused=True)`` makes (tests/engines/test_batched_engine.py).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch

#: SB3's (and torch's) Adam betas; the config has no key for them.
BETAS = (0.9, 0.999)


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
        self._step_tensors: list[torch.Tensor] = []
        self._cached: tuple[tuple[int, ...], list] | None = None

    def add(self, lr: float, eps: float, state: Sequence[tuple[torch.Tensor, torch.Tensor]] | None = None,
            steps: int = 0) -> None:
        """Append one run: zero moments (a fresh Adam), or ``state``'s (exp_avg, exp_avg_sq) per parameter."""
        for i in range(len(self.exp_avg)):
            m = state[i][0] if state else torch.zeros(self.exp_avg[i].shape[1:])
            v = state[i][1] if state else torch.zeros(self.exp_avg_sq[i].shape[1:])
            self.exp_avg[i] = torch.cat([self.exp_avg[i], m[None].float()])
            self.exp_avg_sq[i] = torch.cat([self.exp_avg_sq[i], v[None].float()])
        self.steps = np.append(self.steps, steps)
        self._step_tensors.append(torch.tensor(float(steps)))
        self.lr = np.append(self.lr, lr)
        self.eps = np.append(self.eps, eps)

    def keep(self, rows: np.ndarray) -> None:
        """Keep only the runs at ``rows`` (in that order)."""
        index = torch.as_tensor(rows, dtype=torch.long)
        self.exp_avg = [m[index] for m in self.exp_avg]
        self.exp_avg_sq = [v[index] for v in self.exp_avg_sq]
        self.steps, self.lr, self.eps = self.steps[rows], self.lr[rows], self.eps[rows]
        self._step_tensors = [self._step_tensors[int(row)] for row in rows]

    def run_state(self, row: int) -> list[tuple[torch.Tensor, torch.Tensor]]:
        """Run ``row``'s (exp_avg, exp_avg_sq) per parameter (copies)."""
        return [(m[row].clone(), v[row].clone()) for m, v in zip(self.exp_avg, self.exp_avg_sq, strict=True)]

    @torch.no_grad()
    def step(self, params: Sequence[torch.Tensor], active: np.ndarray | None = None) -> None:
        """One Adam update of the runs where ``active`` (B,) is True (all when None), from ``params``' ``.grad``;
        the other runs' parameters, moments and step counts stay as they are.

        Each run's rows go through ``torch._fused_adam_``, the kernel of ``torch.optim.Adam(fused=True)`` that
        SB3's optimiser runs here (`harness.learners.dqn.build_model`), called once per (learning rate, eps) among
        the runs, with each run's own step count: the update is the one SB3's Adam makes, to the bit, and it
        works through one run's tensors at a time (a few hundred kB, in cache) rather than through the whole
        batch's per elementwise operation.
        """
        mask = np.ones(len(self.steps), dtype=bool) if active is None else np.asarray(active, dtype=bool)
        if not mask.any():
            return
        self.steps = self.steps + mask
        rows = np.flatnonzero(mask)
        for row in rows:
            self._step_tensors[row] += 1
        views = self._views(params)
        groups: dict[tuple[float, float], list[int]] = {}
        for row in rows:
            groups.setdefault((float(self.lr[row]), float(self.eps[row])), []).append(int(row))
        beta1, beta2 = self.betas
        for (lr, eps), members in groups.items():
            lists = [[t for row in members for t in views[row][j]] for j in range(4)]
            steps = [self._step_tensors[row] for row in members for _ in params]
            torch._fused_adam_(*lists, [], steps, amsgrad=False, lr=lr, beta1=beta1, beta2=beta2,
                               weight_decay=0.0, eps=eps, maximize=False, grad_scale=None, found_inf=None)

    def _views(self, params: Sequence[torch.Tensor]) -> list[tuple[list[torch.Tensor], ...]]:
        """Per run: its rows of the parameters, gradients, first and second moments (views, kept while the
        tensors stay the same)."""
        key = tuple(id(t) for p in params for t in (p, p.grad)) + tuple(id(t) for t in self.exp_avg + self.exp_avg_sq)
        if self._cached is None or self._cached[0] != key:
            views = [tuple([t[row] for t in tensors] for tensors in
                           (list(params), [p.grad for p in params], self.exp_avg, self.exp_avg_sq))
                     for row in range(len(self.steps))]
            self._cached = (key, views)
        return self._cached[1]
