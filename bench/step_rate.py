"""Training step rate of the paper's DQN (`PaperDQN.learn`), in environment steps per second, one thread.

Builds the model of an experiment config exactly as ``harness train`` does, warms up for ``--warmup`` steps,
then times ``learn(--steps)``. Run it from two checkouts to compare commits:
``(cd OLD && PYTHONPATH=. python /path/to/bench/step_rate.py experiments/m2.yaml)``.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Sequence

import gymnasium as gym
import torch
from benchlib import arg_parser

import envs  # noqa: F401 - registers the environments
from harness.config.loader import load_config
from harness.core.schedules import EpisodeSchedule
from harness.learners.dqn import build_model


def main(argv: Sequence[str] | None = None) -> int:
    parser = arg_parser(__doc__)
    parser.add_argument("config", nargs="?", default="experiments/m2.yaml")
    parser.add_argument("--steps", type=int, default=5000)
    parser.add_argument("--warmup", type=int, default=300)
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    config = load_config(args.config)
    model = build_model(config, gym.make(config.env.id, **config.env.kwargs), EpisodeSchedule(config.exploration))
    model.learn(args.warmup)
    start = time.perf_counter()
    model.learn(args.steps, reset_num_timesteps=False)
    seconds = time.perf_counter() - start
    print(f"fps {args.steps / seconds:.0f} us/step {seconds / args.steps * 1e6:.0f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
