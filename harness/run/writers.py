"""The outputs of a run, one writer each: ``episodes.csv``, ``summary.json``, TensorBoard events, and progress
(a bar on a terminal, a log line every N episodes elsewhere). Each is an `harness.core.recorder.EpisodeWriter`."""

from __future__ import annotations

import csv
import io
import json
import math
import time
from collections import deque
from collections.abc import Iterable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any, TextIO

from tensorboard.compat.proto.summary_pb2 import Summary

from harness.core.files import atomic_write
from harness.core.recorder import EPISODE_COLUMNS, Row

#: TensorBoard tag of each per-episode scalar (step: the episode number), and its ``episodes.csv`` column.
TB_SCALARS = (("episode/length", "steps"), ("episode/reward", "reward"), ("episode/success", "success"),
              ("episode/turns", "turns"), ("episode/epsilon", "epsilon"), ("greedy/success", "greedy_success"),
              ("greedy/length", "greedy_steps"), ("greedy/turns", "greedy_turns"))

#: Episodes over which the ``rollout/*`` means are taken: SB3's ``stats_window_size`` default.
SB3_WINDOW = 100

#: Events are handed to the event file writer in batches of this many episodes, or at least this often (seconds):
#: its background thread, woken for every event, cost 8% of training on M2's ten-step episodes.
TB_BATCH_EPISODES = 50
TB_FLUSH_SECONDS = 5.0

#: Tags written only where their value is finite: a learner that does not explore by epsilon (PPO, A2C, ARS)
#: records a NaN epsilon, and TensorBoard would draw an all-NaN series of it.
TB_FINITE_ONLY = frozenset({"episode/epsilon", "rollout/exploration_rate"})

#: A hyper-parameter value as TensorBoard's HPARAMS tab takes it.
HParam = float | int | str


class _WrittenAtEnd:
    """A run file written whole when the run ends (`close`), from the rows and summary it is handed then: it
    keeps nothing per episode, so resuming, recording an episode and flushing do nothing."""

    def __init__(self, path: Path) -> None:
        self.path = path

    def resume(self, rows: Sequence[Row]) -> None:
        pass

    def episode(self, row: Row, stats: dict[str, float]) -> None:
        pass

    def flush(self) -> None:
        pass


class EpisodesCsv(_WrittenAtEnd):
    """``episodes.csv``: one row per training episode, columns `harness.core.recorder.EPISODE_COLUMNS`, written at
    the end of the run."""

    def close(self, rows: Sequence[Row], summary: dict[str, Any]) -> None:
        buffer = io.StringIO()
        writer = csv.DictWriter(buffer, fieldnames=EPISODE_COLUMNS, lineterminator="\n")
        writer.writeheader()
        writer.writerows(rows)
        atomic_write(self.path, buffer.getvalue())


class SummaryJson(_WrittenAtEnd):
    """``summary.json``: the run's summary (`harness.core.recorder.run_summary`), written last."""

    def close(self, rows: Sequence[Row], summary: dict[str, Any]) -> None:
        atomic_write(self.path, json.dumps(summary, indent=2) + "\n")


def hparam_value(value: Any) -> HParam:
    """A config value as the HPARAMS tab shows it: numbers as numbers, None as NaN (an optional number such as
    ``dqn.max_grad_norm`` keeps one type across the runs of a sweep); booleans and lists as their YAML
    spelling (``true``, ``[128, 128]``)."""
    if value is None:
        return float("nan")
    if isinstance(value, bool | list | dict):
        return json.dumps(value)
    return value


def _scalars(values: Iterable[tuple[str, Any]]) -> list[Summary.Value]:
    """TensorBoard values of ``(tag, value)`` pairs, as floats; a tag of `TB_FINITE_ONLY` is left out where its
    value is not finite."""
    out = []
    for tag, value in values:
        number = float(value)
        if tag in TB_FINITE_ONLY and not math.isfinite(number):
            continue
        out.append(Summary.Value(tag=tag, simple_value=number))
    return out


