"""The ``asq`` command line.

Commands: ``demo`` (one teaching episode with a simulated human), ``detect`` (your
own demonstrations), ``demos import``, ``learn`` and ``rollout`` (recorded joint
trajectories in, a learned reward, a timed trajectory out), ``study`` (the user
study's protocol, server and pages, simulated participants, export, backup, analysis and
power), ``stats`` (mixed
models as lme4/lmerTest/emmeans report them), ``relevance`` (which features matter,
from a language model or labels), ``experiment`` (the single-feature experiment on
one environment), ``reproduce`` (every simulated experiment of the paper), ``pool``
and ``render`` (an arm's pool and its pictures).

Output is for people unless ``--json`` is given, in which case stdout carries
one JSON document and progress bars go to stderr. Bad input ends with one line,
``asq: error: ...``, and exit status 2; warnings and deprecation notes are lines
on stderr starting ``asq: warning:`` and ``asq: note:``. Handlers only read
arguments and print: the work is done by library functions.

One module per command group registers its commands (``COMMANDS``: name → a function that adds the command's
parser): :mod:`.experiments` (demo, experiment, reproduce), :mod:`.detection` (detect, relevance),
:mod:`.recordings` (demos import, learn, rollout), :mod:`.pools` (pool, render), :mod:`.study` (study, with
:mod:`.study_analysis`'s analyze and power) and :mod:`.stats` (stats lmm); :mod:`.arguments` holds the argument
types and shared arguments, :mod:`.output` what several commands print. Heavy modules are imported by the
handlers that use them.
"""

from __future__ import annotations

import argparse
import os
import sys

from collections.abc import Sequence

from ..errors import AsqError
from . import detection, experiments, pools, recordings, stats, study
from .output import note

#: BLAS threading variables the command sets to 1 unless they are set already, before numpy loads (none of
#: the modules imported above loads it).
#: The work is many small matrix products (the IRL engine's blocks are about 65,536 logits, and each
#: sweep worker is its own process), where BLAS threads only contend: on 2 shared cores a Jaco
#: 8-feature episode took 20x as long with OpenBLAS's default threads (benchmarks/profile_reproduce.py).
SINGLE_THREADED_BLAS = ("OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "OMP_NUM_THREADS")
for _variable in SINGLE_THREADED_BLAS:
    os.environ.setdefault(_variable, "1")

EXIT_BAD_INPUT = 2
#: the commands in the order ``asq --help`` lists them
ORDER = ("demo", "detect", "demos", "learn", "rollout", "study", "stats", "pool", "render", "relevance",
         "experiment", "reproduce")
COMMANDS = {**experiments.COMMANDS, **detection.COMMANDS, **recordings.COMMANDS, **pools.COMMANDS,
            **study.COMMANDS, **stats.COMMANDS}


def _normalise(parser: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    """Resolve deprecated spellings into the current ones and check what argparse cannot; one place for all commands."""
    command = args.command
    if hasattr(args, "env_default"):
        if args.env_positional is not None:
            if args.env is not None and args.env != args.env_positional:
                parser.error(f"two environments given: {args.env_positional} and --env {args.env}")
            note(f"`asq {command} {args.env_positional}` is deprecated; write `asq {command} --env "
                 f"{args.env_positional}`")
            args.env = args.env_positional
        if args.env is None:
            args.env = args.env_default
    if getattr(args, "features", None) is not None:
        if args.env not in ("jaco", "jaco8"):
            parser.error("--features applies to the jaco environment only")
        args.env = "jaco8" if args.features == 8 else "jaco"
        note(f"--features is deprecated; write --env {args.env}")
    if command == "relevance" and args.task is not None:
        if args.task_file is not None:
            parser.error("give the task file once, as --task-file FILE")
        note("`asq relevance --task FILE` is deprecated; write --task-file FILE")
        args.task_file = args.task
    if command == "detect" and args.relevance is not None:
        if args.relevance not in ("llm", "static"):
            if args.task_file is not None:
                parser.error("give the task file once, as --task-file FILE")
            note(f"--relevance FILE is deprecated; write --relevance static --task-file {args.relevance}")
            args.relevance, args.task_file = "static", args.relevance
        elif args.task_file is None and not args.env:
            parser.error(f"--relevance {args.relevance} needs --task-file FILE or --env ENV (the instruction and the features' "
                         "descriptions" + (" and labels)" if args.relevance == "static" else ")"))


class _Parser(argparse.ArgumentParser):
    """Usage errors in one line, naming the (sub)command whose ``--help`` shows its usage."""

    def parse_args(self, args=None, namespace=None):  # unknown arguments: the subcommand's usage error, not ours
        parsed, extras = self.parse_known_args(args, namespace)
        if extras:
            getattr(parsed, "subparser", self).error(f"unrecognized arguments: {' '.join(extras)}")
        return parsed

    def error(self, message: str):
        self.exit(EXIT_BAD_INPUT, f"asq: error: {message} (see '{self.prog} --help')\n")


def _commands(parser: argparse.ArgumentParser):
    """Every command and subcommand parser under ``parser``."""
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for command in action.choices.values():
                yield command
                yield from _commands(command)


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="asq",
        description="ASQ: find the reward features your demonstrations left underspecified, "
                    "ask about them, and learn the reward with weighted MaxEnt IRL.",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name in ORDER:
        COMMANDS[name](sub)
    for command in _commands(parser):  # a usage error names the (sub)command it is about
        command.set_defaults(subparser=command)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``asq`` command; returns the exit status."""
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
        _normalise(args.subparser, args)
    except SystemExit as exc:  # a usage error (already reported in one line) or --help
        return exc.code if isinstance(exc.code, int) else EXIT_BAD_INPUT
    try:
        return args.func(args)
    except AsqError as exc:
        print(f"asq: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except OSError as exc:
        print(f"asq: error: {exc.strerror or exc}: {exc.filename or ''}".rstrip(": "), file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        print("asq: interrupted", file=sys.stderr)
        return 130
