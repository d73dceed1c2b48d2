"""Run folders from elsewhere: reading what a run wrote runs no pickled code (``model.zip``'s ``data``, a
``checkpoint.pt``), a damaged checkpoint is one error line, and a run folder is taken by one ``harness train`` at a
time (its lock)."""

from __future__ import annotations

import base64
import collections
import hashlib
import io
import json
import os
import pickle
import signal
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import torch
import yaml
from conftest import REPO, tiny_dqn

from harness.cli import main
from harness.config.errors import ConfigError
from harness.config.loader import validate
from harness.core.checkpoint import MAGIC, read_checkpoint
from harness.run.play import load_run
from harness.run.run_folder import CHECKPOINT, LOCK, RunFolderLock, read_episodes, read_summary
from harness.run.train import RunResult, TrainingInterrupted, train

#: The paper's DQN with a checkpoint every 10 episodes (30 steps at most each).
DQN = {**tiny_dqn(40), "env": {"max_episode_steps": 30}, "checkpoint_every": 10}


class Marker:
    """Unpickled, it creates the file ``path``: what foreign code in a shared run folder could do instead."""

    def __init__(self, path: Path) -> None:
        self.path = str(path)

    def __reduce__(self) -> tuple:
        return open, (self.path, "w")


def write(path: Path, data: dict) -> Path:
    path.write_text(yaml.safe_dump(data), encoding="utf-8")
    return path


def poison_model(model_zip: Path, marker: Path, keys: set[str] | None = None) -> list[str]:
    """Put a `Marker` pickle in every entry of ``model.zip``'s ``data`` that SB3's load unpickles (those with
    ``:serialized:``), or in ``keys`` only; the entries poisoned."""
    with zipfile.ZipFile(model_zip) as archive:
        entries = {name: archive.read(name) for name in archive.namelist()}
    data = json.loads(entries["data"])
    payload = base64.b64encode(pickle.dumps(Marker(marker))).decode("ascii")
    poisoned = [key for key, item in data.items() if isinstance(item, dict) and ":serialized:" in item
                and (keys is None or key in keys)]
    for key in poisoned:
        data[key][":serialized:"] = payload
    entries["data"] = json.dumps(data).encode("utf-8")
    with zipfile.ZipFile(model_zip, "w") as archive:
        for name, content in entries.items():
            archive.writestr(name, content)
    return poisoned


def one_line(err: str) -> str:
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in err, err
    return lines[0]


@pytest.fixture(scope="module")
def finished(tmp_path_factory: pytest.TempPathFactory) -> RunResult:
    """A finished tiny DQN run (a fresh copy is made by each test that changes it)."""
    folder = tmp_path_factory.mktemp("finished")
    return train(write(folder / "dqn.yaml", tiny_dqn(6)), out=folder / "run", progress=False)


def copy_run(result: RunResult, to: Path) -> Path:
    import shutil

    return Path(shutil.copytree(result.run_dir, to))


# --- model.zip ---------------------------------------------------------------------------------------------


def test_play_and_load_run_read_model_zip_without_unpickling_its_data(finished, tmp_path, capsys):
    clean = finished.run_dir
    run = copy_run(finished, tmp_path / "shared")
    marker = tmp_path / "marker"
    assert "policy_class" in poison_model(run / "model.zip", marker)
    assert main(["play", str(clean)]) == 0
    want = capsys.readouterr().out
    assert main(["play", str(run)]) == 0
    assert capsys.readouterr().out == want.replace(str(clean), str(run))  # the same rollout
    model, env, _ = load_run(run)
    obs, _ = env.reset(seed=0)
    reference = load_run(clean).model
    assert torch.equal(model.q_net(torch.as_tensor(obs[None])), reference.q_net(torch.as_tensor(obs[None])))
    assert model.num_timesteps == reference.num_timesteps == finished.summary["timesteps"]
    assert not marker.exists()


