"""``harness analyze <analysis>``: the command line of `harness.reports`, one subcommand per report.

``audit``, ``sota``, ``ablation``, ``crosscheck``, ``crosscheck-reference`` and ``tuned-configs`` take the options
their scripts (``results/*.py``, ``python -m harness.crosscheck``) took before the single validation. The analysis
modules are
imported only when their subcommand runs: they import matplotlib and scipy, which every other ``harness`` command
can do without.
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path
from typing import Any

from harness.core.metrics import CONVERGENCE_DEFINITIONS


def add_parser(commands: Any) -> None:
    """Add ``analyze`` and its subcommands to the ``harness`` command line's subparsers ``commands``."""
    analyze = commands.add_parser("analyze", help="write a report across sweep folders (results/)")
    which = analyze.add_subparsers(dest="analysis", required=True)
    _audit_parser(which)
    _sota_parser(which)
    _ablation_parser(which)
    _crosscheck_parsers(which)
    _tuned_configs_parser(which)
    _engines_parser(which)
    _dynamic_parser(which)


def run(args: argparse.Namespace) -> int:
    """Run the ``harness analyze`` subcommand that ``args`` names; its exit code."""
    return args.analyze(args)


def _storage_option(p: Any) -> None:
    """``--storage URL``: the studies' storage, for sweep folders whose ``sweep.json`` names a server (which is
    opened only when the user confirms it: `harness.sweep.sweep_folder.storage_to_open`)."""
    p.add_argument("--storage", default=None, help="the studies' storage URL, where sweep.json names a server "
                   "(opened only when you confirm it: this, or GRIDNAV_STORAGE naming the same server)")


# --- audit ---------------------------------------------------------------------------------------------------


def _audit_parser(which: Any) -> None:
    p = which.add_parser("audit", help="every convergence definition for every cell -> results/audit.md",
                         description="The reproduction audit's report: every convergence definition for every cell "
                                     "of the "
                                     "audit sweeps -> results/audit.md.")
    p.add_argument("audits", nargs="*", type=Path, help="stage-1 audit sweep folders (one per map)")
    p.add_argument("--grid", nargs="*", type=Path, default=[], help="stage-2 grid sweep folders")
    p.add_argument("--tables", nargs="*", type=Path, default=[], help="Tables 3/4 re-run, closest choices")
    p.add_argument("--qlearning-tables", nargs="*", type=Path, default=[],
                   help="Tables 3/4 with the learning rate read as tabular Q-learning's alpha")
    p.add_argument("--definition", default=None,
                   help="definition for --tables (default: the one each re-run's config names)")
    p.add_argument("--out", type=Path, default=Path("results/audit.md"))
    p.add_argument("--note", default=None, help="a paragraph on how this run was made, printed under the title")
    p.set_defaults(analyze=_audit)


def _audit(args: argparse.Namespace) -> int:
    from harness.reports.audit import write_audit

    out = write_audit(args.out, args.audits, args.grid, args.tables, args.qlearning_tables, args.definition,
                      args.note)
    print(f"wrote {out}")
    return 0


# --- sota ----------------------------------------------------------------------------------------------------


def _sota_parser(which: Any) -> None:
    p = which.add_parser("sota", help="the paper's learner against SB3 baselines -> results/sota.md",
                         description="The state-of-the-art comparison's report: the paper's learner against SB3 "
                                     "and "
                                     "sb3-contrib baselines -> results/sota.md.")
    p.add_argument("sweeps", nargs="+", type=Path, help="sweep folders of sweeps/sota-m*.yaml")
    p.add_argument("--tuned", nargs="*", type=Path, default=[],
                   help="sweep folders of sweeps/sota-tuned-m*.yaml, one per map in the same order")
    p.add_argument("--tuning", nargs="*", type=Path, default=[],
                   help="harness tune folders of sweeps/tune-sota/*.yaml, for the table of how each was tuned")
    p.add_argument("--definition", default="greedy_window", choices=sorted(CONVERGENCE_DEFINITIONS))
    p.add_argument("--out", type=Path, default=Path("results/sota.md"))
    p.add_argument("--note", default="", help="a sentence on how the runs were made")
    p.set_defaults(analyze=_sota)


