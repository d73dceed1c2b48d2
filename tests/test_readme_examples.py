"""Every example in README.md runs as written: its ``harness`` commands, its Python blocks, and the output it shows.

The blocks run in README order in one scratch folder (``experiments/`` and ``sweeps/`` linked in), so a later
example may use the run folder an earlier one wrote, as a reader following the README would. What is not run:
``make`` lines (the targets are CI's and the benchmarks'), and a sweep's full budget: `SWEEP_CAP` is appended to
each ``harness sweep`` command (the full sweeps are ``make sweep-m1``'s job; what is checked is that the
command line the example shows runs).
"""

from __future__ import annotations

import os
import re
import shlex
import subprocess
import sys
import textwrap
import time
from dataclasses import dataclass, field
from pathlib import Path

import pytest
from conftest import REPO

README = REPO / "README.md"

#: Appended to every ``harness sweep`` example: one seed a cell, 3 episodes a run (the last ``--seeds`` and the
#: last ``--set`` of a key win over the example's own).
SWEEP_CAP = ("--seeds", "1", "--set", "budget.episodes=3")

_FENCE = re.compile(r"^( *)```(\w*)\s*$")


@dataclass
class Block:
    """One fenced block of the README: its language and its lines, indentation removed."""

    language: str
    line: int  # 1-based line of the opening fence
    lines: list[str] = field(default_factory=list)


def blocks(text: str) -> list[Block]:
    """The README's fenced blocks, in order."""
    found: list[Block] = []
    current: Block | None = None
    body: list[str] = []
    for number, line in enumerate(text.splitlines(), start=1):
        fence = _FENCE.match(line)
        if fence and current is None:
            current, body = Block(fence.group(2), number), []
        elif fence:
            current.lines = textwrap.dedent("\n".join(body)).splitlines()
            found.append(current)
            current = None
        elif current is not None:
            body.append(line)
    return found


def command_words(line: str) -> list[str] | None:
    """The words of a ``harness`` command line (a trailing ``# comment`` dropped), or None for other lines."""
    words = shlex.split(line, comments=True)
    if words[:1] == ["harness"]:
        return words[1:]
    if words[:3] == ["python", "-m", "harness"]:
        return words[3:]
    return None


def run_harness(words: list[str], cwd: Path) -> subprocess.CompletedProcess[str]:
    if words[:1] == ["sweep"]:
        words = [*words, *SWEEP_CAP]
    started = time.monotonic()
    done = subprocess.run([sys.executable, "-m", "harness", *words], cwd=cwd, capture_output=True, text=True,
                          timeout=400, env={**os.environ, "MPLBACKEND": "Agg"})
    print(f"{time.monotonic() - started:6.1f} s  harness {shlex.join(words)}")
    assert done.returncode == 0, f"README: harness {shlex.join(words)} exited {done.returncode}:\n{done.stderr}"
    return done


def check_transcript(block: Block, cwd: Path) -> None:
    """A ``text`` block of ``$ harness ...`` lines, each followed by the output the README shows: a shown line
    ending in ``...`` is a prefix of the real one."""
    index = 0
    while index < len(block.lines):
        line = block.lines[index]
        index += 1
        if not line.startswith("$ "):
            continue
        words = command_words(line[2:])
        assert words is not None, f"README line {block.line + index}: not a harness command: {line}"
        shown = []
        while index < len(block.lines) and not block.lines[index].startswith("$ "):
            shown.append(block.lines[index])
            index += 1
        printed = run_harness(words, cwd).stdout.splitlines()
        assert len(printed) == len(shown), (shown, printed)
        for want, got in zip(shown, printed, strict=True):
            if want.endswith("..."):
                assert got.startswith(want.removesuffix("...").rstrip()), (want, got)
            else:
                assert got == want, (want, got)


@pytest.mark.timeout(900)
def test_every_readme_example_runs_as_written(tmp_path: Path) -> None:
    for folder in ("experiments", "sweeps"):
        (tmp_path / folder).symlink_to(REPO / folder)
    ran = 0
    for block in blocks(README.read_text(encoding="utf-8")):
        if block.language == "sh":
            for line in block.lines:
                words = command_words(line) if line.strip() else None
                if words is not None:
                    run_harness(words, tmp_path)
                    ran += 1
        elif block.language == "python":
            code = "\n".join(block.lines)
            done = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True,
                                  timeout=400, env={**os.environ, "MPLBACKEND": "Agg"})
            assert done.returncode == 0, f"README line {block.line}: the Python block failed:\n{done.stderr}"
            ran += 1
        elif block.language == "text" and any(line.startswith("$ harness") for line in block.lines):
            check_transcript(block, tmp_path)
            ran += 1
    assert ran >= 10  # the README's examples were found (a change of fence style would skip them silently)
    assert (tmp_path / "m2.gif").stat().st_size > 0  # harness play's animation
    assert (tmp_path / "runs" / "sweep-m1" / "report.md").is_file()
