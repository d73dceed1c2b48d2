"""Progress bars: on a terminal, never in CI or in a log file."""

from __future__ import annotations

import os
import sys
from typing import Any


def progress_bar(enabled: bool | None, **tqdm_kwargs: Any) -> Any:
    """A tqdm bar on stderr, or None. ``enabled=None`` means: when stderr is a terminal and ``CI`` is unset."""
    if enabled is None:
        enabled = sys.stderr.isatty() and not os.environ.get("CI")
    if not enabled:
        return None
    from tqdm import tqdm

    return tqdm(**tqdm_kwargs)
