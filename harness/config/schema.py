"""The experiment config: one typed, validated object, the single source of truth for a run.

A config is YAML data (read by `ConfigLoader`, a ``yaml.SafeLoader``).
Its keys are a public contract addressed by dotted path
(``dqn.learning_rate``, ``exploration.initial``...) from ``--set``, sweep specs and tests.
"""

from __future__ import annotations

from collections.abc import Collection
from typing import Annotated, Any, Literal

import yaml
from pydantic import (
    AfterValidator,
    BaseModel,
    ConfigDict,
    Field,
    TypeAdapter,
    ValidationError,
    ValidationInfo,
    create_model,
    field_validator,
    model_validator,
)

from harness.config import limits, sections
from harness.config.errors import ConfigError, close_keys, model_keys
from harness.config.heldout import EvaluationConfig
from harness.config.knobs import EvalCallbackConfig, knob_problem
from harness.config.learner_table import ALGORITHMS, SB3_ALGORITHMS
from harness.config.registry import ACTIVATIONS, CONVERGENCE_NAMES, DECIDED_AT_END, LOSSES


def _registered(names: Collection[str], what: str) -> AfterValidator:
    """A validator accepting only the names of a registry (`harness.config.registry`,
    `harness.config.learner_table.ALGORITHMS`)."""

    def check(value: str) -> str:
        if value not in names:
            raise ValueError(f"unknown {what} {value!r}; choose one of {sorted(names)}")
        return value

    return AfterValidator(check)


#: A run's seed: numpy.random.seed takes 0 .. 2**32 - 1.
Seed = Annotated[int, Field(ge=0, le=2**32 - 1)]
_SEED: TypeAdapter[int] = TypeAdapter(Seed, config=ConfigDict(strict=True))


class KeyProblemError(ValueError):
    """A cross-field rule broken at dotted ``key``: pydantic reports a model validator's error at the model,
    and `first_error` puts it back at the key."""

    def __init__(self, key: str, problem: str) -> None:
        super().__init__(problem)
        self.key = key
        self.problem = problem


class _Strict(BaseModel):
    # strict: a YAML ``true`` or ``'5'`` is not a number; numbers must be finite (``.inf``, ``.nan`` refused).
    model_config = ConfigDict(extra="forbid", validate_assignment=True, strict=True, allow_inf_nan=False,
                              use_attribute_docstrings=True)  # a field's docstring is its description


class EnvConfig(_Strict):
    """``env``: a registered Gymnasium id, the keyword arguments of its environment class, the episode time
    limit in steps (``max_episode_steps``; None keeps the registered limit, 1000 for the GridNav ids), and the
    number of environments an SB3 learner steps at once (``n_envs``)."""

    id: str = "GridNav-M1-v0"
    """A Gymnasium id registered by `import envs` (GridNav-M1-v0, GridNav-M2-v0, GridNav-v0, the Dynamic ids)."""
    kwargs: dict[str, Any] = Field(default_factory=dict)
    """Keyword arguments of the environment class (map, on_collision, encoding, n_movers, view, ...), checked
    against its signature."""
    max_episode_steps: int | None = Field(None, ge=1)
    """The time limit, in steps, after which an episode is truncated; null keeps the registered 1000."""
    n_envs: int = Field(1, ge=1, le=limits.MAX_N_ENVS)
    """Environments stepped side by side (SB3's ``n_envs``, a ``DummyVecEnv``) for the SB3 learners; episodes and
    timesteps count across all of them. ``dqn`` and ``qlearning`` step one (Algorithm 1)."""
    vec: Literal["dummy", "subproc"] = "dummy"
    """How the SB3 learners step their n_envs environments: ``dummy`` one after another in this process (SB3's
    DummyVecEnv), ``subproc`` one process each (SubprocVecEnv, forkserver start; no checkpoints)."""

    @model_validator(mode="before")
    @classmethod
    def _one_time_limit(cls, data: Any) -> Any:
        """Fold ``kwargs.max_episode_steps`` into ``max_episode_steps``: both are the time limit (``gymnasium.make``
        takes it as a keyword), and configs and sweeps have written it either way; a resolved config (a run
        folder's ``config.yaml``) names it once. An older ``config.yaml`` that holds both still reads."""
        kwargs = data.get("kwargs") if isinstance(data, dict) else None
        if not isinstance(kwargs, dict) or "max_episode_steps" not in kwargs:
            return data
        kwargs = dict(kwargs)
        steps, given = kwargs.pop("max_episode_steps"), data.get("max_episode_steps")
        if steps is not None and (isinstance(steps, bool) or not isinstance(steps, int) or steps < 1):
            raise KeyProblemError("kwargs.max_episode_steps", f"must be a whole number >= 1, got {steps!r}.")
        if steps is not None and given is not None and given != steps:
            raise KeyProblemError("kwargs.max_episode_steps", f"is {steps} but max_episode_steps is {given}: both "
                                  "are the time limit; give it once, as env.max_episode_steps.")
        return {**data, "kwargs": kwargs, "max_episode_steps": given if steps is None else steps}


