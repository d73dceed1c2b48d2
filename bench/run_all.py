"""Run every benchmark and rewrite ``BENCHMARKS.md``: figures, their commands, the machine, the goals.

Runs, each as ``python bench/NAME.py ... --json PATH`` in its own process, one after the other: ``env_speed``
(item 1), ``train_overhead`` (2), ``sweep_scaling`` (3), ``end_to_end`` (4), ``growth`` (5), ``memory`` (6),
``batched`` (7), ``tensorboard_writer`` (8). Then
writes ``--out`` (default ``BENCHMARKS.md``): date, machine (cores, CPU model, memory, load, library versions, git
commit), the exact command of every figure, a table per item with the median and the spread, and the issue's goals
with pass / fail. The section ``## Where the time goes`` (written by hand from a profile) is kept from the existing
file. A benchmark that fails is reported as such; the others still run.

The default settings are sized for about 12 minutes on 2 cores (``make sweep-m1`` / ``sweep-m2`` are only read
from their last recorded ``timing.json``; ``--full`` times them live, about 20 minutes more). ``--quick`` runs
everything with tiny settings in one to two minutes, to check the machinery; its numbers mean nothing, so write
them elsewhere (``--out /tmp/BENCHMARKS.md``).

Usage::

    python bench/run_all.py [--quick] [--full] [--out BENCHMARKS.md] [--only NAME ...] [--json-dir DIR]
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from benchlib import REPO, arg_parser, fmt_spread, machine, md_table

WHERE_HEADING = "## Where the time goes"
WHERE_PLACEHOLDER = ("_To be written by hand from a profile (py-spy or cProfile of one `harness train` run and of "
                     "`make sweep-m1`); `bench/run_all.py` keeps this section as it is._")


@dataclass(frozen=True)
class Bench:
    """One benchmark script and its arguments for a default and a quick run."""

    name: str
    item: str
    default: tuple[str, ...]
    quick: tuple[str, ...]

    @property
    def script(self) -> Path:
        return REPO / "bench" / f"{self.name}.py"


BENCHES = (
    Bench("env_speed", "1. Environment speed", (), ("--steps", "2000", "--repeats", "1", "--warmup", "100")),
    Bench("train_overhead", "2. Training throughput: harness vs bare SB3", (),
          ("--timesteps", "300", "--repeats", "1")),
    Bench("sweep_scaling", "3. Sweep scaling", ("--repeats", "2"),
          ("--episodes", "10", "--cells", "2", "--seeds", "1")),
    Bench("end_to_end", "4. End to end", (), ()),
    Bench("growth", "5. Growth with the map", (),
          ("--sizes", "9", "21", "--timesteps", "200", "--evals", "10")),
    Bench("memory", "6. Memory", (),
          ("--timesteps", "200", "--sweep-episodes", "5", "--sweep-cells", "1")),
    Bench("batched", "7. Batched engine", (),
          ("--timesteps", "200", "--batch-sizes", "1", "5", "--sb3-runs", "1")),
    Bench("tensorboard_writer", "8. TensorBoard writer: the harness's against SB3's logger", (),
          ("--episodes", "200", "--repeats", "1", "--train-timesteps", "500")),
)


# --- running ------------------------------------------------------------------------------------------------------

def png_path(args: argparse.Namespace) -> Path:
    """``bench/growth.png``; with ``--quick`` ``growth-quick.png`` beside ``--out``, to keep quick plots out of git."""
    return args.out.parent / "growth-quick.png" if args.quick else REPO / "bench" / "growth.png"


def bench_args(bench: Bench, args: argparse.Namespace) -> list[str]:
    """The benchmark's arguments for this run, without ``--json``."""
    out = list(bench.quick if args.quick else bench.default)
    if bench.name == "growth":
        png = png_path(args)
        out += ["--png", str(png.relative_to(REPO)) if png.is_relative_to(REPO) else str(png)]
    if bench.name == "end_to_end" and args.full:
        out.append("--full")
    return out


def shown_python() -> str:
    exe = Path(os.path.normpath(sys.executable))
    try:
        return str(exe.relative_to(REPO))
    except ValueError:
        return str(exe)


