"""Checkpoints (``checkpoint_every``, ``checkpoint_every_timesteps``) and continuing a run: a run killed by SIGKILL
after a checkpoint, then continued by ``harness train`` on its folder, writes the episodes.csv and model of a run
that never stopped (the paper's DQN, PPO, tabular Q-learning; with the periodic evaluation, its files too);
``harness train --from`` starts from a finished run's weights."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import torch
import yaml
from conftest import REPO, tiny_dqn

from harness.cli import main
from harness.config.loader import load_config, validate
from harness.core.checkpoint import read_checkpoint
from harness.run.run_folder import CHECKPOINT, read_episodes, read_summary
from harness.run.train import train

#: The paper's DQN, short episodes (30 steps at most), 80 of them, a checkpoint every 10.
DQN = {**tiny_dqn(80), "env": {"max_episode_steps": 30}, "checkpoint_every": 10}
#: PPO with short rollouts (16 steps, so that the checkpoints fall between updates often), 1000 steps.
PPO = {"name": "tiny-ppo", "algo": "ppo", "env": {"max_episode_steps": 30},
       "ppo": {"n_steps": 16, "batch_size": 16, "n_epochs": 2},
       "budget": {"episodes": None, "timesteps": 1000}, "checkpoint_every": 10}


def write(path: Path, data: dict) -> Path:
    path.write_text(yaml.safe_dump(data), encoding="utf-8")
    return path


def kill_after_checkpoint(config: Path, out: Path, after: int) -> subprocess.Popen:
    """Start ``harness train CONFIG --out OUT`` and SIGKILL it once its checkpoint holds ``after`` episodes or
    more (read as the harness reads it)."""
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    proc = subprocess.Popen([sys.executable, "-m", "harness", "train", str(config), "--out", str(out)], env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    saved = load_config(config).to_yaml()
    deadline = time.monotonic() + 120
    seen: tuple[int, int] | None = None  # (inode, mtime) of the last checkpoint file read
    while proc.poll() is None and time.monotonic() < deadline:
        try:
            stat = (out / CHECKPOINT).stat()
        except FileNotFoundError:
            time.sleep(0.002)
            continue
        if (stat.st_ino, stat.st_mtime_ns) != seen:
            seen = (stat.st_ino, stat.st_mtime_ns)
            if len(read_checkpoint(out / CHECKPOINT, saved).rows) >= after:
                proc.send_signal(signal.SIGKILL)
                break
        time.sleep(0.002)
    proc.wait(timeout=60)
    assert proc.returncode == -signal.SIGKILL, f"the run ended before it was killed: {proc.stderr.read()}"
    proc.stderr.close()
    return proc


def continue_run(config: Path, out: Path, capsys: pytest.CaptureFixture[str]) -> str:
    """Run ``harness train CONFIG --out OUT`` in process (the continue of a killed run); its stderr."""
    code = main(["train", str(config), "--out", str(out)])
    err = capsys.readouterr().err
    assert code == 0, err
    return err


def same_rows(a: pd.DataFrame, b: pd.DataFrame) -> None:
    pd.testing.assert_frame_equal(a.drop(columns="wall_seconds"), b.drop(columns="wall_seconds"))


def test_dqn_killed_and_continued_writes_the_episodes_of_a_run_that_never_stopped(tmp_path, capsys):
    from stable_baselines3 import DQN as SB3DQN

    config = write(tmp_path / "dqn.yaml", DQN)
    never = train(write(tmp_path / "plain.yaml", {**DQN, "checkpoint_every": None}), out=tmp_path / "never",
                  progress=False)
    out = tmp_path / "killed"
    kill_after_checkpoint(config, out, after=20)
    assert not (out / "summary.json").exists()
    kept = read_checkpoint(out / CHECKPOINT, validate(DQN, "x").to_yaml())
    # Killed at its second checkpoint, or a later one on a machine so busy that the poll missed it.
    assert len(kept.rows) % 10 == 0 and 20 <= len(kept.rows) < 80
    err = continue_run(config, out, capsys)
    assert f"continuing from its checkpoint after episode {len(kept.rows)}" in err
    same_rows(read_episodes(out), never.episodes)
    assert not (out / CHECKPOINT).exists()  # a run that ended keeps no checkpoint
    summary = read_summary(out)
    assert summary["continued_from"] == [len(kept.rows)]
    assert summary["episodes"] == 80 and summary["timesteps"] == never.summary["timesteps"]
    # The continued model, read by SB3's own load, is the never-stopped one to the last bit.
    continued, plain = SB3DQN.load(out / "model.zip"), SB3DQN.load(never.run_dir / "model.zip")
    for a, b in zip(continued.policy.parameters(), plain.policy.parameters(), strict=True):
        assert torch.equal(a, b)
    assert continued.num_timesteps == plain.num_timesteps


def test_ppo_killed_and_continued_writes_the_episodes_of_a_run_that_never_stopped(tmp_path, capsys):
    from stable_baselines3 import PPO as SB3PPO

    config = write(tmp_path / "ppo.yaml", PPO)
    never = train(write(tmp_path / "plain.yaml", {**PPO, "checkpoint_every": None}), out=tmp_path / "never",
                  progress=False)
    out = tmp_path / "killed"
    kill_after_checkpoint(config, out, after=10)
    continue_run(config, out, capsys)
    same_rows(read_episodes(out), never.episodes)
    continued, plain = SB3PPO.load(out / "model.zip"), SB3PPO.load(never.run_dir / "model.zip")
    for a, b in zip(continued.policy.parameters(), plain.policy.parameters(), strict=True):
        assert torch.equal(a, b)


def test_qlearning_continues_from_its_checkpoint(tmp_path, ctrl_c):
    # In process: a run stopped by SIGINT keeps its checkpoint; the same command continues it.
    from harness.run.train import TrainingInterrupted

    data = {"name": "tiny-q", "algo": "qlearning", "budget": {"episodes": 60}, "checkpoint_every": 7}
    config = write(tmp_path / "q.yaml", data)
    never = train(config, out=tmp_path / "never", progress=False)
    out = tmp_path / "stopped"

    def stop_at_25(row: dict) -> None:
        if row["episode"] == 25:
            os.kill(os.getpid(), signal.SIGINT)

    with pytest.raises(TrainingInterrupted):
        train(config, out=out, progress=False, on_episode=stop_at_25)
    assert read_summary(out)["interrupted"] is True
    assert len(read_checkpoint(out / CHECKPOINT, validate(data, "x").to_yaml()).rows) == 21
    train(config, out=out, progress=False)
    same_rows(read_episodes(out), never.episodes)
    np.testing.assert_array_equal(np.load(out / "qtable.npy"), np.load(never.run_dir / "qtable.npy"))


@pytest.mark.parametrize(("base", "every"), [(DQN, 40), (PPO, 64)])
def test_checkpoints_by_timesteps_with_periodic_evaluation_continue_as_if_never_stopped(tmp_path, capsys, base,
                                                                                        every):
    # A checkpoint every 40 steps (the DQN is between two updates after every step; PPO after every 16) and an
    # evaluation every 25: the continued run's episodes, evaluations.npz, best model and eval/* events are those of
    # a run that never stopped.
    from stable_baselines3 import DQN as SB3DQN
    from stable_baselines3 import PPO as SB3PPO
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    data = {**base, "checkpoint_every": None, "checkpoint_every_timesteps": every,
            "eval_callback": {"every_timesteps": 25, "n_eval_episodes": 2}}
    config = write(tmp_path / "dqn.yaml", data)
    never = train(write(tmp_path / "plain.yaml", {**data, "checkpoint_every_timesteps": None}),
                  out=tmp_path / "never", progress=False)
    out = tmp_path / "killed"
    kill_after_checkpoint(config, out, after=10)
    kept = read_checkpoint(out / CHECKPOINT, load_config(config).to_yaml())
    assert kept.timesteps % every == 0 and kept.timesteps >= every >= 1
    assert kept.timesteps >= kept.rows[-1]["timesteps"]
    continue_run(config, out, capsys)
    same_rows(read_episodes(out), never.episodes)
    mine, theirs = np.load(out / "evaluations.npz"), np.load(never.run_dir / "evaluations.npz")
    assert mine.files == theirs.files and len(theirs["timesteps"]) >= 4
    for name in theirs.files:
        np.testing.assert_array_equal(mine[name], theirs[name])
    cls = SB3DQN if base is DQN else SB3PPO
    best, plain = cls.load(out / "best_model.zip"), cls.load(never.run_dir / "best_model.zip")
    for a, b in zip(best.policy.parameters(), plain.policy.parameters(), strict=True):
        assert torch.equal(a, b)
    events = EventAccumulator(str(out / "tb"), size_guidance={"scalars": 0})
    events.Reload()
    assert [e.step for e in events.Scalars("eval/mean_reward")] == theirs["timesteps"].tolist()  # each once
    assert len(events.Scalars("greedy/success")) == len(never.episodes)


def test_checkpoint_every_episodes_or_timesteps_whichever_comes_first(tmp_path):
    from harness.core.recorder import EpisodeRecorder, FunctionLearner

    config = validate({**tiny_dqn(5), "checkpoint_every": 3, "checkpoint_every_timesteps": 100}, "x")
    learner = FunctionLearner(q_values=lambda: np.zeros((1, 4)), epsilon=lambda: 0.0)
    taken: list[int] = []
    recorder = EpisodeRecorder(config, None, learner, save_checkpoint=lambda r, state: taken.append(r.episodes))
    for episode, timesteps in enumerate([10, 20, 30, 140, 150, 160, 170], start=1):
        recorder.rows.append({"episode": episode, "timesteps": timesteps})
        if recorder.checkpoint_due(timesteps):
            recorder.checkpoint({}, timesteps)
    # after 3 episodes (30 steps), after 100 steps more (episode 4, 140 steps), after 3 episodes more (7)
    assert taken == [3, 4, 7]
    assert recorder.checkpointed_timesteps == 170


@pytest.mark.parametrize(("content", "problem"), [
    (b"not a checkpoint", "is not a checkpoint of this harness"),
    (b"", "is not a checkpoint of this harness"),
    (b"gridnav-harness checkpoint 2 sha256=12", "is damaged (its header line is not whole)"),
    (b"gridnav-harness checkpoint 2 sha256=" + b"0" * 64 + b"\nPK", "is damaged (its checksum does not match its "
                                                                    "content)"),
])
def test_a_damaged_checkpoint_is_one_error_line(tmp_path, capsys, content, problem):
    config = write(tmp_path / "dqn.yaml", DQN)
    out = tmp_path / "run"
    out.mkdir()
    (out / "config.yaml").write_text(validate(DQN, "x").to_yaml(), encoding="utf-8")
    (out / CHECKPOINT).write_bytes(content)
    assert main(["train", str(config), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"error: {out / CHECKPOINT}: {problem}; remove it (or pass --overwrite) to start the run again."]


def test_ars_refuses_checkpoint_every_with_one_line(tmp_path, capsys):
    data = {"name": "ars", "algo": "ars", "budget": {"episodes": None, "timesteps": 100}, "checkpoint_every": 5}
    assert main(["check", str(write(tmp_path / "ars.yaml", data))]) == 2
    assert capsys.readouterr().err.startswith(f"error: {tmp_path / 'ars.yaml'}: checkpoint_every: ars cannot be "
                                              "checkpointed")


# --- harness train --from ----------------------------------------------------------------------------------


def test_from_starts_a_new_run_from_a_finished_runs_weights(tmp_path):
    from stable_baselines3 import DQN as SB3DQN

    first = train(write(tmp_path / "a.yaml", tiny_dqn(30)), out=tmp_path / "a", progress=False)
    # No training at all (learning_starts above the budget): the new run's model is the first run's, as SB3
    # loads both, while its episodes count from 1.
    frozen = {**tiny_dqn(3), "dqn": {**tiny_dqn(3)["dqn"], "learning_starts": 10**6}}
    assert main(["train", str(write(tmp_path / "b.yaml", frozen)), "--out", str(tmp_path / "b"),
                 "--from", str(first.run_dir)]) == 0
    loaded, source = SB3DQN.load(tmp_path / "b" / "model.zip"), SB3DQN.load(first.run_dir / "model.zip")
    for a, b in zip(loaded.q_net.parameters(), source.q_net.parameters(), strict=True):
        assert torch.equal(a, b)
    assert read_episodes(tmp_path / "b")["episode"].tolist() == [1, 2, 3]
    assert read_summary(tmp_path / "b")["started_from"] == str(first.run_dir)
    # Without --from the same config trains its own freshly initialised network.
    fresh = train(tmp_path / "b.yaml", out=tmp_path / "c", progress=False)
    assert not torch.equal(next(SB3DQN.load(fresh.run_dir / "model.zip").q_net.parameters()),
                           next(source.q_net.parameters()))


@pytest.mark.parametrize(("change", "problem"), [
    ({"algo": "qlearning"}, "trained dqn, not qlearning: its weights do not fit this learner."),
    ({"policy": {"net_arch": [64]}}, "has the network [128, 128] relu, this config [64] relu: its weights do not "
                                     "fit."),
    ({"env": {"id": "GridNav-M2-v0"}}, "observed Box(-1.0, 1.0, (9, 9), float32), this config observes "
                                       "Box(-1.0, 1.0, (11, 11), float32): its weights do not fit."),
])
def test_from_refuses_a_run_of_another_learner_or_network_with_one_line(tmp_path, capsys, change, problem):
    first = train(write(tmp_path / "a.yaml", tiny_dqn(2)), out=tmp_path / "a", progress=False)
    other = write(tmp_path / "b.yaml", {**tiny_dqn(2), **change})
    assert main(["train", str(other), "--out", str(tmp_path / "b"), "--from", str(first.run_dir)]) == 2
    assert capsys.readouterr().err.strip().splitlines() == [f"error: --from: {first.run_dir}: {problem}"]
    assert not (tmp_path / "b").exists()  # nothing written


# --- TensorBoard after a continue ------------------------------------------------------------------------


def test_tensorboard_after_two_continues_holds_each_episode_once_as_a_run_that_never_stopped(tmp_path, ctrl_c):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    from harness.run.train import TrainingInterrupted

    config = write(tmp_path / "dqn.yaml", {**DQN, "budget": {"episodes": 50}})
    never = train(config, out=tmp_path / "never", progress=False)
    out = tmp_path / "stopped"
    for stop in (15, 36):  # SIGINT: each stop also wrote its HPARAMS, which a continue drops
        def stop_at(row: dict, stop: int = stop) -> None:
            if row["episode"] == stop:
                os.kill(os.getpid(), signal.SIGINT)

        with pytest.raises(TrainingInterrupted):
            train(config, out=out, progress=False, on_episode=stop_at)
    result = train(config, out=out, progress=False)
    assert result.summary["continued_from"] == [10, 30]
    assert len(list((out / "tb").iterdir())) == 1  # one event file: the earlier ones were copied into it
    events, plain = EventAccumulator(str(out / "tb")), EventAccumulator(str(never.run_dir / "tb"))
    events.Reload()
    plain.Reload()
    for tag in ("episode/length", "greedy/success", "rollout/ep_len_mean", "rollout/success_rate",
                "eval/success_rate", "eval/mean_ep_length", "time/episodes", "train/loss"):
        got, want = events.Scalars(tag), plain.Scalars(tag)
        assert [(s.step, s.value) for s in got] == [(s.step, s.value) for s in want], tag
    wall = [s.wall_time for s in events.Scalars("episode/length")]
    assert wall == sorted(wall)  # the copied events keep their own wall times, before the continue's
    assert [s.step for s in events.Scalars("hparam/convergence_episode")] == [50]  # only the last end's


def test_from_alone_trains_that_runs_config_again_and_a_bare_train_is_one_line(tmp_path, capsys):
    first = train(write(tmp_path / "a.yaml", tiny_dqn(2)), out=tmp_path / "a", progress=False)
    assert main(["train", "--from", str(first.run_dir), "--out", str(tmp_path / "b"),
                 "--set", "budget.episodes=3"]) == 0
    assert read_summary(tmp_path / "b")["episodes"] == 3
    assert main(["train", "--from", str(first.run_dir), "--out", str(first.run_dir)]) == 2
    assert capsys.readouterr().err.splitlines() == [
        f"error: --from: {first.run_dir}: is the run folder this run writes; choose another --out."]
    assert main(["train"]) == 2
    assert capsys.readouterr().err.splitlines() == [
        "error: harness train: give a CONFIG, or --from RUN_DIR to train that run's config again from its weights."]


def test_a_checkpoint_continues_in_a_process_where_rl_zoo_patched_the_time_limit(tmp_path, capsys):
    """Importing rl-baselines3-zoo replaces Gymnasium's ``TimeLimit`` with its ``PatchedTimeLimit`` subclass for
    the whole process: a checkpoint written without the zoo still continues in a process that imported it."""
    import gymnasium.wrappers
    import rl_zoo3.gym_patches  # noqa: F401 - patches gymnasium.wrappers.TimeLimit for this process

    assert gymnasium.wrappers.TimeLimit.__name__ == "PatchedTimeLimit"
    config = write(tmp_path / "dqn.yaml", {**DQN, "budget": {"episodes": 30, "timesteps": None}})
    out = tmp_path / "killed"
    kill_after_checkpoint(config, out, after=10)  # a fresh process: no zoo, Gymnasium's own TimeLimit
    err = continue_run(config, out, capsys)
    assert "continuing from its checkpoint after episode" in err
    assert read_summary(out)["episodes"] == 30


def test_tensorboard_of_a_run_killed_after_a_checkpoint_holds_every_episode_once(tmp_path, capsys):
    # The events of the episodes before a checkpoint are on disk when it is written: a SIGKILL right after it
    # loses none of them, and the continue writes the rest once.
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    config = write(tmp_path / "dqn.yaml", {**DQN, "budget": {"episodes": 30}})
    out = tmp_path / "killed"
    kill_after_checkpoint(config, out, after=10)
    continue_run(config, out, capsys)
    episodes = read_episodes(out)
    events = EventAccumulator(str(out / "tb"))
    events.Reload()
    lengths = events.Scalars("episode/length")
    assert [s.step for s in lengths] == list(range(1, 31))
    assert [s.value for s in lengths] == episodes["steps"].tolist()
    assert [s.step for s in events.Scalars("rollout/ep_len_mean")] == episodes["timesteps"].tolist()