class DQNConfig(_Strict):
    """``dqn``: Stable-Baselines3 DQN keywords, plus the loss (``mse``, the paper's, or ``huber``, SB3's)."""

    learning_rate: float = Field(0.01, gt=0)
    """Adam's learning rate (the paper's Table 2: 0.01)."""
    gamma: float = Field(0.95, ge=0, le=1)
    """The discount factor (Table 2: 0.95)."""
    buffer_size: int = Field(20000, ge=1)
    """Transitions the replay memory holds (Table 2's memory: 20000)."""
    batch_size: int = Field(32, ge=1)
    """Transitions per minibatch (Table 2: 32)."""
    train_freq: int = Field(1, ge=1)
    """Update every this many environment steps (or episodes, with train_freq_unit: episode)."""
    gradient_steps: int = Field(1, ge=1)
    """Gradient steps per update."""
    learning_starts: int = Field(32, ge=0)
    """Environment steps of uniformly random moves before the first update."""
    target_update_interval: int = Field(200, ge=1)
    """Environment steps between two target-network updates (C in Algorithm 1; the paper gives none)."""
    tau: float = Field(1.0, gt=0, le=1)
    """The target update's Polyak coefficient: 1 copies the network (a hard update), less moves the target that
    fraction."""
    max_grad_norm: float | None = Field(10.0, gt=0)  # None: no gradient clipping
    """Clip the gradient's norm to this; null: no clipping (SB3's default is 10)."""
    n_steps: int = Field(1, ge=1)
    """Returns over this many steps in the TD target (1: the paper's one-step target)."""
    loss: Annotated[str, _registered(LOSSES, "loss")] = "mse"
    """The TD loss: mse (the paper's mean squared error) or huber (SB3's)."""
    train_freq_unit: Literal["step", "episode"] = "step"
    """``train_freq`` counts environment steps (``step``, one update per step, Algorithm 1) or finished episodes
    (``episode``: one replay per episode, as Keras-era scripts often do); SB3's ``(train_freq, unit)``."""
    adam_eps: float = Field(1e-8, gt=0, lt=1)
    """Adam's epsilon: PyTorch's default 1e-8 (Keras' is 1e-7)."""

    @field_validator("learning_rate")
    @classmethod
    def _float32(cls, value: float) -> float:
        if value > limits.FLOAT32_MAX:  # torch would hold it as inf
            raise ValueError(f"is above {limits.FLOAT32_MAX:.4g}, the largest float32, the precision the network "
                             "trains in")
        return value


