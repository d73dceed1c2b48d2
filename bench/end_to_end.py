"""End to end: wall seconds of ``make smoke``, ``make sweep-m1`` and ``make sweep-m2`` at their committed settings.

``make smoke`` is timed live. ``make sweep-m1`` / ``make sweep-m2`` (about 10 minutes each) are timed live only with
``--full``; without it the figure is the one the last completed sweep recorded in ``runs/<name>/timing.json``
(``started``, ``finished``, ``wall_seconds``, ``workers``, ``runs``, ``complete``, ``failed``, written by ``harness
sweep``): the sweep alone, without the ``harness report`` step of the make target. A recorded figure is flagged
when the sweep ran with overrides or another seed count than the spec's (``sweep.json``), was incomplete, or was a
resumption (some run's ``summary.json`` is older than the invocation's ``started``); with no such file it is
"not measured".

A live target runs in a fresh temporary copy of the repository's top level made of symbolic links (the same
``.venv``, ``Makefile``, specs and code), so that ``runs/`` starts empty there: a sweep never resumes finished
trials, and the repository's own ``runs/`` is left alone.

Usage::

    python bench/end_to_end.py [--full] [--targets smoke sweep-m1 sweep-m2] [--json PATH]
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import sys
import tempfile
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import yaml
from benchlib import REPO, add_tail, arg_parser, finish, timed_run

#: make target -> (sweep spec, sweep folder name under runs/).
TARGETS = {"smoke": ("sweeps/smoke.yaml", "smoke"), "sweep-m1": ("sweeps/m1.yaml", "sweep-m1"),
           "sweep-m2": ("sweeps/m2.yaml", "sweep-m2")}
#: Targets too long to run without --full.
LONG = ("sweep-m1", "sweep-m2")
#: Top-level entries not linked into the scratch copy.
SKIP = {"runs", ".git", ".pytest_cache", ".ruff_cache"}


def scratch_tree(folder: Path) -> Path:
    """``folder`` filled with a symbolic link to every top-level entry of the repository except ``runs/``."""
    for entry in REPO.iterdir():
        if entry.name not in SKIP:
            os.symlink(entry, folder / entry.name)
    return folder


def run_live(target: str, timeout: float) -> dict[str, Any]:
    """Time ``make TARGET`` in a scratch copy; also read the sweep's own ``timing.json`` there."""
    with tempfile.TemporaryDirectory(prefix="bench-e2e-") as tmp:
        tree = scratch_tree(Path(tmp))
        seconds, _ = timed_run(["make", target], cwd=tree, timeout=timeout)
        timing = read_timing(tree / "runs" / TARGETS[target][1])
    return {"target": target, "source": "live", "wall_seconds": seconds,
            "sweep_wall_seconds": timing.get("wall_seconds") if timing else None,
            "workers": timing.get("workers") if timing else None, "runs": timing.get("runs") if timing else None,
            "notes": []}


def read_timing(sweep_dir: Path) -> dict[str, Any] | None:
    path = sweep_dir / "timing.json"
    if not path.exists():
        return None
    return json.loads(path.read_text(encoding="utf-8"))


def recorded_notes(target: str, sweep_dir: Path, timing: dict[str, Any]) -> list[str]:
    """Why a recorded time may not be the committed full sweep's (empty when nothing is wrong)."""
    notes = []
    if timing.get("complete") != timing.get("runs") or timing.get("failed"):
        notes.append(f"incomplete: {timing.get('complete')}/{timing.get('runs')} complete, "
                     f"{timing.get('failed')} failed")
    meta_path = sweep_dir / "sweep.json"
    if meta_path.exists():
        meta = json.loads(meta_path.read_text(encoding="utf-8"))
        spec = yaml.safe_load((REPO / TARGETS[target][0]).read_text(encoding="utf-8"))
        if meta.get("overrides"):
            notes.append(f"ran with overrides {meta['overrides']}")
        if meta.get("seeds") != spec.get("seeds"):
            notes.append(f"ran with {meta.get('seeds')} seeds, the spec has {spec.get('seeds')}")
    started = datetime.datetime.fromisoformat(timing["started"]).timestamp() if "started" in timing else None
    if started is not None:
        older = [p for p in sweep_dir.glob("cell-*/seed-*/summary.json") if p.stat().st_mtime < started]
        if older:
            notes.append(f"resumed: {len(older)} runs finished before this invocation started")
    return notes


def read_recorded(target: str) -> dict[str, Any]:
    sweep_dir = REPO / "runs" / TARGETS[target][1]
    timing = read_timing(sweep_dir)
    if timing is None:
        return {"target": target, "source": "not measured", "wall_seconds": None, "sweep_wall_seconds": None,
                "workers": None, "runs": None, "notes": [f"no {sweep_dir.relative_to(REPO)}/timing.json; "
                                                         "run with --full to time it live"]}
    return {"target": target, "source": f"recorded {timing.get('finished', '?')}", "wall_seconds": None,
            "sweep_wall_seconds": timing.get("wall_seconds"), "workers": timing.get("workers"),
            "runs": timing.get("runs"), "notes": recorded_notes(target, sweep_dir, timing)}


def format_table(records: list[dict[str, Any]]) -> str:
    def seconds(value: float | None) -> str:
        return "-" if value is None else f"{value:,.1f} ({value / 60:.1f} min)"

    lines = [f"{'target':<10}{'make wall s':>20}{'sweep wall s':>20}{'workers':>9}{'runs':>6}  source / notes"]
    for r in records:
        notes = "; ".join([r["source"], *r["notes"]])
        lines.append(f"{r['target']:<10}{seconds(r['wall_seconds']):>20}{seconds(r['sweep_wall_seconds']):>20}"
                     f"{r['workers'] or '-':>9}{r['runs'] or '-':>6}  {notes}")
    return "\n".join(lines)


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    parser = arg_parser(__doc__)
    parser.add_argument("--full", action="store_true", help="also run make sweep-m1 / sweep-m2 live (~10 min each)")
    parser.add_argument("--targets", nargs="+", choices=list(TARGETS), default=list(TARGETS),
                        help="make targets to report (default all three)")
    add_tail(parser, timeout=(3600, "one make target"))
    return parser.parse_args(argv)


def main(argv: Sequence[str] | None = None) -> int:
    args = parse_args(argv)
    print(f"end_to_end: make {' / '.join(args.targets)} at committed settings; "
          f"{'all live' if args.full else 'sweep-m1/m2 from runs/*/timing.json unless --full'}", flush=True)
    records = []
    for target in args.targets:
        live = args.full or target not in LONG
        records.append(run_live(target, args.timeout) if live else read_recorded(target))
        print(f"  {target}: {records[-1]['source']}", flush=True)
    print(format_table(records))
    return finish(args, argv, "end_to_end", "seconds (wall)", {"full": args.full, "targets": args.targets}, records)


if __name__ == "__main__":
    sys.exit(main())
