"""The batch loop: every run of a batch takes one step in its own environment, then the network work of all of
them (action choice, target updates, one TD update each) is done at once on stacked weights.

Per run, one iteration of `BatchGroup.step` is one iteration of SB3 2.9's ``OffPolicyAlgorithm.learn`` with
``train_freq=1`` step and ``gradient_steps=1``, in SB3's order (``collect_rollouts``, ``DQN._on_step``,
``PaperDQN.train``):

1. action: during the first ``learning_starts`` steps a uniform random move (the action space's own generator;
   with action masking a uniform free move, ``rng.choice``); then with probability epsilon (``rng.rand()``) a
   random move, else the greedy one (among free moves with masking);
2. environment step; the episode's reward; the epsilon schedule's step; at the end of an episode the recorder
   (greedy rollout with the weights as they are before this step's update: the Q-values of every run whose
   episode ended in this step come from one batched forward pass) and the schedule's episode advance;
   a run the recorder stops leaves the batch here, as SB3's callback stops ``learn`` before the transition is
   stored;
3. the transition into the run's replay memory (done = terminated, not time-limit truncated:
   ``handle_timeout_termination``), the environment reset after an episode;
4. target update when the run's step count is a multiple of its ``target_update_interval`` (Polyak with tau);
5. once the run's timesteps exceed ``learning_starts``: one TD update on a uniform minibatch of its memory,
   loss MSE or Huber (``dqn.loss``), target max over free moves with ``mask_target``, gradient norm clipped at
   ``max_grad_norm``, the run's own Adam (`harness.engines.adam.PerRunAdam`).

Every random number a run uses comes from its own generators, seeded with its seed exactly as SB3 seeds the
global ones (`harness.engines.run_state.RunState`), so runs of one batch draw independently of each other.

Floating point: the networks of all runs are evaluated and differentiated together by batched matrix products
(``baddbmm``, `harness.engines.network`), SB3's by ``nn.Linear``'s per-run ``addmm``. Which kernel each gets
depends on the CPU (on an AMD EPYC with AVX-512 the weight gradient of the last layer differs in the last bit
from the first update on, on the Intel Xeon the engines were first measured on it did not), so one update is
SB3's to rounding (about 1e-6, tests/engines/test_batched_engine.py) and whole runs are SB3's in distribution; they are
SB3's episode for episode only where the CPU happens to round both alike. ``sb3_kernels=True`` computes every
run's forward pass, TD loss, gradient and clipping with SB3's own calls on that run's weights alone (``addmm``
per run, the config's loss function, ``get_total_norm``), one run after another: slower, and then a batch of
one run is the SB3 engine's run bit for bit on any CPU (the test of the engines' equality uses it).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F  # noqa: N812

from harness.config.registry import LOSSES
from harness.core.recorder import argmax_actions
from harness.engines.adam import PerRunAdam
from harness.engines.network import BatchedQNets, StackedMLP
from harness.engines.run_state import RunState
from harness.learners.masking import action_masks

#: What must be equal for runs to share a batch: observation shape, encoding, hidden sizes, activation,
#: minibatch size, number of actions.
BatchKey = tuple[tuple[int, ...], str, tuple[int, ...], str, int, int]


def batch_key(run: RunState) -> BatchKey:
    """The `BatchKey` of a run."""
    config = run.config
    return (run.obs_shape, run.encoding, tuple(config.policy.net_arch), config.policy.activation,
            config.dqn.batch_size, run.n_actions)


@dataclass(frozen=True)
class BatchedLearner:
    """The recorder's view of one run of a batch (`harness.core.recorder.Learner`)."""

    group: BatchGroup
    run: RunState

    def q_values(self) -> np.ndarray:
        if self.run.q_cache is not None:  # the batch evaluated this step's ending episodes together
            return self.run.q_cache
        return self.run.evaluator.q_values(lambda obs: self.group.q_of(self.run, obs))

    def greedy_actions(self) -> np.ndarray | None:
        blocked = self.run.evaluator.blocked if self.run.masking else None
        return argmax_actions(self.q_values(), blocked)

    def epsilon(self) -> float:
        return self.run.schedule.value

    def train_stats(self) -> dict[str, float]:
        if self.run.n_updates == 0:
            return {}
        return {"train/loss": float(self.run.last_loss), "train/learning_rate": float(self.run.lr)}