class QLearningConfig(_Strict):
    """``qlearning``: tabular Q-learning by the paper's Eq. 1 (alpha the learning rate)."""

    alpha: float = Field(0.1, gt=0, le=1)
    """The step size of Eq. 1 (the learning rate of tabular Q-learning)."""
    gamma: float = Field(0.95, ge=0, le=1)
    """The discount factor of Eq. 1."""
    initial_q: float = 0.0
    """Every state-action value before training (above 0: optimistic initial values)."""
    tie_break: Literal["random", "first"] = "random"
    """How the greedy move is chosen among equal Q-values, in training and in the greedy evaluation: ``random``
    uniformly among the tied moves, from the run's seeded generator (Sutton and Barto's convention), or ``first``
    the first of them in action order (numpy's argmax; the behaviour before the tie-break fix)."""


class PolicyConfig(_Strict):
    """``policy``: the Q-network's hidden layer sizes and activation (paper Fig. 3: 128, 128, ReLU)."""

    net_arch: list[int] = Field(default_factory=lambda: [128, 128])
    """Hidden layer sizes of the network, input to output (the paper's Fig. 3: 128, 128)."""
    activation: Annotated[str, _registered(ACTIVATIONS, "activation")] = "relu"
    """The hidden layers' activation: relu (the paper's), tanh, elu or leaky_relu."""
    init: Literal["torch", "glorot_uniform"] = "torch"
    """Initial weights: ``torch`` (PyTorch's default, Kaiming-uniform) or ``glorot_uniform`` with zero biases,
    Keras' default for Dense layers (the paper's Table 1 is Keras ``model.summary()`` output)."""

    @field_validator("net_arch")
    @classmethod
    def _positive_layers(cls, value: list[int]) -> list[int]:
        if any(size < 1 for size in value):
            raise ValueError("every layer size must be >= 1")
        if len(value) > limits.MAX_HIDDEN_LAYERS:
            raise ValueError(f"has {len(value)} layers; at most {limits.MAX_HIDDEN_LAYERS} are allowed")
        return value


class ExplorationConfig(_Strict):
    """``exploration``: epsilon of epsilon-greedy, updated once per episode or once per step (``decay_per``).

    ``exponential``: epsilon_n = max(final, initial * decay**n) after n finished episodes (or steps).
    ``linear``: epsilon goes from ``initial`` to ``final`` over ``decay_episodes`` episodes (or ``decay_steps``
    steps), then stays. The paper's "exploration factor" is ``initial``; Algorithm 1 says "bring it down to minimum
    by decaying" without saying how often.
    """

    schedule: Literal["exponential", "linear"] = "exponential"
    """How epsilon decays: exponential (epsilon_n = max(final, initial * decay**n)) or linear (from initial to
    final over decay_episodes or decay_steps)."""
    decay_per: Literal["episode", "step"] = "episode"
    """Epsilon moves on once per finished episode or once per environment step."""
    initial: float = Field(0.9, ge=0, le=1)
    """Epsilon at the start: the paper's exploration factor (Table 2: 0.9)."""
    final: float = Field(0.01, ge=0, le=1)
    """Epsilon's floor; at most initial."""
    decay: float = Field(0.99, gt=0, le=1)
    """The exponential schedule's factor per episode (or step)."""
    decay_episodes: int = Field(500, ge=1)
    """Episodes of the linear schedule's decay (decay_per: episode)."""
    decay_steps: int = Field(10_000, ge=1)
    """Environment steps of the linear schedule's decay (decay_per: step)."""

    @model_validator(mode="after")
    def _final_at_most_initial(self) -> ExplorationConfig:
        if self.final > self.initial:
            raise ValueError(f"final ({self.final}) must not be above initial ({self.initial})")
        return self