def _sota(args: argparse.Namespace) -> int:
    from harness.reports.sota import write_sota

    out = write_sota(args.out, args.sweeps, args.tuned, args.tuning, args.definition, args.note)
    print(f"wrote {out}")
    return 0


# --- ablation ------------------------------------------------------------------------------------------------


def _ablation_parser(which: Any) -> None:
    p = which.add_parser("ablation", help="the ablation and robustness sweeps -> results/ablation.md",
                         description="The ablation report: results/ablation.md from the ablation and "
                                     "robustness sweeps.")
    p.add_argument("--runs", default="runs", type=Path)
    p.add_argument("--out", default=Path("results") / "ablation.md", type=Path)
    _storage_option(p)
    p.set_defaults(analyze=_ablation)


def _ablation(args: argparse.Namespace) -> int:
    from harness.reports.ablation import write_ablation

    print(f"wrote {write_ablation(args.runs, args.out, args.storage)}")
    return 0


# --- crosscheck ----------------------------------------------------------------------------------------------


def _crosscheck_parsers(which: Any) -> None:
    ref = which.add_parser("crosscheck-reference", help="run a reference learner on seeds 0 .. n-1",
                           description="Run a reference learner (tests/reference/) on seeds 0 .. n-1, each seed "
                                       "writing OUT/seed-<s>.csv.")
    ref.add_argument("script", type=Path)
    ref.add_argument("--env-id", required=True)
    ref.add_argument("--seeds", type=int, required=True)
    ref.add_argument("--out", type=Path, required=True)
    ref.add_argument("--episodes", type=int, default=None, help="the script's episode budget (default: its own)")
    ref.add_argument("--workers", type=_workers, default=1, help="processes at a time, or 'auto' for the usable cores")
    ref.set_defaults(analyze=_crosscheck_reference)
    rep = which.add_parser("crosscheck", help="harness vs reference learners -> results/crosscheck.md",
                           description="The cross-check report: each of the paper's learners beside an "
                                       "implementation that shares none of its code.")
    rep.add_argument("pairs", nargs="+", type=_pair, help="NAME=SWEEP_DIR,REFERENCE_DIR")
    rep.add_argument("--out", type=Path, default=Path("results/crosscheck.md"))
    rep.add_argument("--figure", type=Path, default=Path("results/figures/crosscheck.png"))
    rep.add_argument("--command-line", default="make crosscheck", help="the command to name in the report")
    rep.add_argument("--findings", type=Path, default=None,
                     help="a Markdown file of what was found, printed under the verdicts")
    rep.set_defaults(analyze=_crosscheck)


def _pair(text: str) -> Any:
    """``NAME=SWEEP_DIR,REFERENCE_DIR`` as a `harness.reports.crosscheck.Pair`."""
    from harness.reports.crosscheck import Pair

    name, _, folders = text.partition("=")
    harness_dir, _, reference_dir = folders.partition(",")
    if not (name and harness_dir and reference_dir):
        raise argparse.ArgumentTypeError(f"expected NAME=SWEEP_DIR,REFERENCE_DIR, got {text!r}")
    return Pair(name, Path(harness_dir), Path(reference_dir))


def _workers(text: str) -> int:
    """``--workers`` of the references: a number >= 1, or ``auto`` for the cores this process may use."""
    if text == "auto":
        return len(os.sched_getaffinity(0))
    if not text.isdigit() or int(text) < 1:
        raise argparse.ArgumentTypeError(f"expected a number >= 1 or 'auto', got {text!r}")
    return int(text)


