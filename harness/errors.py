"""Errors a user can cause, reported as one line: ``error: FILE: KEY: what is wrong`` and exit code 2."""

from __future__ import annotations

import errno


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


#: What to do about the system errors a user meets, by errno.
_OS_HINTS = {
    errno.EROFS: "the filesystem is read-only; choose another --out",
    errno.ENOSPC: "no space left on the device; free some and run the same command again",
    errno.ENAMETOOLONG: "a name in the path is longer than the filesystem allows; choose a shorter --out",
    errno.EMFILE: "too many open files; raise the limit (ulimit -n) and run the same command again",
    errno.ENFILE: "the system has too many open files; run the same command again later",
    errno.EACCES: "permission denied; choose a folder you may write to",
}


def os_error_line(exc: OSError, command: str) -> str:
    """One line for a system error: the file it names (or the command), what the system said, what to do."""
    where = exc.filename if exc.filename is not None else f"harness {command}"
    said = exc.strerror or str(exc)
    hint = _OS_HINTS.get(exc.errno) if exc.errno is not None else None
    return f"{where}: {said}" + (f" ({hint})." if hint else ".")


def storage_problem(exc: BaseException) -> str:
    """The one sentence that says why an Optuna storage URL could not be opened, from the exception it raised.

    A URL without a driver (``postgresql://``) makes SQLAlchemy pick one that may not be installed (psycopg 3 for
    PostgreSQL since SQLAlchemy 2.1); Optuna then only says "Failed to import DB access module". Name the missing
    module and the URL form that works with the driver the harness installs.
    """
    cause = exc.__cause__ or exc.__context__
    if isinstance(exc, ImportError) and isinstance(cause, ModuleNotFoundError):
        return (f"the database driver this URL asks for ({cause.name}) is not installed; write it as "
                "postgresql+psycopg2://USER@HOST/DB (psycopg2 is installed with the harness).")
    return f"cannot open the study storage ({exc.__class__.__name__}: {str(exc).splitlines()[0]})."