class AidsConfig(_Strict):
    """``aids``: learning aids within the paper's assumptions, all off by default (the paper's literal setting).

    - ``action_masking``: exploration and the greedy choice take only moves into free cells (the robot senses
      nearby obstacles, section 3); ``mask_target``: the TD target's max ignores blocked moves too.
    - ``shaping``: potential-based reward shaping from the Manhattan distance to the known target
      (`envs.wrappers.PotentialShaping`, magnitude ``shaping_scale``); the reported reward stays the paper's.

    Turn-aware learning is an environment option: ``env.kwargs.turn_penalty`` with ``observe_heading: true``.
    """

    action_masking: bool = False
    """Explore and act greedily only among moves into free cells (the robot senses nearby obstacles)."""
    mask_target: bool = False
    """The TD target's max ignores blocked moves too."""
    shaping: bool = False
    """Potential-based shaping towards the known goal (Manhattan distance; the optimal policy is unchanged)."""
    shaping_scale: float = Field(1.0, gt=0)
    """The shaping potential's magnitude."""


class BudgetConfig(_Strict):
    """``budget``: training stops at whichever limit comes first (episodes, environment timesteps)."""

    episodes: int | None = Field(1000, ge=1)
    """Stop after this many training episodes; null: no episode limit."""
    timesteps: int | None = Field(200_000, ge=1)
    """Stop after this many environment steps (across all n_envs); null: no step limit."""

    @model_validator(mode="after")
    def _some_limit(self) -> BudgetConfig:
        if self.episodes is None and self.timesteps is None:
            raise ValueError("set at least one of budget.episodes and budget.timesteps")
        return self


class ConvergenceConfig(_Strict):
    """``convergence``: which definition gives the run's ``convergence_episode`` (and early stop), and the
    parameters of all of them (`harness.core.metrics`; every definition is computed for every run).

    ``definition``: one of `harness.config.registry.CONVERGENCE_NAMES`; ``greedy_window`` (the default): the first
    episode e such that the greedy rollouts after episodes e .. e + window - 1 all reach the goal.
    ``window`` (W, episodes), ``fraction`` (p, of a window's episodes), ``tolerance`` (t, relative to min_steps).
    """

    definition: Annotated[str, _registered(CONVERGENCE_NAMES, "convergence definition")] = "greedy_window"
    """Which definition gives convergence_episode, early stop and the tables' verdict: first_success,
    first_greedy_success, greedy_window, training_window or stable_steps."""
    window: int = Field(20, ge=1)
    """W: the window, in episodes, of greedy_window, training_window and stable_steps."""
    fraction: float = Field(0.9, gt=0, le=1)
    """p: the share of a window's episodes that must succeed (training_window, stable_steps)."""
    tolerance: float = Field(0.1, ge=0)
    """t: an episode is near the minimum when it reaches the goal in at most (1 + t) x min_steps steps
    (stable_steps)."""


class _RunHead(_Strict):
    """The keys a config lists before the SB3 learners' sections (`ExperimentConfig` documents them all)."""

    name: str = Field(pattern=r"^[A-Za-z0-9][A-Za-z0-9_.-]*$")
    """The run's name: its default folder is runs/<name>/seed-<seed>/; letters, digits, '_', '.', '-'."""
    seed: Seed = 0
    """The run's seed: the first env.reset's, SB3's global generators' and the initial weights'."""
    env: EnvConfig = Field(default_factory=EnvConfig)
    algo: Annotated[str, _registered(ALGORITHMS, "algorithm")] = "dqn"
    """The learner (harness.config.learner_table.ALGORITHMS): dqn (the paper's), qlearning (Eq. 1), or an SB3 /
    sb3-contrib learner whose section holds its constructor keywords."""
    dqn: DQNConfig = Field(default_factory=DQNConfig)
    qlearning: QLearningConfig = Field(default_factory=QLearningConfig)


#: `_RunHead` and one section per SB3 learner of the table (`harness.config.learner_table.SB3_ALGORITHMS`, in its
#: order), named as the learner and holding its class's constructor keywords: a learner added to the table gets its
#: section here. Built by ``create_model`` because the names are the table's data; a base class so that a resolved
#: config lists its keys in the same order as before (the head, the sections, then `ExperimentConfig`'s own).
_WithSections = create_model("_WithSections", __base__=_RunHead, __module__=__name__,
                             **{name: (dict[str, Any], Field(default_factory=dict, description=(
                                 f"The {name} learner's own constructor keywords (the library's defaults for those "
                                 "not given), checked against its class's signature."))) for name in SB3_ALGORITHMS})


