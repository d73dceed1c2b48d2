"""The output folder of ``harness sweep`` and ``harness tune``: written into only when it is new, empty or the folder of
the same sweep (`check_out_folder`), its files written whole or not at all (`write_file`; a full disk is
`DiskFullError`)."""

from __future__ import annotations

import json
from pathlib import Path

from harness.config.errors import ConfigError
from harness.core.files import atomic_write
from harness.sweep.storage import DiskFullError, is_disk_full


def write_file(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` whole or not at all (through a temporary file and a rename); a full disk is
    `DiskFullError`."""
    try:
        atomic_write(path, text, tmp=path.with_name(f".{path.name}.tmp"))
    except OSError as exc:
        if is_disk_full(exc):
            raise DiskFullError(str(path), "no space left on the device; free some space") from None
        raise


def check_out_folder(folder: Path, marker: str, name: str, *, legacy: tuple[str, ...] = ()) -> None:
    """Refuse an output folder that is neither new, nor empty, nor this same sweep's or search's: a folder whose
    ``marker`` file (JSON) names ``name``. A folder without the marker but holding one of ``legacy`` (files that
    an older version wrote before it had markers) counts as the same. Anything else, a user's folder or one
    holding another spec's results, is a `ConfigError` before anything is written into it."""
    if not folder.exists():
        return
    if not folder.is_dir():
        raise ConfigError("--out", "", f"{folder} exists and is not a folder.")
    if not any(folder.iterdir()):
        return
    path = folder / marker
    if not path.exists():
        if any((folder / old).exists() for old in legacy):
            return
        raise ConfigError("--out", "", f"{folder} is not empty and holds no {marker}: choose a new or empty folder "
                          "(nothing was written into it).")
    try:
        held = json.loads(path.read_text(encoding="utf-8")).get("name")
    except (OSError, ValueError, AttributeError):
        raise ConfigError(str(path), "", "cannot be read as the JSON this harness writes; choose another "
                          "--out.") from None
    if held != name:
        raise ConfigError("--out", "", f"{folder} holds the results of {held!r} ({marker}), not of {name!r}: "
                          "choose another folder.")
