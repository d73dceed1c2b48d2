"""Where the time of one ``harness train`` run goes: cumulative seconds per part, under cProfile.

Prints a Markdown table (part, seconds, share of the whole run) for the paper's M2 setting by default.
cProfile's own overhead inflates the Python-heavy parts; the shares, not the seconds, are the result.
"""

from __future__ import annotations

import argparse
import cProfile
import pstats

import torch

import harness

#: (label, file suffix, function name) of the functions whose cumulative time is reported.
PARTS = (
    ("harness.train (whole run)", "harness/train.py", "train"),
    ("SB3 learn()", "off_policy_algorithm.py", "learn"),
    ("  PaperDQN.train (one gradient step per env step)", "harness/algos/dqn.py", "train"),
    ("    replay buffer sample", "buffers.py", "sample"),
    ("    optimizer.step (fused Adam)", "adam.py", "step"),
    ("    loss.backward", "_tensor.py", "backward"),
    ("  collect_rollouts", "off_policy_algorithm.py", "collect_rollouts"),
    ("    action selection (_sample_action)", "off_policy_algorithm.py", "_sample_action"),
    ("    env step (DummyVecEnv.step)", "base_vec_env.py", "step"),
    ("      GridNavEnv.step", "envs/gridnav.py", "step"),
    ("    replay buffer add", "buffers.py", "add"),
    ("    harness callback (RecorderCallback._on_step)", "harness/algos/dqn.py", "_on_step"),
    ("      EpisodeRecorder.end_episode", "harness/recorder.py", "end_episode"),
    ("        greedy rollout (batched Q + table walk)", "harness/recorder.py", "greedy"),
    ("        writers (TensorBoard events, progress)", "harness/writers.py", "episode"),
    ("build_model (SB3 DQN construction)", "harness/algos/dqn.py", "build_model"),
)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("config", nargs="?", default="experiments/m2.yaml")
    parser.add_argument("--timesteps", type=int, default=10000)
    parser.add_argument("--out", default="/tmp/profile-train-run", help="run folder")
    args = parser.parse_args()
    torch.set_num_threads(1)
    profile = cProfile.Profile()
    profile.enable()
    result = harness.train(args.config, out=args.out, progress=False,
                           overrides={"budget.episodes": None, "budget.timesteps": args.timesteps})
    profile.disable()
    stats = pstats.Stats(profile).stats  # type: ignore[attr-defined]

    def cumulative(suffix: str, function: str) -> float:
        return sum(v[3] for k, v in stats.items() if k[0].endswith(suffix) and k[2] == function)

    whole = cumulative("harness/train.py", "train")
    print(f"{result.summary['timesteps']} timesteps, {result.summary['episodes']} episodes under cProfile\n")
    print("| part of the run | seconds | share |\n|---|---|---|")
    for label, suffix, function in PARTS:
        seconds = cumulative(suffix, function)
        print(f"| {label} | {seconds:.2f} | {100 * seconds / whole:.1f}% |")


if __name__ == "__main__":
    main()