class ExperimentConfig(_WithSections):
    """One training run: what to train, on what, for how long, and how to judge it.

    ``algo`` names the learner (`harness.config.learner_table.ALGORITHMS`): ``dqn`` (the paper's, section ``dqn``),
    ``qlearning``, or one of `harness.config.learner_table.SB3_ALGORITHMS`, whose section (``ppo:`` ...) holds that
    class's own constructor keywords (checked against its signature; the library's defaults for the keys not given).
    """

    policy: PolicyConfig = Field(default_factory=PolicyConfig)
    exploration: ExplorationConfig = Field(default_factory=ExplorationConfig)
    aids: AidsConfig = Field(default_factory=AidsConfig)
    budget: BudgetConfig = Field(default_factory=BudgetConfig)
    convergence: ConvergenceConfig = Field(default_factory=ConvergenceConfig)
    early_stop: bool = False
    """Stop training once the run has converged by convergence.definition."""
    checkpoint_every: int | None = Field(None, ge=1)
    """Write a checkpoint every this many episodes (`harness.core.checkpoint`); None: none."""
    evaluation: EvaluationConfig | None = None  # held-out maps after training (harness.run.evaluation)
    """Held-out maps the final policy is judged on after training; null: none."""
    torch_threads: int = Field(1, ge=1)  # at most this machine's cores: `harness.run.preflight.check_threads`
    """torch.set_num_threads of the training process; at most this machine's usable cores."""
    checkpoint_every_timesteps: int | None = Field(None, ge=1)
    """Checkpoint every this many environment steps; with checkpoint_every, at whichever comes first, both
    counted from the last checkpoint; None: none by steps."""
    eval_callback: EvalCallbackConfig | None = None
    """Periodic evaluation on an environment of its own, as SB3's EvalCallback (harness.run.periodic_eval)."""
    device: Literal["auto", "cpu", "cuda"] = "cpu"
    """The torch device of the network (SB3's device; auto: cuda where available). The batched engine trains
    on the CPU whatever it says. cpu, the default, is the faster for these small networks."""
    verbose: int = Field(0, ge=0, le=2)
    """SB3's verbose: 1 prints its console table (and EvalCallback's lines), 2 its debug messages too."""

    @field_validator("early_stop")
    @classmethod
    def _decidable(cls, value: bool, info: ValidationInfo) -> bool:
        convergence = info.data.get("convergence")  # absent when it failed its own validation
        if value and convergence is not None and convergence.definition in DECIDED_AT_END:
            raise ValueError(f"cannot stop early on convergence.definition {convergence.definition!r}, which only "
                             f"the whole run decides; choose another definition or set early_stop: false")
        return value

    @model_validator(mode="after")
    def _fits_algorithm(self) -> ExperimentConfig:
        problem = algorithm_problem(self)
        if problem is not None:
            raise KeyProblemError(*problem)
        return self

    def with_seed(self, seed: int, source: str = "--seed") -> ExperimentConfig:
        """This config with ``seed``. Only the seed is checked: the rest was validated when the config was."""
        try:
            checked = _SEED.validate_python(seed)
        except ValidationError as exc:
            raise ConfigError(source, "seed", first_error(exc)[1]) from None
        return self.model_copy(update={"seed": checked})

    @property
    def section(self) -> dict[str, Any]:
        """The configured SB3 algorithm's section (empty for ``dqn`` and ``qlearning``)."""
        return getattr(self, self.algo) if ALGORITHMS[self.algo].sb3 else {}

    @property
    def gamma(self) -> float:
        """The discount factor of the configured algorithm (1 for ARS, which does not discount)."""
        if not ALGORITHMS[self.algo].sb3:  # the harness's own learners: their typed section's gamma
            return self.dqn.gamma if self.algo == "dqn" else self.qlearning.gamma
        return float(sections.default(self.algo, "gamma", self.section, fallback=1.0))

    def to_yaml(self) -> str:
        """The config as YAML; loading it back gives an equal config."""
        return yaml.safe_dump(self.model_dump(mode="json"), sort_keys=False)


