"""``rig features`` and ``rig export``: every ready take of a session folder, in parallel across cores.

::

    rig features takes/S01 [--jobs N] [--backend auto|numpy|opensmile] [--out DIR] [--include-calibration]
    rig export takes/S01 [--formats bvh,wav,xdf] [--sample-rate 44100] [--jobs N] [--out DIR] [--include-calibration]

Each take is one job in a process pool (``--jobs``, default: the number of cores), with a
progress bar on stderr. Outputs go to ``<root>/features/<session>/<take>/`` and
``<root>/export/<session>/<take>/`` (``--out`` replaces ``<root>/features`` or
``<root>/export``); the takes themselves are never written to. The participants' newest
calibration profiles (``<root>/profiles``) are used where they exist. Calibration takes are
left out unless ``--include-calibration``.

A take that is not ready, or fails verification, is refused with the reason and the others
go on; a take without audio gets its motion outputs and a warning. Exit codes: 0 every take
done; 1 some were refused or failed (listed); 2 bad arguments or no session there.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path
from typing import Any, Callable

from rig.store.layout import MANIFEST

from .common import newest_profiles, session_takes

__all__ = ["register", "features_command", "export_command"]


def register(commands: argparse._SubParsersAction) -> None:
    """Add ``rig features`` and ``rig export`` to the ``rig`` parser's commands."""
    features = commands.add_parser(
        "features", help="acoustic and motion features and synthesis-ready data for a session's takes"
    )
    features.add_argument(
        "--backend",
        choices=("auto", "numpy", "opensmile"),
        default="auto",
        help="acoustic features: openSMILE's eGeMAPSv02 (auto: when installed) or the numpy path",
    )
    export = commands.add_parser(
        "export", help="BVH, WAV and XDF exports and the metadata sidecar for a session's takes"
    )
    export.add_argument(
        "--formats", default="bvh,wav,xdf", help="a comma-separated subset of bvh,wav,xdf (default all)"
    )
    export.add_argument("--sample-rate", type=int, help="resample the WAVs (e.g. 44100: 490 samples per 90 fps frame)")
    for p, run in ((features, features_command), (export, export_command)):
        p.add_argument("session_dir", metavar="SESSION_DIR", help="a session folder: <root>/<session>")
        p.add_argument(
            "--jobs", type=int, default=os.cpu_count() or 1, help="takes processed at once (default: the cores)"
        )
        p.add_argument("--out", help="the output folder (default: <root>/features or <root>/export)")
        p.add_argument("--include-calibration", action="store_true", help="also the calibration takes")
        p.add_argument("--json", action="store_true", help="print the results as JSON")
        p.set_defaults(run=run)


def _features_job(take: str, out: str, backend: str, profiles: dict) -> dict:
    from features.extract import extract_take

    return extract_take(take, out, backend=backend, profiles=profiles)


def _export_job(take: str, out: str, formats: tuple[str, ...], sample_rate: int | None, profiles: dict) -> dict:
    from rig.export import export_take

    return export_take(take, out, formats=formats, profiles=profiles, sample_rate=sample_rate)


def features_command(args: argparse.Namespace) -> int:
    """``rig features SESSION_DIR``: every take's features; exit 0 all done, 1 some refused, 2 bad arguments."""

    def job(take: Path, out: Path, profiles: dict) -> tuple:
        return _features_job, (str(take), str(out), args.backend, profiles)

    return _batch(args, "features", job)


def export_command(args: argparse.Namespace) -> int:
    """``rig export SESSION_DIR``: every take's exports; exit 0 all done, 1 some refused, 2 bad arguments."""
    formats = tuple(f.strip() for f in args.formats.split(",") if f.strip())
    unknown = sorted(set(formats) - {"bvh", "wav", "xdf"})
    if unknown or not formats:
        print(f"rig export: --formats: {', '.join(unknown) or 'empty'}: choose from bvh, wav, xdf", file=sys.stderr)
        return 2

    def job(take: Path, out: Path, profiles: dict) -> tuple:
        return _export_job, (str(take), str(out), formats, args.sample_rate, profiles)

    return _batch(args, "export", job)


def _batch(args: argparse.Namespace, what: str, job_of: Callable[[Path, Path, dict], tuple]) -> int:
    from rig.take import TakeError

    session_dir = Path(args.session_dir).resolve()
    if not session_dir.is_dir():
        print(f"rig {what}: {session_dir} is not a folder", file=sys.stderr)
        return 2
    takes = session_takes(session_dir, include_calibration=args.include_calibration)
    if not takes:
        print(f"rig {what}: no takes in {session_dir} (a take is a folder with a {MANIFEST})", file=sys.stderr)
        return 2
    root = session_dir.parent
    from rig.store.access import AccessPolicy

    AccessPolicy.of_takes(takes).apply()  # outputs as readable as the takes they come from, no more
    out_base = Path(args.out).resolve() if args.out else root / what
    profiles = newest_profiles(root)
    results: dict[str, Any] = {}
    jobs = max(1, min(args.jobs, len(takes)))
    with ProcessPoolExecutor(max_workers=jobs) as pool, _progress(len(takes), f"rig {what}") as bar:
        futures = {}
        for take in takes:
            fn, fn_args = job_of(take, out_base / session_dir.name, profiles)
            futures[pool.submit(fn, *fn_args)] = take
        for future in as_completed(futures):
            take = futures[future]
            try:
                results[take.name] = {"ok": True, **future.result()}
            # refused (not ready, failed verification) or bad input
            except (TakeError, OSError, ValueError, KeyError) as exc:
                results[take.name] = {"ok": False, "error": str(exc)}
            bar.update(1)
    failed = {name: r for name, r in results.items() if not r["ok"]}
    if args.json:
        print(json.dumps(results, indent=2, default=str))
    else:
        for name in sorted(results):
            r = results[name]
            if r["ok"]:
                print(f"{name}: {len(r.get('files', []))} file(s) in {r.get('out')}")
                for w in r.get("warnings", []):
                    print(f"  warning: {w}")
            else:
                print(f"{name}: refused: {r['error']}")
        done = len(results) - len(failed)
        print(f"rig {what}: {done} of {len(results)} take(s) done, into {out_base / session_dir.name}")
    return 1 if failed else 0


class _progress:
    """A tqdm bar on stderr (plain counts when tqdm is missing or stderr is not a terminal)."""

    def __init__(self, total: int, label: str) -> None:
        self.total, self.label, self.done, self.bar = total, label, 0, None

    def __enter__(self) -> "_progress":
        try:
            from tqdm import tqdm

            self.bar = tqdm(total=self.total, desc=self.label, unit="take", file=sys.stderr, disable=None)
        except ImportError:
            pass
        return self

    def update(self, n: int) -> None:
        self.done += n
        if self.bar is not None and not self.bar.disable:
            self.bar.update(n)
        else:  # not a terminal: one line per take, for logs
            print(f"{self.label}: {self.done}/{self.total}", file=sys.stderr, flush=True)

    def __exit__(self, *exc: object) -> None:
        if self.bar is not None:
            self.bar.close()
