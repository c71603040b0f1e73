"""``rig analyze SESSION_DIR``: the paper's §3.3 analysis of a recorded session (:mod:`features.analysis`).

::

    rig analyze takes/S01                      # writes takes/S01/analysis/ (or analysis-2, … if taken)
    rig analyze takes/S01 --out /tmp/S01-an    # a report already there is not replaced
    rig analyze takes/S01 --json               # print the whole report as JSON

Prints one line per participant (wrist-finger coupling, the finger speed's cross-correlation
peak with their own and the other's loudness), then where the plots and the report are.

Exit codes: 0 done; 1 no take could be analysed; 2 bad arguments (no such folder, a report
exists at ``--out``).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

__all__ = ["register", "analyze_command"]

_HELP = "the paper's analysis of a session: covariances, speech-gesture cross-correlation, plots"
_DESCRIPTION = (
    "Covariance of arm, hand and voice features within and across the two people, and the "
    "cross-correlation of finger motion with loudness and pitch, over every conversation and "
    "retelling take of a session (calibration takes skipped)."
)


def register(commands: argparse._SubParsersAction) -> None:
    """Add ``rig analyze`` to the ``rig`` parser's commands."""
    p = commands.add_parser("analyze", help=_HELP, description=_DESCRIPTION)
    p.add_argument("session_dir", metavar="SESSION_DIR", help="the session folder (<root>/<session>)")
    p.add_argument(
        "--out",
        metavar="DIR",
        help="where the report and the plots go (default: SESSION_DIR/analysis, or the next free analysis-N)",
    )
    p.add_argument(
        "--backend",
        choices=("auto", "numpy", "opensmile"),
        default="auto",
        help="acoustic features backend (default auto)",
    )
    p.add_argument(
        "--max-lag", type=float, default=2.0, metavar="S", help="cross-correlation lags ±S seconds (default 2)"
    )
    p.add_argument("--json", action="store_true", help="print the report as JSON")
    p.set_defaults(run=analyze_command)


def _default_out(session_dir: Path) -> Path:
    for i in range(1, 1000):
        candidate = session_dir / ("analysis" if i == 1 else f"analysis-{i}")
        if not candidate.exists() or not any(candidate.iterdir()):
            return candidate
    raise FileExistsError(f"{session_dir}: analysis .. analysis-999 all exist")


def _fmt(x, spec: str = ".2f") -> str:
    return "n/a" if x is None else format(x, spec)


def analyze_command(args: argparse.Namespace) -> int:
    from features.analysis import analyze_session

    session_dir = Path(args.session_dir)
    if not session_dir.is_dir():
        print(f"rig analyze: {session_dir}: no such session folder", file=sys.stderr)
        return 2
    if not 0 < args.max_lag <= 30:
        print(f"rig analyze: --max-lag {args.max_lag:g}: give 0 < S <= 30 seconds", file=sys.stderr)
        return 2
    from rig.store.access import AccessPolicy

    from .common import session_takes

    AccessPolicy.of_takes(session_takes(session_dir)).apply()  # the report is participants' data too
    try:
        out = Path(args.out) if args.out else _default_out(session_dir)
        report = analyze_session(session_dir, out, max_lag_s=args.max_lag, backend=args.backend)
    except (FileExistsError, FileNotFoundError, ValueError) as exc:
        print(f"rig analyze: {exc}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps(report, indent=1))
        return 0 if report["takes"] else 1
    seconds = sum(t.get("seconds") or 0 for t in report["takes"])
    print(
        f"session {report['session']}: {len(report['takes'])} take(s) analysed ({seconds:.1f} s), "
        f"{len(report['skipped'])} skipped"
    )
    for s in report["skipped"]:
        print(f"  skipped {s['take']}: {s['reason']}")
    for p, f in report["findings"].items():
        wf = f["wrist_finger_r"]
        loud = f["finger_speed~loudness"]
        print(
            f"  {p}: wrist-finger speed r L {_fmt(wf['L'])} R {_fmt(wf['R'])}; finger speed x own loudness peak "
            f"{_fmt(loud['own_peak_r'])} at {_fmt(loud['own_peak_lag_s'], '+.2f')} s "
            f"(r(0) {_fmt(loud['own_r_at_0'])}), x other's loudness peak {_fmt(loud['other_peak_r'])}"
        )
    for w in report["warnings"]:
        print(f"  warning: {w}")
    out_dir = Path(report["out_dir"])
    print(f"plots: {', '.join(str(out_dir / p) for p in report['plots']) or 'none'}")
    print(f"report: {report['report']}")
    return 0 if report["takes"] else 1
