"""Training throughput of ``harness train`` against bare Stable-Baselines3 scripts doing the same training (steps/s).

Three variants train DQN on the paper's M2 config (``experiments/m2.yaml``) for ``--timesteps`` environment steps,
each in a fresh Python process (equal imports and warm-up), ``torch.set_num_threads(1)``:

- ``harness``: ``harness.train(config, overrides={budget.episodes: null, budget.timesteps: N})``: `PaperDQN` plus
  everything the harness does around it (config checks, per-episode greedy rollout and metrics, TensorBoard,
  ``episodes.csv``, ``summary.json``, ``model.zip``). It stops at the end of the episode that reaches N.
- ``paper``: a bare script with the harness's own `harness.learners.dqn.PaperDQN`, built by
  ``harness.learners.dqn.build_model`` (the exact kwargs ``harness train`` passes), then ``model.learn(N)``.
- ``sb3``: a bare script with stock ``stable_baselines3.DQN("MlpPolicy", ...)`` and the config's ``dqn`` values
  (learning rate, gamma, buffer, batch, train frequency and its unit, gradient steps, learning starts, target update
  interval, tau, max grad norm, n steps, Adam's epsilon) and ``net_arch`` / activation, then ``model.learn(N)``. A
  config without gradient clipping (``max_grad_norm: null``) gets an infinite bound: stock SB3 always clips, so it
  still computes the norm.

Both bare scripts drive epsilon by the config's per-episode schedule (`harness.core.schedules.EpisodeSchedule`,
advanced by a small callback), because the share of greedy steps (a forward pass each) changes the cost of a
step; SB3's own linear schedule is there with ``--sb3-exploration stock``. Both use SB3's logger with no outputs,
as the harness does (SB3's default one makes an empty ``/tmp/SB3-*`` folder per run and writes nothing either).

Timed: for ``harness`` the whole ``train()`` call; for the bare scripts ``gymnasium.make`` + model construction +
``learn()``. Rates are actual timesteps done / timed seconds. A second, "steady" rate leaves out the fixed costs
(start-up, final writes): timesteps over seconds between the first episode end after ``learning_starts`` and the
last, from ``episodes.csv`` for the harness and from the clock noted at each episode end by the bare scripts'
callback. Repeats are interleaved, the order rotated each round. Overhead of A over B, in percent:
``(rate_B / rate_A - 1) * 100``, from the median rates, with the min-max of the same figure per round.

Usage::

    python bench/train_overhead.py [--timesteps 5000] [--repeats 3] [--config experiments/m2.yaml] [--json PATH]
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from benchlib import REPO, add_tail, arg_parser, finish, fmt_spread, python_command, spread, steady_rate, timed_run

VARIANTS = ("harness", "paper", "sb3")
LABELS = {"harness": "harness.train (PaperDQN + recorder)", "paper": "bare PaperDQN.learn",
          "sb3": "bare SB3 DQN.learn"}
#: (name, slower variant, faster/bare variant): overhead of the first over the second.
PAIRINGS = (
    ("harness vs bare SB3 DQN (the issue's figure)", "harness", "sb3"),
    ("harness bookkeeping: harness vs bare PaperDQN", "harness", "paper"),
    ("our DQN subclass: PaperDQN vs SB3 DQN", "paper", "sb3"),
)
RESULT_PREFIX = "RESULT "


# --- the variants, each run in its own process ------------------------------------------------------------------

def run_harness(config_path: Path, timesteps: int) -> dict[str, Any]:
    import harness

    overrides = {"budget.episodes": None, "budget.timesteps": timesteps}
    with tempfile.TemporaryDirectory(prefix="bench-train-") as tmp:
        start = time.perf_counter()
        result = harness.train(config_path, out=Path(tmp) / "run", overrides=overrides, progress=False)
        seconds = time.perf_counter() - start
    summary, episodes = result.summary, result.episodes
    learning_starts = harness.load_config(config_path).dqn.learning_starts
    steady = steady_rate(episodes["timesteps"].tolist(), episodes["wall_seconds"].tolist(), learning_starts)
    return {"seconds": seconds, "timesteps": summary["timesteps"], "episodes": summary["episodes"],
            "steady_rate": steady}


def epsilon_callback(schedule: Any) -> Any:
    """An SB3 callback that notes (timesteps, clock) at each episode end and, given a schedule, moves its epsilon
    on; the harness's recorder notes the same pair in ``episodes.csv``."""
    from stable_baselines3.common.callbacks import BaseCallback

    class AdvanceEpsilon(BaseCallback):
        def __init__(self) -> None:
            super().__init__()
            self.ends: list[tuple[int, float]] = []

        def _on_step(self) -> bool:
            if self.locals["dones"][0]:
                self.ends.append((self.num_timesteps, time.perf_counter()))
                if schedule is not None:
                    self.model.exploration_rate = schedule.advance()
            return True

    return AdvanceEpsilon()