class BatchGroup:
    """Runs of one `BatchKey` trained together (see the module docstring).

    Args:
        key: what the runs share.
        sb3_kernels: compute each run's network work with SB3's own calls on its weights alone, not with
            batched products (module docstring, "Floating point").
    """

    def __init__(self, key: BatchKey, *, sb3_kernels: bool = False) -> None:
        self.sb3_kernels = sb3_kernels
        obs_shape, self.encoding, arch, activation, self.batch_size, n_actions = key
        self.obs_shape = obs_shape
        self.features = int(np.prod(obs_shape))
        self.nets = BatchedQNets([self.features, *arch, n_actions], activation)
        self.adam = PerRunAdam([p.shape for p in self.nets.online.params])
        self.runs: list[RunState] = []
        self._hyper: dict[str, np.ndarray] = {}

    def __len__(self) -> int:
        return len(self.runs)

    def add(self, run: RunState, make_recorder: Callable[[BatchedLearner], object]) -> None:
        """Take ``run`` into the batch, its weights copied from its SB3 model; ``make_recorder`` builds its
        recorder around its learner."""
        self.nets.add(run.model.q_net, run.model.q_net_target)
        self.adam.add(run.lr, run.config.dqn.adam_eps)
        self.runs.append(run)
        run.recorder = make_recorder(BatchedLearner(self, run))
        self._rebuild()

    def remove(self, leaving: list[RunState]) -> None:
        """Let ``leaving`` go; the others keep their order."""
        if not leaving:
            return
        gone = {id(r) for r in leaving}
        rows = np.array([i for i, r in enumerate(self.runs) if id(r) not in gone], dtype=np.int64)
        self.nets.keep(rows)
        self.adam.keep(rows)
        self.runs = [self.runs[i] for i in rows]
        self._rebuild()

    def _rebuild(self) -> None:
        for i, run in enumerate(self.runs):
            run.row = i
        dqn = [r.config.dqn for r in self.runs]
        self._hyper = {
            "gamma": np.array([d.gamma for d in dqn], dtype=np.float32),
            "huber": np.array([d.loss == "huber" for d in dqn]),
            "mask_target": np.array([r.config.aids.mask_target for r in self.runs]),
            "max_norm": np.array([np.inf if d.max_grad_norm is None else d.max_grad_norm for d in dqn]),
            "tau": np.array([d.tau for d in dqn]),
        }
        b, bs = len(self.runs), self.batch_size
        self._obs = np.zeros((b, bs, *self.obs_shape), dtype=np.float32)
        self._next = np.zeros((b, bs, *self.obs_shape), dtype=np.float32)
        self._actions = np.zeros((b, bs), dtype=np.int64)
        self._rewards = np.zeros((b, bs), dtype=np.float32)
        self._dones = np.zeros((b, bs), dtype=np.float32)

    @torch.no_grad()
    def q_of(self, run: RunState, observations: np.ndarray) -> np.ndarray:
        """Q-values (N, actions) of one run's online network for observations (N, *obs shape)."""
        x = torch.as_tensor(observations, dtype=torch.float32).reshape(len(observations), -1)
        return self.nets.online.forward_one(run.row, x).numpy()

    # --- one iteration ---------------------------------------------------------------------------------------

    def step(self, finish: Callable[[RunState, BatchedQNets, PerRunAdam], None]) -> list[RunState]:
        """One environment step and one update of every run; returns the runs that left the batch (their
        recorder stopped them, or ``error`` holds what went wrong), each handed to ``finish`` with the batch's
        networks and Adam state before it leaves (its ``row`` still its own)."""
        if not self.runs:
            return []
        actions = self._choose_actions()
        ended = []
        for run, action in zip(self.runs, actions, strict=True):
            try:
                if run.move(int(action)):
                    ended.append(run)
            except Exception as exc:  # one run's fault is its own: the caller records it
                run.error = exc
        self._evaluate_greedy(ended)
        leaving, due = [], []
        for run in self.runs:
            if run.error is None:
                try:
                    if run.settle():
                        due.append(run)
                except Exception as exc:
                    run.error = exc
            if run.stopped or run.error is not None:
                leaving.append(run)
        for run in leaving:
            finish(run, self.nets, self.adam)
        self.remove(leaving)
        due = [r for r in due if r.error is None and not r.stopped]
        rows = np.array([r.row for r in due], dtype=np.int64)
        self.nets.update_target(rows, self._hyper["tau"][rows])
        self._train()
        return leaving

    @torch.no_grad()
    def _evaluate_greedy(self, runs: list[RunState]) -> None:
        """Q-values of every state for the greedy evaluation of each of ``runs`` (their episode ended in this
        step, before this step's update), in one batched forward pass; each into its run's ``q_cache``. Runs on
        maps too large for the evaluator's cache (`harness.core.greedy.CACHE_VALUES`) are left to evaluate chunk by
        chunk, alone."""
        runs = [r for r in runs if r.evaluator.cached_observations is not None]
        if len(runs) < 2 or self.sb3_kernels:
            return
        observations = [r.evaluator.cached_observations.reshape(len(r.evaluator.states), -1) for r in runs]
        x = torch.zeros((len(runs), max(len(o) for o in observations), self.features))
        for k, obs in enumerate(observations):
            x[k, :len(obs)] = torch.from_numpy(obs)
        q = self.nets.online.forward_rows(np.array([r.row for r in runs]), x).numpy().astype(np.float64)
        for k, (run, obs) in enumerate(zip(runs, observations, strict=True)):
            run.q_cache = q[k, :len(obs)]

    @torch.no_grad()
    def _choose_actions(self) -> np.ndarray:
        obs = np.stack([run.last_obs for run in self.runs])
        choice = np.full(len(self.runs), -1, dtype=np.int64)
        masks = None
        if any(run.masking for run in self.runs):
            masks = action_masks(torch.from_numpy(obs), self.encoding).numpy()
        for k, run in enumerate(self.runs):
            warmup = run.timesteps < run.learning_starts
            # SB3 draws epsilon's coin only after the warm-up (PaperDQN: the same, by short-circuit)
            explore = warmup or run.rng.rand() < run.schedule.value
            if explore:
                choice[k] = (run.rng.choice(np.flatnonzero(masks[k])) if run.masking
                             else int(run.action_space.sample()))
        greedy = choice < 0
        if greedy.any():
            x = torch.from_numpy(obs).reshape(len(obs), 1, -1)
            q = self._forward(self.nets.online, x)[:, 0]
            if masks is not None:
                masked = torch.from_numpy(np.array([r.masking for r in self.runs]))[:, None] & ~torch.from_numpy(masks)
                q = q.masked_fill(masked, -torch.inf)
            best = q.argmax(dim=1).numpy()
            choice[greedy] = best[greedy]
        return choice

    def _sample(self, active: np.ndarray) -> None:
        bs = self.batch_size
        for k, run in enumerate(self.runs):
            if not active[k]:
                continue
            replay = run.replay
            idx = replay.sample_indices(run.rng, bs)
            np.take(replay.obs, idx, axis=0, out=self._obs[k])
            np.take(replay.next_obs, idx, axis=0, out=self._next[k])
            np.take(replay.actions, idx, out=self._actions[k])
            np.take(replay.rewards, idx, out=self._rewards[k])
            np.take(replay.dones, idx, out=self._dones[k])

    def _train(self) -> None:
        if not self.runs:
            return
        active = np.array([run.timesteps > run.learning_starts for run in self.runs])
        if not active.any():
            return
        self._sample(active)
        losses = self.td_update(active)
        for k, run in enumerate(self.runs):
            if active[k]:
                run.last_loss = float(losses[k])
                run.n_updates += 1

    def _forward(self, mlp: StackedMLP, x: torch.Tensor) -> torch.Tensor:
        """``mlp.forward(x)``, or with `sb3_kernels` each run's ``addmm`` on its own rows, stacked."""
        if not self.sb3_kernels:
            return mlp.forward(x)
        return torch.stack([mlp.forward_one(k, x[k]) for k in range(len(x))])

    def td_update(self, active: np.ndarray) -> np.ndarray:
        """One TD update of the ``active`` runs from the minibatches in the sample arrays; returns every run's
        loss (B,) (meaningless where not active)."""
        loss = self._sb3_losses(active) if self.sb3_kernels else self._losses()
        weight = torch.from_numpy(active.astype(np.float32))
        params = self.nets.online.params
        for p in params:  # zeroed in place: the gradients' tensors (and the Adam views of them) stay the same
            if p.grad is not None:
                p.grad.zero_()
        (loss * weight).sum().backward()
        if self.sb3_kernels:
            self._sb3_clip(params, active)
        else:
            self._clip(params)
        self.adam.step(params, active)
        return loss.detach().numpy()

    def _losses(self) -> torch.Tensor:
        """Every run's TD loss (B,) on its minibatch, all runs' networks at once (batched products)."""
        b, bs = len(self.runs), self.batch_size
        h = self._hyper
        x = torch.from_numpy(self._obs).reshape(b, bs, -1)
        with torch.no_grad():
            next_q = self.nets.target.forward(torch.from_numpy(self._next).reshape(b, bs, -1))
            if h["mask_target"].any():
                free = action_masks(torch.from_numpy(self._next).reshape(b * bs, *self.obs_shape), self.encoding)
                masked = next_q.masked_fill(~free.reshape(b, bs, -1), -torch.inf)
                next_q = torch.where(torch.from_numpy(h["mask_target"])[:, None, None], masked, next_q)
            next_max = next_q.max(dim=2).values
            dones = torch.from_numpy(self._dones)
            target = torch.from_numpy(self._rewards) + (1 - dones) * torch.from_numpy(h["gamma"])[:, None] * next_max
        current = torch.gather(self.nets.online.forward(x), dim=2, index=torch.from_numpy(self._actions)[..., None])
        current = current[..., 0]
        loss = (current - target).square().mean(dim=1)
        if h["huber"].any():
            huber = F.smooth_l1_loss(current, target, reduction="none").mean(dim=1)
            loss = torch.where(torch.from_numpy(h["huber"]), huber, loss)
        return loss

    def _sb3_losses(self, active: np.ndarray) -> torch.Tensor:
        """Every run's TD loss (B,; 0 where not active) as ``PaperDQN.train`` computes it, line for line: its
        target and online networks alone (``addmm``), the target's max, ``LOSSES[loss]`` on (batch, 1) columns."""
        bs = self.batch_size
        losses = []
        for k, run in enumerate(self.runs):
            if not active[k]:
                losses.append(torch.zeros(()))
                continue
            # copies into torch's memory, as SB3's ReplayBuffer.to_torch makes them
            observations = torch.tensor(self._obs[k])
            next_observations = torch.tensor(self._next[k])
            rewards = torch.tensor(self._rewards[k]).reshape(-1, 1)
            dones = torch.tensor(self._dones[k]).reshape(-1, 1)
            with torch.no_grad():
                next_q = self.nets.target.forward_one(k, next_observations.reshape(bs, -1))
                if run.config.aids.mask_target:
                    next_q = next_q.masked_fill(~action_masks(next_observations, self.encoding), -torch.inf)
                next_q, _ = next_q.max(dim=1)
                target_q = rewards + (1 - dones) * run.config.dqn.gamma * next_q.reshape(-1, 1)
            current_q = torch.gather(self.nets.online.forward_one(k, observations.reshape(bs, -1)), dim=1,
                                     index=torch.from_numpy(self._actions[k]).reshape(-1, 1))
            losses.append(LOSSES[run.config.dqn.loss](current_q, target_q))
        return torch.stack(losses)

    @torch.no_grad()
    def _sb3_clip(self, params: list[torch.Tensor], active: np.ndarray) -> None:
        """``torch.nn.utils.clip_grad_norm_``'s own steps on each active run's gradients alone."""
        for k in np.flatnonzero(active):
            max_norm = self._hyper["max_norm"][k]
            if np.isinf(max_norm):
                continue
            grads = [p.grad[k] for p in params]
            total = torch.nn.utils.get_total_norm(grads)
            coef = torch.clamp(float(max_norm) / (total + 1e-6), max=1.0)
            for g in grads:
                g.mul_(coef)

    @torch.no_grad()
    def _clip(self, params: list[torch.Tensor]) -> None:
        """``torch.nn.utils.clip_grad_norm_`` per run: scale run k's gradients by min(1, max_norm / (norm +
        1e-6)), norm the 2-norm of all its gradients together."""
        max_norm = self._hyper["max_norm"]
        if np.isinf(max_norm).all():
            return
        norms = torch.stack([p.grad.flatten(1).norm(dim=1) for p in params], dim=1).norm(dim=1)
        coef = torch.clamp(torch.from_numpy(max_norm.astype(np.float32)) / (norms + 1e-6), max=1.0)
        for p in params:
            p.grad.mul_(coef.view(-1, *([1] * (p.dim() - 1))))
