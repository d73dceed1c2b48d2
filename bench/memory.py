"""Peak resident memory (RSS, in MB = 10^6 bytes) of one training worker and of a 2-worker sweep, process by process.

1. One training worker: ``python -m harness train experiments/m2.yaml --set budget.episodes=null --set
   budget.timesteps=--timesteps`` as a subprocess. Its peak is ``ru_maxrss`` of ``os.wait4`` on it (exact, from
   the kernel), cross-checked against the last ``VmHWM`` sampled from ``/proc/PID/status``.
2. A sweep: ``python -m harness sweep SPEC --workers 2`` (SPEC written to a temporary folder: base
   ``experiments/m2.yaml``, ``--sweep-cells`` learning rates x ``--sweep-seeds`` seeds, ``budget.episodes``
   ``--sweep-episodes``). The sweep's main process and every process under it are sampled every ``--interval``
   seconds; each one's peak is its last ``VmHWM`` (the kernel's own high-water mark, so a sample only has to come
   after the peak, not at it; growth in the last interval before a process exits can be missed). Also given:
   the sum of the per-process peaks (an upper bound on the sweep's total) and the largest sum of ``VmRSS`` seen
   in one sample (a lower bound).

SB3 allocates the replay buffer with ``numpy.zeros``; its pages count in RSS only once written, so a short run
touches only part of it. The output gives the buffer's size at capacity and the measured peak plus the part not
yet touched: the peak a full-length run would reach if nothing else grew.

Usage::

    python bench/memory.py [--timesteps 3000] [--sweep-episodes 100] [--sweep-cells 2] [--sweep-seeds 2]
                           [--interval 0.05] [--json PATH]
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from benchlib import REPO, add_tail, arg_parser, finish, python_command

MB = 1e6
KB = 1024
KNOWN_ROLES = ("main", "worker", "resource tracker")


@dataclass
class ProcessPeak:
    """What sampling saw of one process: its role, its last high-water mark and RSS (bytes)."""

    pid: int
    role: str
    hwm: int = 0
    rss: int = 0


@dataclass
class TreeSampler:
    """Samples ``VmHWM`` and ``VmRSS`` of a process and all its descendants from ``/proc``."""

    root: int
    peaks: dict[int, ProcessPeak] = field(default_factory=dict)
    max_total_rss: int = 0
    samples: int = 0

    def sample(self) -> None:
        total = 0
        for pid in descendants(self.root):
            status = read_status(pid)
            if status is None:
                continue
            hwm, rss = status
            peak = self.peaks.setdefault(pid, ProcessPeak(pid, "?"))
            peak.hwm, peak.rss = max(peak.hwm, hwm), rss
            if peak.role not in KNOWN_ROLES:  # a child just forked still shows its parent's command line
                peak.role = role_of(pid, self.root)
            total += rss
        self.max_total_rss = max(self.max_total_rss, total)
        self.samples += 1


def parent_map() -> dict[int, int]:
    """pid -> parent pid of every process in ``/proc``."""
    parents = {}
    for entry in os.scandir("/proc"):
        if not entry.name.isdigit():
            continue
        try:
            stat = Path(entry.path, "stat").read_text(encoding="utf-8")
        except OSError:
            continue
        # the command name (field 2) is in parentheses and may hold spaces; the ppid is the 2nd field after it
        parents[int(entry.name)] = int(stat.rsplit(")", 1)[1].split()[1])
    return parents


def descendants(root: int) -> list[int]:
    """``root`` and every process below it."""
    children: dict[int, list[int]] = {}
    for pid, ppid in parent_map().items():
        children.setdefault(ppid, []).append(pid)
    found, todo = [], [root]
    while todo:
        pid = todo.pop()
        found.append(pid)
        todo.extend(children.get(pid, []))
    return found


def read_status(pid: int) -> tuple[int, int] | None:
    """(VmHWM, VmRSS) of ``pid`` in bytes; None once it has gone (or became a zombie)."""
    try:
        text = Path(f"/proc/{pid}/status").read_text(encoding="utf-8")
    except OSError:
        return None
    values = {}
    for line in text.splitlines():
        key, _, rest = line.partition(":")
        if key in ("VmHWM", "VmRSS"):
            values[key] = int(rest.split()[0]) * KB
    if "VmHWM" not in values:
        return None
    return values["VmHWM"], values.get("VmRSS", 0)


def role_of(pid: int, root: int) -> str:
    if pid == root:
        return "main"
    try:
        cmdline = Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
    except OSError:
        return "?"
    if "resource_tracker" in cmdline:
        return "resource tracker"
    if "spawn_main" in cmdline or "multiprocessing" in cmdline:
        return "worker"
    return cmdline[:60]


def run_sampled(command: list[str], interval: float, timeout: float) -> tuple[TreeSampler, int, float]:
    """Run ``command``, sampling its process tree; return (sampler, ru_maxrss of the root in bytes, seconds)."""
    start = time.perf_counter()
    proc = subprocess.Popen(command, cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    sampler = TreeSampler(proc.pid)
    while True:
        sampler.sample()
        pid, status, usage = os.wait4(proc.pid, os.WNOHANG)
        if pid == proc.pid:
            break
        if time.perf_counter() - start > timeout:
            proc.kill()
            raise RuntimeError(f"{' '.join(command)} took more than {timeout} s")
        time.sleep(interval)
    proc.returncode = os.waitstatus_to_exitcode(status)
    stderr = proc.stderr.read().decode(errors="replace") if proc.stderr else ""
    if proc.returncode != 0:
        raise RuntimeError(f"{' '.join(command)} exited with {proc.returncode}\n{stderr[-2000:]}")
    # Linux reports ru_maxrss in kilobytes; for wait4 it is the larger of the child and its waited-for children.
    return sampler, usage.ru_maxrss * KB, time.perf_counter() - start


def shown(command: list[str], tmp: Path) -> str:
    """``command`` for the record: ``python`` for the interpreter, repository paths relative, the scratch folder
    as ``$TMP``."""
    words = ["python", *command[1:]]
    return " ".join(w.replace(str(tmp), "$TMP").replace(str(REPO) + os.sep, "") for w in words)


def replay_buffer(config_path: Path) -> tuple[int, int]:
    """(capacity in transitions, bytes of SB3's observation and next-observation arrays at capacity)."""
    import gymnasium as gym
    import numpy as np

    from harness.config.loader import load_config

    config = load_config(config_path)
    env = gym.make(config.env.id, **config.env.kwargs)
    cells = int(np.prod(env.observation_space.shape))
    env.close()
    return config.dqn.buffer_size, 2 * config.dqn.buffer_size * cells * 4  # float32


def measure_train(args: argparse.Namespace, root: Path) -> dict[str, Any]:
    out = root / "train"
    command = python_command("-m", "harness", "train", str(args.config), "--set", "budget.episodes=null",
                             "--set", f"budget.timesteps={args.timesteps}", "--out", str(out))
    sampler, maxrss, seconds = run_sampled(command, args.interval, args.timeout)
    capacity, buffer_bytes = replay_buffer(args.config)
    untouched = buffer_bytes * max(0.0, 1.0 - args.timesteps / capacity)
    main_peak = sampler.peaks.get(sampler.root)
    return {"command": shown(command, root), "seconds": seconds, "ru_maxrss_mb": maxrss / MB,
            "sampled_hwm_mb": main_peak.hwm / MB if main_peak else None, "samples": sampler.samples,
            "replay_buffer_full_mb": buffer_bytes / MB, "estimated_full_buffer_peak_mb": (maxrss + untouched) / MB}


def write_sweep_spec(folder: Path, base: Path, cells: int, seeds: int) -> Path:
    rates = ", ".join(str(0.01 / 2**i) for i in range(cells))
    spec = folder / "bench-memory.yaml"
    spec.write_text(f"name: bench-memory\nbase: {base}\nmode: zip\nparams:\n  dqn.learning_rate: [{rates}]\n"
                    f"seeds: {seeds}\n", encoding="utf-8")
    return spec


def measure_sweep(args: argparse.Namespace, root: Path) -> dict[str, Any]:
    spec = write_sweep_spec(root, args.config, args.sweep_cells, args.sweep_seeds)
    command = python_command("-m", "harness", "sweep", str(spec), "--workers", str(args.workers), "--out",
                             str(root / "sweep"), "--set", f"budget.episodes={args.sweep_episodes}")
    sampler, maxrss, seconds = run_sampled(command, args.interval, args.timeout)
    processes = sorted(sampler.peaks.values(), key=lambda p: (p.role != "main", p.role, p.pid))
    return {"command": shown(command, root), "seconds": seconds, "workers": args.workers,
            "runs": args.sweep_cells * args.sweep_seeds,
            "processes": [{"pid": p.pid, "role": p.role, "peak_mb": p.hwm / MB} for p in processes],
            "sum_of_peaks_mb": sum(p.hwm for p in processes) / MB,
            "max_sampled_total_rss_mb": sampler.max_total_rss / MB,
            "max_worker_peak_mb": max((p.hwm for p in processes if p.role == "worker"), default=0) / MB,
            "ru_maxrss_mb": maxrss / MB, "samples": sampler.samples}


def format_report(train: dict[str, Any], sweep: dict[str, Any]) -> str:
    sampled = train["sampled_hwm_mb"]
    lines = ["one training worker (harness train):",
             f"  peak RSS {train['ru_maxrss_mb']:.1f} MB (wait4 ru_maxrss); sampled VmHWM "
             f"{'n/a' if sampled is None else f'{sampled:.1f}'} MB; {train['seconds']:.1f} s",
             f"  replay buffer at capacity {train['replay_buffer_full_mb']:.1f} MB; with all of it touched: "
             f"~{train['estimated_full_buffer_peak_mb']:.1f} MB",
             f"sweep, --workers {sweep['workers']}, {sweep['runs']} runs ({sweep['seconds']:.1f} s, "
             f"{sweep['samples']} samples):",
             f"  {'pid':>8}  {'process':<18}{'peak RSS MB':>12}"]
    lines += [f"  {p['pid']:>8}  {p['role']:<18}{p['peak_mb']:>12.1f}" for p in sweep["processes"]]
    lines += [f"  sum of per-process peaks {sweep['sum_of_peaks_mb']:.1f} MB; largest total RSS in one sample "
              f"{sweep['max_sampled_total_rss_mb']:.1f} MB; largest worker {sweep['max_worker_peak_mb']:.1f} MB"]
    return "\n".join(lines)


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    parser = arg_parser(__doc__)
    parser.add_argument("--config", type=Path, default=REPO / "experiments" / "m2.yaml",
                        help="experiment config (default experiments/m2.yaml)")
    parser.add_argument("--timesteps", type=int, default=3000, help="budget of the single run (default 3000)")
    parser.add_argument("--sweep-episodes", type=int, default=100, help="budget.episodes of each sweep run")
    parser.add_argument("--sweep-cells", type=int, default=2, help="cells of the sweep (default 2)")
    parser.add_argument("--sweep-seeds", type=int, default=2, help="seeds per cell (default 2)")
    parser.add_argument("--workers", type=int, default=2, help="sweep workers (default 2)")
    parser.add_argument("--interval", type=float, default=0.05, help="seconds between samples (default 0.05)")
    add_tail(parser, timeout=(900, "one measurement"))
    args = parser.parse_args(argv)
    if min(args.timesteps, args.sweep_episodes, args.sweep_cells, args.sweep_seeds, args.workers) < 1:
        parser.error("budgets, cells, seeds and workers must be >= 1")
    if not Path("/proc/self/status").exists():
        parser.error("needs Linux's /proc")
    args.config = args.config.resolve()
    return args


def main(argv: Sequence[str] | None = None) -> int:
    args = parse_args(argv)
    print(f"memory: peak RSS in MB (10^6 bytes); {args.config.name}, sampling every {args.interval} s", flush=True)
    with tempfile.TemporaryDirectory(prefix="bench-memory-") as tmp:
        train = measure_train(args, Path(tmp))
        sweep = measure_sweep(args, Path(tmp))
    print(format_report(train, sweep))
    config = {"config": str(args.config), "timesteps": args.timesteps, "sweep_episodes": args.sweep_episodes,
              "sweep_cells": args.sweep_cells, "sweep_seeds": args.sweep_seeds, "workers": args.workers,
              "interval": args.interval}
    return finish(args, argv, "memory", "MB (10^6 bytes) of peak RSS", config, {"train": train, "sweep": sweep})


if __name__ == "__main__":
    sys.exit(main())
