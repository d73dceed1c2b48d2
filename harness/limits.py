"""Bounds on what a config, a sweep spec or a map may ask for, checked before anything is allocated or written.

Each limit turns what would be a MemoryError, an OOM kill, a crash or a read that never ends into one
``error: FILE: KEY: problem`` line and exit code 2. The README ("Reliability") lists them with the test of each.
The map-size limit lives with the maps (`envs.gridmap.MAX_MAP_CELLS`), since ``envs`` knows nothing of ``harness``.
"""

from __future__ import annotations

import itertools
import math
import os
import stat
from collections.abc import Sequence
from pathlib import Path
from typing import Any

#: Largest config or sweep-spec file read, in bytes (the paper's configs are under 2 KiB).
MAX_CONFIG_BYTES = 1 << 20
#: Most values (mappings, lists and scalars) a config may hold once YAML aliases are expanded; an alias bomb
#: (a few lines that expand to billions of values) is refused at this count instead of filling memory.
MAX_CONFIG_VALUES = 100_000
#: Most cells a sweep may expand to (the paper's trend tables have five).
MAX_SWEEP_CELLS = 1_000
#: Most seeds a sweep cell or a tuning trial may run (``seeds``, ``--seeds``): the audit runs 10, the cross-check 30.
MAX_SEEDS = 10_000
#: Most runs (cells x seeds) one sweep may expand to, checked before its list of runs is built.
MAX_SWEEP_RUNS = 100_000
#: Most hidden layers of ``policy.net_arch`` (the paper's network has two).
MAX_HIDDEN_LAYERS = 100
#: Most environments an SB3 learner may step side by side (``env.n_envs``; rl-zoo's configs use at most 64).
MAX_N_ENVS = 64
#: Largest float32: a learning rate above it is infinite in the network's precision.
FLOAT32_MAX = 3.4028234663852886e38
#: Share of the machine's memory that a run's replay buffer and networks may take, estimated before allocation.
MEMORY_FRACTION = 0.5
#: Bytes of one replay-buffer transition besides its two observations: the action (int64) and the reward, done
#: and timeout flags (float32 each), as Stable-Baselines3's ``ReplayBuffer`` stores them.
TRANSITION_EXTRA_BYTES = 8 + 3 * 4
#: Float32 copies of the network's parameters a DQN run holds: online and target network, gradient, Adam's two
#: moment estimates.
NETWORK_COPIES = 5


def cpu_cores() -> int:
    """The CPU cores this process may run on (its affinity mask where the platform has one)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # macOS, Windows
        return os.cpu_count() or 1


def memory_bytes() -> int:
    """The memory this process may use: physical memory, or the cgroup's limit when that is smaller."""
    total = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    for limit_file in ("/sys/fs/cgroup/memory.max", "/sys/fs/cgroup/memory/memory.limit_in_bytes"):
        try:
            text = Path(limit_file).read_text(encoding="ascii").strip()
        except OSError:
            continue
        if text.isdigit():
            total = min(total, int(text))
    return total


def network_parameters(inputs: int, net_arch: Sequence[int], outputs: int = 4) -> int:
    """Weights and biases of a fully connected network ``inputs -> net_arch... -> outputs``."""
    sizes = [inputs, *net_arch, outputs]
    return sum(a * b + b for a, b in itertools.pairwise(sizes))


def dqn_memory_bytes(observation_shape: Sequence[int], buffer_size: int, net_arch: Sequence[int]) -> int:
    """Estimated bytes of a DQN run's replay buffer and networks (float32 observations and parameters).

    The buffer holds ``buffer_size`` transitions of two observations (SB3 keeps ``next_observations`` apart)
    plus `TRANSITION_EXTRA_BYTES`; the networks `NETWORK_COPIES` float32 copies of every parameter.
    """
    observation = math.prod(observation_shape)
    buffer = buffer_size * (2 * 4 * observation + TRANSITION_EXTRA_BYTES)
    return buffer + NETWORK_COPIES * 4 * network_parameters(observation, net_arch)


def regular_file_problem(path: Path) -> str | None:
    """Why ``path`` cannot be read as a config or map file (missing, not a regular file, too big), or None.

    Only regular files are read: ``/dev/zero`` reads forever and opening a FIFO waits for a writer.
    """
    try:
        info = os.stat(path)
    except FileNotFoundError:
        return "file not found."
    except OSError as exc:  # a symlink loop, a permission problem
        return f"cannot read the file ({exc.__class__.__name__})."
    if not stat.S_ISREG(info.st_mode):
        return "is not a regular file."
    return None


def read_bounded(path: Path, limit: int) -> bytes | None:
    """The bytes of a regular file, or None when it holds more than ``limit`` bytes (never reading more)."""
    with open(path, "rb") as handle:
        data = handle.read(limit + 1)
    return data if len(data) <= limit else None


def count_values(data: Any, limit: int) -> int:
    """Values in ``data`` (every mapping, list, key and scalar, a shared one once per reference), counting up to
    ``limit + 1`` at most: the count stops there, so an alias bomb costs no more than the limit."""
    count, stack = 0, [data]
    while stack and count <= limit:
        node = stack.pop()
        count += 1
        if isinstance(node, dict):
            stack.extend(node.keys())
            stack.extend(node.values())
        elif isinstance(node, list | tuple):
            stack.extend(node)
    return count


def human_bytes(size: float) -> str:
    """``size`` in the largest binary unit that leaves a number >= 1 (``1.5 GiB``)."""
    for unit in ("B", "KiB", "MiB", "GiB", "TiB", "PiB"):
        if size < 1024 or unit == "PiB":
            return f"{size:.0f} {unit}" if unit == "B" else f"{size:.1f} {unit}"
        size /= 1024
    raise AssertionError("unreachable")