def _mean(values: deque[float]) -> float:
    return sum(values) / len(values)  # a fifth of numpy.mean's time on 100 values


def greedy_episode_length(row: Row, time_limit: int | None, collision_ends: bool) -> float:
    """How long an evaluation episode of the row's greedy policy lasts in the environment, as rl-zoo's
    ``EvalCallback`` measures it (``eval/mean_ep_length``): the greedy path's steps when it reaches the goal or
    ends in a collision that ends the episode (``on_collision: terminate``); otherwise the episode's time limit,
    since a deterministic policy that loops (or bumps into an obstacle and stays) on a static map repeats until
    it. Without a time limit, the path's steps."""
    ends = row["greedy_outcome"] == "goal" or (row["greedy_outcome"] == "collision" and collision_ends)
    if ends or time_limit is None:
        return float(max(row["greedy_steps"], 0))
    return float(time_limit)


class TensorBoardEvents:
    """TensorBoard event files in ``log_dir``; every event carries the wall time of the episode it describes.

    - per-episode series (step: the episode number): `TB_SCALARS` (``episode/epsilon`` and
      ``rollout/exploration_rate`` only for a learner that explores by epsilon, `TB_FINITE_ONLY`);
    - SB3's and rl-zoo's series (step: environment timesteps), so a zoo run overlays: ``rollout/ep_len_mean``,
      ``rollout/ep_rew_mean``, ``rollout/success_rate`` (means over the last `SB3_WINDOW` episodes, as SB3
      takes them), ``rollout/exploration_rate`` (the episode's epsilon), ``time/fps`` (environment steps a
      second since this process started training, SB3's definition) and ``time/episodes``, the learner's
      ``train/loss`` and ``train/learning_rate``, and the zoo's ``EvalCallback`` series from the greedy
      evaluation after each episode: ``eval/success_rate`` (1 when the greedy path reaches the goal) and
      ``eval/mean_ep_length`` (`greedy_episode_length`); with ``eval_callback:`` the ``eval/*`` series are
      instead SB3's ``EvalCallback``'s own (`evaluation`, `harness.learners.periodic_eval`);
    - at the end, the HPARAMS tab: ``hparams`` and the run's headline metrics (``hparam/*``).

    A continued run (`resume`) keeps the events of the episodes up to its checkpoint from the event files
    already in ``log_dir`` and drops the rest, so its curves run on without a repeat (the periodic evaluation
    hands its evaluations up to the checkpoint over again when it is restored).

    Args:
        log_dir: folder of the event file (TensorBoard names the run by it).
        hparams: hyper-parameters by dotted config key (`hparam_value` makes each showable).
        time_limit: the episode time limit in steps, for ``eval/mean_ep_length``.
        collision_ends: a collision ends the episode (``on_collision: terminate``).
        greedy_eval: write the ``eval/*`` series of the greedy rollout after each episode; False where the
            run's periodic evaluation writes its own (`evaluation`).
    """

    def __init__(self, log_dir: Path, hparams: Mapping[str, Any], time_limit: int | None = None,
                 collision_ends: bool = True, greedy_eval: bool = True) -> None:
        from torch.utils.tensorboard import SummaryWriter

        self.log_dir = Path(log_dir)
        # A queue that holds a whole batch: with SummaryWriter's default of 10, handing over a batch waited on the
        # writer thread at every tenth event (0.6 ms an episode).
        self.writer = SummaryWriter(log_dir=str(log_dir), max_queue=2 * TB_BATCH_EPISODES + 8,
                                    flush_secs=int(TB_FLUSH_SECONDS))
        self.hparams = {key: hparam_value(value) for key, value in hparams.items()}
        self.time_limit, self.collision_ends, self.greedy_eval = time_limit, collision_ends, greedy_eval
        self._lengths: deque[float] = deque(maxlen=SB3_WINDOW)
        self._rewards: deque[float] = deque(maxlen=SB3_WINDOW)
        self._successes: deque[float] = deque(maxlen=SB3_WINDOW)
        self._pending: list[tuple[Summary, int, float]] = []
        self._flushed = self._started = time.monotonic()
        self._timesteps_at_start = 0

    def resume(self, rows: Sequence[Row]) -> None:
        """Continue after ``rows`` (a checkpoint's): the means take them in, and the events of their episodes are
        copied from the earlier event files of ``log_dir`` into this writer's file, the earlier files removed."""
        for row in rows[-SB3_WINDOW:]:
            self._lengths.append(row["steps"])
            self._rewards.append(row["reward"])
            self._successes.append(float(row["success"]))
        self._timesteps_at_start = int(rows[-1]["timesteps"]) if rows else 0
        own = Path(self.writer.file_writer.event_writer._file_name).name
        earlier = sorted(p for p in self.log_dir.glob("events.out.tfevents.*") if p.name != own)
        for event in kept_events(earlier, len(rows)):
            self.writer.file_writer.add_event(event, walltime=event.wall_time)
        self.writer.flush()  # the copy is whole on disk before the originals go
        for path in earlier:
            path.unlink()

    def episode(self, row: Row, stats: dict[str, float]) -> None:
        wall_time = time.time()
        self._lengths.append(row["steps"])
        self._rewards.append(row["reward"])
        self._successes.append(float(row["success"]))
        per_episode = _scalars((tag, row[key]) for tag, key in TB_SCALARS)
        elapsed = max(time.monotonic() - self._started, 1e-9)
        sb3 = {"rollout/ep_len_mean": _mean(self._lengths), "rollout/ep_rew_mean": _mean(self._rewards),
               "rollout/success_rate": _mean(self._successes), "rollout/exploration_rate": row["epsilon"],
               "time/fps": int((row["timesteps"] - self._timesteps_at_start) / elapsed),
               "time/episodes": row["episode"], **stats}
        if self.greedy_eval:
            sb3["eval/success_rate"] = float(row["greedy_success"])
            sb3["eval/mean_ep_length"] = greedy_episode_length(row, self.time_limit, self.collision_ends)
        by_timesteps = _scalars(sb3.items())
        self._pending.append((Summary(value=per_episode), row["episode"], wall_time))
        self._pending.append((Summary(value=by_timesteps), row["timesteps"], wall_time))
        if len(self._pending) >= 2 * TB_BATCH_EPISODES or time.monotonic() - self._flushed >= TB_FLUSH_SECONDS:
            self._hand_over()

    def evaluation(self, timesteps: int, values: dict[str, float], wall_time: float) -> None:
        """A periodic evaluation after ``timesteps`` environment steps (`harness.learners.periodic_eval`): its
        ``eval/*`` values at that step, with its wall time."""
        self._pending.append((Summary(value=_scalars(values.items())), timesteps, wall_time))

    def _hand_over(self) -> None:
        """Hand the buffered events, each with its own wall time, to the event file writer (its thread writes
        them to the file)."""
        for summary, step, wall_time in self._pending:
            self.writer.file_writer.add_summary(summary, step, wall_time)
        self._pending.clear()
        self._flushed = time.monotonic()

    def flush(self) -> None:
        """Write every event recorded so far to the event file, waiting for the writer's thread: called before
        each checkpoint, so that a run killed after it holds the events of every episode up to it, which a
        continue keeps (`resume`)."""
        self._hand_over()
        self.writer.flush()

    def close(self, rows: Sequence[Row], summary: dict[str, Any]) -> None:
        from torch.utils.tensorboard.summary import hparams

        self._hand_over()
        conv = summary["convergence_episode"]
        metrics = {"hparam/convergence_episode": float(conv) if conv else float("nan"),
                   "hparam/final_greedy_success": float(summary["final_greedy"]["success"]),
                   "hparam/max_steps": float(summary["max_steps"] or 0)}
        for event in hparams(self.hparams, metrics):
            self.writer.file_writer.add_summary(event)
        for tag, value in metrics.items():
            self.writer.add_scalar(tag, value, summary["episodes"])
        self.writer.close()


