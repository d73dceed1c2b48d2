"""Errors a user can cause, reported as one line: ``error: FILE: KEY: what is wrong`` and exit code 2."""

from __future__ import annotations


class ConfigError(ValueError):
    """A bad config, sweep spec or command-line value.

    Attributes:
        source: the file (or ``--set``, ``--seed``) the bad value came from.
        key: the dotted key of the bad value, or ``""`` when the whole file is bad.
        problem: what is wrong, one sentence.
    """

    def __init__(self, source: str, key: str, problem: str) -> None:
        self.source, self.key, self.problem = str(source), key, problem
        super().__init__(self.line())

    def line(self) -> str:
        where = f"{self.source}: {self.key}" if self.key else self.source
        return f"error: {where}: {self.problem}"
