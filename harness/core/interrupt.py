"""Ctrl-C during training: a request to stop at the end of the current environment step.

Python's default SIGINT handler raises KeyboardInterrupt wherever the main thread is, often inside the
optimiser, and the run's files are never written. While `stop_on_sigint` is active, the first SIGINT only sets a
flag that the training loops read after every step (`stop_requested`); the run then ends like a finished one and
writes its folder. A second SIGINT raises KeyboardInterrupt at once, for a user who will not wait.
"""

from __future__ import annotations

import signal
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from types import FrameType

_requested = False


def stop_requested() -> bool:
    """True once a SIGINT has asked the current training run to stop."""
    return _requested


def _on_sigint(signum: int, frame: FrameType | None) -> None:
    global _requested
    if _requested:  # the second Ctrl-C: stop now
        signal.signal(signal.SIGINT, signal.default_int_handler)
        raise KeyboardInterrupt
    _requested = True


@contextmanager
def stop_on_sigint() -> Iterator[None]:
    """Within the block, SIGINT sets `stop_requested` instead of raising.

    Only Python's default handler is replaced: a process that ignores SIGINT, or that installed a handler of its
    own (a sweep worker, which fails its trial and exits on SIGINT or SIGTERM, `harness.sweep.launch`), keeps it, and
    so does any thread but the main one (only it handles signals); then `stop_requested` stays False.
    """
    global _requested
    _requested = False
    if (threading.current_thread() is not threading.main_thread()
            or signal.getsignal(signal.SIGINT) is not signal.default_int_handler):
        yield
        return
    previous = signal.signal(signal.SIGINT, _on_sigint)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)
