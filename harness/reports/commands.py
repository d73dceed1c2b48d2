"""``harness analyze <analysis>``: the command line of `harness.reports`, one subcommand per report.

`ANALYSES` is the one table of the subcommands: each entry's name, help, description, arguments and handler;
`add_parser` builds the subparsers from it. The analysis modules are imported only when their subcommand runs:
they import matplotlib and scipy, which every other ``harness`` command can do without.
"""

from __future__ import annotations

import argparse
import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from harness.core.metrics import CONVERGENCE_DEFINITIONS


@dataclass(frozen=True)
class Arg:
    """One argument of a subcommand: the names and keywords of ``argparse``'s ``add_argument``."""

    names: tuple[str, ...]
    options: dict[str, Any]


def arg(*names: str, **options: Any) -> Arg:
    """An `Arg` as ``add_argument`` would take it: ``arg("--out", type=Path)``."""
    return Arg(names, options)


@dataclass(frozen=True)
class Analysis:
    """One ``harness analyze`` subcommand: its name, one-line help, description (``--help``), arguments, and the
    handler that runs it on the parsed arguments and returns the exit code."""

    name: str
    help: str
    description: str
    arguments: tuple[Arg, ...]
    handler: Callable[[argparse.Namespace], int]


# --- argument types ------------------------------------------------------------------------------------------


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


#: ``--storage URL``: the studies' storage, for sweep folders whose ``sweep.json`` names a server (opened only
#: when the user confirms it: `harness.sweep.sweep_folder.storage_to_open`).
STORAGE = arg("--storage", default=None, help="the studies' storage URL, where sweep.json names a server (opened "
              "only when you confirm it: this, or GRIDNAV_STORAGE naming the same server)")
#: ``--definition`` of the reports that judge every learner by one convergence definition.
DEFINITION = arg("--definition", default="greedy_window", choices=sorted(CONVERGENCE_DEFINITIONS))


# --- handlers ------------------------------------------------------------------------------------------------


def _wrote(path: Path) -> int:
    print(f"wrote {path}")
    return 0


def _audit(args: argparse.Namespace) -> int:
    from harness.reports.audit import write_audit

    return _wrote(write_audit(args.out, args.audits, args.grid, args.tables, args.qlearning_tables, args.definition,
                              args.note))


def _sota(args: argparse.Namespace) -> int:
    from harness.reports.sota import write_sota

    return _wrote(write_sota(args.out, args.sweeps, args.tuned, args.tuning, args.definition, args.note))


def _ablation(args: argparse.Namespace) -> int:
    from harness.reports.ablation import write_ablation

    return _wrote(write_ablation(args.runs, args.out, args.storage))


def _crosscheck_reference(args: argparse.Namespace) -> int:
    from harness.reports.crosscheck import run_reference

    run_reference(args.script, args.env_id, args.seeds, args.out, args.workers, args.episodes)
    return 0


def _crosscheck(args: argparse.Namespace) -> int:
    from harness.reports.crosscheck import report

    findings = args.findings.read_text(encoding="utf-8").strip() if args.findings else ""
    report(args.pairs, args.out, args.figure, args.command_line, findings)
    return 0


def _tuned_configs(args: argparse.Namespace) -> int:
    from harness.reports.tuned_configs import write_tuned_configs

    for spec_path in args.specs:
        for path in write_tuned_configs(spec_path, args.runs, args.out):
            _wrote(path)
    return 0


def _engines(args: argparse.Namespace) -> int:
    from harness.reports.engine_comparison import parse_pair, write_engines

    return _wrote(write_engines(args.out, [parse_pair(text) for text in args.pairs], args.note, args.storage))


def _dynamic(args: argparse.Namespace) -> int:
    from harness.reports.dynamic import write_dynamic

    return _wrote(write_dynamic(args.out, args.sweeps, args.generalise, args.definition, args.command_line,
                                args.note, args.wall_seconds))


# --- the table -----------------------------------------------------------------------------------------------


