"""The ``harness`` command line: ``train``, ``check`` (and ``sweep``, ``report`` where installed)."""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence

from harness.errors import ConfigError


def _overrides(pairs: Sequence[str] | None) -> dict:
    from harness.config import parse_override

    return dict(parse_override(p) for p in pairs or ())


def _cmd_train(args: argparse.Namespace) -> int:
    from harness.train import train

    result = train(args.config, seed=args.seed, out=args.out, overrides=_overrides(args.set))
    s = result.summary
    greedy = {k: v for k, v in s["final_greedy"].items() if k != "path"}
    print(f"{result.run_dir}: convergence_episode={s['convergence_episode']} episodes={s['episodes']} "
          f"timesteps={s['timesteps']} final_greedy={json.dumps(greedy)} optimal={json.dumps(s['optimal'])} "
          f"wall_seconds={s['wall_seconds']} fps={s['fps']}{' DIVERGED' if s['diverged'] else ''}")
    return 0


def _cmd_check(args: argparse.Namespace) -> int:
    from harness.train import resolve

    config, _ = resolve(args.config, args.seed, _overrides(args.set))
    sys.stdout.write(config.to_yaml())
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="harness", description="Experiment harness for grid-world path planning.")
    sub = parser.add_subparsers(dest="command", required=True)
    for name, helptext in (("train", "train one run from a YAML config"),
                           ("check", "validate a config and print the resolved config")):
        p = sub.add_parser(name, help=helptext)
        p.add_argument("config", help="experiment config (YAML)")
        p.add_argument("--seed", type=int, default=None, help="seed (overrides the config's seed)")
        p.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a dotted key (repeatable)")
        if name == "train":
            p.add_argument("--out", default=None, help="run folder (default runs/<name>/seed-<N>/)")
    _add_optional_commands(sub)
    return parser


def _add_optional_commands(sub: argparse._SubParsersAction) -> None:
    """Commands of later parts of the harness (sweep, report, tune) register themselves here."""
    try:
        from harness import sweep_cli
    except ImportError:
        return
    sweep_cli.add_commands(sub)


COMMANDS = {"train": _cmd_train, "check": _cmd_check}


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point; a user error prints one ``error: FILE: KEY: ...`` line and returns 2."""
    args = build_parser().parse_args(argv)
    handler = COMMANDS.get(args.command) or args.handler
    try:
        return handler(args)
    except ConfigError as exc:
        print(exc.line(), file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
