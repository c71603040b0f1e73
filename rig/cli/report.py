"""``rig report TAKE|SESSION``: the take report, one HTML page per take and an index per session.

::

    rig report takes/S01/T003            # takes/reports/S01/T003.html (plots inlined: one file to open)
    rig report takes/S01                 # every take's page and takes/reports/S01/index.html
    rig report takes/S01 --out /tmp/r    # somewhere else

The page (:mod:`features.report`): verdict and bound, sync residuals and the pulse grid over
time, the timeline of frames, gaps, restarts, faults and marks, headset levels and bleed,
skeleton snapshots, the calibration. ``rig record`` and ``rig session run`` write it for every
take they finalize. Exit codes: 0 written; 1 a take could not be reported (the reason is
printed); 2 no take or session there.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

__all__ = ["register", "report_command", "report_dir_of", "write_report_quietly"]


def register(commands: argparse._SubParsersAction) -> None:
    """Add ``rig report`` to the ``rig`` parser's commands."""
    p = commands.add_parser("report", help="an HTML page per take (and an index per session) to look at")
    p.add_argument("path", metavar="TAKE|SESSION", help="a take folder (<root>/<session>/<take>) or a session folder")
    p.add_argument("--out", metavar="DIR", help="where the pages go (default: <root>/reports/<session>)")
    p.add_argument("--json", action="store_true", help="print what was written as JSON")
    p.set_defaults(run=report_command)


def report_dir_of(session_dir: Path) -> Path:
    """Where a session's pages go by default: ``<root>/reports/<session>``."""
    from features.report import REPORTS_DIR

    return session_dir.parent / REPORTS_DIR / session_dir.name


def write_report_quietly(take_dir: str | Path) -> Path | None:
    """The take's page in its default place (after a finalize); None, with the reason on stderr, if it cannot be."""
    from features.report import write_take_report

    take_dir = Path(take_dir)
    try:
        return write_take_report(take_dir, report_dir_of(take_dir.parent))
    except Exception as exc:  # a report must never cost the take: say why and go on
        print(f"report of {take_dir}: not written: {type(exc).__name__}: {exc}", file=sys.stderr)
        return None


def report_command(args: argparse.Namespace) -> int:
    """``rig report PATH``: a take's page, or a session's pages and index."""
    from features.report import write_session_report, write_take_report
    from rig.store.layout import MANIFEST

    path = Path(args.path).resolve()
    try:
        if (path / MANIFEST).is_file():
            out = Path(args.out) if args.out else report_dir_of(path.parent)
            written = {"take": str(write_take_report(path, out))}
        elif path.is_dir() and any(path.glob(f"*/{MANIFEST}")):
            out = Path(args.out) if args.out else report_dir_of(path)
            written = {"index": str(write_session_report(path, out))}
        else:
            print(f"rig report: {path} is neither a take nor a session folder (no {MANIFEST} there)", file=sys.stderr)
            return 2
    except Exception as exc:  # not ready, unreadable: the reason, exit 1
        print(f"rig report: {path}: {exc}", file=sys.stderr)
        return 1
    print(json.dumps(written) if args.json else "\n".join(f"{k}: {v}" for k, v in written.items()))
    return 0
