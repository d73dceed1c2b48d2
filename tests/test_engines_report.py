"""`harness analyze engines` (results/engines.md) from two real sweeps of one spec, one per engine."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

from conftest import REPO
from sweep_helpers import engine_args, run_sweep_cli

from harness.analysis.engines import first_difference
from harness.run_folder import EPISODES


def test_the_report_compares_the_engines_statistics_and_run_by_run(tmp_path: Path) -> None:
    spec = REPO / "sweeps" / "engines-m1.yaml"
    dirs = {}
    for engine in ("sb3", "batched"):
        dirs[engine] = tmp_path / engine
        done = run_sweep_cli(spec, dirs[engine], "--seeds", "2", "--workers", "1", "--set", "budget.episodes=20",
                             *engine_args(engine))
        assert done.returncode == 0, done.stderr
    out = tmp_path / "engines.md"
    done = subprocess.run([sys.executable, "-m", "harness", "analyze", "engines",
                           f"m1={dirs['sb3']},{dirs['batched']}", "--out", str(out), "--note", "A test."],
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    text = out.read_text(encoding="utf-8")
    assert "A test." in text
    rows = [line for line in text.splitlines() if line.startswith("| m1 |")]
    # two definitions, twice (all finished; seeds finished on both), then the run-by-run row, then two timings
    assert len(rows) == 7, text
    first = rows[0].split(" | ")
    assert first[1:3] == ["all finished", "`first_success`"]
    assert first[3].startswith("2/2") or first[3].startswith("1/2") or first[3].startswith("0/2")
    # 20 episodes are well inside the stretch where both engines take the same steps (test_batched_engine.py)
    assert rows[4] == "| m1 | 2 | 2 | 0 | - |", rows[4]
    assert rows[5].startswith(f"| m1 | sb3 | `{dirs['sb3']}` | 2/2 |")
    assert rows[6].startswith(f"| m1 | batched | `{dirs['batched']}` | 2/2 |")


def test_first_difference_names_the_first_episode_that_differs(tmp_path: Path) -> None:
    header = "episode,timesteps,steps,wall_seconds\n"
    for name, body in (("a", "1,5,5,0.1\n2,9,4,0.2\n3,12,3,0.3\n"), ("b", "1,5,5,0.7\n2,9,4,0.9\n3,13,4,1.1\n"),
                       ("c", "1,5,5,0.0\n2,9,4,0.0\n"), ("d", "1,5,5,0.5\n2,9,4,0.6\n3,12,3,0.1\n")):
        (tmp_path / name).mkdir()
        (tmp_path / name / EPISODES).write_text(header + body, encoding="utf-8")
    assert first_difference(tmp_path / "a", tmp_path / "d") is None  # wall time aside, the same
    assert first_difference(tmp_path / "a", tmp_path / "b") == 3
    assert first_difference(tmp_path / "a", tmp_path / "c") == 3  # one run has an episode the other lacks


def test_a_folder_that_is_not_a_sweep_is_one_line_and_exit_2(tmp_path: Path) -> None:
    out = tmp_path / "engines.md"
    done = subprocess.run([sys.executable, "-m", "harness", "analyze", "engines", f"m1={tmp_path},{tmp_path / 'b'}",
                           "--out", str(out)], capture_output=True, text=True, timeout=60)
    assert done.returncode == 2
    assert done.stderr.strip().splitlines() == [
        f"error: harness analyze engines: m1={tmp_path},{tmp_path / 'b'}: {tmp_path} is not a sweep folder (no "
        "sweep.json)."]
    assert not out.exists()
