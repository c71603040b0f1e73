"""The ``rig`` operator command.

Thin by design: it parses arguments, calls the library and prints. Everything
it does can be done from Python with the modules it calls.

    rig --version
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
    rig features|export SESSION_DIR [--jobs N] | rig analyze SESSION_DIR [--out DIR]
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

import rig

from . import analyze, batch, calibrate, devices, monitor, natnet, record, session, sim, take

__all__ = ["build_parser", "main", "version_line"]

#: In the order ``rig --help`` lists them.
COMMAND_MODULES = (natnet, sim, record, session, monitor, devices, batch, analyze, calibrate, take)


def version_line() -> str:
    """What ``rig --version`` prints: ``rig (talking-hands-rig) 0.1.0, Python 3.11.7``."""
    return f"rig (talking-hands-rig) {rig.__version__}, Python {platform.python_version()}"


def build_parser() -> argparse.ArgumentParser:
    """The ``rig`` parser: the top-level options and every command module's commands."""
    parser = argparse.ArgumentParser(
        prog="rig", description="Acquisition and sync of a two-person conversational mocap rig."
    )
    parser.add_argument("-v", "--verbose", action="count", default=0, help="log more (-vv for debug)")
    parser.add_argument("--version", action="version", version=version_line(), help="print the version and exit")
    commands = parser.add_subparsers(dest="command", required=True)
    for module in COMMAND_MODULES:
        module.register(commands)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run ``rig`` with ``argv`` (default: the command line); returns the exit code."""
    args = build_parser().parse_args(argv)
    logging.basicConfig(
        level=(logging.WARNING, logging.INFO, logging.DEBUG)[min(args.verbose, 2)],
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
    )
    return args.run(args)


if __name__ == "__main__":
    sys.exit(main())
