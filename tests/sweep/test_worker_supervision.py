"""How the parent of ``harness sweep`` and ``harness tune`` watches its workers (`harness.sweep.workers.Workers`):
a worker that has finished and is exiting is not taken for a frozen one, a grace has a floor of three beats, and
a worker that its parent stopped records the signal that stopped the parent."""

from __future__ import annotations

import signal
import threading
import time
from collections.abc import Callable
from pathlib import Path

import pytest

from harness.config.errors import ConfigError
from harness.sweep.storage import Timing
from harness.sweep.workers import (
    BEAT_SECONDS,
    FROZEN_FLOOR_SECONDS,
    Interrupted,
    Worker,
    Workers,
    stop_signals,
    stop_signum,
)


class _BeatsStopped:
    """The clock of `harness.sweep.workers` in a worker whose exit has begun: it still tells the time, but the
    beat thread's next sleep never returns (the interpreter's exit ends that thread)."""

    monotonic = staticmethod(time.monotonic)

    @staticmethod
    def sleep(_: float) -> None:
        threading.Event().wait()


def finish_then_linger(seconds: float) -> None:
    """A worker's body that is done at once and then takes ``seconds`` to exit, beating no more, as a worker's
    clean-up (torch, the storage's connections) takes its time after its work."""
    import multiprocessing.util

    import harness.sweep.workers

    harness.sweep.workers.time = _BeatsStopped  # type: ignore[assignment]
    multiprocessing.util.Finalize(None, time.sleep, args=(seconds,), exitpriority=0)  # run as the process exits


def wait_for_stop(path: str) -> None:
    """A worker's body that works until it is stopped, then writes the signal it records (`stop_signum`)."""
    with stop_signals():  # as `worker_process` installs them, without its torch
        try:
            Path(path + ".ready").write_text("ready")
            while True:
                time.sleep(0.05)
        except Interrupted:
            Path(path).write_text(signal.Signals(stop_signum()).name)


def supervise(pool: Workers, grace: float, timeout: float = 60) -> list[Worker]:
    """Watch the pool as ``harness sweep`` does until every worker ended; returns the workers killed as frozen."""
    killed: list[Worker] = []
    deadline = time.monotonic() + timeout
    while pool.running and time.monotonic() < deadline:
        killed += pool.kill_frozen(grace, "test worker")
        pool.wait(0.1)
    assert not pool.running, "the worker never ended"
    return killed


def test_a_worker_that_finished_is_not_killed_as_frozen_while_it_exits(capsys: pytest.CaptureFixture[str]) -> None:
    """With a 1 s grace a worker whose work was done but whose exit took 2.5 s (its beats stop when the
    interpreter's exit begins) was killed with "made no progress (stopped?)", and a new worker started."""
    pool = Workers()
    worker = pool.start(finish_then_linger, 2.5)
    killed = supervise(pool, grace=1)
    assert killed == []
    assert "made no progress" not in capsys.readouterr().err
    assert worker.process.exitcode == 0
    assert worker.finished.value > 0
    assert time.monotonic() - worker.finished.value > 2.5  # it did linger after it said it finished
    assert worker.finished.value - worker.beat.value < 1.5  # beating no more


def _fake(beat_age: float | None, finished_age: float | None = None) -> Worker:
    import multiprocessing

    now = time.monotonic()
    beat = multiprocessing.Value("d", now - beat_age if beat_age is not None else 0.0, lock=False)
    finished = multiprocessing.Value("d", now - finished_age if finished_age is not None else 0.0, lock=False)
    return Worker(process=None, start=None, beat=beat, started=now - 1000, finished=finished)  # type: ignore[arg-type]


@pytest.mark.parametrize(("worker", "grace", "frozen"), [
    (lambda: _fake(beat_age=2.0), 1, False),  # under the floor of three beats: one late beat
    (lambda: _fake(beat_age=FROZEN_FLOOR_SECONDS + 0.5), 1, True),
    (lambda: _fake(beat_age=5.0), 4, True),  # a grace above the floor is the grace
    (lambda: _fake(beat_age=30.0, finished_age=30.0), 4, False),  # finished: exiting, not frozen
    (lambda: _fake(beat_age=100.0, finished_age=100.0), 4, True),  # ... for EXIT_SECONDS
], ids=["late-beat-under-the-floor", "silent-past-the-floor", "silent-past-the-grace", "exiting",
        "exiting-for-too-long"])
def test_a_worker_counts_as_frozen_after_the_grace_and_never_under_three_beats(
        worker: Callable[[], Worker], grace: float, frozen: bool) -> None:
    assert FROZEN_FLOOR_SECONDS == 3 * BEAT_SECONDS
    pool = Workers()
    fake = worker()
    pool.running[0] = fake
    assert pool.frozen(grace) == ([fake] if frozen else [])


@pytest.mark.parametrize(("heartbeat", "grace", "refused"), [("1", "2", True), ("1", "3", False),
                                                             ("10", "29", True), ("10", "60", False)])
def test_a_grace_shorter_than_three_heartbeats_is_refused(monkeypatch: pytest.MonkeyPatch, heartbeat: str,
                                                          grace: str, refused: bool) -> None:
    monkeypatch.setenv("GRIDNAV_HEARTBEAT_SECONDS", heartbeat)
    monkeypatch.setenv("GRIDNAV_HEARTBEAT_GRACE_SECONDS", grace)
    if not refused:
        assert Timing.from_env().grace_seconds == int(grace)
        return
    with pytest.raises(ConfigError) as error:
        Timing.from_env()
    assert error.value.line() == (
        f"error: GRIDNAV_HEARTBEAT_SECONDS: must be at most GRIDNAV_HEARTBEAT_GRACE_SECONDS / 3 ({heartbeat} s "
        f"against {grace} s, whole seconds): with fewer than 3 heartbeats in its grace, one late beat of a healthy "
        "trial would have it failed.")


def test_a_worker_stopped_by_its_parent_records_the_signal_that_stopped_the_parent(tmp_path: Path) -> None:
    """A SIGINT sent to the sweep process alone (twice, as an impatient user does) stops its workers with SIGTERM;
    their trials said "stopped by SIGTERM"."""
    import os

    path = str(tmp_path / "recorded")
    pool = Workers()
    pool.start(wait_for_stop, path)
    deadline = time.monotonic() + 60
    while not Path(path + ".ready").exists():
        assert time.monotonic() < deadline, "the worker never started"
        time.sleep(0.05)
    with stop_signals():
        try:
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(5)
        except Interrupted as stopped:
            assert stopped.signum == signal.SIGINT
            os.kill(os.getpid(), signal.SIGINT)  # the second is ignored
            time.sleep(0.1)
            pool.stop()
    assert Path(path).read_text() == "SIGINT"
