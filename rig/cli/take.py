"""``rig take info|verify|recover PATH``: a take on disk."""

from __future__ import annotations

import argparse
import json
import sys


def take_command(args: argparse.Namespace) -> int:
    """``rig take info|verify|recover PATH [--json]``: a readable summary, or JSON; exit 1 on problems."""
    from rig.take import lifecycle

    try:
        if args.command == "info":
            out = lifecycle.info(args.path)
            problems = []
        elif args.command == "verify":
            report = lifecycle.verify(args.path)
            if not report.ok and report.problems and "is not a take" in report.problems[0]:
                raise lifecycle.TakeError(report.problems[0])
            out = {"path": args.path, "ok": report.ok, "checked": report.checked, "problems": report.problems}
            problems = report.problems
        else:
            lifecycle.recover(args.path, force=getattr(args, "force", False))
            out = lifecycle.info(args.path)
            problems = []
    except lifecycle.TakeError as exc:
        print(f"rig take {args.command}: {exc}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps(out, indent=2, default=str))
    else:
        for key, value in out.items():
            if isinstance(value, list):
                print(f"{key}:" + ("" if value else " none"))
                for item in value:
                    print(f"  - {item}")
            else:
                print(f"{key}: {value}")
    return 1 if problems else 0