def first_error(exc: ValidationError, model: type[BaseModel] | None = None) -> tuple[str, str]:
    """The dotted key and a one-sentence message of a validation error's first problem; given the validated
    ``model``, an unknown key names the close known ones (``dqn.learnig_rate: unknown key; did you mean
    dqn.learning_rate?``)."""
    error = exc.errors()[0]
    loc = [str(part) for part in error["loc"]]
    cause = (error.get("ctx") or {}).get("error")
    if isinstance(cause, KeyProblemError):  # a cross-field rule: at its own key, below the model that checked it
        return ".".join([*loc, cause.key]), cause.problem
    key = ".".join(loc)
    message = error["msg"].removeprefix("Value error, ")
    if error["type"] == "extra_forbidden":
        message = "unknown key" + close_keys(key, model_keys(model, loc) if model is not None else [])
    elif error["type"] == "missing":
        message = "required key is missing."
    return key, message




#: What each learning aid and option is for, where an SB3 learner refuses it.
_VALUE_AIDS = "exploration masking is for the value-based learners dqn and qlearning (maskable_ppo masks by " \
              "the environment's action_masks() by itself)"


def algorithm_problem(config: ExperimentConfig) -> tuple[str, str] | None:
    """The first key that does not fit the configured algorithm, as (key, one sentence), or None; the model
    validator of `ExperimentConfig`, so that no config object breaks it.

    Every non-empty SB3 section is checked against its class's signature (`harness.config.sections.checked_section`),
    whichever algorithm runs; options that only the paper's learners implement are refused for the others.
    """
    for name in SB3_ALGORITHMS:
        section = getattr(config, name)
        if section:
            try:
                sections.checked_section(name, section)
            except sections.SectionError as exc:
                return f"{name}.{exc.key}", exc.problem
    algo, algorithm = config.algo, ALGORITHMS[config.algo]
    knob = knob_problem(config)
    if knob is not None:
        return knob
    if config.checkpoint_every is not None and not algorithm.resumable:
        return "checkpoint_every", f"{algo} cannot be checkpointed: its update has no point between two steps " \
            "where a checkpoint could be taken; leave checkpoint_every unset."
    if not algorithm.sb3:
        if config.env.n_envs > 1:
            return "env.n_envs", f"{algo} steps one environment (Algorithm 1); n_envs > 1 is for the SB3 learners."
        return None
    if config.aids.action_masking and not algorithm.masked:
        return "aids.action_masking", f"does not apply to {algo}: {_VALUE_AIDS}; choose maskable_ppo for masks."
    if config.aids.mask_target:
        return "aids.mask_target", f"does not apply to {algo}: the masked TD target is the paper's DQN and " \
            "Q-learning option."
    if config.exploration != ExplorationConfig():
        own = " (its own exploration_fraction, exploration_initial_eps, exploration_final_eps)" \
            if algorithm.value_based else ""
        how = f"explores by its own section's keys{own}" if own else "does not explore by epsilon"
        return "exploration", f"is the epsilon schedule of dqn and qlearning; {algo} {how}, so leave exploration " \
            "at its defaults."
    if config.policy.init != "torch":
        return "policy.init", f"{config.policy.init} is an option of the paper's DQN; {algo} initialises its " \
            "network by its library's own scheme."
    if config.budget.timesteps is None:
        return "budget.timesteps", f"{algo} needs a budget in environment steps (its schedules run over it)."
    return None
