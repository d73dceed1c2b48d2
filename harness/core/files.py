"""Whole-file writes: a file is written to a temporary name beside it and renamed over the target, so a reader
(or a crash, or a full disk) never leaves half a file; the earlier file, or none, stays instead."""

from __future__ import annotations

import os
from pathlib import Path


def atomic_write_bytes(path: Path, data: bytes, tmp: Path | None = None) -> None:
    """Write ``data`` to ``path`` through ``tmp`` (default ``path.tmp``), then rename it over ``path``; on any
    failure the temporary file is removed and the error raised."""
    tmp = path.with_name(path.name + ".tmp") if tmp is None else tmp
    try:
        tmp.write_bytes(data)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def atomic_write(path: Path, text: str, tmp: Path | None = None) -> None:
    """`atomic_write_bytes` for text, encoded as UTF-8."""
    atomic_write_bytes(path, text.encode("utf-8"), tmp)
