"""One run lifecycle: both engines prepare, write and refuse a run folder through `harness.run.lifecycle.RunFolder`."""

from __future__ import annotations

from pathlib import Path

import pytest
from conftest import EXPERIMENTS

from harness.config.loader import load_config
from harness.engines.run_state import abandon_run, open_run
from harness.run import lifecycle
from harness.run.lifecycle import RunFolder, RunFolderRefusedError
from harness.run.run_folder import CHECKPOINT, CONFIG, EPISODES, SUMMARY, TB
from harness.run.train import train


def test_prepare_removes_an_earlier_runs_files_keeps_others_and_writes_the_config_first(tmp_path: Path) -> None:
    config = load_config(EXPERIMENTS / "m1.yaml")
    run_dir = tmp_path / "run"
    (run_dir / TB).mkdir(parents=True)
    for name in (EPISODES, SUMMARY, CHECKPOINT, "notes.txt"):
        (run_dir / name).write_text("old", encoding="utf-8")
    RunFolder(run_dir, config).prepare()
    assert sorted(p.name for p in run_dir.iterdir()) == [CONFIG, "notes.txt"]  # a file no run writes stays
    assert load_config(run_dir / CONFIG) == config
    (run_dir / CHECKPOINT).write_text("ckpt", encoding="utf-8")
    (run_dir / TB).mkdir()
    RunFolder(run_dir, config).prepare(continuing=True)  # a continued run keeps its checkpoint and events
    assert sorted(p.name for p in run_dir.iterdir()) == sorted([CONFIG, CHECKPOINT, TB, "notes.txt"])


def test_both_engines_refuse_and_prepare_through_the_one_run_folder(tmp_path: Path,
                                                                     monkeypatch: pytest.MonkeyPatch) -> None:
    config = load_config(EXPERIMENTS / "m1.yaml", {"budget.episodes": 2})
    prepared: list[Path] = []
    real = lifecycle.RunFolder.prepare
    monkeypatch.setattr(lifecycle.RunFolder, "prepare",
                        lambda self, **kw: (prepared.append(self.path), real(self, **kw))[1])
    train(config, out=tmp_path / "sb3", progress=False)
    abandon_run(open_run(config, tmp_path / "batched"))
    assert prepared == [tmp_path / "sb3", tmp_path / "batched"]
    other = config.with_seed(7)
    for attempt in (lambda: train(other, out=tmp_path / "sb3", progress=False),
                    lambda: open_run(other, tmp_path / "sb3")):
        with pytest.raises(RunFolderRefusedError, match="holds the run of seed 0, not of seed 7"):
            attempt()
