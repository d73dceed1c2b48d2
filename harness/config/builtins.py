"""The experiment configs and sweep specs shipped with the harness, reachable by name from any folder.

A *built-in name* is a file's path under ``experiments/`` or ``sweeps/`` without ``.yaml``: ``m2-best``,
``sota/m1-ppo`` (experiments), ``m1``, ``smoke``, ``tune-sota/m2-ppo`` (sweeps). In a source checkout (an
editable install included) the files are the repository's top-level ``experiments/`` and ``sweeps/``; an installed
wheel holds the same two folders as package data under ``harness/builtin/``, side by side as in the repository,
so that a sweep's ``base: ../experiments/m1.yaml`` resolves inside the package too.

A command's CONFIG or SPEC argument (`experiment_file`, `sweep_file`) is a path when a file of that name exists
or it ends in ``.yaml``/``.yml``; otherwise a built-in name, where one matches. A bare name (no ``/``) that names
neither is a `ConfigError` listing the close built-in names.
"""

from __future__ import annotations

import difflib
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

from envs.gridmap import BUILTIN_MAPS, BUILTIN_VOXEL_MAPS, builtin_map_path
from harness.config.errors import ConfigError

Kind = Literal["experiment", "sweep"]
#: The folder of each kind, in the repository and under ``harness/builtin/`` in a wheel.
FOLDERS: dict[Kind, str] = {"experiment": "experiments", "sweep": "sweeps"}
#: The suffixes that make an argument a path, never a name.
YAML_SUFFIXES = (".yaml", ".yml")
#: Longest description `listing` prints, in characters.
DESCRIPTION_WIDTH = 72

_HARNESS = Path(__file__).resolve().parents[1]


def data_root() -> Path:
    """The folder holding ``experiments/`` and ``sweeps/``: ``harness/builtin/`` in an installed wheel, else the
    source checkout's root (the folder above ``harness/``)."""
    installed = _HARNESS / "builtin"
    return installed if installed.is_dir() else _HARNESS.parent


@dataclass(frozen=True)
class Builtin:
    """One shipped file: its built-in ``name`` (``/``-separated, no suffix) and its ``path``."""

    name: str
    path: Path

    @property
    def description(self) -> str:
        """The first sentence of the file's leading comment, at most `DESCRIPTION_WIDTH` characters."""
        return first_sentence(self.path.read_text(encoding="utf-8"), "#")


def builtin_files(kind: Kind) -> list[Builtin]:
    """Every shipped file of ``kind``, sorted by name (a name without ``/`` before the folders')."""
    folder = data_root() / FOLDERS[kind]
    found = [Builtin(path.relative_to(folder).with_suffix("").as_posix(), path)
             for path in folder.rglob("*.yaml") if path.is_file()] if folder.is_dir() else []
    return sorted(found, key=lambda b: ("/" in b.name, b.name))


def builtin_path(kind: Kind, name: str) -> Path | None:
    """The file of the built-in ``name`` of ``kind``, or None when none is shipped."""
    if not name or name.endswith(YAML_SUFFIXES) or ".." in name.split("/") or name.startswith("/"):
        return None
    path = data_root() / FOLDERS[kind] / f"{name}.yaml"
    return path if _is_file(path) else None


def resolve_argument(argument: str | Path, kind: Kind) -> Path:
    """The file a command's CONFIG (``kind`` experiment) or SPEC (sweep) argument names.

    An existing file, or anything ending in ``.yaml``/``.yml``, is that path (a missing one is reported by the
    reader, as before); otherwise the built-in of that name, where one is shipped; a bare name (no ``/``) that is
    neither is a `ConfigError` with the close built-in names; any other argument is returned as a path.
    """
    path = Path(argument)
    text = str(argument)
    if _is_file(path) or text.endswith(YAML_SUFFIXES):
        return path
    found = builtin_path(kind, text)
    if found is not None:
        return found
    if "/" in text or "\\" in text:
        return path
    if kind == "experiment" and builtin_path("sweep", text) is not None:
        raise ConfigError(text, "", f"is a built-in sweep, not an experiment config (harness sweep {text} runs it).")
    if kind == "sweep" and builtin_path("experiment", text) is not None:
        raise ConfigError(text, "", f"is a built-in experiment config, not a sweep spec (harness train {text} runs "
                          "it).")
    names = [b.name for b in builtin_files(kind)]
    raise ConfigError(text, "", f"is neither a file nor the name of a built-in {kind} (harness list prints "
                      f"them){_did_you_mean(text, names)}")


def _is_file(path: Path) -> bool:
    """``path.is_file()``, False where the system refuses the name (too long): the reader then says why."""
    try:
        return path.is_file()
    except OSError:
        return False


def experiment_file(argument: str | Path) -> Path:
    """`resolve_argument` for an experiment config (``harness train``, ``check``, `load_config`)."""
    return resolve_argument(argument, "experiment")


def sweep_file(argument: str | Path) -> Path:
    """`resolve_argument` for a sweep spec (``harness sweep``, ``tune``, `load_sweep`)."""
    return resolve_argument(argument, "sweep")


def _did_you_mean(name: str, names: list[str]) -> str:
    """``; did you mean A or B?`` for difflib's close matches of ``name`` (at most three), else ``.``."""
    matches = difflib.get_close_matches(name, names, n=3, cutoff=0.6)
    return f"; did you mean {' or '.join(matches)}?" if matches else "."


def first_sentence(text: str, comment: str) -> str:
    """The first sentence of ``text``'s leading block of ``comment`` lines, shortened to `DESCRIPTION_WIDTH`
    characters (a file without one: ``""``)."""
    lines = []
    for line in text.splitlines():
        if not line.startswith(comment):
            break
        lines.append(line[len(comment):].strip())
    # a sentence ends at a full stop before a capital, so that "Eq. 1" and "Fig. 5" do not end one
    sentence = re.split(r"(?<=[.!?])\s+(?=[A-Z])", " ".join(lines), maxsplit=1)[0].strip()
    if len(sentence) <= DESCRIPTION_WIDTH:
        return sentence
    return sentence[:DESCRIPTION_WIDTH - 3].rsplit(" ", 1)[0] + " ..."


#: What `listing` may print, in its order: each section's title and how its names are used.
SECTIONS = {
    "experiments": "harness train NAME, harness check NAME",
    "sweeps": "harness sweep NAME; a spec with ranges: harness tune NAME",
    "maps": "env.kwargs.map: NAME",
}


def listing(section: str | None = None) -> str:
    """``harness list``: the built-in experiments, sweeps and maps (or one ``section`` of them), a line each
    (name and description), under a title naming their folder and how a command takes them."""
    out: list[str] = []
    for title, usage in SECTIONS.items():
        if section not in (None, title):
            continue
        if title == "maps":
            rows = [(name, first_sentence(builtin_map_path(name).read_text(encoding="utf-8"), ";"))
                    for name in (*BUILTIN_MAPS, *BUILTIN_VOXEL_MAPS)]
            folder = builtin_map_path(BUILTIN_MAPS[0]).parent
        else:
            kind: Kind = "experiment" if title == "experiments" else "sweep"
            rows = [(b.name, b.description) for b in builtin_files(kind)]
            folder = data_root() / FOLDERS[kind]
        width = max((len(name) for name, _ in rows), default=0)
        out.append(f"{title} in {folder} ({usage}):")
        out.extend(f"  {name:<{width}}  {about}".rstrip() for name, about in rows)
        out.append("")
    return "\n".join(out)