def kept_events(paths: Sequence[Path], episodes: int) -> Iterator[Any]:
    """The events of the first ``episodes`` episodes in the event files ``paths`` (read in order, as TensorBoard
    reads a folder): each episode wrote one per-episode summary (step: its number, `TB_SCALARS`) and one
    timestep-indexed summary (led by ``rollout/ep_len_mean``). A repeat (a copy that a killed continue left
    beside its original) and everything else (a stopped run's HPARAMS) are left out; a record cut short by a
    kill ends its file."""
    from tensorboard.backend.event_processing.event_file_loader import RawEventFileLoader
    from tensorboard.compat.proto.event_pb2 import Event

    per_episode = {tag for tag, _ in TB_SCALARS}
    seen: set[int] = set()
    by_timesteps = 0
    for path in paths:
        # Raw records, parsed as written: EventFileLoader would migrate them to TensorBoard's newer form.
        for record in RawEventFileLoader(str(path)).Load():
            event = Event.FromString(record)
            if not event.HasField("summary") or not event.summary.value:
                continue
            tag = event.summary.value[0].tag
            if tag in per_episode and event.step <= episodes and event.step not in seen:
                seen.add(event.step)
                yield event
            elif tag == "rollout/ep_len_mean" and by_timesteps < episodes:
                by_timesteps += 1
                yield event


