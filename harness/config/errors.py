"""Errors a user can cause, reported as one line: ``error: FILE: KEY: what is wrong`` and exit code 2."""

from __future__ import annotations

import difflib
import errno
from collections.abc import Collection, Sequence

from pydantic import BaseModel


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


def close_keys(key: str, known: Collection[str]) -> str:
    """``; did you mean A?`` (or ``A or B?``) for the dotted ``key`` among the ``known`` names of its level
    (difflib's close matches of its last part, with ``key``'s head: the closest, and at most two more as close
    as it within 0.1 of difflib's ratio), or ``.`` when none is close."""
    head, _, last = key.rpartition(".")
    matches = difflib.get_close_matches(last, [str(k) for k in known], n=3)
    if not matches:
        return "."
    ratios = [difflib.SequenceMatcher(None, last, m).ratio() for m in matches]
    matches = [m for m, r in zip(matches, ratios, strict=True) if r >= ratios[0] - 0.1]
    return "; did you mean " + " or ".join(f"{head}.{m}" if head else m for m in matches) + "?"


def model_keys(model: type[BaseModel], loc: Sequence[str]) -> list[str]:
    """The field names of the (nested) pydantic model that holds the dotted location ``loc``'s last part, by
    following ``loc`` through ``model``'s model-typed fields; [] where ``loc`` leaves them (a dict section)."""
    for part in loc[:-1]:
        field = model.model_fields.get(part)
        annotation = field.annotation if field is not None else None
        if not (isinstance(annotation, type) and issubclass(annotation, BaseModel)):
            return []
        model = annotation
    return list(model.model_fields)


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
