"""``python -m harness.zoo.with_envs MODULE [ARGS...]``: run the zoo's script ``MODULE`` (``rl_zoo3.record_video``,
``rl_zoo3.record_training``...) as ``python -m MODULE ARGS...`` with the GridNav environments registered
(`harness.zoo.hook`); the process becomes that script, and its exit status is the script's."""

from __future__ import annotations

import os
import sys

from harness.zoo.hook import with_hook

USAGE = "usage: python -m harness.zoo.with_envs rl_zoo3.SCRIPT [ARGS...]  (e.g. rl_zoo3.record_video --algo dqn ...)"


def main(argv: list[str]) -> int:
    """Replace this process by the zoo's script ``argv[0]`` with ``argv[1:]``; print the usage for none (exit 2)
    or for ``--help`` (exit 0), and refuse a module that is not the zoo's (exit 2)."""
    if not argv or argv[0] in ("-h", "--help"):
        print(USAGE, file=sys.stdout if argv else sys.stderr)
        return 0 if argv else 2
    if not argv[0].startswith("rl_zoo3."):
        print(f"error: {argv[0]}: not one of the zoo's scripts (rl_zoo3.record_video, rl_zoo3.record_training, "
              f"rl_zoo3.push_to_hub...); {USAGE}", file=sys.stderr)
        return 2
    os.execve(sys.executable, [sys.executable, "-m", *argv], with_hook(os.environ))
    return 0  # not reached: execve replaces the process


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