def run_bench(bench: Bench, argv: list[str], json_path: Path) -> dict[str, Any]:
    """Run one benchmark; return its JSON payload, or ``{"error": ...}``, with its command and duration."""
    command = [sys.executable, str(bench.script), *argv, "--json", str(json_path)]
    shown = " ".join([shown_python(), f"bench/{bench.name}.py", *argv])
    print(f"\n=== {bench.name}: {shown}", flush=True)
    start = time.perf_counter()
    proc = subprocess.run(command, cwd=REPO, stderr=subprocess.PIPE, text=True)
    seconds = time.perf_counter() - start
    sys.stderr.write(proc.stderr[-4000:])
    if proc.returncode != 0 or not json_path.exists():
        last = (proc.stderr.strip().splitlines() or ["(no output on stderr)"])[-1]
        return {"error": f"exit code {proc.returncode}: {last}",
                "shown_command": shown, "bench_seconds": seconds}
    payload = json.loads(json_path.read_text(encoding="utf-8"))
    payload.update(shown_command=shown, bench_seconds=seconds)
    return payload


# --- Markdown: one section per item -------------------------------------------------------------------------------

def ratio(value: float | None) -> str:
    return "n/a" if value is None else f"{value:.1f}x"


def section_env_speed(data: dict[str, Any]) -> list[str]:
    by_name: dict[str, dict[str, Any]] = {}
    for r in data["results"]:
        by_name.setdefault(r["name"], {})[r["mode"]] = r
    rows = [[name, m["make"]["grid"], fmt_spread(m["raw"], 0), ratio(m["raw"]["ratio_to_baseline"]),
             fmt_spread(m["make"], 0), ratio(m["make"]["ratio_to_baseline"])] for name, m in by_name.items()]
    return [f"Random actions, {data['config']['steps']:,} steps x {data['config']['repeats']} repeats; steps/s, "
            f"median (min-max); x MG = median / `{data.get('baseline')}`'s median in the same mode. `raw`: the env "
            "object; `make`: through `gymnasium.make` and its wrappers.", "",
            *md_table(["environment", "grid", "raw steps/s", "x MG", "make steps/s", "x MG"], rows)]


def section_train_overhead(data: dict[str, Any]) -> list[str]:
    res, cfg = data["results"], data["config"]
    rows = [[v["label"], fmt_spread(v["rate"]), fmt_spread(v["steady_rate"]) if v["steady_rate"] else "n/a",
             f"{v['timesteps']['median']:.0f}", f"{v['episodes']['median']:.0f}", f"{v['seconds']['median']:.2f}"]
            for v in res["variants"].values()]
    pairs = [[p["name"], f"{p['overhead_percent']:+.1f}",
              f"{p['per_round']['min']:+.1f} .. {p['per_round']['max']:+.1f}",
              f"{q['overhead_percent']:+.1f}" if q else "n/a"]
             for p, q in zip(res["pairings"], _steady_by_name(res, res["pairings"]), strict=True)]
    return [f"`{cfg['config']}`, {cfg['timesteps']:,} timesteps x {cfg['repeats']} rounds, a fresh process per run, "
            f"torch threads 1, epsilon of the stock variant: {cfg['sb3_exploration']}. Timed: {data['timed']}. "
            "Rate = timesteps done / timed seconds; steady = between the first episode end after learning_starts "
            "and the last (no start-up, no final writes). Overhead of A over B = (rate_B / rate_A - 1) x 100.", "",
            *md_table(["variant", "steps/s median (min-max)", "steady steps/s", "timesteps", "episodes",
                       "seconds"], rows), "",
            *md_table(["pairing", "overhead % (of the medians)", "per round min .. max", "steady overhead %"],
                      pairs)]


def _steady_by_name(res: dict[str, Any], pairings: list[dict[str, Any]]) -> list[dict[str, Any] | None]:
    steady = {p["name"]: p for p in res.get("steady_pairings", [])}
    return [steady.get(p["name"]) for p in pairings]


def section_sweep_scaling(data: dict[str, Any]) -> list[str]:
    res, cfg = data["results"], data["config"]
    rows = [[w, fmt_spread(s), f"{res['runs_seconds'][w]:.1f}"] for w, s in res["wall_seconds"].items()]
    return [f"{cfg['runs']} runs ({cfg['cells']} cells x {cfg['seeds']} seeds) of `{Path(cfg['base']).name}` with "
            f"`{' '.join(cfg['overrides'])}`, {cfg['repeats']} round(s); a fresh sweep folder each time.", "",
            *md_table(["workers", "wall s median (min-max)", "training s (sum of the runs' wall_seconds)"], rows),
            "", f"Speed-up t1/t{res['workers']}: **{fmt_spread(res['speedup'], 2)}** (efficiency "
            f"{res['efficiency'] * 100:.0f}%)."]


