"""The Stable-Baselines3 knobs of an experiment config: periodic evaluation (``eval_callback:``, SB3's
``EvalCallback``), and which of ``env.vec``, ``device``, ``verbose`` and ``checkpoint_every_timesteps`` each learner
takes (`knob_problem`).

```yaml
eval_callback:             # SB3's EvalCallback on a separate evaluation environment
  every_timesteps: 2000    # or every_episodes: 50 (exactly one of the two)
  n_eval_episodes: 5
  deterministic: true
```

A separate module so that `harness.config.schema` stays one screen per idea; it imports nothing from it (the rules
read the config object they are given).
"""

from __future__ import annotations

from typing import Any

from pydantic import BaseModel, ConfigDict, Field, model_validator

from harness.config.learner_table import ALGORITHMS


class EvalCallbackConfig(BaseModel):
    """Periodic evaluation as SB3's ``EvalCallback`` does it (`harness.run.periodic_eval`): every
    ``every_timesteps`` environment steps or every ``every_episodes`` training episodes (exactly one of the two),
    ``n_eval_episodes`` episodes on an evaluation environment of its own (the run's env, without reward shaping,
    seeded with the run's seed), written to ``evaluations.npz`` (SB3's format), ``best_model.zip`` (the model of
    the best mean reward so far) and TensorBoard's ``eval/*``."""

    model_config = ConfigDict(extra="forbid", strict=True, use_attribute_docstrings=True)

    every_timesteps: int | None = Field(None, ge=1)
    """Evaluate every this many environment steps, counted across all n_envs (SB3's eval_freq is in steps of the
    vectorised environment: the harness passes every_timesteps // n_envs, at least 1, as rl-zoo does)."""
    every_episodes: int | None = Field(None, ge=1)
    """Evaluate after every this many finished training episodes (counted across all n_envs)."""
    n_eval_episodes: int = Field(5, ge=1, le=10_000)
    """Episodes per evaluation (SB3's n_eval_episodes)."""
    deterministic: bool = True
    """Evaluate the deterministic (greedy) action (SB3's deterministic); false: the learner's stochastic one."""

    @model_validator(mode="after")
    def _one_frequency(self) -> EvalCallbackConfig:
        if (self.every_timesteps is None) == (self.every_episodes is None):
            raise ValueError("set exactly one of every_timesteps and every_episodes")
        return self


def knob_problem(config: Any) -> tuple[str, str] | None:
    """The first of the SB3 knobs (``env.vec``, ``device``, ``verbose``, ``eval_callback``,
    ``checkpoint_every_timesteps``) that the configured learner does not take, as (key, one sentence), or None.

    ``config`` is an `harness.config.schema.ExperimentConfig`.
    """
    algo, algorithm = config.algo, ALGORITHMS[config.algo]
    checkpoints = config.checkpoint_every is not None or config.checkpoint_every_timesteps is not None
    if config.checkpoint_every_timesteps is not None and not algorithm.resumable:
        return "checkpoint_every_timesteps", f"{algo} cannot be checkpointed: its update has no point between two " \
            "steps where a checkpoint could be taken; leave checkpoint_every_timesteps unset."
    if config.env.vec == "subproc" and not algorithm.sb3:
        return "env.vec", f"{algo} steps one environment in this process (Algorithm 1); subproc is for the SB3 " \
            "learners with env.n_envs > 1."
    if config.env.vec == "subproc" and checkpoints:
        key = "checkpoint_every" if config.checkpoint_every is not None else "checkpoint_every_timesteps"
        return key, "a checkpoint keeps the environments, which env.vec: subproc runs in other processes; use " \
            "env.vec: dummy to take checkpoints."
    if algo == "qlearning":
        if config.device == "cuda":
            return "device", "qlearning's Q-table lives in this process's memory; device: cuda is for the " \
                "networks of dqn and the SB3 learners."
        if config.verbose:
            return "verbose", "qlearning is not an SB3 model and prints no console table; use harness train " \
                "--log-every N for progress lines."
        if config.eval_callback is not None:
            return "eval_callback", "qlearning is not an SB3 model: SB3's EvalCallback cannot evaluate it; its " \
                "greedy rollout after every episode (episodes.csv) and evaluation: (held-out maps) judge it."
    if config.eval_callback is not None and not algorithm.resumable:
        return "eval_callback", f"{algo} evaluates candidate weights inside one update, so the policy between two " \
            "steps is not the learned one; leave eval_callback unset."
    return None
