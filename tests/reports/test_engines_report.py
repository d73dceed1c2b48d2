"""`harness analyze engines` (results/engines.md) from two real sweeps of one spec, one per engine; the CPU each
run trained on, in its ``summary.json``; the engine each sweep result was trained on, and the tables that say
when they mix the engines."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import torch
from conftest import REPO
from sweep_helpers import engine_args, journal_trials, run_sweep_cli, write_spec

from harness.core.recorder import cpu_model
from harness.reports.engine_comparison import cpu_text, first_difference
from harness.reports.report import write_report
from harness.run.run_folder import EPISODES, SUMMARY
from harness.sweep.trial_state import pair_of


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
    succeeded = sum(json.loads(path.read_text(encoding="utf-8"))["convergence"]["episodes"]["first_success"]
                    is not None for path in dirs["sb3"].glob(f"cell-0/seed-*/{SUMMARY}"))
    assert first[3].startswith(f"{succeeded}/2"), (first, succeeded)  # the SB3 side's count, read off its runs
    # the same runs throughout, or not, depending on the CPU (tests/engines/test_batched_engine.py): the row adds up
    label, on_both, same, parted, where = (cell.strip() for cell in rows[4].strip("|").split("|"))
    assert (label, on_both, int(same) + int(parted)) == ("m1", "2", 2), rows[4]
    assert (where == "-") == (parted == "0"), rows[4]
    cpu = f"{cpu_model()} ({torch.backends.cpu.get_cpu_capability()})"  # both sweeps ran here
    assert rows[5].startswith(f"| m1 | sb3 | `{dirs['sb3']}` | 2/2 |") and rows[5].endswith(f"| {cpu} |"), rows[5]
    assert rows[6].startswith(f"| m1 | batched | `{dirs['batched']}` | 2/2 |") and rows[6].endswith(f"| {cpu} |")
    summary = json.loads((dirs["batched"] / "cell-0" / "seed-1" / SUMMARY).read_text(encoding="utf-8"))
    assert summary["versions"]["cpu"] == cpu_model() != ""
    assert summary["versions"]["torch_cpu_capability"] == torch.backends.cpu.get_cpu_capability()


def test_the_cpu_model_is_lscpus_model_name(tmp_path: Path) -> None:
    cpuinfo = tmp_path / "cpuinfo"
    cpuinfo.write_text("processor\t: 0\nvendor_id\t: AuthenticAMD\nmodel name\t: AMD EPYC\nflags\t\t: fpu avx2\n\n"
                       "processor\t: 1\nmodel name\t: AMD EPYC\n", encoding="utf-8")
    assert cpu_model(cpuinfo) == "AMD EPYC"
    assert cpu_model(tmp_path / "absent") != ""  # platform.processor() or the architecture


def test_the_cpus_of_a_side_come_from_its_run_folders(tmp_path: Path) -> None:
    runs = []
    for seed, versions in enumerate([{"cpu": "AMD EPYC", "torch_cpu_capability": "AVX512"},
                                     {"cpu": "AMD EPYC", "torch_cpu_capability": "AVX512"},
                                     {"cpu": "Intel(R) Xeon(R) CPU @ 2.20GHz", "torch_cpu_capability": "AVX2"},
                                     {"torch": "2.4"}]):
        run_dir = tmp_path / "cell-0" / f"seed-{seed}"
        run_dir.mkdir(parents=True)
        (run_dir / SUMMARY).write_text(json.dumps({"versions": versions}), encoding="utf-8")
        runs.append({"_cell": 0, "seed": seed})
    assert cpu_text(tmp_path, runs[:2]) == "AMD EPYC (AVX512)"
    assert cpu_text(tmp_path, runs) == ("AMD EPYC (AVX512): 2 runs; Intel(R) Xeon(R) CPU @ 2.20GHz (AVX2): 1 run; "
                                        "not recorded: 1 run")
    assert cpu_text(tmp_path, runs[3:]) == "not recorded"


def test_a_sweep_resumed_on_the_other_engine_stores_each_runs_engine_and_its_tables_say_they_mix(
        tmp_path: Path) -> None:
    """A sweep begun on SB3 (seed 0) and resumed with ``--engine batched`` and more seeds (seed 1): every stored
    result names the engine that trained it, and the trend table and the report say that the table mixes them;
    the table of the first, one-engine invocation says nothing of engines."""
    spec = write_spec(tmp_path, "mixed")
    out = tmp_path / "out"
    tiny = ("--set", "budget.episodes=3")
    first = run_sweep_cli(spec, out, "--seeds", "1", *tiny)
    assert first.returncode == 0, first.stderr
    assert "Engines mixed" not in (out / "trend_table.md").read_text(encoding="utf-8")
    again = run_sweep_cli(spec, out, "--seeds", "2", "--engine", "batched", *tiny)
    assert again.returncode == 0, again.stderr
    engines = {pair_of(t): t.user_attrs["summary.engine"] for t in journal_trials(out, "mixed")
               if "summary.engine" in t.user_attrs}
    assert engines == {(0, 0): "sb3", (1, 0): "sb3", (0, 1): "batched", (1, 1): "batched"}
    line = ("**Engines mixed**: these runs were trained on more than one engine (runs per engine, cell 0: batched "
            "1, sb3 1; cell 1: batched 1, sb3 1).")
    assert line in (out / "trend_table.md").read_text(encoding="utf-8")
    assert line in write_report(out).read_text(encoding="utf-8")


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


def test_the_engines_line_speaks_only_when_a_table_mixes_engines() -> None:
    import pandas as pd

    from harness.sweep.table import engines_line

    one = pd.DataFrame([{"_cell": 0, "_engines": {"sb3": 2}}, {"_cell": 1, "_engines": {"sb3": 1, "not recorded": 1}},
                        {"_cell": None, "_engines": None}])  # the comparison's planner row has no runs
    assert engines_line(one) == ""  # runs stored before the engine was recorded are not a second engine
    assert engines_line(pd.DataFrame([{"seeds": 3}])) == ""  # a table without the column (an older caller)
    mixed = pd.DataFrame([{"_cell": 0, "_engines": {"sb3": 2}}, {"_cell": 1, "_engines": {"batched": 1,
                                                                                          "not recorded": 1}}])
    assert engines_line(mixed).startswith("**Engines mixed**: these runs were trained on more than one engine (runs "
                                          "per engine, cell 0: sb3 2; cell 1: batched 1, not recorded 1). The SB3")