def test_a_model_that_only_sb3s_load_reads_is_refused_unless_the_folder_is_trusted(finished, tmp_path, capsys):
    run = copy_run(finished, tmp_path / "shared")
    marker = tmp_path / "marker"
    poison_model(run / "model.zip", marker, keys={"_last_obs"})  # an entry a loaded model never uses
    # A network other than config.yaml's: only the pickled policy_kwargs tell how to build it.
    config = yaml.safe_load((run / "config.yaml").read_text(encoding="utf-8"))
    config["policy"]["net_arch"] = [32]
    (run / "config.yaml").write_text(validate(config, "x").to_yaml(), encoding="utf-8")
    assert main(["play", str(run)]) == 2
    line = one_line(capsys.readouterr().err)
    assert line.startswith(f"error: {run / 'model.zip'}: holds a network that does not fit the learner of its run's "
                           "config (RuntimeError); SB3's own load (--trust-run-folder) unpickles")
    with pytest.raises(ConfigError, match="does not fit"):
        load_run(run)
    assert not marker.exists()
    assert main(["play", str(run), "--trust-run-folder"]) == 0  # SB3's load, as before: it runs the pickle
    assert marker.exists()
    marker.unlink()
    assert load_run(run, trust=True).model.q_net.q_net[0].out_features == 128
    assert marker.exists()


def test_train_from_a_poisoned_model_zip_runs_no_pickle(finished, tmp_path, capsys):
    source = copy_run(finished, tmp_path / "shared")
    marker = tmp_path / "marker"
    poison_model(source / "model.zip", marker)
    assert main(["train", "--from", str(source), "--out", str(tmp_path / "b"), "--set", "budget.episodes=2"]) == 0
    assert read_summary(tmp_path / "b")["started_from"] == str(source)
    assert not marker.exists()
    # A parameter file that is a pickle of more than tensors: one line, before anything is written.
    with zipfile.ZipFile(source / "model.zip") as archive:
        entries = {name: archive.read(name) for name in archive.namelist()}
    buffer = io.BytesIO()
    torch.save({"weights": Marker(marker)}, buffer)
    entries["policy.optimizer.pth"] = buffer.getvalue()
    with zipfile.ZipFile(source / "model.zip", "w") as archive:
        for name, content in entries.items():
            archive.writestr(name, content)
    assert main(["train", "--from", str(source), "--out", str(tmp_path / "c")]) == 2
    assert one_line(capsys.readouterr().err).startswith(f"error: {source / 'model.zip'}: its policy.optimizer.pth "
                                                        "holds more than tensors (UnpicklingError)")
    assert not marker.exists() and not (tmp_path / "c").exists()


# --- checkpoint.pt -----------------------------------------------------------------------------------------


def pickled_checkpoints(marker: Path) -> dict[str, bytes]:
    """Checkpoints that run code when unpickled: a bare pickle, what ``torch.save`` writes (as older harness
    versions wrote checkpoints), and this format's header with a right checksum over such a pickle."""
    saved = io.BytesIO()
    torch.save({"format": 1, "checkpoint": Marker(marker)}, saved)
    header = MAGIC + f"2 sha256={hashlib.sha256(saved.getvalue()).hexdigest()}\n".encode("ascii")
    return {"pickle": pickle.dumps(Marker(marker)), "torch.save": saved.getvalue(),
            "checksummed": header + saved.getvalue()}


