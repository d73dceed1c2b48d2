"""What TensorBoard logging costs a training run: ``harness train`` with and without its event files.

Runs the paper's M2 setting for ``--timesteps`` steps in fresh processes, alternating a normal run and one whose
TensorBoard writer is replaced by a stand-in that drops everything, and prints steps/s for the whole call and the
steady rate (from ``episodes.csv``, after the first episodes).
"""

from __future__ import annotations

import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path

from benchlib import arg_parser

CHILD = """
import sys, time, torch
torch.set_num_threads(1)
import harness, harness.train
if sys.argv[1] == "off":
    class Dropped:
        def __init__(self, *args, **kwargs): self.file_writer = self
        def add_summary(self, *args, **kwargs): pass
        def add_scalar(self, *args, **kwargs): pass
        def close(self): pass
    import torch.utils.tensorboard
    torch.utils.tensorboard.SummaryWriter = Dropped
start = time.perf_counter()
result = harness.train(sys.argv[2], out=sys.argv[3], progress=False,
                       overrides={"budget.episodes": None, "budget.timesteps": int(sys.argv[4])})
whole = result.summary["timesteps"] / (time.perf_counter() - start)
e = result.episodes
steady = (e.timesteps.iloc[-1] - e.timesteps.iloc[5]) / (e.wall_seconds.iloc[-1] - e.wall_seconds.iloc[5])
print(f"{whole:.1f} {steady:.1f}")
"""


def run(mode: str, config: str, timesteps: int) -> tuple[float, float]:
    with tempfile.TemporaryDirectory() as out:
        done = subprocess.run([sys.executable, "-c", CHILD, mode, config, str(Path(out) / "run"), str(timesteps)],
                              capture_output=True, text=True, check=True)
    whole, steady = done.stdout.split()
    return float(whole), float(steady)


def main(argv: Sequence[str] | None = None) -> int:
    parser = arg_parser(__doc__)
    parser.add_argument("--config", default="experiments/m2.yaml")
    parser.add_argument("--timesteps", type=int, default=5000)
    parser.add_argument("--repeats", type=int, default=2)
    args = parser.parse_args(argv)
    started = time.perf_counter()
    for _ in range(args.repeats):
        for mode in ("on", "off"):
            whole, steady = run(mode, args.config, args.timesteps)
            print(f"tensorboard {mode:3}: {whole:7.1f} steps/s whole call, {steady:7.1f} steady")
    print(f"({time.perf_counter() - started:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