#: Every ``harness analyze`` subcommand, in the order ``--help`` lists them.
ANALYSES: tuple[Analysis, ...] = (
    Analysis("audit", "every convergence definition for every cell -> results/audit.md",
             "The reproduction audit's report: every convergence definition for every cell of the audit sweeps -> "
             "results/audit.md.", (
                 arg("audits", nargs="*", type=Path, help="stage-1 audit sweep folders (one per map)"),
                 arg("--grid", nargs="*", type=Path, default=[], help="stage-2 grid sweep folders"),
                 arg("--tables", nargs="*", type=Path, default=[], help="Tables 3/4 re-run, closest choices"),
                 arg("--qlearning-tables", nargs="*", type=Path, default=[],
                     help="Tables 3/4 with the learning rate read as tabular Q-learning's alpha"),
                 arg("--definition", default=None,
                     help="definition for --tables (default: the one each re-run's config names)"),
                 arg("--out", type=Path, default=Path("results/audit.md")),
                 arg("--note", default=None, help="a paragraph on how this run was made, printed under the title")),
             _audit),
    Analysis("sota", "the paper's learner against SB3 baselines -> results/sota.md",
             "The state-of-the-art comparison's report: the paper's learner against SB3 and sb3-contrib baselines -> "
             "results/sota.md.", (
                 arg("sweeps", nargs="+", type=Path, help="sweep folders of sweeps/sota-m*.yaml"),
                 arg("--tuned", nargs="*", type=Path, default=[],
                     help="sweep folders of sweeps/sota-tuned-m*.yaml, one per map in the same order"),
                 arg("--tuning", nargs="*", type=Path, default=[],
                     help="harness tune folders of sweeps/tune-sota/*.yaml, for the table of how each was tuned"),
                 DEFINITION,
                 arg("--out", type=Path, default=Path("results/sota.md")),
                 arg("--note", default="", help="a sentence on how the runs were made")),
             _sota),
    Analysis("ablation", "the ablation and robustness sweeps -> results/ablation.md",
             "The ablation report: results/ablation.md from the ablation and robustness sweeps.", (
                 arg("--runs", default="runs", type=Path),
                 arg("--out", default=Path("results") / "ablation.md", type=Path),
                 STORAGE),
             _ablation),
    Analysis("crosscheck-reference", "run a reference learner on seeds 0 .. n-1",
             "Run a reference learner (tests/reference/) on seeds 0 .. n-1, each seed writing OUT/seed-<s>.csv.", (
                 arg("script", type=Path),
                 arg("--env-id", required=True),
                 arg("--seeds", type=int, required=True),
                 arg("--out", type=Path, required=True),
                 arg("--episodes", type=int, default=None, help="the script's episode budget (default: its own)"),
                 arg("--workers", type=_workers, default=1,
                     help="processes at a time, or 'auto' for the usable cores")),
             _crosscheck_reference),
    Analysis("crosscheck", "harness vs reference learners -> results/crosscheck.md",
             "The cross-check report: each of the paper's learners beside an implementation that shares none of its "
             "code.", (
                 arg("pairs", nargs="+", type=_pair, help="NAME=SWEEP_DIR,REFERENCE_DIR"),
                 arg("--out", type=Path, default=Path("results/crosscheck.md")),
                 arg("--figure", type=Path, default=Path("results/figures/crosscheck.png")),
                 arg("--command-line", default="make crosscheck", help="the command to name in the report"),
                 arg("--findings", type=Path, default=None,
                     help="a Markdown file of what was found, printed under the verdicts")),
             _crosscheck),
    Analysis("tuned-configs", "the tuned learners' configs -> experiments/sota/tuned/",
             "The state-of-the-art comparison's tuned learners' experiment configs, from each learner's harness "
             "tune search.", (
                 arg("specs", nargs="+", type=Path, help="tuning specs (sweeps/tune-sota/*.yaml)"),
                 arg("--runs", type=Path, default=Path("runs"), help="where the tuning folders are"),
                 arg("--out", type=Path, default=Path("experiments/sota/tuned"))),
             _tuned_configs),
    Analysis("engines", "the SB3 engine against the batched engine -> results/engines.md",
             "The engine comparison: convergence of the same configs and seeds on the SB3 and the batched engine "
             "(Kaplan-Meier, log-rank) -> results/engines.md.", (
                 arg("pairs", nargs="+", metavar="LABEL=SB3_DIR,BATCHED_DIR",
                     help="a label and the two sweep folders of one config"),
                 arg("--out", type=Path, default=Path("results/engines.md")),
                 arg("--note", default="", help="a paragraph on how the runs were made (command, machine)"),
                 STORAGE),
             _engines),
    Analysis("dynamic", "moving obstacles and unseen maps -> results/dynamic.md",
             "The dynamic report: the comparison's learners on the dynamic maps and on held-out maps -> "
             "results/dynamic.md, its figures and GIFs.", (
                 arg("sweeps", nargs="+", type=Path, help="sweep folders of sweeps/dynamic-m*.yaml"),
                 arg("--generalise", type=Path, default=None, help="sweep folder of sweeps/dynamic-generalise.yaml"),
                 DEFINITION,
                 arg("--out", type=Path, default=Path("results/dynamic.md")),
                 arg("--command-line", default="make dynamic", help="the command to name in the report"),
                 arg("--wall-seconds", type=float, default=None, help="the command's wall time, for the report"),
                 arg("--note", default="", help="a paragraph on how the runs were made")),
             _dynamic),
)


def add_parser(commands: Any) -> None:
    """Add ``analyze`` and one subparser per entry of `ANALYSES` to the ``harness`` command line's subparsers
    ``commands``."""
    analyze = commands.add_parser("analyze", help="write a report across sweep folders (results/)")
    which = analyze.add_subparsers(dest="analysis", required=True)
    for analysis in ANALYSES:
        parser = which.add_parser(analysis.name, help=analysis.help, description=analysis.description)
        for argument in analysis.arguments:
            parser.add_argument(*argument.names, **argument.options)
        parser.set_defaults(analyze=analysis.handler)


def run(args: argparse.Namespace) -> int:
    """Run the ``harness analyze`` subcommand that ``args`` names; its exit code."""
    return args.analyze(args)
