"""Every example of README.md and of each docs/ page runs as written, in a shell that did only what they say.

Each page runs in a scratch folder of its own that holds links to the repository's ``experiments/``, ``sweeps/``
and ``.venv``, with an environment whose PATH does not hold the virtual environment's ``bin``: ``harness`` is
found only if the page (or, for a docs page, Getting started, whose shell every docs page assumes) ran
``source .venv/bin/activate``. The blocks run in page order, so a later example may use the run folder an earlier
one wrote, as a reader following the page would.

- ``sh`` blocks: each command line (``\\``-continued lines joined) runs verbatim through ``bash -c`` after the
  ``source``, ``.``, ``export`` and ``cd`` lines that came before it on the page. Not run: ``make`` lines (the
  targets are CI's, the benchmarks' and the long sweeps'; the test only checks that the Makefile has the target),
  and servers that run until Ctrl-C (``tensorboard``, ``mkdocs serve``, the dashboard), which run with ``--help``
  instead, so the command is found and takes its arguments. `SWEEP_CAP` is appended to each ``harness sweep``
  command (the full sweeps are ``make sweep-m1``'s job; what is checked is that the command line shown runs).
- ``python`` blocks run with the virtual environment's python (the docs' ``python`` is the activated one's).
- ``text`` blocks of ``$ command`` lines are transcripts: the command runs as an ``sh`` line would, and its
  standard output must be the lines shown, where ``...`` stands for any text (figures that depend on
  floating-point rounding, and so on the CPU, such as a convergence episode, are shown as ``...``).

The generated config reference is not a file under docs/ and holds no examples.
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
DOCS = REPO / "docs"
#: The page whose set-up lines (``source .venv/bin/activate``) every other docs page assumes.
GETTING_STARTED = DOCS / "getting-started.md"
PAGES = [README, *sorted(DOCS.rglob("*.md"))]
#: What a page's scratch folder links to in the repository.
LINKED = ("experiments", "sweeps", ".venv")

#: Appended to every ``harness sweep`` example: one seed a cell, 3 episodes a run (the last ``--seeds`` and the
#: last ``--set`` of a key win over the example's own).
SWEEP_CAP = ("--seeds", "1", "--set", "budget.episodes=3")
#: Commands that serve until Ctrl-C: run with ``--help`` instead.
SERVERS = (("tensorboard",), ("mkdocs", "serve"), ("python", "-m", "harness.sweep.dashboard"))
#: Shell lines whose effect later commands of the page inherit.
CARRIED = ("source", ".", "export", "cd")
#: Seconds one example may take.
TIMEOUT = 400

_FENCE = re.compile(r"^( *)```(\w*)\s*$")


@dataclass
class Block:
    """One fenced block of a page: its language and its lines, indentation removed."""

    language: str
    line: int  # 1-based line of the opening fence
    lines: list[str] = field(default_factory=list)


def blocks(text: str) -> list[Block]:
    """The page's fenced blocks, in order."""
    found: list[Block] = []
    current: Block | None = None
    body: list[str] = []
    for number, line in enumerate(text.splitlines(), start=1):
        fence = _FENCE.match(line)
        if fence and current is None:
            current, body = Block(fence.group(2), number), []
        elif fence and current is not None:
            current.lines = textwrap.dedent("\n".join(body)).splitlines()
            found.append(current)
            current = None
        elif current is not None:
            body.append(line)
    return found


def shell_lines(block: Block) -> list[str]:
    """The command lines of an ``sh`` block: ``\\``-continued lines joined, blank and comment lines dropped."""
    lines: list[str] = []
    pending = ""
    for raw in block.lines:
        if raw.rstrip().endswith("\\"):
            pending += raw.rstrip()[:-1] + " "
            continue
        line = pending + raw
        pending = ""
        if line.strip() and not line.lstrip().startswith("#"):
            lines.append(line.strip())
    return lines


def words_of(line: str) -> list[str]:
    """The words of a shell line, a trailing ``# comment`` dropped."""
    return shlex.split(line, comments=True)


def is_sweep(words: list[str]) -> bool:
    return words[:2] == ["harness", "sweep"] or words[:4] == ["python", "-m", "harness", "sweep"]


def clean_environment(scratch: Path) -> dict[str, str]:
    """The test's environment without the virtual environment on PATH (nor ``VIRTUAL_ENV``), as a fresh shell."""
    venv_bins = {str((REPO / ".venv" / "bin").resolve()), str(Path(sys.executable).parent),
                 str(Path(sys.executable).resolve().parent), str(scratch / ".venv" / "bin")}
    path = [entry for entry in os.environ.get("PATH", "").split(os.pathsep)
            if entry and str(Path(entry).resolve()) not in venv_bins and entry not in venv_bins]
    env = {k: v for k, v in os.environ.items() if k not in ("VIRTUAL_ENV", "PYTHONHOME")}
    return {**env, "PATH": os.pathsep.join(path), "MPLBACKEND": "Agg", "NO_MKDOCS_2_WARNING": "1"}