def section_end_to_end(data: dict[str, Any]) -> list[str]:
    def seconds(value: float | None) -> str:
        return "-" if value is None else f"{value:,.1f} s ({value / 60:.1f} min)"

    rows = [[f"`make {r['target']}`", seconds(r["wall_seconds"]), seconds(r["sweep_wall_seconds"]),
             r["workers"] or "-", r["runs"] or "-", "; ".join([r["source"], *r["notes"]])] for r in data["results"]]
    return ["Committed settings. `make` wall: the whole target, live, in a scratch copy with an empty `runs/`; "
            "sweep wall: the `harness sweep` step alone, from its `timing.json`.", "",
            *md_table(["target", "make wall", "sweep wall", "workers", "runs", "source / notes"], rows)]


def section_growth(data: dict[str, Any], png: str) -> list[str]:
    cfg = data["config"]
    rows = [[r["grid"], r["states"], f"{r['param_count']:,}", fmt_spread(r["steady_s_per_1k"], 2),
             fmt_spread(r["call_s_per_1k"], 2), fmt_spread(r["greedy_ms"], 3), fmt_spread(r["forward_ms"], 3)]
            for r in data["results"]]
    return [f"`random_map(n, n, {cfg['density']}, seed={cfg['map_seed']})` in the M2 paper config, "
            f"{cfg['timesteps']:,} timesteps x {cfg['repeats']} per size; {cfg['evals']} greedy evaluations per size "
            "on the trained network. Steady: slope of `episodes.csv` `wall_seconds` over `timesteps`; call: the "
            "whole `train()`.", "",
            *md_table(["grid", "free cells", "parameters", "s / 1k steps (steady)", "s / 1k steps (call)",
                       "ms / greedy evaluation", "ms / Q forward alone"], rows), "", f"![growth]({png})"]


def section_batched(data: dict[str, Any]) -> list[str]:
    from batched import table

    cfg = data["config"]
    return [f"`{cfg['config']}`, {cfg['timesteps']:,} environment steps per run; steady-state run-steps per CPU "
            "second of the one-thread process (per core), SB3 engine (`harness train`, runs one after the other) "
            "against the batched engine at each batch size B; env share: time inside `env.step`; peak RSS of "
            "the process.", "", table(data["results"])]


def section_memory(data: dict[str, Any]) -> list[str]:
    train, sweep = data["results"]["train"], data["results"]["sweep"]
    rows = [[p["pid"], p["role"], f"{p['peak_mb']:.1f}"] for p in sweep["processes"]]
    return [f"Peak RSS in MB (10^6 bytes). One worker: `{train['command']}`: **{train['ru_maxrss_mb']:.1f} MB** "
            f"(`wait4` ru_maxrss); the replay buffer at capacity is {train['replay_buffer_full_mb']:.1f} MB, so a "
            f"full-length run would reach about {train['estimated_full_buffer_peak_mb']:.1f} MB if nothing else "
            "grew.", "", f"Sweep: `{sweep['command']}` ({sweep['runs']} runs), per process (last VmHWM sampled):", "",
            *md_table(["pid", "process", "peak RSS MB"], rows), "",
            f"Sum of the per-process peaks: {sweep['sum_of_peaks_mb']:.1f} MB; largest total RSS in one sample: "
            f"{sweep['max_sampled_total_rss_mb']:.1f} MB."]


def section_tensorboard_writer(data: dict[str, Any]) -> list[str]:
    from tensorboard_writer import table

    cfg, train = data["config"], data["results"]["training_episode"]
    return [f"{cfg['episodes']:,} made-up episodes x {cfg['repeats']} rounds per writer, each in a fresh folder, "
            "closed as a run closes (HPARAMS); microseconds per episode written, median (min-max); CPU: the "
            f"process's, the event writer's thread included. A training episode of `{cfg['config']}` "
            f"({cfg['train_timesteps']:,} timesteps, the mean of {train['episodes']} episodes after the first "
            f"{cfg['skip']}, {train['steps']:.1f} steps each): {train['seconds'] * 1e3:.2f} ms wall, "
            f"{train['cpu_seconds'] * 1e3:.2f} ms CPU.", "", table(data["results"])]


SECTIONS: dict[str, Callable[..., list[str]]] = {
    "env_speed": section_env_speed, "train_overhead": section_train_overhead,
    "sweep_scaling": section_sweep_scaling, "end_to_end": section_end_to_end, "growth": section_growth,
    "memory": section_memory, "batched": section_batched, "tensorboard_writer": section_tensorboard_writer,
}


# --- goals --------------------------------------------------------------------------------------------------------

def verdict(ok: bool | None) -> str:
    return "not measured" if ok is None else ("**pass**" if ok else "**FAIL**")


