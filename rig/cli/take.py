"""``rig take info|verify|recover PATH``: a take on disk."""

from __future__ import annotations

import argparse
import json
import sys

from rig.store.layout import MANIFEST

__all__ = ["register", "take_command"]

_SUBCOMMANDS = (
    ("info", "print a summary of a take"),
    (
        "verify",
        f"check {MANIFEST} and every file against it; exit 0: ok, or usable with damaged records (listed); "
        "1: failed; 2: not a take",
    ),
    ("recover", "after a crash: keep every complete record, mark recovered, finalize"),
)
_FORCE_HELP = "re-finalize a take that finished, keeping every file that changed since as a warning"


def register(commands: argparse._SubParsersAction) -> None:
    """Add ``rig take info|verify|recover`` to the ``rig`` parser's commands."""
    take = commands.add_parser("take", help="a take on disk: info, verify, recover")
    subcommands = take.add_subparsers(dest="subcommand", required=True)
    for name, text in _SUBCOMMANDS:
        cmd = subcommands.add_parser(name, help=text)
        cmd.add_argument("path", metavar="PATH", help="the take directory")
        cmd.add_argument("--json", action="store_true", help="print JSON")
        if name == "recover":
            cmd.add_argument("--force", action="store_true", help=_FORCE_HELP)
        cmd.set_defaults(run=take_command)


def take_command(args: argparse.Namespace) -> int:
    """``rig take info|verify|recover PATH [--json]``: a readable summary, or JSON.

    ``verify`` prints ``status``: ``ok`` (every file as finalized), ``damaged`` (usable: only
    whole records of record files are bad, listed under ``damaged`` with their byte offsets;
    the consumers open it with a warning) or ``failed`` (``problems``). Exit status: 0 for ok
    and for damaged (the take is usable; the output says what it lost), 1 for failed (or any
    problem), 2 when the path is not a take or recover refuses it.
    """
    from rig.take import lifecycle

    try:
        if args.subcommand == "info":
            out = lifecycle.info(args.path)
            problems = []
        elif args.subcommand == "verify":
            report = lifecycle.verify(args.path)
            if not report.ok and report.problems and "is not a take" in report.problems[0]:
                raise lifecycle.TakeError(report.problems[0])
            out = {
                "path": args.path,
                "status": report.status,
                "summary": report.summary(),
                "ok": report.ok,
                "usable": report.usable,
                "checked": report.checked,
                "damaged_records": report.damaged_records,
                "damaged": report.damage_lines() if not args.json else report.damaged,
                "problems": report.problems,
            }
            problems = report.problems
        else:
            from rig.store.access import AccessPolicy

            AccessPolicy.of_take(args.path).apply()  # what finalize writes is as readable as the take, no more
            lifecycle.recover(args.path, force=getattr(args, "force", False))
            out = lifecycle.info(args.path)
            problems = []
    except lifecycle.TakeError as exc:
        print(f"rig take {args.subcommand}: {exc}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps(out, indent=2, default=str))
    else:
        for key, value in out.items():
            if isinstance(value, list):
                print(f"{key}:" + ("" if value else " none"))
                for item in value:
                    print(f"  - {item}")
            elif isinstance(value, dict):
                print(f"{key}:" + ("" if value else " none"))
                for k, v in value.items():
                    print(f"  {k}: {v}")
            else:
                print(f"{key}: {value}")
    return 1 if problems else 0
