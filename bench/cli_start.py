"""How long ``rig --help`` and every ``rig <command> --help`` take to start, as an operator types them.

::

    python3 bench/cli_start.py [--runs 10] [--target 0.3] [--check]

Each command line runs ``--runs`` times as its own process (``python3 -m rig ... --help``, output
discarded), alternating between the commands so that a burst of load hits all of them alike.
Printed per command line: the median, the fastest and the slowest wall time; then the time of
``python3 -c pass`` measured the same way (the interpreter's own start, which no change to the
rig can remove) and the verdict against ``--target`` (0.3 s, the ecosystem issue's figure).
Exit status 0 (a measurement) unless ``--check`` is given, then 1 if a median misses the target.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def command_lines() -> list[list[str]]:
    """``[]`` (``rig --help``) and every command and subcommand the parser knows."""
    import argparse as _argparse

    from rig.cli import build_parser

    lines: list[list[str]] = [[]]

    def walk(parser: _argparse.ArgumentParser, prefix: list[str]) -> None:
        for action in parser._actions:  # argparse has no public way to list subparsers
            if isinstance(action, _argparse._SubParsersAction):
                for name, sub in action.choices.items():
                    lines.append(prefix + [name])
                    walk(sub, prefix + [name])

    walk(build_parser(), [])
    return lines


def timed(argv: list[str]) -> float:
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    t0 = time.perf_counter()
    subprocess.run(argv, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env, check=False)
    return time.perf_counter() - t0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--runs", type=int, default=10)
    ap.add_argument("--target", type=float, default=0.3, help="seconds a median may take")
    ap.add_argument("--check", action="store_true", help="exit 1 when a median misses the target")
    args = ap.parse_args()

    lines = command_lines()
    runs: dict[str, list[float]] = {" ".join(["rig", *line, "--help"]): [] for line in lines}
    baseline: list[float] = []
    for _ in range(args.runs):
        for line in lines:
            runs[" ".join(["rig", *line, "--help"])].append(timed([sys.executable, "-m", "rig", *line, "--help"]))
        baseline.append(timed([sys.executable, "-c", "pass"]))

    width = max(len(k) for k in runs)
    print(f"{args.runs} runs each, {os.cpu_count()} CPUs, Python {sys.version.split()[0]}\n")
    print(f"{'command':<{width}}  median    min    max")
    missed = []
    for name, times in runs.items():
        median = statistics.median(times)
        print(f"{name:<{width}}  {median:6.3f} {min(times):6.3f} {max(times):6.3f} s")
        if median > args.target:
            missed.append(name)
    print(
        f"{'python3 -c pass':<{width}}  {statistics.median(baseline):6.3f} {min(baseline):6.3f} {max(baseline):6.3f} s"
    )
    worst = max(statistics.median(t) for t in runs.values())
    verdict = "PASS" if not missed else "FAIL"
    print(f"\n{verdict}  every median <= {args.target:.2f} s (slowest median {worst:.3f} s)")
    for name in missed:
        print(f"      over: {name}")
    return 1 if args.check and missed else 0


if __name__ == "__main__":
    sys.exit(main())