class Shell:
    """A reader's shell on one page: the carried lines so far, run before each command, in the scratch folder."""

    def __init__(self, page: Path, scratch: Path, carried: list[str]) -> None:
        self.page, self.scratch, self.carried = page, scratch, list(carried)
        self.env = clean_environment(scratch)

    def run(self, command: str, where: str) -> subprocess.CompletedProcess[str]:
        script = "\n".join(["set -e", *self.carried, command])
        started = time.monotonic()
        done = subprocess.run(["bash", "-c", script], cwd=self.scratch, env=self.env, capture_output=True,
                              text=True, timeout=TIMEOUT)
        print(f"{time.monotonic() - started:6.1f} s  {self.page.name}: {command}")
        assert done.returncode == 0, (f"{where}: `{command}` exited {done.returncode} in a shell that ran "
                                      f"{self.carried}:\n{done.stderr[-3000:]}")
        return done

    def line(self, line: str, where: str) -> subprocess.CompletedProcess[str] | None:
        """Run one command line of an ``sh`` block as the module docstring says; None for a line not run."""
        words = words_of(line)
        if not words:
            return None
        if words[0] == "make":
            targets = [w for w in words[1:] if "=" not in w and not w.startswith("-")]
            makefile = (REPO / "Makefile").read_text(encoding="utf-8")
            for target in targets:
                assert re.search(rf"^{re.escape(target)}:", makefile, re.M), f"{where}: no make target {target!r}"
            return None
        if words[0] in CARRIED:
            self.run(line, where)
            self.carried.append(line)
            return None
        if any(tuple(words[:len(server)]) == server for server in SERVERS):
            return self.run(shlex.join([*words, "--help"]), where)
        if is_sweep(words):
            return self.run(shlex.join([*words, *SWEEP_CAP]), where)
        return self.run(line, where)


def matches(shown: str, printed: str) -> bool:
    """Whether a printed line is the shown one, ``...`` in it standing for any text."""
    pattern = ".*".join(re.escape(part) for part in shown.split("..."))
    return re.fullmatch(pattern, printed) is not None


def check_transcript(shell: Shell, block: Block, where: str) -> None:
    """A ``text`` block of ``$ command`` lines, each followed by the output the page shows."""
    index = 0
    while index < len(block.lines):
        line = block.lines[index]
        index += 1
        if not line.startswith("$ "):
            continue
        shown = []
        while index < len(block.lines) and not block.lines[index].startswith("$ "):
            shown.append(block.lines[index])
            index += 1
        done = shell.line(line[2:], f"{where}, transcript")
        assert done is not None, f"{where}: a transcript of a command that is not run: {line}"
        printed = done.stdout.splitlines()
        assert len(printed) == len(shown), (shown, printed)
        for want, got in zip(shown, printed, strict=True):
            assert matches(want, got), (want, got)


def carried_lines(page: Path) -> list[str]:
    """The ``source``/``export``/``cd`` lines of a page's ``sh`` blocks, in order."""
    return [line for block in blocks(page.read_text(encoding="utf-8")) if block.language == "sh"
            for line in shell_lines(block) if words_of(line)[:1] and words_of(line)[0] in CARRIED]


def run_page(page: Path, scratch: Path) -> int:
    """Run every example of ``page`` in ``scratch``; the number of examples run."""
    for name in LINKED:
        (scratch / name).symlink_to(REPO / name)
    inherited = carried_lines(GETTING_STARTED) if page.parent == DOCS and page != GETTING_STARTED else []
    shell = Shell(page, scratch, inherited)
    ran = 0
    for block in blocks(page.read_text(encoding="utf-8")):
        where = f"{page.relative_to(REPO)} line {block.line}"
        if block.language == "sh":
            for line in shell_lines(block):
                ran += shell.line(line, where) is not None
        elif block.language == "python":
            done = subprocess.run([sys.executable, "-c", "\n".join(block.lines)], cwd=scratch, env=shell.env,
                                  capture_output=True, text=True, timeout=TIMEOUT)
            assert done.returncode == 0, f"{where}: the Python block failed:\n{done.stderr[-3000:]}"
            ran += 1
        elif block.language == "text" and any(line.startswith("$ ") for line in block.lines):
            check_transcript(shell, block, where)
            ran += 1
    return ran


@pytest.mark.timeout(900)
@pytest.mark.parametrize("page", PAGES, ids=[str(p.relative_to(REPO)) for p in PAGES])
def test_every_example_runs_as_written(page: Path, tmp_path: Path) -> None:
    started = time.monotonic()
    ran = run_page(page, tmp_path)
    print(f"{page.relative_to(REPO)}: {ran} examples in {time.monotonic() - started:.1f} s")
    if page == README:
        assert ran >= 5  # the README's examples were found (a change of fence style would skip them silently)
        assert (tmp_path / "m2.gif").stat().st_size > 0  # harness play's animation
        assert (tmp_path / "runs" / "sweep-m1" / "report.md").is_file()


def test_a_harness_command_fails_without_the_activation_the_docs_show(tmp_path: Path) -> None:
    """The examples' shell really lacks the virtual environment: ``harness`` is found only after ``source``."""
    for name in LINKED:
        (tmp_path / name).symlink_to(REPO / name)
    shell = Shell(README, tmp_path, [])
    with pytest.raises(AssertionError, match="exited 127"):
        shell.run("harness --help", "bare shell")
    shell.line("source .venv/bin/activate", "activated shell")
    assert "usage: harness" in shell.run("harness --help", "activated shell").stdout


def test_transcript_lines_match_with_ellipses_for_any_text() -> None:
    assert matches("episode 1: goal, length ..., turns ...", "episode 1: goal, length 20, turns 6")
    assert matches("  path: (0,0) ...", "  path: (0,0) (0,1) (1,1)")
    assert not matches("episode 1: goal, length 20", "episode 1: collision, length 20")
    assert not matches("animation: m2.gif", "animation: m2.gif and more")