def goal_overhead(results: dict[str, Any]) -> list[list[str]]:
    data = results.get("train_overhead", {})
    if "results" not in data:
        return [["Harness overhead <= 5% over bare SB3 (item 2)", "-", verdict(None)]]
    pairs = {p["slow"] + "/" + p["bare"]: p for p in data["results"]["pairings"]}
    rows = []
    for key, label in (("harness/sb3", "Harness overhead <= 5% over the bare SB3 DQN script (item 2)"),
                       ("harness/paper", "... the harness's bookkeeping alone: vs bare PaperDQN")):
        value = pairs[key]["overhead_percent"]
        rows.append([label, f"{value:+.1f}%", verdict(value <= 5.0)])
    return rows


def goal_speedup(results: dict[str, Any]) -> list[list[str]]:
    data = results.get("sweep_scaling", {})
    if "results" not in data:
        return [["2-worker sweep speed-up >= 1.8x (item 3)", "-", verdict(None)]]
    value = data["results"]["speedup"]["median"]
    return [[f"{data['results']['workers']}-worker sweep speed-up >= 1.8x (item 3)", f"{value:.2f}x",
             verdict(value >= 1.8)]]


def goal_env(results: dict[str, Any]) -> list[list[str]]:
    data = results.get("env_speed", {})
    records = [r for r in data.get("results", []) if r["mode"] == "make" and r["ratio_to_baseline"] is not None
               and r["env_id"].startswith("GridNav")]
    if not records:
        return [["Environment >= 30x Minigrid's step rate (item 1)", "-", verdict(None)]]
    worst = min(records, key=lambda r: r["ratio_to_baseline"])
    return [["Environment >= 30x Minigrid's step rate (item 1; `gymnasium.make`, slowest GridNav case)",
             f"{worst['ratio_to_baseline']:.1f}x ({worst['name']})", verdict(worst["ratio_to_baseline"] >= 30)]]


def goal_sweep_m1(results: dict[str, Any]) -> list[list[str]]:
    label = "`make sweep-m1` (5 rows x 5 seeds) within 10 min (item 4)"
    records = [r for r in results.get("end_to_end", {}).get("results", []) if r["target"] == "sweep-m1"]
    if not records:
        return [[label, "-", verdict(None)]]
    r = records[0]
    seconds = r["wall_seconds"] if r["wall_seconds"] is not None else r["sweep_wall_seconds"]
    if seconds is None:
        return [[label, "-", verdict(None)]]
    shown = f"{seconds / 60:.1f} min ({r['source']})"
    if r["notes"]:
        return [[label, f"{shown}; {'; '.join(r['notes'])}", "unclear: not a full run at committed settings"]]
    return [[label, shown, verdict(seconds <= 600)]]


def goal_rss(results: dict[str, Any]) -> list[list[str]]:
    data = results.get("memory", {})
    if "results" not in data:
        return [["Peak RSS per worker < 600 MB (item 6)", "-", verdict(None)]]
    train, sweep = data["results"]["train"], data["results"]["sweep"]
    peak = max(train["ru_maxrss_mb"], sweep["max_worker_peak_mb"])
    return [["Peak RSS per worker < 600 MB (item 6; `harness train` and every sweep worker)",
             f"{peak:.1f} MB (full buffer: ~{train['estimated_full_buffer_peak_mb']:.1f} MB)", verdict(peak < 600)]]


def goal_batched(results: dict[str, Any]) -> list[list[str]]:
    data = results.get("batched", {})
    label = "Batched engine >= 5x the SB3 engine per core at B = 25"
    rows = {r["runs"]: r for r in data.get("results", []) if r["variant"] == "batched"}
    sb3 = [r for r in data.get("results", []) if r["variant"] == "sb3"]
    if 25 not in rows or not sb3:
        return [[label, "-", verdict(None)]]
    value = rows[25]["rate_cpu"] / sb3[0]["rate_cpu"]
    return [[label, f"{value:.1f}x", verdict(value >= 5.0)]]


def goals(results: dict[str, Any]) -> list[str]:
    rows = [*goal_overhead(results), *goal_speedup(results), *goal_env(results), *goal_sweep_m1(results),
            *goal_rss(results), *goal_batched(results)]
    return md_table(["goal", "measured", "verdict"], rows)


# --- the document -------------------------------------------------------------------------------------------------