@pytest.mark.parametrize("kind", ["pickle", "torch.save", "checksummed"])
def test_a_checkpoint_that_holds_code_is_refused_before_it_runs(finished, tmp_path, capsys, kind):
    run = copy_run(finished, tmp_path / "shared")  # a finished run: train on it would only rewrite nothing
    marker = tmp_path / "marker"
    (run / CHECKPOINT).write_bytes(pickled_checkpoints(marker)[kind])
    before = {p.name: p.stat().st_mtime_ns for p in run.iterdir()}
    assert main(["train", str(run / "config.yaml"), "--out", str(run)]) == 2
    line = one_line(capsys.readouterr().err)
    assert line.startswith(f"error: {run / CHECKPOINT}: ")
    assert ("is a pickle" in line) == (kind != "checksummed"), line
    assert not marker.exists()
    assert {p.name: p.stat().st_mtime_ns for p in run.iterdir()} == before  # nothing written
    if kind != "checksummed":  # trusted: unpickled as before (its code runs), then refused as no checkpoint
        assert main(["train", str(run / "config.yaml"), "--out", str(run), "--trust-run-folder"]) == 2
        assert one_line(capsys.readouterr().err) in (
            f"error: {run / CHECKPOINT}: is not a checkpoint of this harness; remove it (or pass --overwrite) to "
            "start the run again.",
            f"error: {run / CHECKPOINT}: is damaged (RuntimeError); remove it (or pass --overwrite) to start the run "
            "again.")  # torch.load's legacy reader unpickles a bare pickle, then finds no magic number in it
        assert marker.exists()


def stop_at(episode: int):
    def hook(row: dict) -> None:
        if row["episode"] == episode:
            os.kill(os.getpid(), signal.SIGINT)
    return hook


def test_a_checkpoint_of_an_older_harness_continues_only_when_trusted(tmp_path, ctrl_c, monkeypatch, capsys):
    train_module = sys.modules["harness.run.train"]
    config = write(tmp_path / "dqn.yaml", DQN)
    never = train(config, out=tmp_path / "never", progress=False)

    def write_pickle(path: Path, checkpoint) -> None:  # what format 1 wrote: the objects themselves
        torch.save({"format": 1, "checkpoint": checkpoint}, path)

    out = tmp_path / "old"
    with monkeypatch.context() as patch:
        patch.setattr(train_module, "write_checkpoint", write_pickle)
        with pytest.raises(TrainingInterrupted):
            train(config, out=out, progress=False, on_episode=stop_at(15))
    assert main(["train", str(config), "--out", str(out)]) == 2
    assert "is a pickle (the checkpoint format of older harness versions)" in one_line(capsys.readouterr().err)
    assert main(["train", str(config), "--out", str(out), "--trust-run-folder"]) == 0
    assert read_summary(out)["continued_from"] == [10]
    pd.testing.assert_frame_equal(read_episodes(out).drop(columns="wall_seconds"),
                                  never.episodes.drop(columns="wall_seconds"))  # as a run that never stopped


@pytest.fixture
def checkpointed(tmp_path: Path, ctrl_c) -> tuple[Path, Path]:
    """A tiny DQN run stopped by SIGINT after 15 episodes, its checkpoint (of 10) kept: (config, run folder)."""
    config = write(tmp_path / "dqn.yaml", DQN)
    with pytest.raises(TrainingInterrupted):
        train(config, out=tmp_path / "run", progress=False, on_episode=stop_at(15))
    assert (tmp_path / "run" / CHECKPOINT).is_file()
    return config, tmp_path / "run"


def corrupt(data: bytes, rng: np.random.Generator, count: int = 3) -> bytes:
    """``data`` with ``count`` bytes at random places changed (each to another value)."""
    damaged = bytearray(data)
    for where in rng.choice(len(data), size=count, replace=False):
        damaged[where] ^= int(rng.integers(1, 256))
    return bytes(damaged)


