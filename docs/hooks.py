"""The documentation site's mkdocs hooks (``hooks:`` in mkdocs.yml).

- `on_files` adds two kinds of pages that are not files under docs/:
  - ``reference/config.md``, the config reference generated from the schema: every key of
    `harness.config.schema.ExperimentConfig` and of `harness.sweep.spec.SweepSpec` with its type, default, bounds and
    description, so the documentation cannot drift from the code;
  - the repository's committed measurements (``results/*.md`` and their figures, ``BENCHMARKS.md`` and
    ``bench/growth.png``), under ``repo/`` at their repository paths, so that the links between them hold as
    they are and "What we measured" links to them.
- `on_page_markdown` turns a link of a brought-in file to a repository path that is not in the site (an
  experiment config, a test) into its text, so that ``mkdocs build --strict`` passes without weakening its link
  checks for the pages under docs/.
"""

from __future__ import annotations

import inspect
import json
import posixpath
import re
import types
import typing
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import annotated_types
from pydantic import BaseModel
from pydantic.fields import FieldInfo
from pydantic_core import PydanticUndefined

#: The repository's root (this file is docs/hooks.py).
REPO = Path(__file__).resolve().parents[1]

#: The generated config reference, as a page of the site.
REFERENCE_PAGE = "reference/config.md"

#: The site folder that holds the repository's own files, at their repository paths.
REPO_PREFIX = "repo/"

#: The repository's committed measurements brought into the site (globs relative to the repository root).
BROUGHT_IN = ("results/*.md", "results/*.png", "results/*.gif", "results/figures/*", "BENCHMARKS.md",
              "bench/*.png")


# --- the config reference ----------------------------------------------------------------------------------


@dataclass(frozen=True)
class KeyDoc:
    """One documented key: its dotted name, type, default, bounds and description (empty when it has none).

    A key under a mapping of user-chosen names reads ``<name>`` (``params.<key>.low``); one of a list's items
    reads ``[]`` (``paper[].max_steps``). ``section`` is true for a key that holds a section of further keys."""

    key: str
    type: str
    default: str
    bounds: str
    description: str
    section: bool = False


_BOUNDS = ((annotated_types.Ge, "ge", ">="), (annotated_types.Gt, "gt", ">"), (annotated_types.Le, "le", "<="),
           (annotated_types.Lt, "lt", "<"), (annotated_types.MinLen, "min_length", "length >="),
           (annotated_types.MaxLen, "max_length", "length <="))


def _type_name(annotation: Any) -> str:
    """A reader's name of an annotation: ``int | null``, ``list[int]``, ``'step' | 'episode'``."""
    origin = typing.get_origin(annotation)
    if origin is typing.Annotated:
        return _type_name(typing.get_args(annotation)[0])
    if origin is typing.Literal:
        return " | ".join(repr(a) for a in typing.get_args(annotation))
    if origin in (typing.Union, types.UnionType):
        return " | ".join(_type_name(a) for a in typing.get_args(annotation))
    if origin is not None:
        args = ", ".join(_type_name(a) for a in typing.get_args(annotation))
        return f"{getattr(origin, '__name__', str(origin))}[{args}]"
    if annotation is type(None):
        return "null"
    if annotation is typing.Any:
        return "any"
    return getattr(annotation, "__name__", str(annotation))


def _choices(item: Any) -> list[str] | None:
    """The names a registry validator accepts (`harness.config.schema._registered`'s ``names``), or None."""
    func = getattr(item, "func", None)
    if func is None or not inspect.isfunction(func):
        return None
    names = inspect.getclosurevars(func).nonlocals.get("names")
    return sorted(names) if names is not None and not isinstance(names, str) else None


def _bounds(field: FieldInfo) -> str:
    """The field's bounds as a reader writes them: ``>= 0, <= 1``, ``one of 'elu', 'relu'``, ``matches RE``."""
    found = []
    for item in field.metadata:
        for kind, attribute, sign in _BOUNDS:
            if isinstance(item, kind):
                found.append(f"{sign} {getattr(item, attribute)}")
        pattern = getattr(item, "pattern", None)
        if isinstance(pattern, str):
            found.append(f"matches `{pattern}`")
        choices = _choices(item)
        if choices:
            found.append("one of " + ", ".join(repr(c) for c in choices))
    return ", ".join(found)


def _value_text(value: Any) -> str:
    """A default as YAML reads it (JSON's spelling: ``null``, ``true``, ``"mse"``, ``[128, 128]``)."""
    try:
        return json.dumps(value)
    except TypeError:
        return repr(value)


def _default(field: FieldInfo) -> str:
    if field.default_factory is not None:
        value = field.default_factory()
        return "" if isinstance(value, BaseModel) else _value_text(value)
    return "required" if field.default is PydanticUndefined else _value_text(field.default)


def _model_of(annotation: Any) -> type[BaseModel] | None:
    """The model class a field holds (``X`` or ``X | None``), or None for a plain value."""
    for candidate in (annotation, *typing.get_args(annotation)):
        if isinstance(candidate, type) and issubclass(candidate, BaseModel):
            return candidate
    return None


