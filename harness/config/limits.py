"""Bounds on what a config, a sweep spec or a map may ask for, checked before anything is allocated or written.

Each limit turns what would be a MemoryError, an OOM kill, a crash or a read that never ends into one
``error: FILE: KEY: problem`` line and exit code 2. The README ("Reliability") lists them with the test of each.
The limits of what an environment builds itself live with the environments, since ``envs`` knows nothing of
``harness``: the map size (`envs.gridmap.MAX_MAP_CELLS`), the movers (`envs.movers.MAX_MOVERS`), the period of a
patrol schedule (`envs.movers.MAX_SCHEDULE_PERIOD`). What a run would do with them is bounded here: the states of
a schedule (`MAX_SPACE_TIME_STATES`), the density of maps drawn at each reset (`DRAW_SAMPLE`).
"""

from __future__ import annotations

import itertools
import json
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
#: Deepest nesting of lists and mappings in a config, a sweep spec or a JSON file the harness reads back (those of
#: experiments/ and sweeps/ nest 4 deep at most): YAML's composer and readers after it recurse once per level, so a
#: file of a few hundred brackets would end in a RecursionError instead of an error line.
MAX_NESTING_DEPTH = 50
#: Most states of the greedy evaluation on a map whose movers' schedule is known: free cells x the schedule's
#: period x the headings observed (5 with ``observe_heading``, else 1); as many as a static map of
#: `envs.gridmap.MAX_MAP_CELLS` cells observed with its heading has. The greedy evaluation after every episode
#: enumerates each state; the space-time planner searches (cell, step) pairs with 5 headings each. Measured on
#: 50x50 maps: 500,000 pairs with headings (2.5 million states) built in 15 s, 0.7 GB; a 40x40 map with a
#: 350-step period (560,000 pairs) took the planner 19 s to prove no collision-free path. The paper's dynamic
#: maps have fewer than 1,000.
MAX_SPACE_TIME_STATES = 500_000
#: Maps drawn at check time to judge a density of maps drawn at each reset (``env.kwargs.map: random:HxW:D``),
#: and the solvable ones needed among them. A reset draws until a map is solvable, 1,000 tries at most
#: (`envs.random_map`); with a share p of solvable draws all 1,000 fail with probability (1 - p)**1000: 4e-5 at
#: p = 1 % (a failure in a long training run), 2e-9 at 2 %. Needing 20 of 1,000 passes a density of p = 1 % with
#: probability 0.3 %, of 1.3 % with 4 %, of 3 % with 98 %. Measured shares (4,000 draws per entry up to 41x41,
#: 200 on 316x316): density 0.35: 34 % on 9x9, 30 % on 11x11, 25 % on 41x41, 28 % on
#: 316x316; 0.45: 8.9 % on 9x9, 5.9 % on 11x11, 0.1 % on 41x41; 0.5: 3.3 % on 9x9, 1.5 % on 11x11; 0.6: 0.3 % on
#: 9x9 (so ``random:9x9:0.6`` is refused). The share falls with the size above the percolation threshold (about
#: 0.41 obstacles); at 0.35 and below it stays above 24 % on square maps of every size measured. A long thin map
#: (2xN) has almost no solvable draws at any density.
DRAW_SAMPLE = 1000
DRAW_SOLVABLE_NEEDED = 20
#: A density at which square maps of every size up to `envs.gridmap.MAX_MAP_CELLS` are drawn reliably (see
#: `DRAW_SAMPLE`).
RELIABLE_DENSITY = 0.35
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


def deeper_than(data: Any, limit: int) -> bool:
    """Whether ``data`` nests lists, tuples or mappings more than ``limit`` levels deep (a scalar is level 0, a
    flat list level 1), walked without recursion. A value shared by YAML aliases is walked again only when met
    deeper than before, so an alias bomb costs its distinct values times ``limit`` at most, and a value that
    holds itself is deeper than any limit."""
    deepest: dict[int, int] = {}
    stack = [(data, 0)]
    while stack:
        node, depth = stack.pop()
        if not isinstance(node, dict | list | tuple) or deepest.get(id(node), -1) >= depth:
            continue
        deepest[id(node)] = depth
        if depth + 1 > limit:
            return True
        children = [*node.keys(), *node.values()] if isinstance(node, dict) else node
        stack.extend((child, depth + 1) for child in children)
    return False


class NestingError(ValueError):
    """Data nested deeper than `MAX_NESTING_DEPTH` levels."""


def load_json_text(text: str) -> Any:
    """``text`` as JSON data nested at most `MAX_NESTING_DEPTH` deep; `NestingError` when deeper (the JSON
    decoder's own recursion included), ``json.JSONDecodeError`` when it is not JSON."""
    try:
        data = json.loads(text)
    except RecursionError:
        raise NestingError(f"nests deeper than {MAX_NESTING_DEPTH} levels") from None
    if deeper_than(data, MAX_NESTING_DEPTH):
        raise NestingError(f"nests deeper than {MAX_NESTING_DEPTH} levels")
    return data


def human_bytes(size: float) -> str:
    """``size`` in the largest binary unit that leaves a number >= 1 (``1.5 GiB``)."""
    for unit in ("B", "KiB", "MiB", "GiB", "TiB", "PiB"):
        if size < 1024 or unit == "PiB":
            return f"{size:.0f} {unit}" if unit == "B" else f"{size:.1f} {unit}"
        size /= 1024
    raise AssertionError("unreachable")