def test_every_3_byte_corruption_of_a_checkpoint_is_one_error_line(checkpointed, tmp_path):
    config, run = checkpointed
    path = run / CHECKPOINT
    whole, saved = path.read_bytes(), validate(DQN, "x").to_yaml()
    assert len(read_checkpoint(path, saved).rows) == 10
    rng = np.random.default_rng(2024)
    problems = set()
    for _ in range(60):
        path.write_bytes(corrupt(whole, rng))
        with pytest.raises(ConfigError) as caught:
            read_checkpoint(path, saved)
        line = caught.value.line()
        assert line.startswith(f"error: {path}: ") and "\n" not in line
        problems.add(line.split(": ", 2)[2].split(";")[0])
    assert "is damaged (its checksum does not match its content)" in problems  # most land in the payload
    # The command line: one line, exit 2, and the folder as it was.
    path.write_bytes(corrupt(whole, np.random.default_rng(7)))
    done = subprocess.run([sys.executable, "-m", "harness", "train", str(config), "--out", str(run)],
                          capture_output=True, text=True, timeout=120, cwd=tmp_path,
                          env={**os.environ, "PYTHONPATH": str(REPO)})
    assert done.returncode == 2, done.stderr[-2000:]
    assert one_line(done.stderr).startswith(f"error: {path}: is damaged")


def test_a_checksummed_checkpoint_that_is_no_checkpoint_is_one_error_line(checkpointed):
    _, run = checkpointed
    path = run / CHECKPOINT
    for payload in ({"format": 2}, {"format": 2, "config": 1, "rows": [], "learner": {}}, [1, 2]):
        saved = io.BytesIO()
        torch.save(payload, saved)
        path.write_bytes(MAGIC + f"2 sha256={hashlib.sha256(saved.getvalue()).hexdigest()}\n".encode()
                         + saved.getvalue())
        with pytest.raises(ConfigError, match=r"is not a checkpoint this harness wrote \((Key|Type|Value)Error\)"):
            read_checkpoint(path, "")
    path.write_bytes(MAGIC + b"9 sha256=" + b"0" * 64 + b"\n")
    with pytest.raises(ConfigError, match="is a checkpoint of format 9, which this harness"):
        read_checkpoint(path, "")


def rewrite_payload(path: Path, change) -> None:
    """Change a checkpoint's data with ``change`` and write it back with the right checksum (as someone who
    crafts a file can)."""
    raw = path.read_bytes()
    header_end = raw.index(b"\n") + 1
    data = torch.load(io.BytesIO(raw[header_end:]), weights_only=True)
    change(data)
    saved = io.BytesIO()
    torch.save(data, saved)
    path.write_bytes(MAGIC + f"2 sha256={hashlib.sha256(saved.getvalue()).hexdigest()}\n".encode()
                     + saved.getvalue())


def test_a_checksummed_checkpoint_that_does_not_fit_the_run_is_one_error_line(checkpointed, capsys):
    config, run = checkpointed

    def other_class(data: dict) -> None:
        data["learner"]["model"]["env"]["\0obj"] = "builtins.Elsewhere"

    rewrite_payload(run / CHECKPOINT, other_class)
    assert main(["train", str(config), "--out", str(run)]) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err and err.startswith(f"{run}: continuing from its checkpoint after episode 10")
    assert err.strip().splitlines()[1:] == [(
        f"error: {run / CHECKPOINT}: does not fit this run (state['env']: the checkpoint holds a builtins.Elsewhere "
        "where this run holds a stable_baselines3.common.vec_env.dummy_vec_env.DummyVecEnv); remove it (or pass "
        "--overwrite) to start the run again.")]


class Holder:
    """A plain object with state of every kind a learner's holds."""

    def __init__(self) -> None:
        self.rng = np.random.default_rng(3)
        self.obs = np.arange(6, dtype=np.float32).reshape(2, 3)
        self.counts = collections.deque([np.int64(1), 2.5], maxlen=4)
        self.policy = len  # no data: the fresh object's is kept


