"""The ``rig`` operator command.

Thin by design: it parses arguments, calls the library and prints. Everything
it does can be done from Python with the modules it calls.

    rig --version
    rig [-v|-q|--log-level LEVEL|--json] COMMAND ... [-v|-q|--log-level LEVEL]
    rig natnet decode [--version X.Y] FILE...
    rig natnet listen [--server HOST] [--multicast|--unicast] [--local IP] [--duration S]
    rig sim [--natnet-version 4.1] [--fps 90] [--unicast|--multicast] [--audio jack|inproc|none]
            [--seed N] [--faults SPEC] [--truth DIR] [--ltc 24|25|29.97df|30] [--duration S] [--json]
    rig take info|verify|recover PATH [--json]
    rig record --take NAME [--session S] [--duration S] [--config rig.toml] [--participants P01,P02]
    rig session run [PROTOCOL] [--session S] [--participants A,B] [--auto] [--osc-cue H:P] [--osc-control H:P]
    rig session resume SESSION | rig session status SESSION [--json]
    rig demo [--root DIR] [--session NAME]
    rig monitor [--config rig.toml] [--once] [--json] | rig devices [--config rig.toml] [--json]
    rig features|export SESSION_DIR [--jobs N] | rig analyze SESSION_DIR [--out DIR] | rig report TAKE|SESSION
    rig calibrate --participant ID [--asset Performer1] [--channel 1] [--rom quick] | rig calibrate report ID

Each command lives in its own module of this package, which adds it to the parser with
``register(commands)`` and runs it in a handler (``args.run``); what several commands share
is in :mod:`rig.cli.common`. The modules load the heavy parts (the coordinator, numpy,
calibration, features, sessions) in their handlers, so ``rig --help`` stays quick.
"""

from __future__ import annotations

import argparse
import logging
import platform
import sys
from typing import Any

import rig

from . import analyze, batch, calibrate, campaign, devices, monitor, natnet, record, report, session, sim, take

__all__ = ["CommandParser", "build_parser", "main", "settle_global_options", "version_line"]

VERBOSE_HELP = "log more (-vv for debug)"
QUIET_HELP = "log less: errors only (-qq: critical only); no progress"
LEVEL_HELP = "DEBUG, INFO, WARNING, ERROR or CRITICAL (wins over -v/-q)"

#: In the order ``rig --help`` lists them.
COMMAND_MODULES = (natnet, sim, record, session, monitor, devices, batch, analyze, report, campaign, calibrate, take)


def version_line() -> str:
    """What ``rig --version`` prints: ``rig (talking-hands-rig) 0.1.0, Python 3.11.7``."""
    return f"rig (talking-hands-rig) {rig.__version__}, Python {platform.python_version()}"


class CommandParser(argparse.ArgumentParser):
    """A command's parser: takes the global ``-v``/``-q``/``--log-level`` after the command as well.

    They go to their own names (``verbose_after``…) with no default, so that a command's parse
    never resets what was given before it; :func:`main` adds the two up.
    """

    def __init__(self, *args: Any, **kwargs: Any):
        super().__init__(*args, **kwargs)
        self.set_defaults(command_prog=self.prog)  # the innermost command's parse sets it last
        group = self.add_argument_group("global options (also before the command)")
        group.add_argument(
            "-v", "--verbose", dest="verbose_after", action="count", default=argparse.SUPPRESS, help=VERBOSE_HELP
        )
        group.add_argument(
            "-q", "--quiet", dest="quiet_after", action="count", default=argparse.SUPPRESS, help=QUIET_HELP
        )
        group.add_argument(
            "--log-level",
            dest="log_level_after",
            type=_level,
            default=argparse.SUPPRESS,
            metavar="LEVEL",
            help=LEVEL_HELP,
        )


def _level(text: str) -> int:
    level = logging.getLevelName(text.upper())
    if not isinstance(level, int):
        raise argparse.ArgumentTypeError(f"{text!r} is not a log level (DEBUG, INFO, WARNING, ERROR, CRITICAL)")
    return level


def build_parser() -> argparse.ArgumentParser:
    """The ``rig`` parser: the global options and every command module's commands (each a :class:`CommandParser`)."""
    parser = argparse.ArgumentParser(
        prog="rig", description="Acquisition and sync of a two-person conversational mocap rig."
    )
    parser.add_argument("--version", action="version", version=version_line(), help="print the version and exit")
    parser.add_argument("-v", "--verbose", action="count", default=0, help=VERBOSE_HELP)
    parser.add_argument("-q", "--quiet", action="count", default=0, help=QUIET_HELP)
    parser.add_argument("--log-level", type=_level, metavar="LEVEL", help=LEVEL_HELP)
    parser.add_argument("--json", dest="json_before", action="store_true", help="JSON output (as the command's --json)")
    commands = parser.add_subparsers(dest="command", required=True, parser_class=CommandParser)
    for module in COMMAND_MODULES:
        module.register(commands)
    return parser


def settle_global_options(parser: argparse.ArgumentParser, args: argparse.Namespace) -> argparse.Namespace:
    """The global options given before and after the command, as one: ``verbose``, ``quiet``, ``log_level``, ``json``.

    ``log_level`` is the level this process logs at; ``rig --json CMD`` is ``rig CMD --json``, an
    error for a command that has no JSON output.
    """
    args.verbose += getattr(args, "verbose_after", 0)
    args.quiet += getattr(args, "quiet_after", 0)
    level = getattr(args, "log_level_after", None) or args.log_level
    if level is None:
        level = min(max(logging.WARNING + 10 * (args.quiet - args.verbose), logging.DEBUG), logging.CRITICAL)
    args.log_level = level
    if args.json_before:
        if not hasattr(args, "json"):
            parser.error(f"{args.command_prog} has no JSON output (--json)")
        args.json = True
    return args


def main(argv: list[str] | None = None) -> int:
    """Run ``rig`` with ``argv`` (default: the command line); returns the exit code."""
    parser = build_parser()
    args = settle_global_options(parser, parser.parse_args(argv))
    logging.basicConfig(level=args.log_level, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    return args.run(args)


if __name__ == "__main__":
    sys.exit(main())