def run_bare(config_path: Path, timesteps: int, variant: str, exploration: str) -> dict[str, Any]:
    import gymnasium as gym
    import torch
    from stable_baselines3 import DQN
    from stable_baselines3.common.logger import Logger

    import envs  # noqa: F401 - registers the GridNav environments
    from harness.config.loader import load_config
    from harness.config.registry import ACTIVATIONS
    from harness.core.schedules import EpisodeSchedule
    from harness.learners.dqn import build_model

    config = load_config(config_path)
    torch.set_num_threads(config.torch_threads)
    schedule = EpisodeSchedule(config.exploration)
    start = time.perf_counter()
    env = gym.make(config.env.id, **config.env.kwargs)
    if variant == "paper":
        model = build_model(config, env, schedule)
    else:
        # SB3's keywords: train_freq is one (count, unit) pair; Adam's epsilon goes to the optimizer
        dqn = config.dqn.model_dump(exclude={"loss", "train_freq_unit", "adam_eps"})
        dqn["train_freq"] = (config.dqn.train_freq, config.dqn.train_freq_unit)
        if dqn["max_grad_norm"] is None:  # stock SB3 always clips; an infinite bound leaves the gradients as they are
            dqn["max_grad_norm"] = float("inf")
        policy_kwargs = {"net_arch": list(config.policy.net_arch),
                         "activation_fn": ACTIVATIONS[config.policy.activation],
                         "optimizer_kwargs": {"eps": config.dqn.adam_eps}}
        model = DQN("MlpPolicy", env, **dqn, policy_kwargs=policy_kwargs, seed=config.seed, device="cpu",
                    verbose=0)
        if exploration == "episode":
            model.exploration_schedule = schedule
            model.exploration_rate = schedule.value
    use_schedule = variant == "paper" or exploration == "episode"
    model.set_logger(Logger(folder=None, output_formats=[]))
    callback = epsilon_callback(schedule if use_schedule else None)
    model.learn(total_timesteps=timesteps, callback=callback)
    seconds = time.perf_counter() - start
    env.close()
    steady = steady_rate([t for t, _ in callback.ends], [c for _, c in callback.ends], config.dqn.learning_starts)
    return {"seconds": seconds, "timesteps": int(model.num_timesteps), "episodes": len(callback.ends),
            "steady_rate": steady}


def child_main(args: argparse.Namespace) -> int:
    if args.child == "harness":
        record = run_harness(args.config, args.timesteps)
    else:
        record = run_bare(args.config, args.timesteps, args.child, args.sb3_exploration)
    record["variant"] = args.child
    record["rate"] = record["timesteps"] / record["seconds"]
    print(RESULT_PREFIX + json.dumps(record))
    return 0


# --- the parent: interleaved repeats, statistics, table ---------------------------------------------------------

def run_child(variant: str, args: argparse.Namespace) -> dict[str, Any]:
    command = python_command(str(Path(__file__).resolve()), "--child", variant, "--timesteps", str(args.timesteps),
                             "--config", str(args.config), "--sb3-exploration", args.sb3_exploration)
    _, proc = timed_run(command, timeout=args.timeout)
    lines = [line for line in proc.stdout.splitlines() if line.startswith(RESULT_PREFIX)]
    if not lines:
        raise RuntimeError(f"variant {variant} printed no result:\n{proc.stdout[-2000:]}")
    return json.loads(lines[-1][len(RESULT_PREFIX):])


def measure(args: argparse.Namespace) -> list[dict[str, dict[str, Any]]]:
    """One dict per round: variant -> its child's record; the order of the variants rotates every round."""
    rounds = []
    for r in range(args.repeats):
        order = VARIANTS[r % len(VARIANTS):] + VARIANTS[:r % len(VARIANTS)]
        records = {}
        for variant in order:
            records[variant] = run_child(variant, args)
            print(f"  round {r + 1}/{args.repeats} {variant:<8} {records[variant]['rate']:8.1f} steps/s "
                  f"({records[variant]['timesteps']} steps in {records[variant]['seconds']:.2f} s)", flush=True)
        rounds.append(records)
    return rounds


def overhead_percent(slow_rate: float, bare_rate: float) -> float:
    """How much slower ``slow`` is than ``bare``: ``(bare_rate / slow_rate - 1) * 100``."""
    return (bare_rate / slow_rate - 1.0) * 100.0