def test_snapshot_data_round_trips_shares_as_captured_and_builds_no_class_it_names():
    from harness.core.snapshot import SnapshotMismatchError, capture, restore

    live = Holder()
    live.same = live.obs  # shared: restored shared
    saved = io.BytesIO()
    torch.save(capture({"holder": live}), saved)
    data = torch.load(io.BytesIO(saved.getvalue()), weights_only=True)
    fresh = Holder()
    back = restore(data, {"holder": fresh})["holder"]
    assert type(back) is Holder and back is not fresh and back.policy is len
    assert back.same is back.obs and np.array_equal(back.obs, live.obs) and back.obs.dtype == np.float32
    assert list(back.counts) == [1, 2.5] and type(back.counts[0]) is np.int64 and back.counts.maxlen == 4
    assert back.rng.random() == live.rng.random()
    # Data that names a class the run does not hold is refused, whatever it names.
    data["holder"]["\0obj"] = "subprocess.Popen"
    with pytest.raises(SnapshotMismatchError, match=r"holds a subprocess\.Popen where this run holds a \w+\.Holder"):
        restore(data, {"holder": fresh})
    with pytest.raises(SnapshotMismatchError, match="a generator of an unknown kind 'os'"):
        restore({"\0generator": {"bit_generator": "os", "state": {}}})


# --- one train per run folder ------------------------------------------------------------------------------

#: Holds ``argv[1]``'s lock (as a running ``harness train`` does) until killed.
HOLD = """
import sys, time
from pathlib import Path
from harness.run.run_folder import RunFolderLock
RunFolderLock(Path(sys.argv[1])).acquire()
print("held", flush=True)
time.sleep(300)
"""


def test_a_second_train_on_a_folder_in_use_is_one_line_and_a_killed_holder_frees_it(tmp_path, capsys):
    config, out = write(tmp_path / "dqn.yaml", tiny_dqn(2)), tmp_path / "run"
    holder = subprocess.Popen([sys.executable, "-c", HOLD, str(out)], stdout=subprocess.PIPE, text=True,
                              env={**os.environ, "PYTHONPATH": str(REPO)})
    try:
        assert holder.stdout.readline().strip() == "held"
        assert main(["train", str(config), "--out", str(out)]) == 2
        assert one_line(capsys.readouterr().err) == f"error: {out}: is in use by another harness train (pid " \
            f"{holder.pid}); wait until it ends, or choose another --out."
        assert sorted(p.name for p in out.iterdir()) == [LOCK]  # nothing written
    finally:
        holder.kill()
        holder.wait(timeout=30)
        holder.stdout.close()
    assert holder.returncode == -signal.SIGKILL and (out / LOCK).exists()  # the file stays, the lock is gone
    assert main(["train", str(config), "--out", str(out)]) == 0
    assert read_summary(out)["episodes"] == 2 and not (out / LOCK).exists()


def test_a_train_holds_its_folder_for_its_whole_run(tmp_path):
    config, out = write(tmp_path / "dqn.yaml", {**tiny_dqn(4), "checkpoint_every": 1}), tmp_path / "run"
    refused: list[str] = []

    def second_train(row: dict) -> None:  # another train on the same folder while this one runs
        if row["episode"] == 2:
            with pytest.raises(ConfigError) as caught:
                train(config, out=out, progress=False)
            refused.append(caught.value.line())

    result = train(config, out=out, progress=False, on_episode=second_train)
    assert refused == [f"error: {out}: is in use by another harness train (pid {os.getpid()}); wait until it "
                       "ends, or choose another --out."]
    assert result.summary["episodes"] == 4 and len(list((out / "tb").iterdir())) == 1


def test_a_batched_engine_run_holds_its_folder_until_it_is_closed(tmp_path):
    from harness.engines.run_state import abandon_run, open_run

    config = validate(tiny_dqn(2), "x")
    out = tmp_path / "run"
    run = open_run(config, out)
    with pytest.raises(ConfigError, match="is in use by another harness train"):
        train(config, out=out, progress=False)
    with pytest.raises(ConfigError, match="is in use by another harness train"), RunFolderLock(out):
        pass
    abandon_run(run)
    assert train(config, out=out, progress=False).summary["episodes"] == 2
