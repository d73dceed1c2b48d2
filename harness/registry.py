"""Explicit registries: every name a config may use resolves here (the learners of ``algo`` in their own table,
`harness.algos.ALGORITHMS`), never through eval or import strings."""

from __future__ import annotations

from collections.abc import Callable

import torch
import torch.nn.functional as F  # noqa: N812 - the conventional alias
from torch import nn

#: ``policy.activation`` -> activation module class.
ACTIVATIONS: dict[str, type[nn.Module]] = {
    "relu": nn.ReLU,
    "tanh": nn.Tanh,
    "elu": nn.ELU,
    "leaky_relu": nn.LeakyReLU,
}

#: ``dqn.loss`` -> loss between predicted and target Q-values (mean over the batch).
LOSSES: dict[str, Callable[[torch.Tensor, torch.Tensor], torch.Tensor]] = {
    "mse": F.mse_loss,  # the paper's section 3.7
    "huber": F.smooth_l1_loss,  # Stable-Baselines3's DQN default
}