def pairing(name: str, slow: str, bare: str, rounds: list[dict[str, dict[str, Any]]], key: str,
            variants: dict[str, Any]) -> dict[str, Any] | None:
    """Overhead of ``slow`` over ``bare`` on rate ``key``: of the medians, and per round; None if not measured."""
    per_round = [overhead_percent(r[slow][key], r[bare][key]) for r in rounds if r[slow][key] and r[bare][key]]
    if not per_round:
        return None
    medians = overhead_percent(variants[slow][key]["median"], variants[bare][key]["median"])
    return {"name": name, "slow": slow, "bare": bare, "overhead_percent": medians, "per_round": spread(per_round)}


def summarise(rounds: list[dict[str, dict[str, Any]]]) -> dict[str, Any]:
    """Per variant the spread of every figure; per pairing the overhead, on the whole runs and on the steady rate."""
    variants: dict[str, Any] = {}
    for v in VARIANTS:
        records = [r[v] for r in rounds]
        steady = [x["steady_rate"] for x in records if x["steady_rate"]]
        variants[v] = {"label": LABELS[v], "rate": spread([x["rate"] for x in records]),
                       "steady_rate": spread(steady) if steady else None,
                       "seconds": spread([x["seconds"] for x in records]),
                       "timesteps": spread([x["timesteps"] for x in records]),
                       "episodes": spread([x["episodes"] for x in records])}
    pairings = [pairing(name, slow, bare, rounds, "rate", variants) for name, slow, bare in PAIRINGS]
    steady = [pairing(name, slow, bare, rounds, "steady_rate", variants) for name, slow, bare in PAIRINGS]
    return {"variants": variants, "pairings": pairings, "steady_pairings": [p for p in steady if p],
            "rounds": rounds}


def format_table(summary: dict[str, Any]) -> str:
    lines = [f"{'variant':<38}{'steps/s median (min-max)':>28}{'steady steps/s':>28}{'timesteps':>11}"
             f"{'episodes':>10}{'seconds':>9}"]
    for v in VARIANTS:
        s = summary["variants"][v]
        steady = fmt_spread(s["steady_rate"]) if s["steady_rate"] else "n/a"
        lines.append(f"{s['label']:<38}{fmt_spread(s['rate']):>28}{steady:>28}{s['timesteps']['median']:>11.0f}"
                     f"{s['episodes']['median']:>10.0f}{s['seconds']['median']:>9.2f}")
    for title, key in (("whole runs", "pairings"), ("steady rate", "steady_pairings")):
        lines += ["", f"{'pairing, ' + title:<50}{'overhead % (medians)':>22}{'per round min-max':>20}"]
        for p in summary[key]:
            spread_text = f"{p['per_round']['min']:+.1f} .. {p['per_round']['max']:+.1f}"
            lines.append(f"{p['name']:<50}{p['overhead_percent']:>+22.1f}{spread_text:>20}")
    return "\n".join(lines)


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    parser = arg_parser(__doc__)
    parser.add_argument("--timesteps", type=int, default=5000, help="timesteps per training run (default 5000)")
    parser.add_argument("--repeats", type=int, default=3, help="rounds of the three variants (default 3)")
    parser.add_argument("--config", type=Path, default=REPO / "experiments" / "m2.yaml",
                        help="experiment config (default experiments/m2.yaml)")
    parser.add_argument("--sb3-exploration", choices=("episode", "stock"), default="episode",
                        help="epsilon of the stock SB3 variant: the config's per-episode schedule (default) or "
                             "SB3's own linear one")
    add_tail(parser, timeout=(600, "one training process"))
    parser.add_argument("--child", choices=VARIANTS, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.timesteps < 1 or args.repeats < 1:
        parser.error("--timesteps and --repeats must be >= 1")
    args.config = args.config.resolve()
    return args


def main(argv: Sequence[str] | None = None) -> int:
    args = parse_args(argv)
    if args.child:
        return child_main(args)
    print(f"train_overhead: {args.config.name}, {args.timesteps:,} timesteps x {args.repeats} rounds, a fresh "
          "process per run, torch threads 1", flush=True)
    summary = summarise(measure(args))
    print("timed: harness = the whole harness.train() call; bare = gymnasium.make + model construction + learn(); "
          "rate = timesteps done / timed seconds; steady = between the first episode end after learning_starts and "
          "the last")
    print(format_table(summary))
    config = {"timesteps": args.timesteps, "repeats": args.repeats, "config": str(args.config.relative_to(REPO))
              if args.config.is_relative_to(REPO) else str(args.config), "sb3_exploration": args.sb3_exploration}
    return finish(args, argv, "train_overhead", "steps/s", config, summary,
                  timed="harness: whole harness.train() call; bare: gymnasium.make + model construction + learn()")


if __name__ == "__main__":
    sys.exit(main())
