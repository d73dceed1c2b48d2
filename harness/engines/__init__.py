"""Training engines of ``harness sweep``, behind one protocol (`harness.engines.protocol.Engine`: add a run, step,
the runs that left): ``sb3`` (one run at a time, `harness.run.train.train` on SB3's own ``learn`` loop,
`harness.engines.sequential`) and ``batched`` (many runs of the paper's DQN in one process,
`harness.engines.batched` on `harness.engines.trainer`).

The batched engine trains `harness.learners.dqn.PaperDQN`'s algorithm update for update (see
`harness.engines.batch_group`); `unbatchable` says which configs it does not take, and those run on the SB3 engine.
"""

from __future__ import annotations

import importlib

from harness.config.schema import ExperimentConfig
from harness.engines.protocol import Engine, RunJob

__all__ = ["ENGINES", "Engine", "RunJob", "make_engine", "unbatchable"]

#: ``--engine`` / the spec's ``engine:`` values and the class behind each (its module, imported when it is used:
#: the SB3 engine needs none of the batched engine's parts); ``sb3`` is the default.
ENGINE_CLASSES = {"sb3": ("harness.engines.sequential", "SB3Engine"),
                  "batched": ("harness.engines.batched", "BatchedEngine")}
ENGINES = tuple(ENGINE_CLASSES)


def make_engine(name: str) -> Engine:
    """A new engine of ``name`` (one of `ENGINES`), with nothing in it."""
    module, cls = ENGINE_CLASSES[name]
    return getattr(importlib.import_module(module), cls)()


def unbatchable(config: ExperimentConfig) -> str | None:
    """Why the batched engine cannot train ``config`` (then the SB3 engine does), or None when it can."""
    dqn = config.dqn
    if config.algo != "dqn":
        return f"algo {config.algo!r} is not the paper's DQN"
    if dqn.n_steps != 1:
        return "dqn.n_steps > 1 (n-step returns)"
    if dqn.train_freq != 1 or dqn.train_freq_unit != "step" or dqn.gradient_steps != 1:
        return "not one update per environment step (dqn.train_freq, train_freq_unit, gradient_steps)"
    if config.checkpoint_every is not None or config.checkpoint_every_timesteps is not None:
        return "checkpoint_every, checkpoint_every_timesteps (checkpoints are the SB3 engine's)"
    if config.eval_callback is not None:
        return "eval_callback (SB3's EvalCallback runs in SB3's learn loop)"
    if config.device == "cuda":
        return "device: cuda (the batched engine trains on the CPU)"
    if config.verbose:
        return "verbose (SB3's console table)"
    import gymnasium as gym

    import envs  # noqa: F401 - registers the GridNav ids, whose kwargs may hold movers

    spec = gym.registry.get(config.env.id)
    kwargs = {**(spec.kwargs if spec is not None else {}), **config.env.kwargs}
    if kwargs.get("n_movers", 0) or kwargs.get("view", "full") != "full":
        return "moving obstacles or an egocentric view (env.kwargs.n_movers, view)"
    if spec is not None and str(spec.entry_point).startswith("envs.world3d"):
        return "a voxel world (its masks hold six moves; the batched engine reads four)"
    return None
