"""Where the time of one ``harness train`` run goes: cumulative seconds per part, under cProfile.

Prints a Markdown table (part, seconds, share of the whole run) for the paper's M2 setting by default.
cProfile's own overhead inflates the Python-heavy parts; the shares, not the seconds, are the result.
"""

from __future__ import annotations

import cProfile
import inspect
import pstats
import sys
from collections.abc import Callable, Sequence
from typing import Any

import torch
from benchlib import arg_parser, md_table
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
from stable_baselines3.common.vec_env.base_vec_env import VecEnv

from envs.gridnav import GridNavEnv
from harness.core.recorder import EpisodeRecorder
from harness.learners.dqn import PaperDQN, RecorderCallback, build_model
from harness.run.train import train
from harness.run.writers import EpisodesCsv, LogLines, ProgressBar, SummaryJson, TensorBoardEvents

#: (label, the functions whose cumulative times are added up) of each reported part. Imported, not named by
#: strings, so that a rename or a move fails here at import instead of reporting 0 s.
PARTS: tuple[tuple[str, tuple[Callable[..., Any], ...]], ...] = (
    ("harness.train (whole run)", (train,)),
    ("SB3 learn()", (OffPolicyAlgorithm.learn,)),
    ("  PaperDQN.train (one gradient step per env step)", (PaperDQN.train,)),
    ("    replay buffer sample", (ReplayBuffer.sample,)),
    ("    optimizer.step (fused Adam)", (torch.optim.Adam.step,)),
    ("    loss.backward", (torch.Tensor.backward,)),
    ("  collect_rollouts", (OffPolicyAlgorithm.collect_rollouts,)),
    ("    action selection (_sample_action)", (PaperDQN._sample_action,)),
    ("    env step (DummyVecEnv.step)", (VecEnv.step,)),
    ("      GridNavEnv.step", (GridNavEnv.step,)),
    ("    replay buffer add", (ReplayBuffer.add,)),
    ("    harness callback (RecorderCallback._on_step)", (RecorderCallback._on_step,)),
    ("      EpisodeRecorder.end_episode", (EpisodeRecorder.end_episode,)),
    ("        greedy rollout (batched Q + table walk)", (EpisodeRecorder.greedy,)),
    ("        writers (TensorBoard events, progress)",
     (EpisodesCsv.episode, SummaryJson.episode, TensorBoardEvents.episode, ProgressBar.episode, LogLines.episode)),
    ("build_model (SB3 DQN construction)", (build_model,)),
)


def profile_key(function: Callable[..., Any]) -> tuple[str, int, str]:
    """cProfile's key of ``function``: (file, first line, name) of its code, under any ``functools.wraps``
    decorators (torch wraps ``Optimizer.step`` twice; the profile sees the function inside)."""
    code = inspect.unwrap(function).__code__
    return code.co_filename, code.co_firstlineno, code.co_name


def cumulative(stats: dict[tuple[str, int, str], Any], functions: Sequence[Callable[..., Any]]) -> float:
    """Cumulative seconds of ``functions`` in ``stats`` (``pstats.Stats.stats``; 0 for one never called)."""
    return sum(stats[key][3] for key in map(profile_key, functions) if key in stats)


def main(argv: Sequence[str] | None = None) -> int:
    parser = arg_parser(__doc__)
    parser.add_argument("config", nargs="?", default="experiments/m2.yaml")
    parser.add_argument("--timesteps", type=int, default=10000)
    parser.add_argument("--out", default="/tmp/profile-train-run", help="run folder")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    profile = cProfile.Profile()
    profile.enable()
    result = train(args.config, out=args.out, progress=False,
                   overrides={"budget.episodes": None, "budget.timesteps": args.timesteps})
    profile.disable()
    stats = pstats.Stats(profile).stats  # type: ignore[attr-defined]
    whole = cumulative(stats, (train,))
    print(f"{result.summary['timesteps']} timesteps, {result.summary['episodes']} episodes under cProfile\n")
    rows = []
    for label, functions in PARTS:
        seconds = cumulative(stats, functions)
        rows.append([label, f"{seconds:.2f}", f"{100 * seconds / whole:.1f}%"])
    print("\n".join(md_table(["part of the run", "seconds", "share"], rows)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
