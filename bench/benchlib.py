"""Helpers shared by the benchmarks in ``bench/``: the command line, spread statistics, timed subprocesses, JSON and
Markdown output, the machine.

Not a benchmark itself. Each ``bench/*.py`` script imports it as a sibling module (``python bench/NAME.py`` puts
``bench/`` first on ``sys.path``).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

#: The repository root (the folder above ``bench/``).
REPO = Path(__file__).resolve().parents[1]


# --- the command line every benchmark shares ----------------------------------------------------------------------

def arg_parser(doc: str) -> argparse.ArgumentParser:
    """An argument parser whose description is the first paragraph of ``doc`` (the script's module docstring)."""
    return argparse.ArgumentParser(description=doc.split("\n\n")[0])


def add_tail(parser: argparse.ArgumentParser, *, timeout: tuple[float, str] | None = None) -> None:
    """The options a measuring benchmark ends with: ``--timeout SECONDS`` (given ``timeout=(default, what)``,
    "seconds WHAT may take") and ``--json PATH``."""
    if timeout is not None:
        default, what = timeout
        parser.add_argument("--timeout", type=float, default=default, help=f"seconds {what} may take")
    parser.add_argument("--json", type=Path, metavar="PATH", help="also write the results as JSON to PATH")


def finish(args: argparse.Namespace, argv: Sequence[str] | None, benchmark: str, unit: str, config: dict[str, Any],
           results: Any, **extra: Any) -> int:
    """Write the results to ``--json`` (`write_json`, with the command that ran) and return the exit status, 0."""
    write_json(args.json, benchmark, unit, config, results, command_line(argv), **extra)
    return 0


def spread(values: Sequence[float]) -> dict[str, Any]:
    """``{"values", "median", "min", "max"}`` of a non-empty sequence."""
    return {"values": list(values), "median": statistics.median(values), "min": min(values), "max": max(values)}


def fmt_spread(stats: dict[str, Any], digits: int = 1, unit: str = "") -> str:
    """``median (min-max)`` with ``digits`` decimals, e.g. ``512.3 (498.0-520.1) steps/s``."""
    text = f"{stats['median']:,.{digits}f} ({stats['min']:,.{digits}f}-{stats['max']:,.{digits}f})"
    return f"{text} {unit}".rstrip()


def steady_rate(timesteps: Sequence[float], seconds: Sequence[float], after: int) -> float | None:
    """Steps per second between the first episode end past ``after`` timesteps and the last one.

    ``timesteps`` and ``seconds`` are cumulative, one pair per episode end (as in ``episodes.csv``). Leaving out
    what comes before (start-up, the untrained first steps) and after (the final writes) gives the rate a long run
    settles at. None with fewer than two episode ends past ``after``.
    """
    points = [(t, s) for t, s in zip(timesteps, seconds, strict=True) if t > after]
    if len(points) < 2 or points[-1][1] <= points[0][1]:
        return None
    return (points[-1][0] - points[0][0]) / (points[-1][1] - points[0][1])


def timed_run(command: Sequence[str], *, cwd: Path | None = None, timeout: float | None = None,
              quiet: bool = True) -> tuple[float, subprocess.CompletedProcess[str]]:
    """Run ``command`` to completion; return (wall seconds, the finished process). Raises on a non-zero exit."""
    start = time.perf_counter()
    proc = subprocess.run(list(command), cwd=cwd or REPO, timeout=timeout, text=True,
                          capture_output=quiet)
    seconds = time.perf_counter() - start
    if proc.returncode != 0:
        tail = (proc.stderr or "")[-2000:] if quiet else ""
        raise RuntimeError(f"{' '.join(command)} exited with {proc.returncode}\n{tail}")
    return seconds, proc


def python_command(*args: str) -> list[str]:
    """``[this interpreter, *args]``: children run in the same virtual environment as the benchmark."""
    return [sys.executable, *args]


def command_line(argv: Sequence[str] | None = None) -> str:
    """The command that ran this script, relative to the repository root, for the record."""
    script = Path(sys.argv[0]).resolve()
    try:
        script_text = str(script.relative_to(REPO))
    except ValueError:
        script_text = str(script)
    args = sys.argv[1:] if argv is None else list(argv)
    return " ".join(["python", script_text, *args])


def versions() -> dict[str, str]:
    """Python and the libraries whose speed the figures depend on."""
    out = {"python": platform.python_version()}
    for name in ("numpy", "torch", "stable_baselines3", "gymnasium", "optuna", "minigrid"):
        try:
            module = __import__(name)
        except ImportError:
            continue
        out[name] = str(getattr(module, "__version__", "?"))
    return out


def cpu_model() -> str:
    """The CPU's model name from ``/proc/cpuinfo`` (``platform.processor()`` elsewhere)."""
    try:
        for line in Path("/proc/cpuinfo").read_text(encoding="utf-8").splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def ram_gib() -> float | None:
    """Total memory in GiB from ``/proc/meminfo``; None where it cannot be read."""
    try:
        for line in Path("/proc/meminfo").read_text(encoding="utf-8").splitlines():
            if line.startswith("MemTotal:"):
                return int(line.split()[1]) / 1024**2
    except OSError:
        pass
    return None


def machine() -> dict[str, Any]:
    """What the figures were measured on: cores, CPU model, memory, load, versions."""
    load = os.getloadavg() if hasattr(os, "getloadavg") else None
    return {"nproc": os.cpu_count(), "cpu": cpu_model(), "ram_gib": ram_gib(), "system": platform.system(),
            "machine": platform.machine(), "loadavg_at_start": list(load) if load else None, **versions()}


def write_json(path: Path | None, benchmark: str, unit: str, config: dict[str, Any], results: Any,
               command: str, **extra: Any) -> None:
    """Write one benchmark's results as JSON, with the machine (nothing when ``path`` is None)."""
    if path is None:
        return
    dump_json(path, {"benchmark": benchmark, "unit": unit, "command": command, "config": config,
                     "machine": machine(), "results": results, **extra})


def dump_json(path: Path, payload: Any) -> None:
    """Write ``payload`` to ``path`` as indented JSON, making its folder, and say so."""
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(payload, indent=2) + "\n", encoding="utf-8")
    print(f"wrote {path}")


def md_table(header: Sequence[str], rows: Sequence[Sequence[Any]]) -> list[str]:
    """The lines of a Markdown table: ``header``, the rule, one line per row (cells through ``str``)."""
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    return lines
