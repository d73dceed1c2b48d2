"""The ``harness`` command line: ``train``, ``check``, ``sweep``, ``tune``, ``play``, ``report``, ``analyze``,
``import-zoo``, ``export-zoo``, ``list``."""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

from harness.config.errors import ConfigError, os_error_line
from harness.engines import ENGINES

if TYPE_CHECKING:
    from harness.config.schema import ExperimentConfig


def _overrides(pairs: Sequence[str] | None) -> dict:
    from harness.config.loader import parse_override

    return dict(parse_override(p) for p in pairs or ())


def _positive(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError("must be >= 1")
    return value


#: Exit code of a command stopped by SIGINT (128 + 2, as a shell reports it).
EXIT_INTERRUPTED = 130


def _import_gym_packages(args: argparse.Namespace) -> None:
    from harness.core.environment import import_gym_packages

    import_gym_packages(args.gym_packages or ())


def _cmd_train(args: argparse.Namespace) -> int:
    from harness.run.train import TrainingInterrupted, train

    _import_gym_packages(args)
    # A log file, a pipe or CI gets a line every --log-every episodes; a terminal has the progress bar.
    log_every = None if sys.stdout.isatty() else args.log_every
    try:
        result = train(_train_config(args), seed=args.seed, out=args.out, overrides=_overrides(args.set),
                       overwrite=args.overwrite, log_every=log_every, start_from=args.start_from,
                       trust_run_folder=args.trust_run_folder)
    except TrainingInterrupted as stopped:
        s = stopped.result.summary
        kept = (stopped.result.run_dir / "checkpoint.pt").is_file()
        again = "; the same command continues it from its last checkpoint" if kept else ""
        print(f"{stopped.result.run_dir}: interrupted after {s['episodes']} episodes ({s['timesteps']} timesteps); "
              f"its episodes, summary, model and TensorBoard events so far are written{again}", file=sys.stderr)
        return EXIT_INTERRUPTED
    s = result.summary
    greedy = {k: v for k, v in s["final_greedy"].items() if k != "path"}
    print(f"{result.run_dir}: convergence_episode={s['convergence_episode']} episodes={s['episodes']} "
          f"timesteps={s['timesteps']} final_greedy={json.dumps(greedy)} optimal={json.dumps(s['optimal'])} "
          f"wall_seconds={s['wall_seconds']} fps={s['fps']}{' DIVERGED' if s['diverged'] else ''}")
    return 0


def _train_config(args: argparse.Namespace) -> str:
    """``harness train``'s config: the one given, or with ``--from`` alone, that run's own ``config.yaml``."""
    if args.config is not None:
        return args.config
    if args.start_from is None:
        raise ConfigError("harness train", "", "give a CONFIG, or --from RUN_DIR to train that run's config again "
                          "from its weights.")
    return str(Path(args.start_from) / "config.yaml")


def _cmd_check(args: argparse.Namespace) -> int:
    from harness.run.train import resolve

    _import_gym_packages(args)
    config, _ = resolve(args.config, args.seed, _overrides(args.set))
    sys.stdout.write(printed_config(config))
    return 0


def printed_config(config: ExperimentConfig) -> str:
    """The resolved config as ``harness check`` prints it: `ExperimentConfig.to_yaml`'s YAML without the learner
    sections (``dqn:``, ``qlearning:``, ``ppo:`` ...) of the learners other than ``config.algo``, which its run
    does not read. Loading it back gives ``config`` with those sections at their defaults."""
    import yaml

    from harness.config.learner_table import ALGORITHMS

    data = {key: value for key, value in config.model_dump(mode="json").items()
            if key not in ALGORITHMS or key == config.algo}
    return yaml.safe_dump(data, sort_keys=False)


def build_parser() -> argparse.ArgumentParser:
    from harness import __version__
    from harness.reports.commands import add_parser as add_analyze_parser

    parser = argparse.ArgumentParser(prog="harness", description="Experiment harness for grid-world path planning.")
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    sub = parser.add_subparsers(dest="command", required=True)
    for name, helptext in (("train", "train one run from a YAML config"),
                           ("check", "validate a config and print the resolved config")):
        p = sub.add_parser(name, help=helptext)
        p.add_argument("config", nargs="?" if name == "train" else None,
                       help="experiment config: a YAML file or a built-in name (harness list)"
                       + (" (default with --from: that run's config)" if name == "train" else ""))
        p.add_argument("--seed", type=int, default=None, help="seed (overrides the config's seed)")
        p.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a dotted key (repeatable)")
        p.add_argument("--gym-packages", nargs="+", metavar="MODULE", default=None,
                       help="import these modules first, for the environment ids they register")
        if name == "train":
            p.add_argument("--out", default=None, help="run folder (default runs/<name>/seed-<N>/)")
            p.add_argument("--log-every", type=_positive, default=50, metavar="N",
                           help="when stdout is not a terminal, print a line every N episodes (default 50)")
            p.add_argument("--overwrite", action="store_true",
                           help="write into a folder that holds something other than a run of this config and "
                           "seed, or start again a run that holds a checkpoint")
            p.add_argument("--from", dest="start_from", default=None, metavar="RUN_DIR",
                           help="start from the trained weights of this run folder (rl-zoo's --trained-agent)")
            p.add_argument("--trust-run-folder", action="store_true",
                           help="continue from a checkpoint an older harness wrote as a pickle; unpickling runs "
                           "whatever code the file holds: only for folders from a source you trust")
    p = sub.add_parser("sweep", help="run, resume or join a sweep (one Optuna study) and write its trend table")
    p.add_argument("spec", help="sweep spec: a YAML file or a built-in name (harness list)")
    p.add_argument("--seeds", type=int, default=None, help="seeds per cell (default: the spec's)")
    p.add_argument("--workers", type=workers_count, default=1,
                   help="local worker processes, or 'auto' for the usable cores (default 1)")
    p.add_argument("--storage", default=None,
                   help="Optuna storage URL, e.g. postgresql+psycopg2://user@host/db (default: a journal file "
                        "in the sweep folder)")
    p.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a key of every cell's base config")
    p.add_argument("--out", default=None, help="sweep folder (default runs/<name>/)")
    p.add_argument("--engine", choices=ENGINES, default=None,
                   help="sb3: one run per worker at a time; batched: many runs of the paper's DQN per worker at "
                        "once (default: the spec's engine, else sb3)")
    p.add_argument("--batch-size-runs", type=int, default=None, metavar="B",
                   help="batched engine only (with sb3 it is an error): runs per worker (default: as many as fit "
                        "in about 2 GB)")
    p = sub.add_parser("tune", help="Optuna TPE search over a sweep spec's params ranges")
    p.add_argument("spec", help="sweep spec (a YAML file or a built-in name) whose params are ranges {low, high, "
                   "log} or lists")
    p.add_argument("--trials", type=int, required=True, help="finished trials to reach")
    p.add_argument("--seeds", type=int, default=None, help="seeds per trial (default: the spec's)")
    p.add_argument("--workers", type=int, default=1, help="local worker processes (default 1)")
    p.add_argument("--storage", default=None, help="Optuna storage URL (default: a journal file in the folder)")
    p.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a key of the base config")
    p.add_argument("--out", default=None, help="tuning folder (default runs/<name>-tune/)")
    p = sub.add_parser("play", help="roll a run's trained policy out greedily and animate it")
    p.add_argument("run_dir", help="a run folder (with config.yaml and model.zip or qtable.npy)")
    p.add_argument("--episodes", type=int, default=1, help="greedy episodes to roll out (default 1)")
    video = p.add_mutually_exclusive_group()
    video.add_argument("--gif", default=None, metavar="FILE", help="write the animation as a GIF")
    video.add_argument("--mp4", default=None, metavar="FILE", help="write the animation as an MP4 (imageio-ffmpeg)")
    p.add_argument("--trust-run-folder", action="store_true",
                   help="load a model.zip that only SB3's own load reads, which unpickles its data and so runs "
                   "whatever code the file holds: only for folders from a source you trust")
    p = sub.add_parser("report", help="write report.md and figures for a sweep or run folder")
    p.add_argument("dir", help="a sweep folder (runs/<name>/) or a run folder (with summary.json)")
    p.add_argument("--out", default=None, help="folder for a sweep's report, tables and figures (default: the sweep "
                   "folder; another one for a sweep folder on a read-only disk)")
    p.add_argument("--storage", default=None, help="the sweep's study storage URL, when sweep.json names a server "
                   "(which is opened only when you confirm it: this, or GRIDNAV_STORAGE naming the same server)")
    add_analyze_parser(sub)
    p = sub.add_parser("list", help="the built-in experiment configs, sweep specs and maps, by name")
    p.add_argument("section", nargs="?", choices=("experiments", "sweeps", "maps"), default=None,
                   help="list only these (default: all three)")
    p = sub.add_parser("import-zoo", help="one entry of an rl-baselines3-zoo hyperparams file (or a zoo run's "
                       "config.yml) as an experiment config")
    p.add_argument("hyperparams", help="zoo hyperparams file (hyperparams/ppo.yml) or a zoo run's config.yml")
    p.add_argument("--env-id", required=True, help="the config's environment (and the entry taken, unless --entry)")
    p.add_argument("--algo", required=True, help="the zoo's algorithm name (a2c, dqn, ppo, qrdqn, trpo, ars)")
    p.add_argument("--entry", default=None, help="take this entry of the file instead of --env-id's")
    p.add_argument("--name", default=None, help="the config's name (default zoo-ALGO-ENV)")
    p.add_argument("--out", default=None, help="write the config here (default: stdout)")
    p.add_argument("--overwrite", action="store_true", help="replace an existing --out file")
    p = sub.add_parser("export-zoo", help="a config (or a run folder's) as an rl-baselines3-zoo hyperparams file")
    p.add_argument("config", help="an experiment config (YAML) or a run folder")
    p.add_argument("--out", default=None, help="write the hyperparams file here (default: stdout)")
    p.add_argument("--overwrite", action="store_true", help="replace an existing --out file")
    p = sub.add_parser("export-run", help="a finished run folder for rl-baselines3-zoo (its layout) or the Hugging "
                       "Face Hub (a model card folder to push)")
    p.add_argument("run_dir", help="a finished run folder (config.yaml, summary.json, model.zip)")
    target = p.add_mutually_exclusive_group(required=True)
    target.add_argument("--zoo", metavar="DIR", help="the zoo's log folder (enjoy's -f): writes DIR/<algo>/<env>_<n>/")
    target.add_argument("--hub", metavar="DIR", help="a new (or empty) folder: the model, the zoo's files, the card "
                        "README.md, results.json and replay.gif, as a push to the Hub uploads them")
    p.add_argument("--org", default=None, help="--hub: the Hub user or organization the card's commands name")
    p.add_argument("--eval-episodes", type=_positive, default=None, metavar="N",
                   help="--hub: deterministic episodes of the card's mean reward (default 10)")
    return parser


def workers_count(text: str) -> int:
    """``--workers``: a whole number, or ``auto``: the cores this process may run on (its CPU affinity, which
    also reflects ``taskset`` and container CPU sets; the machine's core count where affinity is unknown)."""
    import os

    if text == "auto":
        try:
            return len(os.sched_getaffinity(0))
        except AttributeError:  # not Linux
            return os.cpu_count() or 1
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a whole number or 'auto', not {text!r}") from None


def _cmd_sweep(args: argparse.Namespace) -> int:
    from harness.sweep import Interrupted, run_sweep
    from harness.sweep.storage import SweepError

    try:
        run, final = run_sweep(args.spec, seeds=args.seeds, workers=args.workers, storage=args.storage,
                               overrides=_overrides(args.set), out=args.out, engine=args.engine,
                               batch_runs=args.batch_size_runs)
    except Interrupted as exc:
        print(f"interrupted by {signal_name(exc.signum)}: {_how_far(exc)}; the stopped runs' trials are marked "
              f"failed; resume with: {exc.run.resume_command()}", file=sys.stderr)
        return exc.exit_code
    except SweepError as exc:
        print(f"{exc.line()}; {_how_far(exc)}; resume with: {exc.run.resume_command()}", file=sys.stderr)
        return 1
    total = final.complete + final.failed + final.unfinished
    table = Path(run.sweep_dir) / "trend_table.md"
    if final.finished:
        print(f"{run.sweep_dir}: {final.complete} runs complete, {final.failed} failed; table in {table}")
        print(table.read_text(encoding="utf-8"))
        return 0 if final.failed == 0 else 1
    where = f"table of those runs in {table}" if final.complete else "no run finished, so no table was written"
    print(f"{run.sweep_dir}: {final.complete} runs complete, {final.failed} failed, {final.unfinished} did not "
          f"finish; {where}")
    print(f"error: {run.sweep_dir}: {final.unfinished} of {total} runs did not finish ({final.pending} pending, "
          f"{final.missing} missing: their workers died); resume with: {run.resume_command()}", file=sys.stderr)
    return 1


def _how_far(exc: BaseException) -> str:
    now = getattr(exc, "progress", None)
    if now is None:
        return "the storage cannot tell how many runs finished"
    total = now.complete + now.failed + now.unfinished
    return f"{now.complete} of {total} runs complete, {now.failed} failed, {now.unfinished} left"


def signal_name(signum: int) -> str:
    import signal

    return signal.Signals(signum).name


def _cmd_tune(args: argparse.Namespace) -> int:
    from optuna.trial import TrialState

    from harness.sweep.tune import TuneInterrupted, TuneStorageError, describe, tune
    from harness.sweep.tune_trials import counted

    try:
        tune_dir, study = tune(args.spec, trials=args.trials, seeds=args.seeds, workers=args.workers,
                               storage=args.storage, overrides=_overrides(args.set), out=args.out)
    except TuneInterrupted as exc:
        print(f"interrupted by {signal_name(exc.signum)}: {counted(exc.study)} of {args.trials} trials finished; "
              f"the stopped trials are marked failed; resume with: {_tune_command(args, exc.tune_dir)}",
              file=sys.stderr)
        return exc.exit_code
    except TuneStorageError as exc:
        print(f"{exc.line()}; the trials left running are failed on resume; resume with: "
              f"{_tune_command(args, exc.tune_dir)}", file=sys.stderr)
        return 1
    print(f"{tune_dir}: {describe(study)}")
    if not any(t.state in (TrialState.COMPLETE, TrialState.PRUNED) for t in study.get_trials(deepcopy=False)):
        print(f"error: {tune_dir}: no trial completed (every one failed; tune.csv has each trial's state)",
              file=sys.stderr)
        return 1
    done = counted(study)
    if done < args.trials:
        print(f"error: {tune_dir}: {done} of {args.trials} trials finished (their workers died); resume with: "
              f"{_tune_command(args, tune_dir)}", file=sys.stderr)
        return 1
    return 0


def _tune_command(args: argparse.Namespace, tune_dir: Path | None) -> str:
    """The command that resumes a search (the storage URL with its password masked)."""
    import shlex

    from harness.sweep.urls import mask_url

    words = ["harness", "tune", args.spec, "--trials", str(args.trials), "--workers", str(args.workers)]
    words += ["--seeds", str(args.seeds)] if args.seeds is not None else []
    words += ["--out", str(tune_dir or args.out)] if (tune_dir or args.out) else []
    words += ["--storage", mask_url(args.storage)] if args.storage else []
    for item in args.set or []:
        words += ["--set", item]
    return shlex.join(words)


def _cmd_play(args: argparse.Namespace) -> int:
    from harness.run.play import play

    episodes, best = play(args.run_dir, episodes=args.episodes, gif=args.gif, mp4=args.mp4,
                          trust=args.trust_run_folder)
    for number, episode in enumerate(episodes, start=1):
        path = " ".join("(" + ",".join(str(i) for i in cell) + ")" for cell in episode.path)
        print(f"episode {number}: {episode.outcome}, length {episode.steps}, turns {episode.turns}; "
              f"planner optimum: length {best['path_length']}, turns {best['turns']}")
        print(f"  path: {path}")
    if args.gif or args.mp4:
        print(f"animation: {args.gif or args.mp4}")
    return 0


def _cmd_report(args: argparse.Namespace) -> int:
    from harness.reports.report import write_report

    path = write_report(args.dir, args.out, args.storage)
    print(f"report: {path}")
    return 0


def _cmd_list(args: argparse.Namespace) -> int:
    from harness.config.builtins import listing

    sys.stdout.write(listing(args.section))
    return 0


def _cmd_analyze(args: argparse.Namespace) -> int:
    from harness.reports.commands import run

    return run(args)


def _cmd_import_zoo(args: argparse.Namespace) -> int:
    from harness.zoo.convert import imported_yaml, write_output

    text = imported_yaml(args.hyperparams, args.env_id, args.algo, entry=args.entry, name=args.name)
    write_output(text, args.out, args.overwrite)
    return 0


def _cmd_export_zoo(args: argparse.Namespace) -> int:
    from harness.zoo.convert import exported_yaml, load_config_or_run, write_output

    text = exported_yaml(load_config_or_run(args.config), args.config, args.out or "hyperparams.yml")
    write_output(text, args.out, args.overwrite)
    return 0


def _cmd_export_run(args: argparse.Namespace) -> int:
    if args.zoo is not None:
        from harness.zoo.export_run import export_zoo_run, zoo_commands

        for flag, value in (("--org", args.org), ("--eval-episodes", args.eval_episodes)):
            if value is not None:
                raise ConfigError(flag, "", "applies to --hub only (a zoo log folder has no card).")

        run, folder = export_zoo_run(args.run_dir, args.zoo)
        print(f"{folder}: the zoo's layout of {args.run_dir}; replay it with:")
        print("\n".join(f"  {line}" for line in zoo_commands(run, args.zoo, int(folder.name.rsplit("_", 1)[1]))))
        return 0
    from harness.zoo.hub import export_hub_run, push_command

    run, folder, evaluation = export_hub_run(args.run_dir, args.hub, args.org, args.eval_episodes)
    print(f"{folder}: the Hub folder of {args.run_dir} (mean reward {evaluation.mean_reward:.2f} +/- "
          f"{evaluation.std_reward:.2f} over {evaluation.n_eval_episodes} episodes); push it with:")
    print(f"  {push_command(run, args.hub, args.org)}")
    return 0


COMMANDS = {"train": _cmd_train, "check": _cmd_check, "sweep": _cmd_sweep, "tune": _cmd_tune,
            "play": _cmd_play, "report": _cmd_report, "analyze": _cmd_analyze, "import-zoo": _cmd_import_zoo,
            "export-zoo": _cmd_export_zoo, "list": _cmd_list, "export-run": _cmd_export_run}


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point; a user error prints one ``error: FILE: KEY: ...`` line and returns 2."""
    args = build_parser().parse_args(argv)
    handler = COMMANDS[args.command]
    try:
        return handler(args)
    except ConfigError as exc:
        print(exc.line(), file=sys.stderr)
        return 2
    except ValueError as exc:  # a map drawn at a reset that found no solvable one, though the check found enough
        from envs.gridmap import MapError  # imported here: it imports Gymnasium, which ``--help`` does not need

        if not isinstance(exc, MapError):
            raise
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:  # Ctrl-C outside a training loop (loading, writing): one line, no traceback
        print(f"harness {args.command}: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except OSError as exc:  # the system refused a file (read-only, full, name too long, no descriptors left)
        print(f"error: {os_error_line(exc, args.command)}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
