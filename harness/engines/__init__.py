"""Training engines of ``harness sweep``: ``sb3`` (one run per process, `harness.run.train.train` on SB3's own
``learn`` loop) and ``batched`` (many runs of the paper's DQN in one process, `harness.engines.trainer`).

The batched engine trains `harness.learners.dqn.PaperDQN`'s algorithm update for update (see
`harness.engines.batch_group`); `unbatchable` says which configs it does not take, and those run on the SB3 engine.
"""

from __future__ import annotations

from harness.config.schema import ExperimentConfig

#: ``--engine`` / the spec's ``engine:`` values; ``sb3`` is the default.
ENGINES = ("sb3", "batched")


def unbatchable(config: ExperimentConfig) -> str | None:
    """Why the batched engine cannot train ``config`` (then the SB3 engine does), or None when it can."""
    dqn = config.dqn
    if config.algo != "dqn":
        return f"algo {config.algo!r} is not the paper's DQN"
    if dqn.n_steps != 1:
        return "dqn.n_steps > 1 (n-step returns)"
    if dqn.train_freq != 1 or dqn.train_freq_unit != "step" or dqn.gradient_steps != 1:
        return "not one update per environment step (dqn.train_freq, train_freq_unit, gradient_steps)"
    if config.checkpoint_every is not None:
        return "checkpoint_every (checkpoints are the SB3 engine's)"
    import gymnasium as gym

    import envs  # noqa: F401 - registers the GridNav ids, whose kwargs may hold movers

    spec = gym.registry.get(config.env.id)
    kwargs = {**(spec.kwargs if spec is not None else {}), **config.env.kwargs}
    if kwargs.get("n_movers", 0) or kwargs.get("view", "full") != "full":
        return "moving obstacles or an egocentric view (env.kwargs.n_movers, view)"
    return None