def _items_model(annotation: Any) -> tuple[str, type[BaseModel]] | None:
    """For a list or a mapping whose items may be a model (``list[Row | None]``, ``dict[str, list | Range]``,
    either ``| None``): the key suffix of an item (``[]`` or ``.<key>``) and that model."""
    for candidate in (annotation, *typing.get_args(annotation)):
        origin = typing.get_origin(candidate)
        if origin in (list, dict):
            inner = _model_of(typing.get_args(candidate)[-1])
            if inner is not None:
                return ("[]" if origin is list else ".<key>"), inner
    return None


def _doc(text: str | None) -> str:
    return " ".join((text or "").split())


def keys(model: type[BaseModel], prefix: str = "") -> Iterator[KeyDoc]:
    """Every key of ``model``, each section before its keys, in declaration order."""
    for name, field in model.model_fields.items():
        key = f"{prefix}{name}"
        description = _doc(field.description)
        inner = _model_of(field.annotation)
        items = _items_model(field.annotation)
        if inner is not None:
            default = "null" if field.default is None else ""
            yield KeyDoc(key, "section", default, "", description or _doc(inner.__doc__), section=True)
            yield from keys(inner, f"{key}.")
        else:
            yield KeyDoc(key, _type_name(field.annotation), _default(field), _bounds(field), description)
            if items is not None:
                suffix, item_model = items
                yield from keys(item_model, f"{key}{suffix}.")


def markdown_table(docs: list[KeyDoc]) -> str:
    """The keys as a Markdown table (key, type, default, bounds, description)."""

    def cell(text: str) -> str:
        return text.replace("|", "\\|")

    rows = ["| key | type | default | bounds | description |", "|---|---|---|---|---|"]
    rows += [f"| `{d.key}` | {cell(d.type)} | {cell(d.default)} | {cell(d.bounds)} | {cell(d.description)} |"
             for d in docs]
    return "\n".join(rows) + "\n"


def experiment_keys() -> list[KeyDoc]:
    """Every key of an experiment config."""
    from harness.config.schema import ExperimentConfig

    return list(keys(ExperimentConfig))


def sweep_keys() -> list[KeyDoc]:
    """Every key of a sweep spec."""
    from harness.sweep.spec import SweepSpec

    return list(keys(SweepSpec))


def reference_markdown() -> str:
    """The config reference page."""
    return "\n".join([
        "# Config reference",
        "",
        "Generated from the schema (`harness.config.schema.ExperimentConfig` and",
        "`harness.sweep.spec.SweepSpec`) each time the site is built, so it cannot drift from the code. Keys are",
        "written as `--set` and sweep specs write them",
        "(dotted); `<key>` stands for a name you choose, `[]` for each item of a list, and a section's default is its",
        "keys' defaults. The narrative is [The experiment config](../config.md) and [Sweeps](../sweeps.md).",
        "",
        "## Experiment config",
        "",
        markdown_table(experiment_keys()),
        "## Sweep spec",
        "",
        markdown_table(sweep_keys()),
    ])


# --- the repository's files in the site ---------------------------------------------------------------------


def repository_files(repo: Path = REPO) -> list[str]:
    """The repository paths (POSIX, relative to ``repo``) of the files `BROUGHT_IN` names, sorted."""
    return sorted({p.relative_to(repo).as_posix() for pattern in BROUGHT_IN for p in repo.glob(pattern)
                   if p.is_file()})


_LINK = re.compile(r"(!?)\[([^\]]*)\]\(([^)\s]+)\)")


def unlink_missing(markdown: str, page_uri: str, known: set[str]) -> str:
    """``markdown`` of the page at ``page_uri`` with each relative link whose target is not among ``known``
    (site paths) turned into its text, as code when it names a path (``[m1.yaml](../experiments/m1.yaml)`` ->
    `` `m1.yaml` ``). Links with a scheme, to an anchor of the page itself, and to known files stay."""

    def replace(match: re.Match[str]) -> str:
        bang, text, target = match.groups()
        path = target.split("#", 1)[0]
        if not path or re.match(r"^[a-z][a-z0-9+.-]*:", target) or target.startswith("/"):
            return match.group(0)
        resolved = posixpath.normpath(posixpath.join(posixpath.dirname(page_uri), path))
        if resolved in known:
            return match.group(0)
        if bang or text.startswith("`") or " " in text or not re.search(r"[./]", text):
            return text
        return f"`{text}`"

    return _LINK.sub(replace, markdown)


# --- the hooks ------------------------------------------------------------------------------------------------


def on_files(files: Any, config: Any) -> Any:
    """Add the generated reference and the repository's measurements to the site's files."""
    from mkdocs.structure.files import File

    files.append(File.generated(config, REFERENCE_PAGE, content=reference_markdown()))
    for path in repository_files():
        files.append(File.generated(config, REPO_PREFIX + path, abs_src_path=str(REPO / path)))
    return files


def on_page_markdown(markdown: str, page: Any, config: Any, files: Any) -> str:
    """In a brought-in file, unlink what the site does not hold (see `unlink_missing`)."""
    uri = page.file.src_uri
    if not uri.startswith(REPO_PREFIX):
        return markdown
    return unlink_missing(markdown, uri, {f.src_uri for f in files})