def where_section(out: Path) -> list[str]:
    """The existing ``## Where the time goes`` section of ``out`` (up to the next ``## ``), or the placeholder."""
    if out.exists():
        lines = out.read_text(encoding="utf-8").splitlines()
        if WHERE_HEADING in lines:
            start = lines.index(WHERE_HEADING)
            end = next((i for i in range(start + 1, len(lines)) if lines[i].startswith("## ")), len(lines))
            return [line.rstrip() for line in lines[start:end]]
    return [WHERE_HEADING, "", WHERE_PLACEHOLDER]


def git_commit() -> str:
    try:
        head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=REPO, capture_output=True, text=True,
                              check=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=REPO,
                               capture_output=True, text=True, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
    return f"{head}{' (with uncommitted changes)' if dirty else ''}"


def machine_lines(info: dict[str, Any], load_end: list[float] | None) -> list[str]:
    libs = ", ".join(f"{k} {info[k]}" for k in ("python", "torch", "stable_baselines3", "gymnasium", "numpy",
                                                 "optuna", "minigrid") if k in info)
    ram = f"{info['ram_gib']:.1f} GiB" if info.get("ram_gib") else "unknown"
    load = " -> ".join(f"{a[0]:.2f}" for a in (info.get("loadavg_at_start"), load_end) if a)
    return [f"- cores (nproc): {info['nproc']}; CPU: {info['cpu']}; RAM: {ram}; {info['system']} {info['machine']}",
            f"- 1-minute load average, start -> end: {load or 'unknown'}", f"- {libs}", f"- git: {git_commit()}"]


def render(results: dict[str, Any], args: argparse.Namespace, info: dict[str, Any], started: datetime.datetime,
           seconds: float) -> str:
    load_end = list(os.getloadavg()) if hasattr(os, "getloadavg") else None
    title = "# Benchmarks" + (" (QUICK CHECK: tiny settings, the numbers mean nothing)" if args.quick else "")
    lines = [title, "", f"Written by `{shown_python()} bench/run_all.py{' --quick' if args.quick else ''}"
             f"{' --full' if args.full else ''}` (`make bench`) on {started.isoformat(timespec='seconds')}, in "
             f"{seconds / 60:.1f} min. Every figure is measured side by side in this one run; medians with their "
             "spread (min-max) over the repeats.", "", "## Machine", "", *machine_lines(info, load_end), "",
             "## Goals", "", *goals(results), ""]
    png = os.path.relpath(png_path(args), args.out.parent)
    for bench in BENCHES:
        if bench.name not in results:
            continue
        data = results[bench.name]
        lines += [f"## {bench.item}", "", f"Command: `{data['shown_command']}` ({data['bench_seconds']:.0f} s)", ""]
        if "error" in data:
            lines += [f"**Failed**: {data['error']}", ""]
            continue
        section = SECTIONS[bench.name]
        lines += [*(section(data, png) if bench.name == "growth" else section(data)), ""]
    lines += [*where_section(args.out), ""]
    return "\n".join(lines)


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    parser = arg_parser(__doc__)
    parser.add_argument("--quick", action="store_true", help="tiny settings, to check that everything runs")
    parser.add_argument("--full", action="store_true", help="also time make sweep-m1 / sweep-m2 live")
    parser.add_argument("--out", type=Path, default=REPO / "BENCHMARKS.md",
                        help="Markdown file (default BENCHMARKS.md)")
    parser.add_argument("--only", nargs="+", choices=[b.name for b in BENCHES], help="run only these benchmarks")
    parser.add_argument("--json-dir", type=Path, help="keep every benchmark's JSON here (default: a temporary folder)")
    args = parser.parse_args(argv)
    args.out = args.out.resolve()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    return args


def run_benches(args: argparse.Namespace, json_dir: Path) -> dict[str, Any]:
    results = {}
    for bench in BENCHES:
        if args.only and bench.name not in args.only:
            continue
        results[bench.name] = run_bench(bench, bench_args(bench, args), json_dir / f"{bench.name}.json")
    return results


def main(argv: Sequence[str] | None = None) -> int:
    args = parse_args(argv)
    started = datetime.datetime.now(datetime.UTC)
    info = machine()
    clock = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="bench-all-") as tmp:
        json_dir = args.json_dir.resolve() if args.json_dir else Path(tmp)
        json_dir.mkdir(parents=True, exist_ok=True)
        results = run_benches(args, json_dir)
    seconds = time.perf_counter() - clock
    text = render(results, args, info, started, seconds)
    args.out.write_text(text, encoding="utf-8")
    failed = [name for name, data in results.items() if "error" in data]
    print(f"\nwrote {args.out} after {seconds / 60:.1f} min" + (f"; failed: {', '.join(failed)}" if failed else ""))
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