def _crosscheck_reference(args: argparse.Namespace) -> int:
    from harness.reports.crosscheck import run_reference

    run_reference(args.script, args.env_id, args.seeds, args.out, args.workers, args.episodes)
    return 0


def _crosscheck(args: argparse.Namespace) -> int:
    from harness.reports.crosscheck import report

    findings = args.findings.read_text(encoding="utf-8").strip() if args.findings else ""
    report(args.pairs, args.out, args.figure, args.command_line, findings)
    return 0


# --- tuned configs -------------------------------------------------------------------------------------------


def _tuned_configs_parser(which: Any) -> None:
    p = which.add_parser("tuned-configs", help="the tuned learners' configs -> experiments/sota/tuned/",
                         description="The state-of-the-art comparison's tuned learners' experiment configs, "
                                     "from each learner's "
                                     "harness tune search.")
    p.add_argument("specs", nargs="+", type=Path, help="tuning specs (sweeps/tune-sota/*.yaml)")
    p.add_argument("--runs", type=Path, default=Path("runs"), help="where the tuning folders are")
    p.add_argument("--out", type=Path, default=Path("experiments/sota/tuned"))
    p.set_defaults(analyze=_tuned_configs)


def _tuned_configs(args: argparse.Namespace) -> int:
    from harness.reports.tuned_configs import write_tuned_configs

    for spec_path in args.specs:
        for path in write_tuned_configs(spec_path, args.runs, args.out):
            print(f"wrote {path}")
    return 0


# --- engines -------------------------------------------------------------------------------------------------


def _engines_parser(which: Any) -> None:
    p = which.add_parser("engines", help="the SB3 engine against the batched engine -> results/engines.md",
                         description="The engine comparison: convergence of the same configs and seeds on the SB3 "
                                     "and "
                                     "the batched engine (Kaplan-Meier, log-rank) -> results/engines.md.")
    p.add_argument("pairs", nargs="+", metavar="LABEL=SB3_DIR,BATCHED_DIR",
                   help="a label and the two sweep folders of one config")
    p.add_argument("--out", type=Path, default=Path("results/engines.md"))
    p.add_argument("--note", default="", help="a paragraph on how the runs were made (command, machine)")
    _storage_option(p)
    p.set_defaults(analyze=_engines)


def _engines(args: argparse.Namespace) -> int:
    from harness.reports.engine_comparison import parse_pair, write_engines

    out = write_engines(args.out, [parse_pair(text) for text in args.pairs], args.note, args.storage)
    print(f"wrote {out}")
    return 0


# --- dynamic -------------------------------------------------------------------------------------------------


def _dynamic_parser(which: Any) -> None:
    p = which.add_parser("dynamic", help="moving obstacles and unseen maps -> results/dynamic.md",
                         description="The dynamic report: the comparison's learners on the dynamic maps and "
                                     "on "
                                     "held-out maps -> results/dynamic.md, its figures and GIFs.")
    p.add_argument("sweeps", nargs="+", type=Path, help="sweep folders of sweeps/dynamic-m*.yaml")
    p.add_argument("--generalise", type=Path, default=None, help="sweep folder of sweeps/dynamic-generalise.yaml")
    p.add_argument("--definition", default="greedy_window", choices=sorted(CONVERGENCE_DEFINITIONS))
    p.add_argument("--out", type=Path, default=Path("results/dynamic.md"))
    p.add_argument("--command-line", default="make dynamic", help="the command to name in the report")
    p.add_argument("--wall-seconds", type=float, default=None, help="the command's wall time, for the report")
    p.add_argument("--note", default="", help="a paragraph on how the runs were made")
    p.set_defaults(analyze=_dynamic)


def _dynamic(args: argparse.Namespace) -> int:
    from harness.reports.dynamic import write_dynamic

    out = write_dynamic(args.out, args.sweeps, args.generalise, args.definition, args.command_line, args.note,
                        args.wall_seconds)
    print(f"wrote {out}")
    return 0