class ProgressBar:
    """A tqdm bar's advance and postfix (epsilon, whether the greedy path reaches the goal)."""

    def __init__(self, bar: Any) -> None:
        self.bar = bar

    def resume(self, rows: Sequence[Row]) -> None:
        self.bar.update(len(rows))

    def episode(self, row: Row, stats: dict[str, float]) -> None:
        self.bar.update(1)
        self.bar.set_postfix(eps=f"{row['epsilon']:.3f}", greedy="ok" if row["greedy_success"] else "-")

    def flush(self) -> None:
        pass

    def close(self, rows: Sequence[Row], summary: dict[str, Any]) -> None:
        self.bar.close()


class LogLines:
    """One line every ``every`` episodes on ``stream``, for logs where a progress bar cannot draw (CI, nohup,
    a pipe): ``NAME seed S: episode E[/BUDGET] timesteps T epsilon X success_rate(100) R greedy OUTCOME[ (N
    steps)] W s``."""

    def __init__(self, name: str, seed: int, every: int, stream: TextIO, budget: int | None = None) -> None:
        if every < 1:
            raise ValueError("every must be >= 1")
        self.prefix = f"{name} seed {seed}"
        self.every = every
        self.stream = stream
        self.budget = budget
        self._successes: deque[float] = deque(maxlen=SB3_WINDOW)

    def resume(self, rows: Sequence[Row]) -> None:
        self._successes.extend(float(row["success"]) for row in rows[-SB3_WINDOW:])

    def episode(self, row: Row, stats: dict[str, float]) -> None:
        self._successes.append(float(row["success"]))
        if row["episode"] % self.every:
            return
        of = f"/{self.budget}" if self.budget else ""
        greedy = row["greedy_outcome"] + (f" ({row['greedy_steps']} steps)" if row["greedy_success"] else "")
        print(f"{self.prefix}: episode {row['episode']}{of} timesteps {row['timesteps']} "
              f"epsilon {row['epsilon']:.3f} success_rate({SB3_WINDOW}) {_mean(self._successes):.2f} "
              f"greedy {greedy} {row['wall_seconds']:.1f} s", file=self.stream, flush=True)

    def flush(self) -> None:
        pass

    def close(self, rows: Sequence[Row], summary: dict[str, Any]) -> None:
        pass
